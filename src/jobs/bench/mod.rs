//! `bench`: every benchmark suite in one list. `quick` and `paper` are the closed-loop policy
//! benchmark (tables and plots in `<out>`, default `results/<suite>`); the others are speed
//! suites whose figures go to `<out>/<suite>.{json,md}` (default `results/bench/`) with the
//! machine they ran on. (Criterion-style statistics are overkill here: each figure is a
//! throughput over thousands of iterations, repeated and reported as the median.)

pub mod perception;
pub mod policy;
pub mod train_step;
pub mod rtde;
pub mod speed;

use std::path::{Path, PathBuf};

use serde::Serialize;

use crate::config::SceneConfig;
use crate::error::{Error, Result};
use crate::jobs::Progress;
use crate::render::Backend;
use crate::sim::Robot;

#[derive(Debug, Clone, Serialize)]
pub struct Figure {
    pub name: String,
    pub value: f64,
    pub unit: String,
    /// The target the issue sets (same unit), if any.
    pub target: Option<f64>,
    pub meets_target: Option<bool>,
    pub detail: String,
}

impl Figure {
    pub fn new(name: &str, value: f64, unit: &str, target: Option<f64>, detail: String) -> Self {
        Figure {
            name: name.into(),
            value,
            unit: unit.into(),
            target,
            meets_target: target.map(|t| value >= t),
            detail,
        }
    }
}

/// The median (upper of the two middle values; NaN for none).
pub(crate) fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
}


#[derive(Serialize)]
struct Report<'a> {
    suite: &'a str,
    machine: crate::eval::provenance::Machine,
    provenance: crate::eval::provenance::Provenance,
    figures: &'a [Figure],
}

/// The figures as aligned text lines for the terminal (the files have the full table).
pub fn summary(figures: &[Figure]) -> String {
    let (nw, uw) = figures.iter().fold((0, 0), |(n, u), f| (n.max(f.name.len()), u.max(f.unit.len())));
    let mut out = String::new();
    for f in figures {
        // Rates run to thousands, latencies to fractions of a millisecond.
        let digits = if f.value.abs() >= 1000.0 { 0 } else if f.value.abs() >= 10.0 { 1 } else { 3 };
        let target = f.target.map_or(String::new(), |t| format!(" (target {t}{})", f.meets_target.map_or("", |m| if m { ": met" } else { ": missed" })));
        out += &format!("{:<nw$} {:>10.digits$} {:<uw$}{target}  {}\n", f.name, f.value, f.unit, f.detail);
    }
    out
}

/// A figure as the Markdown table shows it: one decimal, but three significant digits below
/// 10 (a 0.048 ms policy step must not read "0.0").
fn shown(v: f64) -> String {
    if v.abs() >= 10.0 || v == 0.0 || !v.is_finite() {
        format!("{v:.1}")
    } else {
        let decimals = (2 - v.abs().log10().floor() as i32).max(1) as usize;
        format!("{v:.decimals$}")
    }
}

/// Writes `<dir>/<suite>.json` and `<dir>/<suite>.md`.
pub fn write(dir: &Path, suite: &str, figures: &[Figure]) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let m = crate::eval::provenance::machine();
    let json = serde_json::to_string_pretty(&Report { suite, machine: m.clone(), provenance: crate::eval::provenance::rendering(), figures }).map_err(|e| Error::Runtime(e.to_string()))?;
    let jp = dir.join(format!("{suite}.json"));
    std::fs::write(&jp, json + "\n").map_err(|e| Error::io(&jp, e))?;
    let mut md = format!("# Benchmark `{suite}`\n\nMachine: {} ({} cores), {}, {} build.\n\n", m.cpu, m.cores, m.os, m.profile);
    md += "| figure | value | unit | target | meets | detail |\n|---|---:|---|---:|---|---|\n";
    for f in figures {
        let target = f.target.map_or("-".into(), |t| format!("{t}"));
        let meets = f.meets_target.map_or("-", |b| if b { "yes" } else { "no" });
        md += &format!("| {} | {} | {} | {} | {} | {} |\n", f.name, shown(f.value), f.unit, target, meets, f.detail);
    }
    let mp = dir.join(format!("{suite}.md"));
    std::fs::write(&mp, md).map_err(|e| Error::io(&mp, e))?;
    Ok(())
}

impl Figure {
    /// A figure where higher is better (a rate): it meets `target` when `value ≥ target`.
    pub fn at_least(name: &str, value: f64, unit: &str, target: Option<f64>, detail: String) -> Self {
        Figure::new(name, value, unit, target, detail)
    }

    /// A figure where lower is better (a time): it meets `target` when `value ≤ target`.
    pub fn at_most(name: &str, value: f64, unit: &str, target: Option<f64>, detail: String) -> Self {
        Figure { meets_target: target.map(|t| value <= t), ..Figure::new(name, value, unit, target, detail) }
    }
}


/// A speed suite: the scene (default `scenes/default.toml`), `short` for fewer iterations.
type SpeedSuite = fn(&SceneConfig, bool, &dyn Progress) -> Result<Vec<Figure>>;

pub enum Suite {
    /// The closed-loop policy benchmark.
    Policy(fn() -> policy::Suite),
    Speed(SpeedSuite),
}

/// Every suite `bench --suite` runs. A new one is a function and a line here.
pub const SUITES: &[(&str, Suite)] = &[
    ("quick", Suite::Policy(policy::Suite::quick)),
    ("paper", Suite::Policy(policy::Suite::paper)),
    ("gate", Suite::Policy(policy::Suite::gate)),
    ("sim", Suite::Speed(sim)),
    ("render", Suite::Speed(render)),
    ("tasks", Suite::Speed(tasks)),
    ("policy", Suite::Speed(policy_speed)),
    ("train-step", Suite::Speed(|_, short, _| train_step::suite(short))),
    ("perception", Suite::Speed(perception::suite)),
    ("rtde", Suite::Speed(rtde_suite)),
];

fn sim(scene: &SceneConfig, short: bool, progress: &dyn Progress) -> Result<Vec<Figure>> {
    let robot = Robot::load(&scene.robot_path())?;
    let (steps, solves, repeats) = if short { (500, 5_000, 1) } else { (4_000, 50_000, 5) };
    let bar = progress.phase("physics, ik", 2);
    let physics = speed::physics_rate(scene, 20, steps, repeats)?;
    bar.inc(1);
    let ik = speed::ik_rate(&robot, solves, repeats)?;
    bar.finish_and_clear();
    Ok(vec![physics, ik])
}

fn render(scene: &SceneConfig, short: bool, _: &dyn Progress) -> Result<Vec<Figure>> {
    let frames = if short { 20 } else { 200 };
    let mut figures = Vec::new();
    for b in [Backend::Gl, Backend::Vulkan] {
        match speed::render_rate(scene, b, frames) {
            Ok(f) => figures.extend(f),
            Err(e) => eprintln!("render bench on {b:?} skipped: {e}"),
        }
    }
    if figures.is_empty() {
        return Err(Error::Runtime("render bench: no backend could render".into()));
    }
    Ok(figures)
}

fn tasks(_: &SceneConfig, short: bool, _: &dyn Progress) -> Result<Vec<Figure>> {
    let n = if short { 2 } else { 10 };
    let mut figures = Vec::new();
    for path in crate::task::shipped_paths() {
        figures.extend(speed::task_rate(&path, n, Backend::Auto)?);
    }
    Ok(figures)
}

fn policy_speed(_: &SceneConfig, short: bool, _: &dyn Progress) -> Result<Vec<Figure>> {
    speed::policy_rate(Path::new("tasks/lift.toml"), if short { 10 } else { 40 })
}

fn rtde_suite(scene: &SceneConfig, short: bool, _: &dyn Progress) -> Result<Vec<Figure>> {
    let robot = Robot::load(&scene.robot_path())?;
    rtde::rtde_latency(&robot, if short { 2.0 } else { 10.0 })
}

pub struct BenchArgs {
    pub suite: String,
    pub scene: Option<PathBuf>,
    pub out: Option<PathBuf>,
    pub check: Option<PathBuf>,
    pub short: bool,
}

/// `bench --suite <name>`.
pub fn run(a: &BenchArgs, progress: &dyn Progress) -> Result<()> {
    let suite = SUITES.iter().find(|(n, _)| *n == a.suite).map(|(_, s)| s).ok_or_else(|| {
        let known: Vec<&str> = SUITES.iter().map(|(n, _)| *n).collect();
        Error::Runtime(format!("unknown bench suite '{}' (available: {})", a.suite, known.join(", ")))
    })?;
    match suite {
        Suite::Policy(make) => {
            let out = a.out.clone().unwrap_or_else(|| PathBuf::from("results").join(&a.suite));
            let table = policy::run_suite(&make(), a.scene.as_deref(), &out, progress)?;
            print!("{}", crate::eval::report::markdown(&table));
            println!("\nwritten to {}", out.display());
            if let Some(reference) = &a.check {
                check(&table, &out, reference)?;
            }
        }
        Suite::Speed(f) => {
            if a.check.is_some() {
                let policy: Vec<&str> = SUITES.iter().filter(|(_, s)| matches!(s, Suite::Policy(_))).map(|(n, _)| *n).collect();
                return Err(Error::Runtime(format!("--check applies to the policy suites ({}), not to '{}'", policy.join(", "), a.suite)));
            }
            let out = a.out.clone().unwrap_or_else(|| PathBuf::from("results/bench"));
            let scene = crate::jobs::scene_or_default(a.scene.as_deref())?;
            let figures = f(&scene, a.short, progress)?;
            print!("{}", summary(&figures));
            write(&out, &a.suite, &figures)?;
            println!("written to {}", out.display());
        }
    }
    Ok(())
}

/// The regression gate: this run's table and records (`out`) against a reference table and
/// the `episodes.jsonl` beside it.
fn check(table: &crate::eval::report::Table, out: &Path, reference: &Path) -> Result<()> {
    use crate::eval::report;
    let rt: report::Table = serde_json::from_str(&crate::error::read_text(reference)?).map_err(|e| Error::Parse { path: reference.to_path_buf(), message: e.to_string() })?;
    let refs = report::read_records(&reference.with_file_name("episodes.jsonl"))?;
    let cur = report::read_records(&out.join("episodes.jsonl"))?;
    let gate = report::regressions(table, &rt, &cur, &refs, 0.05);
    for n in &gate.notes {
        println!("note: {n}");
    }
    if !gate.failures.is_empty() {
        return Err(Error::Runtime(format!("regression against {}:\n{}", reference.display(), gate.failures.join("\n"))));
    }
    println!("no significant drop against {} ({} rows, {} paired episodes; McNemar one-sided, Holm, alpha 0.05)", reference.display(), rt.rows.len(), refs.len());
    Ok(())
}

#[cfg(test)]
mod tests {
    #[test]
    fn small_figures_keep_three_significant_digits() {
        assert_eq!(super::shown(0.048008), "0.0480");
        assert_eq!(super::shown(5.737), "5.74");
        assert_eq!(super::shown(0.7), "0.700");
        assert_eq!(super::shown(37.94), "37.9");
        assert_eq!(super::shown(207.5), "207.5");
        assert_eq!(super::shown(0.0), "0.0");
    }

    #[test]
    fn check_on_a_speed_suite_names_the_policy_suites_from_the_table() {
        let a = super::BenchArgs { suite: "sim".into(), scene: None, out: None, check: Some("results/reference/table.json".into()), short: true };
        let err = super::run(&a, &crate::jobs::Quiet).unwrap_err().to_string();
        assert!(err.contains("policy suites (quick, paper, gate), not to 'sim'"), "{err}");
    }
}
