//! glTF 2.0 (`.gltf` with external or embedded buffers, and `.glb`) through the
//! gltf crate, into the same plain data as OBJ.
//!
//! Real files often fail the crate's validation for reasons that do not matter
//! here (vendor extensions marked required, textures whose image is missing), so
//! the document is validated by sppkit itself: those cases become warnings and
//! anything else is an error naming the element. Only the images that textures
//! use are decoded. What sppkit does not support is a one-line warning naming it.

use std::collections::{BTreeSet, HashMap};
use std::path::{Path, PathBuf};

use glam::{Mat3, Mat4, Quat, Vec2, Vec3};
use gltf::animation::Interpolation;
use gltf::json::validation::Validate;

use crate::cameras::{CameraKey, CameraPath};
use crate::lights::PunctualLight;
use crate::textures::{IDENTITY_UV_TRANSFORM, Texture, TextureChannel, TextureRef, Wrap};
use crate::{Environment, Material, NormalMap, Scene, SceneError, Triangle, dielectric_f0, reading};

/// How a glTF camera becomes a camera path.
#[derive(Clone, Debug)]
pub struct GltfOptions {
    /// Frames per second at which animations are sampled.
    pub fps: f32,
    /// The camera (node or camera name) to use; the first one when `None`.
    pub camera_name: Option<String>,
}

impl Default for GltfOptions {
    fn default() -> Self {
        Self { fps: 24.0, camera_name: None }
    }
}

const SUPPORTED_EXTENSIONS: [&str; 5] = [
    "KHR_lights_punctual",
    "KHR_materials_emissive_strength",
    "KHR_materials_ior",
    "KHR_materials_specular",
    "KHR_texture_transform",
];

/// Where a glTF URI that is not a `data:` URI points: `file:` URIs as they
/// are, others percent-decoded relative to the file's folder (as the gltf
/// crate reads them).
fn uri_file(folder: &Path, uri: &str) -> Option<(String, PathBuf)> {
    if uri.starts_with("data:") {
        return None;
    }
    let reference = match uri.strip_prefix("file://").or_else(|| uri.strip_prefix("file:")) {
        Some(file) => file.to_string(),
        None => percent_encoding::percent_decode_str(uri).decode_utf8_lossy().into_owned(),
    };
    let file = folder.join(&reference);
    Some((reference, file))
}

/// The buffers and the geometry read out of them are in memory at once: a
/// scene whose buffers declare more than half the memory `available` is
/// refused before any is read.
fn check_buffers_fit(document: &gltf::Document, path: &Path, available: Option<u64>) -> Result<(), SceneError> {
    let declared: u64 = document.buffers().map(|buffer| buffer.length() as u64).sum();
    let needed = declared.saturating_mul(2);
    match available {
        Some(available) if needed > available => Err(SceneError::invalid(
            path,
            format!(
                "its buffers declare {:.1} GiB (byteLength), and loading them with the geometry they hold needs \
                 about {:.1} GiB; this machine has {:.1} GiB available",
                declared as f64 / files::GIB,
                needed as f64 / files::GIB,
                available as f64 / files::GIB
            ),
        )),
        _ => Ok(()),
    }
}

/// Every buffer's bytes: a file's first `byteLength` bytes (only a regular
/// file, and never more than the buffer declares), a `data:` URI, or the
/// GLB's binary chunk.
fn load_buffers(
    document: &gltf::Document,
    path: &Path,
    folder: &Path,
    mut blob: Option<Vec<u8>>,
    warnings: &mut Vec<String>,
) -> Result<Vec<gltf::buffer::Data>, SceneError> {
    check_buffers_fit(document, path, files::available_memory_bytes())?;
    let mut buffers = Vec::new();
    for buffer in document.buffers() {
        let declared = buffer.length() as u64;
        let source = buffer.source();
        let mut bytes = match source {
            gltf::buffer::Source::Uri(uri) if let Some((reference, file)) = uri_file(folder, uri) => {
                if reading::leaves_folder(Path::new(&reference)) {
                    warnings.push(reading::outside_warning(path, &reference, &file));
                }
                let bytes = files::read_prefix(&file, declared, reading::MAX_GEOMETRY_BYTES)?;
                if (bytes.len() as u64) < declared {
                    return Err(SceneError::invalid(
                        &file,
                        format!(
                            "holds {} bytes, fewer than the byteLength {declared} that buffer {} of {} declares",
                            bytes.len(),
                            buffer.index(),
                            path.display()
                        ),
                    ));
                }
                bytes
            }
            source => {
                gltf::buffer::Data::from_source_and_blob(source, None, &mut blob)
                    .map_err(|err| SceneError::invalid(path, format!("cannot load buffer {}: {err}", buffer.index())))?
                    .0
            }
        };
        while bytes.len() % 4 != 0 {
            bytes.push(0);
        }
        buffers.push(gltf::buffer::Data(bytes));
    }
    Ok(buffers)
}

/// Deepest node hierarchy accepted; deeper ones are cycles in a broken file.
const MAX_DEPTH: usize = 256;

pub fn load(path: &Path, options: &GltfOptions) -> Result<Scene, SceneError> {
    let bytes = files::read(path, reading::MAX_GEOMETRY_BYTES)?;
    let gltf::Gltf { document, blob } = gltf::Gltf::from_slice_without_validation(&bytes)
        .map_err(|err| SceneError::invalid(path, format!("cannot parse glTF: {err}")))?;
    let mut warnings = Vec::new();
    let missing_images = validate(&document, path, &mut warnings)?;
    let folder = path.parent().unwrap_or(Path::new("."));
    let buffers = load_buffers(&document, path, folder, blob, &mut warnings)?;

    let mut loader = Loader {
        path,
        folder,
        document: &document,
        buffers: &buffers,
        missing_images,
        textures: Vec::new(),
        decoded_images: HashMap::new(),
        triangles: Vec::new(),
        lights: Vec::new(),
        cameras: Vec::new(),
        warnings,
        skipped_primitives: 0,
    };
    let mut materials: Vec<Material> = document.materials().map(|m| loader.material(&m)).collect();
    let default_material = materials.len() as u32;
    // The specification's default material: white, metallic 1 and roughness 1.
    materials.push(Material {
        base_color: Vec3::ONE,
        metallic: 1.0,
        specular_weight: 1.0,
        ..Material::fallback("gltf-default")
    });

    let scene = document
        .default_scene()
        .or_else(|| document.scenes().next())
        .ok_or_else(|| SceneError::invalid(path, "the file has no scene"))?;
    let parents = parent_map(&document);
    for node in scene.nodes() {
        loader.visit(&node, Mat4::IDENTITY, default_material, 0)?;
    }
    if loader.skipped_primitives > 0 {
        loader.warnings.push(format!(
            "{}: skipped {} point or line primitives (only triangles are rendered)",
            path.display(),
            loader.skipped_primitives
        ));
    }
    let (camera, camera_source) = loader.camera_path(&parents, options)?.unzip();

    let mut files = vec![path.to_path_buf()];
    for buffer in document.buffers() {
        if let gltf::buffer::Source::Uri(uri) = buffer.source()
            && let Some((_, file)) = uri_file(folder, uri)
        {
            files.push(file);
        }
    }
    files.extend(loader.textures.iter().map(|t| t.path.clone()).filter(|p| p.is_file()));
    files.retain(|file| file.is_file());
    let Loader { triangles, lights, textures, warnings, .. } = loader;
    Ok(Scene {
        source: path.to_path_buf(),
        triangles,
        materials,
        textures,
        environment: Environment { lights, ..Environment::default() },
        camera,
        camera_source: camera_source.unwrap_or_default(),
        warnings,
        files,
    })
}

/// Runs the glTF validation; returns the images that textures name but that
/// do not exist. Unsupported extensions, even required ones, are warnings.
fn validate(document: &gltf::Document, path: &Path, warnings: &mut Vec<String>) -> Result<BTreeSet<usize>, SceneError> {
    let root = document.as_json();
    let used: BTreeSet<&str> =
        root.extensions_used.iter().chain(root.extensions_required.iter()).map(String::as_str).collect();
    for extension in used.into_iter().filter(|e| !SUPPORTED_EXTENSIONS.contains(e)) {
        let required = if root.extensions_required.iter().any(|e| e == extension) { " (marked required)" } else { "" };
        warnings.push(format!("{}: ignoring glTF extension {extension}{required}: not supported yet", path.display()));
    }
    let mut missing_images = BTreeSet::new();
    let mut sourceless = Vec::new();
    for (index, texture) in root.textures.iter().enumerate() {
        let source = texture.source.value();
        if source >= root.images.len() {
            missing_images.insert(source);
            sourceless.push(index.to_string());
        }
    }
    if !sourceless.is_empty() {
        warnings.push(format!(
            "{}: {} textures name no existing PNG/JPEG image (textures {}); they are ignored",
            path.display(),
            sourceless.len(),
            sourceless.join(", ")
        ));
    }
    // gltf-json's own validation indexes a primitive's POSITION accessor
    // before it checks that the accessor exists (found by `bench/fuzz.sh`).
    for (m, mesh) in root.meshes.iter().enumerate() {
        for (p, primitive) in mesh.primitives.iter().enumerate() {
            let referenced = primitive.attributes.values().chain(primitive.indices.iter());
            if let Some(missing) = referenced.map(|index| index.value()).find(|&index| index >= root.accessors.len()) {
                return Err(SceneError::invalid(
                    path,
                    format!("invalid glTF: meshes[{m}].primitives[{p}] uses accessor {missing}, which does not exist"),
                ));
            }
        }
    }
    let mut errors = Vec::new();
    root.validate(root, gltf::json::Path::new, &mut |location: &dyn Fn() -> gltf::json::Path, error| {
        let location = location().to_string();
        let benign = location.starts_with("extensionsRequired")
            || (location.starts_with("textures[") && location.ends_with("].source"));
        if !benign {
            errors.push(format!("{location}: {error}"));
        }
    });
    // The gltf crate's readers trust component types that its validation
    // (which this loader runs without) would have checked, and panic
    // otherwise (found by `bench/fuzz.sh`). Only a document that passed that
    // validation can be walked to find them.
    if errors.is_empty() {
        errors = accessor_type_errors(document);
    }
    match errors.first() {
        None => Ok(missing_images),
        Some(first) => Err(SceneError::invalid(
            path,
            format!(
                "invalid glTF: {first}{}",
                if errors.len() > 1 { format!(" (and {} more)", errors.len() - 1) } else { String::new() }
            ),
        )),
    }
}

/// The accessors this loader reads whose component type or shape glTF does
/// not allow for their use, and images with no source the gltf crate can
/// name.
fn accessor_type_errors(document: &gltf::Document) -> Vec<String> {
    use gltf::accessor::{DataType, Dimensions};
    use gltf::animation::Property;
    use gltf::mesh::Semantic;
    const NORMALIZED: [DataType; 5] = [DataType::I8, DataType::U8, DataType::I16, DataType::U16, DataType::F32];
    let mut errors: Vec<String> = document
        .as_json()
        .images
        .iter()
        .enumerate()
        .filter(|(_, image)| match (&image.uri, &image.buffer_view) {
            (Some(_), None) => false,
            (None, Some(_)) => image.mime_type.is_none(),
            _ => true,
        })
        .map(|(index, _)| format!("images[{index}]: needs a uri, or a bufferView with a mimeType"))
        .collect();
    let mut unknown_paths = Vec::new();
    let mut check = |accessor: gltf::Accessor, types: &[DataType], dimensions: Dimensions, used_as: String| {
        if !types.contains(&accessor.data_type()) || accessor.dimensions() != dimensions {
            errors.push(format!(
                "accessors[{}]: {:?} {:?} cannot be {used_as} (glTF allows {types:?} {dimensions:?})",
                accessor.index(),
                accessor.data_type(),
                accessor.dimensions()
            ));
        }
    };
    for mesh in document.meshes() {
        for primitive in mesh.primitives() {
            let at = format!("meshes[{}].primitives[{}]", mesh.index(), primitive.index());
            if let Some(indices) = primitive.indices() {
                check(
                    indices,
                    &[DataType::U8, DataType::U16, DataType::U32],
                    Dimensions::Scalar,
                    format!("{at} indices"),
                );
            }
            for (semantic, accessor) in primitive.attributes() {
                let (types, dimensions): (&[DataType], _) = match semantic {
                    Semantic::Positions | Semantic::Normals => (&[DataType::F32], Dimensions::Vec3),
                    Semantic::TexCoords(_) => (&[DataType::U8, DataType::U16, DataType::F32], Dimensions::Vec2),
                    _ => continue,
                };
                check(accessor, types, dimensions, format!("{at} {semantic:?}"));
            }
        }
    }
    for animation in document.animations() {
        for channel in animation.channels() {
            let at = format!("animations[{}].channels[{}]", animation.index(), channel.index());
            let sampler = channel.sampler();
            check(sampler.input(), &[DataType::F32], Dimensions::Scalar, format!("{at} input"));
            // gltf-json's validation lets an unknown target path through.
            let json = &document.as_json().animations[animation.index()].channels[channel.index()];
            let gltf::json::validation::Checked::Valid(property) = json.target.path else {
                unknown_paths.push(format!("{at}: the target path is not one glTF defines"));
                continue;
            };
            let (types, dimensions): (&[DataType], _) = match property {
                Property::Translation | Property::Scale => (&[DataType::F32], Dimensions::Vec3),
                Property::Rotation => (&NORMALIZED, Dimensions::Vec4),
                Property::MorphTargetWeights => (&NORMALIZED, Dimensions::Scalar),
            };
            check(sampler.output(), types, dimensions, format!("{at} output"));
        }
    }
    errors.extend(unknown_paths);
    errors
}

struct Loader<'a> {
    path: &'a Path,
    folder: &'a Path,
    document: &'a gltf::Document,
    buffers: &'a [gltf::buffer::Data],
    missing_images: BTreeSet<usize>,
    textures: Vec<Texture>,
    /// glTF image index to decoded texture, or `None` where decoding failed.
    decoded_images: HashMap<usize, Option<u32>>,
    triangles: Vec<Triangle>,
    lights: Vec<PunctualLight>,
    /// Every camera node met: (node index, node name, camera name, yfov in radians).
    cameras: Vec<(usize, String, String, f32)>,
    warnings: Vec<String>,
    skipped_primitives: usize,
}

impl Loader<'_> {
    fn material(&mut self, material: &gltf::Material) -> Material {
        let name =
            material.name().map_or_else(|| format!("material {}", material.index().unwrap_or(0)), str::to_string);
        let pbr = material.pbr_metallic_roughness();
        let [r, g, b, a] = pbr.base_color_factor();
        let base_color_texture = pbr.base_color_texture().and_then(|info| {
            self.texture_ref(&info.texture(), info.tex_coord(), info.texture_transform(), TextureChannel::Rgb)
        });
        let emission_texture = material.emissive_texture().and_then(|info| {
            self.texture_ref(&info.texture(), info.tex_coord(), info.texture_transform(), TextureChannel::Rgb)
        });
        let metallic_roughness_texture = pbr.metallic_roughness_texture().and_then(|info| {
            self.texture_ref(&info.texture(), info.tex_coord(), info.texture_transform(), TextureChannel::Linear)
        });
        let normal_texture = material.normal_texture().and_then(|normal| {
            if normal.extension_value("KHR_texture_transform").is_some() {
                self.warnings.push(format!(
                    "{}: material `{name}`: KHR_texture_transform on a normal texture is not read; it is untransformed",
                    self.path.display()
                ));
            }
            let texture = self.texture_ref(&normal.texture(), normal.tex_coord(), None, TextureChannel::Linear)?;
            Some(NormalMap { texture, scale: normal.scale() })
        });
        // KHR_materials_specular scales the dielectric layer: its colour the f0
        // the index of refraction gives, its factor the whole Fresnel term.
        let specular = material.specular();
        let specular_color = specular.as_ref().map_or([1.0; 3], |s| s.specular_color_factor());
        let specular_color_texture = specular.as_ref().and_then(|s| s.specular_color_texture()).and_then(|info| {
            self.texture_ref(&info.texture(), info.tex_coord(), info.texture_transform(), TextureChannel::Rgb)
        });
        if specular.as_ref().is_some_and(|s| s.specular_texture().is_some()) {
            self.warnings.push(format!(
                "{}: material `{name}`: KHR_materials_specular's specularTexture is not read; its factor alone applies",
                self.path.display()
            ));
        }
        let mut result = Material {
            name,
            base_color: Vec3::new(r, g, b),
            base_color_texture,
            emission: Vec3::from(material.emissive_factor()) * material.emissive_strength().unwrap_or(1.0),
            emission_texture,
            opacity: 1.0,
            opacity_texture: None,
            alpha_cutoff: 0.5,
            stochastic_opacity: false,
            double_sided: material.double_sided(),
            metallic: pbr.metallic_factor(),
            roughness: pbr.roughness_factor(),
            metallic_roughness_texture,
            specular_f0: Vec3::from(specular_color) * dielectric_f0(material.ior().unwrap_or(1.5)),
            specular_color_texture,
            specular_weight: specular.as_ref().map_or(1.0, |s| s.specular_factor()),
            normal_texture,
        };
        match material.alpha_mode() {
            gltf::material::AlphaMode::Opaque => {}
            mode => {
                result.opacity = a;
                result.opacity_texture =
                    base_color_texture.map(|t| TextureRef { channel: TextureChannel::Opacity, ..t });
                result.alpha_cutoff = material.alpha_cutoff().unwrap_or(0.5);
                result.stochastic_opacity = mode == gltf::material::AlphaMode::Blend;
            }
        }
        result
    }

    fn texture_ref(
        &mut self,
        texture: &gltf::Texture,
        tex_coord: u32,
        transform: Option<gltf::texture::TextureTransform>,
        channel: TextureChannel,
    ) -> Option<TextureRef> {
        let image_index = self.document.as_json().textures[texture.index()].source.value();
        if self.missing_images.contains(&image_index) {
            return None;
        }
        let index = self.decode_image(image_index)?;
        let uv_set = transform.as_ref().and_then(|t| t.tex_coord()).unwrap_or(tex_coord);
        if uv_set > 1 {
            self.warnings.push(format!(
                "{}: texture {} uses UV set {uv_set}; only sets 0 and 1 are read",
                self.path.display(),
                texture.index()
            ));
            return None;
        }
        let uv_transform = transform.map_or(IDENTITY_UV_TRANSFORM, |t| {
            let ([ox, oy], rotation, [sx, sy]) = (t.offset(), t.rotation(), t.scale());
            let (sin, cos) = rotation.sin_cos();
            // KHR_texture_transform: translation x rotation x scale.
            [cos * sx, sin * sy, ox, -sin * sx, cos * sy, oy]
        });
        let sampler = texture.sampler();
        let wrap = |mode| match mode {
            gltf::texture::WrappingMode::Repeat => Wrap::Repeat,
            gltf::texture::WrappingMode::MirroredRepeat => Wrap::MirroredRepeat,
            gltf::texture::WrappingMode::ClampToEdge => Wrap::ClampToEdge,
        };
        Some(TextureRef {
            index,
            channel,
            uv_set: uv_set as u8,
            transform: uv_transform,
            wrap: [wrap(sampler.wrap_s()), wrap(sampler.wrap_t())],
            nearest: sampler.mag_filter() == Some(gltf::texture::MagFilter::Nearest),
        })
    }

    fn decode_image(&mut self, image_index: usize) -> Option<u32> {
        if let Some(decoded) = self.decoded_images.get(&image_index) {
            return *decoded;
        }
        let image = self.document.images().nth(image_index)?;
        let (label, file, checked) = match image.source() {
            gltf::image::Source::Uri { uri, .. } if let Some((reference, file)) = uri_file(self.folder, uri) => {
                if reading::leaves_folder(Path::new(&reference)) {
                    self.warnings.push(reading::outside_warning(self.path, &reference, &file));
                }
                let checked =
                    files::check_regular_file(&file, reading::MAX_IMAGE_BYTES).map(|_| ()).map_err(SceneError::from);
                (uri.to_string(), file, checked)
            }
            gltf::image::Source::View { view, .. } => {
                // The gltf crate slices the buffer without checking the range.
                let available = self.buffers.get(view.buffer().index()).map_or(0, |data| data.0.len());
                let checked = if view.offset().saturating_add(view.length()) <= available {
                    Ok(())
                } else {
                    Err(SceneError::invalid(
                        self.path,
                        format!("bufferView {} reaches past the end of its buffer's data", view.index()),
                    ))
                };
                (format!("image {image_index}"), self.path.to_path_buf(), checked)
            }
            _ => (format!("image {image_index}"), self.path.to_path_buf(), Ok(())),
        };
        if let Err(err) = checked {
            self.warnings
                .push(format!("{}: cannot load {label} ({err}); textures using it are ignored", self.path.display()));
            self.decoded_images.insert(image_index, None);
            return None;
        }
        let decoded = match gltf::image::Data::from_source(image.source(), Some(self.folder), self.buffers) {
            Ok(data) => match texture_from(&data, file) {
                Some(texture) => {
                    self.textures.push(texture);
                    Some(self.textures.len() as u32 - 1)
                }
                None => {
                    self.warnings.push(format!(
                        "{}: {label} has pixel format {:?}, not supported; textures using it are ignored",
                        self.path.display(),
                        data.format
                    ));
                    None
                }
            },
            Err(err) => {
                self.warnings.push(format!(
                    "{}: cannot load {label} ({err}); textures using it are ignored",
                    self.path.display()
                ));
                None
            }
        };
        self.decoded_images.insert(image_index, decoded);
        decoded
    }

    fn visit(
        &mut self,
        node: &gltf::Node,
        parent: Mat4,
        default_material: u32,
        depth: usize,
    ) -> Result<(), SceneError> {
        if depth > MAX_DEPTH {
            return Err(SceneError::invalid(
                self.path,
                format!("node {} is nested more than {MAX_DEPTH} deep (a cycle?)", node.index()),
            ));
        }
        let world = parent * Mat4::from_cols_array_2d(&node.transform().matrix());
        if let Some(mesh) = node.mesh() {
            for primitive in mesh.primitives() {
                self.primitive(&mesh, &primitive, world, default_material)?;
            }
        }
        if let Some(camera) = node.camera() {
            match camera.projection() {
                gltf::camera::Projection::Perspective(perspective) => self.cameras.push((
                    node.index(),
                    node.name().unwrap_or_default().to_string(),
                    camera.name().unwrap_or_default().to_string(),
                    perspective.yfov(),
                )),
                gltf::camera::Projection::Orthographic(_) => self.warnings.push(format!(
                    "{}: orthographic camera on node {} is not supported and is skipped",
                    self.path.display(),
                    node.index()
                )),
            }
        }
        if let Some(light) = node.light() {
            self.light(&light, world);
        }
        for child in node.children() {
            self.visit(&child, world, default_material, depth + 1)?;
        }
        Ok(())
    }

    fn light(&mut self, light: &gltf::khr_lights_punctual::Light, world: Mat4) {
        let color = Vec3::from(light.color()) * light.intensity();
        let position = world.transform_point3(Vec3::ZERO);
        let direction = world.transform_vector3(Vec3::NEG_Z).normalize_or(Vec3::NEG_Z);
        self.lights.push(match light.kind() {
            gltf::khr_lights_punctual::Kind::Point => PunctualLight::Point { position, intensity: color },
            gltf::khr_lights_punctual::Kind::Directional => {
                PunctualLight::Directional { towards_light: -direction, irradiance: color }
            }
            gltf::khr_lights_punctual::Kind::Spot { inner_cone_angle, outer_cone_angle } => PunctualLight::Spot {
                position,
                direction,
                intensity: color,
                cos_inner: inner_cone_angle.cos(),
                cos_outer: outer_cone_angle.cos(),
            },
        });
    }

    fn primitive(
        &mut self,
        mesh: &gltf::Mesh,
        primitive: &gltf::Primitive,
        world: Mat4,
        default_material: u32,
    ) -> Result<(), SceneError> {
        use gltf::mesh::Mode;
        let element = format!("mesh {} primitive {}", mesh.index(), primitive.index());
        let invalid = |message: String| SceneError::invalid(self.path, format!("{element}: {message}"));
        if !matches!(primitive.mode(), Mode::Triangles | Mode::TriangleStrip | Mode::TriangleFan) {
            self.skipped_primitives += 1;
            return Ok(());
        }
        for (_, accessor) in primitive.attributes() {
            self.check_accessor(&accessor).map_err(invalid)?;
        }
        if let Some(indices) = primitive.indices() {
            self.check_accessor(&indices).map_err(invalid)?;
        }
        let reader = primitive.reader(|buffer| self.buffers.get(buffer.index()).map(|data| &data.0[..]));
        let positions: Vec<Vec3> = reader
            .read_positions()
            .ok_or_else(|| invalid("has no POSITION attribute".into()))?
            .map(|p| world.transform_point3(Vec3::from(p)))
            .collect();
        let normal_matrix = Mat3::from_mat4(world).inverse().transpose();
        let normals: Option<Vec<Vec3>> = reader
            .read_normals()
            .map(|normals| normals.map(|n| (normal_matrix * Vec3::from(n)).normalize_or_zero()).collect());
        // Tangents follow the surface, so they take the transform itself; a
        // mirroring one flips the bitangent's side.
        let handedness = if world.determinant() < 0.0 { -1.0 } else { 1.0 };
        let tangents: Option<Vec<[f32; 4]>> = reader.read_tangents().map(|tangents| {
            tangents
                .map(|[x, y, z, w]| {
                    let tangent = world.transform_vector3(Vec3::new(x, y, z)).normalize_or_zero();
                    [tangent.x, tangent.y, tangent.z, w.signum() * handedness]
                })
                .collect()
        });
        let uv_set = |set| -> Option<Vec<Vec2>> {
            reader.read_tex_coords(set).map(|uvs| uvs.into_f32().map(Vec2::from).collect())
        };
        let uv_sets = [uv_set(0), uv_set(1)];
        let count = positions.len();
        let other_counts = normals
            .iter()
            .map(Vec::len)
            .chain(tangents.iter().map(Vec::len))
            .chain(uv_sets.iter().flatten().map(Vec::len));
        if let Some(other) = other_counts.into_iter().find(|&other| other != count) {
            return Err(invalid(format!(
                "its attributes have different counts: POSITION has {count}, another {other}"
            )));
        }
        let indices: Vec<u32> = match reader.read_indices() {
            Some(indices) => indices.into_u32().collect(),
            None => (0..positions.len() as u32).collect(),
        };
        if let Some(bad) = indices.iter().find(|&&i| i as usize >= positions.len()) {
            return Err(invalid(format!("index {bad} is out of range for {} vertices", positions.len())));
        }
        let corners: Vec<[u32; 3]> = match primitive.mode() {
            Mode::Triangles => indices.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect(),
            Mode::TriangleStrip => (2..indices.len())
                .map(|i| {
                    if i % 2 == 0 {
                        [indices[i - 2], indices[i - 1], indices[i]]
                    } else {
                        [indices[i - 1], indices[i - 2], indices[i]]
                    }
                })
                .collect(),
            _ => (2..indices.len()).map(|i| [indices[0], indices[i - 1], indices[i]]).collect(),
        };
        // A mirroring transform turns counter-clockwise faces clockwise.
        let mirrored = world.determinant() < 0.0;
        let material = primitive.material().index().map_or(default_material, |i| i as u32);
        for mut corner in corners {
            if mirrored {
                corner.swap(1, 2);
            }
            let [a, b, c] = corner.map(|i| i as usize);
            let triangle_positions = [positions[a], positions[b], positions[c]];
            let geometric = (triangle_positions[1] - triangle_positions[0])
                .cross(triangle_positions[2] - triangle_positions[0])
                .normalize_or_zero();
            let vertex_normals =
                [a, b, c].map(|i| normals.as_ref().map(|n| n[i]).filter(|n| *n != Vec3::ZERO).unwrap_or(geometric));
            let uvs = uv_sets.each_ref().map(|set| [a, b, c].map(|i| set.as_ref().map_or(Vec2::ZERO, |uvs| uvs[i])));
            let tangents = tangents.as_ref().map(|t| [t[a], t[b], t[c]]);
            self.triangles.push(Triangle {
                positions: triangle_positions,
                normals: vertex_normals,
                uvs,
                tangents,
                material,
            });
        }
        Ok(())
    }

    /// The bounds the gltf crate's reader trusts without checking.
    fn check_accessor(&self, accessor: &gltf::Accessor) -> Result<(), String> {
        let Some(view) = accessor.view() else { return Ok(()) };
        let buffer_length = self.buffers[view.buffer().index()].len();
        if view.offset() + view.length() > buffer_length {
            return Err(format!(
                "buffer view {} ends at byte {} but buffer {} holds {buffer_length}",
                view.index(),
                view.offset() + view.length(),
                view.buffer().index()
            ));
        }
        if accessor.count() == 0 {
            return Ok(());
        }
        let stride = view.stride().unwrap_or(accessor.size());
        let end = accessor.offset() + stride * (accessor.count() - 1) + accessor.size();
        if end > view.length() {
            return Err(format!(
                "accessor {} needs {end} bytes of buffer view {}, which holds {}",
                accessor.index(),
                view.index(),
                view.length()
            ));
        }
        Ok(())
    }

    /// The chosen camera's path, with a description of where it came from: one key per frame of the animations that move
    /// it or its ancestors, or a still camera.
    fn camera_path(
        &mut self,
        parents: &HashMap<usize, usize>,
        options: &GltfOptions,
    ) -> Result<Option<(CameraPath, String)>, SceneError> {
        let chosen = match &options.camera_name {
            Some(name) => Some(
                self.cameras.iter().find(|(_, node, camera, _)| node == name || camera == name).ok_or_else(|| {
                    let names: Vec<String> = self
                        .cameras
                        .iter()
                        .map(|(_, node, camera, _)| format!("`{node}` (camera `{camera}`)"))
                        .collect();
                    let has = if names.is_empty() {
                        "the file has no cameras".to_string()
                    } else {
                        format!("the file has {}", names.join(", "))
                    };
                    SceneError::invalid(self.path, format!("no camera named `{name}`; {has}"))
                })?,
            ),
            None => self.cameras.first(),
        };
        let Some((node, node_name, camera_name, yfov)) = chosen.cloned() else { return Ok(None) };
        let label =
            [node_name, camera_name].into_iter().find(|name| !name.is_empty()).unwrap_or(format!("node {node}"));
        let source = format!("glTF camera `{label}` of {} at {} fps", self.path.display(), options.fps);
        let mut chain = vec![node];
        while let Some(&parent) = parents.get(chain.last().unwrap()) {
            chain.push(parent);
        }
        chain.reverse();
        let animation = NodeAnimation::read(self.document, self.buffers, &chain);
        let frames = (animation.duration * options.fps).floor() as u32 + 1;
        let nodes: Vec<gltf::Node> = self.document.nodes().collect();
        let keys = (0..frames)
            .map(|frame| {
                let time = frame as f32 / options.fps;
                let world =
                    chain.iter().fold(Mat4::IDENTITY, |world, &index| world * animation.local(&nodes[index], time));
                let position = world.transform_point3(Vec3::ZERO);
                let forward = world.transform_vector3(Vec3::NEG_Z).normalize_or(Vec3::NEG_Z);
                let up = world.transform_vector3(Vec3::Y).normalize_or(Vec3::Y);
                CameraKey { frame, position, look_at: position + forward, up }
            })
            .collect();
        CameraPath::new(yfov.to_degrees(), keys)
            .map(|path| Some((path, source)))
            .map_err(|message| SceneError::invalid(self.path, format!("camera: {message}")))
    }
}

fn texture_from(data: &gltf::image::Data, path: PathBuf) -> Option<Texture> {
    use gltf::image::Format;
    let (channels, bytes_per_channel) = match data.format {
        Format::R8 => (1, 1),
        Format::R8G8 => (2, 1),
        Format::R8G8B8 => (3, 1),
        Format::R8G8B8A8 => (4, 1),
        Format::R16 => (1, 2),
        Format::R16G16 => (2, 2),
        Format::R16G16B16 => (3, 2),
        Format::R16G16B16A16 => (4, 2),
        _ => return None,
    };
    // 16-bit channels keep their high byte (little-endian storage).
    let pixel_bytes = channels * bytes_per_channel;
    let texels = data
        .pixels
        .chunks_exact(pixel_bytes)
        .map(|pixel| {
            let channel = |c: usize| pixel[c * bytes_per_channel + bytes_per_channel - 1];
            match channels {
                1 => [channel(0), channel(0), channel(0), 255],
                2 => [channel(0), channel(0), channel(0), channel(1)],
                3 => [channel(0), channel(1), channel(2), 255],
                _ => [channel(0), channel(1), channel(2), channel(3)],
            }
        })
        .collect();
    Some(Texture { path, width: data.width, height: data.height, texels, has_alpha: channels == 4 || channels == 2 })
}

fn parent_map(document: &gltf::Document) -> HashMap<usize, usize> {
    document.nodes().flat_map(|node| node.children().map(move |child| (child.index(), node.index()))).collect()
}

/// Sampled translation, rotation and scale channels of a set of nodes.
struct NodeAnimation {
    channels: HashMap<(usize, Property), Channel>,
    duration: f32,
}

#[derive(Clone, Copy, PartialEq, Eq, Hash)]
enum Property {
    Translation,
    Rotation,
    Scale,
}

struct Channel {
    times: Vec<f32>,
    /// Per key: xyzw (translation and scale leave w unused); for cubic splines
    /// three entries per key (in-tangent, value, out-tangent).
    values: Vec<[f32; 4]>,
    interpolation: Interpolation,
}

impl NodeAnimation {
    fn read(document: &gltf::Document, buffers: &[gltf::buffer::Data], nodes: &[usize]) -> Self {
        use gltf::animation::util::ReadOutputs;
        let mut channels = HashMap::new();
        let mut duration = 0.0f32;
        for animation in document.animations() {
            for channel in animation.channels() {
                let node = channel.target().node().index();
                if !nodes.contains(&node) {
                    continue;
                }
                let reader = channel.reader(|buffer| buffers.get(buffer.index()).map(|data| &data.0[..]));
                let (Some(inputs), Some(outputs)) = (reader.read_inputs(), reader.read_outputs()) else { continue };
                let times: Vec<f32> = inputs.collect();
                let (property, values): (Property, Vec<[f32; 4]>) = match outputs {
                    ReadOutputs::Translations(v) => {
                        (Property::Translation, v.map(|[x, y, z]| [x, y, z, 0.0]).collect())
                    }
                    ReadOutputs::Rotations(v) => (Property::Rotation, v.into_f32().collect()),
                    ReadOutputs::Scales(v) => (Property::Scale, v.map(|[x, y, z]| [x, y, z, 0.0]).collect()),
                    ReadOutputs::MorphTargetWeights(_) => continue,
                };
                let interpolation = channel.sampler().interpolation();
                let per_key = if interpolation == Interpolation::CubicSpline { 3 } else { 1 };
                if times.is_empty() || values.len() != times.len() * per_key {
                    continue;
                }
                duration = duration.max(*times.last().unwrap());
                channels.insert((node, property), Channel { times, values, interpolation });
            }
        }
        Self { channels, duration }
    }

    /// A node's local transform at `time`: its own TRS with animated channels
    /// replacing their property.
    fn local(&self, node: &gltf::Node, time: f32) -> Mat4 {
        let (translation, rotation, scale) = node.transform().decomposed();
        let value = |property, default: [f32; 4]| {
            self.channels.get(&(node.index(), property)).map_or(default, |channel| channel.sample(time, property))
        };
        let [tx, ty, tz, _] = value(Property::Translation, [translation[0], translation[1], translation[2], 0.0]);
        let [rx, ry, rz, rw] = value(Property::Rotation, rotation);
        let [sx, sy, sz, _] = value(Property::Scale, [scale[0], scale[1], scale[2], 0.0]);
        Mat4::from_scale_rotation_translation(
            Vec3::new(sx, sy, sz),
            Quat::from_xyzw(rx, ry, rz, rw).normalize(),
            Vec3::new(tx, ty, tz),
        )
    }
}

impl Channel {
    fn sample(&self, time: f32, property: Property) -> [f32; 4] {
        let cubic = self.interpolation == Interpolation::CubicSpline;
        let value_at = |key: usize| if cubic { self.values[3 * key + 1] } else { self.values[key] };
        let last = self.times.len() - 1;
        if time <= self.times[0] {
            return value_at(0);
        }
        if time >= self.times[last] {
            return value_at(last);
        }
        let key = self.times.partition_point(|&t| t <= time) - 1;
        let (t0, t1) = (self.times[key], self.times[key + 1]);
        let span = t1 - t0;
        let s = (time - t0) / span;
        match self.interpolation {
            Interpolation::Step => value_at(key),
            Interpolation::Linear if property == Property::Rotation => {
                let q0 = Quat::from_array(value_at(key));
                let q1 = Quat::from_array(value_at(key + 1));
                q0.slerp(q1, s).to_array()
            }
            Interpolation::Linear => {
                let (a, b) = (value_at(key), value_at(key + 1));
                std::array::from_fn(|i| a[i] + (b[i] - a[i]) * s)
            }
            Interpolation::CubicSpline => {
                let (v0, out0) = (self.values[3 * key + 1], self.values[3 * key + 2]);
                let (in1, v1) = (self.values[3 * (key + 1)], self.values[3 * (key + 1) + 1]);
                let (s2, s3) = (s * s, s * s * s);
                let result: [f32; 4] = std::array::from_fn(|i| {
                    (2.0 * s3 - 3.0 * s2 + 1.0) * v0[i]
                        + (s3 - 2.0 * s2 + s) * span * out0[i]
                        + (-2.0 * s3 + 3.0 * s2) * v1[i]
                        + (s3 - s2) * span * in1[i]
                });
                if property == Property::Rotation { Quat::from_array(result).normalize().to_array() } else { result }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two buffers that declare 6 GiB each need about 24 GiB loaded: refused
    /// on a machine with 16 GiB free before a byte is read, accepted with 32.
    #[test]
    fn buffers_declaring_more_than_half_the_free_memory_are_refused_with_the_figures() {
        let gib = 1u64 << 30;
        let json = format!(
            r#"{{"asset": {{"version": "2.0"}}, "buffers": [{{"uri": "a.bin", "byteLength": {0}}}, {{"uri": "b.bin", "byteLength": {0}}}]}}"#,
            6 * gib
        );
        let document = gltf::Gltf::from_slice(json.as_bytes()).unwrap().document;
        let path = Path::new("big.gltf");
        let message = check_buffers_fit(&document, path, Some(16 * gib)).unwrap_err().to_string();
        assert!(message.contains("big.gltf"), "{message}");
        assert!(message.contains("declare 12.0 GiB") && message.contains("needs about 24.0 GiB"), "{message}");
        assert!(message.contains("16.0 GiB available"), "{message}");
        check_buffers_fit(&document, path, Some(32 * gib)).unwrap();
        check_buffers_fit(&document, path, None).unwrap();
    }
}
