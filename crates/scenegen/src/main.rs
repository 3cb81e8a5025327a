//! Writes the shipped scenes into `scenes/` (or the folder given).

use std::path::{Path, PathBuf};

fn main() -> anyhow::Result<()> {
    let out = std::env::args()
        .nth(1)
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scenes"));
    for (name, triangles) in scenegen::generate_all(&out)? {
        println!("{}: {triangles} triangles", out.join(name).display());
    }
    Ok(())
}
