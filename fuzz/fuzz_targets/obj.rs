//! The OBJ loader on arbitrary bytes, beside an MTL library of the same bytes.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|bytes: &[u8]| {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("scene.obj");
    std::fs::write(&path, bytes).unwrap();
    std::fs::write(dir.path().join("scene.mtl"), bytes).unwrap();
    let _ = scene::Scene::load(&path);
});
