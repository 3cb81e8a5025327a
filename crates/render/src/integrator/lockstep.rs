//! N paths at a time, as the renderer traces them: each stage of a path
//! (the light sample and its shadow ray's ends, the BSDF's value and
//! density there, the BSDF sample, MIS) computed for N samples at once on
//! SIMD lanes, in structure-of-arrays form, and the surface records too
//! where all N are Lambertian with no normal map, and sine and cosine
//! ([`crate::sincos`]); traversal, the sampler's hashes, texture and
//! albedo-table lookups, the records of other surfaces, a punctual light's
//! direction and shadow ray, and the light that escaped rays see lane by
//! lane. Every lockstep function does the operations of its one-path
//! counterpart in [`Integrator::sample`] in the same order, with no fused
//! multiply-adds but sine and cosine's own, so each lane gets the bits
//! that function gives its sample (a test compares them).
//!
//! The lockstep functions inline into one function per [`Lockstep`], built
//! for its instruction set, which [`Integrator::sample_lanes`] picks: that
//! is what puts their loops over lanes on AVX2 or AVX-512 registers in a
//! binary built for any x86-64 processor.

use std::f32::consts::{FRAC_1_PI, TAU};

use frames::Materials;
use glam::{Vec2, Vec3};

use super::{Face, Integrator, PathSample, RayEnd, Receiver, Surface};
use crate::bsdf::lanes::{BsdfSampleLanes, LobesLanes};
use crate::bvh::{Hit, interpolate};
use crate::lanes::{
    Floats, Lockstep, Mask, Vec3s, Wide8, basis_lanes, cosine_hemisphere_direction, each_lane, lanes_where,
};
use crate::light::{EmissiveTriangle, Emitter, LightSample};
use crate::material;
use crate::sampler::Sampler;
use crate::sampling::{luminance, power_heuristic};
use crate::sincos::sin_cos_lanes;

impl Integrator<'_> {
    /// [`Self::sample`] for up to [`Lockstep::lanes`] rays from `origin`,
    /// each with its own sampler, traced side by side in the integrator's
    /// [`Lockstep`]: the same samples, bit for bit.
    pub fn sample_lanes(&self, origin: Vec3, directions: &[Vec3], samplers: &mut [Sampler]) -> Vec<PathSample> {
        assert!(directions.len() <= self.lockstep.lanes() && directions.len() == samplers.len());
        // The integrator's lockstep is always one the processor supports
        // (`Lockstep::preferred`, or checked by `with_lockstep`).
        match self.lockstep {
            Lockstep::Baseline8 => self.trace_lanes::<Wide8, 8>(origin, directions, samplers),
            #[cfg(target_arch = "x86_64")]
            // SAFETY: the processor has AVX2 and the rest of x86-64-v3.
            Lockstep::Avx2x8 => unsafe { instruction_sets::avx2_8(self, origin, directions, samplers) },
            #[cfg(target_arch = "x86_64")]
            // SAFETY: as above.
            Lockstep::Avx2x16 => unsafe { instruction_sets::avx2_16(self, origin, directions, samplers) },
            #[cfg(target_arch = "x86_64")]
            // SAFETY: the processor has AVX-512 F, BW, DQ and VL and x86-64-v3.
            Lockstep::Avx512x16 => unsafe { instruction_sets::avx512_16(self, origin, directions, samplers) },
            #[cfg(not(target_arch = "x86_64"))]
            _ => unreachable!("{} is not supported on this processor", self.lockstep),
        }
    }

    /// [`Self::sample_lanes`], N lanes wide, inlined into the function of
    /// each instruction set.
    #[inline(always)]
    fn trace_lanes<F: Stages<N>, const N: usize>(
        &self,
        origin: Vec3,
        directions: &[Vec3],
        samplers: &mut [Sampler],
    ) -> Vec<PathSample> {
        let mut rays = [1u32; N];
        let ray_directions = Vec3s::gather(|lane| directions.get(lane).copied().unwrap_or(Vec3::Z));
        let hits = HitLanes::trace(|lane| {
            let &direction = directions.get(lane)?;
            self.bvh.closest_hit(self.scene, origin, direction, f32::INFINITY)
        });
        let escaped = |direction: Vec3| PathSample {
            radiance: self.seen_environment(direction),
            albedo: Vec3::ONE,
            normal: -direction,
            depth: None,
            rays: 1,
        };
        let mut live = hits.mask;
        // A pixel's samples share a batch, so a pixel where the camera sees
        // no surface leaves every lane empty: the lanes' set-up is saved.
        if live == 0 {
            return directions.iter().map(|&direction| escaped(direction)).collect();
        }
        let origins = Vec3s::splat(origin);
        let faces = F::faces(self, ray_directions, &hits);
        let mut surfaces = F::surfaces(self, origins, ray_directions, &hits, &faces);
        let emitted = Vec3s::gather(|lane| faces.emitted(self, lane, &hits).unwrap_or(Vec3::ZERO));
        let mut samples: Vec<PathSample> = (0..directions.len())
            .map(|lane| match hits.get(lane) {
                None => escaped(directions[lane]),
                Some(hit) => PathSample {
                    radiance: Vec3::ZERO,
                    albedo: if emitted.lane(lane).max_element() > 0.0 {
                        Vec3::ONE
                    } else {
                        surfaces.lobes.base_color().lane(lane)
                    },
                    normal: surfaces.shading_normal.lane(lane),
                    depth: Some(hit.distance),
                    rays: 1,
                },
            })
            .collect();
        // Emitters seen by the camera count fully.
        let mut radiance = emitted;
        let mut throughput = Vec3s::splat(Vec3::ONE);

        for bounce in 0..=self.max_bounces {
            if live == 0 {
                break;
            }
            let draws: [[f32; 3]; N] = each_lane(|lane| {
                if live & 1 << lane == 0 {
                    return [0.0; 3];
                }
                let sampler = &mut samplers[lane];
                [sampler.next_1d(), sampler.next_1d(), sampler.next_1d()]
            });
            let direct = self.direct_light_lanes(&surfaces, draws, live, &mut rays);
            radiance = radiance + throughput * direct;

            let bsdf_draws: [[f32; 2]; N] =
                each_lane(|lane| if live & 1 << lane == 0 { [0.0; 2] } else { samplers[lane].next_2d() });
            let bsdf = F::bsdf_sample(&surfaces.lobes, [0, 1].map(|axis| F::from_array(bsdf_draws.map(|u| u[axis]))));
            live &= bsdf.drawn;
            live &= bsdf.direction.dot(surfaces.geometric_normal).cmp_gt(F::ZERO).bits();
            let bsdf_pdf = bsdf.pdf;
            throughput = throughput.select(live, throughput * bsdf.weight);
            live &= !throughput.all_zero();
            let origins = offset_lanes(surfaces.point, surfaces.geometric_normal);
            // The sun and sky a BSDF sample that leaves the scene sees, MIS-weighted.
            let escape = |lane: usize, radiance: &mut Vec3s<F, N>| {
                let (direction, weight) = (bsdf.direction.lane(lane), throughput.lane(lane));
                let mut gathered = radiance.lane(lane);
                for (emitted, light_pdf) in self.lights.escaped(direction, surfaces.lobes.normal().lane(lane)) {
                    gathered += weight * emitted * power_heuristic(bsdf_pdf.lane(lane), light_pdf);
                }
                radiance.set_lane(lane, gathered);
            };
            let last = bounce == self.max_bounces;
            let hits = HitLanes::trace(|lane| {
                if live & 1 << lane == 0 {
                    return None;
                }
                rays[lane] += 1;
                match self.trace_bsdf_ray(origins.lane(lane), bsdf.direction.lane(lane), last) {
                    RayEnd::Surface(hit) => Some(hit),
                    RayEnd::Escaped => {
                        escape(lane, &mut radiance);
                        None
                    }
                    RayEnd::Unlit => None,
                }
            });
            live &= hits.mask;
            if live == 0 {
                break;
            }
            let faces = F::faces(self, bsdf.direction, &hits);
            for lane in (0..N).filter(|&lane| live & 1 << lane != 0) {
                let Some(hit) = hits.get(lane) else { continue };
                if let Some(emitted) = faces.emitted(self, lane, &hits) {
                    let front_cosine = faces.front_cosine.lane(lane);
                    let light_pdf = self.lights.triangle_pdf(hit.triangle, hit.distance, front_cosine.abs());
                    let weight = power_heuristic(bsdf_pdf.lane(lane), light_pdf);
                    let gathered = radiance.lane(lane) + throughput.lane(lane) * emitted * weight;
                    radiance.set_lane(lane, gathered);
                }
            }
            if bounce == self.max_bounces {
                break;
            }
            surfaces = F::surfaces(self, origins, bsdf.direction, &hits, &faces);
        }
        for (lane, sample) in samples.iter_mut().enumerate() {
            if sample.depth.is_some() {
                sample.radiance = radiance.lane(lane);
            }
            sample.rays = rays[lane];
        }
        samples
    }

    /// The faces the rays along `directions` hit, where they hit one.
    #[inline(always)]
    fn faces<F: Floats<N>, const N: usize>(&self, directions: Vec3s<F, N>, hits: &HitLanes<N>) -> FaceLanes<F, N> {
        let corner = |index: usize| {
            Vec3s::gather(|lane| {
                hits.get(lane).map_or(Vec3::ZERO, |hit| self.scene.triangles[hit.triangle as usize].positions[index])
            })
        };
        let (p0, p1, p2) = (corner(0), corner(1), corner(2));
        let front = (p1 - p0).cross(p2 - p0).normalize();
        FaceLanes { front_cosine: -directions.dot(front), front }
    }

    /// The surface records of the faces that rays from `origins` along
    /// `directions` hit: in lockstep where every lane's surface is
    /// Lambertian with no normal map, [`Integrator::surface`] lane by lane
    /// elsewhere.
    #[inline(always)]
    fn surfaces<F: Floats<N>, const N: usize>(
        &self,
        origins: Vec3s<F, N>,
        directions: Vec3s<F, N>,
        hits: &HitLanes<N>,
        faces: &FaceLanes<F, N>,
    ) -> SurfaceLanes<F, N> {
        let material = |hit: Hit| &self.scene.materials[self.scene.triangles[hit.triangle as usize].material as usize];
        let lambertian = self.materials == Materials::Diffuse
            || (0..N)
                .filter_map(|lane| hits.get(lane))
                .map(material)
                .all(|m| m.is_lambertian() && m.normal_texture.is_none());
        if lambertian {
            self.lambertian_surfaces(origins, directions, hits, faces)
        } else {
            self.surfaces_lane_by_lane(origins, directions, hits)
        }
    }

    /// [`Self::surfaces`] where every lane's surface is Lambertian with no
    /// normal map.
    #[inline(always)]
    fn lambertian_surfaces<F: Floats<N>, const N: usize>(
        &self,
        origins: Vec3s<F, N>,
        directions: Vec3s<F, N>,
        hits: &HitLanes<N>,
        faces: &FaceLanes<F, N>,
    ) -> SurfaceLanes<F, N> {
        let triangle = |lane: usize| hits.get(lane).map(|hit| &self.scene.triangles[hit.triangle as usize]);
        let [b1, b2] = hits.barycentric.map(F::from_array);
        let distance = F::from_array(hits.distance);
        let normal = |index: usize| Vec3s::gather(|lane| triangle(lane).map_or(Vec3::Z, |t| t.normals[index]));
        let front = faces.front;
        let geometric_normal = front.select_mask(!faces.front_cosine.cmp_gt(F::ZERO), -front);
        let interpolated = normal(0) * (F::ONE - b1 - b2) + normal(1) * b1 + normal(2) * b2;
        let shading_normal = interpolated.normalize_or(front);
        let below = shading_normal.dot(geometric_normal).cmp_lt(F::ZERO);
        let shading_normal = shading_normal.select_mask(below, -shading_normal);
        let materials: [Option<_>; N] = each_lane(|lane| {
            let hit = hits.get(lane)?;
            let triangle = &self.scene.triangles[hit.triangle as usize];
            let material = &self.scene.materials[triangle.material as usize];
            // The base colour is all a Lambertian surface reads of its
            // textures, and only a texture reads the UVs.
            let uvs = material
                .base_color_texture
                .map_or([Vec2::ZERO; 2], |_| triangle.uvs.map(|set| interpolate(set, hit.barycentric)));
            Some((material, uvs))
        });
        // Every lane's texel loads start before the first lookup waits for its own.
        for &(material, uvs) in materials.iter().flatten().filter(|(material, _)| material.base_color_texture.is_some())
        {
            material::prefetch_surface_texels(material, Materials::Diffuse, &self.scene.textures, uvs);
        }
        let base_color = Vec3s::gather(|lane| {
            materials[lane]
                .map_or(Vec3::ZERO, |(material, uvs)| material::base_color(material, &self.scene.textures, uvs))
        });
        SurfaceLanes {
            point: origins + directions * distance,
            geometric_normal,
            shading_normal,
            lobes: LobesLanes::lambertian(shading_normal, base_color),
        }
    }

    /// [`Self::surfaces`] from [`Integrator::surface`], lane by lane.
    #[inline(always)]
    fn surfaces_lane_by_lane<F: Floats<N>, const N: usize>(
        &self,
        origins: Vec3s<F, N>,
        directions: Vec3s<F, N>,
        hits: &HitLanes<N>,
    ) -> SurfaceLanes<F, N> {
        let faces: [Option<Face>; N] = each_lane(|lane| Some(self.face(directions.lane(lane), hits.get(lane)?)));
        // Every lane's texel loads start before the first lookup waits for its own.
        for face in faces.iter().flatten() {
            self.prefetch_texels(face);
        }
        let surfaces: [Option<Surface>; N] = each_lane(|lane| {
            Some(self.surface(origins.lane(lane), directions.lane(lane), hits.get(lane)?, faces[lane]?))
        });
        let field = |value: fn(&Surface) -> Vec3| Vec3s::gather(|lane| surfaces[lane].as_ref().map_or(Vec3::Z, value));
        SurfaceLanes {
            point: field(|surface| surface.point),
            geometric_normal: field(|surface| surface.geometric_normal),
            shading_normal: field(|surface| surface.shading_normal),
            lobes: LobesLanes::towards(each_lane(|lane| surfaces[lane].as_ref().map(|s| &s.bsdf)), -directions),
        }
    }

    /// One light sample at each live lane's surface from its three uniform
    /// numbers: [`Integrator::direct_light`](super::Integrator). `rays`
    /// counts each lane's shadow ray.
    #[inline(always)]
    fn direct_light_lanes<F: Floats<N>, const N: usize>(
        &self,
        surfaces: &SurfaceLanes<F, N>,
        draws: [[f32; 3]; N],
        live: u32,
        rays: &mut [u32; N],
    ) -> Vec3s<F, N> {
        let chosen: [Option<(Emitter, f32)>; N] =
            each_lane(|lane| (live & 1 << lane != 0).then(|| self.lights.choose(draws[lane][0])).flatten());
        let u = [1, 2].map(|axis| F::from_array(draws.map(|draw| draw[axis])));
        let lanes_choosing =
            |kind: fn(&Emitter) -> bool| lanes_where::<N>(|lane| chosen[lane].as_ref().is_some_and(|(e, _)| kind(e)));
        let triangle_lanes = lanes_choosing(|e| matches!(e, Emitter::Triangle(_)));
        let sun_lanes = lanes_choosing(|e| matches!(e, Emitter::Sun(_)));
        let sky_lanes = lanes_choosing(|e| matches!(e, Emitter::Sky(_)));
        // The lockstep arithmetic stays out of closures, which are built
        // for the baseline rather than the caller's instruction set.
        let triangles =
            if triangle_lanes != 0 { Some(self.triangle_light_geometry(surfaces, &chosen, u)) } else { None };
        let sun = chosen.iter().find_map(|lane| match lane {
            Some((Emitter::Sun(sun), _)) => Some(sun),
            _ => None,
        });
        #[allow(clippy::manual_map, reason = "a closure would be built for the baseline")]
        let suns = match sun {
            Some(sun) => Some(cone_samples(sun.direction, sun.one_minus_cos_half_angle, u)),
            None => None,
        };
        let skies = if sky_lanes != 0 { Some(cosine_hemisphere_samples(surfaces.lobes.normal(), u)) } else { None };
        // The sun's and the sky's samples in their lanes: a direction to no
        // point, with its density (the choice's probability included).
        let mut distant_direction = Vec3s::splat(Vec3::Z);
        if let Some(sun) = &suns {
            distant_direction = distant_direction.select(sun_lanes, *sun);
        }
        if let Some(sky) = &skies {
            distant_direction = distant_direction.select(sky_lanes, sky.direction);
        }
        let distant = if (sun_lanes | sky_lanes) != 0 {
            Some(DistantLightGeometry::new(surfaces, distant_direction))
        } else {
            None
        };
        // A punctual light's sample is a direction and a distance worked out
        // lane by lane; the BSDF towards it in lockstep.
        let punctual: [Option<LightSample>; N] = each_lane(|lane| match &chosen[lane] {
            Some((Emitter::Punctual(light), probability)) => {
                self.lights.sample_punctual(light, surfaces.point.lane(lane), *probability)
            }
            _ => None,
        });
        let punctual_bsdf = if punctual.iter().any(Option::is_some) {
            Some(surfaces.lobes.eval(Vec3s::gather(|lane| punctual[lane].map_or(Vec3::Z, |light| light.direction))))
        } else {
            None
        };
        Vec3s::gather(|lane| {
            let Some((emitter, probability)) = &chosen[lane] else { return Vec3::ZERO };
            let (pdf, radiance) = match emitter {
                Emitter::Triangle(emitter) => {
                    let g = triangles.as_ref().expect("the lanes that chose triangles have their geometry");
                    return self.finish_triangle_light(g, lane, emitter, rays);
                }
                Emitter::Sun(sun) => (probability / sun.solid_angle, sun.radiance),
                Emitter::Sky(radiance) => {
                    let cosine = skies.as_ref().expect("the lanes that chose the sky have its samples").cosine;
                    (probability * cosine.lane(lane).max(0.0) * FRAC_1_PI, *radiance)
                }
                Emitter::Punctual(_) => {
                    let Some(light) = &punctual[lane] else { return Vec3::ZERO };
                    let (f, bsdf_pdf) =
                        punctual_bsdf.as_ref().expect("the lanes that chose a punctual light have its BSDF");
                    let receiver = Receiver {
                        point: surfaces.point.lane(lane),
                        geometric_normal: surfaces.geometric_normal.lane(lane),
                        normal: surfaces.lobes.normal().lane(lane),
                    };
                    let bsdf = |_| (f.lane(lane), bsdf_pdf.lane(lane));
                    return self.light_arriving(receiver, light, bsdf, &mut rays[lane]);
                }
            };
            let g = distant.as_ref().expect("the lanes that chose the sun or sky have their geometry");
            let cosine = g.cosine.lane(lane);
            if pdf <= 0.0 || g.geometric_cosine.lane(lane) <= 0.0 || cosine <= 0.0 || luminance(radiance) <= 0.0 {
                return Vec3::ZERO;
            }
            let f = g.f.lane(lane);
            if f == Vec3::ZERO {
                return Vec3::ZERO;
            }
            rays[lane] += 1;
            if self.bvh.occluded(self.scene, g.shadow_origin.lane(lane), distant_direction.lane(lane), f32::INFINITY) {
                return Vec3::ZERO;
            }
            let weight = power_heuristic(pdf, g.bsdf_pdf.lane(lane));
            f * cosine * radiance * (weight / pdf)
        })
    }

    /// The lockstep part of the light samples of lanes that chose a triangle.
    #[inline(always)]
    fn triangle_light_geometry<F: Floats<N>, const N: usize>(
        &self,
        surfaces: &SurfaceLanes<F, N>,
        chosen: &[Option<(Emitter, f32)>; N],
        u: [F; 2],
    ) -> TriangleLightGeometry<F, N> {
        let emitter = |lane: usize| match &chosen[lane] {
            Some((Emitter::Triangle(emitter), probability)) => Some((*emitter, *probability)),
            _ => None,
        };
        let triangle = |lane: usize| emitter(lane).map(|(emitter, _)| &self.scene.triangles[emitter.triangle as usize]);
        let vertex = |corner: usize| Vec3s::gather(|lane| triangle(lane).map_or(Vec3::ZERO, |t| t.positions[corner]));
        TriangleLightGeometry::new(TriangleLightInputs {
            point: surfaces.point,
            geometric_normal: surfaces.geometric_normal,
            lobes: &surfaces.lobes,
            corners: [vertex(0), vertex(1), vertex(2)],
            emitter_normal: Vec3s::gather(|lane| emitter(lane).map_or(Vec3::Z, |(emitter, _)| emitter.normal)),
            area: F::gather(|lane| emitter(lane).map_or(1.0, |(emitter, _)| emitter.area)),
            probability: F::gather(|lane| emitter(lane).map_or(1.0, |(_, probability)| probability)),
            u,
        })
    }

    /// What [`Integrator::direct_light`](super::Integrator) returns for
    /// `lane`, which chose `emitter`, from its lockstep part `g`.
    fn finish_triangle_light<F: Floats<N>, const N: usize>(
        &self,
        g: &TriangleLightGeometry<F, N>,
        lane: usize,
        emitter: &EmissiveTriangle,
        rays: &mut [u32; N],
    ) -> Vec3 {
        let scene = self.scene;
        let triangle = &scene.triangles[emitter.triangle as usize];
        let material = &scene.materials[triangle.material as usize];
        if g.distance.lane(lane) == 0.0 || !material.emits_towards(g.front_cosine.lane(lane)) {
            return Vec3::ZERO;
        }
        let barycentric = Vec2::new(g.b1.lane(lane), g.b2.lane(lane));
        let uvs = triangle.uvs.map(|set| interpolate(set, barycentric));
        let radiance = material::emission(material, &scene.textures, uvs);
        if g.geometric_cosine.lane(lane) <= 0.0 || g.cosine.lane(lane) <= 0.0 || luminance(radiance) <= 0.0 {
            return Vec3::ZERO;
        }
        if g.f.lane(lane) == Vec3::ZERO {
            return Vec3::ZERO;
        }
        rays[lane] += 1;
        let (origin, direction) = (g.shadow_origin.lane(lane), g.shadow_direction.lane(lane));
        if self.bvh.occluded(scene, origin, direction, g.shadow_length.lane(lane)) {
            return Vec3::ZERO;
        }
        g.f_cosine.lane(lane) * radiance * g.weight_over_pdf.lane(lane)
    }
}

/// The lockstep part of light samples towards the sun or sky: the cosines
/// with the surface's normals, the BSDF's value and density, and the shadow
/// ray's origin.
struct DistantLightGeometry<F: Floats<N>, const N: usize> {
    cosine: F,
    geometric_cosine: F,
    f: Vec3s<F, N>,
    bsdf_pdf: F,
    shadow_origin: Vec3s<F, N>,
}

impl<F: Floats<N>, const N: usize> DistantLightGeometry<F, N> {
    #[inline(always)]
    fn new(surfaces: &SurfaceLanes<F, N>, direction: Vec3s<F, N>) -> Self {
        let (f, bsdf_pdf) = surfaces.lobes.eval(direction);
        Self {
            cosine: direction.dot(surfaces.lobes.normal()),
            geometric_cosine: direction.dot(surfaces.geometric_normal),
            f,
            bsdf_pdf,
            shadow_origin: offset_lanes(surfaces.point, surfaces.geometric_normal),
        }
    }
}

/// N rays' closest hits, part by part. Each lane's hit is taken apart as
/// its query returns it: copying whole `Option<Hit>`s into an array read
/// each back 16 bytes at once across the query's smaller stores, which
/// store forwarding cannot serve (5% of the lanes' time on the Cornell box).
struct HitLanes<const N: usize> {
    /// Bit i set where lane i's ray hit a surface.
    mask: u32,
    triangle: [u32; N],
    /// Zero in the lanes that hit nothing, as are the barycentrics.
    distance: [f32; N],
    barycentric: [[f32; N]; 2],
}

impl<const N: usize> HitLanes<N> {
    /// Each lane's `closest_hit`.
    #[inline(always)]
    fn trace(mut closest_hit: impl FnMut(usize) -> Option<Hit>) -> Self {
        let mut hits = Self { mask: 0, triangle: [0; N], distance: [0.0; N], barycentric: [[0.0; N]; 2] };
        for lane in 0..N {
            if let Some(hit) = closest_hit(lane) {
                hits.mask |= 1 << lane;
                hits.triangle[lane] = hit.triangle;
                hits.distance[lane] = hit.distance;
                hits.barycentric[0][lane] = hit.barycentric.x;
                hits.barycentric[1][lane] = hit.barycentric.y;
            }
        }
        hits
    }

    #[inline(always)]
    fn get(&self, lane: usize) -> Option<Hit> {
        (self.mask & 1 << lane != 0).then(|| Hit {
            triangle: self.triangle[lane],
            distance: self.distance[lane],
            barycentric: Vec2::new(self.barycentric[0][lane], self.barycentric[1][lane]),
        })
    }
}

/// The faces rays hit, lane by lane.
struct FaceLanes<F: Floats<N>, const N: usize> {
    /// Unit geometric normal of the front (counter-clockwise) side.
    front: Vec3s<F, N>,
    /// Cosine between the ray and `front`, positive when the front was hit.
    front_cosine: F,
}

impl<F: Floats<N>, const N: usize> FaceLanes<F, N> {
    /// The light `lane`'s face emits towards its ray ([`Integrator::emitted`]);
    /// `None` where the lane hit nothing or its face does not emit that way.
    fn emitted(&self, integrator: &Integrator, lane: usize, hits: &HitLanes<N>) -> Option<Vec3> {
        let hit = hits.get(lane)?;
        let triangle = &integrator.scene.triangles[hit.triangle as usize];
        let material = &integrator.scene.materials[triangle.material as usize];
        if !material.emits_towards(self.front_cosine.lane(lane)) {
            return None;
        }
        let uvs = triangle.uvs.map(|set| interpolate(set, hit.barycentric));
        Some(material::emission(material, &integrator.scene.textures, uvs))
    }
}

/// Surface records, lane by lane.
struct SurfaceLanes<F: Floats<N>, const N: usize> {
    point: Vec3s<F, N>,
    /// Unit geometric normal on the side the ray came from.
    geometric_normal: Vec3s<F, N>,
    /// Unit shading normal, in the same hemisphere.
    shading_normal: Vec3s<F, N>,
    /// The BSDFs towards the rays that found the points.
    lobes: LobesLanes<F, N>,
}

/// What the lockstep part of a triangle light sample reads, lane by lane.
struct TriangleLightInputs<'a, F: Floats<N>, const N: usize> {
    point: Vec3s<F, N>,
    geometric_normal: Vec3s<F, N>,
    lobes: &'a LobesLanes<F, N>,
    corners: [Vec3s<F, N>; 3],
    /// The emitting side's unit normal.
    emitter_normal: Vec3s<F, N>,
    area: F,
    /// The probability of choosing the triangle.
    probability: F,
    u: [F; 2],
}

/// [`crate::light::Lights::sample`]'s triangle branch and
/// [`Integrator::direct_light`]'s arithmetic, lane by lane.
struct TriangleLightGeometry<F: Floats<N>, const N: usize> {
    b1: F,
    b2: F,
    distance: F,
    front_cosine: F,
    /// Cosine of the light's direction with the BSDF's normal, and with the
    /// geometric normal.
    cosine: F,
    geometric_cosine: F,
    f: Vec3s<F, N>,
    f_cosine: Vec3s<F, N>,
    /// The power heuristic's weight over the light sample's density.
    weight_over_pdf: F,
    shadow_origin: Vec3s<F, N>,
    shadow_direction: Vec3s<F, N>,
    shadow_length: F,
}

impl<F: Floats<N>, const N: usize> TriangleLightGeometry<F, N> {
    #[inline(always)]
    fn new(inputs: TriangleLightInputs<F, N>) -> Self {
        let TriangleLightInputs {
            point,
            geometric_normal,
            lobes,
            corners: [p0, p1, p2],
            emitter_normal,
            area,
            probability,
            u,
        } = inputs;
        let one = F::ONE;
        let root = u[0].sqrt();
        let (b1, b2) = (one - root, u[1] * root);
        let target = p0 * (one - b1 - b2) + p1 * b1 + p2 * b2;
        let to_target = target - point;
        let distance = to_target.length();
        let direction = to_target / distance;
        let front_cosine = -direction.dot(emitter_normal);
        let cos_light = front_cosine.abs();
        let pdf = probability * distance * distance / (area * cos_light);
        let facing_emitter_normal = emitter_normal * F::ONE.copysign(front_cosine);
        let cosine = direction.dot(lobes.normal());
        let (f, bsdf_pdf) = lobes.eval(direction);
        let shadow_origin = offset_lanes(point, geometric_normal);
        let shadow_target = offset_lanes(point + direction * distance, facing_emitter_normal);
        let shadow = shadow_target - shadow_origin;
        let shadow_length = shadow.length();
        Self {
            b1,
            b2,
            distance,
            front_cosine,
            cosine,
            geometric_cosine: direction.dot(geometric_normal),
            f,
            f_cosine: f * cosine,
            weight_over_pdf: power_heuristic_lanes(pdf, bsdf_pdf) / pdf,
            shadow_origin,
            shadow_direction: shadow / shadow_length,
            shadow_length: shadow_length * (1.0 - super::SHADOW_SHORTENING),
        }
    }
}

/// Lambertian BSDF samples, lane by lane: [`crate::sampling::sample_cosine_hemisphere`]
/// about each lane's normal, with its cosine.
struct CosineSamples<F: Floats<N>, const N: usize> {
    direction: Vec3s<F, N>,
    cosine: F,
}

#[inline(always)]
fn cosine_hemisphere_samples<F: Floats<N>, const N: usize>(
    normal: Vec3s<F, N>,
    [u0, u1]: [F; 2],
) -> CosineSamples<F, N> {
    let angle = sin_cos_lanes(F::splat(TAU) * u1);
    let direction = cosine_hemisphere_direction(normal, basis_lanes(normal), u0, angle);
    CosineSamples { direction, cosine: direction.dot(normal) }
}

/// [`crate::sampling::sample_cone`] about `axis` for each lane's `u`.
#[inline(always)]
fn cone_samples<F: Floats<N>, const N: usize>(axis: Vec3, one_minus_cos_max: f32, u: [F; 2]) -> Vec3s<F, N> {
    let one_minus_cos = u[0] * one_minus_cos_max;
    let cos_theta = F::ONE - one_minus_cos;
    let sin_theta = (one_minus_cos * (F::splat(2.0) - one_minus_cos)).max(F::ZERO).sqrt();
    let (sin, cos) = sin_cos_lanes(F::splat(TAU) * u[1]);
    let (t, b) = crate::sampling::basis(axis);
    (Vec3s::splat(t) * (sin_theta * cos) + Vec3s::splat(b) * (sin_theta * sin) + Vec3s::splat(axis) * cos_theta)
        .normalize()
}

/// [`crate::sampling::power_heuristic`], lane by lane.
#[inline(always)]
fn power_heuristic_lanes<F: Floats<N>, const N: usize>(pdf: F, other_pdf: F) -> F {
    let (a, b) = (pdf * pdf, other_pdf * other_pdf);
    let sum = a + b;
    sum.cmp_gt(F::ZERO).blend(a / sum, F::ZERO)
}

/// [`super::offset`], lane by lane.
#[inline(always)]
fn offset_lanes<F: Floats<N>, const N: usize>(point: Vec3s<F, N>, normal: Vec3s<F, N>) -> Vec3s<F, N> {
    let largest = point.x.abs().max(point.y.abs().max(point.z.abs()));
    point + normal * (F::splat(super::RAY_OFFSET) * (F::ONE + largest))
}

/// The lockstep stages each [`Floats`] runs as functions of their own, as
/// a compiler left them when it chose (the face records, the surface
/// records, the BSDF sample): [`Integrator::trace_lanes`] inlines the rest,
/// and one function holding every stage spilled registers enough to run
/// slower than the stages apart. Each is built for its instruction set.
trait Stages<const N: usize>: Floats<N> {
    fn faces(integrator: &Integrator, directions: Vec3s<Self, N>, hits: &HitLanes<N>) -> FaceLanes<Self, N>;
    fn surfaces(
        integrator: &Integrator,
        origins: Vec3s<Self, N>,
        directions: Vec3s<Self, N>,
        hits: &HitLanes<N>,
        faces: &FaceLanes<Self, N>,
    ) -> SurfaceLanes<Self, N>;
    fn bsdf_sample(lobes: &LobesLanes<Self, N>, u: [Self; 2]) -> BsdfSampleLanes<Self, N>;
}

/// [`Stages`] of `$type`, each a function built with `$features`, which
/// `$type`'s values exist only where the processor has.
macro_rules! stages {
    ($type:ty, $n:literal, $features:literal) => {
        impl Stages<$n> for $type {
            #[inline(always)]
            fn faces(integrator: &Integrator, directions: Vec3s<Self, $n>, hits: &HitLanes<$n>) -> FaceLanes<Self, $n> {
                #[target_feature(enable = $features)]
                #[inline(never)]
                fn built(
                    integrator: &Integrator,
                    directions: Vec3s<$type, $n>,
                    hits: &HitLanes<$n>,
                ) -> FaceLanes<$type, $n> {
                    integrator.faces(directions, hits)
                }
                // SAFETY: a value of this type exists only where the processor has these features.
                unsafe { built(integrator, directions, hits) }
            }

            #[inline(always)]
            fn surfaces(
                integrator: &Integrator,
                origins: Vec3s<Self, $n>,
                directions: Vec3s<Self, $n>,
                hits: &HitLanes<$n>,
                faces: &FaceLanes<Self, $n>,
            ) -> SurfaceLanes<Self, $n> {
                #[target_feature(enable = $features)]
                #[inline(never)]
                fn built(
                    integrator: &Integrator,
                    origins: Vec3s<$type, $n>,
                    directions: Vec3s<$type, $n>,
                    hits: &HitLanes<$n>,
                    faces: &FaceLanes<$type, $n>,
                ) -> SurfaceLanes<$type, $n> {
                    integrator.surfaces(origins, directions, hits, faces)
                }
                // SAFETY: a value of this type exists only where the processor has these features.
                unsafe { built(integrator, origins, directions, hits, faces) }
            }

            #[inline(always)]
            fn bsdf_sample(lobes: &LobesLanes<Self, $n>, u: [Self; 2]) -> BsdfSampleLanes<Self, $n> {
                #[target_feature(enable = $features)]
                #[inline(never)]
                fn built(lobes: &LobesLanes<$type, $n>, u: [$type; 2]) -> BsdfSampleLanes<$type, $n> {
                    lobes.sample(u)
                }
                // SAFETY: a value of this type exists only where the processor has these features.
                unsafe { built(lobes, u) }
            }
        }
    };
}

/// The baseline's stages, built as the rest of the binary is.
impl Stages<8> for Wide8 {
    #[inline(never)]
    fn faces(integrator: &Integrator, directions: Vec3s<Self, 8>, hits: &HitLanes<8>) -> FaceLanes<Self, 8> {
        integrator.faces(directions, hits)
    }

    #[inline(never)]
    fn surfaces(
        integrator: &Integrator,
        origins: Vec3s<Self, 8>,
        directions: Vec3s<Self, 8>,
        hits: &HitLanes<8>,
        faces: &FaceLanes<Self, 8>,
    ) -> SurfaceLanes<Self, 8> {
        integrator.surfaces(origins, directions, hits, faces)
    }

    #[inline(never)]
    fn bsdf_sample(lobes: &LobesLanes<Self, 8>, u: [Self; 2]) -> BsdfSampleLanes<Self, 8> {
        lobes.sample(u)
    }
}

#[cfg(target_arch = "x86_64")]
stages!(crate::lanes::avx2::Avx2x8, 8, "avx2,fma,bmi1,bmi2,lzcnt,popcnt");
#[cfg(target_arch = "x86_64")]
stages!(crate::lanes::Pair<crate::lanes::avx2::Avx2x8>, 16, "avx2,fma,bmi1,bmi2,lzcnt,popcnt");
#[cfg(target_arch = "x86_64")]
stages!(crate::lanes::avx512::Avx512x16, 16, "avx2,fma,bmi1,bmi2,lzcnt,popcnt,avx512f,avx512bw,avx512dq,avx512vl");

/// [`Integrator::trace_lanes`] built for each instruction set beyond the
/// baseline, on that instruction set's [`Floats`]; callers check that the
/// processor has it.
#[cfg(target_arch = "x86_64")]
mod instruction_sets {
    use glam::Vec3;

    use super::{Integrator, PathSample, Sampler};
    use crate::lanes::Pair;
    use crate::lanes::avx2::Avx2x8;
    use crate::lanes::avx512::Avx512x16;

    #[target_feature(enable = "avx2,fma,bmi1,bmi2,lzcnt,popcnt")]
    pub(super) fn avx2_8(
        integrator: &Integrator,
        origin: Vec3,
        directions: &[Vec3],
        samplers: &mut [Sampler],
    ) -> Vec<PathSample> {
        integrator.trace_lanes::<Avx2x8, 8>(origin, directions, samplers)
    }

    #[target_feature(enable = "avx2,fma,bmi1,bmi2,lzcnt,popcnt")]
    pub(super) fn avx2_16(
        integrator: &Integrator,
        origin: Vec3,
        directions: &[Vec3],
        samplers: &mut [Sampler],
    ) -> Vec<PathSample> {
        integrator.trace_lanes::<Pair<Avx2x8>, 16>(origin, directions, samplers)
    }

    #[target_feature(enable = "avx2,fma,bmi1,bmi2,lzcnt,popcnt,avx512f,avx512bw,avx512dq,avx512vl")]
    pub(super) fn avx512_16(
        integrator: &Integrator,
        origin: Vec3,
        directions: &[Vec3],
        samplers: &mut [Sampler],
    ) -> Vec<PathSample> {
        integrator.trace_lanes::<Avx512x16, 16>(origin, directions, samplers)
    }
}
