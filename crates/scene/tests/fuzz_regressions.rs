//! Inputs `bench/fuzz.sh` found that crashed a loader, each kept as a file
//! under `tests/fuzz-regressions/` (named TARGET-WHAT.EXT) and loaded here:
//! every one must be an error naming the file, or load with a warning about
//! what it got wrong (a texture that cannot be read is ignored); never an
//! abort or a panic.

use std::path::Path;

#[test]
fn every_scene_file_that_crashed_a_loader_is_an_error_or_a_warning_naming_it() {
    let folder = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fuzz-regressions");
    let mut seen = 0;
    for entry in std::fs::read_dir(&folder).unwrap() {
        let path = entry.unwrap().path();
        let name = path.file_name().unwrap().to_string_lossy().into_owned();
        seen += 1;
        match scene::Scene::load(&path) {
            Err(err) => assert!(err.to_string().contains(&name), "{err}"),
            Ok(scene) => assert!(!scene.warnings.is_empty(), "{name} loads without a warning"),
        }
    }
    assert!(seen > 0, "no inputs under {}", folder.display());
}
