//! The histogram figure of a data set's colour values (as the study's Figures
//! 9-12): counts on a log scale against the value on a log scale.

use std::path::Path;
use std::sync::Once;

use plotters::prelude::*;

use crate::DatasetError;
use crate::stats::{ColorStatistics, Histogram};

pub const FONT: &str = "sppkit-sans";

/// plotters draws text only with a registered font; DejaVu Sans ships in `assets/`.
pub fn register_font() {
    static REGISTER: Once = Once::new();
    REGISTER.call_once(|| {
        let bytes = include_bytes!("../../../assets/fonts/DejaVuSans.ttf");
        if plotters::style::register_font(FONT, FontStyle::Normal, bytes).is_err() {
            unreachable!("the shipped DejaVu Sans is a valid font");
        }
    });
}

/// Bins merged per plotted point: 1000 bins per decade are more than a figure shows.
const MERGE: usize = 20;

/// Writes a PNG of the histogram: log10 of the value against log10 of the count.
pub fn histogram_png(stats: &ColorStatistics, title: &str, path: &Path) -> Result<(), DatasetError> {
    register_font();
    let points: Vec<(f64, f64)> = stats
        .histogram
        .counts
        .chunks(MERGE)
        .enumerate()
        .filter_map(|(index, chunk)| {
            let count: u64 = chunk.iter().sum();
            let centre = (Histogram::edge(index * MERGE) * Histogram::edge((index + 1) * MERGE)).sqrt();
            (count > 0).then(|| (centre.log10(), (count as f64).log10()))
        })
        .collect();
    let (x_min, x_max) =
        points.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), (x, _)| (lo.min(*x), hi.max(*x)));
    let y_max = points.iter().map(|(_, y)| *y).fold(1.0, f64::max);
    let (x_min, x_max) = if points.is_empty() { (-1.0, 1.0) } else { (x_min.floor(), x_max.ceil()) };

    let staged = files::StagedFile::new(path)?;
    let draw = || -> Result<(), Box<dyn std::error::Error>> {
        let root = BitMapBackend::new(staged.path(), (720, 420)).into_drawing_area();
        root.fill(&WHITE)?;
        let mut chart = ChartBuilder::on(&root)
            .caption(title, (FONT, 18))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(56)
            .build_cartesian_2d(x_min..x_max, 0.0..y_max.ceil())?;
        chart.configure_mesh().x_desc("log10 colour value").y_desc("log10 count").label_style((FONT, 13)).draw()?;
        chart.draw_series(LineSeries::new(points.iter().copied(), &BLUE))?;
        root.present()?;
        Ok(())
    };
    draw().map_err(|err| DatasetError::invalid(path, format!("cannot draw the histogram: {err}")))?;
    Ok(staged.commit()?)
}
