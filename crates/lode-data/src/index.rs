//! The dataset index: which sequences and frames a dataset directory holds, and its splits.

use std::fs;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::error::{DataError, Result};
use crate::fsutil::{read_text, write_atomic};
use crate::labelmap::DatasetKind;

/// File name of a dataset's own configuration, at the dataset root (next to `sequences/`).
pub const DATASET_CONFIG_FILE: &str = "lode-dataset.toml";

/// A split of a dataset.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Split {
    /// Training sequences.
    Train,
    /// Validation sequences (the paper's results are on these).
    Valid,
    /// Test sequences (no public ground truth in SemanticKITTI).
    Test,
    /// Every sequence of the three splits.
    All,
}

impl std::str::FromStr for Split {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s {
            "train" => Ok(Split::Train),
            "valid" | "val" => Ok(Split::Valid),
            "test" => Ok(Split::Test),
            "all" => Ok(Split::All),
            _ => Err(format!("unknown split {s:?}: expected train, valid, test or all")),
        }
    }
}

/// Sequence names of each split.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Splits {
    /// Training sequences.
    pub train: Vec<String>,
    /// Validation sequences.
    pub valid: Vec<String>,
    /// Test sequences.
    #[serde(default)]
    pub test: Vec<String>,
}

fn seqs(r: std::ops::RangeInclusive<u32>) -> Vec<String> {
    r.map(|i| format!("{i:02}")).collect()
}

impl Splits {
    /// The official splits of a dataset: SemanticKITTI train 00-07, 09, 10 / valid 08 /
    /// test 11-21; SemanticPOSS train 00, 01, 03, 04, 05 / valid 02.
    pub fn official(kind: DatasetKind) -> Splits {
        match kind {
            DatasetKind::SemanticKitti => Splits {
                train: seqs(0..=7).into_iter().chain(seqs(9..=10)).collect(),
                valid: vec!["08".into()],
                test: seqs(11..=21),
            },
            DatasetKind::SemanticPoss => Splits {
                train: ["00", "01", "03", "04", "05"].map(String::from).to_vec(),
                valid: vec!["02".into()],
                test: vec![],
            },
        }
    }

    /// The sequences of `split`, in order (for `All`: train, valid, test).
    pub fn sequences(&self, split: Split) -> Vec<String> {
        match split {
            Split::Train => self.train.clone(),
            Split::Valid => self.valid.clone(),
            Split::Test => self.test.clone(),
            Split::All => self
                .train
                .iter()
                .chain(&self.valid)
                .chain(&self.test)
                .cloned()
                .collect(),
        }
    }
}

/// A dataset's configuration: its kind (label map) and splits. Stored, optionally, as
/// `lode-dataset.toml` at the dataset root; absent, SemanticKITTI with its official splits.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct DatasetConfig {
    /// Which dataset (decides the label map).
    pub kind: DatasetKind,
    /// Sequences of each split.
    pub splits: Splits,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct DatasetConfigFile {
    #[serde(default)]
    kind: DatasetKind,
    splits: Option<Splits>,
}

impl DatasetConfig {
    /// The official configuration of a dataset kind.
    pub fn official(kind: DatasetKind) -> DatasetConfig {
        DatasetConfig {
            kind,
            splits: Splits::official(kind),
        }
    }

    /// Parses a configuration from TOML; a missing `[splits]` table means the kind's official
    /// splits.
    pub fn from_toml(path: &Path, text: &str) -> Result<DatasetConfig> {
        let f: DatasetConfigFile = toml::from_str(text).map_err(|e| DataError::Config {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        let splits = f.splits.unwrap_or_else(|| Splits::official(f.kind));
        for s in splits.sequences(Split::All) {
            if s.is_empty() || s.contains(['/', '\\']) || s == "." || s == ".." {
                return Err(DataError::Config {
                    path: path.to_path_buf(),
                    message: format!("{s:?} is not a sequence directory name"),
                });
            }
        }
        Ok(DatasetConfig { kind: f.kind, splits })
    }

    /// Reads a configuration file.
    pub fn load(path: impl AsRef<Path>) -> Result<DatasetConfig> {
        let path = path.as_ref();
        DatasetConfig::from_toml(path, &read_text(path, "dataset configuration")?)
    }

    /// The configuration of the dataset at `root`: `root/lode-dataset.toml` if it exists,
    /// SemanticKITTI's official one otherwise.
    pub fn for_root(root: impl AsRef<Path>) -> Result<DatasetConfig> {
        let p = root.as_ref().join(DATASET_CONFIG_FILE);
        if p.exists() {
            DatasetConfig::load(p)
        } else {
            Ok(DatasetConfig::official(DatasetKind::SemanticKitti))
        }
    }

    /// Writes this configuration as `root/lode-dataset.toml` (atomically).
    pub fn write(&self, root: impl AsRef<Path>) -> Result<()> {
        let text = toml::to_string_pretty(self).expect("DatasetConfig serialises to TOML");
        write_atomic(&root.as_ref().join(DATASET_CONFIG_FILE), text.as_bytes())
    }
}

/// What one sequence directory holds.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct SequenceInfo {
    /// Directory name (`00`).
    pub name: String,
    /// `root/sequences/NAME`.
    pub dir: PathBuf,
    /// Frame numbers with a `velodyne/NNNNNN.bin` scan.
    pub scans: Vec<u32>,
    /// Frame numbers with a `voxels/NNNNNN.bin` input volume.
    pub voxel_frames: Vec<u32>,
    /// Frame numbers with a `voxels/NNNNNN.label` ground-truth volume.
    pub label_frames: Vec<u32>,
}

/// Every frame of `seqs` with a ground-truth volume, as `(sequence dir, frame)`, in sequence
/// and frame order: what evaluation, calibration and training iterate over.
pub fn labelled_frames(seqs: &[&SequenceInfo]) -> Vec<(PathBuf, u32)> {
    seqs.iter()
        .flat_map(|s| s.label_frames.iter().map(|&f| (s.dir.clone(), f)))
        .collect()
}

/// Frame numbers `NNNNNN` of the files `dir/NNNNNN.ext`, sorted.
fn frames_with_ext(dir: &Path, ext: &str) -> Result<Vec<u32>> {
    if !dir.is_dir() {
        return Ok(Vec::new());
    }
    let rd = fs::read_dir(dir).map_err(|e| DataError::io(dir, "directory", e))?;
    let mut out = Vec::new();
    for entry in rd {
        let entry = entry.map_err(|e| DataError::io(dir, "directory", e))?;
        let name = entry.file_name();
        let Some(name) = name.to_str() else { continue };
        if let Some(stem) = name.strip_suffix(ext).and_then(|s| s.strip_suffix('.'))
            && stem.len() == 6
            && let Ok(n) = stem.parse::<u32>()
        {
            out.push(n);
        }
    }
    out.sort_unstable();
    Ok(out)
}

impl SequenceInfo {
    /// Scans a sequence directory.
    pub fn scan(dir: impl AsRef<Path>) -> Result<SequenceInfo> {
        let dir = dir.as_ref();
        if !dir.is_dir() {
            return Err(DataError::Missing {
                path: dir.to_path_buf(),
                what: "sequence directory",
            });
        }
        let name = dir
            .file_name()
            .and_then(|n| n.to_str())
            .unwrap_or_default()
            .to_string();
        Ok(SequenceInfo {
            name,
            dir: dir.to_path_buf(),
            scans: frames_with_ext(&dir.join("velodyne"), "bin")?,
            voxel_frames: frames_with_ext(&dir.join("voxels"), "bin")?,
            label_frames: frames_with_ext(&dir.join("voxels"), "label")?,
        })
    }
}

/// The sequences present under `root/sequences/`, with the dataset's configuration.
#[derive(Debug, Clone)]
pub struct DatasetIndex {
    /// Dataset root (the directory that contains `sequences/`).
    pub root: PathBuf,
    /// Kind and splits.
    pub config: DatasetConfig,
    /// Every sequence directory, sorted by name.
    pub sequences: Vec<SequenceInfo>,
}

impl DatasetIndex {
    /// Indexes the dataset at `root` with the configuration of [`DatasetConfig::for_root`].
    pub fn open(root: impl AsRef<Path>) -> Result<DatasetIndex> {
        let root = root.as_ref();
        let config = DatasetConfig::for_root(root)?;
        DatasetIndex::open_with(root, config)
    }

    /// Indexes the dataset at `root` with an explicit configuration.
    pub fn open_with(root: impl AsRef<Path>, config: DatasetConfig) -> Result<DatasetIndex> {
        let root = root.as_ref().to_path_buf();
        let seq_root = root.join("sequences");
        if !seq_root.is_dir() {
            return Err(DataError::Missing {
                path: seq_root,
                what: "`sequences/` directory (is this a SemanticKITTI-style dataset root?)",
            });
        }
        let rd = fs::read_dir(&seq_root).map_err(|e| DataError::io(&seq_root, "directory", e))?;
        let mut dirs = Vec::new();
        for entry in rd {
            let entry = entry.map_err(|e| DataError::io(&seq_root, "directory", e))?;
            if entry.path().is_dir() {
                dirs.push(entry.path());
            }
        }
        dirs.sort();
        let sequences = dirs.iter().map(SequenceInfo::scan).collect::<Result<Vec<_>>>()?;
        Ok(DatasetIndex {
            root,
            config,
            sequences,
        })
    }

    /// The sequence called `name`, if present.
    pub fn sequence(&self, name: &str) -> Option<&SequenceInfo> {
        self.sequences.iter().find(|s| s.name == name)
    }

    /// The present sequences of a split, in split order. Errors if none of them is present,
    /// naming the ones looked for.
    pub fn split_sequences(&self, split: Split) -> Result<Vec<&SequenceInfo>> {
        let wanted = self.config.splits.sequences(split);
        let found: Vec<_> = wanted.iter().filter_map(|n| self.sequence(n)).collect();
        if found.is_empty() {
            return Err(DataError::invalid(
                &self.root.join("sequences"),
                format!(
                    "none of the {split:?} sequences {wanted:?} is present (found: {:?})",
                    self.sequences.iter().map(|s| &s.name).collect::<Vec<_>>()
                ),
            ));
        }
        Ok(found)
    }

    /// The named sequences when `names` is given (`lode eval --sequences`, `lode score
    /// --sequences`, `[real_validation] sequences`), else those of `split`.
    pub fn sequences_or_split(&self, names: Option<&[String]>, split: Split) -> Result<Vec<&SequenceInfo>> {
        match names {
            Some(names) if !names.is_empty() => self.named_sequences(names),
            _ => self.split_sequences(split),
        }
    }

    /// The named sequences; errors on the first one that is absent.
    pub fn named_sequences(&self, names: &[String]) -> Result<Vec<&SequenceInfo>> {
        names
            .iter()
            .map(|n| {
                self.sequence(n).ok_or_else(|| DataError::Missing {
                    path: self.root.join("sequences").join(n),
                    what: "sequence directory",
                })
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn official_splits() {
        let k = Splits::official(DatasetKind::SemanticKitti);
        assert_eq!(k.train.len(), 10);
        assert!(!k.train.contains(&"08".to_string()));
        assert_eq!(k.valid, vec!["08"]);
        assert_eq!(k.test.first().unwrap(), "11");
        assert_eq!(k.test.last().unwrap(), "21");
        let p = Splits::official(DatasetKind::SemanticPoss);
        assert_eq!(p.train, vec!["00", "01", "03", "04", "05"]);
        assert_eq!(p.valid, vec!["02"]);
    }

    #[test]
    fn config_round_trip_and_defaults() {
        let dir = tempfile::tempdir().unwrap();
        let c = DatasetConfig {
            kind: DatasetKind::SemanticKitti,
            splits: Splits {
                train: vec!["00".into(), "01".into()],
                valid: vec!["02".into()],
                test: vec![],
            },
        };
        c.write(dir.path()).unwrap();
        assert_eq!(DatasetConfig::for_root(dir.path()).unwrap(), c);
        let poss = DatasetConfig::from_toml(Path::new("d.toml"), "kind = \"semantic-poss\"\n").unwrap();
        assert_eq!(poss, DatasetConfig::official(DatasetKind::SemanticPoss));
        let e = DatasetConfig::from_toml(Path::new("d.toml"), "kind = \"kitti\"\n").unwrap_err();
        assert!(e.to_string().contains("d.toml"), "{e}");
        let e = DatasetConfig::from_toml(Path::new("d.toml"), "[splits]\ntrain = [\"00\"]\n").unwrap_err();
        assert!(e.to_string().contains("valid"), "missing key is named: {e}");
    }
}
