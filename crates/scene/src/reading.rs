//! Reading a scene's files: only regular files, each bounded before a byte of
//! it is read, so that a reference to `/dev/zero`, a FIFO or a runaway file
//! fails at once with the file named instead of hanging or filling memory.

use std::io::Read;
use std::path::{Component, Path};

use crate::SceneError;

/// The largest geometry file read: an OBJ, a glTF or GLB, a glTF buffer.
pub const MAX_GEOMETRY_BYTES: u64 = 8 << 30;
/// The largest texture file read.
pub const MAX_IMAGE_BYTES: u64 = 1 << 30;
/// The largest text file read: camera.toml, scene.toml, an MTL library.
pub const MAX_TEXT_BYTES: u64 = 64 << 20;

/// The size of `path`, refused unless it is a regular file of at most `limit`
/// bytes. The check looks at the file's metadata only, so it never blocks on
/// a FIFO or reads a device.
pub fn check_regular_file(path: &Path, limit: u64) -> Result<u64, SceneError> {
    let metadata = std::fs::metadata(path).map_err(|err| SceneError::io(path, err))?;
    if !metadata.is_file() {
        return Err(SceneError::invalid(
            path,
            "is not a regular file (a device, a FIFO or a folder); scenes read only regular files",
        ));
    }
    if metadata.len() > limit {
        return Err(SceneError::invalid(
            path,
            format!("is {} MiB, more than the {} MiB sppkit reads for such a file", metadata.len() >> 20, limit >> 20),
        ));
    }
    Ok(metadata.len())
}

/// A regular file of at most `limit` bytes, whole.
pub fn read_file(path: &Path, limit: u64) -> Result<Vec<u8>, SceneError> {
    read_prefix(path, limit, limit)
}

/// The first `count` bytes at most of a regular file of at most `limit`
/// bytes: what a glTF buffer's `byteLength` declares, however long the file.
pub fn read_prefix(path: &Path, count: u64, limit: u64) -> Result<Vec<u8>, SceneError> {
    let size = check_regular_file(path, limit)?;
    let file = std::fs::File::open(path).map_err(|err| SceneError::io(path, err))?;
    let mut bytes = Vec::with_capacity(size.min(count) as usize);
    file.take(count).read_to_end(&mut bytes).map_err(|err| SceneError::io(path, err))?;
    Ok(bytes)
}

pub fn read_text(path: &Path) -> Result<String, SceneError> {
    String::from_utf8(read_file(path, MAX_TEXT_BYTES)?).map_err(|_| SceneError::invalid(path, "is not UTF-8 text"))
}

/// Whether a file reference (an `mtllib`, a `map_Kd`, a glTF URI) reaches out
/// of the scene's folder; such references are allowed, and warned about.
pub fn leaves_folder(reference: &Path) -> bool {
    reference.components().any(|component| !matches!(component, Component::Normal(_) | Component::CurDir))
}

/// The warning for a file reference that leaves the scene's folder.
pub(crate) fn outside_warning(scene: &Path, reference: &str, file: &Path) -> String {
    format!(
        "{}: `{reference}` is outside the scene's folder ({}); it is read all the same",
        scene.display(),
        file.display()
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn devices_fifos_and_folders_are_refused_without_reading_them() {
        let dir = tempfile::tempdir().unwrap();
        for special in [Path::new("/dev/zero"), Path::new("/dev/urandom"), dir.path()] {
            if special.exists() {
                let message = read_file(special, MAX_TEXT_BYTES).unwrap_err().to_string();
                assert!(message.contains("is not a regular file"), "{message}");
            }
        }
        #[cfg(unix)]
        {
            let fifo = dir.path().join("fifo");
            let made = std::process::Command::new("mkfifo").arg(&fifo).status().is_ok_and(|s| s.success());
            if made {
                assert!(read_file(&fifo, MAX_TEXT_BYTES).unwrap_err().to_string().contains("is not a regular file"));
            } else {
                eprintln!("skipped the FIFO case: mkfifo is not available");
            }
        }
    }

    #[test]
    fn a_file_over_its_limit_is_refused_and_one_within_is_read_whole() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("camera.toml");
        std::fs::write(&path, vec![b'#'; 3 << 20]).unwrap();
        let message = read_file(&path, 2 << 20).unwrap_err().to_string();
        assert!(message.contains("is 3 MiB, more than the 2 MiB"), "{message}");
        assert_eq!(read_file(&path, 4 << 20).unwrap().len(), 3 << 20);
    }

    #[test]
    fn references_out_of_the_folder_are_recognised() {
        assert!(leaves_folder(Path::new("../shared/wood.png")));
        assert!(leaves_folder(Path::new("/etc/passwd")));
        assert!(leaves_folder(Path::new("textures/../../x.png")));
        assert!(!leaves_folder(Path::new("textures/wood.png")));
        assert!(!leaves_folder(Path::new("./wood.png")));
    }
}
