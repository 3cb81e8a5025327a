//! Decoded textures: linear RGBA texels, row 0 at the top of the image.

use std::path::{Path, PathBuf};

use glam::Vec4;

use crate::SceneError;

#[derive(Clone, Debug, PartialEq)]
pub struct Texture {
    /// Where the image came from: its file, or the glTF image it was decoded from.
    pub path: PathBuf,
    pub width: u32,
    pub height: u32,
    /// 8-bit RGBA as stored, row-major: colour is sRGB-encoded and decoded as
    /// it is read, which keeps large scenes' textures at 4 bytes a texel.
    pub texels: Vec<[u8; 4]>,
    /// Whether the image had an alpha channel; masks without one use their
    /// first channel as opacity.
    pub has_alpha: bool,
}

/// Which part of a texture a material reads.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum TextureChannel {
    /// Colour, sRGB-encoded in the file.
    Rgb,
    /// Data stored linear (normal maps, metallic-roughness): read as stored.
    Linear,
    /// Alpha where the image has an alpha channel, else its first channel
    /// (`map_d` images are usually single-channel masks).
    Opacity,
}

/// How texture coordinates outside [0, 1] are mapped, per axis.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Wrap {
    Repeat,
    MirroredRepeat,
    ClampToEdge,
}

/// A material's use of a texture: which image, which channel, which UV set,
/// transformed how (KHR_texture_transform), sampled how.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TextureRef {
    pub index: u32,
    pub channel: TextureChannel,
    /// UV set 0 or 1 of the triangle.
    pub uv_set: u8,
    /// Row-major 2x3 affine map applied to the UV before lookup.
    pub transform: [f32; 6],
    pub wrap: [Wrap; 2],
    /// Nearest-texel lookup instead of bilinear.
    pub nearest: bool,
}

pub const IDENTITY_UV_TRANSFORM: [f32; 6] = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0];

impl TextureRef {
    /// UV set 0, untransformed, repeated, bilinear: what OBJ textures get.
    pub fn plain(index: u32, channel: TextureChannel) -> Self {
        Self { index, channel, uv_set: 0, transform: IDENTITY_UV_TRANSFORM, wrap: [Wrap::Repeat; 2], nearest: false }
    }
}

impl Texture {
    /// Decodes a PNG or JPEG file.
    pub fn load(path: &Path) -> Result<Self, SceneError> {
        files::check_regular_file(path, crate::reading::MAX_IMAGE_BYTES)?;
        let image =
            image::open(path).map_err(|err| SceneError::invalid(path, format!("cannot decode texture: {err}")))?;
        Ok(Self::from_image(path.to_path_buf(), image))
    }

    pub fn from_image(path: PathBuf, image: image::DynamicImage) -> Self {
        let has_alpha = image.color().has_alpha();
        let rgba = image.into_rgba8();
        let (width, height) = rgba.dimensions();
        let texels = rgba.pixels().map(|pixel| pixel.0).collect();
        Self { path, width, height, texels, has_alpha }
    }

    /// One texel as stored.
    #[inline]
    pub fn stored(&self, x: u32, y: u32) -> &[u8; 4] {
        &self.texels[(y * self.width + x) as usize]
    }

    /// Opacity of one texel: alpha, or the first channel of images without alpha.
    #[inline]
    pub fn opacity(&self, x: u32, y: u32) -> f32 {
        let [r, _, _, a] = *self.stored(x, y);
        (if self.has_alpha { a } else { r }) as f32 / 255.0
    }

    /// Whether every texel has equal red, green and blue: a grey image, such
    /// as a height map (a normal map's texels point somewhere).
    pub fn is_grey(&self) -> bool {
        self.texels.iter().all(|[r, g, b, _]| r == g && g == b)
    }

    /// One texel's channels as stored, scaled to [0, 1], for data textures.
    #[inline]
    pub fn raw(&self, x: u32, y: u32) -> Vec4 {
        Vec4::from(self.stored(x, y).map(f32::from)) / 255.0
    }

    /// Linear RGB and opacity of one texel.
    #[inline]
    pub fn texel(&self, x: u32, y: u32) -> Vec4 {
        let [r, g, b, _] = *self.stored(x, y);
        let table = srgb_table();
        Vec4::new(table[r as usize], table[g as usize], table[b as usize], self.opacity(x, y))
    }
}

#[inline]
fn srgb_table() -> &'static [f32; 256] {
    static TABLE: std::sync::OnceLock<[f32; 256]> = std::sync::OnceLock::new();
    TABLE.get_or_init(|| std::array::from_fn(|i| srgb_to_linear(i as u8)))
}

pub fn srgb_to_linear(encoded: u8) -> f32 {
    let v = encoded as f32 / 255.0;
    if v <= 0.04045 { v / 12.92 } else { ((v + 0.055) / 1.055).powf(2.4) }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn srgb_decoding_matches_the_standard_at_known_points() {
        assert_eq!(srgb_to_linear(0), 0.0);
        assert_eq!(srgb_to_linear(255), 1.0);
        // IEC 61966-2-1: 0.5 encoded is 0.214041 linear; 10/255 is on the linear segment.
        assert!((srgb_to_linear(128) - 0.215861).abs() < 1e-5);
        assert!((srgb_to_linear(10) - (10.0 / 255.0) / 12.92).abs() < 1e-7);
    }

    #[test]
    fn png_texels_are_decoded_to_linear_with_alpha_kept() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("t.png");
        let mut image = image::RgbaImage::new(2, 1);
        image.put_pixel(0, 0, image::Rgba([255, 0, 128, 64]));
        image.put_pixel(1, 0, image::Rgba([0, 255, 0, 255]));
        image.save(&path).unwrap();
        let texture = Texture::load(&path).unwrap();
        assert_eq!((texture.width, texture.height), (2, 1));
        let first = texture.texel(0, 0);
        assert_eq!(first.x, 1.0);
        assert!((first.z - 0.215861).abs() < 1e-5);
        assert!((first.w - 64.0 / 255.0).abs() < 1e-7);
        assert_eq!(texture.texel(1, 0).y, 1.0);
    }

    #[test]
    fn an_undecodable_texture_is_an_error_naming_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("broken.png");
        std::fs::write(&path, b"not a png").unwrap();
        let err = Texture::load(&path).unwrap_err();
        assert!(err.to_string().contains("broken.png"), "{err}");
    }
}
