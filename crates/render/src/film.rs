//! Frames and their OpenEXR files.
//!
//! A frame file holds 32-bit float channels `R`, `G`, `B` (linear radiance),
//! `albedo.R/G/B`, `normal.X/Y/Z` and `depth.Z`, row 0 at the top, and header
//! attributes recording how it was made ([`FrameInfo`]). It is written to a
//! temporary name beside the final one and renamed, so a file under the final
//! name is always complete.

use std::path::{Path, PathBuf};

use exr::prelude::{
    AnyChannel, AnyChannels, AttributeValue, Encoding, FlatSamples, Image, Layer, LayerAttributes, ReadChannels,
    ReadLayers, Text, WritableImage, read,
};

use crate::RenderError;

/// The pixels of one rendered frame; each buffer row-major, RGB or XYZ triples.
#[derive(Clone, Debug, PartialEq)]
pub struct Frame {
    pub width: usize,
    pub height: usize,
    pub color: Vec<[f32; 3]>,
    pub albedo: Vec<[f32; 3]>,
    pub normal: Vec<[f32; 3]>,
    pub depth: Vec<f32>,
}

/// How a frame was made, stored in its EXR header.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct FrameInfo {
    pub spp: u32,
    pub seed: u64,
    pub frame: u32,
    pub max_bounces: u32,
    pub scene: String,
    /// [`scene::Scene::digest`] of the scene's files.
    pub scene_digest: String,
    pub camera: String,
    /// [`scene::CameraPath::digest`] of the camera path.
    pub camera_digest: String,
    /// Samples dropped from the pixel averages because they were NaN or infinite.
    pub nonfinite_samples: u64,
    pub renderer: String,
}

const COLOR: [&str; 3] = ["R", "G", "B"];
const ALBEDO: [&str; 3] = ["albedo.R", "albedo.G", "albedo.B"];
const NORMAL: [&str; 3] = ["normal.X", "normal.Y", "normal.Z"];
const DEPTH: &str = "depth.Z";

pub fn frame_file_name(frame: u32) -> String {
    format!("frame_{frame:05}.exr")
}

impl Frame {
    pub fn write(&self, path: &Path, info: &FrameInfo) -> Result<(), RenderError> {
        let mut channels = Vec::with_capacity(10);
        for (names, buffer) in [(COLOR, &self.color), (ALBEDO, &self.albedo), (NORMAL, &self.normal)] {
            for (component, name) in names.iter().enumerate() {
                let samples = buffer.iter().map(|v| v[component]).collect();
                channels.push(AnyChannel::new(*name, FlatSamples::F32(samples)));
            }
        }
        channels.push(AnyChannel::new(DEPTH, FlatSamples::F32(self.depth.clone())));

        let mut attributes = LayerAttributes::default();
        let mut set = |name: &str, value: AttributeValue| {
            attributes.other.insert(Text::from(name), value);
        };
        set("spp", AttributeValue::I32(info.spp as i32));
        set("seed", AttributeValue::Text(Text::from(info.seed.to_string().as_str())));
        set("frame", AttributeValue::I32(info.frame as i32));
        set("maxBounces", AttributeValue::I32(info.max_bounces as i32));
        set("scene", AttributeValue::Text(Text::from(info.scene.as_str())));
        set("sceneDigest", AttributeValue::Text(Text::from(info.scene_digest.as_str())));
        set("camera", AttributeValue::Text(Text::from(info.camera.as_str())));
        set("cameraDigest", AttributeValue::Text(Text::from(info.camera_digest.as_str())));
        set("nonfiniteSamples", AttributeValue::Text(Text::from(info.nonfinite_samples.to_string().as_str())));
        set("renderer", AttributeValue::Text(Text::from(info.renderer.as_str())));

        let layer = Layer::new(
            (self.width, self.height),
            attributes,
            Encoding::SMALL_LOSSLESS,
            AnyChannels::sort(channels.into()),
        );
        let staged = files::StagedFile::new(path)?;
        Image::from_layer(layer)
            .write()
            .to_file(staged.path())
            .map_err(|err| RenderError::Exr { path: path.to_path_buf(), message: err.to_string() })?;
        Ok(staged.commit()?)
    }

    /// Reads a frame written by [`Frame::write`], with its header.
    pub fn read(path: &Path) -> Result<(Self, FrameInfo), RenderError> {
        let exr = ExrChannels::read(path)?;
        let (width, height) = (exr.width, exr.height);
        let frame = Frame {
            width,
            height,
            color: exr.triples(COLOR)?,
            albedo: exr.triples(ALBEDO)?,
            normal: exr.triples(NORMAL)?,
            depth: exr.channel(DEPTH)?,
        };
        let info = FrameInfo::from_attributes(&exr.attributes)
            .map_err(|message| RenderError::Exr { path: path.to_path_buf(), message })?;
        Ok((frame, info))
    }
}

/// The channels and header attributes of an OpenEXR file's first layer, for
/// frames and for images other tools wrote.
pub struct ExrChannels {
    pub path: PathBuf,
    pub width: usize,
    pub height: usize,
    channels: Vec<(String, Vec<f32>)>,
    attributes: std::collections::HashMap<Text, AttributeValue>,
}

impl ExrChannels {
    pub fn read(path: &Path) -> Result<Self, RenderError> {
        check_declared_size(path)?;
        let image = read()
            .no_deep_data()
            .largest_resolution_level()
            .all_channels()
            .first_valid_layer()
            .all_attributes()
            .from_file(path)
            .map_err(|err| RenderError::Exr { path: path.to_path_buf(), message: err.to_string() })?;
        let layer = image.layer_data;
        let channels = layer
            .channel_data
            .list
            .into_iter()
            .map(|channel| (channel.name.to_string(), channel.sample_data.values_as_f32().collect()))
            .collect();
        Ok(Self {
            path: path.to_path_buf(),
            width: layer.size.width(),
            height: layer.size.height(),
            channels,
            attributes: layer.attributes.other,
        })
    }

    /// One channel's samples, row-major.
    pub fn channel(&self, name: &str) -> Result<Vec<f32>, RenderError> {
        self.channels
            .iter()
            .find(|(channel, _)| channel == name)
            .map(|(_, values)| values.clone())
            .ok_or_else(|| RenderError::Exr { path: self.path.clone(), message: format!("missing channel `{name}`") })
    }

    /// Three channels interleaved per pixel.
    pub fn triples(&self, names: [&str; 3]) -> Result<Vec<[f32; 3]>, RenderError> {
        let [x, y, z] = [self.channel(names[0])?, self.channel(names[1])?, self.channel(names[2])?];
        Ok((0..self.width * self.height).map(|i| [x[i], y[i], z[i]]).collect())
    }
}

/// Refuses a file whose headers declare more samples than this machine can
/// hold, before the EXR reader allocates for them: a few bytes of header can
/// declare a 2^31 x 2^31 image (found by `bench/fuzz.sh`).
fn check_declared_size(path: &Path) -> Result<(), RenderError> {
    let meta = exr::meta::MetaData::read_from_file(path, false)
        .map_err(|err| RenderError::Exr { path: path.to_path_buf(), message: err.to_string() })?;
    let available = crate::available_memory_bytes().unwrap_or(u64::MAX);
    for header in meta.headers.iter() {
        let (width, height) = (header.layer_size.width() as u64, header.layer_size.height() as u64);
        let channels = header.channels.list.len() as u64;
        // Each sample read, then copied as f32.
        let needed = width.saturating_mul(height).saturating_mul(channels).saturating_mul(8);
        if needed > available {
            return Err(RenderError::Exr {
                path: path.to_path_buf(),
                message: format!(
                    "declares a {width}x{height} image of {channels} channels, which needs {:.1} GiB to read, \
                     and this machine has {:.1} GiB available",
                    needed as f64 / crate::GIB,
                    available as f64 / crate::GIB
                ),
            });
        }
    }
    Ok(())
}

impl FrameInfo {
    /// How two frames' origins differ: settings, scene files and camera path,
    /// as "this vs other" phrases (frame numbers and sample counts aside).
    pub fn differences(&self, other: &FrameInfo) -> Vec<String> {
        let mut differences = Vec::new();
        if self.spp != other.spp {
            differences.push(format!("spp {} vs {}", self.spp, other.spp));
        }
        if self.seed != other.seed {
            differences.push(format!("seed {} vs {}", self.seed, other.seed));
        }
        if self.max_bounces != other.max_bounces {
            differences.push(format!("max bounces {} vs {}", self.max_bounces, other.max_bounces));
        }
        if self.scene != other.scene {
            differences.push(format!("scene {} vs {}", self.scene, other.scene));
        }
        if self.scene_digest != other.scene_digest {
            differences.push("the scene's files changed".to_string());
        }
        if self.camera != other.camera {
            differences.push(format!("camera {} vs {}", self.camera, other.camera));
        }
        if self.camera_digest != other.camera_digest {
            differences.push("the camera path changed".to_string());
        }
        differences
    }

    /// Reads only the header of a frame file: what it records and the image size.
    pub fn read(path: &Path) -> Result<(Self, [usize; 2]), RenderError> {
        let exr_error = |message: String| RenderError::Exr { path: path.to_path_buf(), message };
        let meta = exr::meta::MetaData::read_from_file(path, false).map_err(|err| exr_error(err.to_string()))?;
        let header = meta.headers.first().ok_or_else(|| exr_error("no header".into()))?;
        let info = Self::from_attributes(&header.own_attributes.other).map_err(exr_error)?;
        Ok((info, [header.layer_size.width(), header.layer_size.height()]))
    }

    fn from_attributes(other: &std::collections::HashMap<Text, AttributeValue>) -> Result<Self, String> {
        let get = |name: &str| other.get(&Text::from(name)).ok_or_else(|| format!("header has no `{name}` attribute"));
        let integer = |name: &str| match get(name)? {
            AttributeValue::I32(value) if *value >= 0 => Ok(*value as u32),
            other => Err(format!("header attribute `{name}` is not a non-negative integer: {other:?}")),
        };
        let text = |name: &str| match get(name)? {
            AttributeValue::Text(value) => Ok(value.to_string()),
            other => Err(format!("header attribute `{name}` is not text: {other:?}")),
        };
        let number = |name: &str| text(name)?.parse::<u64>().map_err(|err| format!("header attribute `{name}`: {err}"));
        Ok(Self {
            spp: integer("spp")?,
            seed: number("seed")?,
            frame: integer("frame")?,
            max_bounces: integer("maxBounces")?,
            scene: text("scene")?,
            scene_digest: text("sceneDigest")?,
            camera: text("camera")?,
            camera_digest: text("cameraDigest")?,
            nonfinite_samples: number("nonfiniteSamples")?,
            renderer: text("renderer")?,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn info() -> FrameInfo {
        FrameInfo {
            spp: 4,
            seed: u64::MAX - 3,
            frame: 12,
            max_bounces: 1,
            scene: "scenes/cornell-box".into(),
            scene_digest: "ab12".into(),
            camera: "scenes/cornell-box/camera.toml".into(),
            camera_digest: "cd34".into(),
            nonfinite_samples: 0,
            renderer: "sppkit test".into(),
        }
    }

    #[test]
    fn frames_round_trip_bit_for_bit_with_their_header() {
        let (width, height) = (5, 3);
        let n = width * height;
        let frame = Frame {
            width,
            height,
            // A firefly far above half-float range must survive.
            color: (0..n).map(|i| [i as f32 * 1e5, 0.1 * i as f32, f32::MIN_POSITIVE]).collect(),
            albedo: (0..n).map(|i| [0.5, i as f32 / n as f32, 1.0]).collect(),
            normal: (0..n).map(|_| [0.0, 0.6, 0.8]).collect(),
            depth: (0..n).map(|i| i as f32 + 0.25).collect(),
        };
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join(frame_file_name(12));
        frame.write(&path, &info()).unwrap();
        assert!(!files::partial_path(&path).exists());
        let (read, read_info) = Frame::read(&path).unwrap();
        assert_eq!(read, frame);
        assert_eq!(read_info, info());
        assert_eq!(FrameInfo::read(&path).unwrap(), (info(), [width, height]));
    }

    #[test]
    fn a_file_that_is_not_exr_is_an_error_naming_it() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("frame_00000.exr");
        std::fs::write(&path, b"nope").unwrap();
        let err = Frame::read(&path).unwrap_err();
        assert!(err.to_string().contains("frame_00000.exr"), "{err}");
    }
}
