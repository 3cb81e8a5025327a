//! Reading a user's files: only regular files, each bounded before a byte of
//! it is read, so that a path to `/dev/zero`, a FIFO or a runaway file fails
//! at once with the file named instead of hanging or filling memory.

use std::io::Read;
use std::path::Path;

use crate::{Error, io_error};

/// The largest text file read whole: configurations, manifests, camera paths,
/// MTL libraries, evaluation results.
pub const MAX_TEXT_BYTES: u64 = 64 << 20;

/// The size of `path`, refused unless it is a regular file of at most `limit`
/// bytes. The check looks at the file's metadata only, so it never blocks on
/// a FIFO or reads a device.
pub fn check_regular_file(path: &Path, limit: u64) -> Result<u64, Error> {
    let metadata = std::fs::metadata(path).map_err(io_error("read", path))?;
    if !metadata.is_file() {
        return Err(Error::NotRegular { path: path.to_path_buf() });
    }
    if metadata.len() > limit {
        return Err(Error::TooLarge { path: path.to_path_buf(), size: metadata.len(), limit });
    }
    Ok(metadata.len())
}

/// A regular file of at most `limit` bytes, whole.
pub fn read(path: &Path, limit: u64) -> Result<Vec<u8>, Error> {
    read_prefix(path, limit, limit)
}

/// The first `count` bytes at most of a regular file of at most `limit`
/// bytes: what a glTF buffer's `byteLength` declares, however long the file.
/// The file may have grown since it was checked; no more than `count` bytes
/// are read all the same.
pub fn read_prefix(path: &Path, count: u64, limit: u64) -> Result<Vec<u8>, Error> {
    let size = check_regular_file(path, limit)?;
    let file = std::fs::File::open(path).map_err(io_error("read", path))?;
    let mut bytes = Vec::with_capacity(size.min(count) as usize);
    file.take(count.min(limit)).read_to_end(&mut bytes).map_err(io_error("read", path))?;
    Ok(bytes)
}

/// A regular UTF-8 text file of at most [`MAX_TEXT_BYTES`], whole.
pub fn read_text(path: &Path) -> Result<String, Error> {
    String::from_utf8(read(path, MAX_TEXT_BYTES)?).map_err(|_| Error::NotText { path: path.to_path_buf() })
}

/// Bytes in a GiB, for the figures of memory messages.
pub const GIB: f64 = (1u64 << 30) as f64;

/// The memory the system says it can give without swapping (Linux's
/// `MemAvailable`), against which a read, a frame or a batch is bounded
/// before memory is spent on it; `None` where the system does not say.
pub fn available_memory_bytes() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = text.lines().find(|line| line.starts_with("MemAvailable:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib * 1024)
}

/// [`read_text`], or `None` where `path` does not exist.
pub fn read_text_if_exists(path: &Path) -> Result<Option<String>, Error> {
    match read_text(path) {
        Err(Error::Io { error, .. }) if error.kind() == std::io::ErrorKind::NotFound => Ok(None),
        other => other.map(Some),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn devices_fifos_and_folders_are_refused_without_reading_them() {
        let dir = tempfile::tempdir().unwrap();
        for special in [Path::new("/dev/zero"), Path::new("/dev/urandom"), dir.path()] {
            if special.exists() {
                let message = read_text(special).unwrap_err().to_string();
                assert!(message.contains("is not a regular file"), "{message}");
            }
        }
        #[cfg(unix)]
        {
            let fifo = dir.path().join("fifo");
            let made = std::process::Command::new("mkfifo").arg(&fifo).status().is_ok_and(|s| s.success());
            if made {
                assert!(read_text(&fifo).unwrap_err().to_string().contains("is not a regular file"));
            } else {
                testing::skip("the FIFO case: mkfifo is not available");
            }
        }
    }

    #[test]
    fn a_file_over_its_limit_is_refused_and_one_within_is_read_whole() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("camera.toml");
        std::fs::write(&path, vec![b'#'; 3 << 20]).unwrap();
        let message = read(&path, 2 << 20).unwrap_err().to_string();
        assert!(message.contains("is 3 MiB, more than the 2 MiB"), "{message}");
        assert_eq!(read(&path, 4 << 20).unwrap().len(), 3 << 20);
        assert_eq!(read_prefix(&path, 10, 4 << 20).unwrap().len(), 10);
    }

    #[test]
    fn text_that_is_not_utf8_is_refused_by_name() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("config.toml");
        std::fs::write(&path, [0xff, 0xfe, b'a']).unwrap();
        let message = read_text(&path).unwrap_err().to_string();
        assert!(message.contains("config.toml is not UTF-8 text"), "{message}");
        assert_eq!(read_text_if_exists(&dir.path().join("absent.toml")).unwrap(), None);
        assert!(read_text_if_exists(&path).is_err());
    }
}
