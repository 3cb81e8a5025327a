//! Reading a scene's files: bounded reads (the `files` crate) with the limits
//! for each kind of scene file, and the rule for references that leave the
//! scene's folder.

use std::path::{Component, Path};

/// The largest geometry file read: an OBJ, a glTF or GLB, a glTF buffer.
pub const MAX_GEOMETRY_BYTES: u64 = 8 << 30;
/// The largest texture file read.
pub const MAX_IMAGE_BYTES: u64 = 1 << 30;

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
    fn references_out_of_the_folder_are_recognised() {
        assert!(leaves_folder(Path::new("../shared/wood.png")));
        assert!(leaves_folder(Path::new("/etc/passwd")));
        assert!(leaves_folder(Path::new("textures/../../x.png")));
        assert!(!leaves_folder(Path::new("textures/wood.png")));
        assert!(!leaves_folder(Path::new("./wood.png")));
    }
}
