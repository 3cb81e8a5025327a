//! The EXR frame reader on arbitrary bytes.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|bytes: &[u8]| {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("frame_00000.exr");
    std::fs::write(&path, bytes).unwrap();
    let _ = frames::Frame::read(&path);
});
