//! `sppkit report`: the study's tables, figures and findings for a set of
//! results, from the files the other stages wrote, each read through its
//! writer's own typed reader (`eval::Evaluation`, `denoise::model_dir::read_curves`,
//! `dataset::stats::Table`). It writes `report.md` beside its PNG figures,
//! and `report.html` with the same content and the figures embedded, so that
//! it can be mailed or opened anywhere.

mod document;
mod findings;

use std::path::{Path, PathBuf};

use denoise::model_dir::{EpochRecord, read_curves};
use document::{Block, Document};
use eval::metrics::reinhard;
use eval::{Evaluation, Image, read_exr_rgb};
use plotters::prelude::*;
use serde::Deserialize;

pub use findings::findings;

/// Every failure names the file it comes from.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    #[error("{}: {message}", path.display())]
    Invalid { path: PathBuf, message: String },
    #[error(transparent)]
    Eval(#[from] eval::EvalError),
    #[error(transparent)]
    Dataset(#[from] dataset::DatasetError),
    #[error(transparent)]
    Denoise(#[from] denoise::DenoiseError),
    #[error(transparent)]
    Files(#[from] files::Error),
}

fn invalid(path: &Path, message: impl Into<String>) -> ReportError {
    ReportError::Invalid { path: path.to_path_buf(), message: message.into() }
}

/// A model's scores as the study printed them (Table 2).
#[derive(Clone, Copy, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StudyScores {
    pub psnr: f64,
    pub rmse: f64,
    pub ssim: f64,
}

/// One row of Table 2: the noisy input or a model.
#[derive(Clone, Debug)]
pub struct Entry {
    pub name: String,
    pub label: String,
    /// What `sppkit eval` wrote for it.
    pub evaluation: PathBuf,
    /// A model's `curves.csv`.
    pub curves: Option<PathBuf>,
    /// A model's output frames on the validation set.
    pub denoised: Option<PathBuf>,
    pub study: Option<StudyScores>,
}

pub struct ReportInput {
    pub title: String,
    pub description: String,
    /// What `sppkit dataset stats --out` wrote: stats.csv and histogram PNGs.
    pub table1_dir: PathBuf,
    /// The noisy input first, then the models.
    pub entries: Vec<Entry>,
    /// Titles and model names of the curve figures.
    pub figures: Vec<(String, Vec<String>)>,
    pub validation_input: PathBuf,
    pub validation_target: PathBuf,
    pub figure_frame: usize,
    /// [x, y, size] of the square crop shown for every model.
    pub figure_crop: [usize; 3],
    /// Sentences saying whether each of the study's findings holds here.
    pub findings: Vec<String>,
    /// Printed under Table 2 (e.g. why a row is absent).
    pub table_notes: Vec<String>,
}

/// One point of a training curve: an epoch's validation scores.
#[derive(Clone, Copy, Debug, PartialEq)]
struct CurvePoint {
    epoch: f64,
    psnr: f64,
    rmse: f64,
    ssim: f64,
}

/// The epochs of `curves.csv` that were validated, as curve points.
fn curve_points(records: &[EpochRecord]) -> Vec<CurvePoint> {
    records
        .iter()
        .filter_map(|record| {
            let scores = record.validation?;
            Some(CurvePoint {
                epoch: f64::from(record.epoch),
                psnr: scores.psnr,
                rmse: scores.rmse,
                ssim: scores.ssim_global,
            })
        })
        .collect()
}

fn fmt(value: f64, digits: usize) -> String {
    if value.is_infinite() { "inf".into() } else { format!("{value:.digits$}") }
}

fn optional(value: Option<f64>, digits: usize) -> String {
    value.map_or("–".into(), |v| fmt(v, digits))
}

/// Writes the report into `out`; returns the path of report.md.
pub fn write(input: &ReportInput, out: &Path) -> Result<PathBuf, ReportError> {
    std::fs::create_dir_all(out).map_err(|err| invalid(out, err.to_string()))?;
    let mut document =
        Document { title: input.title.clone(), description: input.description.clone(), blocks: Vec::new() };
    table2(input, &mut document)?;
    if !input.findings.is_empty() {
        document.section("The study's findings, here", "");
        document.blocks.push(Block::Lines(input.findings.clone()));
    }
    let histograms = table1(input, out, &mut document)?;
    curves(input, out, &mut document)?;
    document.section("Histograms", "The study's Figures 9-12: how many colour values fall at each magnitude.");
    document.blocks.extend(histograms.into_iter().map(|(file, caption)| Block::Figure { file, caption }));
    document.section(
        "Reconstructions",
        &format!(
            "Frame {} of the validation sequence, crop {}x{} at ({}, {}), tonemapped (the study's Figure 18).",
            input.figure_frame, input.figure_crop[2], input.figure_crop[2], input.figure_crop[0], input.figure_crop[1]
        ),
    );
    document.blocks.push(Block::Strip(crop_strip(input, out)?));

    let md_path = out.join("report.md");
    files::write(&out.join("report.html"), document.html(out)?.as_bytes())?;
    files::write(&md_path, document.markdown().as_bytes())?;
    Ok(md_path)
}

/// Table 2 first: it is what the study concludes from. Entries not yet
/// evaluated are listed, not fatal: a report can be made mid-way.
fn table2(input: &ReportInput, document: &mut Document) -> Result<(), ReportError> {
    let mut rows = Vec::new();
    let mut missing = Vec::new();
    for entry in &input.entries {
        if entry.evaluation.exists() {
            let evaluation = Evaluation::read(&entry.evaluation)?;
            let s = &evaluation.mean;
            rows.push(vec![
                entry.label.clone(),
                fmt(s.psnr, 2),
                fmt(s.rmse, 5),
                fmt(s.ssim_global, 4),
                optional(s.ssim, 4),
                optional(evaluation.tpsnr, 2),
                optional(entry.study.map(|t| t.psnr), 2),
                optional(entry.study.map(|t| t.rmse), 5),
                optional(entry.study.map(|t| t.ssim), 4),
            ]);
        } else {
            missing.push(entry.label.as_str());
        }
    }
    let header = [
        "Model",
        "PSNR",
        "RMSE",
        "SSIM (study's, global)",
        "SSIM (windowed)",
        "tPSNR",
        "study PSNR",
        "study RMSE",
        "study SSIM",
    ];
    document.section(
        "Table 2: validation scores",
        &format!(
            "Means over the frames of {} against {}, after re-modulation by the input data set's albedo and Reinhard tonemapping. \
         The study's numbers are for San Miguel at 1024x1024 and 4000 spp; ours are for the scenes and scale of this pipeline.",
            input.validation_input.display(),
            input.validation_target.display()
        ),
    );
    document.blocks.push(Block::Table { header: header.map(String::from).to_vec(), rows });
    if !missing.is_empty() {
        document.blocks.push(Block::Paragraph(format!("Not evaluated yet: {}.", missing.join(", "))));
    }
    document.blocks.extend(input.table_notes.iter().cloned().map(Block::Paragraph));
    Ok(())
}

/// Table 1; returns the histograms it copied into `out`, with their captions.
fn table1(input: &ReportInput, out: &Path, document: &mut Document) -> Result<Vec<(String, String)>, ReportError> {
    let stats_csv = input.table1_dir.join("stats.csv");
    let mut rows = Vec::new();
    let mut histograms = Vec::new();
    for row in dataset::stats::Table::read_csv(&stats_csv)?.rows {
        let name =
            Path::new(&row.dataset).file_name().map_or(row.dataset.clone(), |n| n.to_string_lossy().into_owned());
        let mut cells = vec![name.clone(), row.spp.to_string(), row.frames.to_string()];
        cells.extend(row.values().iter().map(|v| format!("{v:.4}")));
        rows.push(cells);
        let histogram = input.table1_dir.join(format!("histogram-{name}.png"));
        if histogram.exists() {
            let file = format!("histogram-{name}.png");
            std::fs::copy(&histogram, out.join(&file)).map_err(|err| invalid(&histogram, err.to_string()))?;
            histograms.push((file, format!("Colour values of {name}")));
        }
    }
    document.section(
        "Table 1: colour statistics of the data sets",
        "Radiance of every pixel and channel of each data set's colour buffer.",
    );
    let header = ["Data set", "spp", "frames", "min", "max", "mean", "variance", "99.9th percentile"];
    document.blocks.push(Block::Table { header: header.map(String::from).to_vec(), rows });
    Ok(histograms)
}

/// The validation curves of each figure's models, drawn into `out`.
fn curves(input: &ReportInput, out: &Path, document: &mut Document) -> Result<(), ReportError> {
    document.section("Training curves", "Validation scores after each epoch (the study's Figures 14-17).");
    for (index, (title, models)) in input.figures.iter().enumerate() {
        let mut series = Vec::new();
        for name in models {
            let entry = input
                .entries
                .iter()
                .find(|e| &e.name == name)
                .ok_or_else(|| invalid(out, format!("figure {title:?}: no model {name}")))?;
            if let Some(curves) = entry.curves.as_ref().filter(|c| c.exists()) {
                series.push((entry.label.clone(), curve_points(&read_curves(curves)?)));
            }
        }
        let file = format!("curves-{}.png", index + 1);
        curves_png(&out.join(&file), title, &series)?;
        document.blocks.push(Block::Figure { file, caption: title.clone() });
    }
    Ok(())
}

const COLORS: [RGBColor; 7] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
];

/// Which score of a curve point a panel plots.
type CurveMetric = fn(&CurvePoint) -> f64;

/// Validation PSNR, RMSE and SSIM against epoch, one line per model.
fn curves_png(path: &Path, title: &str, series: &[(String, Vec<CurvePoint>)]) -> Result<(), ReportError> {
    dataset::plot::register_font();
    let font = dataset::plot::FONT;
    let staged = files::StagedFile::new(path)?;
    let draw = || -> Result<(), Box<dyn std::error::Error>> {
        let root = BitMapBackend::new(staged.path(), (1080, 380)).into_drawing_area();
        root.fill(&WHITE)?;
        let root = root.titled(title, (font, 20))?;
        let panels = root.split_evenly((1, 3));
        let metrics: [(&str, CurveMetric); 3] =
            [("PSNR (dB)", |p| p.psnr), ("RMSE", |p| p.rmse), ("SSIM (global)", |p| p.ssim)];
        for (panel, (name, value)) in panels.iter().zip(metrics) {
            let points = series.iter().flat_map(|(_, s)| s.iter());
            let (mut lo, mut hi, mut last_epoch) = (f64::INFINITY, f64::NEG_INFINITY, 1.0f64);
            for p in points {
                let v = value(p);
                if v.is_finite() {
                    lo = lo.min(v);
                    hi = hi.max(v);
                }
                last_epoch = last_epoch.max(p.epoch);
            }
            if !lo.is_finite() {
                (lo, hi) = (0.0, 1.0);
            }
            let pad = ((hi - lo) * 0.08).max(1e-6);
            let mut chart = ChartBuilder::on(panel)
                .margin(10)
                .x_label_area_size(32)
                .y_label_area_size(56)
                .build_cartesian_2d(1.0..last_epoch.max(2.0), (lo - pad)..(hi + pad))?;
            chart.configure_mesh().x_desc("epoch").y_desc(name).label_style((font, 12)).draw()?;
            for (index, (label, points)) in series.iter().enumerate() {
                let color = COLORS[index % COLORS.len()];
                chart
                    .draw_series(LineSeries::new(points.iter().map(|p| (p.epoch, value(p))), color.stroke_width(2)))?
                    .label(label.clone())
                    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], color.stroke_width(2)));
            }
            if name.starts_with("PSNR") {
                chart
                    .configure_series_labels()
                    .label_font((font, 11))
                    .background_style(WHITE.mix(0.8))
                    .border_style(BLACK)
                    .draw()?;
            }
        }
        root.present()?;
        Ok(())
    };
    draw().map_err(|err| invalid(path, format!("cannot draw the curves: {err}")))?;
    Ok(staged.commit()?)
}

/// Tonemapped crops of the noisy input, each model's output and the
/// reference, as PNGs; returns (file, caption) in that order.
fn crop_strip(input: &ReportInput, out: &Path) -> Result<Vec<(String, String)>, ReportError> {
    let noisy = dataset::Dataset::open(&input.validation_input)?;
    let reference = dataset::Dataset::open(&input.validation_target)?;
    let frame = input.figure_frame;
    if frame >= noisy.manifest.frame_count() {
        return Err(invalid(&input.validation_input, format!("has no frame index {frame} for the figure")));
    }
    let number = noisy.manifest.frames.start + frame as u32;
    let mut images =
        vec![("crop-input.png".to_string(), "Noisy input".to_string(), eval::dataset_frame(&noisy, frame)?)];
    for entry in input.entries.iter().filter(|e| e.evaluation.exists()) {
        if let Some(dir) = &entry.denoised {
            let path = dir.join(frames::file_name(number));
            images.push((format!("crop-{}.png", entry.name), entry.label.clone(), read_exr_rgb(&path)?));
        }
    }
    images.push(("crop-reference.png".into(), "Reference".into(), eval::dataset_frame(&reference, frame)?));
    let mut strip = Vec::new();
    for (file, caption, image) in images {
        crop_png(&image, input.figure_crop, &out.join(&file))?;
        strip.push((file, caption));
    }
    Ok(strip)
}

fn crop_png(image: &Image, [x, y, size]: [usize; 3], path: &Path) -> Result<(), ReportError> {
    let (x0, y0) = (x.min(image.width.saturating_sub(1)), y.min(image.height.saturating_sub(1)));
    let (w, h) = (size.min(image.width - x0), size.min(image.height - y0));
    let mut pixels = Vec::with_capacity(w * h * 3);
    for row in y0..y0 + h {
        for column in x0..x0 + w {
            let rgb = image.rgb[row * image.width + column];
            pixels.extend(rgb.map(|v| (reinhard(v) * 255.0).round() as u8));
        }
    }
    let buffer = image::RgbImage::from_raw(w as u32, h as u32, pixels).expect("sized to the crop");
    let staged = files::StagedFile::new(path)?;
    buffer.save(staged.path()).map_err(|err| invalid(path, err.to_string()))?;
    Ok(staged.commit()?)
}
