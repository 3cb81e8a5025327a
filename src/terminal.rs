//! The terminal: progress bars (indicatif) and the lines the libraries say,
//! on standard error.

use std::sync::Mutex;

use indicatif::{ProgressBar, ProgressStyle};

/// Shows the libraries' progress as one bar at a time, their lines above it;
/// `--quiet` hides the bars and the detail lines.
pub struct Terminal {
    quiet: bool,
    /// What the bar's phase is called until the library says more ("denoising").
    label: &'static str,
    bar: Mutex<Option<ProgressBar>>,
}

impl Terminal {
    pub fn new(quiet: bool, label: &'static str) -> Self {
        Self { quiet, label, bar: Mutex::new(None) }
    }

    fn with_bar(&self, action: impl FnOnce(&ProgressBar)) {
        if let Some(bar) = self.bar.lock().unwrap_or_else(|poisoned| poisoned.into_inner()).as_ref() {
            action(bar);
        }
    }

    fn print(&self, line: &str) {
        let guard = self.bar.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
        match guard.as_ref() {
            Some(bar) => bar.suspend(|| eprintln!("{line}")),
            None => eprintln!("{line}"),
        }
    }
}

impl progress::Progress for Terminal {
    fn start(&self, total: u64, unit: &'static str) {
        if self.quiet {
            return;
        }
        let template = if unit == "paths" {
            "{elapsed_precise} [{bar:30}] {percent}% of paths, {msg}, ETA {eta}".to_string()
        } else {
            format!("{{msg}} [{{bar:30}}] {{pos}}/{{len}} {unit}, {{elapsed}} (eta {{eta}})")
        };
        let bar = ProgressBar::new(total);
        bar.set_style(ProgressStyle::with_template(&template).expect("a valid template").progress_chars("=> "));
        bar.set_message(self.label);
        if let Some(old) = self.bar.lock().unwrap_or_else(|poisoned| poisoned.into_inner()).replace(bar) {
            old.finish_and_clear();
        }
    }

    fn set_position(&self, done: u64) {
        self.with_bar(|bar| bar.set_position(done));
    }

    fn status(&self, text: &str) {
        self.with_bar(|bar| bar.set_message(text.to_string()));
    }

    fn finish(&self) {
        if let Some(bar) = self.bar.lock().unwrap_or_else(|poisoned| poisoned.into_inner()).take() {
            bar.finish_and_clear();
        }
    }

    fn say(&self, line: &str) {
        self.print(line);
    }

    fn detail(&self, line: &str) {
        if !self.quiet {
            self.print(line);
        }
    }
}

/// Keeps the panics of `auto`'s device probes off the terminal: burn's GPU
/// backends panic where they find no device, on the probe's own thread,
/// and the probe then tries the next backend. Every other panic is
/// reported as Rust reports it.
pub fn quiet_device_probe_panics() {
    let report = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        if std::thread::current().name() != Some(denoise::DEVICE_PROBE_THREAD) {
            report(info);
        }
    }));
}
