//! The estimator against closed forms: furnaces, a sky-lit plane, and the
//! light-sampling densities.

use std::sync::atomic::AtomicU64;

use glam::{Vec2, Vec3};
use render::camera::Camera;
use render::{RenderSettings, Renderer};
use scene::{CameraPose, Environment, Material, Scene, Triangle};
use shapes::{quad, scene};

mod shapes;

/// The six faces of the cube [-1, 1]^3, wound to face inwards.
fn inward_cube(material: u32) -> Vec<Triangle> {
    let mut triangles = Vec::new();
    for axis in 0..3 {
        for side in [-1.0f32, 1.0] {
            let (u, v) = ((axis + 1) % 3, (axis + 2) % 3);
            let corner = |a: f32, b: f32| {
                let mut p = Vec3::ZERO;
                p[axis] = side;
                p[u] = a;
                p[v] = b;
                p
            };
            let mut corners = [corner(-1.0, -1.0), corner(1.0, -1.0), corner(1.0, 1.0), corner(-1.0, 1.0)];
            let normal = (corners[1] - corners[0]).cross(corners[2] - corners[0]);
            if normal[axis] * side > 0.0 {
                corners.reverse();
            }
            triangles.extend(quad(corners, material));
        }
    }
    triangles
}

/// A 100 m square at y = 0 facing +Y, of material 0.
fn ground_plane() -> Vec<Triangle> {
    let corners = [
        Vec3::new(-50.0, 0.0, -50.0),
        Vec3::new(-50.0, 0.0, 50.0),
        Vec3::new(50.0, 0.0, 50.0),
        Vec3::new(50.0, 0.0, -50.0),
    ];
    quad(corners, 0).to_vec()
}

/// Mean radiance over a small image.
fn mean_radiance(scene: &Scene, pose: CameraPose, spp: u32, max_bounces: u32) -> Vec3 {
    let settings = RenderSettings {
        width: 16,
        height: 16,
        spp,
        seed: 3,
        max_bounces,
        aovs_only: false,
        materials: Default::default(),
        masking: Default::default(),
    };
    let renderer = Renderer::new(scene);
    let camera = Camera::new(pose, settings.width, settings.height);
    let rendered = renderer.render_frame(&camera, 0, &settings, &AtomicU64::new(0));
    assert_eq!(rendered.nonfinite_samples, 0);
    let n = rendered.frame.color.len() as f32;
    rendered.frame.color.iter().map(|c| Vec3::from(*c) / n).sum()
}

fn inside_pose() -> CameraPose {
    CameraPose { position: Vec3::new(0.1, -0.2, 0.3), look_at: Vec3::new(1.0, 0.5, -0.7), up: Vec3::Y, fov_y_deg: 70.0 }
}

fn emitting_material(albedo: f32, emission: f32) -> Material {
    Material { base_color: Vec3::splat(albedo), emission: Vec3::splat(emission), ..Material::fallback("furnace") }
}

/// Inside a closed enclosure of uniform albedo a and emission Le, each vertex
/// adds one more reflection of Le: Le (1 + a + ... + a^(bounces + 1)).
#[test]
fn closed_emitting_box_matches_the_furnace_series() {
    let (albedo, emission) = (0.6f32, 2.0f32);
    let scene = scene(inward_cube(0), vec![emitting_material(albedo, emission)], Environment::default());
    for (max_bounces, expected) in [(0, 1.0 + albedo), (1, 1.0 + albedo + albedo * albedo)] {
        let expected = emission * expected;
        let mean = mean_radiance(&scene, inside_pose(), 64, max_bounces);
        for channel in mean.to_array() {
            let relative = (channel - expected).abs() / expected;
            assert!(relative < 2e-3, "max_bounces {max_bounces}: {channel} vs {expected}");
        }
    }
}

/// Non-emitting box open to a uniform sky through no opening is black; a
/// horizontal plane under a constant sky of radiance L reflects a L direct,
/// and nothing more since nothing else is in the scene.
#[test]
fn plane_under_a_uniform_sky_reflects_albedo_times_sky() {
    let (albedo, sky) = (0.5f32, 1.5f32);
    let ground = ground_plane();
    let material = Material { base_color: Vec3::splat(albedo), ..Material::fallback("ground") };
    let scene = scene(ground, vec![material], Environment { sky: Some(Vec3::splat(sky)), ..Environment::default() });
    let pose = CameraPose {
        position: Vec3::new(0.0, 1.0, 0.0),
        look_at: Vec3::new(0.0, 0.0, 0.01),
        up: Vec3::Z,
        fov_y_deg: 30.0,
    };
    for max_bounces in [0, 1] {
        let mean = mean_radiance(&scene, pose, 256, max_bounces);
        let expected = albedo * sky;
        assert!((mean.x - expected).abs() / expected < 5e-3, "{mean} vs {expected}");
    }
}

/// Under a sky alone, every path that meets the plane traces its camera ray,
/// one shadow ray towards the sky and one BSDF ray that escapes to it, at any
/// bounce count (the bounce leaves the scene); a path that misses traces only
/// its camera ray, and so does a guides-only render.
#[test]
fn rays_per_path_follow_the_estimator() {
    let ground = ground_plane();
    let material = Material { base_color: Vec3::splat(0.5), ..Material::fallback("ground") };
    let scene = scene(ground, vec![material], Environment { sky: Some(Vec3::ONE), ..Environment::default() });
    let down = CameraPose {
        position: Vec3::new(0.0, 1.0, 0.0),
        look_at: Vec3::new(0.0, 0.0, 0.01),
        up: Vec3::Z,
        fov_y_deg: 30.0,
    };
    let up = CameraPose { look_at: Vec3::new(0.0, 2.0, 0.01), ..down };
    let renderer = Renderer::new(&scene);
    let rays_per_path = |pose: CameraPose, max_bounces: u32, aovs_only: bool| {
        let settings = RenderSettings {
            width: 8,
            height: 8,
            spp: 4,
            seed: 1,
            max_bounces,
            aovs_only,
            materials: Default::default(),
            masking: Default::default(),
        };
        let camera = Camera::new(pose, settings.width, settings.height);
        let rendered = renderer.render_frame(&camera, 0, &settings, &AtomicU64::new(0));
        rendered.rays as f64 / f64::from(settings.width * settings.height * settings.spp)
    };
    assert_eq!(rays_per_path(down, 0, false), 3.0);
    assert_eq!(rays_per_path(down, 1, false), 3.0);
    assert_eq!(rays_per_path(down, 1, true), 1.0);
    assert_eq!(rays_per_path(up, 1, false), 1.0);
}

/// A point on a large floor just below a square emitter facing it: the floor's
/// radiance is albedo x Le x the view factor of the square, which has a closed
/// form. The emitter is 1% of its size away, where a shadow ray that stops
/// short by a relative amount would wrongly hit the emitter itself.
#[test]
fn floor_close_below_a_square_emitter_matches_the_view_factor() {
    let (albedo, emission, half_size, height) = (0.5f32, 3.0f32, 1.0f32, 0.01f32);
    let floor = quad(
        [
            Vec3::new(-20.0, 0.0, -20.0),
            Vec3::new(-20.0, 0.0, 20.0),
            Vec3::new(20.0, 0.0, 20.0),
            Vec3::new(20.0, 0.0, -20.0),
        ],
        0,
    );
    let s = half_size;
    // Wound so that its front (emitting) side faces down, towards the floor.
    let emitter = quad(
        [Vec3::new(-s, height, -s), Vec3::new(s, height, -s), Vec3::new(s, height, s), Vec3::new(-s, height, s)],
        1,
    );
    assert!(emitter[0].edge_cross().y < 0.0);
    let materials = vec![
        Material { base_color: Vec3::splat(albedo), ..Material::fallback("floor") },
        Material { base_color: Vec3::ZERO, emission: Vec3::splat(emission), ..Material::fallback("lamp") },
    ];
    let scene = scene([floor, emitter].concat(), materials, Environment::default());
    let renderer = Renderer::new(&scene);
    let integrator = renderer.integrator(0, Default::default(), Default::default());
    let samples = 50_000;
    let origin = Vec3::new(0.0, 0.5 * height, 0.0);
    let mean: f32 = (0..samples)
        .map(|i| integrator.sample(origin, Vec3::NEG_Y, &mut render::sampler::Sampler::new(5, 0, 0, i)).radiance.x)
        .sum::<f32>()
        / samples as f32;
    // View factor from a point on the axis of a parallel 2a x 2a square at distance h.
    let a = half_size / height;
    let root = (1.0 + a * a).sqrt();
    let view_factor = (4.0 / std::f32::consts::PI) * (a / root) * (a / root).atan();
    let expected = albedo * emission * view_factor;
    assert!((mean - expected).abs() / expected < 3e-3, "{mean} vs {expected}");
}

/// Light sampling's density over all directions integrates to one, and the
/// density a sample reports is the one MIS later computes for that direction.
#[test]
fn light_sampling_densities_integrate_to_one_and_agree_with_their_samples() {
    let lamp = |x: f32, emission: f32, material: u32| {
        // Two triangles of different size and power, facing down onto the origin.
        let positions = [Vec3::new(x, 1.0, -0.5), Vec3::new(x + 0.8, 1.0, -0.5), Vec3::new(x, 1.0, 0.5 * emission)];
        let normal = (positions[1] - positions[0]).cross(positions[2] - positions[0]).normalize();
        assert!(normal.y < 0.0);
        Triangle { positions, normals: [normal; 3], uvs: [[Vec2::ZERO; 3]; 2], tangents: None, material }
    };
    let materials = vec![
        Material { emission: Vec3::splat(2.0), ..Material::fallback("a") },
        Material { emission: Vec3::splat(5.0), ..Material::fallback("b") },
    ];
    let sun =
        scene::Sun { direction: Vec3::new(0.3, 1.0, 0.1).normalize(), radiance: Vec3::splat(1.0), half_angle: 0.3 };
    let environment = Environment { sky: Some(Vec3::splat(0.2)), sun: Some(sun), lights: Vec::new() };
    let scene = scene(vec![lamp(-1.0, 1.0, 0), lamp(0.3, 2.0, 1)], materials, environment);
    let lights = render::light::Lights::new(&scene);
    let normal = Vec3::Y;

    let triangle_pdf = |direction: Vec3| -> f32 {
        scene
            .triangles
            .iter()
            .enumerate()
            .filter_map(|(index, triangle)| {
                let distance = intersect(triangle, Vec3::ZERO, direction)?;
                let cos_light = -direction.dot(triangle.edge_cross().normalize());
                Some(lights.triangle_pdf(index as u32, distance, cos_light))
            })
            .sum()
    };
    // Uniform directions on the sphere: the integral is 4 pi times the mean density.
    let n = 400_000;
    let mut integral = 0.0f64;
    let mut sampler = render::sampler::Sampler::new(11, 0, 0, 0);
    for _ in 0..n {
        let [u, v] = sampler.next_2d();
        let z = 1.0 - 2.0 * u;
        let r = (1.0 - z * z).max(0.0).sqrt();
        let direction = Vec3::new(r * (std::f32::consts::TAU * v).cos(), z, r * (std::f32::consts::TAU * v).sin());
        let distant: f32 = lights.escaped(direction, normal).iter().map(|(_, pdf)| pdf).sum();
        integral += (triangle_pdf(direction) + distant) as f64;
    }
    integral *= 4.0 * std::f64::consts::PI / n as f64;
    assert!((integral - 1.0).abs() < 0.01, "integral of the light-sampling density: {integral}");

    for i in 0..2000 {
        let mut sampler = render::sampler::Sampler::new(12, 0, 0, i);
        let choice = sampler.next_1d();
        let Some(sample) = lights.sample(&scene, Vec3::ZERO, normal, choice, sampler.next_2d()) else { continue };
        let distant: f32 = lights.escaped(sample.direction, normal).iter().map(|(_, pdf)| pdf).sum();
        let total = triangle_pdf(sample.direction) + distant;
        // A sample's own density is one of the terms of the total at its direction.
        assert!(sample.pdf <= total * (1.0 + 1e-4) && sample.pdf > 0.0, "{} vs {total}", sample.pdf);
    }
}

fn intersect(triangle: &Triangle, origin: Vec3, direction: Vec3) -> Option<f32> {
    let [p0, p1, p2] = triangle.positions;
    let (e1, e2) = (p1 - p0, p2 - p0);
    let p = direction.cross(e2);
    let det = e1.dot(p);
    let t_vec = origin - p0;
    let u = t_vec.dot(p) / det;
    let q = t_vec.cross(e1);
    let v = direction.dot(q) / det;
    let t = e2.dot(q) / det;
    (det.abs() > 1e-12 && u >= 0.0 && v >= 0.0 && u + v <= 1.0 && t > 0.0).then_some(t)
}

/// A floor lit by a point light, a spot light and a directional light at
/// once: direct light is albedo/pi x the sum of I cos / d^2 (times the spot's
/// falloff) and E cos, estimated with one light chosen per sample.
#[test]
fn punctual_lights_give_the_inverse_square_and_cosine_laws() {
    use scene::PunctualLight;
    let albedo = 0.6f32;
    let floor = quad(
        [Vec3::new(-5.0, 0.0, -5.0), Vec3::new(-5.0, 0.0, 5.0), Vec3::new(5.0, 0.0, 5.0), Vec3::new(5.0, 0.0, -5.0)],
        0,
    )
    .to_vec();
    let material = Material { base_color: Vec3::splat(albedo), ..Material::fallback("floor") };
    let point = PunctualLight::Point { position: Vec3::new(1.0, 2.0, 0.0), intensity: Vec3::splat(8.0) };
    let (cos_inner, cos_outer) = (0.95f32, 0.8f32);
    let spot_position = Vec3::new(0.0, 3.0, -1.0);
    let spot_axis = Vec3::new(0.0, -1.0, -0.3).normalize();
    let spot = PunctualLight::Spot {
        position: spot_position,
        direction: spot_axis,
        intensity: Vec3::splat(20.0),
        cos_inner,
        cos_outer,
    };
    let towards_light = Vec3::new(0.0, 1.0, 1.0).normalize();
    let directional = PunctualLight::Directional { towards_light, irradiance: Vec3::splat(2.0) };
    let environment = Environment { lights: vec![point, spot, directional], ..Environment::default() };
    let scene = scene(floor, vec![material], environment);
    let renderer = Renderer::new(&scene);
    let integrator = renderer.integrator(0, Default::default(), Default::default());

    let receiver = Vec3::ZERO;
    let to_point = Vec3::new(1.0, 2.0, 0.0) - receiver;
    let from_spot = (receiver - spot_position).normalize();
    let to_spot = spot_position - receiver;
    let ramp = ((from_spot.dot(spot_axis) - cos_outer) / (cos_inner - cos_outer)).clamp(0.0, 1.0);
    let irradiance = 8.0 * to_point.normalize().y / to_point.length_squared()
        + 20.0 * ramp * ramp * to_spot.normalize().y / to_spot.length_squared()
        + 2.0 * towards_light.y;
    let expected = albedo / std::f32::consts::PI * irradiance;
    let samples = 100_000;
    let mean: f32 = (0..samples)
        .map(|i| {
            let mut sampler = render::sampler::Sampler::new(2, 0, 0, i);
            integrator.sample(Vec3::new(0.0, 1.0, 0.0), Vec3::NEG_Y, &mut sampler).radiance.x
        })
        .sum::<f32>()
        / samples as f32;
    assert!(ramp > 0.0 && ramp < 1.0, "the receiver sits in the spot's falloff band: {ramp}");
    assert!((mean - expected).abs() / expected < 0.01, "{mean} vs {expected}");
}

/// A white furnace through the integrator: a plane of white metal (or white
/// dielectric) under a uniform unit sky, direct light only, seen along one
/// direction. Light sampling and BSDF sampling, weighed by MIS, must sum to
/// the BSDF's directional albedo, which quadrature of its `eval` gives; the
/// white dielectric's is 1.
#[test]
fn a_glossy_plane_under_a_unit_sky_reflects_its_directional_albedo() {
    use render::bsdf::Bsdf;
    let ground = ground_plane();
    let cos_o = 0.5f32;
    let outgoing = Vec3::new((1.0 - cos_o * cos_o).sqrt(), cos_o, 0.0);
    for (metallic, roughness) in [(1.0f32, 0.3f32), (1.0, 0.7), (0.0, 0.3)] {
        let material = Material {
            base_color: Vec3::ONE,
            metallic,
            roughness,
            specular_weight: 1.0,
            ..Material::fallback("white")
        };
        let scene =
            scene(ground.clone(), vec![material], Environment { sky: Some(Vec3::ONE), ..Environment::default() });
        let renderer = Renderer::new(&scene);
        let integrator = renderer.integrator(0, Default::default(), Default::default());
        let count = 40_000;
        let (mut sum, mut sum2) = (0.0f64, 0.0f64);
        for sample in 0..count {
            let mut sampler = render::sampler::Sampler::new(5, 0, 0, sample);
            let value = f64::from(integrator.sample(outgoing, -outgoing, &mut sampler).radiance.x);
            sum += value;
            sum2 += value * value;
        }
        let mean = sum / f64::from(count);
        let standard_error = ((sum2 / f64::from(count) - mean * mean) / f64::from(count)).sqrt();

        let reflectance = render::material::reflectance(&scene.materials[0], &[], [Vec2::ZERO; 2]);
        let bsdf = Bsdf::new(Vec3::Y, reflectance, Default::default());
        let (steps_theta, steps_phi) = (1000, 2000);
        let mut albedo = 0.0f64;
        for i in 0..steps_theta {
            let theta = (i as f32 + 0.5) / steps_theta as f32 * std::f32::consts::FRAC_PI_2;
            for j in 0..steps_phi {
                let phi = (j as f32 + 0.5) / steps_phi as f32 * std::f32::consts::TAU;
                let wi = Vec3::new(theta.sin() * phi.cos(), theta.cos(), theta.sin() * phi.sin());
                albedo += f64::from(bsdf.eval(outgoing, wi).0.x * wi.y * theta.sin());
            }
        }
        albedo *=
            f64::from(std::f32::consts::FRAC_PI_2 / steps_theta as f32 * std::f32::consts::TAU / steps_phi as f32);
        assert!(
            (mean - albedo).abs() < 4.0 * standard_error + 2e-3,
            "metallic {metallic}, roughness {roughness}: integrator {mean} vs albedo {albedo} (standard error {standard_error})"
        );
        assert!(mean < 1.0 + 4.0 * standard_error, "metallic {metallic}, roughness {roughness}: {mean}");
        if metallic == 0.0 {
            assert!((albedo - 1.0).abs() < 1e-2, "a white dielectric reflects all: {albedo}");
        }
    }
}
