//! Paths traced side by side give each sample the bits of one path at a
//! time: radiance, features and ray counts, for full and part-filled
//! batches, on Lambertian, glossy and normal-mapped surfaces, in every
//! [`Lockstep`] the processor runs (8 lanes on the baseline and on AVX2, 16
//! on AVX2 and on AVX-512).

use std::path::{Path, PathBuf};

use frames::{Masking, Materials};
use glam::{Vec2, Vec3};
use render::camera::Camera;
use render::integrator::{Integrator, PathSample};
use render::sampler::Sampler;
use render::{Lockstep, Renderer};
use scene::{Environment, Material, NormalMap, PunctualLight, Scene, Sun, Texture, TextureChannel, TextureRef};
use shapes::{quad, scene};

mod shapes;

/// Every bit of a sample, so that -0 and NaN count as themselves.
fn bits(sample: &PathSample) -> Vec<u32> {
    let vectors = [sample.radiance, sample.albedo, sample.normal];
    let mut bits: Vec<u32> = vectors.iter().flat_map(|v| v.to_array()).map(f32::to_bits).collect();
    bits.push(sample.depth.map_or(u32::MAX, f32::to_bits));
    bits.push(sample.rays);
    bits
}

/// `rays` camera samples through `camera`'s `size` x `size` pixels: each
/// one's direction and its sampler after the pixel jitter.
fn camera_samples(camera: &Camera, size: u32, rays: u32) -> Vec<(Vec3, Sampler)> {
    (0..rays)
        .map(|index| {
            let pixel = u64::from(index % (size * size));
            let mut sampler = Sampler::new(9, 0, pixel, index);
            let [jx, jy] = sampler.next_2d();
            let (x, y) = ((pixel % u64::from(size)) as f32, (pixel / u64::from(size)) as f32);
            (camera.direction(x + jx, y + jy), sampler)
        })
        .collect()
}

/// Names the locksteps to check, comma-separated (`avx512x16`), where not
/// all this processor runs: bench/avx512_emulated.py checks only the
/// AVX-512 one, on an emulator that runs the tests hundreds of times slower.
const LOCKSTEPS: &str = "SPPKIT_LOCKSTEPS";

/// Every lockstep this processor runs, or those of them [`LOCKSTEPS`]
/// names; says which it cannot check here.
fn locksteps() -> Vec<Lockstep> {
    if !Lockstep::Avx512x16.is_supported() {
        testing::skip_lacking(testing::AVX512, "the AVX-512 lockstep's bits are checked only where it runs");
    }
    if !Lockstep::Avx2x8.is_supported() {
        testing::skip_lacking(testing::AVX2, "the AVX2 locksteps' bits are checked only where they run");
    }
    let Ok(names) = std::env::var(LOCKSTEPS) else {
        return Lockstep::supported();
    };
    let named = |name: &str| {
        let lockstep = Lockstep::from_name(name.trim()).unwrap_or_else(|| panic!("{LOCKSTEPS}: no lockstep {name}"));
        assert!(lockstep.is_supported(), "{LOCKSTEPS} names {lockstep}, which this processor does not run");
        lockstep
    };
    names.split(',').map(named).collect()
}

/// Traces `rays` camera samples through `integrator` both ways, in each
/// lockstep, in full batches and in batches of each of `part_filled`
/// lanes, and compares every sample's bits; returns how many samples saw
/// light, so that a test can check it compared paths that did.
fn compare(integrator: Integrator, camera: &Camera, size: u32, rays: u32, part_filled: &[usize]) -> usize {
    let samples = camera_samples(camera, size, rays);
    let lit = samples.iter().filter(|(direction, sampler)| {
        integrator.sample(camera.position, *direction, &mut sampler.clone()).radiance.max_element() > 0.0
    });
    let lit = lit.count();
    let mut integrator = integrator;
    for lockstep in locksteps() {
        integrator = integrator.with_lockstep(lockstep);
        for &batch in [lockstep.lanes()].iter().chain(part_filled) {
            compare_batches(&integrator, camera, &samples, batch);
        }
    }
    lit
}

/// [`compare`] in batches of `batch` lanes.
fn compare_batches(integrator: &Integrator, camera: &Camera, samples: &[(Vec3, Sampler)], batch: usize) {
    for chunk in samples.chunks(batch) {
        let directions: Vec<Vec3> = chunk.iter().map(|(direction, _)| *direction).collect();
        let mut samplers: Vec<Sampler> = chunk.iter().map(|(_, sampler)| sampler.clone()).collect();
        let together = integrator.sample_lanes(camera.position, &directions, &mut samplers);
        assert_eq!(together.len(), chunk.len());
        for ((direction, sampler), lane) in chunk.iter().zip(&together) {
            let alone = integrator.sample(camera.position, *direction, &mut sampler.clone());
            let lockstep = integrator.lockstep();
            assert_eq!(bits(lane), bits(&alone), "{lockstep}, batches of {batch}: {lane:?} against {alone:?}");
        }
    }
}

fn cornell_box() -> Scene {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scenes/cornell-box");
    Scene::load(&path).unwrap_or_else(|err| panic!("{}: {err}", path.display()))
}

#[test]
fn the_cornell_box_traced_side_by_side_gives_each_sample_its_own_bits() {
    let scene = cornell_box();
    let renderer = Renderer::new(&scene);
    let size = 24;
    let camera = Camera::new(scene.camera_path().at(0), size, size);
    for materials in [Materials::Full, Materials::Diffuse] {
        for max_bounces in [0, 1, 3] {
            let integrator = renderer.integrator(max_bounces, materials, Default::default());
            let lit = compare(integrator, &camera, size, 2000, &[5, 1]);
            assert!(lit > 1000, "{lit} of 2000 samples lit");
        }
    }
}

/// A floor under a tilted lamp that emits from both sides, open to
/// `environment`: rays that escape, lamps seen from the back, emitters hit
/// by the BSDF sample.
fn open_scene(environment: Environment) -> Scene {
    let floor = quad(
        [Vec3::new(-4.0, 0.0, -4.0), Vec3::new(-4.0, 0.0, 4.0), Vec3::new(4.0, 0.0, 4.0), Vec3::new(4.0, 0.0, -4.0)],
        0,
    );
    let lamp = quad(
        [Vec3::new(-1.0, 0.5, -1.0), Vec3::new(1.0, 1.5, -1.0), Vec3::new(1.0, 1.5, 1.0), Vec3::new(-1.0, 0.5, 1.0)],
        1,
    );
    let materials = vec![
        Material { base_color: Vec3::new(0.7, 0.5, 0.3), ..Material::fallback("floor") },
        Material {
            base_color: Vec3::splat(0.4),
            emission: Vec3::new(4.0, 3.0, 2.0),
            double_sided: true,
            ..Material::fallback("lamp")
        },
    ];
    scene(floor.into_iter().chain(lamp).collect(), materials, environment)
}

/// The open scene's camera's width and height in pixels.
const OPEN_SCENE_SIZE: u32 = 20;

/// A camera looking down at the open scene's floor and lamp, with the sky
/// behind them in view.
fn open_scene_camera() -> Camera {
    let pose = scene::CameraPose {
        position: Vec3::new(0.0, 3.0, 5.0),
        look_at: Vec3::new(0.0, 0.5, 0.0),
        up: Vec3::Y,
        fov_y_deg: 70.0,
    };
    Camera::new(pose, OPEN_SCENE_SIZE, OPEN_SCENE_SIZE)
}

/// [`compare`] on `scene` through [`open_scene_camera`], for 0, 1 and 2
/// bounces, in full and part-filled batches; `case` names the scene.
fn compare_open_scene(scene: &Scene, case: &str) {
    let renderer = Renderer::new(scene);
    for max_bounces in [0, 1, 2] {
        let integrator = renderer.integrator(max_bounces, Materials::Full, Default::default());
        let lit = compare(integrator, &open_scene_camera(), OPEN_SCENE_SIZE, 1600, &[3]);
        assert!(lit > 400, "{case}: {lit} of 1600 samples lit");
    }
}

/// A sun low enough to light the floor under the lamp at a slant, and wide
/// enough that BSDF samples find it.
fn sun() -> Sun {
    Sun { direction: Vec3::new(0.6, 0.5, 0.2).normalize(), radiance: Vec3::new(50.0, 45.0, 40.0), half_angle: 0.1 }
}

#[test]
fn an_open_scene_traced_side_by_side_gives_each_sample_its_own_bits_under_any_of_its_lights() {
    let sky = Some(Vec3::new(0.3, 0.4, 0.6));
    let lightings = [
        ("the lamp", true, Environment::default()),
        ("the lamp and a sky", true, Environment { sky, ..Environment::default() }),
        ("a sky and a sun", false, Environment { sky, sun: Some(sun()), ..Environment::default() }),
        ("the lamp, a sky and a sun", true, Environment { sky, sun: Some(sun()), ..Environment::default() }),
    ];
    for (lighting, lamp, environment) in lightings {
        let mut scene = open_scene(environment);
        if !lamp {
            scene.materials[1].emission = Vec3::ZERO;
        }
        compare_open_scene(&scene, lighting);
    }
}

/// The open scene with its floor glossy (`metallic`, GGX `roughness` and
/// the dielectric layer on), tiled in UVs, and with `normal_map` a 4x4
/// normal map of tilted normals over it: lanes of glossy, Lambertian (the
/// lamp) and missed surfaces side by side.
fn glossy_open_scene(environment: Environment, metallic: f32, roughness: f32, normal_map: bool) -> Scene {
    let mut scene = open_scene(environment);
    for triangle in scene.triangles.iter_mut().filter(|t| t.material == 0) {
        triangle.uvs[0] = triangle.positions.map(|p| Vec2::new(p.x + 4.0, p.z + 4.0) * 0.5);
    }
    let floor = &mut scene.materials[0];
    floor.metallic = metallic;
    floor.roughness = roughness;
    floor.specular_weight = 1.0;
    if normal_map {
        let texels = (0..16u8).map(|i| [40 + 12 * i, 220 - 11 * i, 200 + 3 * (i % 5), 255]).collect();
        scene.textures.push(Texture { path: PathBuf::from("bumps"), width: 4, height: 4, texels, has_alpha: false });
        floor.normal_texture = Some(NormalMap { texture: TextureRef::plain(0, TextureChannel::Linear), scale: 1.0 });
    }
    scene
}

#[test]
fn glossy_and_normal_mapped_surfaces_traced_side_by_side_give_each_sample_its_own_bits() {
    let (camera, size) = (open_scene_camera(), OPEN_SCENE_SIZE);
    let sky = Some(Vec3::new(0.3, 0.4, 0.6));
    let lightings = [
        ("the lamp", Environment::default()),
        ("the lamp, a sky and a sun", Environment { sky, sun: Some(sun()), ..Environment::default() }),
    ];
    for (lighting, environment) in lightings {
        for (metallic, roughness) in [(0.0, 0.3), (1.0, 0.05), (0.5, 0.7)] {
            for normal_map in [false, true] {
                let scene = glossy_open_scene(environment.clone(), metallic, roughness, normal_map);
                let renderer = Renderer::new(&scene);
                for masking in [Masking::HeightCorrelated, Masking::Separable] {
                    for max_bounces in [1, 2] {
                        let integrator = renderer.integrator(max_bounces, Materials::Full, masking);
                        let case = format!(
                            "{lighting}, metallic {metallic}, roughness {roughness}, normal map {normal_map}, \
                             {masking:?}, {max_bounces} bounces"
                        );
                        let lit = compare(integrator, &camera, size, 1600, &[3]);
                        assert!(lit > 400, "{case}: {lit} of 1600 samples lit");
                    }
                }
            }
        }
    }
}

#[test]
fn punctual_lights_traced_side_by_side_give_each_sample_its_own_bits() {
    let lights = vec![
        PunctualLight::Point { position: Vec3::new(1.5, 2.0, 0.5), intensity: Vec3::new(4.0, 3.0, 2.0) },
        PunctualLight::Spot {
            position: Vec3::new(-1.5, 3.0, 1.0),
            direction: Vec3::new(0.3, -1.0, -0.2).normalize(),
            intensity: Vec3::new(20.0, 20.0, 15.0),
            cos_inner: 0.95,
            cos_outer: 0.8,
        },
        PunctualLight::Directional {
            towards_light: Vec3::new(-0.4, 0.8, 0.3).normalize(),
            irradiance: Vec3::new(1.0, 0.9, 0.8),
        },
    ];
    let sky = Some(Vec3::new(0.3, 0.4, 0.6));
    // The first lighting alone, with the lamp off, lights only by the punctual lights.
    for (lighting, lamp, environment) in [
        ("point, spot and directional lights", false, Environment { lights: lights.clone(), ..Environment::default() }),
        ("those, the lamp, a sky and a sun", true, Environment { lights, sky, sun: Some(sun()) }),
    ] {
        for glossy in [false, true] {
            let mut scene = if glossy {
                glossy_open_scene(environment.clone(), 0.5, 0.3, true)
            } else {
                open_scene(environment.clone())
            };
            if !lamp {
                scene.materials[1].emission = Vec3::ZERO;
            }
            compare_open_scene(&scene, &format!("{lighting}, glossy {glossy}"));
        }
    }
}

#[test]
fn the_last_vertex_ray_asked_only_about_emitters_gives_the_bits_of_its_closest_hit() {
    let sky = Some(Vec3::new(0.3, 0.4, 0.6));
    let scenes = [
        ("the Cornell box", cornell_box()),
        ("the open scene under its lamp", open_scene(Environment::default())),
        ("the open scene under its lamp and a sky", open_scene(Environment { sky, ..Environment::default() })),
        (
            "the open scene under its lamp and the sun",
            open_scene(Environment { sun: Some(sun()), ..Environment::default() }),
        ),
    ];
    for (case, scene) in &scenes {
        let listed = Renderer::new(scene);
        let mut unlisted = Renderer::new(scene);
        unlisted.bvh = render::bvh::Bvh::build(scene).without_emitter_list();
        let camera = match scene.camera {
            Some(_) => Camera::new(scene.camera_path().at(0), OPEN_SCENE_SIZE, OPEN_SCENE_SIZE),
            None => open_scene_camera(),
        };
        let samples = camera_samples(&camera, OPEN_SCENE_SIZE, 3000);
        for max_bounces in [0, 1, 2] {
            let [listed, unlisted] = [&listed, &unlisted]
                .map(|renderer| renderer.integrator(max_bounces, Materials::Full, Default::default()));
            let mut lit = 0;
            for chunk in samples.chunks(listed.lockstep().lanes()) {
                let directions: Vec<Vec3> = chunk.iter().map(|(direction, _)| *direction).collect();
                let mut samplers: Vec<Sampler> = chunk.iter().map(|(_, sampler)| sampler.clone()).collect();
                let asked = listed.sample_lanes(camera.position, &directions, &mut samplers.clone());
                let traced = unlisted.sample_lanes(camera.position, &directions, &mut samplers);
                for (asked, traced) in asked.iter().zip(&traced) {
                    assert_eq!(
                        bits(asked),
                        bits(traced),
                        "{case}, {max_bounces} bounces: {asked:?} against {traced:?}"
                    );
                    lit += usize::from(traced.radiance.max_element() > 0.0);
                }
            }
            assert!(lit > 1000, "{case}: {lit} of 3000 samples lit");
        }
    }
}

/// Every bit of a frame's buffers.
fn frame_bits(frame: &frames::Frame) -> Vec<u32> {
    let buffers = [&frame.color, &frame.albedo, &frame.normal];
    buffers.into_iter().flatten().flatten().chain(&frame.depth).map(|value| value.to_bits()).collect()
}

#[test]
fn every_lockstep_renders_the_same_frame_bits() {
    let scene = cornell_box();
    let size = 24;
    let camera = Camera::new(scene.camera_path().at(0), size, size);
    // 7 samples a pixel: batches of 8 and of 16 lanes span pixels differently.
    let settings = render::RenderSettings {
        width: size,
        height: size,
        spp: 7,
        seed: 3,
        max_bounces: 1,
        aovs_only: false,
        materials: Materials::Full,
        masking: Masking::default(),
    };
    let render = |lockstep: Lockstep| {
        let renderer = Renderer::new(&scene).with_lockstep(lockstep);
        frame_bits(&renderer.render_frame(&camera, 0, &settings, &std::sync::atomic::AtomicU64::new(0)).frame)
    };
    let baseline = render(Lockstep::Baseline8);
    assert!(baseline.iter().any(|&bits| f32::from_bits(bits) > 0.0), "the frame is black");
    for lockstep in locksteps() {
        assert!(render(lockstep) == baseline, "{lockstep} renders other bits than {}", Lockstep::Baseline8);
    }
}
