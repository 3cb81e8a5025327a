//! The base model built into the binary (models/base of its source), so that
//! an installed or copied sppkit starts `specialize` without a checkout.

use std::path::Path;

use anyhow::{Context, Result};

/// The model folder's files, by path relative to it: what `denoise::ModelDir`
/// reads to start from its latest epoch.
const FILES: [(&str, &[u8]); 4] = [
    ("config.toml", include_bytes!("../../../models/base/config.toml")),
    ("latest", include_bytes!("../../../models/base/latest")),
    ("checkpoints/SHA256SUMS", include_bytes!("../../../models/base/checkpoints/SHA256SUMS")),
    ("checkpoints/epoch-0030.bpk", include_bytes!("../../../models/base/checkpoints/epoch-0030.bpk")),
];

/// Writes the built-in base model into `folder` where a file is missing or
/// differs, each file atomically.
pub fn write_into(folder: &Path) -> Result<()> {
    for (name, bytes) in FILES {
        let path = folder.join(name);
        if std::fs::read(&path).is_ok_and(|existing| existing == bytes) {
            continue;
        }
        let parent = path.parent().expect("a file inside the folder");
        std::fs::create_dir_all(parent).with_context(|| format!("cannot create {}", parent.display()))?;
        files::write(&path, bytes)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The built-in folder is the checkout's models/base: its latest epoch
    /// is the checkpoint embedded, whose digest it lists.
    #[test]
    fn written_folder_reads_as_the_shipped_model() {
        let dir = tempfile::tempdir().unwrap();
        write_into(dir.path()).unwrap();
        let written = denoise::ModelDir::new(dir.path());
        let shipped = denoise::ModelDir::new(&crate::tests::repository().join("models/base"));
        assert_eq!(written.latest().unwrap(), shipped.latest().unwrap());
        assert_eq!(written.read_config().unwrap(), shipped.read_config().unwrap());
        let checkpoints = std::fs::read_dir(dir.path().join("checkpoints")).unwrap().count();
        assert_eq!(
            checkpoints,
            std::fs::read_dir(crate::tests::repository().join("models/base/checkpoints")).unwrap().count()
        );
        let modified = dir.path().join("latest").metadata().unwrap().modified().unwrap();
        write_into(dir.path()).unwrap();
        assert_eq!(
            dir.path().join("latest").metadata().unwrap().modified().unwrap(),
            modified,
            "an unchanged file is left alone"
        );
    }
}
