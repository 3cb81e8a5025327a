//! The one way sppkit writes a user's files, and reads them ([`read`], bounded).
//!
//! Every file and folder is written under a temporary name beside its final
//! one (`NAME.partial.EXT`), flushed to disk, renamed into place, and its
//! folder flushed after the rename, so a kill or a power loss leaves the old
//! version or the new one under the final name, never a half-written or empty
//! file. A temporary is removed on every error path (when its guard drops).
//! A folder that is replaced whole is swapped in one step where the system
//! can (`renameat2(RENAME_EXCHANGE)`), else renamed aside first and recovered
//! from on the next start. Output folders are locked so that two processes
//! never write into one.
//!
//! Built with the `fault-injection` feature (the kill tests do; no release
//! build does), `SPPKIT_ABORT_BEFORE_STEP=N` aborts the process (no
//! destructors run, as under kill -9) just before its Nth filesystem step here.

use std::fs::{File, OpenOptions};
use std::io::{Read, Write};
use std::path::{Path, PathBuf};
#[cfg(feature = "fault-injection")]
use std::sync::OnceLock;
#[cfg(feature = "fault-injection")]
use std::sync::atomic::{AtomicUsize, Ordering};

mod reading;
pub use reading::{
    GIB, MAX_TEXT_BYTES, available_memory_bytes, check_regular_file, read, read_prefix, read_text, read_text_if_exists,
};

/// An environment variable that makes the process abort before its Nth step,
/// in builds with the `fault-injection` feature.
#[cfg(feature = "fault-injection")]
pub const ABORT_BEFORE_STEP: &str = "SPPKIT_ABORT_BEFORE_STEP";

#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error("cannot {action} {}: {error}", path.display())]
    Io { action: &'static str, path: PathBuf, error: std::io::Error },
    #[error("{} is a file, not a folder", path.display())]
    NotAFolder { path: PathBuf },
    #[error("{} is not a regular file (a device, a FIFO or a folder); sppkit reads only regular files", path.display())]
    NotRegular { path: PathBuf },
    #[error("{} is {} MiB, more than the {} MiB sppkit reads for such a file", path.display(), size >> 20, limit >> 20)]
    TooLarge { path: PathBuf, size: u64, limit: u64 },
    #[error("{} is not UTF-8 text", path.display())]
    NotText { path: PathBuf },
    #[error("{} is in use by process {pid} (it holds {}); wait for it to finish", folder.display(), lock.display())]
    InUse { folder: PathBuf, lock: PathBuf, pid: String },
    #[error("{} is being written by another process; wait for it to finish", path.display())]
    BeingWritten { path: PathBuf },
    #[error(
        "{} is {what}, not a regular file; sppkit replaces only regular files (choose another path)",
        path.display()
    )]
    NotReplaceable { path: PathBuf, what: &'static str },
    #[error("{} is a symbolic link that leads to no folder (a loop, or its target is missing)", path.display())]
    BrokenLink { path: PathBuf },
}

impl Error {
    /// The file or folder the error is about.
    pub fn path(&self) -> &Path {
        match self {
            Self::Io { path, .. }
            | Self::NotAFolder { path }
            | Self::NotRegular { path }
            | Self::TooLarge { path, .. }
            | Self::NotText { path }
            | Self::BeingWritten { path }
            | Self::NotReplaceable { path, .. }
            | Self::BrokenLink { path } => path,
            Self::InUse { folder, .. } => folder,
        }
    }
}

fn io_error(action: &'static str, path: &Path) -> impl FnOnce(std::io::Error) -> Error {
    let path = path.to_path_buf();
    move |error| Error::Io { action, path, error }
}

/// Writes `bytes` to `path`, atomically and durably.
pub fn write(path: &Path, bytes: impl AsRef<[u8]>) -> Result<(), Error> {
    let staged = StagedFile::new(path)?;
    std::fs::write(staged.path(), bytes).map_err(io_error("write", path))?;
    staged.commit()
}

/// Refuses a `target` that exists and is not a regular file: a symbolic link
/// (the rename would replace the link, not what it points to), a folder, a
/// FIFO, a socket or a device node.
fn check_replaceable(target: &Path) -> Result<(), Error> {
    let Ok(metadata) = target.symlink_metadata() else { return Ok(()) };
    let file_type = metadata.file_type();
    let what = if file_type.is_file() {
        return Ok(());
    } else if file_type.is_symlink() {
        "a symbolic link"
    } else if file_type.is_dir() {
        "a folder"
    } else {
        "a FIFO, socket or device"
    };
    Err(Error::NotReplaceable { path: target.to_path_buf(), what })
}

/// The temporary name beside `path`: `.partial` goes before the extension, so
/// that writers that choose a format by extension still see it.
pub fn partial_path(path: &Path) -> PathBuf {
    let stem = path.file_stem().unwrap_or_default();
    let mut name = stem.to_os_string();
    name.push(".partial");
    if let Some(extension) = path.extension() {
        name.push(".");
        name.push(extension);
    }
    path.with_file_name(name)
}

/// The name an old folder is renamed to while a new one replaces it, where the
/// system cannot exchange the two in one step.
fn aside_path(folder: &Path) -> PathBuf {
    let mut name = folder.file_name().unwrap_or_default().to_os_string();
    name.push(".replaced");
    folder.with_file_name(name)
}

/// `.NAME.lock` beside `folder`, or `.NAME.PART.lock` for a part of it.
fn lock_path(folder: &Path, part: Option<&str>) -> PathBuf {
    let mut name = std::ffi::OsString::from(".");
    name.push(folder.file_name().unwrap_or_default());
    if let Some(part) = part {
        name.push(".");
        name.push(part);
    }
    name.push(".lock");
    folder.with_file_name(name)
}

/// A file being written under its temporary name; [`StagedFile::commit`] puts
/// it in place, dropping it uncommitted removes it.
/// The temporary is claimed with an advisory lock while it is written, so two
/// processes writing one file (two overlapping renders) never interleave: the
/// second is refused while the first writes, and replaces the file whole after.
#[derive(Debug)]
pub struct StagedFile {
    target: PathBuf,
    partial: PathBuf,
    _claim: File,
    committed: bool,
}

impl StagedFile {
    /// Empties a temporary left by a killed run, if any; refuses one that
    /// another process is writing, and a target that is not a regular file
    /// (a rename would replace a symlink, a FIFO or a device node with a file).
    pub fn new(target: &Path) -> Result<Self, Error> {
        check_replaceable(target)?;
        let partial = partial_path(target);
        let claim = OpenOptions::new()
            .write(true)
            .create(true)
            .truncate(false)
            .open(&partial)
            .map_err(io_error("write", target))?;
        match claim.try_lock() {
            Ok(()) => {}
            Err(std::fs::TryLockError::WouldBlock) => return Err(Error::BeingWritten { path: target.to_path_buf() }),
            Err(std::fs::TryLockError::Error(error)) => return Err(Error::Io { action: "lock", path: partial, error }),
        }
        claim.set_len(0).map_err(io_error("write", target))?;
        Ok(Self { target: target.to_path_buf(), partial, _claim: claim, committed: false })
    }

    /// Where the writer writes.
    pub fn path(&self) -> &Path {
        &self.partial
    }

    pub fn commit(mut self) -> Result<(), Error> {
        sync_file(&self.partial)?;
        step("rename", &self.partial);
        std::fs::rename(&self.partial, &self.target).map_err(io_error("write", &self.target))?;
        self.committed = true;
        sync_parent(&self.target)
    }
}

impl Drop for StagedFile {
    fn drop(&mut self) {
        if !self.committed {
            let _ = std::fs::remove_file(&self.partial);
        }
    }
}

/// A folder being built under its temporary name, to replace `target` whole.
/// It holds `target`'s lock from creation to commit or drop.
#[derive(Debug)]
pub struct StagedFolder {
    target: PathBuf,
    partial: PathBuf,
    committed: bool,
    _lock: FolderLock,
}

impl StagedFolder {
    /// Locks `target`, recovers from a replacement a kill interrupted, and
    /// creates an empty temporary folder (removing one a killed run left).
    pub fn new(target: &Path) -> Result<Self, Error> {
        let lock = lock(target)?;
        recover_aside(target)?;
        let partial = partial_path(target);
        if partial.symlink_metadata().is_ok() {
            step("remove the leftover", &partial);
            std::fs::remove_dir_all(&partial).map_err(io_error("remove the leftover", &partial))?;
        }
        step("create", &partial);
        std::fs::create_dir_all(&partial).map_err(io_error("create", &partial))?;
        Ok(Self { target: target.to_path_buf(), partial, committed: false, _lock: lock })
    }

    pub fn path(&self) -> &Path {
        &self.partial
    }

    /// Flushes every file, then puts the folder in place of `target`.
    pub fn commit(mut self) -> Result<(), Error> {
        sync_tree(&self.partial)?;
        if self.target.symlink_metadata().is_err() {
            step("rename", &self.partial);
            std::fs::rename(&self.partial, &self.target).map_err(io_error("write", &self.target))?;
            self.committed = true;
            return sync_parent(&self.target);
        }
        if exchange(&self.partial, &self.target).is_ok() {
            self.committed = true;
            sync_parent(&self.target)?;
            step("remove the old", &self.partial);
            return std::fs::remove_dir_all(&self.partial).map_err(io_error("remove the old", &self.partial));
        }
        let aside = aside_path(&self.target);
        step("rename aside", &self.target);
        std::fs::rename(&self.target, &aside).map_err(io_error("rename aside", &self.target))?;
        step("rename", &self.partial);
        std::fs::rename(&self.partial, &self.target).map_err(io_error("write", &self.target))?;
        self.committed = true;
        sync_parent(&self.target)?;
        step("remove the old", &aside);
        std::fs::remove_dir_all(&aside).map_err(io_error("remove the old", &aside))
    }
}

impl Drop for StagedFolder {
    fn drop(&mut self) {
        if !self.committed {
            let _ = std::fs::remove_dir_all(&self.partial);
        }
    }
}

/// Swaps two paths in one step, where the system can.
#[cfg(any(target_os = "linux", target_os = "android", target_vendor = "apple"))]
fn exchange(a: &Path, b: &Path) -> Result<(), std::io::Error> {
    use rustix::fs::{CWD, RenameFlags, renameat_with};
    step("exchange", a);
    renameat_with(CWD, a, CWD, b, RenameFlags::EXCHANGE).map_err(std::io::Error::from)
}

#[cfg(not(any(target_os = "linux", target_os = "android", target_vendor = "apple")))]
fn exchange(_: &Path, _: &Path) -> Result<(), std::io::Error> {
    Err(std::io::ErrorKind::Unsupported.into())
}

/// Finishes or undoes a replacement that a kill interrupted between renaming
/// the old folder aside and renaming the new one in. The new one is renamed
/// in only after the old one is aside, so where both exist the target is new.
fn recover_aside(target: &Path) -> Result<(), Error> {
    let aside = aside_path(target);
    if aside.symlink_metadata().is_err() {
        return Ok(());
    }
    if target.symlink_metadata().is_ok() {
        step("remove the old", &aside);
        std::fs::remove_dir_all(&aside).map_err(io_error("remove the old", &aside))
    } else {
        step("restore", &aside);
        std::fs::rename(&aside, target).map_err(io_error("restore", target))?;
        sync_parent(target)
    }
}

/// An advisory lock on an output folder, released when dropped. The lock file
/// (`.NAME.lock` beside the folder, holding the owner's process id) is
/// removed by its last holder, while it still holds it, so lock files do not
/// pile up beside a folder. No process waits on a lock (they are tried, not
/// waited for), and one that locks a file just removed sees that the path no
/// longer names it and locks afresh, so two processes never both hold one.
#[derive(Debug)]
pub struct FolderLock {
    file: File,
    path: PathBuf,
}

impl Drop for FolderLock {
    fn drop(&mut self) {
        // A shared lock's other holders keep the file: only a holder that can
        // make its lock exclusive is the last one.
        if self.file.try_lock().is_ok() && same_file(&self.file, &self.path) {
            let _ = std::fs::remove_file(&self.path);
        }
    }
}

/// Whether `path` still names the open `file` (it was not removed and made anew).
fn same_file(file: &File, path: &Path) -> bool {
    #[cfg(unix)]
    {
        use std::os::unix::fs::MetadataExt;
        match (file.metadata(), std::fs::metadata(path)) {
            (Ok(open), Ok(named)) => (open.dev(), open.ino()) == (named.dev(), named.ino()),
            _ => false,
        }
    }
    #[cfg(not(unix))]
    {
        let _ = (file, path);
        true
    }
}

/// Locks `folder` (which need not exist yet) for this process, or says which
/// process holds it.
pub fn lock(folder: &Path) -> Result<FolderLock, Error> {
    lock_file(folder, None, Access::Exclusive)
}

/// Locks one part of `folder` (a frame range) for this process, and the
/// folder itself shared with the processes that write its other parts: two
/// renders of disjoint frame ranges into one folder (the shards of a cluster
/// job) run together, while a second render of the same range, or any
/// process that locks the whole folder, is refused.
pub fn lock_part(folder: &Path, part: &str) -> Result<[FolderLock; 2], Error> {
    Ok([lock_file(folder, None, Access::Shared)?, lock_file(folder, Some(part), Access::Exclusive)?])
}

/// Locks frames `frames` of `folder` ([`lock_part`] on `frames-A-B`), and
/// refuses where another process holds a range that overlaps it: two renders
/// of overlapping ranges with other settings would each replace the other's
/// frames. (Two that lock at once may both be refused; neither loses a frame.)
pub fn lock_frames(folder: &Path, frames: std::ops::Range<u32>) -> Result<[FolderLock; 2], Error> {
    let part = |range: &std::ops::Range<u32>| format!("frames-{}-{}", range.start, range.end);
    let locks = lock_part(folder, &part(&frames))?;
    let own = lock_path(folder, Some(&part(&frames)));
    let prefix = format!(".{}.frames-", folder.file_name().unwrap_or_default().to_string_lossy());
    let beside = own.parent().filter(|parent| !parent.as_os_str().is_empty()).unwrap_or(Path::new("."));
    for entry in std::fs::read_dir(beside).map_err(io_error("read", beside))?.flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        let Some((start, end)) = name
            .strip_prefix(&prefix)
            .and_then(|rest| rest.strip_suffix(".lock"))
            .and_then(|rest| rest.split_once('-'))
            .and_then(|(start, end)| Some((start.parse::<u32>().ok()?, end.parse::<u32>().ok()?)))
        else {
            continue;
        };
        let other = start..end;
        if other != frames && other.start < frames.end && frames.start < other.end {
            // Held by a running render: refused; free: a finished one's, let go at once.
            lock_file(folder, Some(&part(&other)), Access::Exclusive)?;
        }
    }
    Ok(locks)
}

#[derive(Clone, Copy)]
enum Access {
    Exclusive,
    Shared,
}

fn lock_file(folder: &Path, part: Option<&str>, access: Access) -> Result<FolderLock, Error> {
    match folder.metadata() {
        Ok(metadata) if !metadata.is_dir() => return Err(Error::NotAFolder { path: folder.to_path_buf() }),
        Err(_) if folder.symlink_metadata().is_ok_and(|link| link.file_type().is_symlink()) => {
            return Err(Error::BrokenLink { path: folder.to_path_buf() });
        }
        _ => {}
    }
    let path = lock_path(folder, part);
    if let Some(parent) = path.parent().filter(|parent| !parent.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent).map_err(io_error("create", parent))?;
    }
    let (mut file, locked) = loop {
        let file = OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(&path)
            .map_err(io_error("open the lock file", &path))?;
        let locked = match access {
            Access::Exclusive => file.try_lock(),
            Access::Shared => file.try_lock_shared(),
        };
        // Locked, but its last holder removed it in between: lock the new one.
        if locked.is_err() || same_file(&file, &path) {
            break (file, locked);
        }
    };
    match locked {
        Ok(()) => {
            file.set_len(0).map_err(io_error("write", &path))?;
            file.write_all(std::process::id().to_string().as_bytes()).map_err(io_error("write", &path))?;
            Ok(FolderLock { file, path })
        }
        Err(std::fs::TryLockError::WouldBlock) => {
            let mut pid = String::new();
            let _ = file.read_to_string(&mut pid);
            let pid = if pid.trim().is_empty() { "unknown".to_string() } else { pid.trim().to_string() };
            Err(Error::InUse { folder: folder.to_path_buf(), lock: path, pid })
        }
        Err(std::fs::TryLockError::Error(error)) => Err(Error::Io { action: "lock", path, error }),
    }
}

fn sync_file(path: &Path) -> Result<(), Error> {
    step("sync", path);
    File::open(path).and_then(|file| file.sync_all()).map_err(io_error("flush", path))
}

fn sync_parent(path: &Path) -> Result<(), Error> {
    let parent = path.parent().filter(|parent| !parent.as_os_str().is_empty()).unwrap_or(Path::new("."));
    sync_file(parent)
}

/// Flushes every file under `folder`, then the folders themselves.
fn sync_tree(folder: &Path) -> Result<(), Error> {
    for entry in std::fs::read_dir(folder).map_err(io_error("read", folder))? {
        let entry = entry.map_err(io_error("read", folder))?;
        let kind = entry.file_type().map_err(io_error("read", &entry.path()))?;
        if kind.is_dir() {
            sync_tree(&entry.path())?;
        } else if kind.is_file() {
            sync_file(&entry.path())?;
        }
    }
    sync_file(folder)
}

#[cfg(feature = "fault-injection")]
fn abort_before_step() -> Option<usize> {
    static STEP: OnceLock<Option<usize>> = OnceLock::new();
    *STEP.get_or_init(|| std::env::var(ABORT_BEFORE_STEP).ok()?.parse().ok())
}

/// Marks a filesystem step: traced in this crate's tests, counted and
/// aborted before where fault injection asks.
fn step(name: &str, path: &Path) {
    #[cfg(test)]
    TRACE.with(|trace| trace.borrow_mut().push(format!("{name} {}", path.file_name().unwrap_or_default().display())));
    #[cfg(feature = "fault-injection")]
    {
        static STEPS: AtomicUsize = AtomicUsize::new(0);
        let number = STEPS.fetch_add(1, Ordering::Relaxed) + 1;
        if abort_before_step() == Some(number) {
            eprintln!("{ABORT_BEFORE_STEP}: aborting before step {number}: {name} {}", path.display());
            std::process::abort();
        }
    }
    #[cfg(not(any(test, feature = "fault-injection")))]
    let _ = (name, path);
}

#[cfg(test)]
thread_local! {
    static TRACE: std::cell::RefCell<Vec<String>> = const { std::cell::RefCell::new(Vec::new()) };
}

#[cfg(test)]
mod tests {
    use std::os::unix::fs::FileTypeExt;

    use super::*;

    /// Overlapping frame ranges of one folder exclude each other; disjoint
    /// ones, and a range whose render has finished, do not.
    #[test]
    fn overlapping_frame_ranges_are_refused_while_held() {
        let dir = tempfile::tempdir().unwrap();
        let folder = dir.path().join("frames");
        let first = lock_frames(&folder, 0..8).unwrap();
        let overlapping = lock_frames(&folder, 2..6).unwrap_err().to_string();
        assert!(overlapping.contains("in use by process") && overlapping.contains("frames-0-8"), "{overlapping}");
        let disjoint = lock_frames(&folder, 8..10).unwrap();
        drop(first);
        let after = lock_frames(&folder, 2..6).unwrap();
        drop((disjoint, after));
    }

    fn traced(work: impl FnOnce()) -> Vec<String> {
        TRACE.with(|trace| trace.borrow_mut().clear());
        work();
        TRACE.with(|trace| trace.take())
    }

    #[test]
    fn a_target_that_is_not_a_regular_file_is_never_replaced() {
        let dir = tempfile::tempdir().unwrap();
        let users = dir.path().join("users.txt");
        std::fs::write(&users, "mine").unwrap();
        let link = dir.path().join("link");
        std::os::unix::fs::symlink(&users, &link).unwrap();
        let folder = dir.path().join("folder");
        std::fs::create_dir(&folder).unwrap();
        let fifo = dir.path().join("fifo");
        assert!(std::process::Command::new("mkfifo").arg(&fifo).status().unwrap().success());
        for (target, what) in [
            (&link, "a symbolic link"),
            (&folder, "a folder"),
            (&fifo, "a FIFO"),
            (&PathBuf::from("/dev/null"), "device"),
        ] {
            let err = write(target, "new").unwrap_err();
            assert!(matches!(err, Error::NotReplaceable { .. }), "{err}");
            assert!(err.to_string().contains(what) && err.to_string().contains(&target.display().to_string()), "{err}");
            assert!(!partial_path(target).exists(), "no temporary left beside {}", target.display());
        }
        assert!(link.symlink_metadata().unwrap().file_type().is_symlink());
        assert_eq!(std::fs::read_to_string(&users).unwrap(), "mine");
        assert!(Path::new("/dev/null").symlink_metadata().unwrap().file_type().is_char_device());
        // A regular file is replaced, as before.
        write(&users, "new").unwrap();
        assert_eq!(std::fs::read_to_string(&users).unwrap(), "new");
    }

    #[test]
    fn partial_names_keep_the_extension() {
        assert_eq!(partial_path(Path::new("a/frame_00001.exr")), Path::new("a/frame_00001.partial.exr"));
        assert_eq!(partial_path(Path::new("a/latest")), Path::new("a/latest.partial"));
        assert_eq!(partial_path(Path::new("ds")), Path::new("ds.partial"));
    }

    #[test]
    fn a_file_is_flushed_before_its_rename_and_its_folder_after() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("notes.txt");
        let trace = traced(|| write(&path, "one").unwrap());
        assert_eq!(
            trace,
            [
                "sync notes.partial.txt",
                "rename notes.partial.txt",
                &format!("sync {}", dir.path().file_name().unwrap().display())
            ]
        );
        assert_eq!(std::fs::read_to_string(&path).unwrap(), "one");
        write(&path, "two").unwrap();
        assert_eq!(std::fs::read_to_string(&path).unwrap(), "two");
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
    }

    #[test]
    fn an_uncommitted_file_leaves_nothing_and_the_old_one_untouched() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.png");
        write(&path, "old").unwrap();
        let staged = StagedFile::new(&path).unwrap();
        std::fs::write(staged.path(), "half").unwrap();
        drop(staged);
        assert_eq!(std::fs::read_to_string(&path).unwrap(), "old");
        assert!(!partial_path(&path).exists());
    }

    #[test]
    fn a_leftover_temporary_is_removed_before_writing() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("latest");
        std::fs::write(partial_path(&path), "from a killed run").unwrap();
        write(&path, "new").unwrap();
        assert_eq!(std::fs::read_to_string(&path).unwrap(), "new");
        assert!(!partial_path(&path).exists());
    }

    #[test]
    fn a_file_being_written_is_refused_to_a_second_writer_and_replaced_whole_after() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("frame_00003.exr");
        let first = StagedFile::new(&path).unwrap();
        std::fs::write(first.path(), "first").unwrap();
        let message = StagedFile::new(&path).unwrap_err().to_string();
        assert!(message.contains("frame_00003.exr is being written by another process"), "{message}");
        first.commit().unwrap();
        write(&path, "second").unwrap();
        assert_eq!(std::fs::read_to_string(&path).unwrap(), "second");
    }

    #[test]
    fn parts_of_a_folder_lock_apart_and_the_whole_folder_excludes_them() {
        let dir = tempfile::tempdir().unwrap();
        let folder = dir.path().join("frames");
        let first = lock_part(&folder, "frames-0-10").unwrap();
        let _second = lock_part(&folder, "frames-10-20").unwrap();
        let message = lock_part(&folder, "frames-0-10").unwrap_err().to_string();
        assert!(message.contains(".frames.frames-0-10.lock"), "{message}");
        assert!(lock(&folder).is_err(), "the whole folder waits for its parts");
        drop(first);
        lock_part(&folder, "frames-0-10").unwrap();
        drop(_second);
        let whole = lock(&folder).unwrap();
        assert!(lock_part(&folder, "frames-20-30").is_err(), "parts wait for the whole folder");
        drop(whole);
    }

    /// The last holder removes the lock file; a shared holder leaves it to
    /// the others still holding it.
    #[test]
    fn lock_files_are_removed_by_their_last_holder() {
        let dir = tempfile::tempdir().unwrap();
        let folder = dir.path().join("frames");
        let locks = |dir: &Path| -> Vec<String> {
            let mut names: Vec<String> = std::fs::read_dir(dir)
                .unwrap()
                .map(|entry| entry.unwrap().file_name().to_string_lossy().into_owned())
                .filter(|name| name.ends_with(".lock"))
                .collect();
            names.sort();
            names
        };
        let first = lock_part(&folder, "frames-0-10").unwrap();
        let second = lock_part(&folder, "frames-10-20").unwrap();
        assert_eq!(locks(dir.path()), [".frames.frames-0-10.lock", ".frames.frames-10-20.lock", ".frames.lock"]);
        drop(first);
        assert_eq!(locks(dir.path()), [".frames.frames-10-20.lock", ".frames.lock"], "the other part still holds");
        assert!(lock(&folder).is_err(), "and still excludes the whole folder");
        drop(second);
        assert!(locks(dir.path()).is_empty());
        for _ in 0..3 {
            drop(lock_frames(&folder, 0..8).unwrap());
        }
        assert!(locks(dir.path()).is_empty(), "no lock files pile up");
        let whole = lock(&folder).unwrap();
        assert!(lock(&folder).is_err());
        drop(whole);
    }

    #[test]
    fn a_folder_is_flushed_whole_then_swapped_in() {
        let dir = tempfile::tempdir().unwrap();
        let target = dir.path().join("ds");
        let staged = StagedFolder::new(&target).unwrap();
        std::fs::write(staged.path().join("a.npy"), "first").unwrap();
        staged.commit().unwrap();

        let staged = StagedFolder::new(&target).unwrap();
        std::fs::write(staged.path().join("a.npy"), "second").unwrap();
        let trace = traced(|| staged.commit().unwrap());
        assert_eq!(trace[..3], ["sync a.npy", "sync ds.partial", "exchange ds.partial"]);
        assert_eq!(trace.last().unwrap(), "remove the old ds.partial");
        assert_eq!(std::fs::read_to_string(target.join("a.npy")).unwrap(), "second");
        assert!(!partial_path(&target).exists());
    }

    #[test]
    fn a_dropped_folder_leaves_the_old_one() {
        let dir = tempfile::tempdir().unwrap();
        let target = dir.path().join("ds");
        std::fs::create_dir(&target).unwrap();
        std::fs::write(target.join("a.npy"), "old").unwrap();
        let staged = StagedFolder::new(&target).unwrap();
        std::fs::write(staged.path().join("a.npy"), "new").unwrap();
        drop(staged);
        assert_eq!(std::fs::read_to_string(target.join("a.npy")).unwrap(), "old");
        assert!(!partial_path(&target).exists());
    }

    #[test]
    fn a_replacement_killed_with_the_old_folder_aside_is_undone() {
        let dir = tempfile::tempdir().unwrap();
        let target = dir.path().join("ds");
        std::fs::create_dir(aside_path(&target)).unwrap();
        std::fs::write(aside_path(&target).join("a.npy"), "old").unwrap();
        drop(StagedFolder::new(&target).unwrap());
        assert_eq!(std::fs::read_to_string(target.join("a.npy")).unwrap(), "old");
        assert!(!aside_path(&target).exists());
    }

    #[test]
    fn a_replacement_killed_after_the_new_folder_went_in_is_finished() {
        let dir = tempfile::tempdir().unwrap();
        let target = dir.path().join("ds");
        for (folder, text) in [(target.clone(), "new"), (aside_path(&target), "old")] {
            std::fs::create_dir(&folder).unwrap();
            std::fs::write(folder.join("a.npy"), text).unwrap();
        }
        drop(StagedFolder::new(&target).unwrap());
        assert_eq!(std::fs::read_to_string(target.join("a.npy")).unwrap(), "new");
        assert!(!aside_path(&target).exists());
    }

    #[cfg(unix)]
    #[test]
    fn an_output_folder_that_is_a_link_to_nothing_is_refused_as_such() {
        let dir = tempfile::tempdir().unwrap();
        let (a, b) = (dir.path().join("a"), dir.path().join("b"));
        std::os::unix::fs::symlink(&b, &a).unwrap();
        let missing = lock(&a).unwrap_err().to_string();
        assert!(missing.contains("a symbolic link that leads to no folder"), "{missing}");
        std::os::unix::fs::symlink(&a, &b).unwrap();
        let looping = lock(&a).unwrap_err().to_string();
        assert!(looping.contains("a symbolic link that leads to no folder (a loop"), "{looping}");
    }

    #[test]
    fn a_locked_folder_names_its_process() {
        let dir = tempfile::tempdir().unwrap();
        let folder = dir.path().join("frames");
        let held = lock(&folder).unwrap();
        let message = lock(&folder).unwrap_err().to_string();
        assert!(message.contains(&format!("is in use by process {}", std::process::id())), "{message}");
        assert!(StagedFolder::new(&folder).is_err());
        drop(held);
        lock(&folder).unwrap();
        let file = dir.path().join("notes.txt");
        std::fs::write(&file, "mine").unwrap();
        assert_eq!(lock(&file).unwrap_err().to_string(), format!("{} is a file, not a folder", file.display()));
        assert!(StagedFolder::new(&file).is_err());
        assert_eq!(std::fs::read_to_string(&file).unwrap(), "mine");
    }

    #[test]
    fn an_io_error_is_said_once() {
        let dir = tempfile::tempdir().unwrap();
        let error = write(&dir.path().join("missing/notes.txt"), "x").unwrap_err();
        let message = error.to_string();
        assert!(message.starts_with("cannot write ") && message.contains("notes.txt"), "{message}");
        assert!(std::error::Error::source(&error).is_none());
    }
}
