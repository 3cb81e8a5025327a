//! Decoded textures: linear RGBA texels, row 0 at the top of the image.

use std::path::{Path, PathBuf};

use glam::Vec4;

use crate::SceneError;

#[derive(Clone, Debug, PartialEq)]
pub struct Texture {
    pub path: PathBuf,
    pub width: u32,
    pub height: u32,
    /// Linear RGB (decoded from sRGB) and linear alpha, row-major.
    pub texels: Vec<Vec4>,
}

/// Which part of a texture a material reads.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum TextureChannel {
    Rgb,
    /// Alpha where the image has an alpha channel, else its first channel
    /// (`map_d` images are usually single-channel masks).
    Opacity,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TextureRef {
    pub index: u32,
    pub channel: TextureChannel,
}

impl Texture {
    /// Decodes a PNG or JPEG file. Colour is sRGB-decoded; a mask image without
    /// alpha keeps its first channel as stored, since masks are not gamma-encoded.
    pub fn load(path: &Path) -> Result<Self, SceneError> {
        let image = image::open(path)
            .map_err(|err| SceneError::invalid(path, format!("cannot decode texture: {err}")))?;
        let has_alpha = image.color().has_alpha();
        let rgba = image.into_rgba8();
        let (width, height) = rgba.dimensions();
        let texels = rgba
            .pixels()
            .map(|pixel| {
                let [r, g, b, a] = pixel.0;
                let alpha = if has_alpha { a as f32 / 255.0 } else { r as f32 / 255.0 };
                Vec4::new(srgb_to_linear(r), srgb_to_linear(g), srgb_to_linear(b), alpha)
            })
            .collect();
        Ok(Self { path: path.to_path_buf(), width, height, texels })
    }

    pub fn texel(&self, x: u32, y: u32) -> Vec4 {
        self.texels[(y * self.width + x) as usize]
    }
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
