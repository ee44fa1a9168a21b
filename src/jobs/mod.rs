//! The top floor: one file per CLI verb, each a function the binary calls with its parsed
//! arguments, and `bench/` with every benchmark suite in one list. Jobs compose the floors
//! below (a `Setup`, `SimEnv`s, agents, `rollout`, reports); nothing below imports them.

pub mod bench;
pub mod demo;
pub mod demos;
pub mod deploy;
pub mod eval;
pub mod experts;
pub mod keypoints;
pub mod log_lines;
pub mod prompts;
pub mod render;
pub mod report;
pub mod robot;
pub mod rtde_sim;
pub mod sweep;
pub mod train;
pub mod train_perception;

use std::path::{Path, PathBuf};
use std::sync::Arc;

use indicatif::{ProgressBar, ProgressStyle};

use crate::config::SceneConfig;
use crate::error::Result;
use crate::render::Renderer;
use crate::sim::Robot;
use crate::task::{SimEnv, Task};

/// What every simulated job starts from: a task, its scene (or one that overrides it) and the
/// scene's robot.
#[derive(Clone)]
pub struct Setup {
    pub task: Arc<dyn Task>,
    pub scene: SceneConfig,
    pub robot: Arc<Robot>,
}

impl Setup {
    /// Loads `task`, then `scene` (default: the task's own scene file) and its robot.
    pub fn load(task: &Path, scene: Option<&Path>) -> Result<Setup> {
        let task = crate::task::load(task)?;
        let scene = SceneConfig::load(&scene.map(Path::to_path_buf).unwrap_or_else(|| task.config().scene_path()))?;
        let robot = Arc::new(Robot::load(&scene.robot_path())?);
        Ok(Setup { task, scene, robot })
    }

    /// Every shipped task, each on `scene` (default: its own).
    pub fn all(scene: Option<&Path>) -> Result<Vec<Setup>> {
        crate::task::shipped_paths().iter().map(|p| Setup::load(p, scene)).collect()
    }

    pub fn name(&self) -> &str {
        &self.task.config().name
    }

    /// The simulator for this task; frames need a renderer.
    pub fn env<'a>(&'a self, renderer: Option<&'a mut Renderer>) -> SimEnv<'a> {
        SimEnv::new(self.task.clone(), &self.scene, self.robot.clone(), renderer)
    }
}

/// A scene file or `scenes/default.toml`.
pub fn scene_or_default(scene: Option<&Path>) -> Result<SceneConfig> {
    SceneConfig::load(&scene.map(Path::to_path_buf).unwrap_or_else(|| PathBuf::from("scenes/default.toml")))
}

/// Progress reporting for long jobs: a bar per phase.
pub trait Progress: Sync {
    fn phase(&self, what: &str, len: u64) -> ProgressBar;
}

/// indicatif bars on the terminal.
pub struct Bars;

impl Progress for Bars {
    fn phase(&self, what: &str, len: u64) -> ProgressBar {
        bar(len, what)
    }
}

/// No output (tests, nested jobs).
pub struct Quiet;

impl Progress for Quiet {
    fn phase(&self, _: &str, _: u64) -> ProgressBar {
        ProgressBar::hidden()
    }
}

/// One progress bar: `what [====    ] done/total elapsed`, drawn in place on a terminal and,
/// where stderr is a file or a pipe (CI, Slurm, `nohup`), written as a line every
/// `log_lines::EVERY` and when it ends.
pub fn bar(n: u64, what: &str) -> ProgressBar {
    use std::io::IsTerminal;
    let style = ProgressStyle::with_template("{msg} [{bar:40}] {pos}/{len} {elapsed_precise}").unwrap_or_else(|_| ProgressStyle::default_bar());
    let bar = if std::io::stderr().is_terminal() {
        ProgressBar::new(n)
    } else {
        let log = log_lines::LogLines::new(Box::new(std::io::stderr()), log_lines::EVERY);
        ProgressBar::with_draw_target(Some(n), indicatif::ProgressDrawTarget::term_like(Box::new(log)))
    };
    bar.with_style(style).with_message(what.to_string())
}
