//! Inputs `bench/fuzz.sh` found that crashed a reader, each kept as a file
//! under `tests/fuzz-regressions/` (named TARGET-WHAT) and read here: every
//! one must be an error naming the file, never an abort or a panic.

use std::path::Path;

#[test]
fn every_frame_that_crashed_the_exr_reader_is_an_error_naming_it() {
    let folder = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fuzz-regressions");
    let mut seen = 0;
    for entry in std::fs::read_dir(&folder).unwrap() {
        let path = entry.unwrap().path();
        let name = path.file_name().unwrap().to_string_lossy().into_owned();
        if !name.starts_with("exr_frame-") {
            continue;
        }
        seen += 1;
        let err = frames::Frame::read(&path).err().unwrap_or_else(|| panic!("{name} reads as a frame"));
        assert!(err.to_string().contains(&name), "{err}");
    }
    assert!(seen > 0, "no exr_frame inputs under {}", folder.display());
}
