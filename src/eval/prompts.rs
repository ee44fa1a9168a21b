//! How well the text encoder separates the tasks' affordance prompts, with raw identifiers and
//! with the template sentence: for every paraphrase in the task files, is the nearest canonical
//! prompt (by cosine) its own affordance, and by what margin?

use std::path::Path;

use serde::Serialize;

use crate::config::task::TaskConfig;
use crate::error::{Error, Result};
use crate::keypoints::normalize_prompt;
use crate::keypoints::text::{TextEncoder, cosine, prompt_sentence};

#[derive(Debug, Clone, Serialize)]
pub struct PromptRow {
    pub prompt: String,
    pub affordance: String,
    pub raw_nearest: String,
    pub raw_margin: f32,
    pub template_nearest: String,
    pub template_margin: f32,
}

#[derive(Debug, Clone, Serialize)]
pub struct PromptReport {
    pub canonical: Vec<String>,
    pub rows: Vec<PromptRow>,
    pub raw_accuracy: f64,
    pub template_accuracy: f64,
    pub template: String,
}

/// Every paraphrase (train and eval lists) with the affordance it stands for: itself when it is
/// one of its task's canonical prompts, else the task's last (tool-use) prompt.
pub fn labelled_prompts(tasks: &[TaskConfig]) -> (Vec<String>, Vec<(String, String)>) {
    let mut canonical: Vec<String> = Vec::new();
    let mut pairs: Vec<(String, String)> = Vec::new();
    for t in tasks {
        for c in &t.prompts.canonical {
            if !canonical.contains(c) {
                canonical.push(c.clone());
            }
        }
        let last = t.prompts.canonical.last().expect("validated: at least one prompt");
        for p in t.prompts.train.iter().chain(&t.prompts.eval) {
            let aff = if t.prompts.canonical.contains(p) { p.clone() } else { last.clone() };
            if !pairs.iter().any(|(q, _)| q == p) && !canonical.contains(p) {
                pairs.push((p.clone(), aff));
            }
        }
    }
    (canonical, pairs)
}

fn nearest(e: &TextEncoder, canonical: &[String], pairs: &[(String, String)], f: &dyn Fn(&str) -> String) -> Result<Vec<(String, f32)>> {
    let c = e.embed(&canonical.iter().map(|s| f(s)).collect::<Vec<_>>())?;
    let p = e.embed(&pairs.iter().map(|(s, _)| f(s)).collect::<Vec<_>>())?;
    Ok(pairs
        .iter()
        .zip(&p)
        .map(|((_, aff), v)| {
            let sims: Vec<f32> = c.iter().map(|w| cosine(v, w)).collect();
            let best = (0..sims.len()).max_by(|&a, &b| sims[a].total_cmp(&sims[b])).expect("canonical prompts");
            let own = canonical.iter().position(|x| x == aff).expect("affordance is canonical");
            let other = sims.iter().enumerate().filter(|(i, _)| *i != own).map(|(_, s)| *s).fold(f32::MIN, f32::max);
            (canonical[best].clone(), sims[own] - other)
        })
        .collect())
}

pub fn study(e: &TextEncoder, tasks: &[TaskConfig]) -> Result<PromptReport> {
    let (canonical, pairs) = labelled_prompts(tasks);
    if pairs.is_empty() {
        return Err(Error::Runtime("no paraphrases in the task files".into()));
    }
    let raw = nearest(e, &canonical, &pairs, &|s| s.to_string())?;
    let tpl = nearest(e, &canonical, &pairs, &|s| prompt_sentence(s))?;
    let rows: Vec<PromptRow> = pairs
        .iter()
        .zip(raw.iter().zip(&tpl))
        .map(|((p, a), ((rn, rm), (tn, tm)))| PromptRow { prompt: p.clone(), affordance: a.clone(), raw_nearest: rn.clone(), raw_margin: *rm, template_nearest: tn.clone(), template_margin: *tm })
        .collect();
    let acc = |f: &dyn Fn(&PromptRow) -> bool| rows.iter().filter(|r| f(r)).count() as f64 / rows.len() as f64;
    Ok(PromptReport {
        raw_accuracy: acc(&|r| normalize_prompt(&r.raw_nearest) == normalize_prompt(&r.affordance)),
        template_accuracy: acc(&|r| normalize_prompt(&r.template_nearest) == normalize_prompt(&r.affordance)),
        canonical,
        rows,
        template: prompt_sentence("<words>"),
    })
}

pub fn write(dir: &Path, r: &PromptReport) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let jp = dir.join("prompts.json");
    std::fs::write(&jp, serde_json::to_string_pretty(r).map_err(|e| Error::Runtime(e.to_string()))? + "\n").map_err(|e| Error::io(&jp, e))?;
    let mut md = format!(
        "# Prompt embeddings (all-MiniLM-L6-v2)\n\nNearest canonical prompt by cosine for every paraphrase in `tasks/*.toml`, raw identifier vs the template \"{}\". Margin = cos(own affordance) − max cos(other).\n\nAccuracy: raw {:.0}%, template {:.0}% ({} paraphrases, canonical: {}).\n\n| prompt | affordance | raw nearest | raw margin | template nearest | template margin |\n|---|---|---|---:|---|---:|\n",
        r.template,
        100.0 * r.raw_accuracy,
        100.0 * r.template_accuracy,
        r.rows.len(),
        r.canonical.join(", ")
    );
    for x in &r.rows {
        md += &format!("| `{}` | `{}` | `{}` | {:+.3} | `{}` | {:+.3} |\n", x.prompt, x.affordance, x.raw_nearest, x.raw_margin, x.template_nearest, x.template_margin);
    }
    let mp = dir.join("prompts.md");
    std::fs::write(&mp, md).map_err(|e| Error::io(&mp, e))
}
