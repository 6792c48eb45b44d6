//! Class definitions and learning maps of SemanticKITTI and SemanticPOSS, embedded as data
//! files (`data/*.toml`), and the completion rule of the official evaluation.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::OnceLock;

use serde::{Deserialize, Serialize};

use crate::error::{DataError, Result};

/// Which dataset a directory holds; decides the label map and the default splits.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum DatasetKind {
    /// SemanticKITTI (HDL-64E, 20 learning classes).
    #[default]
    SemanticKitti,
    /// SemanticPOSS (40-beam Pandora, 12 learning classes).
    SemanticPoss,
}

impl DatasetKind {
    /// The dataset's label map.
    pub fn label_map(self) -> &'static LabelMap {
        match self {
            DatasetKind::SemanticKitti => LabelMap::semantic_kitti(),
            DatasetKind::SemanticPoss => LabelMap::semantic_poss(),
        }
    }
}

/// Learning id that the completion metric ignores.
pub const IGNORED: u8 = 255;

/// A dataset's classes: raw label ids with names, and the map to learning classes.
#[derive(Debug, Clone, PartialEq)]
pub struct LabelMap {
    /// Dataset name (`semantic-kitti`, `semantic-poss`).
    pub name: String,
    /// `classes[i]` is the name of learning class `i`; class 0 is unlabeled / empty.
    pub classes: Vec<String>,
    /// Raw label id -> name.
    pub raw_names: BTreeMap<u16, String>,
    /// Raw label id -> learning class.
    pub learning_map: BTreeMap<u16, u8>,
    /// Learning class -> the raw id predictions are written with (the dataset's
    /// `learning_map_inv`); a class it does not list takes the smallest raw id mapped to it.
    pub learning_map_inv: BTreeMap<u8, u16>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct LabelMapFile {
    name: String,
    classes: Vec<String>,
    labels: BTreeMap<String, String>,
    learning_map: BTreeMap<String, u8>,
    #[serde(default)]
    learning_map_inv: BTreeMap<String, u16>,
}

/// The built-in label map `data/$file`: embedded, parsed on first use, then kept. A macro
/// because `include_str!` takes a literal and every map needs its own `static`.
macro_rules! built_in {
    ($file:literal) => {{
        static MAP: OnceLock<LabelMap> = OnceLock::new();
        MAP.get_or_init(|| {
            LabelMap::from_toml(
                Path::new(concat!("<built-in ", $file, ">")),
                include_str!(concat!("../data/", $file)),
            )
            .expect(concat!("embedded ", $file, " is valid (tested)"))
        })
    }};
}

impl LabelMap {
    /// Parses a label map from TOML text (`path` is only used in errors).
    pub fn from_toml(path: &Path, text: &str) -> Result<LabelMap> {
        let cfg = |message: String| DataError::Config {
            path: path.to_path_buf(),
            message,
        };
        let file: LabelMapFile = toml::from_str(text).map_err(|e| cfg(e.to_string()))?;
        let key =
            |k: &str| -> Result<u16> { k.parse().map_err(|_| cfg(format!("label id {k:?} is not a u16"))) };
        let raw_names = file
            .labels
            .iter()
            .map(|(k, v)| Ok((key(k)?, v.clone())))
            .collect::<Result<BTreeMap<_, _>>>()?;
        let learning_map = file
            .learning_map
            .iter()
            .map(|(k, &v)| Ok((key(k)?, v)))
            .collect::<Result<BTreeMap<_, _>>>()?;
        if file.classes.is_empty() || file.classes.len() > 255 {
            return Err(cfg(format!(
                "{} learning classes; expected 1..=255",
                file.classes.len()
            )));
        }
        for (raw, &l) in &learning_map {
            if l as usize >= file.classes.len() {
                return Err(cfg(format!(
                    "raw label {raw} maps to learning class {l}, but only {} classes are defined",
                    file.classes.len()
                )));
            }
            if !raw_names.contains_key(raw) {
                return Err(cfg(format!(
                    "raw label {raw} is in learning_map but has no name in [labels]"
                )));
            }
        }
        let mut learning_map_inv = BTreeMap::new();
        for (k, &raw) in &file.learning_map_inv {
            let class: u8 = k
                .parse()
                .map_err(|_| cfg(format!("learning_map_inv: class {k:?} is not a u8")))?;
            if learning_map.get(&raw) != Some(&class) {
                return Err(cfg(format!(
                    "learning_map_inv: class {class} -> raw {raw}, but learning_map sends raw {raw} to {}",
                    learning_map
                        .get(&raw)
                        .map_or("nothing".to_string(), |l| format!("class {l}"))
                )));
            }
            learning_map_inv.insert(class, raw);
        }
        Ok(LabelMap {
            name: file.name,
            classes: file.classes,
            raw_names,
            learning_map,
            learning_map_inv,
        })
    }

    /// SemanticKITTI's label map (the dataset's `semantic-kitti.yaml`).
    pub fn semantic_kitti() -> &'static LabelMap {
        built_in!("semantic-kitti.toml")
    }

    /// SemanticPOSS's 12-class completion label map.
    pub fn semantic_poss() -> &'static LabelMap {
        built_in!("semantic-poss.toml")
    }

    /// Number of learning classes (20 for SemanticKITTI).
    pub fn num_classes(&self) -> usize {
        self.classes.len()
    }

    /// The name of a raw label id, or `None` for an id the dataset does not define.
    pub fn raw_name(&self, raw: u16) -> Option<&str> {
        self.raw_names.get(&raw).map(String::as_str)
    }

    /// The learning class of a raw id, or `None` for an undefined id.
    pub fn learning(&self, raw: u16) -> Option<u8> {
        self.learning_map.get(&raw).copied()
    }

    /// The raw id written for learning class `class`: the dataset's `learning_map_inv`
    /// (SemanticKITTI's other-vehicle is 20, not bus, 13), else the smallest raw id the
    /// learning map sends to it; 0 for class 0 or a class no raw id maps to.
    pub fn raw_of_class(&self, class: u8) -> u16 {
        if class == 0 {
            return 0;
        }
        if let Some(&raw) = self.learning_map_inv.get(&class) {
            return raw;
        }
        self.learning_map
            .iter()
            .find(|&(_, &l)| l == class)
            .map_or(0, |(&raw, _)| raw)
    }

    /// The raw id a geometry-only prediction writes for an occupied voxel: one the learning
    /// map keeps, so that the official evaluation scores it (SemanticKITTI's road, 40; else
    /// the raw id of a class named "road" or "ground", else of class 1).
    pub fn default_occupied_raw(&self) -> u16 {
        let named = |name: &str| {
            self.raw_names
                .iter()
                .find(|(raw, n)| n.as_str() == name && self.learning(**raw).is_some_and(|l| l != 0))
                .map(|(&raw, _)| raw)
        };
        named("road")
            .or_else(|| named("ground"))
            .unwrap_or_else(|| self.raw_of_class(1))
    }

    /// The lookup table of the official completion evaluation, over all 65,536 raw ids:
    /// raw ids through the learning map, then every id that maps to 0 becomes [`IGNORED`]
    /// except raw 0 itself, which stays 0 (empty). Ids the map does not define are also
    /// [`IGNORED`] (the official table is zero there, and so maps them to 255 too).
    pub fn completion_lut(&self) -> CompletionLut {
        let mut lut = vec![IGNORED; 1 << 16];
        for (&raw, &l) in &self.learning_map {
            lut[raw as usize] = if l == 0 { IGNORED } else { l };
        }
        lut[0] = 0;
        CompletionLut { lut }
    }
}

/// Raw label id -> completion learning id (0 empty, 1.. classes, 255 ignored).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CompletionLut {
    lut: Vec<u8>,
}

impl CompletionLut {
    /// The completion learning id of a raw label.
    #[inline]
    pub fn map(&self, raw: u16) -> u8 {
        self.lut[raw as usize]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn embedded_maps_parse() {
        let k = LabelMap::semantic_kitti();
        assert_eq!(k.num_classes(), 20);
        assert_eq!(k.learning(252), Some(1));
        // learning_map_inv of semantic-kitti.yaml: 1 car -> 10, 9 road -> 40, 19 traffic-sign -> 81.
        assert_eq!(k.raw_of_class(1), 10);
        assert_eq!(k.raw_of_class(9), 40);
        assert_eq!(k.raw_of_class(19), 81);
        // 5 other-vehicle -> 20, not the smallest raw id of the class (13 bus).
        assert_eq!(k.raw_of_class(5), 20);
        // Every class 1..19 as semantic-kitti.yaml's learning_map_inv.
        let inv = [
            10, 11, 15, 18, 20, 30, 31, 32, 40, 44, 48, 49, 50, 51, 70, 71, 72, 80, 81,
        ];
        for (c, raw) in (1u8..).zip(inv) {
            assert_eq!(k.raw_of_class(c), raw, "class {c}");
        }
        assert_eq!(k.raw_of_class(0), 0);
        assert_eq!(k.default_occupied_raw(), 40);
        let p = LabelMap::semantic_poss();
        assert_eq!(p.default_occupied_raw(), 22);
        assert_ne!(p.completion_lut().map(p.default_occupied_raw()), IGNORED);
        assert_eq!(k.learning(60), Some(9));
        let p = LabelMap::semantic_poss();
        assert_eq!(p.num_classes(), 12);
        assert_eq!(p.learning(22), Some(11));
    }

    #[test]
    fn completion_rule() {
        let lut = LabelMap::semantic_kitti().completion_lut();
        assert_eq!(lut.map(0), 0, "raw 0 stays empty");
        for ignored in [1, 52, 99] {
            assert_eq!(
                lut.map(ignored),
                IGNORED,
                "raw {ignored} maps to 0 so becomes 255"
            );
        }
        assert_eq!(lut.map(2), IGNORED, "an undefined id is ignored");
        assert_eq!(lut.map(40), 9);
        assert_eq!(lut.map(259), 5);
    }

    #[test]
    fn bad_map_is_a_config_error() {
        let e = LabelMap::from_toml(
            Path::new("x.toml"),
            "name = \"x\"\nclasses = [\"a\"]\n[labels]\n[learning_map]\n3 = 0\n",
        )
        .unwrap_err();
        assert!(e.to_string().contains("raw label 3"), "{e}");
        let e = LabelMap::from_toml(Path::new("x.toml"), "classes = [\"a\"]\n").unwrap_err();
        assert!(
            e.to_string().contains("x.toml") && e.to_string().contains("name"),
            "{e}"
        );
        // An inverse entry the learning map contradicts.
        let e = LabelMap::from_toml(
            Path::new("inv.toml"),
            "name = \"x\"\nclasses = [\"a\", \"b\"]\n[labels]\n0 = \"u\"\n7 = \"b\"\n[learning_map]\n0 = 0\n7 = 1\n[learning_map_inv]\n1 = 0\n",
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("inv.toml") && e.contains("class 1 -> raw 0") && e.contains("class 0"),
            "{e}"
        );
    }
}
