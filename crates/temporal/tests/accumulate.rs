//! Accumulation on synthetic sequences whose answer is known: a plane seen
//! by a still camera (every frame's pixel is the same point, so the result
//! is the mean over the window), and by a camera sliding along it (a point
//! is averaged over exactly the frames whose field of view holds it).

use std::path::Path;

use dataset::{BuildOptions, Dataset, modulation};
use frames::{Frame, FrameInfo, Masking, Materials};
use glam::Vec3;
use render::camera::Camera;
use scene::{CameraKey, CameraPath};

const SIZE: usize = 16;
const FRAMES: u32 = 7;
/// The plane z = -PLANE_DISTANCE, facing +z, seen from z = 0.
const PLANE_DISTANCE: f32 = 5.0;
const FOV_Y_DEG: f32 = 40.0;

fn still_path() -> CameraPath {
    let key = CameraKey { frame: 0, position: Vec3::ZERO, look_at: Vec3::new(0.0, 0.0, -1.0), up: Vec3::Y };
    CameraPath::new(FOV_Y_DEG, vec![key]).unwrap()
}

/// A camera sliding `step` along +x a frame, looking straight at the plane.
fn sliding_path(step: f32) -> CameraPath {
    let key = |frame: u32| {
        let position = Vec3::new(step * frame as f32, 0.0, 0.0);
        CameraKey { frame, position, look_at: position - Vec3::Z, up: Vec3::Y }
    };
    CameraPath::new(FOV_Y_DEG, vec![key(0), key(1), key(FRAMES - 1)]).unwrap()
}

/// Frame `frame`'s colour and albedo of a pixel whose first hit is `point`.
type Shading = dyn Fn(u32, Vec3) -> ([f32; 3], [f32; 3]);

/// Writes frames of the plane along `path`, each pixel's depth its exact
/// distance, and packs them into a data set at `out`.
fn plane_dataset(dir: &Path, path: &CameraPath, shading: &Shading) -> Dataset {
    let frames_dir = dir.join("frames");
    std::fs::create_dir_all(&frames_dir).unwrap();
    for frame in 0..FRAMES {
        let camera = Camera::new(path.at(frame), SIZE as u32, SIZE as u32);
        let mut image = Frame {
            width: SIZE,
            height: SIZE,
            color: Vec::new(),
            albedo: Vec::new(),
            normal: vec![[0.0, 0.0, 1.0]; SIZE * SIZE],
            depth: Vec::new(),
        };
        for y in 0..SIZE {
            for x in 0..SIZE {
                let direction = camera.direction(x as f32 + 0.5, y as f32 + 0.5);
                let distance = PLANE_DISTANCE / -direction.z;
                let (color, albedo) = shading(frame, camera.position + distance * direction);
                image.color.push(color);
                image.albedo.push(albedo);
                image.depth.push(distance);
            }
        }
        let info = FrameInfo {
            spp: 1,
            seed: 1,
            frame,
            max_bounces: 1,
            aovs_only: false,
            materials: Materials::Full,
            masking: Masking::HeightCorrelated,
            scene: "a plane".into(),
            scene_digest: "plane".into(),
            camera: "synthetic".into(),
            camera_digest: path.digest(),
            nonfinite_samples: 0,
            renderer: "temporal's test".into(),
        };
        image.write(&frames_dir.join(frames::file_name(frame)), &info).unwrap();
    }
    let options = BuildOptions {
        demodulation_epsilon: modulation::DEFAULT_EPSILON,
        allow_nonfinite: false,
        frame_range: None,
        guides: None,
    };
    dataset::build(&frames_dir, &dir.join("data"), &options, &progress::Silent).unwrap();
    Dataset::open(&dir.join("data")).unwrap()
}

/// A value in [0, 1) from integers, the same on every run.
fn hash01(a: u32, b: u32, c: u32) -> f32 {
    let mut h = a.wrapping_mul(0x9E37_79B9) ^ b.wrapping_mul(0x85EB_CA6B) ^ c.wrapping_mul(0xC2B2_AE35);
    h ^= h >> 15;
    h = h.wrapping_mul(0x2C1B_3C6D);
    h ^= h >> 12;
    (h >> 8) as f32 / (1u32 << 24) as f32
}

fn settings(window: u32) -> temporal::Settings {
    temporal::Settings { window, ..Default::default() }
}

#[test]
fn a_still_camera_averages_each_pixel_over_the_window() {
    let dir = tempfile::tempdir().unwrap();
    // Colour and albedo vary per frame and per pixel (by the point's position).
    let shading = |frame: u32, point: Vec3| {
        let key = ((point.x * 1000.0) as i32 as u32, (point.y * 1000.0) as i32 as u32);
        let color = [0, 1, 2].map(|c| 3.0 * hash01(frame, key.0 ^ key.1.rotate_left(16), c));
        let albedo = [0, 1, 2].map(|c| 0.2 + 0.6 * hash01(frame + 100, key.0 ^ key.1.rotate_left(16), c));
        (color, albedo)
    };
    let input = plane_dataset(dir.path(), &still_path(), &shading);
    let out = dir.path().join("accumulated");
    let record = temporal::accumulate(&input, &still_path(), &out, settings(2), &progress::Silent).unwrap();
    let accumulated = Dataset::open(&out).unwrap();
    assert_eq!(accumulated.manifest.accumulation.as_ref(), Some(&record));
    let epsilon = input.manifest.demodulation_epsilon;
    let frame = |data: &Dataset, buffer, t: usize| {
        let crop = dataset::Crop { frames: t..t + 1, rows: 0..SIZE, columns: 0..SIZE };
        data.read_crop(buffer, &crop).unwrap()
    };
    for t in 0..FRAMES as usize {
        let window: Vec<usize> = (t.saturating_sub(2)..(t + 3).min(FRAMES as usize)).collect();
        let demodulated: Vec<Vec<f32>> =
            window.iter().map(|&s| frame(&input, dataset::Buffer::DemodulatedColor, s)).collect();
        let albedo = frame(&input, dataset::Buffer::Albedo, t);
        let got = frame(&accumulated, dataset::Buffer::Color, t);
        for (i, value) in got.iter().enumerate() {
            let mean = demodulated.iter().map(|d| f64::from(d[i])).sum::<f64>() / window.len() as f64;
            let expected = modulation::remodulate(mean as f32, albedo[i], epsilon);
            assert!((value - expected).abs() <= 1e-6 * expected.abs(), "frame {t}, value {i}: {value} vs {expected}");
        }
        assert_eq!(frame(&accumulated, dataset::Buffer::Albedo, t), albedo, "albedo is the input's");
    }
    // Frames 0 and 6 see 3 frames, 1 and 5 four, the others five.
    let mean = f64::from(3 + 4 + 5 + 5 + 5 + 4 + 3) / f64::from(FRAMES);
    assert!((record.mean_samples - mean).abs() < 1e-9, "{} frames a pixel, expected {mean}", record.mean_samples);
}

#[test]
fn a_sliding_camera_averages_a_point_over_the_frames_that_see_it() {
    let dir = tempfile::tempdir().unwrap();
    let step = 0.3;
    // Frame s paints the whole plane with the value s + 1, on a white albedo.
    let shading = |frame: u32, _point: Vec3| ([(frame + 1) as f32; 3], [1.0; 3]);
    let path = sliding_path(step);
    let input = plane_dataset(dir.path(), &path, &shading);
    let out = dir.path().join("accumulated");
    temporal::accumulate(&input, &path, &out, settings(3), &progress::Silent).unwrap();
    let accumulated = Dataset::open(&out).unwrap();
    // The plane's half width in view: the field of view's, at the plane's distance.
    let half_width = PLANE_DISTANCE * (0.5 * FOV_Y_DEG.to_radians()).tan();
    let mut checked = 0;
    for t in 0..FRAMES {
        let camera = Camera::new(path.at(t), SIZE as u32, SIZE as u32);
        let crop = dataset::Crop { frames: t as usize..t as usize + 1, rows: 0..SIZE, columns: 0..SIZE };
        let got = accumulated.read_crop(dataset::Buffer::Color, &crop).unwrap();
        for y in 0..SIZE {
            for x in 0..SIZE {
                let direction = camera.direction(x as f32 + 0.5, y as f32 + 0.5);
                let point_x = camera.position.x + PLANE_DISTANCE / -direction.z * direction.x;
                let sees = |s: u32| (point_x - step * s as f32).abs() < half_width;
                let window = t.saturating_sub(3)..(t + 4).min(FRAMES);
                // A point within a pixel of a window frame's edge may fall either way.
                let pixel = 2.0 * half_width / SIZE as f32;
                if window.clone().any(|s| ((point_x - step * s as f32).abs() - half_width).abs() < pixel) {
                    continue;
                }
                let seen_in: Vec<u32> = window.filter(|&s| sees(s)).collect();
                let expected = seen_in.iter().map(|&s| (s + 1) as f32).sum::<f32>() / seen_in.len() as f32;
                let value = got[(y * SIZE + x) * 3];
                // De-modulation by white albedo + epsilon and back: rounding only.
                assert!((value - expected).abs() < 1e-5 * expected, "frame {t} ({x}, {y}): {value} vs {expected}");
                checked += 1;
            }
        }
    }
    let all = FRAMES as usize * SIZE * SIZE;
    assert!(checked > all / 3, "{checked} of {all} pixels checked");
}

#[test]
fn a_window_of_zero_keeps_the_colour_to_rounding() {
    let dir = tempfile::tempdir().unwrap();
    let shading = |frame: u32, point: Vec3| ([hash01(frame, (point.x * 1e4) as i32 as u32, 7) * 2.0; 3], [0.5; 3]);
    let input = plane_dataset(dir.path(), &still_path(), &shading);
    let out = dir.path().join("accumulated");
    let record = temporal::accumulate(&input, &still_path(), &out, settings(0), &progress::Silent).unwrap();
    assert_eq!(record.mean_samples, 1.0);
    let accumulated = Dataset::open(&out).unwrap();
    for t in 0..FRAMES as usize {
        let (before, after) = (input.color().frame(t), accumulated.color().frame(t));
        let ulps = before.iter().zip(&after).map(|(a, b)| a.to_bits().abs_diff(b.to_bits())).max().unwrap();
        assert!(ulps <= 1, "frame {t}: {ulps} ulps");
    }
}

#[test]
fn another_camera_path_an_accumulated_input_or_the_input_as_output_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let shading = |_frame: u32, _point: Vec3| ([1.0; 3], [0.5; 3]);
    let input = plane_dataset(dir.path(), &still_path(), &shading);
    let message = |result: Result<dataset::Accumulation, temporal::TemporalError>| result.unwrap_err().to_string();
    let other = message(temporal::accumulate(
        &input,
        &sliding_path(0.1),
        &dir.path().join("a"),
        settings(1),
        &progress::Silent,
    ));
    assert!(other.contains("manifest.json") && other.contains("not along the camera path given"), "{other}");
    let replaced = message(temporal::accumulate(&input, &still_path(), &input.path, settings(1), &progress::Silent));
    assert!(replaced.contains("the data set it accumulates"), "{replaced}");
    let out = dir.path().join("accumulated");
    temporal::accumulate(&input, &still_path(), &out, settings(1), &progress::Silent).unwrap();
    let again = message(temporal::accumulate(
        &Dataset::open(&out).unwrap(),
        &still_path(),
        &dir.path().join("b"),
        settings(1),
        &progress::Silent,
    ));
    assert!(again.contains("accumulated already"), "{again}");
    assert!(!dir.path().join("a").exists() && !dir.path().join("b").exists(), "nothing is left behind");
    // A window wider than the sequence holds the sequence: every frame, once.
    let widest = temporal::Settings { window: u32::MAX, ..Default::default() };
    let record = temporal::accumulate(&input, &still_path(), &dir.path().join("c"), widest, &progress::Silent).unwrap();
    assert_eq!(record.mean_samples, f64::from(FRAMES));
}
