//! Intel Open Image Denoise (OIDN) 2.x, loaded at run time.
//!
//! sppkit links no OIDN: a build needs nothing outside crates.io, and one
//! binary runs with or without OIDN installed. [`Oidn::load`] opens the
//! library a caller names (Debian's, an official release's, or the one PyPI's
//! `pyoidn` wheel ships), binds the dozen C functions of OIDN's API that its
//! ray-tracing filter needs, and creates a CPU device.
//!
//! [`Oidn::denoise`] runs the "RT" filter on one HDR frame with albedo and
//! normal guides: the settings a renderer's user gives OIDN for final frames.
//! [`prefilter_dataset`] runs it over a data set's frames.

mod sequence;

pub use sequence::{DenoisedSequence, RECORD, prefilter_dataset};

use std::ffi::{CStr, CString, c_char, c_int, c_void};
use std::path::{Path, PathBuf};

/// The file name the system loader finds an installed OIDN 2.x by.
pub const LIBRARY_NAME: &str = "libOpenImageDenoise.so.2";

#[derive(Debug, thiserror::Error)]
pub enum OidnError {
    #[error("{path}: cannot load Open Image Denoise: {message}")]
    Load { path: PathBuf, message: String },
    #[error("{path}: Open Image Denoise {version} is too old: sppkit needs 2.0 or later")]
    TooOld { path: PathBuf, version: String },
    #[error("Open Image Denoise ({path}) failed: {message}")]
    Failed { path: PathBuf, message: String },
    #[error("Open Image Denoise: {0}")]
    Invalid(String),
    #[error(transparent)]
    Dataset(#[from] dataset::DatasetError),
    #[error(transparent)]
    Files(#[from] files::Error),
}

/// OIDN's quality settings (its `OIDNQuality`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Quality {
    Fast,
    Balanced,
    High,
}

impl Quality {
    fn code(self) -> c_int {
        match self {
            Quality::Fast => 4,
            Quality::Balanced => 5,
            Quality::High => 6,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Quality::Fast => "fast",
            Quality::Balanced => "balanced",
            Quality::High => "high",
        }
    }
}

/// How OIDN is asked to denoise a frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Settings {
    pub quality: Quality,
    /// The albedo and normal come from a render of their own with many
    /// samples (noise-free), not from the noisy render's samples.
    pub clean_guides: bool,
}

/// One frame: linear radiance, albedo and world-space normal, each
/// `width * height * 3` floats, row-major RGB.
pub struct Frame<'a> {
    pub width: usize,
    pub height: usize,
    pub color: &'a [f32],
    pub albedo: &'a [f32],
    pub normal: &'a [f32],
}

type Handle = *mut c_void;
const DEVICE_TYPE_CPU: c_int = 1;
const FORMAT_FLOAT3: c_int = 3;
const FLOAT3_BYTES: usize = 12;

/// The C functions used, resolved once.
struct Api {
    new_device: unsafe extern "C" fn(c_int) -> Handle,
    commit_device: unsafe extern "C" fn(Handle),
    release_device: unsafe extern "C" fn(Handle),
    get_device_int: unsafe extern "C" fn(Handle, *const c_char) -> c_int,
    get_device_error: unsafe extern "C" fn(Handle, *mut *const c_char) -> c_int,
    new_filter: unsafe extern "C" fn(Handle, *const c_char) -> Handle,
    set_shared_filter_image:
        unsafe extern "C" fn(Handle, *const c_char, *mut c_void, c_int, usize, usize, usize, usize, usize),
    set_filter_bool: unsafe extern "C" fn(Handle, *const c_char, bool),
    set_filter_int: unsafe extern "C" fn(Handle, *const c_char, c_int),
    commit_filter: unsafe extern "C" fn(Handle),
    execute_filter: unsafe extern "C" fn(Handle),
    release_filter: unsafe extern "C" fn(Handle),
}

/// A filter kept for the next frame of the same size and settings, as
/// OIDN's documentation advises (at 128x128 on 2 threads a frame took 74 ms
/// either way: the denoising itself dominates there).
struct CachedFilter {
    handle: Handle,
    width: usize,
    height: usize,
    settings: Settings,
}

/// A loaded OIDN with its CPU device.
pub struct Oidn {
    api: Api,
    device: Handle,
    filter: std::cell::RefCell<Option<CachedFilter>>,
    path: PathBuf,
    version: String,
    /// Kept last: the functions above point into it.
    _library: libloading::Library,
}

fn symbol<T: Copy>(library: &libloading::Library, path: &Path, name: &str) -> Result<T, OidnError> {
    let c_name = CString::new(name).expect("symbol names have no NUL");
    // SAFETY: each call names a function of OIDN 2.x's C API with the
    // signature `T` declares in `Api` (OpenImageDenoise/oidn.h of 2.0-2.5).
    let found = unsafe { library.get::<T>(c_name.as_bytes_with_nul()) };
    found.map(|function| *function).map_err(|err| OidnError::Load {
        path: path.to_path_buf(),
        message: format!("it has no {name} ({err}); is it OIDN 2.x?"),
    })
}

fn c_string(name: &str) -> CString {
    CString::new(name).expect("OIDN parameter names have no NUL")
}

impl Oidn {
    /// Opens the library at `path` (or a bare file name such as
    /// [`LIBRARY_NAME`], which the system loader resolves) and creates a CPU
    /// device on it.
    pub fn load(path: &Path) -> Result<Self, OidnError> {
        let load_error = |message: String| OidnError::Load { path: path.to_path_buf(), message };
        // SAFETY: loading runs the library's initialisers; OIDN's only set up
        // its own state (its device registry).
        let library = unsafe { libloading::Library::new(path) }.map_err(|err| load_error(err.to_string()))?;
        let api = Api {
            new_device: symbol(&library, path, "oidnNewDevice")?,
            commit_device: symbol(&library, path, "oidnCommitDevice")?,
            release_device: symbol(&library, path, "oidnReleaseDevice")?,
            get_device_int: symbol(&library, path, "oidnGetDeviceInt")?,
            get_device_error: symbol(&library, path, "oidnGetDeviceError")?,
            new_filter: symbol(&library, path, "oidnNewFilter")?,
            set_shared_filter_image: symbol(&library, path, "oidnSetSharedFilterImage")?,
            set_filter_bool: symbol(&library, path, "oidnSetFilterBool")?,
            set_filter_int: symbol(&library, path, "oidnSetFilterInt")?,
            commit_filter: symbol(&library, path, "oidnCommitFilter")?,
            execute_filter: symbol(&library, path, "oidnExecuteFilter")?,
            release_filter: symbol(&library, path, "oidnReleaseFilter")?,
        };
        // SAFETY: the functions were resolved from this library above.
        let device = unsafe { (api.new_device)(DEVICE_TYPE_CPU) };
        if device.is_null() {
            return Err(load_error("it created no CPU device (is the CPU device module beside it?)".into()));
        }
        let mut oidn = Self {
            api,
            device,
            filter: std::cell::RefCell::new(None),
            path: path.to_path_buf(),
            version: String::new(),
            _library: library,
        };
        // SAFETY: `device` is the live device created above.
        unsafe { (oidn.api.commit_device)(oidn.device) };
        oidn.check()?;
        // SAFETY: as above; "version" is an integer parameter of every device.
        let version = unsafe { (oidn.api.get_device_int)(oidn.device, c_string("version").as_ptr()) };
        oidn.version = format!("{}.{}.{}", version / 10000, version / 100 % 100, version % 100);
        if version < 20000 {
            return Err(OidnError::TooOld { path: oidn.path.clone(), version: oidn.version.clone() });
        }
        Ok(oidn)
    }

    /// The first of `candidates` that loads, or every candidate's error.
    pub fn load_first(candidates: &[PathBuf]) -> Result<Self, Vec<OidnError>> {
        let mut errors = Vec::new();
        for candidate in candidates {
            match Self::load(candidate) {
                Ok(oidn) => return Ok(oidn),
                Err(err) => errors.push(err),
            }
        }
        Err(errors)
    }

    /// The library's version, "2.5.1".
    pub fn version(&self) -> &str {
        &self.version
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The device's pending error, taken (OIDN keeps one per device).
    fn check(&self) -> Result<(), OidnError> {
        let mut message: *const c_char = std::ptr::null();
        // SAFETY: `self.device` is live; OIDN writes a pointer to a string it
        // owns until the next call on the device, copied out at once.
        let code = unsafe { (self.api.get_device_error)(self.device, &mut message) };
        if code == 0 {
            return Ok(());
        }
        let text = if message.is_null() {
            "no message".to_string()
        } else {
            // SAFETY: a non-null message is a NUL-terminated string of OIDN's.
            unsafe { CStr::from_ptr(message) }.to_string_lossy().into_owned()
        };
        Err(OidnError::Failed { path: self.path.clone(), message: format!("error {code}: {text}") })
    }

    /// Denoises one frame with OIDN's "RT" filter (HDR), returning its radiance.
    pub fn denoise(&self, frame: &Frame, settings: Settings) -> Result<Vec<f32>, OidnError> {
        let len = frame
            .width
            .checked_mul(frame.height)
            .and_then(|pixels| pixels.checked_mul(3))
            .filter(|&len| len > 0)
            .ok_or_else(|| OidnError::Invalid(format!("a frame of {}x{} pixels", frame.width, frame.height)))?;
        for (name, buffer) in [("colour", frame.color), ("albedo", frame.albedo), ("normal", frame.normal)] {
            if buffer.len() != len {
                return Err(OidnError::Invalid(format!(
                    "the {name} buffer holds {} floats; a {}x{} RGB frame holds {len}",
                    buffer.len(),
                    frame.width,
                    frame.height
                )));
            }
        }
        let mut output = vec![0f32; len];
        let mut cached = self.filter.borrow_mut();
        let reusable = cached
            .as_ref()
            .is_some_and(|f| f.width == frame.width && f.height == frame.height && f.settings == settings);
        if !reusable {
            if let Some(old) = cached.take() {
                // SAFETY: `old.handle` came from oidnNewFilter and is released once.
                unsafe { (self.api.release_filter)(old.handle) };
            }
            // SAFETY: the device is live; the filter is released when replaced or in `drop`.
            let handle = unsafe { (self.api.new_filter)(self.device, c_string("RT").as_ptr()) };
            self.check()?;
            *cached = Some(CachedFilter { handle, width: frame.width, height: frame.height, settings });
        }
        let filter = cached.as_ref().expect("set above").handle;
        let result = self.run_filter(filter, frame, settings, &mut output);
        if result.is_err() {
            // A failed filter is not reused.
            if let Some(failed) = cached.take() {
                // SAFETY: as above.
                unsafe { (self.api.release_filter)(failed.handle) };
            }
        }
        result.map(|()| output)
    }

    fn run_filter(
        &self,
        filter: Handle,
        frame: &Frame,
        settings: Settings,
        output: &mut [f32],
    ) -> Result<(), OidnError> {
        let row_bytes = frame.width * FLOAT3_BYTES;
        let image = |name: &str, pointer: *mut c_void| {
            // SAFETY: `pointer` addresses width * height float3 pixels (checked
            // by the caller) that outlive the filter's execution below; OIDN
            // only reads the inputs, and the next frame sets them anew.
            unsafe {
                (self.api.set_shared_filter_image)(
                    filter,
                    c_string(name).as_ptr(),
                    pointer,
                    FORMAT_FLOAT3,
                    frame.width,
                    frame.height,
                    0,
                    FLOAT3_BYTES,
                    row_bytes,
                )
            }
        };
        image("color", frame.color.as_ptr().cast_mut().cast());
        image("albedo", frame.albedo.as_ptr().cast_mut().cast());
        image("normal", frame.normal.as_ptr().cast_mut().cast());
        image("output", output.as_mut_ptr().cast());
        // SAFETY: `filter` is live; the parameter names are the RT filter's.
        unsafe {
            (self.api.set_filter_bool)(filter, c_string("hdr").as_ptr(), true);
            (self.api.set_filter_bool)(filter, c_string("cleanAux").as_ptr(), settings.clean_guides);
            (self.api.set_filter_int)(filter, c_string("quality").as_ptr(), settings.quality.code());
            (self.api.commit_filter)(filter);
        }
        self.check()?;
        // SAFETY: committed above; execution is synchronous on a CPU device.
        unsafe { (self.api.execute_filter)(filter) };
        self.check()
    }
}

impl Drop for Oidn {
    fn drop(&mut self) {
        if let Some(filter) = self.filter.get_mut().take() {
            // SAFETY: the filter is live and released once, before its device.
            unsafe { (self.api.release_filter)(filter.handle) };
        }
        // SAFETY: the device is live and released once, before the library
        // it belongs to is unloaded (`_library` drops after this).
        unsafe { (self.api.release_device)(self.device) };
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_file_that_is_not_a_library_is_refused_by_name() {
        let dir = std::env::temp_dir().join(format!("oidn-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("libOpenImageDenoise.so.2");
        std::fs::write(&path, "not a shared object").unwrap();
        let err = Oidn::load(&path).err().expect("a text file is no library");
        std::fs::remove_dir_all(&dir).unwrap();
        assert!(matches!(err, OidnError::Load { .. }), "{err}");
        assert!(err.to_string().starts_with(&path.display().to_string()), "{err}");
    }

    #[test]
    fn a_library_without_oidn_functions_is_refused_by_name() {
        // The C library loads, but it is not OIDN.
        let err = Oidn::load(Path::new("libc.so.6")).err().expect("libc has no oidnNewDevice");
        assert!(err.to_string().contains("oidnNewDevice"), "{err}");
    }
}
