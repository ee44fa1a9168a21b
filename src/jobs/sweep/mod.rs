//! `sweep --spec sweeps/<name>.toml`: a control arm and arms that change one thing each, every
//! (task, arm, split) on the same test seeds and instances, so each arm's drop from the control
//! is a paired comparison. Every finished episode is appended to the run's record file as it
//! ends; a killed run restarted with the same spec and `--out` runs only what is missing.
//! `--shard i/n` runs every n-th episode; `sweep merge` joins the shards into the files an
//! unsharded run writes, byte for byte (records in the plan's order, a report with nothing
//! from the clock in it; wall times go to `runs.jsonl`).

pub mod models;
pub mod plan;
pub mod records;

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use crate::config::sweep::{SweepSpec, load_prompt_file};
use crate::error::{Error, Result};
use crate::eval::sweep::{ArmInfo, SweepReport};
use crate::jobs::Progress;
use crate::policy::{Checkpoint, KeypointAgent};
use crate::render::{Backend, Renderer};
use crate::types::{EpisodeRecord, RolloutOptions, rollout};
use plan::{Job, Plan, Shard};

pub struct SweepArgs {
    pub spec: PathBuf,
    /// Default `results/sweeps/<name>`.
    pub out: Option<PathBuf>,
    pub seed: Option<u64>,
    pub shard: Shard,
    pub prompts: Option<PathBuf>,
    /// The policy cache (default `results/sweeps/models`).
    pub models: Option<PathBuf>,
    pub retrain: bool,
    /// Train (or find) the policies this shard needs, run no episode (a cluster's first job).
    pub train_only: bool,
}

fn plan_of(a: &SweepArgs) -> Result<(Plan, PathBuf, PathBuf)> {
    let spec = SweepSpec::load(&a.spec)?;
    let phrases = a.prompts.as_deref().map(load_prompt_file).transpose()?.unwrap_or_default();
    let out = a.out.clone().unwrap_or_else(|| PathBuf::from("results/sweeps").join(&spec.name));
    let models = a.models.clone().unwrap_or_else(|| PathBuf::from("results/sweeps/models"));
    let mut plan = Plan::new(spec, a.seed, &phrases)?;
    for d in drop_refused_phrases(&mut plan)? {
        eprintln!("sweep: arm not run, its phrase is refused by the affordance net's grounding: {d}");
    }
    Ok((plan, out, models))
}

/// Drops the arms whose phrase the learned affordance's grounding refuses (`Plan::drop_refused`,
/// `keypoints::grounding`), as the backend the arm's perception names would; one line each.
pub fn drop_refused_phrases(plan: &mut Plan) -> Result<Vec<String>> {
    let mut texts: HashMap<PathBuf, crate::keypoints::text::PromptEmbeddings> = HashMap::new();
    plan.drop_refused(&mut |m, phrase| {
        let Some(weights) = crate::keypoints::registry::affordance_weights(&m.perception.perception) else { return Ok(None) };
        let Some(vocabulary) = crate::keypoints::grounding::Vocabulary::beside(&weights)? else { return Ok(None) };
        let text = match texts.entry(weights) {
            std::collections::hash_map::Entry::Occupied(e) => e.into_mut(),
            std::collections::hash_map::Entry::Vacant(e) => e.insert(crate::keypoints::text::PromptEmbeddings::new(crate::keypoints::text::TextEncoder::installed()?).with_vocabulary(Some(vocabulary))),
        };
        Ok(text.ground(phrase).err().map(|e| e.to_string()))
    })
}

/// Every policy the plan's arms run: `stems[task][model]`, keyed with the renderer a default
/// one gets here (it renders the demonstrations the policies learn from).
fn stems(plan: &Plan, dir: &Path) -> Result<Vec<Vec<PathBuf>>> {
    let renderer = Renderer::new(Backend::Auto)?.adapter_and_driver();
    plan.tasks.iter().map(|tp| tp.models.iter().map(|m| models::path(dir, tp, m, &renderer)).collect()).collect()
}

/// The checkpoint each arm runs, with its test-time prompts in the reference.
fn arm_checkpoints(plan: &Plan, stems: &[Vec<PathBuf>], needed: &[Job]) -> Result<HashMap<(usize, usize), Arc<Checkpoint>>> {
    let mut loaded: HashMap<PathBuf, Arc<Checkpoint>> = HashMap::new();
    let mut out = HashMap::new();
    for j in needed {
        if out.contains_key(&(j.task, j.arm)) {
            continue;
        }
        let arm = &plan.tasks[j.task].arms[j.arm];
        let stem = &stems[j.task][arm.model];
        let base = match loaded.get(stem) {
            Some(c) => c.clone(),
            None => {
                let c = models::load(stem)?;
                loaded.insert(stem.clone(), c.clone());
                c
            }
        };
        let ckpt = match &arm.prompts {
            None => base,
            Some(p) => {
                // Its own copy (the weights are read-only; the reference's prompts differ).
                let mut c = Checkpoint::load(stem)?;
                // The phrases stand in for the canonical prompts; target prompts stay.
                for (to, phrase) in c.meta.reference.prompts.iter_mut().zip(p) {
                    to.clone_from(phrase);
                }
                Arc::new(c)
            }
        };
        out.insert((j.task, j.arm), ckpt);
    }
    Ok(out)
}

/// `sweep`: this shard's episodes (training what the cache lacks), then, unsharded, the report.
pub fn run(a: &SweepArgs, progress: &dyn Progress) -> Result<()> {
    let started = Instant::now();
    let (plan, out, model_dir) = plan_of(a)?;
    let stems = stems(&plan, &model_dir)?;
    records::claim(&out, &plan, &stems)?;
    let jobs = plan.shard_jobs(a.shard);
    // The policies this shard's jobs run, trained where the cache lacks them.
    let mut needed: Vec<(usize, usize)> = jobs.iter().map(|j| (j.task, plan.tasks[j.task].arms[j.arm].model)).collect();
    needed.sort();
    needed.dedup();
    let mut trained = 0;
    let training = Instant::now();
    for &(t, m) in &needed {
        trained += models::ensure(&stems[t][m], &plan.tasks[t], &plan.tasks[t].models[m], a.retrain, progress)? as usize;
    }
    let training_s = training.elapsed().as_secs_f64();
    if a.train_only {
        println!("{} policies ready in {} ({trained} trained now)", needed.len(), model_dir.display());
        return Ok(());
    }
    let file = records::file(&out, a.shard);
    let have = records::read_resumable(&file)?;
    let keys: BTreeMap<_, Job> = jobs.iter().map(|j| (plan.key(j), *j)).collect();
    for r in &have {
        if !keys.contains_key(&records::key(r)) {
            return Err(Error::Runtime(format!("{}: holds an episode ({} / {} / {} / seed {}) this shard of the sweep does not run", file.display(), r.task, r.variant, r.split.name(), r.seed)));
        }
    }
    let done: std::collections::BTreeSet<_> = have.iter().map(records::key).collect();
    let pending: Vec<Job> = jobs.iter().filter(|j| !done.contains(&plan.key(j))).copied().collect();
    let ckpts = arm_checkpoints(&plan, &stems, &pending)?;
    let cells_total = jobs.iter().map(|j| (j.task, j.arm, j.split)).collect::<std::collections::BTreeSet<_>>().len();
    let mut left: BTreeMap<(usize, usize, usize), usize> = BTreeMap::new();
    for j in &pending {
        *left.entry((j.task, j.arm, j.split)).or_default() += 1;
    }
    let cells_done = Mutex::new((cells_total - left.len(), left));
    let bar = progress.phase("sweep", pending.len() as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template("{msg} [{bar:30}] {pos}/{len} episodes, {per_sec}, ETA {eta}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    bar.set_message(format!("{}: cells {}/{cells_total}", plan.spec.name, cells_total - cells_done.lock().map(|c| c.1.len()).unwrap_or(0)));
    if !have.is_empty() {
        println!("resuming {}: {} of {} episodes already recorded", file.display(), have.len(), jobs.len());
    }
    let init = || Renderer::new(Backend::Auto).map(|r| (r, HashMap::<(usize, usize), KeypointAgent>::new()));
    let episode = |(renderer, agents): &mut (Renderer, HashMap<(usize, usize), KeypointAgent>), j: Job| -> Result<(Job, EpisodeRecord)> {
        let tp = &plan.tasks[j.task];
        let arm = &tp.arms[j.arm];
        let agent = match agents.entry((j.task, j.arm)) {
            std::collections::hash_map::Entry::Occupied(e) => e.into_mut(),
            std::collections::hash_map::Entry::Vacant(e) => {
                let agent = KeypointAgent::new(ckpts[&(j.task, j.arm)].clone())?;
                e.insert(match arm.te_decay {
                    Some(k) => agent.with_te_decay(k),
                    None => agent,
                })
            }
        };
        let split = plan.split(&j);
        let k = tp.setup.task.config().objects.get(split).len();
        let mut env = crate::task::SimEnv::new(tp.setup.task.clone(), &arm.scene, tp.setup.robot.clone(), Some(renderer));
        let r = rollout(&mut env, agent, &RolloutOptions::new(split, j.i % k, plan.seeds.seed(j.i)).variant(&arm.name), &mut ())?;
        Ok((j, records::slim(r.record)))
    };
    let sink = |(j, rec): (Job, EpisodeRecord)| -> Result<()> {
        records::append(&file, &rec)?;
        bar.inc(1);
        if let Ok(mut c) = cells_done.lock() {
            let cell = (j.task, j.arm, j.split);
            let finished = c.1.get_mut(&cell).map(|n| {
                *n -= 1;
                *n == 0
            });
            if finished == Some(true) {
                c.1.remove(&cell);
                c.0 += 1;
                bar.set_message(format!("{}: cells {}/{cells_total}", plan.spec.name, c.0));
            }
        }
        Ok(())
    };
    crate::par::for_each_sunk(pending.clone(), init, episode, sink)?;
    bar.finish_and_clear();
    records::log_run(&out, a.shard, records::Timing { seconds: started.elapsed().as_secs_f64(), training_seconds: training_s }, pending.len(), have.len(), trained)?;
    println!("{}: {} episodes run now, {} resumed, {} policies trained, {:.0} s", file.display(), pending.len(), have.len(), trained, started.elapsed().as_secs_f64());
    if a.shard == Shard::ALL {
        let all = records::read_resumable(&file)?;
        finish(&plan, &out, all)?;
    } else {
        println!("shard {} done; when every shard is, join them with `afford2act sweep merge --spec {}`", a.shard.label(), a.spec.display());
    }
    Ok(())
}

/// `sweep merge`: every shard's records → the unsharded run's `episodes.jsonl` and report.
pub fn merge(a: &SweepArgs) -> Result<()> {
    let (plan, out, model_dir) = plan_of(a)?;
    // The shards' runs wrote plan.json: merging under another spec is refused, not mixed.
    records::claim(&out, &plan, &stems(&plan, &model_dir)?)?;
    let mut all = Vec::new();
    let files = records::shard_files(&out)?;
    if files.is_empty() {
        return Err(Error::Runtime(format!("{}: no episodes.shard-*-of-*.jsonl to merge", out.display())));
    }
    for f in &files {
        all.extend(records::read_resumable(f)?);
    }
    println!("merging {} shard files ({} records)", files.len(), all.len());
    finish(&plan, &out, all)
}

/// Checks that `records` hold every episode of the plan once, writes them in the plan's order
/// as `episodes.jsonl` and the report beside them.
fn finish(plan: &Plan, out: &Path, records: Vec<EpisodeRecord>) -> Result<()> {
    let ordered = records::in_plan_order(plan, records)?;
    records::write_ordered(&out.join("episodes.jsonl"), &ordered)?;
    let arms: Vec<ArmInfo> = plan
        .tasks
        .iter()
        .flat_map(|tp| tp.arms.iter().map(move |a| ArmInfo { task: tp.setup.name().to_string(), name: a.name.clone(), value: a.value, changes: a.changes.clone() }))
        .collect();
    let report = SweepReport::of(&plan.spec.name, &plan.spec.description, &plan.seeds, &arms, &ordered);
    crate::eval::sweep::write(out, &report)?;
    print!("{}", crate::eval::sweep::markdown(&report));
    println!("\nwritten to {}", out.display());
    Ok(())
}
