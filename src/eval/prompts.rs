//! How well the text encoder separates the tasks' affordance prompts, with raw identifiers and
//! with the template sentence: for every paraphrase in the task files, is the nearest canonical
//! prompt (by cosine) its own affordance, and by what margin?

use std::path::Path;

use serde::Serialize;

use crate::config::task::TaskConfig;
use crate::error::{Error, Result};
use crate::keypoints::grounding::{Centre, MIN_MARGIN, Vocabulary};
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
        for p in t.prompts.train.iter().chain(&t.prompts.eval) {
            let aff = t.prompts.label_of(p);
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

/// One prompt grounded in the affordance net's vocabulary (`keypoints::grounding`).
#[derive(Debug, Clone, Serialize)]
pub struct GroundingRow {
    pub prompt: String,
    /// `leave-one-out` (a training phrase, grounded in the vocabulary without it) or `eval`
    /// (a task file's held-out paraphrase, in the whole vocabulary).
    pub kind: String,
    pub affordance: String,
    pub label: String,
    pub nearest: String,
    pub runner_up: String,
    pub margin: f32,
    pub correct: bool,
    /// Refused at `min_margin`.
    pub refused: bool,
}

#[derive(Debug, Clone, Serialize)]
pub struct GroundingReport {
    pub vocabulary: String,
    pub phrases: usize,
    /// Leave-one-out rows without centring (the comparison that chose it): how many ground to
    /// their own label at all, how many right at the margin the rule gives them, and that margin.
    pub uncentred_loo_right: usize,
    pub uncentred_loo_accepted: usize,
    pub uncentred_margin: f32,
    /// The margin the leave-one-out rows call for (`margin_rule`).
    pub chosen_margin: f32,
    /// The margin the backends use (`grounding::MIN_MARGIN`).
    pub min_margin: f32,
    pub rows: Vec<GroundingRow>,
}

/// The refusal margin the training phrases call for: the smallest hundredth above the margin of
/// every leave-one-out phrase grounded to a wrong label (at least 0.01), so that none of them
/// would be used.
pub fn margin_rule(loo: &[GroundingRow]) -> f32 {
    let worst = loo.iter().filter(|r| !r.correct).map(|r| r.margin).fold(0.0f32, f32::max);
    ((worst * 100.0).floor() + 1.0) / 100.0
}

/// Leave-one-out over the vocabulary's non-label phrases (the evidence `MIN_MARGIN` is chosen
/// on), then every task's `eval` paraphrases in the whole vocabulary (never used to choose).
pub fn grounding_study(e: &TextEncoder, vocab: &Vocabulary, tasks: &[TaskConfig]) -> Result<GroundingReport> {
    let phrases: Vec<String> = vocab.phrases.iter().map(|p| p.phrase.clone()).collect();
    let emb = e.embed(&phrases.iter().map(|p| prompt_sentence(p)).collect::<Vec<_>>())?;
    let row = |kind: &str, prompt: &str, affordance: &str, v: &Vocabulary, pe: &[Vec<f32>], own: &[f32], centre: Centre| -> Result<GroundingRow> {
        // Grounded at margin 0 (never refused) to see where it lands; refusal is read off.
        let g = v.ground_with(prompt, own, pe, f32::MIN, centre)?;
        Ok(GroundingRow { prompt: prompt.into(), kind: kind.into(), affordance: normalize_prompt(affordance), correct: g.label == normalize_prompt(affordance), refused: !g.exact && g.margin < MIN_MARGIN, label: g.label, nearest: g.nearest, runner_up: g.runner_up, margin: g.margin })
    };
    let loo = |centre: Centre| -> Result<Vec<GroundingRow>> {
        let mut rows = Vec::new();
        for (i, p) in vocab.phrases.iter().enumerate() {
            let Some(v) = vocab.without(&p.phrase) else { continue };
            let pe: Vec<Vec<f32>> = emb.iter().enumerate().filter(|(j, _)| *j != i).map(|(_, x)| x.clone()).collect();
            rows.push(row("leave-one-out", &p.phrase, &p.label, &v, &pe, &emb[i], centre)?);
        }
        Ok(rows)
    };
    let plain = loo(Centre::None)?;
    let plain_margin = margin_rule(&plain);
    let mut rows = loo(Centre::VocabularyMean)?;
    let (_, pairs) = labelled_prompts(tasks);
    let held: Vec<&(String, String)> = pairs.iter().filter(|(p, _)| tasks.iter().any(|t| t.prompts.eval.contains(p))).collect();
    let he = e.embed(&held.iter().map(|(p, _)| prompt_sentence(p)).collect::<Vec<_>>())?;
    for ((p, a), v) in held.iter().zip(&he) {
        rows.push(row("eval", p, a, vocab, &emb, v, Centre::VocabularyMean)?);
    }
    let centred: Vec<GroundingRow> = rows.iter().filter(|r| r.kind == "leave-one-out").cloned().collect();
    Ok(GroundingReport {
        vocabulary: vocab.source.display().to_string(),
        phrases: phrases.len(),
        uncentred_loo_right: plain.iter().filter(|r| r.correct).count(),
        uncentred_loo_accepted: plain.iter().filter(|r| r.correct && r.margin >= plain_margin).count(),
        uncentred_margin: plain_margin,
        chosen_margin: margin_rule(&centred),
        min_margin: MIN_MARGIN,
        rows,
    })
}

pub fn write_grounding(dir: &Path, r: &GroundingReport) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let jp = dir.join("grounding.json");
    std::fs::write(&jp, serde_json::to_string_pretty(r).map_err(|e| Error::Runtime(e.to_string()))? + "\n").map_err(|e| Error::io(&jp, e))?;
    let count = |kind: &str, f: &dyn Fn(&GroundingRow) -> bool| r.rows.iter().filter(|x| x.kind == kind && f(x)).count();
    let mut md = format!(
        "# Prompt grounding in the affordance net's vocabulary\n\n`afford2act prompts`: each prompt's template sentence against the {} training phrases of `{}` (MiniLM cosine after subtracting the vocabulary's mean embedding); the nearest phrase's label is what the net is conditioned on, refused when it beats the best other label by less than the margin. Leave-one-out rows ground a training phrase in the vocabulary without it (and the mean without it): the evidence the margin is chosen on (the smallest hundredth above every wrong row's margin: {:.2}; the backends use {:.2}). Eval rows are the task files' held-out paraphrases, never used to choose.\n\nWithout centring, leave-one-out: {} of {} to their own label, {} of them accepted at the margin the rule gives ({:.2}).\n\n",
        r.phrases, r.vocabulary, r.chosen_margin, r.min_margin, r.uncentred_loo_right, r.rows.iter().filter(|x| x.kind == "leave-one-out").count(), r.uncentred_loo_accepted, r.uncentred_margin
    );
    for kind in ["leave-one-out", "eval"] {
        let n = count(kind, &|_| true);
        md += &format!(
            "**{kind}**: {} of {n} grounded to their own label, {} refused, {} to a wrong label and used.\n\n",
            count(kind, &|x| x.correct && !x.refused),
            count(kind, &|x| x.refused),
            count(kind, &|x| !x.correct && !x.refused)
        );
    }
    md += "| prompt | rows | affordance | grounded | via | runner-up | margin | outcome |\n|---|---|---|---|---|---|---:|---|\n";
    for x in &r.rows {
        let outcome = match (x.refused, x.correct) {
            (true, _) => "refused",
            (false, true) => "right",
            (false, false) => "**wrong**",
        };
        md += &format!("| `{}` | {} | `{}` | `{}` | `{}` | `{}` | {:+.3} | {outcome} |\n", x.prompt, x.kind, x.affordance, x.label, x.nearest, x.runner_up, x.margin);
    }
    let mp = dir.join("grounding.md");
    std::fs::write(&mp, md).map_err(|e| Error::io(&mp, e))
}
