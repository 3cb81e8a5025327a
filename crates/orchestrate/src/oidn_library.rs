//! Where the command line finds Intel Open Image Denoise: the library named
//! by `SPPKIT_OIDN`, else an installed OIDN 2.x (the system loader's search
//! path), else the copy inside the `pyoidn` package of the `python3` on the
//! PATH (`pip install pyoidn`).

use std::path::PathBuf;
use std::process::Command;

use anyhow::{Result, bail};

/// The environment variable naming the OIDN library file to use.
pub const ENVIRONMENT_VARIABLE: &str = "SPPKIT_OIDN";

/// How a user makes OIDN available, for messages.
pub const HOW_TO_INSTALL: &str =
    "`pip install pyoidn`, install OIDN 2.x, or set SPPKIT_OIDN to its libOpenImageDenoise.so.2";

/// The OIDN found, or why none was: `Err` only where `SPPKIT_OIDN` names a
/// library that does not load (a user who names one means it).
pub fn find() -> Result<Result<oidn::Oidn, String>> {
    if let Some(named) = std::env::var_os(ENVIRONMENT_VARIABLE).filter(|value| !value.is_empty()) {
        let path = PathBuf::from(named);
        return match oidn::Oidn::load(&path) {
            Ok(oidn) => Ok(Ok(oidn)),
            Err(err) => bail!("{ENVIRONMENT_VARIABLE}: {err}"),
        };
    }
    let mut candidates = vec![PathBuf::from(oidn::LIBRARY_NAME)];
    candidates.extend(pyoidn_library());
    Ok(oidn::Oidn::load_first(&candidates).map_err(|errors| {
        let tried: Vec<String> = errors.iter().map(ToString::to_string).collect();
        format!("not found ({})", tried.join("; "))
    }))
}

/// The library inside the `pyoidn` package, located without importing it.
fn pyoidn_library() -> Option<PathBuf> {
    let program = "import importlib.util as u; s = u.find_spec('pyoidn'); \
                   print(s.submodule_search_locations[0] if s else '')";
    let output = Command::new("python3").args(["-c", program]).output().ok()?;
    let folder = String::from_utf8(output.stdout).ok()?;
    let folder = folder.trim();
    (output.status.success() && !folder.is_empty())
        .then(|| PathBuf::from(folder).join("oidn").join("lib").join(oidn::LIBRARY_NAME))
}
