//! glTF files written by the tests, loaded and rendered.

use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicU64;

use glam::{Vec2, Vec3};
use render::camera::Camera;
use render::{RenderSettings, Renderer};
use scene::{CameraPose, GltfOptions, Scene};
use serde_json::{Value, json};

/// Accumulates a binary buffer with its views and accessors.
#[derive(Clone, Default)]
struct Builder {
    bin: Vec<u8>,
    views: Vec<Value>,
    accessors: Vec<Value>,
}

impl Builder {
    fn floats(&mut self, values: &[f32], kind: &str) -> usize {
        let components = match kind {
            "SCALAR" => 1,
            "VEC2" => 2,
            "VEC3" => 3,
            _ => 4,
        };
        let count = values.len() / components;
        let min: Vec<f32> = (0..components)
            .map(|c| values.iter().skip(c).step_by(components).cloned().fold(f32::MAX, f32::min))
            .collect();
        let max: Vec<f32> = (0..components)
            .map(|c| values.iter().skip(c).step_by(components).cloned().fold(f32::MIN, f32::max))
            .collect();
        let view = self.view(values.iter().flat_map(|v| v.to_le_bytes()).collect());
        self.accessors.push(
            json!({"bufferView": view, "componentType": 5126, "count": count, "type": kind, "min": min, "max": max}),
        );
        self.accessors.len() - 1
    }

    fn indices(&mut self, values: &[u32]) -> usize {
        let view = self.view(values.iter().flat_map(|v| v.to_le_bytes()).collect());
        self.accessors
            .push(json!({"bufferView": view, "componentType": 5125, "count": values.len(), "type": "SCALAR"}));
        self.accessors.len() - 1
    }

    fn view(&mut self, bytes: Vec<u8>) -> usize {
        while !self.bin.len().is_multiple_of(4) {
            self.bin.push(0);
        }
        self.views.push(json!({"buffer": 0, "byteOffset": self.bin.len(), "byteLength": bytes.len()}));
        self.bin.extend(bytes);
        self.views.len() - 1
    }

    /// Writes `scene.gltf` + `scene.bin`; `document` holds everything but buffers, views and accessors.
    fn write(self, dir: &Path, mut document: Value) -> PathBuf {
        std::fs::write(dir.join("scene.bin"), &self.bin).unwrap();
        document["asset"] = json!({"version": "2.0"});
        document["buffers"] = json!([{"uri": "scene.bin", "byteLength": self.bin.len()}]);
        document["bufferViews"] = Value::Array(self.views);
        document["accessors"] = Value::Array(self.accessors);
        let path = dir.join("scene.gltf");
        std::fs::write(&path, serde_json::to_string_pretty(&document).unwrap()).unwrap();
        path
    }
}

/// A unit quad in the XY plane facing +Z, with UVs (v down the image).
fn quad(builder: &mut Builder) -> Value {
    let positions = builder.floats(&[-1.0, -1.0, 0.0, 1.0, -1.0, 0.0, 1.0, 1.0, 0.0, -1.0, 1.0, 0.0], "VEC3");
    let uvs = builder.floats(&[0.0, 1.0, 1.0, 1.0, 1.0, 0.0, 0.0, 0.0], "VEC2");
    let indices = builder.indices(&[0, 1, 2, 0, 2, 3]);
    json!({"attributes": {"POSITION": positions, "TEXCOORD_0": uvs}, "indices": indices, "material": 0})
}

/// A document of one quad and one material, whose textures all read `image`.
fn quad_document(primitive: Value, material: Value, image: &str) -> Value {
    json!({
        "scenes": [{"nodes": [0]}],
        "nodes": [{"mesh": 0}],
        "meshes": [{"primitives": [primitive]}],
        "materials": [material],
        "textures": [{"source": 0}],
        "images": [{"uri": image}]
    })
}

#[test]
fn a_triangle_under_nested_node_transforms_lands_where_the_matrices_say() {
    let dir = tempfile::tempdir().unwrap();
    let mut builder = Builder::default();
    let positions = builder.floats(&[0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0], "VEC3");
    let primitive = json!({"attributes": {"POSITION": positions}});
    let document = json!({
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [
            {"translation": [10.0, 0.0, 0.0], "children": [1]},
            // Column-major: scale x by -2 (a mirror), then move up by 3.
            {"matrix": [-2.0, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 3, 0, 1], "mesh": 0}
        ],
        "meshes": [{"primitives": [primitive]}]
    });
    let scene = Scene::load(&builder.write(dir.path(), document)).unwrap();
    assert_eq!(scene.triangles.len(), 1);
    let triangle = scene.triangles[0];
    let mut corners = triangle.positions.to_vec();
    corners.sort_by(|a, b| a.x.total_cmp(&b.x).then(a.y.total_cmp(&b.y)));
    assert_eq!(corners, vec![Vec3::new(8.0, 3.0, 0.0), Vec3::new(10.0, 3.0, 0.0), Vec3::new(10.0, 4.0, 0.0)]);
    // The mirror flips the winding, so the front still faces +Z as in the file.
    assert!(triangle.edge_cross().z > 0.0, "winding {:?}", triangle.positions);
    assert_eq!(triangle.normals[0], Vec3::Z);
}

fn write_png(path: &Path, pixels: &[[u8; 4]], width: u32) {
    let height = pixels.len() as u32 / width;
    let mut image = image::RgbaImage::new(width, height);
    for (i, pixel) in pixels.iter().enumerate() {
        image.put_pixel(i as u32 % width, i as u32 / width, image::Rgba(*pixel));
    }
    image.save(path).unwrap();
}

/// Renders `scene` seen head-on by a camera at +Z, without bounces.
fn head_on_frame(scene: &Scene, size: u32) -> frames::Frame {
    let renderer = Renderer::new(scene);
    let pose = CameraPose { position: Vec3::new(0.0, 0.0, 3.0), look_at: Vec3::ZERO, up: Vec3::Y, fov_y_deg: 30.0 };
    let settings = RenderSettings {
        width: size,
        height: size,
        spp: 4,
        seed: 1,
        max_bounces: 0,
        aovs_only: false,
        materials: Default::default(),
        masking: Default::default(),
    };
    renderer.render_frame(&Camera::new(pose, size, size), 0, &settings, &AtomicU64::new(0)).frame
}

#[test]
fn a_textured_quad_shows_each_texel_where_its_uvs_put_it() {
    let dir = tempfile::tempdir().unwrap();
    // 2x2: red, green on the top row; blue, white below.
    write_png(
        &dir.path().join("checker.png"),
        &[[255, 0, 0, 255], [0, 255, 0, 255], [0, 0, 255, 255], [255, 255, 255, 255]],
        2,
    );
    let mut builder = Builder::default();
    let primitive = quad(&mut builder);
    let document = json!({
        "scenes": [{"nodes": [0]}],
        "nodes": [{"mesh": 0}],
        "meshes": [{"primitives": [primitive]}],
        "materials": [{"pbrMetallicRoughness": {"baseColorTexture": {"index": 0}, "baseColorFactor": [1, 1, 1, 1]}}],
        "textures": [{"source": 0, "sampler": 0}],
        "samplers": [{"magFilter": 9728}],
        "images": [{"uri": "checker.png"}]
    });
    let scene = Scene::load(&builder.write(dir.path(), document)).unwrap();
    assert!(scene.files.iter().any(|f| f.ends_with("checker.png")));
    let albedo = head_on_frame(&scene, 32).albedo;
    let at = |x: usize, y: usize| Vec3::from(albedo[y * 32 + x]);
    // The quad spans the middle of the view: quadrants near the centre.
    assert!((at(12, 12) - Vec3::X).length() < 1e-6, "top left {}", at(12, 12));
    assert!((at(19, 12) - Vec3::Y).length() < 1e-6, "top right {}", at(19, 12));
    assert!((at(12, 19) - Vec3::Z).length() < 1e-6, "bottom left {}", at(12, 19));
    assert!((at(19, 19) - Vec3::ONE).length() < 1e-6, "bottom right {}", at(19, 19));
}

/// The normal feature at the centre of a quad facing +Z whose normal map is
/// one texel, with the file's tangents or none, its u axis mirrored or not.
fn mapped_normal(texel: [u8; 3], scale: f32, tangents: Option<[f32; 4]>, mirrored_u: bool) -> Vec3 {
    let dir = tempfile::tempdir().unwrap();
    write_png(&dir.path().join("normal.png"), &[[texel[0], texel[1], texel[2], 255]], 1);
    let mut builder = Builder::default();
    let mut primitive = quad(&mut builder);
    if mirrored_u {
        primitive["attributes"]["TEXCOORD_0"] =
            json!(builder.floats(&[1.0, 1.0, 0.0, 1.0, 0.0, 0.0, 1.0, 0.0], "VEC2"));
    }
    if let Some(tangent) = tangents {
        primitive["attributes"]["TANGENT"] = json!(builder.floats(&tangent.repeat(4), "VEC4"));
    }
    let material =
        json!({"pbrMetallicRoughness": {"metallicFactor": 0.0}, "normalTexture": {"index": 0, "scale": scale}});
    let document = quad_document(primitive, material, "normal.png");
    let scene = Scene::load(&builder.write(dir.path(), document)).unwrap();
    assert!(scene.warnings.iter().all(|w| !w.contains("normal")), "{:?}", scene.warnings);
    Vec3::from(head_on_frame(&scene, 16).normal[8 * 16 + 8])
}

/// A normal-map texel for the unit tangent-space vector `v`.
fn encoded(v: Vec3) -> [u8; 3] {
    v.to_array().map(|c| ((c * 0.5 + 0.5) * 255.0).round() as u8)
}

#[test]
fn a_normal_map_turns_the_shading_normal_in_the_frame_of_the_uvs() {
    // The quad's u runs along +x and the image's up along +y: a tangent-space
    // tilt towards +X (right) or +Y (up) turns the normal that way, as
    // glTF's convention (MikkTSpace's) has it.
    let tilt = 0.6f32;
    let right = Vec3::new(tilt, 0.0, (1.0 - tilt * tilt).sqrt());
    let up = Vec3::new(0.0, tilt, (1.0 - tilt * tilt).sqrt());
    // 8-bit texels hold each component to about 1/255.
    let close = |a: Vec3, b: Vec3| (a - b).length() < 0.01;
    for tangents in [None, Some([1.0, 0.0, 0.0, 1.0])] {
        let got = mapped_normal(encoded(right), 1.0, tangents, false);
        assert!(close(got, right), "tangents {tangents:?}: {got}");
        let got = mapped_normal(encoded(up), 1.0, tangents, false);
        assert!(close(got, up), "tangents {tangents:?}: {got}");
    }
    // Mirrored UVs turn the tangent round, and the derived frame with it.
    let got = mapped_normal(encoded(right), 1.0, None, true);
    assert!(close(got, Vec3::new(-right.x, 0.0, right.z)), "mirrored: {got}");
    // A bitangent sign of -1 in the file points the map's up along -y.
    let got = mapped_normal(encoded(up), 1.0, Some([1.0, 0.0, 0.0, -1.0]), false);
    assert!(close(got, Vec3::new(0.0, -up.y, up.z)), "w = -1: {got}");
    // glTF's scale multiplies the map's X and Y before normalising.
    let got = mapped_normal(encoded(right), 0.5, None, false);
    let scaled = Vec3::new(0.5 * right.x, 0.0, right.z).normalize();
    assert!(close(got, scaled), "scale 0.5: {got} vs {scaled}");
    // The flat texel (128, 128, 255) leaves the normal as it was.
    assert!(close(mapped_normal([128, 128, 255], 1.0, None, false), Vec3::Z));
}

#[test]
fn metallic_roughness_ior_and_specular_are_read_as_the_specification_defines() {
    let dir = tempfile::tempdir().unwrap();
    // Metallic in blue, roughness in green, read linear: 51/255 = 0.2 and 204/255 = 0.8.
    write_png(&dir.path().join("mr.png"), &[[0, 204, 51, 255]], 1);
    let mut builder = Builder::default();
    let primitive = quad(&mut builder);
    let material = json!({
        "pbrMetallicRoughness": {
            "baseColorFactor": [0.5, 0.5, 0.5, 1],
            "metallicFactor": 0.5,
            "roughnessFactor": 0.5,
            "metallicRoughnessTexture": {"index": 0}
        },
        "extensions": {
            "KHR_materials_ior": {"ior": 2.0},
            "KHR_materials_specular": {"specularFactor": 0.5, "specularColorFactor": [1.0, 0.5, 0.25]}
        }
    });
    let mut document = quad_document(primitive, material, "mr.png");
    document["extensionsUsed"] = json!(["KHR_materials_ior", "KHR_materials_specular"]);
    let scene = Scene::load(&builder.write(dir.path(), document)).unwrap();
    assert!(scene.warnings.iter().all(|w| w.contains("no emitters")), "{:?}", scene.warnings);
    let material = &scene.materials[0];
    let reflectance = render::material::reflectance(material, &scene.textures, [Vec2::splat(0.5); 2]);
    let close = |a: f32, b: f32| (a - b).abs() < 1e-6;
    assert!(close(reflectance.metallic, 0.5 * 0.2), "{reflectance:?}");
    let roughness = 0.5 * 0.8;
    assert!(close(reflectance.alpha, roughness * roughness), "{reflectance:?}");
    // KHR_materials_specular: f0 = ((ior - 1) / (ior + 1))^2 x colour x factor; f90 = factor.
    let f0 = (1.0f32 / 3.0).powi(2);
    for (channel, colour) in [1.0f32, 0.5, 0.25].into_iter().enumerate() {
        assert!(close(reflectance.dielectric_f0[channel], f0 * colour * 0.5), "{reflectance:?}");
    }
    assert_eq!(reflectance.dielectric_f90, 0.5);
    // The specification's defaults: metallic 1, roughness 1, ior 1.5, full specular.
    let default = scene.materials.last().unwrap();
    assert_eq!((default.metallic, default.roughness, default.specular_weight), (1.0, 1.0, 1.0));
}

#[test]
fn a_normal_mapped_surface_lets_no_light_through_from_behind() {
    // A quad whose normal map leans its shading normal almost into its plane,
    // lit only by a sun behind it: seen from the front it must stay black,
    // for light samples and BSDF samples alike.
    let dir = tempfile::tempdir().unwrap();
    write_png(&dir.path().join("normal.png"), &[[250, 128, 140, 255]], 1);
    let mut builder = Builder::default();
    let primitive = quad(&mut builder);
    for roughness in [0.2, 1.0] {
        let material = json!({
            "pbrMetallicRoughness": {"metallicFactor": 0.0, "roughnessFactor": roughness},
            "normalTexture": {"index": 0}
        });
        let document = quad_document(primitive.clone(), material, "normal.png");
        let mut scene = Scene::load(&builder.clone().write(dir.path(), document)).unwrap();
        let environment = dir.path().join("sun.toml");
        std::fs::write(&environment, "[sun]\ndirection = [0.7, 0, -0.714]\nirradiance = [5, 5, 5]\n").unwrap();
        scene.set_environment_file(&environment).unwrap();
        let renderer = Renderer::new(&scene);
        let integrator = renderer.integrator(1, Default::default(), Default::default());
        for sample in 0..2000 {
            let mut sampler = render::sampler::Sampler::new(1, 0, 0, sample);
            let origin = Vec3::new(-0.3, 0.2, 2.0);
            let radiance = integrator.sample(origin, (Vec3::new(0.1, 0.0, 0.0) - origin).normalize(), &mut sampler);
            assert_eq!(radiance.radiance, Vec3::ZERO, "roughness {roughness}, sample {sample}");
        }
    }
}

#[test]
fn an_alpha_masked_quad_casts_shadow_only_where_it_is_opaque() {
    let dir = tempfile::tempdir().unwrap();
    // Left half opaque (alpha 1), right half transparent (alpha 0.2 < cutoff 0.5).
    write_png(&dir.path().join("mask.png"), &[[255, 255, 255, 255], [255, 255, 255, 51]], 2);
    let mut builder = Builder::default();
    let mask = quad(&mut builder);
    // A large floor at z = -1 facing +Z, lit by a sun straight from +Z through the mask.
    let floor_positions =
        builder.floats(&[-20.0, -20.0, -1.0, 20.0, -20.0, -1.0, 20.0, 20.0, -1.0, -20.0, 20.0, -1.0], "VEC3");
    let floor_indices = builder.indices(&[0, 1, 2, 0, 2, 3]);
    let floor = json!({"attributes": {"POSITION": floor_positions}, "indices": floor_indices, "material": 1});
    let document = json!({
        "scenes": [{"nodes": [0, 1]}],
        "nodes": [{"mesh": 0}, {"mesh": 1}],
        "meshes": [{"primitives": [mask]}, {"primitives": [floor]}],
        "materials": [
            {"alphaMode": "MASK", "alphaCutoff": 0.5, "pbrMetallicRoughness": {"baseColorTexture": {"index": 0}}},
            // Lambertian: no metal and no specular layer.
            {
                "pbrMetallicRoughness": {"baseColorFactor": [0.5, 0.5, 0.5, 1], "metallicFactor": 0.0},
                "extensions": {"KHR_materials_specular": {"specularFactor": 0.0}}
            }
        ],
        "extensionsUsed": ["KHR_materials_specular"],
        "textures": [{"source": 0, "sampler": 0}],
        "samplers": [{"magFilter": 9728, "wrapS": 33071, "wrapT": 33071}],
        "images": [{"uri": "mask.png"}]
    });
    let path = builder.write(dir.path(), document);
    let mut scene = Scene::load(&path).unwrap();
    let environment = dir.path().join("sun.toml");
    std::fs::write(&environment, "[sun]\ndirection = [0, 0, 1]\nirradiance = [3, 3, 3]\nangular_diameter_deg = 0.5\n")
        .unwrap();
    scene.set_environment_file(&environment).unwrap();
    let renderer = Renderer::new(&scene);
    let integrator = renderer.integrator(0, Default::default(), Default::default());
    // Look at the floor from between the mask and the floor, straight down -Z.
    let radiance = |x: f32| {
        let mut sampler = render::sampler::Sampler::new(1, 0, 0, 0);
        integrator.sample(Vec3::new(x, 0.0, -0.5), Vec3::NEG_Z, &mut sampler).radiance.x
    };
    // Lit: albedo/pi x irradiance; shadowed: nothing (no sky).
    let lit = 0.5 / std::f32::consts::PI * 3.0;
    assert!((radiance(0.5) - lit).abs() < 1e-3 * lit, "through the transparent half: {}", radiance(0.5));
    assert_eq!(radiance(-0.5), 0.0, "behind the opaque half");
    // The camera sees through the transparent half too.
    let hit = renderer.bvh.closest_hit(&scene, Vec3::new(0.5, 0.0, 2.0), Vec3::NEG_Z, f32::INFINITY).unwrap();
    assert!((hit.distance - 3.0).abs() < 1e-5, "ray passes the mask and hits the floor: {}", hit.distance);
    let hit = renderer.bvh.closest_hit(&scene, Vec3::new(-0.5, 0.0, 2.0), Vec3::NEG_Z, f32::INFINITY).unwrap();
    assert!((hit.distance - 2.0).abs() < 1e-5);
    let _ = Vec2::ZERO;
}

fn animated_camera(interpolation: &str) -> (tempfile::TempDir, PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let mut builder = Builder::default();
    let primitive = quad(&mut builder);
    let times = builder.floats(&[0.0, 1.0, 2.0], "SCALAR");
    let values: Vec<f32> = if interpolation == "CUBICSPLINE" {
        // (in-tangent, value, out-tangent) per key, zero tangents.
        [[0.0, 0.0, 5.0], [4.0, 0.0, 5.0], [4.0, 2.0, 5.0]]
            .iter()
            .flat_map(|v| [0.0, 0.0, 0.0, v[0], v[1], v[2], 0.0, 0.0, 0.0])
            .collect()
    } else {
        vec![0.0, 0.0, 5.0, 4.0, 0.0, 5.0, 4.0, 2.0, 5.0]
    };
    let outputs = builder.floats(&values, "VEC3");
    let document = json!({
        "scenes": [{"nodes": [0, 1]}],
        "nodes": [{"mesh": 0}, {"camera": 0, "name": "moving"}],
        "meshes": [{"primitives": [primitive]}],
        "materials": [{}],
        "cameras": [{"type": "perspective", "perspective": {"yfov": 0.5, "znear": 0.1}}],
        "animations": [{
            "samplers": [{"input": times, "output": outputs, "interpolation": interpolation}],
            "channels": [{"sampler": 0, "target": {"node": 1, "path": "translation"}}]
        }]
    });
    let path = builder.write(dir.path(), document);
    (dir, path)
}

#[test]
fn an_animated_camera_is_at_its_keyframes_at_their_times_and_interpolated_between() {
    let options = GltfOptions { fps: 10.0, camera_name: Some("moving".into()) };
    let (_dir, path) = animated_camera("LINEAR");
    let camera = Scene::load_with(&path, &options).unwrap().camera.unwrap();
    assert_eq!(camera.keys().len(), 21, "2 s at 10 fps, both ends included");
    assert!((camera.fov_y_deg - 0.5f32.to_degrees()).abs() < 1e-4);
    let at = |frame| camera.at(frame).position;
    assert!((at(0) - Vec3::new(0.0, 0.0, 5.0)).length() < 1e-5);
    assert!((at(10) - Vec3::new(4.0, 0.0, 5.0)).length() < 1e-5);
    assert!((at(20) - Vec3::new(4.0, 2.0, 5.0)).length() < 1e-5);
    assert!((at(5) - Vec3::new(2.0, 0.0, 5.0)).length() < 1e-5, "{}", at(5));
    // glTF cameras look down their node's -Z.
    let pose = camera.at(0);
    assert!(((pose.look_at - pose.position).normalize() - Vec3::NEG_Z).length() < 1e-5);

    let (_dir, path) = animated_camera("STEP");
    let camera = Scene::load_with(&path, &options).unwrap().camera.unwrap();
    assert!((camera.at(9).position - Vec3::new(0.0, 0.0, 5.0)).length() < 1e-5);
    assert!((camera.at(10).position - Vec3::new(4.0, 0.0, 5.0)).length() < 1e-5);

    // A cubic spline with zero tangents eases: a quarter of the way in time is
    // 3s^2 - 2s^3 = 0.15625 of the way in space.
    let options = GltfOptions { fps: 4.0, ..options };
    let (_dir, path) = animated_camera("CUBICSPLINE");
    let camera = Scene::load_with(&path, &options).unwrap().camera.unwrap();
    assert!((camera.at(1).position.x - 4.0 * 0.15625).abs() < 1e-5, "{}", camera.at(1).position);
    assert!((camera.at(4).position - Vec3::new(4.0, 0.0, 5.0)).length() < 1e-5);

    let err = Scene::load_with(&path, &GltfOptions { fps: 4.0, camera_name: Some("other".into()) }).unwrap_err();
    assert!(err.to_string().contains("no camera named `other`") && err.to_string().contains("moving"), "{err}");
}

#[test]
fn broken_gltf_files_are_errors_naming_the_element() {
    let dir = tempfile::tempdir().unwrap();
    let base = || {
        let mut builder = Builder::default();
        let primitive = quad(&mut builder);
        (
            builder,
            json!({"scenes": [{"nodes": [0]}], "nodes": [{"mesh": 0}], "meshes": [{"primitives": [primitive]}], "materials": [{}]}),
        )
    };

    // Indices beyond the four vertices.
    let (mut builder, mut document) = base();
    let bad = builder.indices(&[0, 1, 7]);
    document["meshes"][0]["primitives"][0]["indices"] = json!(bad);
    let err = Scene::load(&builder.write(dir.path(), document)).unwrap_err().to_string();
    assert!(err.contains("mesh 0 primitive 0") && err.contains("index 7 is out of range"), "{err}");

    // A buffer shorter than its declared length.
    let (builder, document) = base();
    let path = builder.write(dir.path(), document);
    let bin = std::fs::read(dir.path().join("scene.bin")).unwrap();
    std::fs::write(dir.path().join("scene.bin"), &bin[..bin.len() / 2]).unwrap();
    let err = Scene::load(&path).unwrap_err().to_string();
    assert!(err.contains("scene.gltf") && err.contains("buffer"), "{err}");

    // An accessor reaching past its buffer view.
    let (mut builder, mut document) = base();
    let short = builder.view(vec![0u8; 12]);
    builder.accessors.push(json!({"bufferView": short, "componentType": 5126, "count": 4, "type": "VEC3", "min": [0, 0, 0], "max": [1, 1, 1]}));
    document["meshes"][0]["primitives"][0]["attributes"]["POSITION"] = json!(builder.accessors.len() - 1);
    let err = Scene::load(&builder.write(dir.path(), document)).unwrap_err().to_string();
    assert!(err.contains("mesh 0 primitive 0") && err.contains("accessor"), "{err}");

    // A missing texture file and an unsupported required extension are warnings.
    let (builder, mut document) = base();
    document["materials"] = json!([{"pbrMetallicRoughness": {"baseColorTexture": {"index": 0}}}]);
    document["textures"] = json!([{"source": 0}]);
    document["images"] = json!([{"uri": "gone.png"}]);
    document["extensionsUsed"] = json!(["EXT_fancy"]);
    document["extensionsRequired"] = json!(["EXT_fancy"]);
    let scene = Scene::load(&builder.write(dir.path(), document)).unwrap();
    let warnings = scene.warnings.join("\n");
    assert!(warnings.contains("gone.png") && warnings.contains("EXT_fancy (marked required)"), "{warnings}");
    assert_eq!(scene.materials[0].base_color_texture, None);

    // A truncated .glb.
    let glb = dir.path().join("cut.glb");
    std::fs::write(&glb, b"glTF\x02\x00\x00\x00\xff\x00\x00\x00JSON").unwrap();
    let err = Scene::load(&glb).unwrap_err().to_string();
    assert!(err.contains("cut.glb"), "{err}");
}

/// Every glTF and OBJ in ../shared/scenes-ext loads and renders, with counts.
#[test]
fn every_shared_asset_loads_and_renders() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/scenes-ext");
    if !root.is_dir() {
        testing::skip_lacking(
            testing::SHARED_SCENES,
            &format!("{} is absent (../shared is not checked out here)", root.display()),
        );
        return;
    }
    let mut files = Vec::new();
    let mut stack = vec![root.clone()];
    while let Some(dir) = stack.pop() {
        for entry in std::fs::read_dir(&dir).unwrap() {
            let path = entry.unwrap().path();
            if path.is_dir() {
                stack.push(path);
            } else if matches!(path.extension().and_then(|e| e.to_str()), Some("gltf" | "glb" | "obj")) {
                files.push(path);
            }
        }
    }
    files.sort();
    assert!(files.len() >= 16, "{files:?}");
    for file in files {
        let scene = Scene::load(&file).unwrap_or_else(|err| panic!("{err}"));
        let pose = scene.camera_path().at(0);
        let renderer = Renderer::new(&scene);
        let settings = RenderSettings {
            width: 64,
            height: 64,
            spp: 4,
            seed: 1,
            max_bounces: 1,
            aovs_only: false,
            materials: Default::default(),
            masking: Default::default(),
        };
        let rendered = renderer.render_frame(&Camera::new(pose, 64, 64), 0, &settings, &AtomicU64::new(0));
        assert_eq!(rendered.nonfinite_samples, 0, "{}", file.display());
        let emissive = scene.materials.iter().filter(|m| m.is_emissive()).count();
        eprintln!(
            "{}: {} triangles, {} materials ({emissive} emissive), {} textures, {} punctual lights, camera {}",
            file.strip_prefix(&root).unwrap().display(),
            scene.triangles.len(),
            scene.materials.len(),
            scene.textures.len(),
            scene.environment.lights.len(),
            if scene.camera.is_some() { "from the file" } else { "default" }
        );
    }
}

/// A glTF scene and the OBJ sppkit writes from it render the same image:
/// the two loaders agree on transforms, instancing, winding, normals, UVs,
/// textures and materials. The atrium (instanced bays, textures) is the subject.
#[test]
fn a_gltf_scene_and_its_obj_export_render_the_same_image() {
    let atrium = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scenes/atrium");
    let gltf_scene = Scene::load(&atrium).unwrap();
    let dir = tempfile::tempdir().unwrap();
    gltf_scene.write_obj(dir.path(), "atrium").unwrap();
    let mut obj_scene = Scene::load(&dir.path().join("atrium.obj")).unwrap();
    obj_scene.set_environment_file(&atrium.join("scene.toml")).unwrap();
    // The export names the glTF's textures where they are, outside its folder,
    // which is said once per texture; anything else would be a failure.
    let (outside, other): (Vec<&String>, Vec<&String>) =
        obj_scene.warnings.iter().partition(|warning| warning.contains("is outside the scene's folder"));
    assert!(other.is_empty(), "{other:?}");
    assert_eq!(outside.len(), gltf_scene.textures.len(), "{outside:?}");
    assert_eq!(obj_scene.triangles.len(), gltf_scene.triangles.len());
    let pose = gltf_scene.camera_path().at(60);
    let settings = RenderSettings {
        width: 48,
        height: 48,
        spp: 8,
        seed: 3,
        max_bounces: 1,
        aovs_only: false,
        materials: Default::default(),
        masking: Default::default(),
    };
    let render = |scene: &Scene| {
        let renderer = Renderer::new(scene);
        renderer.render_frame(&Camera::new(pose, 48, 48), 60, &settings, &AtomicU64::new(0)).frame
    };
    let (from_gltf, from_obj) = (render(&gltf_scene), render(&obj_scene));
    // The loaders differ by an ulp here and there (normals are re-normalised,
    // UVs pass through 1 - v twice), which can send a sample down another path:
    // nearly every pixel is the same, the rest differ by noise only.
    let close = |a: &[f32; 3], b: &[f32; 3]| (0..3).all(|c| (a[c] - b[c]).abs() <= 1e-4 * a[c].abs().max(1e-2));
    let same = from_gltf.color.iter().zip(&from_obj.color).filter(|(a, b)| close(a, b)).count();
    assert!(same as f32 >= 0.95 * from_gltf.color.len() as f32, "{same} of {} pixels agree", from_gltf.color.len());
    let same_albedo = from_gltf.albedo.iter().zip(&from_obj.albedo).filter(|(a, b)| close(a, b)).count();
    assert!(same_albedo as f32 >= 0.99 * from_gltf.albedo.len() as f32, "{same_albedo} albedo pixels agree");
    let mean = |frame: &frames::Frame| frame.color.iter().map(|c| c[0] + c[1] + c[2]).sum::<f32>();
    let relative = (mean(&from_gltf) - mean(&from_obj)).abs() / mean(&from_gltf);
    assert!(relative < 0.01, "image means differ by {relative}");
}

/// In a scene folder, `camera.toml` wins over the glTF camera, and
/// `scene.toml`'s sky and sun join the file's punctual lights.
#[test]
fn a_folder_scene_takes_camera_toml_first_and_merges_scene_toml_with_gltf_lights() {
    let dir = tempfile::tempdir().unwrap();
    let mut builder = Builder::default();
    let primitive = quad(&mut builder);
    let document = json!({
        "extensionsUsed": ["KHR_lights_punctual"],
        "extensions": {"KHR_lights_punctual": {"lights": [{"type": "point", "color": [1, 1, 1], "intensity": 5}]}},
        "scenes": [{"nodes": [0, 1, 2]}],
        "nodes": [
            {"mesh": 0},
            {"camera": 0, "translation": [0, 0, 5]},
            {"extensions": {"KHR_lights_punctual": {"light": 0}}, "translation": [0, 2, 1]}
        ],
        "meshes": [{"primitives": [primitive]}],
        "materials": [{}],
        "cameras": [{"type": "perspective", "perspective": {"yfov": 0.7, "znear": 0.1}}]
    });
    builder.write(dir.path(), document);
    let from_gltf = Scene::load(dir.path()).unwrap();
    assert_eq!(from_gltf.camera.as_ref().unwrap().at(0).position, Vec3::new(0.0, 0.0, 5.0));
    assert!(
        matches!(from_gltf.environment.lights[..], [scene::PunctualLight::Point { position, .. }] if position == Vec3::new(0.0, 2.0, 1.0))
    );

    std::fs::write(
        dir.path().join("camera.toml"),
        "fov_y_deg = 30\n[[key]]\nframe = 0\nposition = [1, 1, 9]\nlook_at = [0, 0, 0]\n",
    )
    .unwrap();
    std::fs::write(dir.path().join("scene.toml"), "[sky]\nradiance = [0.5, 0.5, 0.5]\n").unwrap();
    let scene = Scene::load(dir.path()).unwrap();
    assert_eq!(scene.camera.unwrap().at(0).position, Vec3::new(1.0, 1.0, 9.0));
    assert_eq!(scene.environment.lights.len(), 1, "the glTF light stays");
    assert_eq!(scene.environment.sky, Some(Vec3::splat(0.5)));
    assert!(
        scene.files.iter().any(|f| f.ends_with("scene.toml")) && scene.files.iter().any(|f| f.ends_with("camera.toml"))
    );
}
