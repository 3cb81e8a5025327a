//! Lambertian surfaces: texture lookups for reflectance and cut-out opacity.

use glam::{Vec2, Vec3, Vec4};
use scene::{Material, Texture, TextureChannel, TextureRef};

/// Bilinear lookup with repeat wrapping; `uv` in image convention (v = 0 is row 0).
pub fn bilinear(texture: &Texture, uv: Vec2) -> Vec4 {
    let (w, h) = (texture.width as i64, texture.height as i64);
    // Texel centres sit at half-integer coordinates.
    let x = uv.x * w as f32 - 0.5;
    let y = uv.y * h as f32 - 0.5;
    let (x0, y0) = (x.floor(), y.floor());
    let (fx, fy) = (x - x0, y - y0);
    let wrap = |i: i64, n: i64| i.rem_euclid(n) as u32;
    let (x0, y0) = (x0 as i64, y0 as i64);
    let texel = |dx: i64, dy: i64| texture.texel(wrap(x0 + dx, w), wrap(y0 + dy, h));
    let top = texel(0, 0).lerp(texel(1, 0), fx);
    let bottom = texel(0, 1).lerp(texel(1, 1), fx);
    top.lerp(bottom, fy)
}

fn lookup(textures: &[Texture], reference: TextureRef, uv: Vec2) -> Vec4 {
    bilinear(&textures[reference.index as usize], uv)
}

/// Diffuse reflectance at `uv`, clamped to [0, 1] so that no surface creates energy.
pub fn reflectance(material: &Material, textures: &[Texture], uv: Vec2) -> Vec3 {
    let texture = material
        .base_color_texture
        .map_or(Vec3::ONE, |reference| match reference.channel {
            TextureChannel::Rgb => lookup(textures, reference, uv).truncate(),
            TextureChannel::Opacity => Vec3::splat(lookup(textures, reference, uv).w),
        });
    (material.base_color * texture).clamp(Vec3::ZERO, Vec3::ONE)
}

/// Whether the surface exists at `uv` (cut-out test against the alpha cutoff).
pub fn is_opaque(material: &Material, textures: &[Texture], uv: Vec2) -> bool {
    let mask = material.opacity_texture.map_or(1.0, |reference| {
        let texel = lookup(textures, reference, uv);
        match reference.channel {
            TextureChannel::Opacity => texel.w,
            TextureChannel::Rgb => texel.x,
        }
    });
    material.opacity * mask >= material.alpha_cutoff
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::PathBuf;

    fn checker() -> Texture {
        let texels = vec![Vec4::ZERO, Vec4::ONE, Vec4::ONE, Vec4::ZERO];
        Texture { path: PathBuf::from("checker"), width: 2, height: 2, texels }
    }

    #[test]
    fn texel_centres_return_the_texel_and_midpoints_average_neighbours() {
        let texture = checker();
        assert_eq!(bilinear(&texture, Vec2::new(0.25, 0.25)), Vec4::ZERO);
        assert_eq!(bilinear(&texture, Vec2::new(0.75, 0.25)), Vec4::ONE);
        assert_eq!(bilinear(&texture, Vec2::new(0.5, 0.25)), Vec4::splat(0.5));
        // Repeat wrapping: one period to the left is the same texel.
        assert_eq!(bilinear(&texture, Vec2::new(-0.25, 0.25)), Vec4::ONE);
    }

    #[test]
    fn cut_out_follows_the_mask_and_cutoff() {
        let textures = [checker()];
        let mut material = Material::fallback("leaf");
        material.opacity_texture = Some(TextureRef { index: 0, channel: TextureChannel::Opacity });
        assert!(!is_opaque(&material, &textures, Vec2::new(0.25, 0.25)));
        assert!(is_opaque(&material, &textures, Vec2::new(0.75, 0.25)));
        material.opacity_texture = None;
        assert!(is_opaque(&material, &textures, Vec2::new(0.25, 0.25)));
    }
}
