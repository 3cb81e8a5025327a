//! Materials at a surface point: texture lookups for the BSDF's parameters,
//! emission, normal maps and cut-out opacity.

use frames::Materials;
use glam::{Vec2, Vec3, Vec4};
use scene::{Material, NormalMap, Texture, TextureChannel, TextureRef, Wrap};

use crate::bsdf::{MIN_ALPHA, Reflectance};
use crate::memory::prefetch_lines;

/// Texel index for coordinate `i` on an axis of `n` texels.
fn wrap(i: i64, n: i64, mode: Wrap) -> u32 {
    // Most lookups land inside the image, where every mode is the identity
    // and the 64-bit remainder below is the lookup's dearest instruction.
    if (0..n).contains(&i) {
        return i as u32;
    }
    (match mode {
        Wrap::Repeat => i.rem_euclid(n),
        Wrap::ClampToEdge => i.clamp(0, n - 1),
        Wrap::MirroredRepeat => {
            let period = i.rem_euclid(2 * n);
            if period < n { period } else { 2 * n - 1 - period }
        }
    }) as u32
}

/// Lookup at `uv` (image convention: v = 0 is row 0), bilinear or nearest,
/// of colour decoded to linear or of data as stored.
pub fn sample(texture: &Texture, uv: Vec2, modes: [Wrap; 2], nearest: bool, channel: TextureChannel) -> Vec4 {
    match channel {
        TextureChannel::Linear => filtered(texture, uv, modes, nearest, |x, y| texture.raw(x, y)),
        _ => filtered(texture, uv, modes, nearest, |x, y| texture.texel(x, y)),
    }
}

/// The texels a lookup reads, and how it weighs them.
enum Footprint {
    Nearest {
        column: u32,
        row: u32,
    },
    /// The left and right columns, the top and bottom rows, and the weights
    /// of the right column and the bottom row.
    Bilinear {
        columns: [u32; 2],
        rows: [u32; 2],
        weights: [f32; 2],
    },
}

/// The footprint of a lookup at `uv` (image convention: v = 0 is row 0).
fn footprint(texture: &Texture, uv: Vec2, modes: [Wrap; 2], nearest: bool) -> Footprint {
    let (w, h) = (texture.width as i64, texture.height as i64);
    // Texel centres sit at half-integer coordinates.
    let x = uv.x * w as f32 - 0.5;
    let y = uv.y * h as f32 - 0.5;
    let column = |tx: i64| wrap(tx, w, modes[0]);
    let row = |ty: i64| wrap(ty, h, modes[1]);
    if nearest {
        return Footprint::Nearest { column: column(x.round() as i64), row: row(y.round() as i64) };
    }
    let (x0, y0) = (x.floor(), y.floor());
    Footprint::Bilinear {
        columns: [column(x0 as i64), column(x0 as i64 + 1)],
        rows: [row(y0 as i64), row(y0 as i64 + 1)],
        weights: [x - x0, y - y0],
    }
}

/// Filters whatever `fetch` reads of a texel, so that opacity tests need not
/// decode colour.
fn filtered<T>(texture: &Texture, uv: Vec2, modes: [Wrap; 2], nearest: bool, fetch: impl Fn(u32, u32) -> T) -> T
where
    T: Copy + std::ops::Mul<f32, Output = T> + std::ops::Add<Output = T>,
{
    match footprint(texture, uv, modes, nearest) {
        Footprint::Nearest { column, row } => fetch(column, row),
        Footprint::Bilinear { columns: [left, right], rows: [top, bottom], weights: [fx, fy] } => {
            let lerp = |a: T, b: T, t: f32| a * (1.0 - t) + b * t;
            let upper = lerp(fetch(left, top), fetch(right, top), fx);
            let lower = lerp(fetch(left, bottom), fetch(right, bottom), fx);
            lerp(upper, lower, fy)
        }
    }
}

/// Starts loading the texels that the surface record's lookups at the point
/// will read (the base colour, and with the files' materials the
/// metallic-roughness, specular colour and normal map), so that their cache
/// misses overlap instead of each waiting for the last: in Sponza most of a
/// lookup's time is the wait for its texels.
pub fn prefetch_surface_texels(material: &Material, materials: Materials, textures: &[Texture], uvs: [Vec2; 2]) {
    let full = materials == Materials::Full;
    let references = [
        material.base_color_texture,
        material.metallic_roughness_texture.filter(|_| full),
        material.specular_color_texture.filter(|_| full),
        material.normal_texture.map(|map| map.texture).filter(|_| full),
    ];
    for reference in references.into_iter().flatten() {
        let texture = &textures[reference.index as usize];
        match footprint(texture, transformed_uv(reference, uvs), reference.wrap, reference.nearest) {
            Footprint::Nearest { column, row } => prefetch_lines(texture.stored(column, row)),
            Footprint::Bilinear { columns, rows, .. } => {
                for row in rows {
                    for column in columns {
                        prefetch_lines(texture.stored(column, row));
                    }
                }
            }
        }
    }
}

/// The texel a material's reference selects, for a point with UV sets `uvs`.
fn lookup(textures: &[Texture], reference: TextureRef, uvs: [Vec2; 2]) -> Vec4 {
    let texture = &textures[reference.index as usize];
    sample(texture, transformed_uv(reference, uvs), reference.wrap, reference.nearest, reference.channel)
}

fn transformed_uv(reference: TextureRef, uvs: [Vec2; 2]) -> Vec2 {
    let uv = uvs[reference.uv_set as usize];
    let [a, b, c, d, e, f] = reference.transform;
    Vec2::new(a * uv.x + b * uv.y + c, d * uv.x + e * uv.y + f)
}

/// The BSDF's parameters at the point, each clamped to its range so that no
/// surface reflects more light than arrives.
pub fn reflectance(material: &Material, textures: &[Texture], uvs: [Vec2; 2]) -> Reflectance {
    let base_color = base_color(material, textures, uvs);
    if material.is_lambertian() {
        return Reflectance::lambertian(base_color);
    }
    // glTF's metallic-roughness texture: roughness in green, metallic in blue.
    let factors = material.metallic_roughness_texture.map_or(Vec4::ONE, |reference| lookup(textures, reference, uvs));
    let metallic = (material.metallic * factors.z).clamp(0.0, 1.0);
    let roughness = (material.roughness * factors.y).clamp(0.0, 1.0);
    let specular_colour =
        material.specular_color_texture.map_or(Vec3::ONE, |reference| lookup(textures, reference, uvs).truncate());
    let weight = material.specular_weight.clamp(0.0, 1.0);
    Reflectance {
        base_color,
        metallic,
        alpha: (roughness * roughness).max(MIN_ALPHA),
        dielectric_f0: (material.specular_f0 * specular_colour).clamp(Vec3::ZERO, Vec3::ONE) * weight,
        dielectric_f90: weight,
    }
}

/// The base colour (diffuse reflectance, or a metal's f0) at the point, in [0, 1].
pub fn base_color(material: &Material, textures: &[Texture], uvs: [Vec2; 2]) -> Vec3 {
    let texture =
        material.base_color_texture.map_or(Vec3::ONE, |reference| lookup(textures, reference, uvs).truncate());
    (material.base_color * texture).clamp(Vec3::ZERO, Vec3::ONE)
}

/// The normal map's texel at the point, as stored (each channel in [0, 1]).
pub fn normal_texel(map: NormalMap, textures: &[Texture], uvs: [Vec2; 2]) -> Vec3 {
    lookup(textures, TextureRef { channel: TextureChannel::Linear, ..map.texture }, uvs).truncate()
}

/// Emitted radiance of the front face.
pub fn emission(material: &Material, textures: &[Texture], uvs: [Vec2; 2]) -> Vec3 {
    material
        .emission_texture
        .map_or(material.emission, |reference| material.emission * lookup(textures, reference, uvs).truncate())
}

/// Opacity at the point: the constant times the mask texture.
pub fn opacity(material: &Material, textures: &[Texture], uvs: [Vec2; 2]) -> f32 {
    let mask = material.opacity_texture.map_or(1.0, |reference| match reference.channel {
        TextureChannel::Opacity => {
            let texture = &textures[reference.index as usize];
            let uv = transformed_uv(reference, uvs);
            filtered(texture, uv, reference.wrap, reference.nearest, |x, y| texture.opacity(x, y))
        }
        TextureChannel::Rgb | TextureChannel::Linear => lookup(textures, reference, uvs).x,
    });
    material.opacity * mask
}

/// Whether a ray meets the surface at the point: where its opacity reaches
/// the cutoff, or for stochastic (glTF BLEND) materials where the opacity
/// exceeds `threshold`, a uniform number drawn for this ray and surface.
pub fn is_opaque(material: &Material, textures: &[Texture], uvs: [Vec2; 2], threshold: f32) -> bool {
    let opacity = opacity(material, textures, uvs);
    if material.stochastic_opacity { opacity > threshold } else { opacity >= material.alpha_cutoff }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::PathBuf;

    fn checker() -> Texture {
        let (black, white) = ([0, 0, 0, 0], [255, 255, 255, 255]);
        Texture {
            path: PathBuf::from("checker"),
            width: 2,
            height: 2,
            texels: vec![black, white, white, black],
            has_alpha: true,
        }
    }

    #[test]
    fn texel_centres_return_the_texel_and_midpoints_average_neighbours() {
        let texture = checker();
        let repeat = [Wrap::Repeat; 2];
        assert_eq!(sample(&texture, Vec2::new(0.25, 0.25), repeat, false, TextureChannel::Rgb), Vec4::ZERO);
        assert_eq!(sample(&texture, Vec2::new(0.75, 0.25), repeat, false, TextureChannel::Rgb), Vec4::ONE);
        assert_eq!(sample(&texture, Vec2::new(0.5, 0.25), repeat, false, TextureChannel::Rgb), Vec4::splat(0.5));
        assert_eq!(sample(&texture, Vec2::new(0.6, 0.25), repeat, true, TextureChannel::Rgb), Vec4::ONE);
        // Repeat wrapping: one period to the left is the same texel.
        assert_eq!(sample(&texture, Vec2::new(-0.25, 0.25), repeat, false, TextureChannel::Rgb), Vec4::ONE);
        // Clamping holds the edge texel; mirroring reflects it.
        let clamp = [Wrap::ClampToEdge; 2];
        assert_eq!(sample(&texture, Vec2::new(-3.0, 0.25), clamp, false, TextureChannel::Rgb), Vec4::ZERO);
        let mirror = [Wrap::MirroredRepeat; 2];
        assert_eq!(sample(&texture, Vec2::new(-0.25, 0.25), mirror, true, TextureChannel::Rgb), Vec4::ZERO);
        assert_eq!(sample(&texture, Vec2::new(1.25, 0.25), mirror, true, TextureChannel::Rgb), Vec4::ONE);
    }

    #[test]
    fn uv_transforms_and_sets_select_the_texel() {
        let textures = [checker()];
        let mut reference = TextureRef::plain(0, TextureChannel::Rgb);
        let uvs = [Vec2::new(0.25, 0.25), Vec2::new(0.75, 0.25)];
        assert_eq!(lookup(&textures, reference, uvs), Vec4::ZERO);
        reference.uv_set = 1;
        assert_eq!(lookup(&textures, reference, uvs), Vec4::ONE);
        // An offset of half the texture moves set 1's lookup back onto black.
        reference.transform = [1.0, 0.0, 0.5, 0.0, 1.0, 0.0];
        assert_eq!(lookup(&textures, reference, uvs), Vec4::ZERO);
    }

    #[test]
    fn cut_out_follows_the_mask_and_cutoff() {
        let textures = [checker()];
        let mut material = Material::fallback("leaf");
        material.opacity_texture = Some(TextureRef::plain(0, TextureChannel::Opacity));
        let at = |u: f32| [Vec2::new(u, 0.25); 2];
        assert!(!is_opaque(&material, &textures, at(0.25), 0.5));
        assert!(is_opaque(&material, &textures, at(0.75), 0.5));
        material.opacity_texture = None;
        assert!(is_opaque(&material, &textures, at(0.25), 0.5));
        // Stochastic: opacity 0.3 lets through rays whose threshold is above it.
        material.opacity = 0.3;
        material.stochastic_opacity = true;
        assert!(is_opaque(&material, &textures, at(0.25), 0.2));
        assert!(!is_opaque(&material, &textures, at(0.25), 0.4));
    }
}
