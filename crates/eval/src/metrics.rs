//! Image metrics as the study defines them, on RGB after Reinhard tonemapping
//! T(v) = (v / (v + 1))^(1/2.2), clipped to [0, 1].

/// An RGB image, row-major, values as given (linear radiance or tonemapped).
#[derive(Clone, Debug, PartialEq)]
pub struct Image {
    pub width: usize,
    pub height: usize,
    pub rgb: Vec<[f32; 3]>,
}

pub fn reinhard(v: f32) -> f32 {
    let v = v.max(0.0);
    (v / (v + 1.0)).powf(1.0 / 2.2).clamp(0.0, 1.0)
}

impl Image {
    pub fn tonemapped(&self) -> Image {
        Image { rgb: self.rgb.iter().map(|c| c.map(reinhard)).collect(), ..*self }
    }

    fn channel(&self, c: usize) -> Vec<f64> {
        self.rgb.iter().map(|p| p[c] as f64).collect()
    }
}

/// Mean squared error over all pixels and channels.
pub fn mse(a: &Image, b: &Image) -> f64 {
    let sum: f64 =
        a.rgb.iter().zip(&b.rgb).flat_map(|(x, y)| (0..3).map(move |c| (x[c] as f64 - y[c] as f64).powi(2))).sum();
    sum / (3 * a.rgb.len()) as f64
}

/// 10 log10(1 / MSE): infinite for identical images.
pub fn psnr_from_mse(mse: f64) -> f64 {
    if mse == 0.0 { f64::INFINITY } else { 10.0 * (1.0 / mse).log10() }
}

const C1: f64 = 0.01 * 0.01;
const C2: f64 = 0.03 * 0.03;

fn ssim_formula(mean_x: f64, mean_y: f64, var_x: f64, var_y: f64, cov: f64) -> f64 {
    ((2.0 * mean_x * mean_y + C1) * (2.0 * cov + C2))
        / ((mean_x * mean_x + mean_y * mean_y + C1) * (var_x + var_y + C2))
}

/// The study's SSIM: one window over the whole image (population statistics),
/// per channel, averaged over R, G, B.
pub fn ssim_global(a: &Image, b: &Image) -> f64 {
    (0..3)
        .map(|c| {
            let (x, y) = (a.channel(c), b.channel(c));
            let n = x.len() as f64;
            let (mx, my) = (x.iter().sum::<f64>() / n, y.iter().sum::<f64>() / n);
            let vx = x.iter().map(|v| (v - mx).powi(2)).sum::<f64>() / n;
            let vy = y.iter().map(|v| (v - my).powi(2)).sum::<f64>() / n;
            let cov = x.iter().zip(&y).map(|(p, q)| (p - mx) * (q - my)).sum::<f64>() / n;
            ssim_formula(mx, my, vx, vy, cov)
        })
        .sum::<f64>()
        / 3.0
}

/// Gaussian weights of radius 5 (sigma 1.5, truncated at 3.5 sigma as
/// scikit-image and scipy do), normalised to sum 1.
fn gaussian_window() -> [f64; 11] {
    let weights: [f64; 11] = std::array::from_fn(|i| (-0.5 * ((i as f64 - 5.0) / 1.5).powi(2)).exp());
    let sum: f64 = weights.iter().sum();
    weights.map(|w| w / sum)
}

const RADIUS: usize = 5;

/// Separable Gaussian filter evaluated where the whole 11x11 window fits;
/// returns the (height - 10) x (width - 10) interior.
fn filter(values: &[f64], width: usize, height: usize) -> Vec<f64> {
    let window = gaussian_window();
    let inner_width = width - 2 * RADIUS;
    let mut rows = vec![0.0; height * inner_width];
    for y in 0..height {
        for x in 0..inner_width {
            rows[y * inner_width + x] = (0..11).map(|k| window[k] * values[y * width + x + k]).sum();
        }
    }
    let inner_height = height - 2 * RADIUS;
    let mut out = vec![0.0; inner_height * inner_width];
    for y in 0..inner_height {
        for x in 0..inner_width {
            out[y * inner_width + x] = (0..11).map(|k| window[k] * rows[(y + k) * inner_width + x]).sum();
        }
    }
    out
}

/// SSIM as Wang et al. 2004 and scikit-image compute it: 11x11 Gaussian
/// window (sigma 1.5), population covariances, data range 1, the mean over
/// pixels at least 5 from the border, per channel, averaged. `None` for
/// images smaller than the window.
pub fn ssim_windowed(a: &Image, b: &Image) -> Option<f64> {
    let (width, height) = (a.width, a.height);
    if width < 2 * RADIUS + 1 || height < 2 * RADIUS + 1 {
        return None;
    }
    let total: f64 = (0..3)
        .map(|c| {
            let (x, y) = (a.channel(c), b.channel(c));
            let product = |p: &[f64], q: &[f64]| p.iter().zip(q).map(|(u, v)| u * v).collect::<Vec<f64>>();
            let (mx, my) = (filter(&x, width, height), filter(&y, width, height));
            let (xx, yy, xy) = (
                filter(&product(&x, &x), width, height),
                filter(&product(&y, &y), width, height),
                filter(&product(&x, &y), width, height),
            );
            let values: Vec<f64> = (0..mx.len())
                .map(|i| {
                    ssim_formula(mx[i], my[i], xx[i] - mx[i] * mx[i], yy[i] - my[i] * my[i], xy[i] - mx[i] * my[i])
                })
                .collect();
            values.iter().sum::<f64>() / values.len() as f64
        })
        .sum();
    Some(total / 3.0)
}

/// The study's metrics of one image against its reference, after tonemapping.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Scores {
    pub mse: f64,
    pub psnr: f64,
    pub rmse: f64,
    pub ssim: Option<f64>,
    pub ssim_global: f64,
}

pub fn score(image: &Image, reference: &Image) -> Scores {
    let (a, b) = (image.tonemapped(), reference.tonemapped());
    let mse = mse(&a, &b);
    Scores {
        mse,
        psnr: psnr_from_mse(mse),
        rmse: mse.sqrt(),
        ssim: ssim_windowed(&a, &b),
        ssim_global: ssim_global(&a, &b),
    }
}

/// PSNR of consecutive-frame differences of tonemapped sequences ("tPSNR"):
/// from the MSE between (out[t] - out[t-1]) and (ref[t] - ref[t-1]) over all
/// pairs. Frames are added one at a time, so a sequence is never held whole.
#[derive(Default)]
pub struct TemporalError {
    previous: Option<(Image, Image)>,
    sum: f64,
    count: usize,
}

impl TemporalError {
    pub fn add(&mut self, output: &Image, reference: &Image) {
        let (out, refs) = (output.tonemapped(), reference.tonemapped());
        if let Some((previous_out, previous_ref)) = &self.previous {
            for i in 0..out.rgb.len() {
                for c in 0..3 {
                    let d_out = out.rgb[i][c] as f64 - previous_out.rgb[i][c] as f64;
                    let d_ref = refs.rgb[i][c] as f64 - previous_ref.rgb[i][c] as f64;
                    self.sum += (d_out - d_ref).powi(2);
                    self.count += 1;
                }
            }
        }
        self.previous = Some((out, refs));
    }

    /// `None` until two frames have been added.
    pub fn psnr(&self) -> Option<f64> {
        (self.count > 0).then(|| psnr_from_mse(self.sum / self.count as f64))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn gray(width: usize, height: usize, values: &[f32]) -> Image {
        Image { width, height, rgb: values.iter().map(|&v| [v; 3]).collect() }
    }

    #[test]
    fn reinhard_matches_its_formula_at_known_points() {
        assert_eq!(reinhard(0.0), 0.0);
        assert!((reinhard(1.0) - 0.5f32.powf(1.0 / 2.2)).abs() < 1e-7);
        assert!((reinhard(3.0) - 0.75f32.powf(1.0 / 2.2)).abs() < 1e-7);
        assert!(reinhard(1e30) <= 1.0 && reinhard(-2.0) == 0.0);
    }

    #[test]
    fn psnr_and_rmse_by_hand() {
        // Two 2x1 images (already in [0, 1]) differing by 0.125 and 0.25 in every
        // channel: MSE = (0.015625 + 0.0625) / 2 = 0.0390625, PSNR = 10 log10(25.6).
        let a = gray(2, 1, &[0.25, 0.5]);
        let b = gray(2, 1, &[0.375, 0.75]);
        let mse = mse(&a, &b);
        assert_eq!(mse, 0.0390625);
        assert!((psnr_from_mse(mse) - 14.082_399_653_118_497).abs() < 1e-9);
        assert_eq!(psnr_from_mse(0.0), f64::INFINITY);
    }

    #[test]
    fn global_ssim_by_hand() {
        // x = [0, 1], y = [0, 0.5]: means 0.5 and 0.25, variances 0.25 and 0.0625,
        // covariance 0.125. SSIM = ((2*0.5*0.25 + C1)(2*0.125 + C2)) / ((0.25 + 0.0625 + C1)(0.25 + 0.0625 + C2)).
        let x = gray(2, 1, &[0.0, 1.0]);
        let y = gray(2, 1, &[0.0, 0.5]);
        let expected = ((0.25 + C1) * (0.25 + C2)) / ((0.3125 + C1) * (0.3125 + C2));
        assert!((ssim_global(&x, &y) - expected).abs() < 1e-12);
        assert!((ssim_global(&x, &x) - 1.0).abs() < 1e-12);
    }

    #[test]
    fn windowed_ssim_of_constant_images_by_hand() {
        // Constant images a and b: every window has zero variance, so SSIM is
        // (2ab + C1) / (a^2 + b^2 + C1) everywhere.
        let (a, b) = (0.4f32, 0.6f32);
        let x = gray(16, 12, &[a; 16 * 12]);
        let y = gray(16, 12, &[b; 16 * 12]);
        let (a, b) = (a as f64, b as f64);
        let expected = (2.0 * a * b + C1) / (a * a + b * b + C1);
        assert!((ssim_windowed(&x, &y).unwrap() - expected).abs() < 1e-6);
        assert!((ssim_windowed(&x, &x).unwrap() - 1.0).abs() < 1e-12);
        assert_eq!(ssim_windowed(&gray(10, 10, &[0.5; 100]), &gray(10, 10, &[0.5; 100])), None);
    }

    #[test]
    fn gaussian_window_is_normalised_and_symmetric() {
        let window = gaussian_window();
        assert!((window.iter().sum::<f64>() - 1.0).abs() < 1e-12);
        for k in 0..5 {
            assert_eq!(window[k], window[10 - k]);
        }
        assert!(window[5] > window[4]);
    }

    #[test]
    fn temporal_psnr_sees_flicker_that_per_frame_scores_do_not() {
        // Output alternating 0.5 +- 0.1 against a still reference: every frame
        // has the same PSNR, but its frame differences are 0.2 against 0.
        let reference: Vec<Image> = (0..4).map(|_| gray(4, 4, &[0.5; 16])).collect();
        let still_tonemapped = reinhard(0.5) as f64;
        let output: Vec<Image> = (0..4).map(|t| gray(4, 4, &[if t % 2 == 0 { 0.4 } else { 0.6 }; 16])).collect();
        let difference = reinhard(0.6) as f64 - reinhard(0.4) as f64;
        let expected = psnr_from_mse(difference * difference);
        let temporal = |output: &[Image]| {
            let mut error = TemporalError::default();
            for (out, refs) in output.iter().zip(&reference) {
                error.add(out, refs);
            }
            error.psnr()
        };
        assert!((temporal(&output).unwrap() - expected).abs() < 1e-6);
        assert_eq!(temporal(&reference), Some(f64::INFINITY));
        assert_eq!(temporal(&reference[..1]), None);
        assert!(still_tonemapped > 0.0);
    }
}
