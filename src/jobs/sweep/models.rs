//! Trained policies of a sweep, cached by a hash of everything that makes them: the model spec
//! (demonstrations, perception, policy and training configuration), the task, scene and robot
//! files, the learned perception weights it reads and the order of their arithmetic
//! (`nn::LEARNED_ARITHMETIC`), the renderer that draws the demonstrations' frames (adapter,
//! backend and driver: llvmpipe through GL and through Vulkan draw different pixels, so their
//! keypoints, and the policies trained on them, differ), and the crate version. A second sweep (or
//! another shard) that needs the same policy loads it instead of training it again.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use sha2::{Digest, Sha256};

use crate::error::{Error, Result};
use crate::jobs::Progress;
use crate::jobs::sweep::plan::{ModelSpec, TaskPlan};
use crate::jobs::train::{demonstrations, learn, save};
use crate::policy::Checkpoint;

/// The cache entry's stem: `<dir>/<task>-<first 16 hex digits of the hash>`.
pub fn path(dir: &Path, tp: &TaskPlan, m: &ModelSpec, renderer: &str) -> Result<PathBuf> {
    let mut h = Sha256::new();
    h.update(env!("CARGO_PKG_VERSION").as_bytes());
    h.update(renderer.as_bytes());
    h.update(serde_json::to_vec(m).map_err(|e| Error::Runtime(e.to_string()))?);
    let cfg = tp.setup.task.config();
    let mut files = vec![cfg.source.clone(), tp.setup.scene.source.clone(), tp.setup.scene.robot_path()];
    let learned = crate::keypoints::registry::learned_models(&m.perception.perception);
    // Keypoints from the learned nets also depend on how their arithmetic is ordered, which
    // no file records: policies trained before it changed are not reused.
    if !learned.is_empty() {
        h.update(crate::nn::LEARNED_ARITHMETIC.as_bytes());
    }
    files.extend(learned.into_iter().map(PathBuf::from));
    for f in files {
        h.update(f.file_name().map(|n| n.as_encoded_bytes().to_vec()).unwrap_or_default());
        h.update(std::fs::read(&f).map_err(|e| Error::io(&f, e))?);
    }
    let hex: String = h.finalize().iter().take(8).map(|b| format!("{b:02x}")).collect();
    Ok(dir.join(format!("{}-{hex}", cfg.name)))
}

fn cached(stem: &Path) -> bool {
    stem.with_extension("json").is_file() && stem.with_extension("safetensors").is_file()
}

/// The policy at `stem`, trained now when the cache lacks it (or `retrain`). Written under a
/// temporary name and renamed into place, so a shard killed mid-write or two shards training
/// the same policy never leave a half-written entry.
pub fn ensure(stem: &Path, tp: &TaskPlan, m: &ModelSpec, retrain: bool, progress: &dyn Progress) -> Result<bool> {
    if cached(stem) && !retrain {
        return Ok(false);
    }
    let dir = stem.parent().unwrap_or(Path::new("."));
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let name = tp.setup.name().to_string();
    let bar = progress.phase(&format!("{name}: {} demonstrations", m.demos), m.demos as u64);
    let (reference, demos) = demonstrations(&tp.setup.task, &tp.setup.scene, &tp.setup.robot, &m.perception, m.demos, &m.train, &bar)?;
    bar.finish_and_clear();
    let ckpt = learn(&tp.setup.task, &tp.setup.scene, &tp.setup.robot, &reference, &demos, &m.perception, m.policy.clone(), &m.train, progress)?;
    let tmp = stem.with_file_name(format!("{}-tmp{}", stem.file_name().and_then(|n| n.to_str()).unwrap_or("model"), std::process::id()));
    save(&ckpt, &tmp)?;
    for ext in ["safetensors", "losses.svg", "json"] {
        let (from, to) = (tmp.with_extension(ext), stem.with_extension(ext));
        if from.exists() {
            std::fs::rename(&from, &to).map_err(|e| Error::io(&to, e))?;
        }
    }
    Ok(true)
}

/// Loads a cached policy.
pub fn load(stem: &Path) -> Result<Arc<Checkpoint>> {
    Ok(Arc::new(Checkpoint::load(stem)?))
}
