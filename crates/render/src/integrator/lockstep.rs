//! Eight paths at a time, as the renderer traces them: each stage of a
//! path (the light sample and its shadow ray's ends, the BSDF's value and
//! density there, the BSDF sample, MIS) computed for eight samples at once
//! on SIMD lanes, in structure-of-arrays form, and the surface records too
//! where all eight are Lambertian with no normal map, and sine and cosine
//! ([`crate::sincos`]); traversal, the sampler's hashes, texture and
//! albedo-table lookups, the records of other surfaces, a punctual light's
//! direction and shadow ray, and the light that escaped rays see lane by
//! lane. Every 8-wide function does the operations of its one-path
//! counterpart in [`Integrator::sample`] in the same order, with no fused
//! multiply-adds but sine and cosine's own, so each lane gets the bits
//! that function gives its sample (a test compares them).

use std::f32::consts::{FRAC_1_PI, TAU};

use frames::Materials;
use glam::{Vec2, Vec3};
use wide::{CmpGt, CmpLt, f32x8};

use super::{Face, Integrator, PathSample, RayEnd, Receiver, Surface};
use crate::bsdf::lanes::LobesLanes;
use crate::bvh::{Hit, interpolate};
use crate::lanes::{
    LANES, Lane, Vec3x8, basis_lanes, cosine_hemisphere_direction, each_lane, gather, lanes_where, negate,
};
use crate::light::{EmissiveTriangle, Emitter, LightSample};
use crate::material;
use crate::sampler::Sampler;
use crate::sampling::{luminance, power_heuristic};
use crate::sincos::sin_cos_lanes;

impl Integrator<'_> {
    /// [`Self::sample`] for up to [`LANES`] rays from `origin`, each with its
    /// own sampler: the same samples, bit for bit.
    pub fn sample_lanes(&self, origin: Vec3, directions: &[Vec3], samplers: &mut [Sampler]) -> Vec<PathSample> {
        assert!(directions.len() <= LANES && directions.len() == samplers.len());
        let mut rays = [1u32; LANES];
        let ray_directions = Vec3x8::gather(|lane| directions.get(lane).copied().unwrap_or(Vec3::Z));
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
        let origins = Vec3x8::splat(origin);
        let faces = self.faces(ray_directions, &hits);
        let mut surfaces = self.surfaces(origins, ray_directions, &hits, &faces);
        let emitted = Vec3x8::gather(|lane| faces.emitted(self, lane, &hits).unwrap_or(Vec3::ZERO));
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
        let mut throughput = Vec3x8::splat(Vec3::ONE);

        for bounce in 0..=self.max_bounces {
            if live == 0 {
                break;
            }
            let draws: [[f32; 3]; LANES] = each_lane(|lane| {
                if live & 1 << lane == 0 {
                    return [0.0; 3];
                }
                let sampler = &mut samplers[lane];
                [sampler.next_1d(), sampler.next_1d(), sampler.next_1d()]
            });
            let direct = self.direct_light_lanes(&surfaces, draws, live, &mut rays);
            radiance = radiance + throughput * direct;

            let bsdf_draws: [[f32; 2]; LANES] =
                each_lane(|lane| if live & 1 << lane == 0 { [0.0; 2] } else { samplers[lane].next_2d() });
            let bsdf = surfaces.lobes.sample([0, 1].map(|axis| f32x8::from(bsdf_draws.map(|u| u[axis]))));
            live &= bsdf.drawn;
            live &= bsdf.direction.dot(surfaces.geometric_normal).cmp_gt(f32x8::ZERO).move_mask() as u32;
            let bsdf_pdf = bsdf.pdf;
            throughput = throughput.select(live, throughput * bsdf.weight);
            live &= !throughput.all_zero();
            let origins = offset_lanes(surfaces.point, surfaces.geometric_normal);
            // The sun and sky a BSDF sample that leaves the scene sees, MIS-weighted.
            let escape = |lane: usize, radiance: &mut Vec3x8| {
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
            let faces = self.faces(bsdf.direction, &hits);
            for lane in (0..LANES).filter(|&lane| live & 1 << lane != 0) {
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
            surfaces = self.surfaces(origins, bsdf.direction, &hits, &faces);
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
    fn faces(&self, directions: Vec3x8, hits: &HitLanes) -> FaceLanes {
        let corner = |index: usize| {
            Vec3x8::gather(|lane| {
                hits.get(lane).map_or(Vec3::ZERO, |hit| self.scene.triangles[hit.triangle as usize].positions[index])
            })
        };
        let (p0, p1, p2) = (corner(0), corner(1), corner(2));
        let front = (p1 - p0).cross(p2 - p0).normalize();
        FaceLanes { front_cosine: negate(directions.dot(front)), front }
    }

    /// The surface records of the faces that rays from `origins` along
    /// `directions` hit: 8-wide where every lane's surface is Lambertian
    /// with no normal map, [`Integrator::surface`] lane by lane elsewhere.
    fn surfaces(&self, origins: Vec3x8, directions: Vec3x8, hits: &HitLanes, faces: &FaceLanes) -> SurfaceLanes {
        let material = |hit: Hit| &self.scene.materials[self.scene.triangles[hit.triangle as usize].material as usize];
        let lambertian = self.materials == Materials::Diffuse
            || (0..LANES)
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
    fn lambertian_surfaces(
        &self,
        origins: Vec3x8,
        directions: Vec3x8,
        hits: &HitLanes,
        faces: &FaceLanes,
    ) -> SurfaceLanes {
        let triangle = |lane: usize| hits.get(lane).map(|hit| &self.scene.triangles[hit.triangle as usize]);
        let [b1, b2] = hits.barycentric.map(f32x8::from);
        let distance = f32x8::from(hits.distance);
        let normal = |index: usize| Vec3x8::gather(|lane| triangle(lane).map_or(Vec3::Z, |t| t.normals[index]));
        let front = faces.front;
        let geometric_normal =
            front.select(faces.front_cosine.cmp_gt(f32x8::ZERO).move_mask() as u32 ^ 0xff, front.negate());
        let interpolated = normal(0) * (f32x8::ONE - b1 - b2) + normal(1) * b1 + normal(2) * b2;
        let shading_normal = interpolated.normalize_or(front);
        let below = shading_normal.dot(geometric_normal).cmp_lt(f32x8::ZERO).move_mask() as u32;
        let shading_normal = shading_normal.select(below, shading_normal.negate());
        let materials: [Option<_>; LANES] = each_lane(|lane| {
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
        let base_color = Vec3x8::gather(|lane| {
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
    fn surfaces_lane_by_lane(&self, origins: Vec3x8, directions: Vec3x8, hits: &HitLanes) -> SurfaceLanes {
        let faces: [Option<Face>; LANES] = each_lane(|lane| Some(self.face(directions.lane(lane), hits.get(lane)?)));
        // Every lane's texel loads start before the first lookup waits for its own.
        for face in faces.iter().flatten() {
            self.prefetch_texels(face);
        }
        let surfaces: [Option<Surface>; LANES] = each_lane(|lane| {
            Some(self.surface(origins.lane(lane), directions.lane(lane), hits.get(lane)?, faces[lane]?))
        });
        let field = |value: fn(&Surface) -> Vec3| Vec3x8::gather(|lane| surfaces[lane].as_ref().map_or(Vec3::Z, value));
        SurfaceLanes {
            point: field(|surface| surface.point),
            geometric_normal: field(|surface| surface.geometric_normal),
            shading_normal: field(|surface| surface.shading_normal),
            lobes: LobesLanes::towards(each_lane(|lane| surfaces[lane].as_ref().map(|s| &s.bsdf)), directions.negate()),
        }
    }

    /// One light sample at each live lane's surface from its three uniform
    /// numbers: [`Integrator::direct_light`](super::Integrator). `rays`
    /// counts each lane's shadow ray.
    fn direct_light_lanes(
        &self,
        surfaces: &SurfaceLanes,
        draws: [[f32; 3]; LANES],
        live: u32,
        rays: &mut [u32; LANES],
    ) -> Vec3x8 {
        let chosen: [Option<(Emitter, f32)>; LANES] =
            each_lane(|lane| (live & 1 << lane != 0).then(|| self.lights.choose(draws[lane][0])).flatten());
        let u = [1, 2].map(|axis| f32x8::from(draws.map(|draw| draw[axis])));
        let lanes_choosing =
            |kind: fn(&Emitter) -> bool| lanes_where(|lane| chosen[lane].as_ref().is_some_and(|(e, _)| kind(e)));
        let triangle_lanes = lanes_choosing(|e| matches!(e, Emitter::Triangle(_)));
        let sun_lanes = lanes_choosing(|e| matches!(e, Emitter::Sun(_)));
        let sky_lanes = lanes_choosing(|e| matches!(e, Emitter::Sky(_)));
        let triangles = (triangle_lanes != 0).then(|| self.triangle_light_geometry(surfaces, &chosen, u));
        let suns = chosen.iter().find_map(|lane| match lane {
            Some((Emitter::Sun(sun), _)) => Some(cone_samples(sun.direction, sun.one_minus_cos_half_angle, u)),
            _ => None,
        });
        let skies = (sky_lanes != 0).then(|| cosine_hemisphere_samples(surfaces.lobes.normal(), u));
        // The sun's and the sky's samples in their lanes: a direction to no
        // point, with its density (the choice's probability included).
        let mut distant_direction = Vec3x8::splat(Vec3::Z);
        if let Some(sun) = &suns {
            distant_direction = distant_direction.select(sun_lanes, *sun);
        }
        if let Some(sky) = &skies {
            distant_direction = distant_direction.select(sky_lanes, sky.direction);
        }
        let distant = ((sun_lanes | sky_lanes) != 0).then(|| DistantLightGeometry::new(surfaces, distant_direction));
        // A punctual light's sample is a direction and a distance worked out
        // lane by lane; the BSDF towards it is 8-wide.
        let punctual: [Option<LightSample>; LANES] = each_lane(|lane| match &chosen[lane] {
            Some((Emitter::Punctual(light), probability)) => {
                self.lights.sample_punctual(light, surfaces.point.lane(lane), *probability)
            }
            _ => None,
        });
        let punctual_bsdf = punctual.iter().any(Option::is_some).then(|| {
            surfaces.lobes.eval(Vec3x8::gather(|lane| punctual[lane].map_or(Vec3::Z, |light| light.direction)))
        });
        Vec3x8::gather(|lane| {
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

    /// The 8-wide part of the light samples of lanes that chose a triangle.
    fn triangle_light_geometry(
        &self,
        surfaces: &SurfaceLanes,
        chosen: &[Option<(Emitter, f32)>; LANES],
        u: [f32x8; 2],
    ) -> TriangleLightGeometry {
        let emitter = |lane: usize| match &chosen[lane] {
            Some((Emitter::Triangle(emitter), probability)) => Some((*emitter, *probability)),
            _ => None,
        };
        let triangle = |lane: usize| emitter(lane).map(|(emitter, _)| &self.scene.triangles[emitter.triangle as usize]);
        let vertex = |corner: usize| Vec3x8::gather(|lane| triangle(lane).map_or(Vec3::ZERO, |t| t.positions[corner]));
        TriangleLightGeometry::new(TriangleLightInputs {
            point: surfaces.point,
            geometric_normal: surfaces.geometric_normal,
            lobes: &surfaces.lobes,
            corners: [vertex(0), vertex(1), vertex(2)],
            emitter_normal: Vec3x8::gather(|lane| emitter(lane).map_or(Vec3::Z, |(emitter, _)| emitter.normal)),
            area: gather(|lane| emitter(lane).map_or(1.0, |(emitter, _)| emitter.area)),
            probability: gather(|lane| emitter(lane).map_or(1.0, |(_, probability)| probability)),
            u,
        })
    }

    /// What [`Integrator::direct_light`](super::Integrator) returns for
    /// `lane`, which chose `emitter`, from its 8-wide part `g`.
    fn finish_triangle_light(
        &self,
        g: &TriangleLightGeometry,
        lane: usize,
        emitter: &EmissiveTriangle,
        rays: &mut [u32; LANES],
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

/// The 8-wide part of light samples towards the sun or sky: the cosines
/// with the surface's normals, the BSDF's value and density, and the shadow
/// ray's origin.
struct DistantLightGeometry {
    cosine: f32x8,
    geometric_cosine: f32x8,
    f: Vec3x8,
    bsdf_pdf: f32x8,
    shadow_origin: Vec3x8,
}

impl DistantLightGeometry {
    #[inline(always)]
    fn new(surfaces: &SurfaceLanes, direction: Vec3x8) -> Self {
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

/// Eight rays' closest hits, part by part. Each lane's hit is taken apart as
/// its query returns it: copying whole `Option<Hit>`s into an array read
/// each back 16 bytes at once across the query's smaller stores, which
/// store forwarding cannot serve (5% of the lanes' time on the Cornell box).
struct HitLanes {
    /// Bit i set where lane i's ray hit a surface.
    mask: u32,
    triangle: [u32; LANES],
    /// Zero in the lanes that hit nothing, as are the barycentrics.
    distance: [f32; LANES],
    barycentric: [[f32; LANES]; 2],
}

impl HitLanes {
    /// Each lane's `closest_hit`.
    #[inline(always)]
    fn trace(mut closest_hit: impl FnMut(usize) -> Option<Hit>) -> Self {
        let mut hits = Self { mask: 0, triangle: [0; LANES], distance: [0.0; LANES], barycentric: [[0.0; LANES]; 2] };
        for lane in 0..LANES {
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

/// The faces rays hit, 8-wide.
struct FaceLanes {
    /// Unit geometric normal of the front (counter-clockwise) side.
    front: Vec3x8,
    /// Cosine between the ray and `front`, positive when the front was hit.
    front_cosine: f32x8,
}

impl FaceLanes {
    /// The light `lane`'s face emits towards its ray ([`Integrator::emitted`]);
    /// `None` where the lane hit nothing or its face does not emit that way.
    fn emitted(&self, integrator: &Integrator, lane: usize, hits: &HitLanes) -> Option<Vec3> {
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

/// Surface records, 8-wide.
struct SurfaceLanes {
    point: Vec3x8,
    /// Unit geometric normal on the side the ray came from.
    geometric_normal: Vec3x8,
    /// Unit shading normal, in the same hemisphere.
    shading_normal: Vec3x8,
    /// The BSDFs towards the rays that found the points.
    lobes: LobesLanes,
}

/// What the 8-wide part of a triangle light sample reads, lane by lane.
struct TriangleLightInputs<'a> {
    point: Vec3x8,
    geometric_normal: Vec3x8,
    lobes: &'a LobesLanes,
    corners: [Vec3x8; 3],
    /// The emitting side's unit normal.
    emitter_normal: Vec3x8,
    area: f32x8,
    /// The probability of choosing the triangle.
    probability: f32x8,
    u: [f32x8; 2],
}

/// [`crate::light::Lights::sample`]'s triangle branch and
/// [`Integrator::direct_light`]'s arithmetic, 8-wide.
struct TriangleLightGeometry {
    b1: f32x8,
    b2: f32x8,
    distance: f32x8,
    front_cosine: f32x8,
    /// Cosine of the light's direction with the BSDF's normal, and with the
    /// geometric normal.
    cosine: f32x8,
    geometric_cosine: f32x8,
    f: Vec3x8,
    f_cosine: Vec3x8,
    /// The power heuristic's weight over the light sample's density.
    weight_over_pdf: f32x8,
    shadow_origin: Vec3x8,
    shadow_direction: Vec3x8,
    shadow_length: f32x8,
}

impl TriangleLightGeometry {
    #[inline(always)]
    fn new(inputs: TriangleLightInputs) -> Self {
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
        let one = f32x8::ONE;
        let root = u[0].sqrt();
        let (b1, b2) = (one - root, u[1] * root);
        let target = p0 * (one - b1 - b2) + p1 * b1 + p2 * b2;
        let to_target = target - point;
        let distance = to_target.length();
        let direction = to_target / distance;
        let front_cosine = negate(direction.dot(emitter_normal));
        let cos_light = front_cosine.abs();
        let pdf = probability * distance * distance / (area * cos_light);
        let facing_emitter_normal = emitter_normal * f32x8::ONE.copysign(front_cosine);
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

/// Lambertian BSDF samples, 8-wide: [`crate::sampling::sample_cosine_hemisphere`]
/// about each lane's normal, with its cosine.
struct CosineSamples {
    direction: Vec3x8,
    cosine: f32x8,
}

#[inline(always)]
fn cosine_hemisphere_samples(normal: Vec3x8, [u0, u1]: [f32x8; 2]) -> CosineSamples {
    let angle = sin_cos_lanes(f32x8::splat(TAU) * u1);
    let direction = cosine_hemisphere_direction(normal, basis_lanes(normal), u0, angle);
    CosineSamples { direction, cosine: direction.dot(normal) }
}

/// [`crate::sampling::sample_cone`] about `axis` for each lane's `u`.
#[inline(always)]
fn cone_samples(axis: Vec3, one_minus_cos_max: f32, u: [f32x8; 2]) -> Vec3x8 {
    let one_minus_cos = u[0] * one_minus_cos_max;
    let cos_theta = f32x8::ONE - one_minus_cos;
    let sin_theta = (one_minus_cos * (f32x8::splat(2.0) - one_minus_cos)).max(f32x8::ZERO).sqrt();
    let (sin, cos) = sin_cos_lanes(f32x8::splat(TAU) * u[1]);
    let (t, b) = crate::sampling::basis(axis);
    (Vec3x8::splat(t) * (sin_theta * cos) + Vec3x8::splat(b) * (sin_theta * sin) + Vec3x8::splat(axis) * cos_theta)
        .normalize()
}

/// [`crate::sampling::power_heuristic`], 8-wide.
#[inline(always)]
fn power_heuristic_lanes(pdf: f32x8, other_pdf: f32x8) -> f32x8 {
    let (a, b) = (pdf * pdf, other_pdf * other_pdf);
    let sum = a + b;
    sum.cmp_gt(f32x8::ZERO).blend(a / sum, f32x8::ZERO)
}

/// [`super::offset`], 8-wide.
#[inline(always)]
fn offset_lanes(point: Vec3x8, normal: Vec3x8) -> Vec3x8 {
    let largest = point.x.abs().max(point.y.abs().max(point.z.abs()));
    point + normal * (f32x8::splat(super::RAY_OFFSET) * (f32x8::ONE + largest))
}
