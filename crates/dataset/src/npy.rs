//! Float32 arrays of shape [frames, height, width, 3] as `.npy` files:
//! written frame by frame, read through a memory map.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use memmap2::Mmap;
use npyz::WriterBuilder;

use crate::DatasetError;

/// Writes a C-order little-endian float32 array one frame at a time, so that
/// a sequence never has to be held in memory.
pub struct ArrayWriter {
    path: PathBuf,
    writer: BufWriter<File>,
    frame_len: usize,
    frames_expected: u64,
    frames_written: u64,
}

const LITTLE_ENDIAN_F32: &str = "<f4";

fn little_endian_f32() -> npyz::DType {
    npyz::DType::Plain(LITTLE_ENDIAN_F32.parse().expect("a valid type string"))
}

impl ArrayWriter {
    pub fn create(path: &Path, shape: [u64; 4]) -> Result<Self, DatasetError> {
        let io = |err| DatasetError::io(path, err);
        let file = File::create(path).map_err(io)?;
        let writer = npyz::WriteOptions::new_header_only()
            .dtype(little_endian_f32())
            .shape(&shape)
            .writer(BufWriter::with_capacity(1 << 20, file))
            .write_header_only()
            .map_err(io)?;
        Ok(Self {
            path: path.to_path_buf(),
            writer,
            frame_len: (shape[1] * shape[2] * shape[3]) as usize,
            frames_expected: shape[0],
            frames_written: 0,
        })
    }

    pub fn write_frame(&mut self, values: &[f32]) -> Result<(), DatasetError> {
        assert_eq!(values.len(), self.frame_len, "a frame of the array's shape");
        let mut bytes = Vec::with_capacity(values.len() * 4);
        for value in values {
            bytes.extend_from_slice(&value.to_le_bytes());
        }
        self.writer.write_all(&bytes).map_err(|err| DatasetError::io(&self.path, err))?;
        self.frames_written += 1;
        Ok(())
    }

    /// Flushes to disk; the array must have received every frame.
    pub fn finish(self) -> Result<(), DatasetError> {
        assert_eq!(self.frames_written, self.frames_expected, "every frame written");
        let file = self.writer.into_inner().map_err(|err| DatasetError::io(&self.path, err.into_error()))?;
        file.sync_all().map_err(|err| DatasetError::io(&self.path, err))
    }
}

/// A memory-mapped float32 array [frames, height, width, 3].
pub struct MappedArray {
    pub path: PathBuf,
    pub shape: [usize; 4],
    map: Mmap,
    data_offset: usize,
}

/// Refuses an npy header that is not the plain dictionary a float32 array
/// has: npyz's parser of Python literals takes seconds on a few hundred
/// nested brackets (found by `bench/fuzz.sh`), and no header sppkit reads
/// has a list or more than one tuple.
fn check_plain_header(bytes: &[u8]) -> Result<(), String> {
    let not_npy = || "not an npy file: no npy magic and header length".to_string();
    if bytes.len() < 10 || &bytes[..6] != b"\x93NUMPY" {
        return Err(not_npy());
    }
    let (length, start): (usize, usize) = match bytes[6] {
        1 => (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10),
        2 | 3 if bytes.len() >= 12 => (u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize, 12),
        _ => return Err(not_npy()),
    };
    let header = bytes.get(start..start.saturating_add(length)).ok_or_else(not_npy)?;
    let count = |byte: u8| header.iter().filter(|&&b| b == byte).count();
    if length > 4096 || count(b'[') > 0 || count(b'(') > 1 || count(b'{') > 1 {
        return Err("not a plain float32 npy header (it has lists, nested tuples or is over 4096 bytes)".into());
    }
    Ok(())
}

impl MappedArray {
    /// Maps an npy file, checking that it is a little-endian float32 C-order
    /// array of four dimensions whose data fills the file exactly.
    pub fn open(path: &Path) -> Result<Self, DatasetError> {
        let invalid = |message: String| DatasetError::invalid(path, message);
        let file = File::open(path).map_err(|err| DatasetError::io(path, err))?;
        // Safety: the data set's files are written once, renamed into place and
        // never modified; a file truncated by another process would fault.
        let map = unsafe { Mmap::map(&file) }.map_err(|err| DatasetError::io(path, err))?;
        check_plain_header(&map).map_err(invalid)?;
        let mut rest: &[u8] = &map;
        let header =
            npyz::NpyHeader::from_reader(&mut rest).map_err(|err| invalid(format!("not an npy file: {err}")))?;
        let data_offset = map.len() - rest.len();
        if header.dtype() != little_endian_f32() {
            let dtype = header.dtype().descr();
            return Err(invalid(format!("dtype is {dtype}, expected '{LITTLE_ENDIAN_F32}' (little-endian float32)")));
        }
        if header.order() != npyz::Order::C {
            return Err(invalid("the array is in Fortran order; expected C order".into()));
        }
        let shape: Vec<usize> = header.shape().iter().map(|&d| d as usize).collect();
        let [frames, height, width, channels] = shape[..] else {
            return Err(invalid(format!("shape is {shape:?}, expected [frames, height, width, 3]")));
        };
        if channels != 3 {
            return Err(invalid(format!("shape is {shape:?}: the last axis must have 3 channels")));
        }
        // Checked, and every axis at least 1: a shape whose product wraps, or
        // one with a huge axis beside an empty one ([1, 2^60, 0, 3]), would
        // otherwise pass the size check below and make reading a frame loop
        // for hours.
        let expected = [frames, height, width, channels, 4]
            .into_iter()
            .try_fold(1usize, |product, axis| product.checked_mul(axis).filter(|_| axis > 0))
            .ok_or_else(|| {
                invalid(format!("shape {shape:?} has an empty axis or more values than memory can address"))
            })?;
        if rest.len() != expected {
            return Err(invalid(format!(
                "holds {} bytes of data where shape {shape:?} needs {expected}; the file is truncated or padded",
                rest.len()
            )));
        }
        Ok(Self { path: path.to_path_buf(), shape: [frames, height, width, channels], map, data_offset })
    }

    pub fn frames(&self) -> usize {
        self.shape[0]
    }

    /// One contiguous row of `len` pixels (3 floats each) starting at (frame, y, x).
    pub fn row(&self, frame: usize, y: usize, x: usize, len: usize) -> impl Iterator<Item = f32> + '_ {
        let [_, height, width, channels] = self.shape;
        debug_assert!(frame < self.shape[0] && y < height && x + len <= width);
        let start = self.data_offset + ((frame * height + y) * width + x) * channels * 4;
        self.map[start..start + len * channels * 4]
            .chunks_exact(4)
            .map(|bytes| f32::from_le_bytes([bytes[0], bytes[1], bytes[2], bytes[3]]))
    }

    /// All values of one frame, row-major pixels of 3 floats.
    pub fn frame(&self, frame: usize) -> Vec<f32> {
        let [_, height, width, _] = self.shape;
        (0..height).flat_map(|y| self.row(frame, y, 0, width)).collect()
    }
}
