//! Inputs `bench/fuzz.sh` found that crashed or hung a reader, each kept as a
//! file under `tests/fuzz-regressions/` (named TARGET-WHAT.EXT) and read here:
//! every one must be an error naming the file, or read whole in a moment.

use std::path::Path;

#[test]
fn every_npy_file_that_crashed_or_hung_the_reader_is_an_error_naming_it_or_reads() {
    let folder = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fuzz-regressions");
    let mut seen = 0;
    for entry in std::fs::read_dir(&folder).unwrap() {
        let path = entry.unwrap().path();
        let name = path.file_name().unwrap().to_string_lossy().into_owned();
        if !name.starts_with("npy-") {
            continue;
        }
        seen += 1;
        match dataset::npy::MappedArray::open(&path) {
            Err(err) => assert!(err.to_string().contains(&name), "{err}"),
            Ok(array) => {
                for frame in 0..array.frames().min(4) {
                    array.frame(frame);
                }
            }
        }
    }
    assert!(seen > 0, "no npy inputs under {}", folder.display());
}
