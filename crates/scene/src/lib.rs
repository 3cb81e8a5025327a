//! Scenes as plain data for sppkit's renderer.
//!
//! A scene on disk is a geometry file (`.obj` with its `.mtl`) or a folder holding
//! one such file, optionally with `camera.toml` (the camera path, see [`cameras`])
//! and `scene.toml` (what OBJ cannot say: sky and sun, see [`environment`]).
//! [`Scene::load`] turns it into triangles, materials, textures, distant lights
//! and a camera path, so the renderer never sees a file format.

pub mod cameras;
pub mod environment;
mod error;
mod gltf;
pub mod lights;
mod obj;
mod obj_writer;
pub mod reading;
mod tangents;
pub mod textures;

use std::path::{Path, PathBuf};

use glam::{Vec2, Vec3};
use sha2::{Digest, Sha256};

pub use cameras::{CameraKey, CameraPath, CameraPose};
pub use environment::{Environment, Sun};
pub use error::SceneError;
pub use gltf::GltfOptions;
pub use lights::PunctualLight;
pub use textures::{Texture, TextureChannel, TextureRef, Wrap};

/// One triangle with its per-vertex attributes, in world space.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Triangle {
    pub positions: [Vec3; 3],
    /// Unit shading normals; the geometric normal where the file gives none.
    pub normals: [Vec3; 3],
    /// Texture coordinates per UV set (glTF TEXCOORD_0 and _1), per vertex,
    /// in image convention: v = 0 is the top row.
    pub uvs: [[Vec2; 3]; 2],
    /// Per-vertex tangents (the direction of increasing u, as glTF's TANGENT
    /// gives them) with the bitangent's sign in the fourth component: the
    /// file's, else MikkTSpace's for normal-mapped triangles; `None` where
    /// neither gives one (the renderer then derives them from the UVs).
    pub tangents: Option<[[f32; 4]; 3]>,
    pub material: u32,
}

impl Triangle {
    /// Cross product of the edges: its direction is the geometric normal
    /// (counter-clockwise winding is the front), its length twice the area.
    #[inline]
    pub fn edge_cross(&self) -> Vec3 {
        let [p0, p1, p2] = self.positions;
        (p1 - p0).cross(p2 - p0)
    }

    pub fn area(&self) -> f32 {
        0.5 * self.edge_cross().length()
    }
}

/// A surface's material: glTF metallic-roughness (Lambertian where it has no
/// specular layer), with optional emission, cut-out opacity and normal map.
#[derive(Clone, Debug, PartialEq)]
pub struct Material {
    pub name: String,
    /// Linear reflectance, multiplied by the texture where there is one.
    pub base_color: Vec3,
    pub base_color_texture: Option<TextureRef>,
    /// Emitted radiance from the front face (counter-clockwise winding),
    /// multiplied by the emission texture where there is one.
    pub emission: Vec3,
    pub emission_texture: Option<TextureRef>,
    /// Opacity multiplied by the opacity texture; the surface exists where the
    /// product is at least `alpha_cutoff` (a cut-out, as leaves and grilles need).
    pub opacity: f32,
    pub opacity_texture: Option<TextureRef>,
    pub alpha_cutoff: f32,
    /// glTF BLEND: the surface exists with probability equal to its opacity
    /// (a stochastic cut-out) instead of where it reaches the cutoff.
    pub stochastic_opacity: bool,
    /// Whether the back face emits too (glTF doubleSided); reflection is
    /// two-sided for every material.
    pub double_sided: bool,
    /// glTF metallic-roughness: `metallic` blends a dielectric (a GGX specular
    /// layer over the Lambertian base) into a conductor whose reflectance at
    /// normal incidence is the base colour; the GGX alpha is `roughness` squared.
    pub metallic: f32,
    pub roughness: f32,
    /// Multiplies them: metallic in its blue channel, roughness in its green
    /// (read linear, as glTF stores data textures).
    pub metallic_roughness_texture: Option<TextureRef>,
    /// The dielectric layer's reflectance at normal incidence: ((ior - 1) /
    /// (ior + 1))^2 times KHR_materials_specular's colour, or MTL's `Ks`;
    /// clamped to 1 after its texture multiplies it.
    pub specular_f0: Vec3,
    pub specular_color_texture: Option<TextureRef>,
    /// KHR_materials_specular's factor: scales the dielectric layer's Fresnel
    /// term (its f0 and its grazing reflectance); 0 leaves the base Lambertian.
    pub specular_weight: f32,
    /// Tangent-space normal map (glTF `normalTexture`, MTL `norm` or `map_Bump`).
    pub normal_texture: Option<NormalMap>,
}

/// A tangent-space normal map: the texture, read linear, and glTF's `scale`
/// on its X and Y.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NormalMap {
    pub texture: TextureRef,
    pub scale: f32,
}

/// The dielectric layer's f0 for an index of refraction `ior` against air.
pub fn dielectric_f0(ior: f32) -> f32 {
    ((ior - 1.0) / (ior + 1.0)).powi(2)
}

impl Material {
    /// What a face without a usable material gets: grey 0.8, opaque, not emissive.
    pub fn fallback(name: &str) -> Self {
        Self {
            name: name.to_string(),
            base_color: Vec3::splat(0.8),
            base_color_texture: None,
            emission: Vec3::ZERO,
            emission_texture: None,
            opacity: 1.0,
            opacity_texture: None,
            alpha_cutoff: 0.5,
            stochastic_opacity: false,
            double_sided: false,
            metallic: 0.0,
            roughness: 1.0,
            metallic_roughness_texture: None,
            specular_f0: Vec3::splat(dielectric_f0(1.5)),
            specular_color_texture: None,
            specular_weight: 0.0,
            normal_texture: None,
        }
    }

    /// Whether the material reflects only diffusely: no metal and no specular
    /// layer, so that its BSDF needs neither the outgoing direction nor a lobe choice.
    #[inline]
    pub fn is_lambertian(&self) -> bool {
        self.metallic == 0.0 && self.specular_weight == 0.0
    }

    #[inline]
    pub fn is_emissive(&self) -> bool {
        self.emission.max_element() > 0.0
    }

    /// Whether opacity can ever drop below the cutoff, so that rays must test it.
    pub fn is_cut_out(&self) -> bool {
        self.opacity_texture.is_some()
            || self.opacity < self.alpha_cutoff
            || (self.stochastic_opacity && self.opacity < 1.0)
    }

    /// Whether a face hit with cosine `front_cosine` against its front normal emits.
    #[inline]
    pub fn emits_towards(&self, front_cosine: f32) -> bool {
        self.is_emissive() && (front_cosine > 0.0 || (self.double_sided && front_cosine < 0.0))
    }
}

/// Axis-aligned bounds of the scene's geometry.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Bounds {
    pub min: Vec3,
    pub max: Vec3,
}

impl Bounds {
    pub fn center(&self) -> Vec3 {
        0.5 * (self.min + self.max)
    }

    pub fn radius(&self) -> f32 {
        0.5 * (self.max - self.min).length()
    }
}

#[derive(Clone, Debug)]
pub struct Scene {
    /// The file or folder the scene was loaded from.
    pub source: PathBuf,
    pub triangles: Vec<Triangle>,
    pub materials: Vec<Material>,
    pub textures: Vec<Texture>,
    pub environment: Environment,
    /// The scene's own camera path (`camera.toml`, or the glTF's camera), if it has one.
    pub camera: Option<CameraPath>,
    /// Where `camera` came from, as frame headers record it.
    pub camera_source: String,
    /// Things in the input that were ignored or replaced by a documented fallback.
    pub warnings: Vec<String>,
    /// Every file the scene was made from (geometry, materials, textures,
    /// camera.toml, scene.toml), for [`Scene::digest`].
    pub files: Vec<PathBuf>,
}

/// The largest emitted radiance a material may have: far above any emitter of
/// the shipped and external scenes, and far enough below f32's range (3.4e38)
/// that a sample's product with throughput and inverse pdf stays finite.
pub const MAX_EMISSION: f32 = 1e12;

impl Scene {
    /// Loads a scene file, or a folder holding one scene file plus optional
    /// `camera.toml` and `scene.toml`.
    pub fn load(path: &Path) -> Result<Self, SceneError> {
        Self::load_with(path, &GltfOptions::default())
    }

    /// [`Scene::load`] with a choice of glTF camera and animation frame rate.
    pub fn load_with(path: &Path, gltf_options: &GltfOptions) -> Result<Self, SceneError> {
        let metadata = std::fs::metadata(path).map_err(|err| SceneError::io(path, err))?;
        let (geometry_path, folder) =
            if metadata.is_dir() { (find_geometry_file(path)?, Some(path)) } else { (path.to_path_buf(), None) };
        let mut scene = match extension(&geometry_path).as_deref() {
            Some("obj") if gltf_options.camera_name.is_some() => {
                return Err(SceneError::invalid(
                    &geometry_path,
                    "--camera-name chooses a glTF camera, but this is an OBJ scene: give its camera path \
                     with camera.toml beside it or --camera FILE",
                ));
            }
            Some("obj") => obj::load(&geometry_path)?,
            Some("gltf" | "glb") => gltf::load(&geometry_path, gltf_options)?,
            _ => {
                return Err(SceneError::invalid(&geometry_path, "unknown scene format (expected .obj, .gltf or .glb)"));
            }
        };
        scene.source = path.to_path_buf();
        if let Some(folder) = folder {
            let camera_file = folder.join("camera.toml");
            if camera_file.is_file() {
                scene.camera = Some(CameraPath::load(&camera_file)?);
                scene.camera_source = camera_file.display().to_string();
                scene.files.push(camera_file);
            }
            let environment_file = folder.join("scene.toml");
            if environment_file.is_file() {
                scene.set_environment_file(&environment_file)?;
            }
        }
        scene.validate_materials(&geometry_path)?;
        scene.validate_geometry(&geometry_path)?;
        tangents::generate(&mut scene.triangles, &scene.materials);
        if !scene.has_emitters() {
            scene.warnings.push(format!(
                "{}: the scene has no emitters (no emissive material, light, sky or sun); it renders black",
                path.display()
            ));
        }
        Ok(scene)
    }

    /// Takes sky and sun from a `scene.toml`-format file, replacing any the
    /// scene had; they join the lights the geometry file brought.
    pub fn set_environment_file(&mut self, path: &Path) -> Result<(), SceneError> {
        let Environment { sky, sun, .. } = Environment::load(path)?;
        self.environment.sky = sky;
        self.environment.sun = sun;
        self.files.push(path.to_path_buf());
        if self.has_emitters() {
            self.warnings.retain(|warning| !warning.contains("has no emitters"));
        }
        Ok(())
    }

    /// SHA-256 over the names and contents of the scene's files: what a frame
    /// on disk records so that a changed scene is never mistaken for the old one.
    pub fn digest(&self) -> Result<String, SceneError> {
        let mut files = self.files.clone();
        files.sort();
        files.dedup();
        let mut hasher = Sha256::new();
        for file in &files {
            let bytes = files::read(file, reading::MAX_GEOMETRY_BYTES)?;
            hasher.update(file.file_name().unwrap_or_default().as_encoded_bytes());
            hasher.update((bytes.len() as u64).to_le_bytes());
            hasher.update(&bytes);
        }
        Ok(hex(&hasher.finalize()))
    }

    pub fn has_emitters(&self) -> bool {
        self.environment.sky.is_some()
            || self.environment.sun.is_some()
            || !self.environment.lights.is_empty()
            || self.triangles.iter().any(|triangle| self.materials[triangle.material as usize].is_emissive())
    }

    pub fn bounds(&self) -> Bounds {
        let mut bounds = Bounds { min: Vec3::splat(f32::INFINITY), max: Vec3::splat(f32::NEG_INFINITY) };
        for position in self.triangles.iter().flat_map(|triangle| triangle.positions) {
            bounds.min = bounds.min.min(position);
            bounds.max = bounds.max.max(position);
        }
        bounds
    }

    /// The camera path to render: the scene's own, or one framing its bounds.
    pub fn camera_path(&self) -> CameraPath {
        self.camera.clone().unwrap_or_else(|| CameraPath::framing(self.bounds()))
    }

    /// The camera path a render uses, with what the frames' headers record
    /// as its source: `file`'s where given, else the scene's own.
    pub fn camera_path_or(&self, file: Option<&Path>) -> Result<(CameraPath, String), SceneError> {
        Ok(match file {
            Some(file) => (CameraPath::load(file)?, file.display().to_string()),
            None => (self.camera_path(), self.camera_path_source()),
        })
    }

    /// Where [`Scene::camera_path`] comes from.
    pub fn camera_path_source(&self) -> String {
        match self.camera {
            Some(_) => self.camera_source.clone(),
            None => "default framing of the scene bounds".to_string(),
        }
    }

    /// Refuses materials whose colours are not numbers, whose emission is
    /// negative or above [`MAX_EMISSION`], and clamps reflectance and opacity
    /// to [0, 1] with one warning per material: a renderer that took them as
    /// they are would drop most samples as non-finite or reflect more light
    /// than arrives, and exit as if nothing were wrong.
    fn validate_materials(&mut self, geometry_path: &Path) -> Result<(), SceneError> {
        // An OBJ's materials are written in its material libraries: the
        // message names them, where a user fixes the value.
        let libraries: Vec<String> = self
            .files
            .iter()
            .filter(|file| file.extension().is_some_and(|extension| extension.eq_ignore_ascii_case("mtl")))
            .map(|file| file.display().to_string())
            .collect();
        let defined_in =
            if libraries.is_empty() { String::new() } else { format!(" (defined in {})", libraries.join(" or ")) };
        for material in &mut self.materials {
            let name = &material.name;
            let values = [material.base_color.to_array(), material.emission.to_array(), [material.opacity; 3]];
            if values.iter().flatten().any(|v| !v.is_finite()) {
                return Err(SceneError::invalid(
                    geometry_path,
                    format!(
                        "material `{name}`{defined_in} has a value that is not a finite number (base colour {:?}, emission {:?}, opacity {})",
                        material.base_color.to_array(),
                        material.emission.to_array(),
                        material.opacity
                    ),
                ));
            }
            let scale = material.normal_texture.map_or(1.0, |map| map.scale);
            let glossy = [material.metallic, material.roughness, material.specular_weight, scale];
            if glossy.iter().chain(&material.specular_f0.to_array()).any(|v| !v.is_finite()) {
                return Err(SceneError::invalid(
                    geometry_path,
                    format!(
                        "material `{name}`{defined_in} has a value that is not a finite number (metallic {}, roughness {}, \
                         specular f0 {:?}, specular weight {}, normal scale {scale})",
                        material.metallic,
                        material.roughness,
                        material.specular_f0.to_array(),
                        material.specular_weight
                    ),
                ));
            }
            if material.emission.min_element() < 0.0 || material.emission.max_element() > MAX_EMISSION {
                return Err(SceneError::invalid(
                    geometry_path,
                    format!(
                        "material `{name}`{defined_in} emits {:?}: emission must lie in [0, {MAX_EMISSION:e}]",
                        material.emission.to_array()
                    ),
                ));
            }
            let base_color = material.base_color.clamp(Vec3::ZERO, Vec3::ONE);
            let opacity = material.opacity.clamp(0.0, 1.0);
            if base_color != material.base_color || opacity != material.opacity {
                self.warnings.push(format!(
                    "{}: material `{name}`{defined_in} has base colour {:?} and opacity {}; clamped to [0, 1]",
                    geometry_path.display(),
                    material.base_color.to_array(),
                    material.opacity
                ));
                material.base_color = base_color;
                material.opacity = opacity;
            }
        }
        Ok(())
    }

    /// Refuses non-finite vertices and empty scenes; drops zero-area triangles
    /// with one warning, since they can never be hit and would confuse light sampling.
    fn validate_geometry(&mut self, geometry_path: &Path) -> Result<(), SceneError> {
        if let Some(index) =
            self.triangles.iter().position(|triangle| !triangle.positions.iter().all(|p| p.is_finite()))
        {
            return Err(SceneError::invalid(
                geometry_path,
                format!("triangle {index} has a NaN or infinite vertex position"),
            ));
        }
        let before = self.triangles.len();
        self.triangles.retain(|triangle| triangle.area() > 0.0);
        let dropped = before - self.triangles.len();
        if dropped > 0 {
            self.warnings
                .push(format!("{}: dropped {dropped} degenerate (zero-area) triangles", geometry_path.display()));
        }
        if self.triangles.is_empty() {
            return Err(SceneError::invalid(geometry_path, "the scene has no triangles"));
        }
        Ok(())
    }
}

pub(crate) fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|byte| format!("{byte:02x}")).collect()
}

fn extension(path: &Path) -> Option<String> {
    path.extension().map(|ext| ext.to_string_lossy().to_ascii_lowercase())
}

fn find_geometry_file(folder: &Path) -> Result<PathBuf, SceneError> {
    let entries = std::fs::read_dir(folder).map_err(|err| SceneError::io(folder, err))?;
    let mut candidates = Vec::new();
    for entry in entries {
        let path = entry.map_err(|err| SceneError::io(folder, err))?.path();
        if matches!(extension(&path).as_deref(), Some("obj" | "gltf" | "glb")) {
            candidates.push(path);
        }
    }
    candidates.sort();
    match candidates.len() {
        1 => Ok(candidates.remove(0)),
        0 => Err(SceneError::invalid(folder, "the folder holds no .obj, .gltf or .glb file")),
        _ => Err(SceneError::invalid(
            folder,
            format!(
                "the folder holds several scene files ({}); name one of them",
                candidates
                    .iter()
                    .map(|p| p.file_name().unwrap_or_default().to_string_lossy().into_owned())
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
        )),
    }
}
