//! sppkit's orchestration: what the command line's commands do, as typed
//! options ([`commands`]); the experiment pipelines, their steps and the
//! Makefile rules written from them ([`pipeline`]); the Slurm jobs written
//! from the same steps ([`slurm`]); the one notion of a step being done
//! ([`stage`]); and `specialize`'s recipe ([`specialize`]). Nothing here
//! owns the terminal: progress and messages go to a [`progress::Progress`]
//! the caller passes.

pub mod commands;
pub mod frame_range;
pub mod oidn_library;
pub mod pipeline;
mod report;
pub mod shipped_base;
pub mod slurm;
pub mod specialize;
pub mod stage;

#[cfg(test)]
mod tests {
    use std::path::{Path, PathBuf};

    /// The repository's root, where the shipped pipelines and scenes are.
    pub fn repository() -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../..").canonicalize().unwrap()
    }

    /// A shipped pipeline whose scene and camera paths are absolute (the
    /// tests run in this crate's folder) and whose files go under `out`.
    pub fn shipped(profile: &str, out: &Path) -> crate::pipeline::Pipeline {
        let path = repository().join("pipelines").join(format!("{profile}.toml"));
        let mut pipeline = crate::pipeline::Pipeline::load(&path).unwrap();
        for render in &mut pipeline.renders {
            render.scene = repository().join(&render.scene);
            render.camera = render.camera.as_ref().map(|camera| repository().join(camera));
        }
        pipeline.out = out.join(profile);
        pipeline
    }
}
