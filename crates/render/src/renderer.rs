//! One frame, rendered in 16x16 tiles in parallel into owned buffers; each
//! pixel sample keyed by (seed, frame, pixel, sample), so the bits do not
//! depend on the thread count.

use std::sync::atomic::{AtomicU64, Ordering};

use frames::{Frame, Masking, Materials};
use glam::{DVec3, Vec3};
use rayon::prelude::*;
use scene::Scene;

use crate::RenderError;
use crate::bvh::Bvh;
use crate::camera::Camera;
use crate::integrator::{Integrator, PathSample};
use crate::lanes::Lockstep;
use crate::light::Lights;
use crate::memory::prefer_huge_pages;
use crate::sampler::{PixelKey, Sampler};

/// What to render, apart from the scene and camera.
#[derive(Clone, Debug, PartialEq)]
pub struct RenderSettings {
    pub width: u32,
    pub height: u32,
    pub spp: u32,
    pub seed: u64,
    /// Indirect bounces after the first hit; 0 is direct light only.
    pub max_bounces: u32,
    /// Only the first-hit buffers (albedo, normal, depth), colour left black:
    /// a guides render at the cost of one ray per sample. They are the bits a
    /// full render of the same seed writes, since the camera ray takes the
    /// sampler's first numbers either way.
    pub aovs_only: bool,
    /// The files' materials, or every surface Lambertian in its base colour
    /// (for comparisons: the renderer before it read materials).
    pub materials: Materials,
    /// The GGX lobes' masking-shadowing form.
    pub masking: Masking,
}

impl RenderSettings {
    pub fn validate(&self) -> Result<(), RenderError> {
        if self.width == 0 || self.height == 0 {
            return Err(RenderError::Settings(format!(
                "width and height must be at least 1, got {}x{}",
                self.width, self.height
            )));
        }
        if self.spp == 0 {
            return Err(RenderError::Settings("spp must be at least 1".into()));
        }
        let pixels = u64::from(self.width) * u64::from(self.height);
        let needed = pixels * FRAME_BYTES_PER_PIXEL;
        if let Some(available) = files::available_memory_bytes().filter(|&available| needed > available) {
            return Err(RenderError::Settings(format!(
                "a {}x{} frame needs about {:.1} GiB while it is rendered and written, \
                 and this machine has {:.1} GiB available",
                self.width,
                self.height,
                needed as f64 / files::GIB,
                available as f64 / files::GIB
            )));
        }
        Ok(())
    }
}

/// Peak bytes per pixel of a frame being rendered and written: the tiles'
/// results, the frame's ten floats, and the EXR encoder's copy of them; a
/// bound on the peak memory `sppkit render` reports (docs/DESIGN.md).
pub const FRAME_BYTES_PER_PIXEL: u64 = 160;

/// A frame with the count of samples that were NaN or infinite and left
/// out, and of the rays traced for it.
pub struct RenderedFrame {
    pub frame: Frame,
    pub nonfinite_samples: u64,
    pub rays: u64,
}

const TILE: u32 = 16;

pub struct Renderer<'a> {
    pub scene: &'a Scene,
    pub bvh: Bvh,
    pub lights: Lights,
    /// How its integrators trace paths side by side: one the processor supports.
    lockstep: Lockstep,
}

impl<'a> Renderer<'a> {
    pub fn new(scene: &'a Scene) -> Self {
        prefer_huge_pages(&scene.triangles);
        for texture in &scene.textures {
            prefer_huge_pages(&texture.texels);
        }
        Self { scene, bvh: Bvh::build(scene), lights: Lights::new(scene), lockstep: Lockstep::preferred() }
    }

    /// This renderer tracing paths side by side in `lockstep`, which renders
    /// the same bits.
    ///
    /// # Panics
    /// Where the processor lacks `lockstep`'s instructions.
    pub fn with_lockstep(self, lockstep: Lockstep) -> Self {
        assert!(lockstep.is_supported(), "this processor lacks the instructions of {lockstep}");
        Self { lockstep, ..self }
    }

    /// How this renderer traces paths side by side.
    pub fn lockstep(&self) -> Lockstep {
        self.lockstep
    }

    /// The path tracer over this scene, its BVH and its lights.
    pub fn integrator(&self, max_bounces: u32, materials: Materials, masking: Masking) -> Integrator<'_> {
        let (scene, bvh, lights, lockstep) = (self.scene, &self.bvh, &self.lights, self.lockstep);
        Integrator { scene, bvh, lights, max_bounces, materials, masking, lockstep }
    }

    /// Renders one frame; `paths_done` is advanced by each tile's paths as it finishes.
    pub fn render_frame(
        &self,
        camera: &Camera,
        frame_number: u32,
        settings: &RenderSettings,
        paths_done: &AtomicU64,
    ) -> RenderedFrame {
        let integrator = self.integrator(settings.max_bounces, settings.materials, settings.masking);
        let (width, height) = (settings.width, settings.height);
        let tiles: Vec<(u32, u32)> = (0..height.div_ceil(TILE))
            .flat_map(|ty| (0..width.div_ceil(TILE)).map(move |tx| (tx * TILE, ty * TILE)))
            .collect();
        let rendered: Vec<(Vec<PixelSums>, (u32, u32))> = tiles
            .par_iter()
            .map(|&(x0, y0)| {
                let tile = Tile { x0, y0, x1: (x0 + TILE).min(width), y1: (y0 + TILE).min(height) };
                let pixels = render_tile(&integrator, camera, frame_number, settings, tile);
                paths_done.fetch_add(pixels.len() as u64 * settings.spp as u64, Ordering::Relaxed);
                (pixels, (x0, y0))
            })
            .collect();

        let n = width as usize * height as usize;
        let mut frame = Frame {
            width: width as usize,
            height: height as usize,
            color: vec![[0.0; 3]; n],
            albedo: vec![[0.0; 3]; n],
            normal: vec![[0.0; 3]; n],
            depth: vec![0.0; n],
        };
        let mut nonfinite_samples = 0;
        let mut rays = 0;
        for (pixels, (x0, y0)) in rendered {
            let tile_width = (x0 + TILE).min(width) - x0;
            for (i, sums) in pixels.into_iter().enumerate() {
                let (x, y) = (x0 + i as u32 % tile_width, y0 + i as u32 / tile_width);
                let index = y as usize * width as usize + x as usize;
                nonfinite_samples += sums.nonfinite as u64;
                rays += sums.rays;
                let finite = (settings.spp - sums.nonfinite).max(1) as f32;
                let samples = settings.spp as f32;
                frame.color[index] = (sums.radiance / finite as f64).as_vec3().to_array();
                frame.albedo[index] = (sums.albedo / samples).to_array();
                frame.normal[index] = sums.normal.normalize_or_zero().to_array();
                frame.depth[index] = if sums.hits > 0 { sums.depth / sums.hits as f32 } else { 0.0 };
            }
        }
        RenderedFrame { frame, nonfinite_samples, rays }
    }
}

/// Sums over one pixel's samples.
#[derive(Default)]
struct PixelSums {
    /// In f64: thousands of samples of high dynamic range would lose digits in f32.
    radiance: DVec3,
    albedo: Vec3,
    normal: Vec3,
    depth: f32,
    hits: u32,
    nonfinite: u32,
    rays: u64,
}

impl PixelSums {
    fn add(&mut self, sample: &PathSample) {
        if sample.radiance.is_finite() {
            self.radiance += sample.radiance.as_dvec3();
        } else {
            self.nonfinite += 1;
        }
        self.albedo += sample.albedo;
        self.rays += u64::from(sample.rays);
        self.normal += sample.normal;
        if let Some(depth) = sample.depth {
            self.depth += depth;
            self.hits += 1;
        }
    }
}

/// The pixels from (x0, y0) up to, not including, (x1, y1).
#[derive(Clone, Copy)]
struct Tile {
    x0: u32,
    y0: u32,
    x1: u32,
    y1: u32,
}

/// The sums of a tile's pixels, row by row. The tile's samples are traced
/// [`Lockstep::lanes`] at a time in pixel and sample order, so that each pixel's sums
/// still add its samples in the order of their index; first hits alone
/// (`aovs_only`) one at a time, as they are drawn.
fn render_tile(
    integrator: &Integrator,
    camera: &Camera,
    frame: u32,
    settings: &RenderSettings,
    tile: Tile,
) -> Vec<PixelSums> {
    let mut pixels: Vec<PixelSums> =
        (0..(tile.x1 - tile.x0) * (tile.y1 - tile.y0)).map(|_| PixelSums::default()).collect();
    let mut batch = Batch::default();
    let coordinates = (tile.y0..tile.y1).flat_map(|y| (tile.x0..tile.x1).map(move |x| (x, y)));
    for (slot, (x, y)) in coordinates.enumerate() {
        let key = PixelKey::new(settings.seed, frame, y as u64 * settings.width as u64 + x as u64);
        for sample_index in 0..settings.spp {
            let mut sampler = key.sampler(sample_index);
            // Box filter: a uniform position inside the pixel.
            let [jx, jy] = sampler.next_2d();
            let direction = camera.direction(x as f32 + jx, y as f32 + jy);
            if settings.aovs_only {
                pixels[slot].add(&integrator.first_hit(camera.position, direction));
                continue;
            }
            batch.slots.push(slot);
            batch.directions.push(direction);
            batch.samplers.push(sampler);
            if batch.slots.len() == integrator.lockstep().lanes() {
                batch.trace(integrator, camera.position, &mut pixels);
            }
        }
    }
    batch.trace(integrator, camera.position, &mut pixels);
    pixels
}

/// Camera samples waiting to be traced together, with the pixel slot each belongs to.
#[derive(Default)]
struct Batch {
    slots: Vec<usize>,
    directions: Vec<Vec3>,
    samplers: Vec<Sampler>,
}

impl Batch {
    /// Traces the waiting samples into their pixels' sums and empties the batch.
    fn trace(&mut self, integrator: &Integrator, origin: Vec3, pixels: &mut [PixelSums]) {
        if self.slots.is_empty() {
            return;
        }
        let samples = integrator.sample_lanes(origin, &self.directions, &mut self.samplers);
        for (slot, sample) in self.slots.iter().zip(&samples) {
            pixels[*slot].add(sample);
        }
        self.slots.clear();
        self.directions.clear();
        self.samplers.clear();
    }
}
