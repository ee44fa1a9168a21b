//! Serde types of the robot, scene and task files, with validation that names the file and
//! the field. Only reads files; building worlds from them is `sim`'s job.

pub mod robot;
pub mod scene;
pub mod sweep;
pub mod task;
pub mod variation;

use std::path::{Path, PathBuf};

use serde::de::DeserializeOwned;

use crate::error::{Error, Result, read_text};

pub use robot::RobotConfig;
pub use scene::SceneConfig;

/// The object families a task or scene file may name. The list is the files' vocabulary, so it
/// lives with their parser; `sim::objects::families::build` makes each of them (tested there).
pub const FAMILIES: &[&str] = &[
    "mug", "teapot", "pitcher", "jug", "bowl", "ball", "can", "goal", "goal_zone", "knife", "cleaver", "brush", "broom", "spoon", "spatula", "ladle",
    "particle", "debris", "food",
];

/// Parses a TOML file into `T`. Unknown keys are rejected by the types themselves
/// (`deny_unknown_fields`), and toml's message already names the key and line.
pub fn load_toml<T: DeserializeOwned>(path: &Path) -> Result<T> {
    let text = read_text(path)?;
    toml::from_str(&text).map_err(|e| Error::Parse {
        path: path.to_path_buf(),
        message: e.to_string().trim_end().to_string(),
    })
}

/// Resolves `rel` against the directory of the file that mentioned it.
pub fn resolve(from_file: &Path, rel: &Path) -> PathBuf {
    if rel.is_absolute() {
        rel.to_path_buf()
    } else {
        from_file.parent().unwrap_or(Path::new(".")).join(rel)
    }
}

/// Field checks shared by the config types.
pub(crate) struct Check<'a> {
    pub path: &'a Path,
}

impl Check<'_> {
    pub fn positive(&self, field: &str, v: f64) -> Result<()> {
        if v.is_finite() && v > 0.0 {
            Ok(())
        } else {
            Err(Error::invalid(self.path, field, format!("must be a finite number > 0, got {v}")))
        }
    }

    pub fn finite(&self, field: &str, v: &[f64]) -> Result<()> {
        if v.iter().all(|x| x.is_finite()) {
            Ok(())
        } else {
            Err(Error::invalid(self.path, field, format!("must be finite, got {v:?}")))
        }
    }

    pub fn range(&self, field: &str, v: f64, lo: f64, hi: f64) -> Result<()> {
        if v.is_finite() && (lo..=hi).contains(&v) {
            Ok(())
        } else {
            Err(Error::invalid(self.path, field, format!("must be in [{lo}, {hi}], got {v}")))
        }
    }
}
