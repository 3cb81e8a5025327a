//! The glTF loader on arbitrary bytes, as a .glb where they start like one.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|bytes: &[u8]| {
    let dir = tempfile::tempdir().unwrap();
    let name = if bytes.starts_with(b"glTF") { "scene.glb" } else { "scene.gltf" };
    let path = dir.path().join(name);
    std::fs::write(&path, bytes).unwrap();
    let _ = scene::Scene::load(&path);
});
