//! 3x3 convolutions (stride 1, zero padding 1) over channels-last images
//! ([batch, height, width, channels], row-major), computed directly, without
//! im2col or matrix packing.
//!
//! Each output is accumulated in registers over a block of pixels of one image
//! row and up to two blocks of [`LANES`] output channels: for every tap and
//! input channel, the block's weights are loaded once and every pixel's input
//! value is broadcast against them. The weights are kept as
//! [tap, input channel, output channel] with the output channels padded to
//! whole blocks, so each load is one vector. Each output sums its terms in the
//! same order (input part, tap row, tap column, input channel) whatever the
//! block shapes, the instruction set or the number of threads, so the results
//! are the same bits on one thread and many, and on AVX2 and AVX-512.
//!
//! The input gradient is the same convolution of the output gradient with the
//! adjoint kernel ([`PackedWeights::adjoint`]); the weight gradient
//! ([`weight_grad`]) accumulates, per tap, input channels against output
//! channels over the pixels.

use std::mem::MaybeUninit;

use rayon::prelude::*;

/// Output channels per vector block: one AVX-512 register of f32.
pub const LANES: usize = 16;

/// A channels-last image batch: `values` is [batch, height, width, channels].
#[derive(Clone, Copy)]
pub struct Image<'a> {
    pub values: &'a [f32],
    pub batch: usize,
    pub height: usize,
    pub width: usize,
    pub channels: usize,
}

impl<'a> Image<'a> {
    pub fn new(values: &'a [f32], [batch, height, width, channels]: [usize; 4]) -> Self {
        assert_eq!(values.len(), batch * height * width * channels, "image size");
        Self { values, batch, height, width, channels }
    }

    fn row(&self, image: usize, y: usize) -> &'a [f32] {
        let row_len = self.width * self.channels;
        &self.values[(image * self.height + y) * row_len..][..row_len]
    }
}

/// [`LANES`] values aligned to a cache line, so that a vector load of them is
/// never split across two.
#[derive(Clone, Copy)]
#[repr(C, align(64))]
struct AlignedBlock([f32; LANES]);

/// A convolution's weights as the kernels read them: [tap, input channel,
/// output channel], the output channels padded with zeros to whole blocks of
/// [`LANES`].
pub struct PackedWeights {
    blocks: Vec<AlignedBlock>,
    in_channels: usize,
    out_channels: usize,
    padded_out: usize,
}

impl PackedWeights {
    /// From weights [C_out, C_in, 3, 3].
    pub fn new(weight: &[f32], out_channels: usize, in_channels: usize) -> Self {
        Self::arranged(out_channels, in_channels, |tap, i, o| weight[(o * in_channels + i) * 9 + tap])
    }

    /// The kernel of the adjoint convolution, which maps a gradient of the
    /// output of [`Self::new`]'s convolution to the gradient of its input:
    /// input and output channels exchanged, taps flipped in both directions.
    pub fn adjoint(weight: &[f32], out_channels: usize, in_channels: usize) -> Self {
        Self::arranged(in_channels, out_channels, |tap, o, i| weight[(o * in_channels + i) * 9 + (8 - tap)])
    }

    /// `weight(tap, input channel, output channel)` of a convolution from
    /// `in_channels` to `out_channels`.
    fn arranged(out_channels: usize, in_channels: usize, weight: impl Fn(usize, usize, usize) -> f32) -> Self {
        let padded_out = out_channels.div_ceil(LANES) * LANES;
        let mut blocks = vec![AlignedBlock([0.0; LANES]); 9 * in_channels * padded_out / LANES];
        for tap in 0..9 {
            for i in 0..in_channels {
                for o in 0..out_channels {
                    let position = (tap * in_channels + i) * padded_out + o;
                    blocks[position / LANES].0[position % LANES] = weight(tap, i, o);
                }
            }
        }
        Self { blocks, in_channels, out_channels, padded_out }
    }

    /// [tap, input channel, padded output channel], each block of output
    /// channels on a cache line of its own.
    fn values(&self) -> &[f32] {
        // SAFETY: `AlignedBlock` is `LANES` f32 values without padding
        // (`repr(C)`, size 64 = its alignment).
        unsafe { std::slice::from_raw_parts(self.blocks.as_ptr().cast::<f32>(), self.blocks.len() * LANES) }
    }

    pub fn out_channels(&self) -> usize {
        self.out_channels
    }
}

/// One term of a sum of convolutions: an image and the weights applied to it
/// (a convolution over a concatenation is the sum of convolutions over its
/// parts).
pub struct Part<'a> {
    pub image: Image<'a>,
    pub weights: &'a PackedWeights,
}

/// The rows of an image with one zero pixel added at either end:
/// [row, width + 2, channels]. The kernels' blocks of pixels then read the
/// same way at the image's edges as inside it. One copy of each row, where
/// rearranging each block channel by channel (so that a broadcast's address
/// is a fixed offset) cost a tenth of a training step in scalar
/// transpositions and gained nothing measurable in the kernel.
struct PaddedRows {
    values: Vec<f32>,
    row_len: usize,
}

impl PaddedRows {
    fn new(image: &Image) -> Self {
        let channels = image.channels;
        let row_len = (image.width + 2) * channels;
        let len = image.batch * image.height * row_len;
        // Every value is written below (the padding's zeros too), so the
        // buffer starts uninitialised rather than zeroed.
        let mut values = Vec::with_capacity(len);
        values.spare_capacity_mut()[..len].par_chunks_mut(row_len.max(1)).enumerate().for_each(|(row, out)| {
            let source = image.row(row / image.height, row % image.height);
            let (left, rest) = out.split_at_mut(channels);
            let (inside, right) = rest.split_at_mut(source.len());
            for value in left.iter_mut().chain(right) {
                value.write(0.0);
            }
            for (value, &v) in inside.iter_mut().zip(source) {
                value.write(v);
            }
        });
        // SAFETY: the rows cover the buffer, and each row writes its
        // padding and its pixels: all `row_len` values.
        unsafe { values.set_len(len) };
        Self { values, row_len }
    }

    fn row(&self, row: usize) -> &[f32] {
        &self.values[row * self.row_len..][..self.row_len]
    }
}

/// y [B, H, W, C_out] = f(sum over parts of conv3x3(image, weights) + bias),
/// f(v) = v for v > 0 and `negative_slope` v otherwise (1 for no activation).
pub fn forward(parts: &[Part], bias: &[f32], negative_slope: f32) -> Vec<f32> {
    forward_with(RowKernel::detect(), parts, bias, negative_slope)
}

fn forward_with(row_kernel: RowKernel, parts: &[Part], bias: &[f32], negative_slope: f32) -> Vec<f32> {
    let first = &parts[0].image;
    let out_channels = parts[0].weights.out_channels;
    for part in parts {
        let (image, weights) = (&part.image, part.weights);
        assert_eq!([image.batch, image.height, image.width], [first.batch, first.height, first.width], "part shapes");
        assert_eq!(image.channels, weights.in_channels, "input channels");
        assert_eq!(weights.out_channels, out_channels, "output channels");
    }
    assert_eq!(bias.len(), out_channels, "bias length");
    let (height, width) = (first.height, first.width);
    let len = first.batch * height * width * out_channels;
    if len == 0 {
        return Vec::new();
    }
    // Every output is written once, so the buffer starts uninitialised
    // rather than zeroed.
    let mut y = Vec::with_capacity(len);
    let padded: Vec<PaddedRows> = parts.iter().map(|part| PaddedRows::new(&part.image)).collect();
    y.spare_capacity_mut()[..len].par_chunks_mut(width * out_channels).enumerate().for_each(|(row, out)| {
        let (image, y) = (row / height, row % height);
        let rows = padded
            .iter()
            .map(|padded| {
                std::array::from_fn(|ky| {
                    let source = y + ky;
                    (1..=height).contains(&source).then(|| padded.row(image * height + source - 1))
                })
            })
            .collect::<Vec<[Option<&[f32]>; 3]>>();
        row_kernel.forward_row(parts, &rows, bias, negative_slope, out);
    });
    // SAFETY: the rows above cover all `len` values, and `forward_row` writes
    // every value of its row (every pixel block, every channel).
    unsafe { y.set_len(len) };
    y
}

/// d loss / d weight [C_out, C_in, 3, 3] of `conv3x3(x, weights)`, from its
/// input x and the gradient of its output [B, H, W, C_out].
pub fn weight_grad(x: Image, output_grad: &[f32], out_channels: usize) -> Vec<f32> {
    weight_grad_with(RowKernel::detect(), x, output_grad, out_channels)
}

fn weight_grad_with(row_kernel: RowKernel, x: Image, output_grad: &[f32], out_channels: usize) -> Vec<f32> {
    let (in_channels, width) = (x.channels, x.width);
    let rows = x.batch * x.height;
    assert_eq!(output_grad.len(), rows * width * out_channels, "output gradient size");
    let padded_out = out_channels.div_ceil(LANES) * LANES;
    let kernel_len = 9 * in_channels * padded_out;
    // A fixed number of parts, each a run of rows, summed in order: the same
    // sums for any number of threads.
    let part_rows = rows.div_ceil(WEIGHT_GRAD_PARTS).max(1);
    let group_rows = (WEIGHT_GRAD_GROUP_PIXELS / width.max(1)).max(1);
    let mut partial: Vec<Vec<f32>> = (0..rows.div_ceil(part_rows))
        .into_par_iter()
        .map(|part| {
            let mut kernel = vec![0.0f32; kernel_len];
            let whole = padded_out == out_channels;
            // Rows of the gradient with their channels padded to whole
            // blocks, so each block is one load, where they are not whole
            // already.
            let mut padded = vec![0.0f32; if whole { 0 } else { group_rows * width * padded_out }];
            let part_end = ((part + 1) * part_rows).min(rows);
            for group_start in (part * part_rows..part_end).step_by(group_rows) {
                let group = group_start..(group_start + group_rows).min(part_end);
                let grad_rows: Vec<&[f32]> = if whole {
                    group
                        .clone()
                        .map(|row| &output_grad[row * width * out_channels..][..width * out_channels])
                        .collect()
                } else {
                    let source = &output_grad[group.start * width * out_channels..group.end * width * out_channels];
                    for (target, pixel) in padded.chunks_mut(padded_out).zip(source.chunks(out_channels)) {
                        target[..out_channels].copy_from_slice(pixel);
                    }
                    padded.chunks(width * padded_out).take(group.len()).collect()
                };
                for ky in 0..3 {
                    let pairs: Vec<RowPair> = group
                        .clone()
                        .zip(&grad_rows)
                        .filter_map(|(row, &grad_row)| {
                            let (image, source) = (row / x.height, row % x.height + ky);
                            (1..=x.height).contains(&source).then(|| (x.row(image, source - 1), grad_row))
                        })
                        .collect();
                    if !pairs.is_empty() {
                        row_kernel.weight_grad_rows(&pairs, in_channels, ky, &mut kernel);
                    }
                }
            }
            kernel
        })
        .collect();
    let (total, rest) = partial.split_first_mut().expect("at least one part");
    for part in rest {
        for (sum, value) in total.iter_mut().zip(part.iter()) {
            *sum += value;
        }
    }
    let mut weight = vec![0.0f32; out_channels * in_channels * 9];
    for o in 0..out_channels {
        for i in 0..in_channels {
            for tap in 0..9 {
                weight[(o * in_channels + i) * 9 + tap] = total[(tap * in_channels + i) * padded_out + o];
            }
        }
    }
    weight
}

const WEIGHT_GRAD_PARTS: usize = 8;

/// Pixels the weight gradient's kernel sums in registers before it adds them
/// to the gradient in memory: rows of small images are taken a few at once.
const WEIGHT_GRAD_GROUP_PIXELS: usize = 256;

/// An input row under a tap row, and the gradient row of the outputs there.
type RowPair<'a> = (&'a [f32], &'a [f32]);

/// Pixels per block in the forward kernel, and input channels per block in
/// the weight gradient's: with two output blocks, 24 accumulators, which with
/// the weights and the broadcast value fit AVX-512's 32 registers.
const BLOCK: usize = 12;
/// The same with AVX2's 16 registers of 8 lanes (a block of [`LANES`] is two).
const BLOCK_AVX2: usize = 3;

/// The instruction set the kernels are compiled for, chosen at run time.
#[derive(Clone, Copy, Debug)]
enum RowKernel {
    #[cfg(target_arch = "x86_64")]
    Avx512,
    #[cfg(target_arch = "x86_64")]
    Avx2,
    Portable,
}

impl RowKernel {
    fn detect() -> Self {
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx512f") {
                return RowKernel::Avx512;
            }
            if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
                return RowKernel::Avx2;
            }
        }
        RowKernel::Portable
    }

    fn forward_row(
        self,
        parts: &[Part],
        rows: &[[Option<&[f32]>; 3]],
        bias: &[f32],
        slope: f32,
        out: &mut [MaybeUninit<f32>],
    ) {
        match self {
            // SAFETY: the CPU has the features the function is compiled for.
            #[cfg(target_arch = "x86_64")]
            RowKernel::Avx512 => unsafe { x86::forward_row_avx512(parts, rows, bias, slope, out) },
            #[cfg(target_arch = "x86_64")]
            // SAFETY: the CPU has the features the function is compiled for.
            RowKernel::Avx2 => unsafe { x86::forward_row_avx2(parts, rows, bias, slope, out) },
            RowKernel::Portable => forward_row_body::<Portable, BLOCK_AVX2>(parts, rows, bias, slope, out),
        }
    }

    fn weight_grad_rows(self, rows: &[RowPair], in_channels: usize, ky: usize, kernel: &mut [f32]) {
        match self {
            // SAFETY: the CPU has the features the function is compiled for.
            #[cfg(target_arch = "x86_64")]
            RowKernel::Avx512 => unsafe { x86::weight_grad_rows_avx512(rows, in_channels, ky, kernel) },
            #[cfg(target_arch = "x86_64")]
            // SAFETY: the CPU has the features the function is compiled for.
            RowKernel::Avx2 => unsafe { x86::weight_grad_rows_avx2(rows, in_channels, ky, kernel) },
            RowKernel::Portable => weight_grad_rows_body::<Portable, BLOCK_AVX2>(rows, in_channels, ky, kernel),
        }
    }
}

/// [`LANES`] f32 values in registers, as the instruction set holds them.
trait Vector: Copy {
    fn splat(value: f32) -> Self;
    /// # Safety
    /// `source` points at [`LANES`] readable values.
    unsafe fn load(source: *const f32) -> Self;
    /// # Safety
    /// `target` points at [`LANES`] writable values.
    unsafe fn store(self, target: *mut f32);
    /// self b + c, rounded once where the instruction set fuses it.
    fn multiply_add(self, b: Self, c: Self) -> Self;
    fn add(self, b: Self) -> Self;
    /// max(self, slope self): leaky ReLU for slope < 1, the identity for 1.
    fn leaky(self, slope: f32) -> Self;
}

/// The vector type of machines without AVX2: plain arrays, for the compiler
/// to vectorise as it can.
#[derive(Clone, Copy)]
struct Portable([f32; LANES]);

impl Vector for Portable {
    fn splat(value: f32) -> Self {
        Portable([value; LANES])
    }
    unsafe fn load(source: *const f32) -> Self {
        // SAFETY: as the caller promises.
        Portable(unsafe { std::ptr::read_unaligned(source as *const [f32; LANES]) })
    }
    unsafe fn store(self, target: *mut f32) {
        // SAFETY: as the caller promises.
        unsafe { std::ptr::write_unaligned(target as *mut [f32; LANES], self.0) }
    }
    fn multiply_add(self, b: Self, c: Self) -> Self {
        Portable(std::array::from_fn(|lane| self.0[lane] * b.0[lane] + c.0[lane]))
    }
    fn add(self, b: Self) -> Self {
        Portable(std::array::from_fn(|lane| self.0[lane] + b.0[lane]))
    }
    fn leaky(self, slope: f32) -> Self {
        Portable(self.0.map(|v| v.max(slope * v)))
    }
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    use std::arch::x86_64::*;

    use super::*;

    #[target_feature(enable = "avx512f,fma")]
    pub(super) fn forward_row_avx512(
        parts: &[Part],
        rows: &[[Option<&[f32]>; 3]],
        bias: &[f32],
        slope: f32,
        out: &mut [MaybeUninit<f32>],
    ) {
        forward_row_body::<Avx512, BLOCK>(parts, rows, bias, slope, out)
    }

    #[target_feature(enable = "avx2,fma")]
    pub(super) fn forward_row_avx2(
        parts: &[Part],
        rows: &[[Option<&[f32]>; 3]],
        bias: &[f32],
        slope: f32,
        out: &mut [MaybeUninit<f32>],
    ) {
        forward_row_body::<Avx2, BLOCK_AVX2>(parts, rows, bias, slope, out)
    }

    #[target_feature(enable = "avx512f,fma")]
    pub(super) fn weight_grad_rows_avx512(rows: &[RowPair], in_channels: usize, ky: usize, kernel: &mut [f32]) {
        weight_grad_rows_body::<Avx512, BLOCK>(rows, in_channels, ky, kernel)
    }

    #[target_feature(enable = "avx2,fma")]
    pub(super) fn weight_grad_rows_avx2(rows: &[RowPair], in_channels: usize, ky: usize, kernel: &mut [f32]) {
        weight_grad_rows_body::<Avx2, BLOCK_AVX2>(rows, in_channels, ky, kernel)
    }

    /// One AVX-512 register.
    #[derive(Clone, Copy)]
    pub(super) struct Avx512(__m512);

    // The methods run only inside the functions above, compiled with the
    // features the intrinsics need, into which they are inlined.
    impl Vector for Avx512 {
        #[inline(always)]
        fn splat(value: f32) -> Self {
            // SAFETY: see above.
            Avx512(unsafe { _mm512_set1_ps(value) })
        }
        #[inline(always)]
        unsafe fn load(source: *const f32) -> Self {
            // SAFETY: as the caller promises, on a CPU with AVX-512 (above).
            Avx512(unsafe { _mm512_loadu_ps(source) })
        }
        #[inline(always)]
        unsafe fn store(self, target: *mut f32) {
            // SAFETY: as the caller promises, on a CPU with AVX-512 (above).
            unsafe { _mm512_storeu_ps(target, self.0) }
        }
        #[inline(always)]
        fn multiply_add(self, b: Self, c: Self) -> Self {
            // SAFETY: see above.
            Avx512(unsafe { _mm512_fmadd_ps(self.0, b.0, c.0) })
        }
        #[inline(always)]
        fn add(self, b: Self) -> Self {
            // SAFETY: see above.
            Avx512(unsafe { _mm512_add_ps(self.0, b.0) })
        }
        #[inline(always)]
        fn leaky(self, slope: f32) -> Self {
            // SAFETY: see above.
            Avx512(unsafe { _mm512_max_ps(self.0, _mm512_mul_ps(self.0, _mm512_set1_ps(slope))) })
        }
    }

    /// Two AVX2 registers.
    #[derive(Clone, Copy)]
    pub(super) struct Avx2(__m256, __m256);

    impl Vector for Avx2 {
        #[inline(always)]
        fn splat(value: f32) -> Self {
            // SAFETY: see `Avx512`.
            unsafe { Avx2(_mm256_set1_ps(value), _mm256_set1_ps(value)) }
        }
        #[inline(always)]
        unsafe fn load(source: *const f32) -> Self {
            // SAFETY: as the caller promises, on a CPU with AVX2 (above).
            unsafe { Avx2(_mm256_loadu_ps(source), _mm256_loadu_ps(source.add(8))) }
        }
        #[inline(always)]
        unsafe fn store(self, target: *mut f32) {
            // SAFETY: as the caller promises, on a CPU with AVX2 (above).
            unsafe {
                _mm256_storeu_ps(target, self.0);
                _mm256_storeu_ps(target.add(8), self.1);
            }
        }
        #[inline(always)]
        fn multiply_add(self, b: Self, c: Self) -> Self {
            // SAFETY: see `Avx512`.
            unsafe { Avx2(_mm256_fmadd_ps(self.0, b.0, c.0), _mm256_fmadd_ps(self.1, b.1, c.1)) }
        }
        #[inline(always)]
        fn add(self, b: Self) -> Self {
            // SAFETY: see `Avx512`.
            unsafe { Avx2(_mm256_add_ps(self.0, b.0), _mm256_add_ps(self.1, b.1)) }
        }
        #[inline(always)]
        fn leaky(self, slope: f32) -> Self {
            // SAFETY: see `Avx512`.
            unsafe {
                let s = _mm256_set1_ps(slope);
                Avx2(_mm256_max_ps(self.0, _mm256_mul_ps(self.0, s)), _mm256_max_ps(self.1, _mm256_mul_ps(self.1, s)))
            }
        }
    }
}

/// Calls `$call::<..., N, ...>` for the run-time length `$len` in 1..=12.
macro_rules! with_len {
    ($len:expr, $call:ident :: <[$($pre:ty),*], N $(, $rest:tt)*> ($($arg:expr),*)) => {
        match $len {
            1 => $call::<$($pre,)* 1 $(, $rest)*>($($arg),*),
            2 => $call::<$($pre,)* 2 $(, $rest)*>($($arg),*),
            3 => $call::<$($pre,)* 3 $(, $rest)*>($($arg),*),
            4 => $call::<$($pre,)* 4 $(, $rest)*>($($arg),*),
            5 => $call::<$($pre,)* 5 $(, $rest)*>($($arg),*),
            6 => $call::<$($pre,)* 6 $(, $rest)*>($($arg),*),
            7 => $call::<$($pre,)* 7 $(, $rest)*>($($arg),*),
            8 => $call::<$($pre,)* 8 $(, $rest)*>($($arg),*),
            9 => $call::<$($pre,)* 9 $(, $rest)*>($($arg),*),
            10 => $call::<$($pre,)* 10 $(, $rest)*>($($arg),*),
            11 => $call::<$($pre,)* 11 $(, $rest)*>($($arg),*),
            12 => $call::<$($pre,)* 12 $(, $rest)*>($($arg),*),
            other => unreachable!("block length {other} outside 1..=12"),
        }
    };
}

#[inline(always)]
fn forward_row_body<V: Vector, const BLOCK: usize>(
    parts: &[Part],
    rows: &[[Option<&[f32]>; 3]],
    bias: &[f32],
    slope: f32,
    out: &mut [MaybeUninit<f32>],
) {
    let out_channels = bias.len();
    let width = parts[0].image.width;
    let blocks = parts[0].weights.padded_out / LANES;
    let mut padded_bias = bias.to_vec();
    padded_bias.resize(blocks * LANES, 0.0);
    for first_block in (0..blocks).step_by(2) {
        let channel = first_block * LANES;
        let target = OutputBlock { out: &mut *out, out_channels, channel, slope };
        let bias = &padded_bias[channel..];
        for start in (0..width).step_by(BLOCK) {
            let target = OutputBlock { out: &mut *target.out, ..target };
            let len = BLOCK.min(width - start);
            if blocks - first_block >= 2 {
                with_len!(len, forward_block::<[V], N, 2>(parts, rows, bias, start, target))
            } else {
                with_len!(len, forward_block::<[V], N, 1>(parts, rows, bias, start, target))
            }
        }
    }
}

/// Where a block's outputs go: `out` is one image row [W, C_out], the block's
/// channels start at `channel`.
struct OutputBlock<'a> {
    out: &'a mut [MaybeUninit<f32>],
    out_channels: usize,
    channel: usize,
    slope: f32,
}

/// The outputs of pixels `start..start + PIXELS` of a row for PAIR blocks of
/// output channels; `rows` are the parts' [`PaddedRows`] under the three tap
/// rows.
#[inline(always)]
fn forward_block<V: Vector, const PIXELS: usize, const PAIR: usize>(
    parts: &[Part],
    rows: &[[Option<&[f32]>; 3]],
    bias: &[f32],
    start: usize,
    target: OutputBlock,
) {
    let channel = target.channel;
    // SAFETY: `bias` holds the padded bias from the block's first channel on,
    // PAIR whole blocks at least.
    let initial: [V; PAIR] = std::array::from_fn(|j| unsafe { V::load(bias[j * LANES..][..LANES].as_ptr()) });
    let mut sums: [[V; PAIR]; PIXELS] = [initial; PIXELS];
    for (part, part_rows) in parts.iter().zip(rows) {
        let in_channels = part.image.channels;
        let padded_out = part.weights.padded_out;
        for (ky, row) in part_rows.iter().enumerate() {
            let Some(row) = row else { continue };
            // Padded pixels start..start + PIXELS + 2: the block's pixels and
            // their neighbours.
            let pixels = &row[start * in_channels..][..(PIXELS + 2) * in_channels];
            for kx in 0..3 {
                let tap =
                    &part.weights.values()[(ky * 3 + kx) * in_channels * padded_out..][..in_channels * padded_out];
                for i in 0..in_channels {
                    // SAFETY: channel + PAIR blocks lie inside the padded
                    // output channels of input channel i's weights, and
                    // pixel p + kx < PIXELS + 2 of channel i inside `pixels`.
                    unsafe {
                        let weights = tap.as_ptr().add(i * padded_out + channel);
                        let w: [V; PAIR] = std::array::from_fn(|j| V::load(weights.add(j * LANES)));
                        let inputs = pixels.as_ptr().add(kx * in_channels + i);
                        for (p, sum) in sums.iter_mut().enumerate() {
                            let value = V::splat(*inputs.add(p * in_channels));
                            for j in 0..PAIR {
                                sum[j] = value.multiply_add(w[j], sum[j]);
                            }
                        }
                    }
                }
            }
        }
    }
    let OutputBlock { out, out_channels, slope, .. } = target;
    let channels = (out_channels - channel).min(PAIR * LANES);
    for (p, sum) in sums.iter().enumerate() {
        let pixel = &mut out[(start + p) * out_channels + channel..][..channels];
        for (j, value) in sum.iter().enumerate() {
            let value = value.leaky(slope);
            let lanes = channels.saturating_sub(j * LANES).min(LANES);
            if lanes == LANES {
                // SAFETY: the block's LANES channels lie inside `pixel`.
                unsafe { value.store(pixel[j * LANES..].as_mut_ptr().cast()) };
            } else {
                let mut spill = [0.0f32; LANES];
                // SAFETY: `spill` holds LANES values.
                unsafe { value.store(spill.as_mut_ptr()) };
                for (target, &v) in pixel[j * LANES..][..lanes].iter_mut().zip(&spill) {
                    target.write(v);
                }
            }
        }
    }
}

/// Adds to `kernel` ([tap, input channel, padded output channel]) the
/// products of tap row `ky` summed over the pixels of `rows`.
#[inline(always)]
fn weight_grad_rows_body<V: Vector, const BLOCK: usize>(
    rows: &[RowPair],
    in_channels: usize,
    ky: usize,
    kernel: &mut [f32],
) {
    let padded_out = kernel.len() / (9 * in_channels);
    let width = rows[0].1.len() / padded_out;
    let blocks = padded_out / LANES;
    for kx in 0..3 {
        // Output pixels whose input pixel x + kx - 1 lies in the row.
        let pixels = usize::from(kx == 0)..width - usize::from(kx == 2).min(width);
        if pixels.is_empty() {
            continue;
        }
        for first_input in (0..in_channels).step_by(BLOCK) {
            let inputs = BLOCK.min(in_channels - first_input);
            for first_block in (0..blocks).step_by(2) {
                let at = WeightGradBlock {
                    tap: ky * 3 + kx,
                    first_input,
                    channel: first_block * LANES,
                    kx,
                    pixels: pixels.clone(),
                };
                let shape = (in_channels, padded_out);
                if blocks - first_block >= 2 {
                    with_len!(inputs, weight_grad_block::<[V], N, 2>(rows, shape, &at, kernel))
                } else {
                    with_len!(inputs, weight_grad_block::<[V], N, 1>(rows, shape, &at, kernel))
                }
            }
        }
    }
}

struct WeightGradBlock {
    tap: usize,
    first_input: usize,
    channel: usize,
    kx: usize,
    pixels: std::ops::Range<usize>,
}

#[inline(always)]
fn weight_grad_block<V: Vector, const INPUTS: usize, const PAIR: usize>(
    rows: &[RowPair],
    (in_channels, padded_out): (usize, usize),
    at: &WeightGradBlock,
    kernel: &mut [f32],
) {
    let mut sums = [[V::splat(0.0); PAIR]; INPUTS];
    let (first, count) = (at.pixels.start, at.pixels.len());
    for &(x_row, grad_row) in rows {
        let grad = &grad_row[first * padded_out..][..count * padded_out];
        let source = &x_row[(first + at.kx - 1) * in_channels..][..(count - 1) * in_channels + at.first_input + INPUTS];
        for x in 0..count {
            // SAFETY: the block's PAIR blocks of channels lie inside pixel x
            // of `grad`, and its INPUTS input channels inside pixel x of
            // `source`.
            unsafe {
                let g_pixel = grad.as_ptr().add(x * padded_out + at.channel);
                let g: [V; PAIR] = std::array::from_fn(|j| V::load(g_pixel.add(j * LANES)));
                let inputs = source.as_ptr().add(x * in_channels + at.first_input);
                for (i, sum) in sums.iter_mut().enumerate() {
                    let value = V::splat(*inputs.add(i));
                    for j in 0..PAIR {
                        sum[j] = value.multiply_add(g[j], sum[j]);
                    }
                }
            }
        }
    }
    for (i, sum) in sums.iter().enumerate() {
        let row = &mut kernel[(at.tap * in_channels + at.first_input + i) * padded_out + at.channel..][..PAIR * LANES];
        for (j, block) in sum.iter().enumerate() {
            // SAFETY: block j's LANES values lie inside `row`.
            unsafe {
                let target = row.as_mut_ptr().add(j * LANES);
                V::load(target).add(*block).store(target);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Values in [-1, 1] that differ from element to element.
    fn values(count: usize, seed: u64) -> Vec<f32> {
        (0..count).map(|i| ((i * 7919 + seed as usize * 104729) as f32 * 0.37).sin()).collect()
    }

    /// The output and weight gradient of a convolution whose shape exercises
    /// every block case (a partial pixel block, a single output block after
    /// the pairs, a partial input-channel block), on one instruction set.
    fn convolution(row_kernel: RowKernel) -> (Vec<f32>, Vec<f32>) {
        let dims = [2, 7, 29, 13];
        let out_channels = 37;
        let x = values(dims.iter().product(), 1);
        let weight = values(out_channels * 13 * 9, 2);
        let bias = values(out_channels, 3);
        let grad = values(2 * 7 * 29 * out_channels, 4);
        let weights = PackedWeights::new(&weight, out_channels, 13);
        let y = forward_with(row_kernel, &[Part { image: Image::new(&x, dims), weights: &weights }], &bias, 0.01);
        (y, weight_grad_with(row_kernel, Image::new(&x, dims), &grad, out_channels))
    }

    #[test]
    fn every_instruction_set_gives_the_same_sums() {
        let portable = convolution(RowKernel::Portable);
        #[cfg(target_arch = "x86_64")]
        {
            // AVX2 and AVX-512 both fuse their multiply-adds and sum in the
            // same order: the same bits.
            let mut fused = Vec::new();
            if std::arch::is_x86_feature_detected!("avx512f") {
                fused.push((RowKernel::Avx512, convolution(RowKernel::Avx512)));
            }
            if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
                fused.push((RowKernel::Avx2, convolution(RowKernel::Avx2)));
            }
            if fused.len() < 2 {
                testing::skip_lacking(testing::AVX512, "the AVX2/AVX-512 comparison: this CPU lacks one of them");
            }
            for pair in fused.windows(2) {
                assert!(pair[0].1 == pair[1].1, "{:?} and {:?} differ", pair[0].0, pair[1].0);
            }
            // Without fusion each product is rounded once more.
            for (kernel, (y, weight_grad)) in &fused {
                for (a, b) in y.iter().chain(weight_grad).zip(portable.0.iter().chain(&portable.1)) {
                    assert!((a - b).abs() <= 1e-5 * b.abs().max(1.0), "{kernel:?}: {a} against portable {b}");
                }
            }
        }
        assert_eq!(portable.0.len(), 2 * 7 * 29 * 37);
    }
}
