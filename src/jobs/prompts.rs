//! `prompts`: every task prompt embedded with MiniLM; the nearest canonical prompt of each
//! paraphrase, raw and in the template sentence, and how each grounds in the shipped affordance
//! net's vocabulary (the studies are `eval::prompts`).

use std::path::{Path, PathBuf};

use crate::config::task::TaskConfig;
use crate::error::Result;
use crate::keypoints::text::TextEncoder;

pub fn run(tasks: &[PathBuf], out: &Path) -> Result<()> {
    let files = if tasks.is_empty() { crate::task::shipped_paths() } else { tasks.to_vec() };
    let cfgs = files.iter().map(|f| TaskConfig::load(f)).collect::<Result<Vec<_>>>()?;
    let t0 = std::time::Instant::now();
    let enc = TextEncoder::installed()?;
    let load_ms = t0.elapsed().as_secs_f64() * 1e3;
    let report = crate::eval::prompts::study(&enc, &cfgs)?;
    println!(
        "MiniLM loaded in {load_ms:.0} ms; nearest canonical prompt correct: raw {:.0}%, template {:.0}% ({} paraphrases)",
        100.0 * report.raw_accuracy,
        100.0 * report.template_accuracy,
        report.rows.len()
    );
    for r in &report.rows {
        println!("  {:<16} ({:<8}) raw -> {:<8} {:+.3}   template -> {:<8} {:+.3}", r.prompt, r.affordance, r.raw_nearest, r.raw_margin, r.template_nearest, r.template_margin);
    }
    crate::eval::prompts::write(out, &report)?;
    // The shipped affordance net's vocabulary: how each prompt grounds in it.
    let weights = Path::new(crate::keypoints::AFFORDANCE_MODEL);
    match crate::keypoints::grounding::Vocabulary::beside(weights)? {
        Some(v) => {
            let g = crate::eval::prompts::grounding_study(&enc, &v, &cfgs)?;
            for r in &g.rows {
                println!("  {:<16} {:<13} -> {:<8} via {:<10} margin {:+.3}{}", r.prompt, r.kind, r.label, r.nearest, r.margin, if r.refused { " (refused)" } else if r.correct { "" } else { " (WRONG)" });
            }
            println!("refusal margin the leave-one-out rows call for: {:.2} (the backends use {:.2})", g.chosen_margin, g.min_margin);
            crate::eval::prompts::write_grounding(out, &g)?;
        }
        None => println!("{}: no vocabulary beside the weights; grounding not studied", weights.display()),
    }
    println!("written to {}", out.display());
    Ok(())
}
