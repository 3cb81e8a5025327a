//! The scenes sppkit ships, written by code: `cargo run -p scenegen --release`
//! regenerates `scenes/classroom`, `scenes/atrium` and `scenes/courtyard`.
//!
//! Each scene is a folder with a glTF file and its binary buffer, procedural
//! PNG textures, `scene.toml` (sky and sun) and camera paths. Everything is
//! deterministic, so regenerating gives the same files.

mod atrium;
mod classroom;
mod courtyard;
mod gltf_writer;
mod mesh;
mod textures;

use std::path::Path;

use anyhow::{Context, Result};

pub struct CameraKeyframe {
    pub frame: u32,
    pub position: [f32; 3],
    pub look_at: [f32; 3],
}

/// Writes a camera path in sppkit's `camera.toml` format.
pub fn write_camera(folder: &Path, name: &str, fov_y_deg: f32, keys: &[CameraKeyframe]) -> Result<()> {
    let mut text = format!("fov_y_deg = {fov_y_deg}\n");
    for key in keys {
        text += &format!(
            "\n[[key]]\nframe = {}\nposition = [{:.3}, {:.3}, {:.3}]\nlook_at = [{:.3}, {:.3}, {:.3}]\n",
            key.frame,
            key.position[0],
            key.position[1],
            key.position[2],
            key.look_at[0],
            key.look_at[1],
            key.look_at[2]
        );
    }
    let path = folder.join(name);
    Ok(files::write(&path, text)?)
}

/// Writes `scene.toml`: a constant sky and optionally a sun (direction towards it, irradiance).
pub fn write_environment(folder: &Path, sky: [f32; 3], sun: Option<([f32; 3], [f32; 3])>) -> Result<()> {
    let mut text = format!("[sky]\nradiance = [{}, {}, {}]\n", sky[0], sky[1], sky[2]);
    if let Some((direction, irradiance)) = sun {
        text += &format!(
            "\n[sun]\ndirection = [{}, {}, {}]\nirradiance = [{}, {}, {}]\n",
            direction[0], direction[1], direction[2], irradiance[0], irradiance[1], irradiance[2]
        );
    }
    let path = folder.join("scene.toml");
    Ok(files::write(&path, text)?)
}

/// Writes one scene into the folder given; returns its instanced triangle count.
pub type Generator = fn(&Path) -> Result<usize>;

/// The generated scenes: folder name and generator.
pub const SCENES: [(&str, Generator); 3] =
    [("classroom", classroom::generate), ("atrium", atrium::generate), ("courtyard", courtyard::generate)];

/// Writes every scene into `out/NAME/`; returns each name with its instanced triangle count.
pub fn generate_all(out: &Path) -> Result<Vec<(&'static str, usize)>> {
    SCENES
        .iter()
        .map(|&(name, generate)| {
            let folder = out.join(name);
            std::fs::create_dir_all(&folder).with_context(|| format!("creating {}", folder.display()))?;
            Ok((name, generate(&folder)?))
        })
        .collect()
}
