//! The model folder: `config.toml` (the configuration, written before
//! training starts), `checkpoints/epoch-NNNN.bpk` (weights after each epoch),
//! `checkpoints/optimizer-epoch-NNNN.bpk` (the optimizer state of the latest
//! epoch only), `latest` (the name of the latest complete checkpoint) and
//! `curves.csv` (its first lines say where each run of epochs was trained:
//! `# from epoch N: DEVICE`); `checkpoints/SHA256SUMS` holds the checkpoints' digests, and a
//! checkpoint that does not match is refused. Each file is written atomically
//! and durably (the `files` crate), and `latest` is updated last, so an
//! interrupted run resumes from the last complete epoch.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use burn::module::Module;
use burn::optim::ModuleOptimizer;
use burn::store::ModuleRecord;
use burn::tensor::{Bytes, Device};
use sha2::{Digest, Sha256};

use crate::DenoiseError;
use crate::config::TrainConfig;
use crate::model::Denoiser;

/// The files of a model folder.
pub struct ModelDir {
    root: PathBuf,
}

const CHECKSUMS: &str = "SHA256SUMS";
/// What training writes at the folder's top level (`complete` is the mark the
/// pipelines and specialize leave on a trained model); `checkpoints/` besides.
const OWN_FILES: [&str; 4] = ["latest", "curves.csv", "complete", "config.toml"];
/// The largest checkpoint read: hundreds of times the study's network (a few MB).
const MAX_CHECKPOINT_BYTES: u64 = 1 << 30;
const CURVES_HEADER: &str = "epoch,loss,learning_rate,val_psnr,val_rmse,val_ssim,val_ssim_global,seconds";

impl ModelDir {
    pub fn new(root: &Path) -> Self {
        Self { root: root.to_path_buf() }
    }

    fn config_path(&self) -> PathBuf {
        self.root.join("config.toml")
    }

    pub fn curves_path(&self) -> PathBuf {
        self.root.join("curves.csv")
    }

    fn weights_path(&self, epoch: u32) -> PathBuf {
        self.root.join("checkpoints").join(format!("epoch-{epoch:04}.bpk"))
    }

    fn optimizer_path(&self, epoch: u32) -> PathBuf {
        self.root.join("checkpoints").join(format!("optimizer-epoch-{epoch:04}.bpk"))
    }

    pub fn read_config(&self) -> Result<Option<TrainConfig>, DenoiseError> {
        let path = self.config_path();
        if !path.exists() {
            return Ok(None);
        }
        TrainConfig::load(&path).map(Some)
    }

    /// Removes a model folder trained with a configuration other than
    /// `config`, under the folder's lock; says whether it did.
    /// Only what training writes is removed: a file someone else put in the
    /// folder is kept, and with it the folder.
    pub fn remove_if_trained_otherwise(&self, config: &TrainConfig) -> Result<bool, DenoiseError> {
        let _lock = files::lock(&self.root)?;
        if !self.read_config()?.is_some_and(|saved| saved != *config) {
            return Ok(false);
        }
        let remove = |path: &Path| match std::fs::remove_file(path) {
            Err(err) if err.kind() != std::io::ErrorKind::NotFound => Err(DenoiseError::io(path, err)),
            _ => Ok(()),
        };
        let checkpoints = self.root.join("checkpoints");
        if let Ok(entries) = std::fs::read_dir(&checkpoints) {
            for entry in entries.flatten() {
                let name = entry.file_name().to_string_lossy().into_owned();
                if name == CHECKSUMS || name.ends_with(".bpk") || name.ends_with(".partial") {
                    remove(&entry.path())?;
                }
            }
            let _kept_if_not_empty = std::fs::remove_dir(&checkpoints);
        }
        for name in OWN_FILES {
            remove(&self.root.join(name))?;
        }
        let others = self.others();
        if !others.is_empty() {
            return Err(DenoiseError::Invalid {
                path: self.root.clone(),
                message: format!(
                    "the earlier training's files are removed, but it still holds files training did not write \
                     ({}); move them, or train into another folder",
                    others.join(", ")
                ),
            });
        }
        let _kept_if_not_empty = std::fs::remove_dir(&self.root);
        Ok(true)
    }

    /// The folder's entries that training did not write.
    fn others(&self) -> Vec<String> {
        let Ok(entries) = std::fs::read_dir(&self.root) else { return Vec::new() };
        let mut others: Vec<String> = entries
            .flatten()
            .map(|entry| entry.file_name().to_string_lossy().into_owned())
            .filter(|name| !OWN_FILES.contains(&name.as_str()) && name != "checkpoints" && !name.contains(".partial"))
            .collect();
        others.sort();
        others
    }

    /// Where a run with `config` starts in this folder: after the latest
    /// complete epoch of a run with the same configuration, or from nothing in
    /// a new folder (whose `config.toml` it writes first). A folder trained
    /// with another configuration is refused, naming the keys that differ.
    /// A new folder's `config.toml` says in a comment which device it started
    /// on. The caller holds the folder's lock.
    pub(crate) fn resume_point(&self, config: &TrainConfig, device: &Device) -> Result<Option<u32>, DenoiseError> {
        match self.read_config()? {
            Some(saved) if saved != *config => Err(DenoiseError::Invalid {
                path: self.config_path(),
                message: format!(
                    "was trained with another configuration; refusing to resume with this one \
                     (train into a new folder, or delete this one to start over). What differs:\n{}",
                    crate::config::differences(&saved, config).join("\n")
                ),
            }),
            Some(_) => self.latest(),
            None if !self.others().is_empty() => Err(DenoiseError::Invalid {
                path: self.root.clone(),
                message: format!(
                    "exists, holds files training did not write ({}) and is not a model folder (it has no \
                     config.toml); train into a new folder",
                    self.others().join(", ")
                ),
            }),
            None => {
                // A comment, so that resuming on another device is allowed.
                let backend = backend_name(device);
                let text = format!("# Trained from the start on {backend}.\n{}", config.to_toml());
                write_atomically(&self.config_path(), text.as_bytes())?;
                Ok(None)
            }
        }
    }

    /// Epochs completed by the latest complete checkpoint.
    pub fn latest(&self) -> Result<Option<u32>, DenoiseError> {
        let path = self.root.join("latest");
        let Some(text) = files::read_text_if_exists(&path)? else { return Ok(None) };
        text.trim()
            .strip_prefix("epoch-")
            .and_then(|n| n.parse().ok())
            .map(Some)
            .ok_or_else(|| DenoiseError::Invalid { path, message: format!("{:?} is not `epoch-NNNN`", text.trim()) })
    }

    fn checksums_path(&self) -> PathBuf {
        self.root.join("checkpoints").join(CHECKSUMS)
    }

    /// `checkpoints/SHA256SUMS`, by file name (the format `sha256sum -c` reads);
    /// `None` for a folder trained before checkpoints had checksums.
    fn read_checksums(&self) -> Result<Option<BTreeMap<String, String>>, DenoiseError> {
        let path = self.checksums_path();
        let Some(text) = files::read_text_if_exists(&path)? else { return Ok(None) };
        let mut sums = BTreeMap::new();
        for line in text.lines() {
            let (digest, name) = line.split_once("  ").ok_or_else(|| DenoiseError::Invalid {
                path: path.clone(),
                message: format!("line {line:?} is not `DIGEST  NAME`"),
            })?;
            sums.insert(name.to_string(), digest.to_string());
        }
        Ok(Some(sums))
    }

    fn write_checksums(&self, sums: &BTreeMap<String, String>) -> Result<(), DenoiseError> {
        let listing: String = sums.iter().map(|(name, digest)| format!("{digest}  {name}\n")).collect();
        write_atomically(&self.checksums_path(), listing.as_bytes())
    }

    /// A checkpoint's bytes, refused where they do not match the checksum
    /// written with them.
    fn read_checkpoint(&self, path: &Path) -> Result<Vec<u8>, DenoiseError> {
        let bytes = files::read(path, MAX_CHECKPOINT_BYTES)?;
        let Some(sums) = self.read_checksums()? else { return Ok(bytes) };
        let name = path.file_name().unwrap_or_default().to_string_lossy();
        let invalid = |message: String| DenoiseError::Invalid { path: path.to_path_buf(), message };
        match sums.get(name.as_ref()) {
            None => {
                Err(invalid(format!("has no checksum in {}; refusing to load it", self.checksums_path().display())))
            }
            Some(expected) if *expected != sha256_hex(&bytes) => Err(invalid(format!(
                "does not match its SHA-256 in {}: the file is damaged; refusing to load it",
                self.checksums_path().display()
            ))),
            Some(_) => Ok(bytes),
        }
    }

    pub fn load_weights(&self, network: Denoiser, epoch: u32) -> Result<Denoiser, DenoiseError> {
        let path = self.weights_path(epoch);
        let bytes = self.read_checkpoint(&path)?;
        let record = ModuleRecord::from_bytes(Bytes::from_bytes_vec(bytes)).map_err(|err| record_error(&path, err))?;
        network.try_load_record(record).map_err(|err| record_error(&path, err))
    }

    pub(crate) fn load_optimizer(
        &self,
        optimizer: ModuleOptimizer,
        epoch: u32,
    ) -> Result<ModuleOptimizer, DenoiseError> {
        let path = self.optimizer_path(epoch);
        let bytes = self.read_checkpoint(&path)?;
        optimizer.from_bytes(Bytes::from_bytes_vec(bytes)).map_err(|err| record_error(&path, err))
    }

    pub(crate) fn save_checkpoint(
        &self,
        network: &Denoiser,
        optimizer: &ModuleOptimizer,
        epoch: u32,
        curves_row: &str,
        device: &Device,
    ) -> Result<(), DenoiseError> {
        let weights = network.clone().into_record().into_bytes().map_err(|err| record_error(&self.root, err))?;
        write_atomically(&self.weights_path(epoch), &weights)?;
        let state = optimizer.into_bytes().map_err(|err| record_error(&self.root, err))?;
        write_atomically(&self.optimizer_path(epoch), &state)?;
        // The previous optimizer state and its checksum stay until `latest`
        // points past them: a run killed before that resumes from them.
        let mut sums = self.read_checksums()?.unwrap_or_default();
        let file_name = |path: PathBuf| path.file_name().unwrap_or_default().to_string_lossy().into_owned();
        sums.insert(file_name(self.weights_path(epoch)), sha256_hex(&weights));
        sums.insert(file_name(self.optimizer_path(epoch)), sha256_hex(&state));
        self.write_checksums(&sums)?;
        let (mut devices, mut rows) = self.curves_up_to(epoch - 1)?;
        let backend = backend_name(device);
        if devices.last().is_none_or(|(_, last)| *last != backend) {
            devices.push((epoch, backend));
        }
        rows.push_str(curves_row);
        rows.push('\n');
        let comments: String =
            devices.iter().map(|(from, device)| format!("# from epoch {from}: {device}\n")).collect();
        write_atomically(&self.curves_path(), format!("{comments}{rows}").as_bytes())?;
        write_atomically(&self.root.join("latest"), format!("epoch-{epoch:04}\n").as_bytes())?;
        if epoch > 1 {
            let previous = self.optimizer_path(epoch - 1);
            std::fs::remove_file(&previous)
                .or_else(|err| if err.kind() == std::io::ErrorKind::NotFound { Ok(()) } else { Err(err) })
                .map_err(|err| DenoiseError::io(&previous, err))?;
            sums.remove(&file_name(previous));
            self.write_checksums(&sums)?;
        }
        Ok(())
    }

    /// `curves.csv` with the rows of epochs after `epoch` dropped (those of a
    /// run interrupted after writing its curves but before its checkpoint):
    /// the devices that trained the epochs kept, from the epoch each started
    /// at, and the header and rows.
    pub(crate) fn curves_up_to(&self, epoch: u32) -> Result<(Vec<(u32, String)>, String), DenoiseError> {
        let path = self.curves_path();
        let (devices, records) = if path.exists() { read_curves_with_devices(&path)? } else { Default::default() };
        let devices = devices.into_iter().filter(|(from, _)| *from <= epoch).collect();
        let mut kept = format!("{CURVES_HEADER}\n");
        for record in records.iter().filter(|record| record.epoch <= epoch) {
            kept.push_str(&record.csv_row());
            kept.push('\n');
        }
        Ok((devices, kept))
    }
}

/// A backend as `config.toml`'s first line and `curves.csv` name it.
pub(crate) fn backend_name(device: &Device) -> String {
    format!("{:?}", device.clone().inner().as_dispatch())
}

/// The rows of a model folder's `curves.csv`, refused unless its columns are
/// the ones this sppkit writes.
pub fn read_curves(path: &Path) -> Result<Vec<EpochRecord>, DenoiseError> {
    Ok(read_curves_with_devices(path)?.1)
}

/// The devices a run trained on, from the comment lines of `curves.csv`: (first epoch, device).
pub type DeviceChanges = Vec<(u32, String)>;

/// [`read_curves`], with the devices of its comment lines.
pub fn read_curves_with_devices(path: &Path) -> Result<(DeviceChanges, Vec<EpochRecord>), DenoiseError> {
    let text = files::read_text(path)?;
    let invalid = |message: String| DenoiseError::Invalid { path: path.to_path_buf(), message };
    let mut lines = text.lines().peekable();
    let mut devices = Vec::new();
    while let Some(comment) = lines.next_if(|line| line.starts_with('#')) {
        let device = comment
            .strip_prefix("# from epoch ")
            .and_then(|rest| rest.split_once(": "))
            .and_then(|(from, device)| Some((from.parse().ok()?, device.to_string())))
            .ok_or_else(|| invalid(format!("comment {comment:?} is not `# from epoch N: DEVICE`")))?;
        devices.push(device);
    }
    let header = lines.next().unwrap_or_default();
    if header != CURVES_HEADER {
        return Err(invalid(format!("has the columns {header:?}, not the {CURVES_HEADER:?} this sppkit writes")));
    }
    let records = lines
        .map(|line| EpochRecord::from_csv_row(line).map_err(|problem| invalid(format!("row {line:?}: {problem}"))))
        .collect::<Result<_, _>>()?;
    Ok((devices, records))
}

fn record_error(path: &Path, err: burn::store::RecordError) -> DenoiseError {
    DenoiseError::Invalid { path: path.to_path_buf(), message: err.to_string() }
}

fn write_atomically(path: &Path, bytes: &[u8]) -> Result<(), DenoiseError> {
    let parent = path.parent().unwrap_or(Path::new("."));
    std::fs::create_dir_all(parent).map_err(|err| DenoiseError::io(parent, err))?;
    Ok(files::write(path, bytes)?)
}

fn sha256_hex(bytes: &[u8]) -> String {
    Sha256::digest(bytes).iter().map(|byte| format!("{byte:02x}")).collect()
}

/// What one epoch measured; a row of `curves.csv`.
#[derive(Clone, Debug, PartialEq)]
pub struct EpochRecord {
    pub epoch: u32,
    pub loss: f64,
    /// The rate of the epoch's first step (it changes at every step).
    pub learning_rate: f64,
    pub validation: Option<eval::ReportedScores>,
    pub seconds: f64,
}

impl EpochRecord {
    /// A row of `curves.csv`, as [`Self::csv_row`] writes it.
    fn from_csv_row(line: &str) -> Result<Self, String> {
        let cells: Vec<&str> = line.split(',').collect();
        let [epoch, loss, learning_rate, psnr, rmse, ssim, ssim_global, seconds] = cells[..] else {
            return Err(format!("has {} cells, not 8", cells.len()));
        };
        fn number<T: std::str::FromStr>(cell: &str, column: &str) -> Result<T, String> {
            cell.parse().map_err(|_| format!("{column} {cell:?} is not a number"))
        }
        let validation = match psnr {
            "" => None,
            _ => Some(eval::ReportedScores {
                psnr: number(psnr, "val_psnr")?,
                rmse: number(rmse, "val_rmse")?,
                ssim: if ssim.is_empty() { None } else { Some(number(ssim, "val_ssim")?) },
                ssim_global: number(ssim_global, "val_ssim_global")?,
            }),
        };
        Ok(Self {
            epoch: number(epoch, "epoch")?,
            loss: number(loss, "loss")?,
            learning_rate: number(learning_rate, "learning_rate")?,
            validation,
            seconds: number(seconds, "seconds")?,
        })
    }

    pub(crate) fn csv_row(&self) -> String {
        let (psnr, rmse, ssim, ssim_global) = match &self.validation {
            Some(s) => (
                format!("{}", s.psnr),
                format!("{}", s.rmse),
                s.ssim.map(|v| v.to_string()).unwrap_or_default(),
                format!("{}", s.ssim_global),
            ),
            None => Default::default(),
        };
        format!(
            "{},{},{},{psnr},{rmse},{ssim},{ssim_global},{:.3}",
            self.epoch, self.loss, self.learning_rate, self.seconds
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn curve_rows_read_back_as_written() {
        let scores = eval::ReportedScores { psnr: 21.123456789, rmse: 0.0123, ssim: None, ssim_global: 0.5 };
        let records = [
            EpochRecord { epoch: 3, loss: 0.1 + 0.2, learning_rate: 3e-4, validation: Some(scores), seconds: 9.125 },
            EpochRecord {
                epoch: 4,
                loss: 1e-9,
                learning_rate: 1.0 / 3.0,
                validation: Some(eval::ReportedScores { ssim: Some(0.25), psnr: f64::INFINITY, ..scores }),
                seconds: 0.5,
            },
            EpochRecord { epoch: 5, loss: 2.0, learning_rate: 1e-5, validation: None, seconds: 1.0 },
        ];
        for record in records {
            assert_eq!(EpochRecord::from_csv_row(&record.csv_row()).unwrap(), record);
        }
        assert!(EpochRecord::from_csv_row("1,2,3").unwrap_err().contains("3 cells"));
        assert!(EpochRecord::from_csv_row("1,x,3,,,,,1.0").unwrap_err().contains("loss \"x\""));

        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("curves.csv");
        std::fs::write(&path, "epoch,loss,psnr\n1,2,3\n").unwrap();
        assert!(read_curves(&path).unwrap_err().to_string().contains("not the \"epoch,loss,learning_rate"));
        std::fs::write(&path, format!("# trained somewhere\n{CURVES_HEADER}\n")).unwrap();
        assert!(read_curves(&path).unwrap_err().to_string().contains("is not `# from epoch N: DEVICE`"));
    }

    #[test]
    fn curves_say_which_device_trained_each_run_of_epochs_and_an_interrupted_one_drops_its_own() {
        let dir = tempfile::tempdir().unwrap();
        let model = ModelDir::new(dir.path());
        let row =
            |epoch| EpochRecord { epoch, loss: 1.0, learning_rate: 1e-4, validation: None, seconds: 1.0 }.csv_row();
        let text = format!(
            "# from epoch 1: Flex(Cpu)\n# from epoch 3: Wgpu(DiscreteGpu(0))\n{CURVES_HEADER}\n{}\n{}\n{}\n",
            row(1),
            row(2),
            row(3)
        );
        std::fs::write(model.curves_path(), text).unwrap();
        let (devices, records) = read_curves_with_devices(&model.curves_path()).unwrap();
        assert_eq!(devices, [(1, "Flex(Cpu)".to_string()), (3, "Wgpu(DiscreteGpu(0))".to_string())]);
        assert_eq!(records.len(), 3);
        // Resuming after epoch 2 forgets epoch 3 and the device it ran on.
        let (devices, rows) = model.curves_up_to(2).unwrap();
        assert_eq!(devices, [(1, "Flex(Cpu)".to_string())]);
        assert_eq!(rows, format!("{CURVES_HEADER}\n{}\n{}\n", row(1), row(2)));
    }
}
