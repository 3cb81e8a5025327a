//! Frames and their OpenEXR files: the one format the renderer writes and
//! the data sets, the evaluation and the denoiser read.
//!
//! A frame file holds 32-bit float channels `R`, `G`, `B` (linear radiance),
//! `albedo.R/G/B`, `normal.X/Y/Z` and `depth.Z`, row 0 at the top, and header
//! attributes recording how it was made ([`FrameInfo`]). A folder of frames
//! names them `frame_NNNNN.exr` ([`file_name`], [`list`]). Every EXR file is
//! written through the `files` crate, so a file under its final name is
//! always complete.

use std::path::{Path, PathBuf};

use exr::prelude::{
    AnyChannel, AnyChannels, AttributeValue, Encoding, FlatSamples, Image, Layer, LayerAttributes, ReadChannels,
    ReadLayers, Text, WritableImage, read,
};

/// Every failure names the file it comes from.
#[derive(Debug, thiserror::Error)]
pub enum FrameError {
    #[error("{}: {message}", path.display())]
    Exr { path: PathBuf, message: String },
    #[error("{}: {error}", path.display())]
    Io { path: PathBuf, error: std::io::Error },
    #[error(transparent)]
    Files(#[from] files::Error),
}

/// What the exr crate says of a file, in the words of someone who gave the
/// wrong one: a file that is not OpenEXR at all is said so.
fn exr_message(err: &exr::error::Error) -> String {
    let message = err.to_string();
    if message.contains("file identifier missing") {
        "not an OpenEXR file (it does not begin with EXR's magic number)".into()
    } else {
        message
    }
}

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
    /// Only albedo, normal and depth were rendered (`render --aovs-only`);
    /// the colour is black. Recorded in the header only where true, so that
    /// other frames keep the bytes they always had.
    pub aovs_only: bool,
    pub materials: Materials,
    /// Meaningful only with [`Materials::Full`]; frames from before it was
    /// recorded read as the default.
    pub masking: Masking,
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

/// Which reading of the scene's materials a frame was rendered with.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Materials {
    /// As the files define them: glTF metallic-roughness with normal maps,
    /// MTL specular.
    #[default]
    Full,
    /// Every surface Lambertian in its base colour, without normal maps: what
    /// the renderer did before it read materials, so that frames whose header
    /// has no `materials` attribute (made then) read as this.
    Diffuse,
}

impl Materials {
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Full => "full",
            Self::Diffuse => "diffuse",
        }
    }

    /// The reading [`Self::as_str`] names.
    pub fn from_name(name: &str) -> Option<Self> {
        [Self::Full, Self::Diffuse].into_iter().find(|materials| materials.as_str() == name)
    }
}

/// Which form of Smith's masking-shadowing the GGX lobes use.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Masking {
    /// 1 / (1 + Lambda(wo) + Lambda(wi)): glTF's and Cycles' form.
    #[default]
    HeightCorrelated,
    /// G1(wo) G1(wi): Mitsuba 3's form, for cross-checks against it.
    Separable,
}

impl Masking {
    pub fn as_str(self) -> &'static str {
        match self {
            Self::HeightCorrelated => "height-correlated",
            Self::Separable => "separable",
        }
    }

    /// The form [`Self::as_str`] names.
    pub fn from_name(name: &str) -> Option<Self> {
        [Self::HeightCorrelated, Self::Separable].into_iter().find(|masking| masking.as_str() == name)
    }
}

/// Linear radiance, the channels every EXR image sppkit reads must have.
pub const COLOR: [&str; 3] = ["R", "G", "B"];
const ALBEDO: [&str; 3] = ["albedo.R", "albedo.G", "albedo.B"];
const NORMAL: [&str; 3] = ["normal.X", "normal.Y", "normal.Z"];
const DEPTH: &str = "depth.Z";

/// The file name of frame `frame` in a folder of frames.
pub fn file_name(frame: u32) -> String {
    format!("frame_{frame:05}.exr")
}

/// The frame number a [`file_name`] names; `None` for any other name.
pub fn parse_file_name(name: &str) -> Option<u32> {
    name.strip_prefix("frame_")?.strip_suffix(".exr")?.parse().ok()
}

/// The frame files of `folder`, sorted by frame number.
pub fn list(folder: &Path) -> Result<Vec<(u32, PathBuf)>, FrameError> {
    let io = |error| FrameError::Io { path: folder.to_path_buf(), error };
    let mut frames = Vec::new();
    for entry in std::fs::read_dir(folder).map_err(io)? {
        let path = entry.map_err(io)?.path();
        if let Some(number) = parse_file_name(&path.file_name().unwrap_or_default().to_string_lossy()) {
            frames.push((number, path));
        }
    }
    frames.sort();
    Ok(frames)
}

/// Writes an EXR image of 32-bit float channels, `(name, samples)` with the
/// samples row-major, and `attributes` in its header.
fn write_channels(
    path: &Path,
    size: (usize, usize),
    channels: Vec<(&str, Vec<f32>)>,
    attributes: LayerAttributes,
) -> Result<(), FrameError> {
    let channels: Vec<_> =
        channels.into_iter().map(|(name, samples)| AnyChannel::new(name, FlatSamples::F32(samples))).collect();
    let layer = Layer::new(size, attributes, Encoding::SMALL_LOSSLESS, AnyChannels::sort(channels.into()));
    let staged = files::StagedFile::new(path)?;
    Image::from_layer(layer)
        .write()
        .to_file(staged.path())
        .map_err(|err| FrameError::Exr { path: path.to_path_buf(), message: exr_message(&err) })?;
    sort_header_attributes(staged.path()).map_err(|error| FrameError::Io { path: path.to_path_buf(), error })?;
    Ok(staged.commit()?)
}

/// Puts the attributes of a single-part EXR file's header in name order, in
/// place: the exr crate writes them in the order of a `HashMap`, which differs
/// from process to process, and the same frame must be the same bytes. The
/// header keeps its length, so the offsets after it stay valid.
fn sort_header_attributes(path: &Path) -> std::io::Result<()> {
    use std::io::{Read, Seek, SeekFrom, Write};
    const MULTIPART: u32 = 1 << 12;
    let invalid = |what: &str| std::io::Error::new(std::io::ErrorKind::InvalidData, format!("EXR header: {what}"));
    let mut file = std::fs::OpenOptions::new().read(true).write(true).open(path)?;
    let mut head = vec![0u8; 8];
    file.read_exact(&mut head)?;
    if u32::from_le_bytes([head[4], head[5], head[6], head[7]]) & MULTIPART != 0 {
        return Ok(());
    }
    // The header is small; a frame's is well under 4 KiB.
    let mut bytes = Vec::new();
    (&mut file).take(1 << 20).read_to_end(&mut bytes)?;
    let mut attributes: Vec<&[u8]> = Vec::new();
    let mut at = 0;
    while bytes.get(at).is_some_and(|&byte| byte != 0) {
        let name_end = at + bytes[at..].iter().position(|&b| b == 0).ok_or_else(|| invalid("unterminated name"))?;
        let type_end = name_end
            + 1
            + bytes[name_end + 1..].iter().position(|&b| b == 0).ok_or_else(|| invalid("unterminated type"))?;
        let size_bytes = bytes.get(type_end + 1..type_end + 5).ok_or_else(|| invalid("cut short"))?;
        let size = i32::from_le_bytes(size_bytes.try_into().expect("four bytes"));
        let end = type_end + 5 + usize::try_from(size).map_err(|_| invalid("negative size"))?;
        attributes.push(bytes.get(at..end).ok_or_else(|| invalid("cut short"))?);
        at = end;
    }
    let length = at;
    attributes.sort_by_key(|attribute| attribute.split(|&b| b == 0).next().unwrap_or_default());
    let sorted = attributes.concat();
    debug_assert_eq!(sorted.len(), length);
    file.seek(SeekFrom::Start(8))?;
    file.write_all(&sorted)
}

/// Writes an RGB image (a denoiser's output) as [`COLOR`] channels.
pub fn write_rgb(path: &Path, width: usize, height: usize, rgb: &[[f32; 3]]) -> Result<(), FrameError> {
    let channels = channels_of(COLOR, rgb).collect();
    write_channels(path, (width, height), channels, LayerAttributes::default())
}

/// Each component of `triples` as the channel `names` gives it.
fn channels_of<'a>(names: [&'a str; 3], triples: &[[f32; 3]]) -> impl Iterator<Item = (&'a str, Vec<f32>)> {
    names.into_iter().enumerate().map(|(component, name)| (name, triples.iter().map(|v| v[component]).collect()))
}

impl Frame {
    pub fn write(&self, path: &Path, info: &FrameInfo) -> Result<(), FrameError> {
        let channels = channels_of(COLOR, &self.color)
            .chain(channels_of(ALBEDO, &self.albedo))
            .chain(channels_of(NORMAL, &self.normal))
            .chain([(DEPTH, self.depth.clone())])
            .collect();
        let mut attributes = LayerAttributes::default();
        let mut set = |name: &str, value: AttributeValue| {
            attributes.other.insert(Text::from(name), value);
        };
        set("spp", AttributeValue::I32(info.spp as i32));
        set("seed", AttributeValue::Text(Text::from(info.seed.to_string().as_str())));
        set("frame", AttributeValue::I32(info.frame as i32));
        set("maxBounces", AttributeValue::I32(info.max_bounces as i32));
        if info.aovs_only {
            set("aovsOnly", AttributeValue::I32(1));
        }
        set("materials", AttributeValue::Text(Text::from(info.materials.as_str())));
        set("masking", AttributeValue::Text(Text::from(info.masking.as_str())));
        set("scene", AttributeValue::Text(Text::from(info.scene.as_str())));
        set("sceneDigest", AttributeValue::Text(Text::from(info.scene_digest.as_str())));
        set("camera", AttributeValue::Text(Text::from(info.camera.as_str())));
        set("cameraDigest", AttributeValue::Text(Text::from(info.camera_digest.as_str())));
        set("nonfiniteSamples", AttributeValue::Text(Text::from(info.nonfinite_samples.to_string().as_str())));
        set("renderer", AttributeValue::Text(Text::from(info.renderer.as_str())));
        write_channels(path, (self.width, self.height), channels, attributes)
    }

    /// Reads a frame written by [`Frame::write`], with its header.
    pub fn read(path: &Path) -> Result<(Self, FrameInfo), FrameError> {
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
            .map_err(|message| FrameError::Exr { path: path.to_path_buf(), message })?;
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
    pub fn read(path: &Path) -> Result<Self, FrameError> {
        check_declared_size(path)?;
        let image = read()
            .no_deep_data()
            .largest_resolution_level()
            .all_channels()
            .first_valid_layer()
            .all_attributes()
            .from_file(path)
            .map_err(|err| FrameError::Exr { path: path.to_path_buf(), message: exr_message(&err) })?;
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
    pub fn channel(&self, name: &str) -> Result<Vec<f32>, FrameError> {
        self.channels
            .iter()
            .find(|(channel, _)| channel == name)
            .map(|(_, values)| values.clone())
            .ok_or_else(|| FrameError::Exr { path: self.path.clone(), message: format!("missing channel `{name}`") })
    }

    /// Three channels interleaved per pixel.
    pub fn triples(&self, names: [&str; 3]) -> Result<Vec<[f32; 3]>, FrameError> {
        let [x, y, z] = [self.channel(names[0])?, self.channel(names[1])?, self.channel(names[2])?];
        Ok((0..self.width * self.height).map(|i| [x[i], y[i], z[i]]).collect())
    }
}

/// Refuses a file whose headers declare more samples than this machine can
/// hold, before the EXR reader allocates for them: a few bytes of header can
/// declare a 2^31 x 2^31 image (found by `bench/fuzz.sh`).
fn check_declared_size(path: &Path) -> Result<(), FrameError> {
    let meta = exr::meta::MetaData::read_from_file(path, false)
        .map_err(|err| FrameError::Exr { path: path.to_path_buf(), message: exr_message(&err) })?;
    let available = files::available_memory_bytes().unwrap_or(u64::MAX);
    for header in meta.headers.iter() {
        let (width, height) = (header.layer_size.width() as u64, header.layer_size.height() as u64);
        let channels = header.channels.list.len() as u64;
        // Each sample read, then copied as f32.
        let needed = width.saturating_mul(height).saturating_mul(channels).saturating_mul(8);
        if needed > available {
            return Err(FrameError::Exr {
                path: path.to_path_buf(),
                message: format!(
                    "declares a {width}x{height} image of {channels} channels, which needs {:.1} GiB to read, \
                     and this machine has {:.1} GiB available",
                    needed as f64 / files::GIB,
                    available as f64 / files::GIB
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
        if self.aovs_only != other.aovs_only {
            let what = |aovs_only| if aovs_only { "albedo and normal only" } else { "colour traced" };
            differences.push(format!("{} vs {}", what(self.aovs_only), what(other.aovs_only)));
        }
        if self.materials == Materials::Full && self.masking != other.masking {
            differences.push(format!("{} vs {} masking", self.masking.as_str(), other.masking.as_str()));
        }
        if self.materials != other.materials {
            differences.push(format!("{} vs {} materials", self.materials.as_str(), other.materials.as_str()));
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
    pub fn read(path: &Path) -> Result<(Self, [usize; 2]), FrameError> {
        let exr_error = |message: String| FrameError::Exr { path: path.to_path_buf(), message };
        let meta = exr::meta::MetaData::read_from_file(path, false).map_err(|err| exr_error(exr_message(&err)))?;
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
            aovs_only: other.contains_key(&Text::from("aovsOnly")) && integer("aovsOnly")? == 1,
            materials: match other.get(&Text::from("materials")) {
                None => Materials::Diffuse,
                Some(_) => {
                    let value = text("materials")?;
                    Materials::from_name(&value)
                        .ok_or_else(|| format!("header attribute `materials` is `{value}`, not full or diffuse"))?
                }
            },
            masking: match other.get(&Text::from("masking")) {
                None => Masking::HeightCorrelated,
                Some(_) => {
                    let value = text("masking")?;
                    Masking::from_name(&value).ok_or_else(|| {
                        format!("header attribute `masking` is `{value}`, not height-correlated or separable")
                    })?
                }
            },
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
            aovs_only: false,
            materials: Materials::Full,
            masking: Masking::Separable,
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
        let path = dir.path().join(file_name(12));
        frame.write(&path, &info()).unwrap();
        assert!(!files::partial_path(&path).exists());
        let (read, read_info) = Frame::read(&path).unwrap();
        assert_eq!(read, frame);
        assert_eq!(read_info, info());
        assert_eq!(FrameInfo::read(&path).unwrap(), (info(), [width, height]));
    }

    #[test]
    fn the_same_frame_is_the_same_bytes_whatever_the_order_of_its_attributes() {
        let frame = Frame {
            width: 2,
            height: 1,
            color: vec![[1.0, 2.0, 3.0]; 2],
            albedo: vec![[0.5; 3]; 2],
            normal: vec![[0.0, 0.0, 1.0]; 2],
            depth: vec![1.0; 2],
        };
        let dir = tempfile::tempdir().unwrap();
        let mut files = Vec::new();
        // Each write builds its own HashMap of attributes, iterated in its own order.
        for copy in 0..8 {
            let path = dir.path().join(format!("copy-{copy}.exr"));
            frame.write(&path, &info()).unwrap();
            files.push(std::fs::read(&path).unwrap());
        }
        assert!(files.iter().all(|bytes| *bytes == files[0]));
        let (read, read_info) = Frame::read(&dir.path().join("copy-0.exr")).unwrap();
        assert_eq!((read, read_info), (frame, info()));
    }

    #[test]
    fn frames_from_before_materials_read_as_diffuse_and_unknown_readings_are_refused() {
        let frame = Frame {
            width: 1,
            height: 1,
            color: vec![[1.0; 3]],
            albedo: vec![[0.5; 3]],
            normal: vec![[0.0, 0.0, 1.0]],
            depth: vec![1.0],
        };
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join(file_name(0));
        frame.write(&path, &info()).unwrap();
        let meta = exr::meta::MetaData::read_from_file(&path, false).unwrap();
        let mut attributes = meta.headers[0].own_attributes.other.clone();
        for name in ["materials", "masking"] {
            attributes.remove(&Text::from(name));
        }
        let old = FrameInfo::from_attributes(&attributes).unwrap();
        assert_eq!((old.materials, old.masking), (Materials::Diffuse, Masking::HeightCorrelated));
        // A full render meeting such a frame re-renders it rather than keeping it.
        assert!(
            info().differences(&old).contains(&"full vs diffuse materials".to_string()),
            "{:?}",
            info().differences(&old)
        );
        attributes.insert(Text::from("materials"), AttributeValue::Text(Text::from("shiny")));
        let err = FrameInfo::from_attributes(&attributes).unwrap_err();
        assert!(err.contains("`shiny`"), "{err}");
    }

    #[test]
    fn frame_names_are_parsed_back_and_other_files_are_not_frames() {
        for frame in [0, 7, 99_999, 123_456, u32::MAX] {
            assert_eq!(parse_file_name(&file_name(frame)), Some(frame));
        }
        for other in ["frame_00001.exr.partial", "frame_00001.partial.exr", "frame_.exr", "notes.exr", "frame_1x.exr"] {
            assert_eq!(parse_file_name(other), None, "{other}");
        }
        let dir = tempfile::tempdir().unwrap();
        for name in [file_name(10), file_name(2), "frame_00003.partial.exr".into(), "notes.txt".into()] {
            std::fs::write(dir.path().join(name), "").unwrap();
        }
        let numbers: Vec<u32> = list(dir.path()).unwrap().into_iter().map(|(number, _)| number).collect();
        assert_eq!(numbers, [2, 10]);
    }

    #[test]
    fn a_file_that_is_not_exr_is_an_error_naming_it() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("frame_00000.exr");
        std::fs::write(&path, b"nope").unwrap();
        let err = Frame::read(&path).unwrap_err();
        assert!(err.to_string().contains("frame_00000.exr"), "{err}");
        assert!(err.to_string().contains("not an OpenEXR file"), "{err}");
        let err = FrameInfo::read(&path).unwrap_err();
        assert!(err.to_string().contains("not an OpenEXR file"), "{err}");
    }
}
