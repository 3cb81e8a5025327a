//! camera.toml parsing, and every pose of a path that parses.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|text: &str| {
    if let Ok(path) = scene::cameras::CameraPath::parse(text) {
        let _ = path.check_frames(0..64);
    }
});
