//! Writes any scene sppkit loads as OBJ + MTL, with `camera.toml` (frame 0 of
//! its camera path), for renderers that read only OBJ:
//!
//!     cargo run --release -p scene --example export_obj -- SCENE OUT_DIR [CAMERA_NAME]

use std::path::PathBuf;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let (Some(scene), Some(out)) = (args.next().map(PathBuf::from), args.next().map(PathBuf::from)) else {
        return Err("usage: export_obj SCENE OUT_DIR [CAMERA_NAME]".into());
    };
    let options = scene::GltfOptions { camera_name: args.next(), ..scene::GltfOptions::default() };
    let loaded = scene::Scene::load_with(&scene, &options)?;
    let name = "scene";
    loaded.write_obj(&out, name)?;
    let pose = loaded.camera_path().at(0);
    let [px, py, pz] = pose.position.to_array();
    let [lx, ly, lz] = pose.look_at.to_array();
    let [ux, uy, uz] = pose.up.to_array();
    let camera = format!(
        "fov_y_deg = {:?}\n[[key]]\nframe = 0\nposition = [{px:?}, {py:?}, {pz:?}]\nlook_at = [{lx:?}, {ly:?}, {lz:?}]\nup = [{ux:?}, {uy:?}, {uz:?}]\n",
        pose.fov_y_deg
    );
    std::fs::write(out.join("camera.toml"), camera)?;
    println!(
        "{}: {} triangles, {} materials",
        out.join(format!("{name}.obj")).display(),
        loaded.triangles.len(),
        loaded.materials.len()
    );
    Ok(())
}
