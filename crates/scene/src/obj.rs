//! OBJ + MTL through tobj.
//!
//! Fallbacks, each reported as a warning on the scene:
//! - a missing or unreadable `.mtl`: every face gets grey 0.8 ([`Material::fallback`]);
//! - a face without `usemtl`, or naming an unknown material: the same grey;
//! - a missing or undecodable `map_Kd`: the material keeps its `Kd` alone;
//! - a missing or undecodable `map_d`: the material keeps its constant `d`;
//! - `Ka` above 1 with no `Ke` (the convention of tinyobjloader's Cornell box):
//!   `Ka` is taken as the emitted radiance.
//!
//! Glossy materials map onto glTF's metallic-roughness model
//! ([`Material`]), in one of two readings:
//! - with `Pr` or `Pm` (the PBR extension to MTL that exporters write):
//!   roughness `Pr` (default 1), metallic `Pm` (default 0), and a dielectric
//!   layer whose f0 follows from `Ni` (default 1.5); `Ks` is not read;
//! - else with a non-zero `Ks` and an `illum` that has highlights (2 and up,
//!   or none given): a dielectric layer whose f0 is `Ks` (times `map_Ks`)
//!   over the `Kd` base, with the Phong exponent `Ns` taken to GGX as
//!   alpha = sqrt(2 / (Ns + 2)) (Walter et al. 2007's correspondence).
//!
//! `illum` 0 and 1 (no highlights) and a zero `Ks` stay Lambertian; `illum`
//! modes with refraction (4, 6, 7, 9) are read as 2, with a warning, since
//! sppkit does not transmit light. `norm`, and `map_Bump`/`bump` where the
//! image is coloured, are tangent-space normal maps (with `-bm` as their
//! scale); a grey `map_Bump` is a height map, which sppkit ignores with a warning.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use glam::{Vec2, Vec3};

use crate::{
    Environment, Material, NormalMap, Scene, SceneError, Texture, TextureChannel, TextureRef, Triangle, dielectric_f0,
    reading,
};

pub fn load(path: &Path) -> Result<Scene, SceneError> {
    let options = tobj::LoadOptions { triangulate: true, single_index: true, ignore_points: true, ignore_lines: true };
    let folder = path.parent().unwrap_or(Path::new("."));
    files::check_regular_file(path, reading::MAX_GEOMETRY_BYTES)?;
    let file = std::fs::File::open(path).map_err(|err| SceneError::io(path, err))?;
    // The material libraries are read through this loader to know which files
    // the scene uses, and to refuse special or oversized files before tobj
    // reads them (a missing one only warns, below).
    let libraries = std::cell::RefCell::new(Vec::new());
    let refused = std::cell::RefCell::new(None);
    let (models, materials) = tobj::load_obj_buf(&mut std::io::BufReader::new(file), &options, |name| {
        let library = folder.join(name);
        libraries.borrow_mut().push((name.to_path_buf(), library.clone()));
        if library.exists()
            && let Err(err) = files::check_regular_file(&library, files::MAX_TEXT_BYTES)
        {
            refused.replace(Some(err));
            return Err(tobj::LoadError::OpenFileFailed);
        }
        tobj::load_mtl(library)
    })
    .map_err(|err| SceneError::invalid(path, format!("cannot parse OBJ: {err}")))?;
    if let Some(err) = refused.into_inner() {
        return Err(err.into());
    }
    let mut warnings = Vec::new();
    for (name, library) in libraries.borrow().iter() {
        if reading::leaves_folder(name) {
            warnings.push(reading::outside_warning(path, &name.display().to_string(), library));
        }
    }
    let library_failed = materials.is_err();
    let obj_materials = materials.unwrap_or_else(|err| {
        warnings
            .push(format!("{}: cannot load its material library ({err}); every face uses grey 0.8", path.display()));
        Vec::new()
    });

    let mut textures = TextureCache::default();
    let mut materials: Vec<Material> =
        obj_materials.iter().map(|material| convert_material(material, folder, &mut textures, &mut warnings)).collect();
    let fallback_index = materials.len() as u32;
    let mut uses_fallback = false;

    let mut triangles = Vec::new();
    for model in &models {
        let mesh = &model.mesh;
        let material = match mesh.material_id {
            Some(id) if id < materials.len() => id as u32,
            _ => {
                uses_fallback = true;
                fallback_index
            }
        };
        for corners in mesh.indices.chunks_exact(3) {
            let vertex = |i: usize| corners[i] as usize;
            let position = |v: usize| Vec3::from_slice(&mesh.positions[3 * v..3 * v + 3]);
            let positions = [position(vertex(0)), position(vertex(1)), position(vertex(2))];
            let geometric = (positions[1] - positions[0]).cross(positions[2] - positions[0]).normalize_or_zero();
            let normals = [0, 1, 2].map(|i| {
                let v = vertex(i);
                mesh.normals
                    .get(3 * v..3 * v + 3)
                    .map(Vec3::from_slice)
                    .and_then(|n| n.try_normalize())
                    .unwrap_or(geometric)
            });
            // OBJ's v runs up the image; the scene's uvs use image rows (v = 0 at the top).
            let uvs = [0, 1, 2].map(|i| {
                let v = vertex(i);
                mesh.texcoords.get(2 * v..2 * v + 2).map_or(Vec2::ZERO, |uv| Vec2::new(uv[0], 1.0 - uv[1]))
            });
            triangles.push(Triangle { positions, normals, uvs: [uvs; 2], tangents: None, material });
        }
    }
    if uses_fallback {
        if !library_failed {
            warnings.push(format!("{}: faces without a known material use grey 0.8", path.display()));
        }
        materials.push(Material::fallback("sppkit-fallback"));
    }

    let mut files = vec![path.to_path_buf()];
    files.extend(libraries.into_inner().into_iter().map(|(_, library)| library).filter(|library| library.is_file()));
    files.extend(textures.textures.iter().map(|texture| texture.path.clone()));
    Ok(Scene {
        source: path.to_path_buf(),
        files,
        triangles,
        materials,
        textures: textures.textures,
        environment: Environment::default(),
        camera: None,
        camera_source: String::new(),
        warnings,
    })
}

fn convert_material(
    material: &tobj::Material,
    folder: &Path,
    textures: &mut TextureCache,
    warnings: &mut Vec<String>,
) -> Material {
    let mut result = Material::fallback(&material.name);
    if let Some(diffuse) = material.diffuse {
        result.base_color = Vec3::from(diffuse);
    }
    result.emission = match (material.emissive, material.ambient) {
        (Some(emissive), _) => Vec3::from(emissive),
        (None, Some(ambient)) if ambient.iter().any(|&a| a > 1.0) => {
            warnings.push(format!(
                "material `{}` has Ka above 1 and no Ke; taking Ka {:?} as its emission",
                material.name, ambient
            ));
            Vec3::from(ambient)
        }
        _ => Vec3::ZERO,
    };
    result.opacity = material.dissolve.unwrap_or(1.0);
    let mut texture = |name: &Option<String>, channel, fallback: &str, warnings: &mut Vec<String>| {
        name.as_deref().and_then(|name| textures.get(folder, name, channel, &material.name, fallback, warnings))
    };
    result.base_color_texture = texture(&material.diffuse_texture, TextureChannel::Rgb, "its Kd alone", warnings);
    result.opacity_texture = texture(&material.dissolve_texture, TextureChannel::Opacity, "its constant d", warnings);

    let parameter = |key: &str| material.unknown_param.get(key).and_then(|value| value.trim().parse::<f32>().ok());
    let (roughness, metallic) = (parameter("Pr"), parameter("Pm"));
    let specular = material.specular.map(Vec3::from).unwrap_or(Vec3::ZERO);
    let highlights = !matches!(material.illumination_model, Some(0 | 1));
    if roughness.is_some() || metallic.is_some() {
        result.roughness = roughness.unwrap_or(1.0);
        result.metallic = metallic.unwrap_or(0.0);
        result.specular_f0 = Vec3::splat(dielectric_f0(material.optical_density.unwrap_or(1.5)));
        result.specular_weight = 1.0;
    } else if highlights && specular.max_element() > 0.0 {
        let exponent = material.shininess.unwrap_or(0.0).max(0.0);
        result.roughness = (2.0 / (exponent + 2.0)).sqrt().sqrt();
        result.specular_f0 = specular;
        result.specular_weight = 1.0;
        result.specular_color_texture =
            texture(&material.specular_texture, TextureChannel::Rgb, "its Ks alone", warnings);
    }
    if let Some(mode @ (4 | 6 | 7 | 9)) = material.illumination_model {
        warnings.push(format!(
            "material `{}`: illum {mode} refracts light, which sppkit does not; it reflects as illum 2",
            material.name
        ));
    }
    let normal_map = material.unknown_param.get("norm").or(material.normal_texture.as_ref());
    if let Some(statement) = normal_map {
        let scale = bump_multiplier(statement);
        let map = texture(&Some(statement.clone()), TextureChannel::Linear, "no normal map", warnings);
        if let Some(reference) = map {
            if textures.textures[reference.index as usize].is_grey() {
                warnings.push(format!(
                    "material `{}`: {} is a height (bump) map, which sppkit does not support; ignored",
                    material.name,
                    texture_file_name(statement)
                ));
            } else {
                result.normal_texture = Some(NormalMap { texture: reference, scale });
            }
        }
    }
    result
}

/// The `-bm` option of a texture statement: the bump or normal map's scale.
fn bump_multiplier(statement: &str) -> f32 {
    let words: Vec<&str> = statement.split_whitespace().collect();
    words
        .iter()
        .position(|&word| word == "-bm")
        .and_then(|i| words.get(i + 1))
        .and_then(|v| v.parse().ok())
        .unwrap_or(1.0)
}

/// Decodes each image file once, however many materials use it.
#[derive(Default)]
struct TextureCache {
    textures: Vec<Texture>,
    by_path: HashMap<PathBuf, u32>,
}

impl TextureCache {
    fn get(
        &mut self,
        folder: &Path,
        name: &str,
        channel: TextureChannel,
        material: &str,
        fallback: &str,
        warnings: &mut Vec<String>,
    ) -> Option<TextureRef> {
        let file_name = texture_file_name(name);
        let path = folder.join(&file_name);
        if let Some(&index) = self.by_path.get(&path) {
            return Some(TextureRef::plain(index, channel));
        }
        if reading::leaves_folder(Path::new(&file_name)) {
            warnings.push(reading::outside_warning(folder, &file_name, &path));
        }
        match Texture::load(&path) {
            Ok(texture) => {
                let index = self.textures.len() as u32;
                self.textures.push(texture);
                self.by_path.insert(path, index);
                Some(TextureRef::plain(index, channel))
            }
            Err(err) => {
                warnings.push(format!("material `{material}`: {err}; using {fallback}"));
                None
            }
        }
    }
}

/// MTL texture statements may carry options before the file name
/// (`map_Kd -bm 1 bricks.png`) and Windows separators.
fn texture_file_name(statement: &str) -> String {
    let name = if statement.starts_with('-') {
        statement.split_whitespace().last().unwrap_or(statement)
    } else {
        statement.trim()
    };
    name.replace('\\', "/")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
        let path = dir.join(name);
        std::fs::write(&path, text).unwrap();
        path
    }

    const QUAD: &str = "mtllib quad.mtl\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\n\
                        usemtl lamp\nf 1/1 2/2 3/3 4/4\n";

    #[test]
    fn materials_that_are_not_numbers_or_emit_out_of_range_are_refused_and_colours_clamped() {
        let dir = tempfile::tempdir().unwrap();
        let obj = write(dir.path(), "quad.obj", QUAD);
        for (mtl, needle) in [
            ("Kd nan 0.5 0.5\nKe 1 1 1", "not a finite number"),
            ("Kd 0.5 0.5 0.5\nKe 1e39 1 1", "not a finite number"),
            ("Kd 0.5 0.5 0.5\nKe 1e20 1 1", "emission must lie in"),
            ("Kd 0.5 0.5 0.5\nKe -1 2 2", "emission must lie in"),
            ("Kd 0.5 0.5 0.5\nPr nan", "not a finite number"),
            ("Kd 0.5 0.5 0.5\nKs inf 0 0", "not a finite number"),
        ] {
            write(dir.path(), "quad.mtl", &format!("newmtl lamp\n{mtl}\n"));
            let err = crate::Scene::load(&obj).err().unwrap_or_else(|| panic!("{mtl:?} accepted")).to_string();
            assert!(
                err.contains("quad.obj")
                    && err.contains("material `lamp` (defined in ")
                    && err.contains("quad.mtl)")
                    && err.contains(needle),
                "{mtl:?}: {err}"
            );
        }
        write(dir.path(), "quad.mtl", "newmtl lamp\nKd 1e30 5 -3\nKe 1 1 1\n");
        let scene = crate::Scene::load(&obj).unwrap();
        assert_eq!(scene.materials[0].base_color, Vec3::new(1.0, 1.0, 0.0));
        let warnings: Vec<_> = scene.warnings.iter().filter(|w| w.contains("clamped to [0, 1]")).collect();
        assert_eq!(warnings.len(), 1, "{:?}", scene.warnings);
        assert!(warnings[0].contains("material `lamp`"), "{warnings:?}");
    }

    #[test]
    fn a_quad_becomes_two_triangles_with_flat_normals_flipped_uvs_and_its_material() {
        let dir = tempfile::tempdir().unwrap();
        write(dir.path(), "quad.mtl", "newmtl lamp\nKd 0.5 0.25 0.125\nKe 4 3 2\n");
        let scene = load(&write(dir.path(), "quad.obj", QUAD)).unwrap();
        assert_eq!(scene.triangles.len(), 2);
        assert!(scene.warnings.is_empty(), "{:?}", scene.warnings);
        let material = &scene.materials[scene.triangles[0].material as usize];
        assert_eq!(material.base_color, Vec3::new(0.5, 0.25, 0.125));
        assert_eq!(material.emission, Vec3::new(4.0, 3.0, 2.0));
        for triangle in &scene.triangles {
            assert_eq!(triangle.normals, [Vec3::Z; 3]);
        }
        let total_area: f32 = scene.triangles.iter().map(Triangle::area).sum();
        assert!((total_area - 1.0).abs() < 1e-6);
        // Vertex 1 is at vt (0, 0): the bottom-left of the image, so image row v = 1.
        assert_eq!(scene.triangles[0].uvs[0][0], Vec2::new(0.0, 1.0));
    }

    #[test]
    fn a_missing_mtl_is_a_warning_and_faces_get_the_fallback_grey() {
        let dir = tempfile::tempdir().unwrap();
        let scene = load(&write(dir.path(), "quad.obj", QUAD)).unwrap();
        assert_eq!(scene.warnings.len(), 1, "{:?}", scene.warnings);
        assert!(scene.warnings[0].contains("material library"));
        let material = &scene.materials[scene.triangles[0].material as usize];
        assert_eq!(material.base_color, Vec3::splat(0.8));
    }

    #[test]
    fn a_missing_texture_is_a_warning_and_the_material_keeps_its_constant_colour() {
        let dir = tempfile::tempdir().unwrap();
        write(dir.path(), "quad.mtl", "newmtl lamp\nKd 0.5 0.5 0.5\nmap_Kd -bm 1 textures\\missing.png\n");
        let scene = load(&write(dir.path(), "quad.obj", QUAD)).unwrap();
        assert_eq!(scene.warnings.len(), 1);
        assert!(scene.warnings[0].contains("textures/missing.png"), "{}", scene.warnings[0]);
        let material = &scene.materials[0];
        assert_eq!(material.base_color_texture, None);
        assert_eq!(material.base_color, Vec3::splat(0.5));
    }

    #[test]
    fn textures_and_cut_out_masks_are_loaded_once_and_referenced() {
        let dir = tempfile::tempdir().unwrap();
        image::RgbImage::from_pixel(2, 2, image::Rgb([255, 255, 255])).save(dir.path().join("leaf.png")).unwrap();
        write(dir.path(), "quad.mtl", "newmtl lamp\nKd 1 1 1\nmap_Kd leaf.png\nmap_d leaf.png\nd 0.9\n");
        let scene = load(&write(dir.path(), "quad.obj", QUAD)).unwrap();
        assert_eq!(scene.textures.len(), 1);
        let material = &scene.materials[0];
        assert_eq!(material.base_color_texture, Some(TextureRef::plain(0, TextureChannel::Rgb)));
        assert_eq!(material.opacity_texture, Some(TextureRef::plain(0, TextureChannel::Opacity)));
        assert_eq!(material.opacity, 0.9);
        assert!(material.is_cut_out());
    }

    #[test]
    fn mtl_specular_and_pbr_statements_map_onto_metallic_roughness() {
        let dir = tempfile::tempdir().unwrap();
        image::RgbImage::from_pixel(2, 2, image::Rgb([128, 140, 250])).save(dir.path().join("normal.png")).unwrap();
        image::RgbImage::from_pixel(2, 2, image::Rgb([90, 90, 90])).save(dir.path().join("height.png")).unwrap();
        let mtl = "newmtl phong\nKd 0.5 0.5 0.5\nKs 0.2 0.3 0.4\nNs 98\nillum 2\nnorm -bm 0.5 normal.png\n\
                   newmtl matte\nKd 0.5 0.5 0.5\nKs 0.9 0.9 0.9\nillum 1\nmap_Bump height.png\n\
                   newmtl pbr\nKd 0.9 0.8 0.7\nKs 0.5 0.5 0.5\nPr 0.25\nPm 1\nNi 2\n\
                   newmtl glass\nKd 0.1 0.1 0.1\nKs 1 1 1\nillum 7\n";
        write(dir.path(), "quad.mtl", mtl);
        let scene = load(&write(dir.path(), "quad.obj", QUAD)).unwrap();
        let by_name = |name: &str| scene.materials.iter().find(|m| m.name == name).unwrap();

        let phong = by_name("phong");
        assert_eq!(phong.specular_f0, Vec3::new(0.2, 0.3, 0.4));
        assert_eq!((phong.specular_weight, phong.metallic), (1.0, 0.0));
        // alpha = sqrt(2 / (Ns + 2)) = sqrt(0.02); roughness is its square root.
        assert!((phong.roughness.powi(2) - 0.02f32.sqrt()).abs() < 1e-6, "{}", phong.roughness);
        let normal_map = phong.normal_texture.expect("norm is a normal map");
        assert_eq!((normal_map.scale, normal_map.texture.channel), (0.5, TextureChannel::Linear));

        let matte = by_name("matte");
        assert!(matte.is_lambertian(), "illum 1 has no highlights");
        assert_eq!(matte.normal_texture, None, "a grey map_Bump is a height map");

        let pbr = by_name("pbr");
        assert_eq!((pbr.roughness, pbr.metallic, pbr.specular_weight), (0.25, 1.0, 1.0));
        assert_eq!(pbr.specular_f0, Vec3::splat(dielectric_f0(2.0)), "Ni decides f0; Ks is not read");

        assert!(!by_name("glass").is_lambertian());
        for needle in ["height (bump) map", "illum 7 refracts"] {
            assert_eq!(scene.warnings.iter().filter(|w| w.contains(needle)).count(), 1, "{:?}", scene.warnings);
        }
    }

    #[test]
    fn ambient_above_one_without_ke_is_taken_as_emission() {
        let dir = tempfile::tempdir().unwrap();
        write(dir.path(), "quad.mtl", "newmtl lamp\nKa 20 20 20\nKd 0.7 0.7 0.7\n");
        let scene = load(&write(dir.path(), "quad.obj", QUAD)).unwrap();
        assert_eq!(scene.materials[0].emission, Vec3::splat(20.0));
        assert!(scene.warnings[0].contains("Ka"));
    }

    #[test]
    fn a_malformed_obj_is_an_error_naming_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = write(dir.path(), "broken.obj", "v 0 0 0\nv 1 0 0\nf 1 2 7\n");
        let err = load(&path).unwrap_err();
        assert!(err.to_string().contains("broken.obj"), "{err}");
    }
}
