//! `render`: the scene camera's view to a PNG (and, with `buffers`, depth, instance, part
//! and surface-coordinate pictures), of a scene's own objects or of a task's reset.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use crate::config::task::Split;
use crate::error::Result;
use crate::jobs::Setup;
use crate::render::{Backend, Renderer};
use crate::sim::view::SceneView;
use crate::sim::{Robot, World, variation};
use crate::task::ExpertAgent;
use crate::types::{RolloutOptions, rollout};

pub struct RenderArgs {
    pub scene: Option<PathBuf>,
    pub seed: u64,
    pub out: PathBuf,
    pub buffers: bool,
    pub backend: Backend,
    /// Seconds simulated before rendering a scene's own objects.
    pub settle: f64,
    pub task: Option<PathBuf>,
    pub split: Split,
    pub instance: Option<usize>,
    /// With a task: control steps of its scripted expert first.
    pub expert_steps: usize,
}

fn draw(world: &World, a: &RenderArgs, source: &Path) -> Result<()> {
    let mut renderer = Renderer::new(a.backend)?;
    let view = SceneView::new(&mut renderer, world);
    let frame = renderer.render(&view.render_scene(world), &world.scene().camera.camera(), a.buffers)?;
    frame.save_rgb(&a.out)?;
    println!("rendered {}x{} from {} with {}: {}", frame.width, frame.height, source.display(), renderer.adapter(), a.out.display());
    if a.buffers {
        for p in frame.save_buffers(&a.out)? {
            println!("  {}", p.display());
        }
    }
    Ok(())
}

pub fn run(a: &RenderArgs) -> Result<()> {
    match &a.task {
        Some(path) => {
            let s = Setup::load(path, a.scene.as_deref())?;
            let n = s.task.config().objects.get(a.split).len();
            let mut env = s.env(None);
            let opts = RolloutOptions { max_steps: Some(a.expert_steps), past_termination: true, ..RolloutOptions::new(a.split, a.instance.unwrap_or(a.seed as usize % n.max(1)), a.seed) };
            let r = rollout(&mut env, &mut ExpertAgent::new(), &opts, &mut ())?;
            let conds = env.conditions()?;
            println!("{} {} seed {}: {} — sub-goal conditions now {:?}", s.name(), a.split.name(), a.seed, r.record.instance, s.task.subgoals().iter().zip(conds).collect::<Vec<_>>());
            draw(env.world(), a, &s.scene.source)
        }
        None => {
            let scene = crate::jobs::scene_or_default(a.scene.as_deref())?;
            let varied = variation::apply(&scene.with_object_jitter(a.seed, 0.03), a.seed);
            let mut world = World::new(&varied, Arc::new(Robot::load(&varied.robot_path())?))?;
            world.set_seed(a.seed);
            variation::place_clutter(&mut world, &varied, a.seed, &[])?;
            world.step_for(a.settle);
            draw(&world, a, &varied.source)
        }
    }
}
