//! Writes a loaded scene back out as OBJ + MTL, so that one scene can be
//! rendered by sppkit's two loaders and by tools that read only OBJ (Mitsuba's
//! cross-check). What OBJ cannot say is dropped: UV transforms, wrap modes, the
//! second UV set, stochastic opacity, punctual lights, the sky and sun, file
//! tangents, and of the metallic-roughness model its textures (but the normal
//! map) and a dielectric layer that is coloured or partly weighted (which MTL's
//! PBR reading, `Pr`/`Pm`/`Ni`, cannot say).

use std::fmt::Write as _;
use std::path::Path;

use crate::{Scene, SceneError, TextureRef};

impl Scene {
    /// Writes `NAME.obj` and `NAME.mtl` into `folder`; textures are referenced
    /// where they are (by absolute path), not copied.
    pub fn write_obj(&self, folder: &Path, name: &str) -> Result<(), SceneError> {
        std::fs::create_dir_all(folder).map_err(|err| SceneError::io(folder, err))?;
        let mut obj = format!("# written by sppkit from {}\nmtllib {name}.mtl\n", self.source.display());
        let mut current = u32::MAX;
        for (index, triangle) in self.triangles.iter().enumerate() {
            if triangle.material != current {
                current = triangle.material;
                let _ = writeln!(obj, "usemtl m{current}");
            }
            for i in 0..3 {
                let ([px, py, pz], [nx, ny, nz]) = (triangle.positions[i].to_array(), triangle.normals[i].to_array());
                let uv = triangle.uvs[0][i];
                // Full precision ({:?} prints the shortest exact decimal); OBJ's v runs up the image.
                let _ =
                    writeln!(obj, "v {px:?} {py:?} {pz:?}\nvn {nx:?} {ny:?} {nz:?}\nvt {:?} {:?}", uv.x, 1.0 - uv.y);
            }
            let k = 3 * index + 1;
            let _ = writeln!(obj, "f {k}/{k}/{k} {}/{}/{} {}/{}/{}", k + 1, k + 1, k + 1, k + 2, k + 2, k + 2);
        }
        let mut mtl = String::new();
        for (index, material) in self.materials.iter().enumerate() {
            let [r, g, b] = material.base_color.to_array();
            let [er, eg, eb] = material.emission.to_array();
            let _ = writeln!(
                mtl,
                "newmtl m{index}\nKd {r:?} {g:?} {b:?}\nKe {er:?} {eg:?} {eb:?}\nd {:?}",
                material.opacity
            );
            if let Some(path) = self.image_file(material.base_color_texture) {
                let _ = writeln!(mtl, "map_Kd {path}");
            }
            if let Some(path) = self.image_file(material.opacity_texture) {
                let _ = writeln!(mtl, "map_d {path}");
            }
            if !material.is_lambertian() {
                // The index of refraction whose f0 is the layer's (grey) f0.
                let f0 = material.specular_f0.x.sqrt();
                let ior = (1.0 + f0) / (1.0 - f0);
                let _ = writeln!(mtl, "Pr {:?}\nPm {:?}\nNi {ior:?}", material.roughness, material.metallic);
            }
            if let Some(map) = material.normal_texture
                && let Some(path) = self.image_file(Some(map.texture))
            {
                let _ = writeln!(mtl, "norm -bm {:?} {path}", map.scale);
            }
        }
        for (file, text) in [(format!("{name}.obj"), obj), (format!("{name}.mtl"), mtl)] {
            let path = folder.join(file);
            files::write(&path, text)?;
        }
        Ok(())
    }

    /// The image file behind a texture reference, if it is a file of its own.
    fn image_file(&self, reference: Option<TextureRef>) -> Option<String> {
        let texture = &self.textures[reference?.index as usize];
        let is_image = matches!(
            texture.path.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase).as_deref(),
            Some("png" | "jpg" | "jpeg")
        );
        let path = std::fs::canonicalize(&texture.path).ok()?;
        is_image.then(|| path.display().to_string())
    }
}
