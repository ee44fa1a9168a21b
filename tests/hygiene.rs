//! Split hygiene over the shipped files: no unseen or novel instance is a training instance,
//! every never-seen family is absent from every training set (the learned nets' renders
//! included), and every task's novel split has a never-seen instance.

use crate::common;

use afford2act::config::SceneConfig;
use afford2act::config::task::TaskConfig;
use afford2act::task::hygiene::{PerceptionFamilies, TrainingSets, check};
use common::path;

fn shipped_tasks() -> Vec<TaskConfig> {
    afford2act::task::TASKS.iter().map(|t| TaskConfig::load(&path(&format!("tasks/{t}.toml"))).unwrap()).collect()
}

fn shipped_scenes() -> Vec<SceneConfig> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(path("scenes")).unwrap() {
        let p = e.unwrap().path();
        if p.extension().is_some_and(|x| x == "toml") {
            out.push(SceneConfig::load(&p).unwrap());
        }
    }
    out.sort_by(|a, b| a.name.cmp(&b.name));
    assert!(out.len() >= 5, "scenes/ lost files");
    out
}

fn models() -> Vec<PerceptionFamilies> {
    let m = |f: &str| path(&format!("models/{f}.safetensors")).display().to_string();
    PerceptionFamilies::of_models(&[&m("affordance"), &m("descriptors")]).unwrap()
}

#[test]
fn every_shipped_task_and_scene_keeps_its_splits_clean() {
    let tasks = shipped_tasks();
    let scenes = shipped_scenes();
    let perception = models();
    assert_eq!(perception.len(), 2, "both shipped nets have records with their families");
    let t: Vec<&TaskConfig> = tasks.iter().collect();
    let s: Vec<&SceneConfig> = scenes.iter().collect();
    for task in &tasks {
        check(task, &TrainingSets { tasks: &t, scenes: &s, perception: &perception }).unwrap();
    }
}

/// A shipped task file with one line replaced, loaded from a temporary copy.
fn edited(task: &str, from: &str, to: &str) -> TaskConfig {
    let src = path(&format!("tasks/{task}.toml"));
    let text = std::fs::read_to_string(&src).unwrap();
    assert!(text.contains(from), "{task}.toml no longer has {from}");
    let scratch = common::scratch();
    let dir = scratch.path().join(format!("afford2act-hygiene-{}-{task}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join(format!("{task}.toml"));
    std::fs::write(&p, text.replace(from, to).replace("../scenes/", &format!("{}/", path("scenes").display()))).unwrap();
    TaskConfig::load(&p).unwrap()
}

fn refused(task: &TaskConfig, scenes: &[&SceneConfig], perception: &[PerceptionFamilies]) -> String {
    let tasks = shipped_tasks();
    let mut t: Vec<&TaskConfig> = tasks.iter().filter(|x| x.name != task.name).collect();
    t.push(task);
    let e = check(task, &TrainingSets { tasks: &t, scenes, perception }).unwrap_err().to_string();
    assert!(e.contains(&task.source.display().to_string()), "names the file: {e}");
    e
}

#[test]
fn another_tasks_seen_instance_is_not_novel() {
    // The shipped files once had lift's novel pitcher#1, which is pour's seen pitcher#1.
    let lift = edited("lift", r#"{ family = "pitcher", seed = 21, novelty = "policy" }"#, r#"{ family = "pitcher", seed = 1, novelty = "policy" }"#);
    let e = refused(&lift, &[], &[]);
    assert!(e.contains("objects.novel[1]") && e.contains("pitcher#1") && e.contains("pour"), "{e}");
}

#[test]
fn a_never_seen_family_in_training_clutter_or_renders_is_refused() {
    let kick = edited("kick", "", "");
    let mut scene = SceneConfig::load(&path("scenes/clutter.toml")).unwrap();
    scene.variation.clutter.as_mut().unwrap().families.push("can".into());
    let e = refused(&kick, &[&scene], &[]);
    assert!(e.contains("objects.novel[0].novelty") && e.contains("can") && e.contains("clutter.toml"), "{e}");
    let renders = PerceptionFamilies { record: "models/other.json".into(), families: vec!["ball".into(), "can".into()] };
    let e = refused(&kick, &[], &[renders]);
    assert!(e.contains("can") && e.contains("models/other.json"), "{e}");
    // Another task's seen family is a training family too, so at best policy-novel.
    let pour = edited("pour", r#"{ family = "mug", seed = 21, novelty = "policy" }"#, r#"{ family = "mug", seed = 21, novelty = "never_seen" }"#);
    let e = refused(&pour, &[], &[]);
    assert!(e.contains("mug") && e.contains("lift"), "{e}");
}

#[test]
fn a_novel_split_needs_a_never_seen_instance_and_every_instance_its_label() {
    let stir = edited("stir", r#"{ family = "spatula", seed = 1, novelty = "never_seen" }, { family = "ladle", seed = 1, novelty = "never_seen" }"#, r#"{ family = "mug", seed = 31, novelty = "policy" }, { family = "pitcher", seed = 31, novelty = "policy" }"#);
    let e = refused(&stir, &[], &[]);
    assert!(e.contains("objects.novel") && e.contains("never-seen"), "{e}");
    // A family among the task's own seen instances is no novel category.
    let stir = edited("stir", r#"{ family = "ladle", seed = 1, novelty = "never_seen" }"#, r#"{ family = "spoon", seed = 31, novelty = "policy" }"#);
    let e = refused(&stir, &[], &[]);
    assert!(e.contains("objects.novel[1].novelty") && e.contains("spoon"), "{e}");
    // A clutter shape seed is a training instance.
    let lift = edited("lift", r#"{ family = "mug", seed = 11 }"#, r#"{ family = "mug", seed = 50011 }"#);
    let scene = SceneConfig::load(&path("scenes/all_factors.toml")).unwrap();
    let e = refused(&lift, &[&scene], &[]);
    assert!(e.contains("objects.unseen[0]") && e.contains("all_factors.toml"), "{e}");
    // The label is required on novel instances and refused elsewhere, at load.
    let src = std::fs::read_to_string(path("tasks/cut.toml")).unwrap();
    let scratch = common::scratch();
    let dir = scratch.path().join(format!("afford2act-hygiene-{}-label", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join("cut.toml");
    std::fs::write(&p, src.replace(r#"{ family = "cleaver", seed = 2, novelty = "never_seen" }"#, r#"{ family = "cleaver", seed = 2 }"#)).unwrap();
    let e = TaskConfig::load(&p).unwrap_err().to_string();
    assert!(e.contains("objects.novel[1].novelty") && e.contains("cut.toml"), "{e}");
}

#[test]
fn a_record_without_families_cannot_vouch() {
    let scratch = common::scratch();
    let dir = scratch.path().join(format!("afford2act-hygiene-{}-rec", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join("old.json"), r#"{ "model": "affordance", "scene": "all_factors" }"#).unwrap();
    let w = dir.join("old.safetensors").display().to_string();
    let e = PerceptionFamilies::of_models(&[&w]).unwrap_err().to_string();
    assert!(e.contains("old.json") && e.contains("families"), "{e}");
}

#[test]
fn a_policy_answers_for_the_learned_stages_it_runs() {
    use afford2act::keypoints::registry::{AFFORDANCE_MODEL, DESCRIPTOR_MODEL, learned_models};
    assert!(learned_models("oracle").is_empty());
    assert_eq!(learned_models("learned-affordance"), vec![AFFORDANCE_MODEL]);
    assert_eq!(learned_models("learned-features"), vec![DESCRIPTOR_MODEL]);
    assert_eq!(learned_models("learned"), vec![AFFORDANCE_MODEL, DESCRIPTOR_MODEL]);
}
