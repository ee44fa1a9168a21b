//! Split hygiene: what a table may call unseen or novel, checked against every training set.
//!
//! Two kinds of novelty, named per instance in the task files (`types::Novelty`):
//! *policy-novel* instances are absent from the task's own demonstrations (a family none of
//! its seen instances has); *never-seen* ones are families absent from every training set:
//! every task's seen instances and props, every training scene's clutter, and the families in
//! the learned perception nets' training renders (their records' `families`). Whatever is
//! unseen or novel must also not be a training instance itself: another task's seen instance,
//! or a clutter instance (clutter draws its shape seeds from `CLUTTER_SEEDS`).
//!
//! `check` runs when a policy or perception training job starts, and a test runs it over
//! every shipped task and scene file.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use crate::config::SceneConfig;
use crate::config::task::{Instance, Novelty, Split, TaskConfig};
use crate::error::{Error, Result};
use crate::sim::variation::CLUTTER_SEEDS;

/// The object families a learned perception net's training renders held, from its record.
#[derive(Debug, Clone)]
pub struct PerceptionFamilies {
    pub record: PathBuf,
    pub families: Vec<String>,
}

impl PerceptionFamilies {
    /// The `families` of the JSON record beside each of `weights` that exists. A record made
    /// before the field was written cannot vouch for anything and is refused.
    pub fn of_models(weights: &[&str]) -> Result<Vec<PerceptionFamilies>> {
        let mut out = Vec::new();
        for w in weights {
            let record = Path::new(w).with_extension("json");
            let Ok(text) = std::fs::read_to_string(&record) else { continue };
            let v: serde_json::Value = serde_json::from_str(&text).map_err(|e| Error::invalid(&record, "record", e.to_string()))?;
            let families = v
                .get("families")
                .and_then(|f| serde_json::from_value::<Vec<String>>(f.clone()).ok())
                .ok_or_else(|| Error::invalid(&record, "families", "missing: the record does not say which object families its training renders held (retrain with `train-perception`)"))?;
            out.push(PerceptionFamilies { record, families });
        }
        Ok(out)
    }

}

/// Everything some model trains on.
pub struct TrainingSets<'a> {
    /// Every task whose seen instances (and props) are rendered for training.
    pub tasks: &'a [&'a TaskConfig],
    /// Scenes whose clutter appears in demonstrations or training renders.
    pub scenes: &'a [&'a SceneConfig],
    pub perception: &'a [PerceptionFamilies],
}

impl TrainingSets<'_> {
    /// Where each training family comes from (the first file that names it).
    fn families(&self) -> BTreeMap<String, String> {
        let mut out = BTreeMap::new();
        for t in self.tasks {
            let from = t.source.display().to_string();
            for i in t.objects.get(Split::Seen).iter().chain(t.props.values()) {
                out.entry(i.family.clone()).or_insert_with(|| format!("{from} (task '{}')", t.name));
            }
        }
        for s in self.scenes {
            for f in s.variation.clutter.iter().flat_map(|k| &k.families) {
                out.entry(f.clone()).or_insert_with(|| format!("{} (clutter)", s.source.display()));
            }
        }
        for p in self.perception {
            for f in &p.families {
                out.entry(f.clone()).or_insert_with(|| format!("{} (perception training renders)", p.record.display()));
            }
        }
        out
    }
}

/// Fails, naming `task`'s file and the instance, where its unseen or novel split claims more
/// than the training sets allow (see the module's rules).
pub fn check(task: &TaskConfig, sets: &TrainingSets) -> Result<()> {
    let file = &task.source;
    let training = sets.families();
    let own: Vec<&str> = task.objects.get(Split::Seen).iter().map(|i| i.family.as_str()).collect();
    let clutter: Vec<(&str, &SceneConfig)> = sets.scenes.iter().flat_map(|s| s.variation.clutter.iter().flat_map(move |k| k.families.iter().map(move |f| (f.as_str(), *s)))).collect();
    for split in [Split::Unseen, Split::Novel] {
        for (i, inst) in task.objects.get(split).iter().enumerate() {
            let field = format!("objects.{}[{i}]", split.name());
            if let Some(t) = sets.tasks.iter().find(|t| t.objects.get(Split::Seen).iter().any(|s| s.same(inst))) {
                return Err(Error::invalid(file, field, format!("{} is a seen (training) instance of task '{}' ({})", inst.name(), t.name, t.source.display())));
            }
            if let Some((_, s)) = clutter.iter().find(|(f, _)| *f == inst.family).filter(|_| CLUTTER_SEEDS.contains(&inst.seed)) {
                return Err(Error::invalid(file, field, format!("{} can be drawn as training clutter in {} (clutter seeds {CLUTTER_SEEDS:?})", inst.name(), s.source.display())));
            }
            if split == Split::Novel {
                novel(task, inst, &own, &training).map_err(|m| Error::invalid(file, format!("{field}.novelty"), m))?;
            }
        }
    }
    if !task.objects.get(Split::Novel).iter().any(|i| i.novelty == Some(Novelty::NeverSeen)) {
        return Err(Error::invalid(file, "objects.novel", "needs at least one never-seen instance (a family absent from every training set), reported on its own row"));
    }
    Ok(())
}

fn novel(task: &TaskConfig, inst: &Instance, own: &[&str], training: &BTreeMap<String, String>) -> std::result::Result<(), String> {
    if own.contains(&inst.family.as_str()) {
        return Err(format!("{}: family '{}' is among this task's seen instances, so it is not novel", inst.name(), inst.family));
    }
    match (inst.novelty, training.get(&inst.family)) {
        (Some(Novelty::NeverSeen), Some(from)) => Err(format!("{} is called never_seen, but family '{}' is in a training set: {from}", inst.name(), inst.family)),
        (None, _) => Err(format!("{} in task '{}' does not say what it is new to", inst.name(), task.name)),
        _ => Ok(()),
    }
}

/// `check` for a policy training job on `scene` whose perception runs the learned `models`
/// (weights paths; none for the oracle): the task against every shipped task that loads from
/// the working directory (the perception nets train on all of them), the scene's clutter and
/// those models' records. The test over the shipped files checks the shipped nets always.
pub fn check_training(task: &TaskConfig, scene: &SceneConfig, models: &[&str]) -> Result<()> {
    let shipped: Vec<TaskConfig> = crate::task::shipped_paths().iter().filter(|p| p.exists()).map(|p| TaskConfig::load(p)).collect::<Result<_>>()?;
    // The job's own file stands for the shipped one of its name (a user's edited copy).
    let mut tasks: Vec<&TaskConfig> = shipped.iter().filter(|t| t.name != task.name).collect();
    tasks.push(task);
    let perception = PerceptionFamilies::of_models(models)?;
    check(task, &TrainingSets { tasks: &tasks, scenes: &[scene], perception: &perception })
}
