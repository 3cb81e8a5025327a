//! The npy reader (header, then every frame of an array it accepts).
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|bytes: &[u8]| {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("color.npy");
    std::fs::write(&path, bytes).unwrap();
    if let Ok(array) = dataset::npy::MappedArray::open(&path) {
        for frame in 0..array.frames().min(4) {
            let _ = array.frame(frame);
        }
    }
});
