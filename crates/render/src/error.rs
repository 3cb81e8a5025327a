use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    #[error("{}: {error}", path.display())]
    Io { path: PathBuf, error: std::io::Error },
    #[error(transparent)]
    Frame(#[from] frames::FrameError),
    #[error("{}: already holds a frame rendered otherwise ({difference})", path.display())]
    Mismatch { path: PathBuf, difference: String },
    #[error("{0}")]
    Settings(String),
    #[error(transparent)]
    Scene(#[from] scene::SceneError),
    #[error(transparent)]
    Files(#[from] files::Error),
}

impl RenderError {
    pub fn io(path: &Path, error: std::io::Error) -> Self {
        Self::Io { path: path.to_path_buf(), error }
    }
}
