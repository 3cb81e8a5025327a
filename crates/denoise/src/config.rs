//! `sppkit train --config FILE.toml`: what a training run depends on, its
//! bounds, and how two configurations differ.

use std::path::{Path, PathBuf};

use dataset::TargetKind;
use dataset::batches::BatchShape;
use serde::{Deserialize, Serialize};

use crate::DenoiseError;
use crate::loss::Loss;
use crate::model::NetworkConfig;
use crate::schedule::Schedule;

/// Everything a training run depends on; `sppkit train --config FILE.toml`.
/// Paths are relative to the directory `sppkit train` runs in.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    /// Seeds the weights and every epoch's batches.
    pub seed: u64,
    pub loss: Loss,
    pub epochs: u32,
    pub batches_per_epoch: u32,
    /// A model folder whose latest weights this run starts from (fine-tuning).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub init_from: Option<PathBuf>,
    pub schedule: Schedule,
    #[serde(default)]
    pub network: NetworkConfig,
    #[serde(default)]
    pub batch: BatchShape,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub validation: Option<ValidationConfig>,
    /// One is drawn at random for each run of batches.
    pub pairs: Vec<PairConfig>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PairConfig {
    pub input: PathBuf,
    pub target: PathBuf,
    pub target_kind: TargetKind,
}

/// Scored after every epoch on the first `frames` frames (all if absent), at
/// full resolution, the way `sppkit eval` scores.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ValidationConfig {
    pub input: PathBuf,
    pub target: PathBuf,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub frames: Option<usize>,
}

impl TrainConfig {
    pub fn load(path: &Path) -> Result<Self, DenoiseError> {
        let text = files::read_text(path)?;
        Self::parse(&text).map_err(|message| DenoiseError::Invalid { path: path.to_path_buf(), message })
    }

    /// A configuration from its TOML text, validated.
    pub fn parse(text: &str) -> Result<Self, String> {
        let config: Self = toml::from_str(text).map_err(|err| err.to_string())?;
        config.validate()?;
        Ok(config)
    }

    pub fn validate(&self) -> Result<(), String> {
        self.network.validate()?;
        if self.pairs.is_empty() {
            return Err("no [[pairs]] to train on".into());
        }
        if self.epochs == 0 || self.batches_per_epoch == 0 {
            return Err("epochs and batches_per_epoch must be at least 1".into());
        }
        let multiple = self.network.size_multiple();
        let BatchShape { crop, frames, size, .. } = self.batch;
        if crop == 0 || crop % multiple != 0 || frames == 0 || size == 0 {
            return Err(format!(
                "batch: crop {crop} must be a positive multiple of {multiple} (one halving per encoder level), \
                 frames {frames} and size {size} positive"
            ));
        }
        let pixels = size as f64 * frames as f64 * crop as f64 * crop as f64;
        // Adam keeps two moments beside each weight and its gradient.
        let parameter_bytes = 4.0 * 4.0 * self.network.parameter_count() as f64;
        let needed = pixels * self.network.training_bytes_per_pixel() + parameter_bytes;
        if let Some(available) = files::available_memory_bytes().filter(|&available| needed > available as f64) {
            return Err(format!(
                "batch: {size} crops x {frames} frames of {crop}x{crop}, with a network of {} parameters, \
                 need about {:.1} GiB to train, and this machine has {:.1} GiB available",
                self.network.parameter_count(),
                needed / files::GIB,
                available as f64 / files::GIB
            ));
        }
        if self.validation.as_ref().is_some_and(|v| v.frames == Some(0)) {
            return Err("validation.frames must be at least 1 (or absent, for every frame)".into());
        }
        self.schedule.validate()
    }

    pub(crate) fn to_toml(&self) -> String {
        toml::to_string(self).expect("a training configuration always serialises")
    }
}

/// The keys whose values differ between two configurations (training
/// configurations, or any other that serialises to TOML), one line each:
/// `key: saved VALUE, given VALUE` (dotted paths into tables; arrays of
/// tables by index).
pub fn differences<T: serde::Serialize>(saved: &T, given: &T) -> Vec<String> {
    fn walk(path: &str, saved: Option<&toml::Value>, given: Option<&toml::Value>, out: &mut Vec<String>) {
        let show = |value: Option<&toml::Value>| value.map_or("absent".to_string(), |v| v.to_string());
        match (saved, given) {
            (Some(toml::Value::Table(a)), Some(toml::Value::Table(b))) => {
                let keys: std::collections::BTreeSet<&String> = a.keys().chain(b.keys()).collect();
                for key in keys {
                    let child = if path.is_empty() { key.clone() } else { format!("{path}.{key}") };
                    walk(&child, a.get(key), b.get(key), out);
                }
            }
            (Some(toml::Value::Array(a)), Some(toml::Value::Array(b))) if a.len() == b.len() => {
                for (index, (x, y)) in a.iter().zip(b).enumerate() {
                    walk(&format!("{path}[{index}]"), Some(x), Some(y), out);
                }
            }
            (a, b) if a != b => out.push(format!("{path}: saved {}, given {}", show(a), show(b))),
            _ => {}
        }
    }
    let value = |config: &T| toml::Value::try_from(config).expect("a configuration serialises to TOML");
    let mut out = Vec::new();
    walk("", Some(&value(saved)), Some(&value(given)), &mut out);
    out
}
