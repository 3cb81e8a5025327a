//! A data set's manifest.json, then the data set it describes (with arrays
//! of the same bytes).
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|bytes: &[u8]| {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("manifest.json"), bytes).unwrap();
    for name in ["color.npy", "albedo.npy", "normal.npy"] {
        std::fs::write(dir.path().join(name), bytes).unwrap();
    }
    let _ = dataset::Dataset::open(dir.path());
});
