//! `sppkit._sppkit`, the native module of the `sppkit` Python package: the
//! renderer, the frame format, the training crops and the study's metrics,
//! from the crates the command line uses (no second implementation of any
//! of them). The Python side (`sppkit/__init__.py`) documents and types the
//! API.

mod batches;

use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicU64;

use numpy::{IntoPyArray, PyArrayMethods, PyReadonlyArrayDyn, PyUntypedArrayMethods};
use pyo3::create_exception;
use pyo3::exceptions::PyException;
use pyo3::prelude::*;
use pyo3::types::PyDict;

create_exception!(_sppkit, SppkitError, PyException, "A file sppkit cannot use, or settings it refuses.");

fn error(message: impl std::fmt::Display) -> PyErr {
    SppkitError::new_err(message.to_string())
}

/// The layers of frames, each `[frames, height, width, channels]` float32
/// (`depth` without its channel axis).
struct Layers {
    shape: (usize, usize, usize),
    color: Vec<f32>,
    albedo: Vec<f32>,
    normal: Vec<f32>,
    depth: Vec<f32>,
}

impl Layers {
    fn new(frames: usize, width: usize, height: usize) -> Self {
        let rgb = frames * width * height * 3;
        Self {
            shape: (frames, height, width),
            color: Vec::with_capacity(rgb),
            albedo: Vec::with_capacity(rgb),
            normal: Vec::with_capacity(rgb),
            depth: Vec::with_capacity(rgb / 3),
        }
    }

    fn push(&mut self, frame: &frames::Frame) {
        self.color.extend(frame.color.as_flattened());
        self.albedo.extend(frame.albedo.as_flattened());
        self.normal.extend(frame.normal.as_flattened());
        self.depth.extend(&frame.depth);
    }

    fn into_dict(self, py: Python<'_>) -> PyResult<Bound<'_, PyDict>> {
        let (frames, height, width) = self.shape;
        let layers = PyDict::new(py);
        for (name, values) in [("color", self.color), ("albedo", self.albedo), ("normal", self.normal)] {
            layers.set_item(name, values.into_pyarray(py).reshape(vec![frames, height, width, 3])?)?;
        }
        layers.set_item("depth", self.depth.into_pyarray(py).reshape(vec![frames, height, width])?)?;
        Ok(layers)
    }
}

/// The float32 values per pixel of a frame's layers: colour, albedo, normal, depth.
const VALUES_PER_PIXEL: u64 = 10;

/// The layers of every frame are returned at once: frames whose layers need
/// more than the memory `available` are refused before anything is rendered.
fn check_layers_fit(frames: &std::ops::Range<u32>, width: u32, height: u32, available: Option<u64>) -> PyResult<()> {
    let pixels = u64::from(width) * u64::from(height);
    // The arrays, and one frame being rendered.
    let needed = (frames.len() as u64)
        .saturating_mul(pixels * VALUES_PER_PIXEL * 4)
        .saturating_add(pixels * render::FRAME_BYTES_PER_PIXEL);
    match available {
        Some(available) if needed > available => Err(error(format!(
            "frames {}..{} at {width}x{height} need about {:.1} GiB in memory, and this machine has {:.1} GiB \
             available; render fewer frames at a time, or write them to files with `sppkit render`",
            frames.start,
            frames.end,
            needed as f64 / files::GIB,
            available as f64 / files::GIB
        ))),
        _ => Ok(()),
    }
}

/// Tells a Python callback the frames done, from the paths `sppkit render`'s
/// sequence reports; the callback's first exception is kept for the caller,
/// since a sequence cannot be stopped from its progress.
struct FramesDone {
    callback: Option<Py<PyAny>>,
    paths_per_frame: u64,
    total: std::sync::atomic::AtomicU64,
    reported: std::sync::Mutex<u64>,
    failure: std::sync::Mutex<Option<PyErr>>,
}

impl progress::Progress for FramesDone {
    fn start(&self, total: u64, _unit: &'static str) {
        self.total.store(total / self.paths_per_frame, std::sync::atomic::Ordering::Relaxed);
    }

    fn set_position(&self, paths: u64) {
        let Some(callback) = &self.callback else { return };
        let done = paths / self.paths_per_frame;
        let mut reported = self.reported.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
        if done <= *reported {
            return;
        }
        *reported = done;
        let total = self.total.load(std::sync::atomic::Ordering::Relaxed);
        if let Err(err) = Python::attach(|py| callback.bind(py).call1((done, total)).map(drop)) {
            self.failure.lock().unwrap_or_else(|poisoned| poisoned.into_inner()).get_or_insert(err);
        }
    }
}

/// Renders frames `start..end` of a scene's camera path (or `camera`'s) into
/// memory, with the GIL released; `progress(done, total)` after each frame.
/// With `out`, the frames are rendered into that folder by `sppkit render`'s
/// own code (the same files, headers and resumption) and read back.
#[pyfunction(name = "render")]
#[pyo3(signature = (scene, *, width, height, spp, seed, frames, camera=None, environment=None, max_bounces=1, aovs_only=false, progress=None, out=None))]
#[allow(clippy::too_many_arguments)] // Python's keyword arguments, one each
fn render_frames<'py>(
    py: Python<'py>,
    scene: PathBuf,
    width: u32,
    height: u32,
    spp: u32,
    seed: u64,
    frames: (u32, u32),
    camera: Option<PathBuf>,
    environment: Option<PathBuf>,
    max_bounces: u32,
    aovs_only: bool,
    progress: Option<Py<PyAny>>,
    out: Option<PathBuf>,
) -> PyResult<Bound<'py, PyDict>> {
    let settings = render::RenderSettings {
        width,
        height,
        spp,
        seed,
        max_bounces,
        aovs_only,
        materials: render::Materials::Full,
        masking: render::Masking::HeightCorrelated,
    };
    let layers = py.detach(|| -> PyResult<Layers> {
        settings.validate().map_err(error)?;
        let range = frames.0..frames.1;
        if range.is_empty() {
            return Err(error(format!("frames {}..{} is empty: the range is half-open", range.start, range.end)));
        }
        check_layers_fit(&range, width, height, files::available_memory_bytes())?;
        let mut loaded = scene::Scene::load_with(&scene, &scene::GltfOptions::default()).map_err(error)?;
        if let Some(environment) = &environment {
            loaded.set_environment_file(environment).map_err(error)?;
        }
        let (path, camera_name) = loaded.camera_path_or(camera.as_deref()).map_err(error)?;
        path.check_frames(range.clone()).map_err(error)?;
        let mut layers = Layers::new(range.len(), width as usize, height as usize);
        if let Some(out) = out {
            let job = render::SequenceJob {
                scene: &loaded,
                camera_path: &path,
                camera_name,
                settings,
                frames: range.clone(),
                out_dir: out.clone(),
                existing: render::ExistingFrames::Keep,
                lockstep: None,
            };
            let frames_done = FramesDone {
                callback: progress,
                paths_per_frame: u64::from(width) * u64::from(height) * u64::from(spp),
                total: 0.into(),
                reported: 0.into(),
                failure: None.into(),
            };
            render::render_sequence(&job, &frames_done).map_err(error)?;
            if let Some(err) = frames_done.failure.into_inner().unwrap_or_else(|poisoned| poisoned.into_inner()) {
                return Err(err);
            }
            for frame in range {
                layers.push(&frames::Frame::read(&out.join(frames::file_name(frame))).map_err(error)?.0);
            }
            return Ok(layers);
        }
        let renderer = render::Renderer::new(&loaded);
        let paths = AtomicU64::new(0);
        for (done, frame) in range.clone().enumerate() {
            let view = render::camera::Camera::new(path.at(frame), width, height);
            layers.push(&renderer.render_frame(&view, frame, &settings, &paths).frame);
            if let Some(callback) = &progress {
                Python::attach(|py| callback.bind(py).call1((done + 1, range.len())).map(drop))?;
            }
        }
        Ok(layers)
    })?;
    layers.into_dict(py)
}

/// Each frame's camera: its position and the axes of its rays
/// ([`render::camera::Camera::axes`]), `[frames, 3]` each.
#[pyfunction]
#[pyo3(signature = (scene, *, frames, width, height, camera=None))]
fn cameras<'py>(
    py: Python<'py>,
    scene: PathBuf,
    frames: (u32, u32),
    width: u32,
    height: u32,
    camera: Option<PathBuf>,
) -> PyResult<Bound<'py, PyDict>> {
    let range = frames.0..frames.1;
    if range.is_empty() || width == 0 || height == 0 {
        return Err(error(format!("frames {}..{} at {width}x{height}: nothing to place", range.start, range.end)));
    }
    let views = py.detach(|| -> PyResult<Vec<render::camera::Camera>> {
        let loaded = scene::Scene::load_with(&scene, &scene::GltfOptions::default()).map_err(error)?;
        let (path, _) = loaded.camera_path_or(camera.as_deref()).map_err(error)?;
        path.check_frames(range.clone()).map_err(error)?;
        Ok(range.clone().map(|frame| render::camera::Camera::new(path.at(frame), width, height)).collect())
    })?;
    let result = PyDict::new(py);
    let mut columns: [Vec<f32>; 4] = Default::default();
    for view in &views {
        let [forward, right, up] = view.axes();
        for (column, vector) in columns.iter_mut().zip([view.position, forward, right, up]) {
            column.extend(vector.to_array());
        }
    }
    for (name, column) in ["position", "forward", "right", "up"].into_iter().zip(columns) {
        result.set_item(name, column.into_pyarray(py).reshape(vec![views.len(), 3])?)?;
    }
    Ok(result)
}

/// A frame file's layers (each with a leading axis of one frame) and its header.
#[pyfunction]
fn read_frame<'py>(py: Python<'py>, path: PathBuf) -> PyResult<(Bound<'py, PyDict>, Bound<'py, PyDict>)> {
    let (frame, info) = py.detach(|| frames::Frame::read(&path)).map_err(error)?;
    let mut layers = Layers::new(1, frame.width, frame.height);
    layers.push(&frame);
    let header = PyDict::new(py);
    header.set_item("spp", info.spp)?;
    header.set_item("seed", info.seed)?;
    header.set_item("frame", info.frame)?;
    header.set_item("max_bounces", info.max_bounces)?;
    header.set_item("aovs_only", info.aovs_only)?;
    header.set_item("materials", info.materials.as_str())?;
    header.set_item("masking", info.masking.as_str())?;
    header.set_item("scene", info.scene)?;
    header.set_item("scene_digest", info.scene_digest)?;
    header.set_item("camera", info.camera)?;
    header.set_item("camera_digest", info.camera_digest)?;
    header.set_item("nonfinite_samples", info.nonfinite_samples)?;
    header.set_item("renderer", info.renderer)?;
    Ok((layers.into_dict(py)?, header))
}

/// The RGB channels of any OpenEXR image as `[height, width, 3]`, read as
/// `sppkit eval` reads images (a denoised frame holds colour alone).
#[pyfunction]
fn read_image<'py>(py: Python<'py>, path: PathBuf) -> PyResult<Bound<'py, PyAny>> {
    let image = py.detach(|| eval::read_exr_rgb(&path)).map_err(error)?;
    let (height, width) = (image.height, image.width);
    Ok(image.rgb.into_flattened().into_pyarray(py).reshape(vec![height, width, 3])?.into_any())
}

/// `values` as `count` pixels of `channels`, from an array of `[height, width(, channels)]`.
fn pixels(
    values: &PyReadonlyArrayDyn<'_, f32>,
    name: &str,
    size: (usize, usize),
    channels: usize,
) -> PyResult<Vec<f32>> {
    let expected: Vec<usize> = if channels == 1 { vec![size.1, size.0] } else { vec![size.1, size.0, channels] };
    if values.shape() != expected.as_slice() {
        return Err(error(format!("{name} has shape {:?}; this frame needs {expected:?}", values.shape())));
    }
    Ok(values.as_array().iter().copied().collect())
}

fn rgb(values: Vec<f32>) -> Vec<[f32; 3]> {
    values.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect()
}

/// Writes a frame file: `color`, `albedo` and `normal` of `[height, width, 3]`,
/// `depth` of `[height, width]`, and the header `read_frame` gives.
#[pyfunction]
fn write_frame(
    path: PathBuf,
    color: PyReadonlyArrayDyn<'_, f32>,
    albedo: PyReadonlyArrayDyn<'_, f32>,
    normal: PyReadonlyArrayDyn<'_, f32>,
    depth: PyReadonlyArrayDyn<'_, f32>,
    header: &Bound<'_, PyDict>,
) -> PyResult<()> {
    let shape = color.shape();
    if shape.len() != 3 || shape[2] != 3 {
        return Err(error(format!("color has shape {shape:?}; a frame's colour is [height, width, 3]")));
    }
    let size = (shape[1], shape[0]);
    let frame = frames::Frame {
        width: size.0,
        height: size.1,
        color: rgb(pixels(&color, "color", size, 3)?),
        albedo: rgb(pixels(&albedo, "albedo", size, 3)?),
        normal: rgb(pixels(&normal, "normal", size, 3)?),
        depth: pixels(&depth, "depth", size, 1)?,
    };
    let item = |key: &str| -> PyResult<Bound<'_, PyAny>> {
        header.get_item(key)?.ok_or_else(|| error(format!("the header has no {key:?} (read_frame gives every key)")))
    };
    let info = frames::FrameInfo {
        spp: item("spp")?.extract()?,
        seed: item("seed")?.extract()?,
        frame: item("frame")?.extract()?,
        max_bounces: item("max_bounces")?.extract()?,
        aovs_only: item("aovs_only")?.extract()?,
        materials: {
            let name: String = item("materials")?.extract()?;
            render::Materials::from_name(&name)
                .ok_or_else(|| error(format!("materials {name:?} is not full or diffuse")))?
        },
        masking: {
            let name: String = item("masking")?.extract()?;
            render::Masking::from_name(&name)
                .ok_or_else(|| error(format!("masking {name:?} is not height-correlated or separable")))?
        },
        scene: item("scene")?.extract()?,
        scene_digest: item("scene_digest")?.extract()?,
        camera: item("camera")?.extract()?,
        camera_digest: item("camera_digest")?.extract()?,
        nonfinite_samples: item("nonfinite_samples")?.extract()?,
        renderer: item("renderer")?.extract()?,
    };
    frame.write(Path::new(&path), &info).map_err(error)
}

/// Checks that `values` are images of `[height, width, 3]` behind `leading`
/// axes (0 for one image, 1 for a sequence).
fn check_images(values: &PyReadonlyArrayDyn<'_, f32>, name: &str, leading: usize) -> PyResult<()> {
    let shape = values.shape();
    if shape.len() != leading + 3 || shape[shape.len() - 1] != 3 {
        let form = if leading == 0 { "[height, width, 3]" } else { "[frames, height, width, 3]" };
        return Err(error(format!("{name} has shape {shape:?}; images are {form}")));
    }
    Ok(())
}

/// One image `[height, width, 3]` as the eval crate's.
fn image(view: numpy::ndarray::ArrayViewD<'_, f32>) -> eval::Image {
    let (height, width) = (view.shape()[0], view.shape()[1]);
    eval::Image { width, height, rgb: rgb(view.iter().copied().collect()) }
}

fn same_shape(image: &PyReadonlyArrayDyn<'_, f32>, reference: &PyReadonlyArrayDyn<'_, f32>) -> PyResult<()> {
    if image.shape() != reference.shape() {
        return Err(error(format!("image {:?} and reference {:?} differ in shape", image.shape(), reference.shape())));
    }
    Ok(())
}

/// The study's scores of one image `[height, width, 3]` against a reference,
/// after Reinhard tonemapping: `sppkit metrics --json`'s.
#[pyfunction]
fn score<'py>(
    py: Python<'py>,
    image: PyReadonlyArrayDyn<'py, f32>,
    reference: PyReadonlyArrayDyn<'py, f32>,
) -> PyResult<Bound<'py, PyDict>> {
    same_shape(&image, &reference)?;
    check_images(&image, "image", 0)?;
    let scores = eval::metrics::score(&self::image(image.as_array()), &self::image(reference.as_array()));
    let result = PyDict::new(py);
    result.set_item("psnr", scores.psnr)?;
    result.set_item("rmse", scores.rmse)?;
    result.set_item("ssim", scores.ssim)?;
    result.set_item("ssim_global", scores.ssim_global)?;
    Ok(result)
}

/// The temporal PSNR of a sequence `[frames, height, width, 3]` against its
/// reference, a frame at a time; `None` for a single frame.
#[pyfunction]
fn tpsnr(images: PyReadonlyArrayDyn<'_, f32>, references: PyReadonlyArrayDyn<'_, f32>) -> PyResult<Option<f64>> {
    same_shape(&images, &references)?;
    check_images(&images, "images", 1)?;
    let mut temporal = eval::metrics::TemporalError::default();
    for (frame, reference) in images.as_array().outer_iter().zip(references.as_array().outer_iter()) {
        temporal.add(&image(frame), &image(reference));
    }
    Ok(temporal.psnr())
}

/// `function` of each value and the albedo value beside it (arrays of one
/// shape), as an array of that shape.
fn modulation<'py>(
    py: Python<'py>,
    values: PyReadonlyArrayDyn<'py, f32>,
    albedo: PyReadonlyArrayDyn<'py, f32>,
    function: fn(f32, f32, f32) -> f32,
    epsilon: f32,
) -> PyResult<Bound<'py, PyAny>> {
    if values.shape() != albedo.shape() {
        return Err(error(format!("colour {:?} and albedo {:?} differ in shape", values.shape(), albedo.shape())));
    }
    let shape = values.shape().to_vec();
    let result: Vec<f32> =
        values.as_array().iter().zip(albedo.as_array().iter()).map(|(&v, &a)| function(v, a, epsilon)).collect();
    Ok(result.into_pyarray(py).reshape(shape)?.into_any())
}

/// colour / (albedo + epsilon), as data sets store their colour.
#[pyfunction]
#[pyo3(signature = (colour, albedo, epsilon=dataset::modulation::DEFAULT_EPSILON))]
fn demodulate<'py>(
    py: Python<'py>,
    colour: PyReadonlyArrayDyn<'py, f32>,
    albedo: PyReadonlyArrayDyn<'py, f32>,
    epsilon: f32,
) -> PyResult<Bound<'py, PyAny>> {
    modulation(py, colour, albedo, dataset::modulation::demodulate, epsilon)
}

/// The inverse of [`demodulate`]: radiance from a de-modulated value.
#[pyfunction]
#[pyo3(signature = (demodulated, albedo, epsilon=dataset::modulation::DEFAULT_EPSILON))]
fn remodulate<'py>(
    py: Python<'py>,
    demodulated: PyReadonlyArrayDyn<'py, f32>,
    albedo: PyReadonlyArrayDyn<'py, f32>,
    epsilon: f32,
) -> PyResult<Bound<'py, PyAny>> {
    modulation(py, demodulated, albedo, dataset::modulation::remodulate, epsilon)
}

#[pymodule]
fn _sppkit(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("SppkitError", m.py().get_type::<SppkitError>())?;
    m.add_function(wrap_pyfunction!(render_frames, m)?)?;
    m.add_function(wrap_pyfunction!(read_frame, m)?)?;
    m.add_function(wrap_pyfunction!(cameras, m)?)?;
    m.add_function(wrap_pyfunction!(read_image, m)?)?;
    m.add_function(wrap_pyfunction!(write_frame, m)?)?;
    m.add_function(wrap_pyfunction!(score, m)?)?;
    m.add_function(wrap_pyfunction!(tpsnr, m)?)?;
    m.add_function(wrap_pyfunction!(demodulate, m)?)?;
    m.add_function(wrap_pyfunction!(remodulate, m)?)?;
    m.add_class::<batches::Pairs>()?;
    m.add_function(wrap_pyfunction!(batches::epoch_seed, m)?)?;
    m.add("DEMODULATION_EPSILON", dataset::modulation::DEFAULT_EPSILON)?;
    Ok(())
}
