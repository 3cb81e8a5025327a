//! What sppkit's tests share: a check that cannot run on this machine says
//! so and passes, except where it must run. CI installs everything the checks
//! need and sets [`NO_SKIPS`], so that a skip there fails; what the machine
//! itself lacks (an instruction set, the third-party scenes) CI reads from
//! the machine and names in [`MACHINE_LACKS`], and a skip for that lack
//! alone still passes, saying so.

/// Set, every skip fails (CI sets it).
pub const NO_SKIPS: &str = "SPPKIT_NO_SKIPS";

/// What this machine lacks, comma-separated, as CI reads it from the
/// machine: [`AVX512`], [`AVX2`], [`HUGE_PAGES`], [`SHARED_SCENES`].
pub const MACHINE_LACKS: &str = "SPPKIT_MACHINE_LACKS";

/// The processor has no AVX-512 (`avx512f` in /proc/cpuinfo).
pub const AVX512: &str = "avx512f";
/// The processor has no AVX2 and FMA.
pub const AVX2: &str = "avx2";
/// The kernel does not collapse memory into transparent huge pages on
/// request (`bench/huge_pages_available.py` probes it).
pub const HUGE_PAGES: &str = "huge-pages";
/// `../shared/scenes-ext`, the third-party scenes, is not beside the checkout.
pub const SHARED_SCENES: &str = "shared-scenes";

/// Says that a check cannot run here; fails instead where [`NO_SKIPS`] is set.
#[track_caller]
pub fn skip(reason: &str) {
    assert!(std::env::var_os(NO_SKIPS).is_none(), "a check that must run here did not ({NO_SKIPS} is set): {reason}");
    eprintln!("skipped: {reason}");
}

/// Says that a check cannot run because this machine lacks `lack`; fails
/// where [`NO_SKIPS`] is set unless [`MACHINE_LACKS`] names that lack.
#[track_caller]
pub fn skip_lacking(lack: &str, reason: &str) {
    if declared_lacking(lack, std::env::var(MACHINE_LACKS).ok().as_deref()) {
        eprintln!("skipped ({MACHINE_LACKS} names {lack}): {reason}");
    } else {
        skip(reason);
    }
}

fn declared_lacking(lack: &str, declared: Option<&str>) -> bool {
    declared.is_some_and(|list| list.split(',').any(|item| item.trim() == lack))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_a_lack_named_exactly_is_declared() {
        assert!(declared_lacking(AVX512, Some("avx512f,shared-scenes")));
        assert!(declared_lacking(SHARED_SCENES, Some("avx512f, shared-scenes")));
        assert!(!declared_lacking(AVX2, Some("avx512f")));
        assert!(!declared_lacking(AVX512, Some("")));
        assert!(!declared_lacking(AVX512, None));
    }
}
