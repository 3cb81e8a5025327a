//! How sppkit's library crates report long work, and the lines a user should
//! read, without owning a terminal: the caller passes a [`Progress`] and
//! decides what is shown (the command line draws bars with indicatif; a test
//! or a Python caller passes [`Silent`] or its own).

/// Where a library reports how far its work is. Every method has a default
/// that does nothing, so an implementation overrides only what it shows.
/// Called from worker threads too.
pub trait Progress: Sync {
    /// A phase of `total` units begins; `unit` names them in the plural
    /// ("paths", "batches", "frames").
    fn start(&self, total: u64, unit: &'static str) {
        let _ = (total, unit);
    }

    /// `done` units of the phase are finished.
    fn set_position(&self, done: u64) {
        let _ = done;
    }

    /// What the phase is doing now, shown beside its bar: "epoch 3/30".
    fn status(&self, text: &str) {
        let _ = text;
    }

    /// The phase is over.
    fn finish(&self) {}

    /// A line every user should read: a result, a warning, a stage begun.
    fn say(&self, line: &str) {
        let _ = line;
    }

    /// A line of detail (a stage found done) that a quiet run leaves out.
    fn detail(&self, line: &str) {
        let _ = line;
    }
}

/// Shows nothing.
#[derive(Clone, Copy, Debug, Default)]
pub struct Silent;

impl Progress for Silent {}

/// Counts finished units of a phase for a [`Progress`] that is told positions.
pub struct Counter<'a> {
    progress: &'a dyn Progress,
    done: std::sync::atomic::AtomicU64,
}

impl<'a> Counter<'a> {
    /// Starts a phase of `total` units on `progress`.
    pub fn start(progress: &'a dyn Progress, total: u64, unit: &'static str) -> Self {
        progress.start(total, unit);
        Self { progress, done: std::sync::atomic::AtomicU64::new(0) }
    }

    /// One more unit finished.
    pub fn advance(&self) {
        let done = self.done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
        self.progress.set_position(done);
    }
}

impl Drop for Counter<'_> {
    fn drop(&mut self) {
        self.progress.finish();
    }
}

#[cfg(test)]
mod tests {
    use std::sync::Mutex;

    use super::*;

    #[derive(Default)]
    struct Recorded(Mutex<Vec<String>>);

    impl Progress for Recorded {
        fn start(&self, total: u64, unit: &'static str) {
            self.0.lock().unwrap().push(format!("start {total} {unit}"));
        }
        fn set_position(&self, done: u64) {
            self.0.lock().unwrap().push(format!("at {done}"));
        }
        fn finish(&self) {
            self.0.lock().unwrap().push("finish".into());
        }
    }

    #[test]
    fn a_counter_reports_each_unit_and_finishes_the_phase_when_dropped() {
        let recorded = Recorded::default();
        {
            let counter = Counter::start(&recorded, 2, "frames");
            counter.advance();
            counter.advance();
        }
        assert_eq!(*recorded.0.lock().unwrap(), ["start 2 frames", "at 1", "at 2", "finish"]);
        // The defaults do nothing and need no implementation.
        Silent.say("unseen");
    }
}
