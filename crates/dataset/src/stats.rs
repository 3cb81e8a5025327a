//! The study's Table 1: statistics of colour values over all pixels and
//! channels of a data set, and their histogram.

use std::path::Path;

use crate::{Dataset, DatasetError};

/// Log-spaced bins for the histogram and the percentile: 1000 per decade over
/// [1e-8, 1e8), so a percentile is known to within 0.23% of its value.
const BINS_PER_DECADE: usize = 1000;
const LOWEST_DECADE: i32 = -8;
const DECADES: usize = 16;

#[derive(Clone, Debug, PartialEq)]
pub struct ColorStatistics {
    pub count: u64,
    pub min: f64,
    pub max: f64,
    pub mean: f64,
    /// Population variance.
    pub variance: f64,
    /// 99.9th percentile, from the log-spaced histogram.
    pub p999: f64,
    pub nonfinite: u64,
    pub histogram: Histogram,
}

/// Counts of positive values in log-spaced bins, plus values at or below zero.
#[derive(Clone, Debug, PartialEq)]
pub struct Histogram {
    pub non_positive: u64,
    /// Bin i holds values in [10^(LOWEST_DECADE + i / BINS_PER_DECADE), next edge).
    pub counts: Vec<u64>,
    /// Values below the lowest or at or above the highest edge.
    pub below: u64,
    pub above: u64,
}

impl Histogram {
    fn new() -> Self {
        Self { non_positive: 0, counts: vec![0; BINS_PER_DECADE * DECADES], below: 0, above: 0 }
    }

    fn add(&mut self, value: f64) {
        if value <= 0.0 {
            self.non_positive += 1;
            return;
        }
        let position = (value.log10() - LOWEST_DECADE as f64) * BINS_PER_DECADE as f64;
        if position < 0.0 {
            self.below += 1;
        } else if position >= self.counts.len() as f64 {
            self.above += 1;
        } else {
            self.counts[position as usize] += 1;
        }
    }

    /// Lower edge of bin `index`.
    pub fn edge(index: usize) -> f64 {
        10f64.powf(LOWEST_DECADE as f64 + index as f64 / BINS_PER_DECADE as f64)
    }

    fn total(&self) -> u64 {
        self.non_positive + self.below + self.above + self.counts.iter().sum::<u64>()
    }

    /// The value below which `fraction` of all values lie, to bin precision
    /// (the bin's geometric centre), clamped to the observed range.
    fn quantile(&self, fraction: f64, min: f64, max: f64) -> f64 {
        let rank = (fraction * self.total() as f64).ceil() as u64;
        let mut seen = self.non_positive;
        if seen >= rank {
            return min.min(0.0);
        }
        seen += self.below;
        if seen >= rank {
            return min;
        }
        for (index, count) in self.counts.iter().enumerate() {
            seen += count;
            if seen >= rank {
                return (Self::edge(index) * Self::edge(index + 1)).sqrt().clamp(min, max);
            }
        }
        max
    }
}

/// One pass over the colour array (NaN and infinities counted apart).
pub fn color_statistics(dataset: &Dataset) -> ColorStatistics {
    let color = dataset.color();
    let mut histogram = Histogram::new();
    let (mut count, mut nonfinite) = (0u64, 0u64);
    let (mut min, mut max) = (f64::INFINITY, f64::NEG_INFINITY);
    // Welford's running mean and sum of squared deviations, in f64.
    let (mut mean, mut squares) = (0.0f64, 0.0f64);
    for frame in 0..color.frames() {
        for value in color.frame(frame) {
            if !value.is_finite() {
                nonfinite += 1;
                continue;
            }
            let value = value as f64;
            count += 1;
            min = min.min(value);
            max = max.max(value);
            let delta = value - mean;
            mean += delta / count as f64;
            squares += delta * (value - mean);
            histogram.add(value);
        }
    }
    let p999 = histogram.quantile(0.999, min, max);
    ColorStatistics { count, min, max, mean, variance: squares / count.max(1) as f64, p999, nonfinite, histogram }
}

/// One row of Table 1: a data set's colour statistics.
#[derive(Clone, Debug, PartialEq)]
pub struct TableRow {
    /// The data set's folder, as it was named.
    pub dataset: String,
    pub spp: u32,
    pub frames: usize,
    pub min: f64,
    pub max: f64,
    pub mean: f64,
    pub variance: f64,
    pub p999: f64,
    pub nonfinite: u64,
}

impl TableRow {
    pub fn new(name: &str, dataset: &Dataset, stats: &ColorStatistics) -> Self {
        Self {
            dataset: name.to_string(),
            spp: dataset.manifest.spp,
            frames: dataset.manifest.frame_count(),
            min: stats.min,
            max: stats.max,
            mean: stats.mean,
            variance: stats.variance,
            p999: stats.p999,
            nonfinite: stats.nonfinite,
        }
    }

    pub fn values(&self) -> [f64; 5] {
        [self.min, self.max, self.mean, self.variance, self.p999]
    }
}

const CSV_HEADER: &str = "dataset,spp,frames,min,max,mean,variance,p999,nonfinite";

/// Table 1: `sppkit dataset stats` prints it as Markdown and writes it as
/// `stats.md` and `stats.csv` (exact values); the report reads the CSV back.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Table {
    pub rows: Vec<TableRow>,
}

impl Table {
    /// Values rounded to four decimals.
    pub fn markdown(&self) -> String {
        let mut text = String::from(
            "| data set | spp | frames | min | max | mean | variance | 99.9th percentile | NaN or infinite |\n|---|---|---|---|---|---|---|---|---|\n",
        );
        for row in &self.rows {
            let rounded: Vec<String> = row.values().iter().map(|v| format!("{v:.4}")).collect();
            text += &format!(
                "| {} | {} | {} | {} | {} |\n",
                row.dataset,
                row.spp,
                row.frames,
                rounded.join(" | "),
                row.nonfinite
            );
        }
        text
    }

    /// Exact values (each reads back as the same number).
    pub fn csv(&self) -> String {
        let mut text = format!("{CSV_HEADER}\n");
        for row in &self.rows {
            let exact: Vec<String> = row.values().iter().map(f64::to_string).collect();
            text += &format!("{},{},{},{},{}\n", row.dataset, row.spp, row.frames, exact.join(","), row.nonfinite);
        }
        text
    }

    /// A table [`Table::csv`] wrote.
    pub fn read_csv(path: &Path) -> Result<Self, DatasetError> {
        let text = files::read_text(path)?;
        let mut lines = text.lines();
        let header = lines.next().unwrap_or_default();
        if header != CSV_HEADER {
            return Err(DatasetError::invalid(path, format!("has the columns {header:?}, not {CSV_HEADER:?}")));
        }
        let rows = lines
            .map(|line| {
                parse_row(line).map_err(|problem| DatasetError::invalid(path, format!("row {line:?}: {problem}")))
            })
            .collect::<Result<_, _>>()?;
        Ok(Self { rows })
    }
}

fn parse_row(line: &str) -> Result<TableRow, String> {
    // The data set's name may hold commas; the eight numbers after it cannot.
    let cells: Vec<&str> = line.rsplitn(9, ',').collect();
    let [nonfinite, p999, variance, mean, max, min, frames, spp, dataset] = cells[..] else {
        return Err(format!("has {} cells, not 9", cells.len()));
    };
    fn number<T: std::str::FromStr>(cell: &str) -> Result<T, String> {
        cell.parse().map_err(|_| format!("{cell:?} is not a number"))
    }
    Ok(TableRow {
        dataset: dataset.to_string(),
        spp: number(spp)?,
        frames: number(frames)?,
        min: number(min)?,
        max: number(max)?,
        mean: number(mean)?,
        variance: number(variance)?,
        p999: number(p999)?,
        nonfinite: number(nonfinite)?,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn table_1_reads_back_from_its_csv_exactly() {
        let row = |dataset: &str, mean: f64| TableRow {
            dataset: dataset.into(),
            spp: 4000,
            frames: 200,
            min: 0.0,
            max: 1234.5678901234,
            mean,
            variance: 1.0 / 3.0,
            p999: f64::NAN,
            nonfinite: 7,
        };
        let table = Table { rows: vec![row("out/data/classroom-ref", 0.1 + 0.2), row("odd,name", 1e-300)] };
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("stats.csv");
        std::fs::write(&path, table.csv()).unwrap();
        let read = Table::read_csv(&path).unwrap();
        assert_eq!(format!("{read:?}"), format!("{table:?}"), "NaN compares unequal, so the rows are compared as text");
        assert!(
            table
                .markdown()
                .contains("| out/data/classroom-ref | 4000 | 200 | 0.0000 | 1234.5679 | 0.3000 | 0.3333 | NaN | 7 |")
        );
        std::fs::write(&path, "dataset,spp\nx,1\n").unwrap();
        assert!(Table::read_csv(&path).unwrap_err().to_string().contains("has the columns"));
    }

    #[test]
    fn quantiles_land_in_the_right_bin() {
        let mut histogram = Histogram::new();
        for i in 1..=1000 {
            histogram.add(i as f64);
        }
        let p999 = histogram.quantile(0.999, 1.0, 1000.0);
        assert!((p999 - 999.0).abs() / 999.0 < 0.003, "{p999}");
        let median = histogram.quantile(0.5, 1.0, 1000.0);
        assert!((median - 500.0).abs() / 500.0 < 0.003, "{median}");
        histogram.add(0.0);
        histogram.add(1e12);
        assert_eq!((histogram.non_positive, histogram.above), (1, 1));
    }
}
