//! Prompt grounding for the learned affordance backends. The net knows the affordance labels it
//! was trained on (`hold`, `pour`, …) and, through FiLM, the embeddings of the phrases that
//! stood for them; on a phrase it never saw it lights whatever that embedding happens to be near
//! in its own input space, which is not what the phrase means (held-out paraphrases: 4 of 12
//! reached the canonical mask). So a prompt is first *grounded*: its MiniLM template sentence is
//! compared with every training phrase's, the nearest phrase's label wins, and the net is
//! conditioned on that label's embedding. Language generalises in the pretrained encoder, where
//! it can; a prompt that sits about as near two labels is refused, not guessed.
//!
//! Cosines are taken after subtracting the vocabulary's mean embedding: every template sentence
//! shares "an object part used to", which otherwise dominates them (all cosines 0.6–0.9, the
//! margins a few hundredths). Centring, the margin and the template were compared by
//! leave-one-out over the training phrases only (`eval::prompts::grounding_study`).
//!
//! The training phrases are the net's vocabulary: `train-perception` writes them to the model's
//! JSON record (`phrases`), read back from beside the weights.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::keypoints::normalize_prompt;
use crate::keypoints::text::cosine;

/// A prompt is refused when its nearest label beats every other by less than this cosine.
/// Chosen on the training phrases alone, by leave-one-out (`eval::prompts::grounding_study`,
/// README "Keypoints"): the smallest hundredth that refuses every held-out training phrase the
/// rest of the vocabulary would ground to a wrong label.
pub const MIN_MARGIN: f32 = 0.10;

/// What is subtracted from every embedding before the cosines.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum Centre {
    /// Nothing: plain cosines of the template sentences.
    None,
    /// The mean of the vocabulary's phrase embeddings (the default).
    VocabularyMean,
}

/// One phrase the net was trained on and the affordance label it stood for.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Phrase {
    pub phrase: String,
    pub label: String,
}

/// The phrases a net was trained on (normalised, each once) and where they were read from.
#[derive(Debug, Clone)]
pub struct Vocabulary {
    pub phrases: Vec<Phrase>,
    pub source: PathBuf,
}

/// How a prompt was grounded: the label the net is conditioned on, the training phrase that
/// decided it, and the margin over the best other label.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Grounding {
    pub prompt: String,
    pub label: String,
    pub nearest: String,
    pub cosine: f32,
    /// The best other label (empty when the vocabulary has one label).
    pub runner_up: String,
    pub margin: f32,
    /// The prompt is one of the training phrases (grounded by name, never refused).
    pub exact: bool,
}

impl Vocabulary {
    /// `phrases` normalised and de-duplicated; each label must itself be one of the phrases
    /// (the net's canonical prompt for it), and no phrase may stand for two labels.
    pub fn new(phrases: &[Phrase], source: &Path) -> Result<Self> {
        let bad = |m: String| Error::invalid(source, "phrases", &m);
        let mut out: Vec<Phrase> = Vec::new();
        for p in phrases {
            let (phrase, label) = (normalize_prompt(&p.phrase), normalize_prompt(&p.label));
            if phrase.is_empty() || label.is_empty() {
                return Err(bad(format!("an empty phrase or label ({:?} → {:?})", p.phrase, p.label)));
            }
            match out.iter().find(|q| q.phrase == phrase) {
                Some(q) if q.label != label => return Err(bad(format!("'{phrase}' stands for both '{}' and '{label}'", q.label))),
                Some(_) => {}
                None => out.push(Phrase { phrase, label }),
            }
        }
        if out.is_empty() {
            return Err(bad("no phrases".into()));
        }
        for p in &out {
            if !out.iter().any(|q| q.phrase == p.label) {
                return Err(bad(format!("label '{}' is not among the phrases", p.label)));
            }
        }
        Ok(Vocabulary { phrases: out, source: source.to_path_buf() })
    }

    /// The vocabulary in the JSON record beside `weights` (`affordance.safetensors` →
    /// `affordance.json`, field `phrases`); `None` when there is no record or it has no such
    /// field (a net from elsewhere: prompts then condition the net as they are). A malformed
    /// record is an error naming the file and the field.
    pub fn beside(weights: &Path) -> Result<Option<Self>> {
        let jp = weights.with_extension("json");
        let Ok(text) = std::fs::read_to_string(&jp) else { return Ok(None) };
        let v: serde_json::Value = serde_json::from_str(&text).map_err(|e| Error::invalid(&jp, "record", &e.to_string()))?;
        let Some(p) = v.get("phrases") else { return Ok(None) };
        let phrases: Vec<Phrase> = serde_json::from_value(p.clone()).map_err(|e| Error::invalid(&jp, "phrases", &e.to_string()))?;
        Self::new(&phrases, &jp).map(Some)
    }

    /// The labels, in first-phrase order.
    pub fn labels(&self) -> Vec<&str> {
        let mut out: Vec<&str> = Vec::new();
        for p in &self.phrases {
            if !out.contains(&p.label.as_str()) {
                out.push(&p.label);
            }
        }
        out
    }

    /// Grounds `prompt`, given its embedding and one embedding per phrase (in `phrases` order),
    /// centred on the vocabulary's mean. A training phrase grounds to its own label; any other
    /// prompt to its nearest phrase's label, refused below `min_margin`.
    pub fn ground(&self, prompt: &str, embedding: &[f32], phrase_embeddings: &[Vec<f32>], min_margin: f32) -> Result<Grounding> {
        self.ground_with(prompt, embedding, phrase_embeddings, min_margin, Centre::VocabularyMean)
    }

    /// `ground` with a choice of centring (the study's comparison).
    pub fn ground_with(&self, prompt: &str, embedding: &[f32], phrase_embeddings: &[Vec<f32>], min_margin: f32, centre: Centre) -> Result<Grounding> {
        if phrase_embeddings.len() != self.phrases.len() {
            return Err(Error::Runtime(format!("grounding: {} embeddings for {} phrases", phrase_embeddings.len(), self.phrases.len())));
        }
        let key = normalize_prompt(prompt);
        let dim = embedding.len();
        let mean: Vec<f32> = match centre {
            Centre::None => vec![0.0; dim],
            Centre::VocabularyMean => (0..dim).map(|d| phrase_embeddings.iter().map(|e| e[d]).sum::<f32>() / phrase_embeddings.len() as f32).collect(),
        };
        let unit = |v: &[f32]| -> Vec<f32> {
            let c: Vec<f32> = v.iter().zip(&mean).map(|(x, m)| x - m).collect();
            let n = c.iter().map(|x| x * x).sum::<f32>().sqrt().max(1e-12);
            c.into_iter().map(|x| x / n).collect()
        };
        let q = unit(embedding);
        let sims: Vec<f32> = phrase_embeddings.iter().map(|e| cosine(&q, &unit(e))).collect();
        let labels = self.labels();
        // Each label's best phrase.
        let best: Vec<(usize, f32)> = labels
            .iter()
            .map(|l| self.phrases.iter().enumerate().filter(|(_, p)| p.label == *l).map(|(i, _)| (i, sims[i])).fold((usize::MAX, f32::MIN), |a, b| if b.1 > a.1 { b } else { a }))
            .collect();
        let exact = self.phrases.iter().position(|p| p.phrase == key);
        let win = match exact {
            // Every phrase's label is among `labels`, and a vocabulary is never empty (`new`).
            Some(i) => labels.iter().position(|l| *l == self.phrases[i].label).unwrap_or(0),
            None => (0..best.len()).max_by(|&a, &b| best[a].1.total_cmp(&best[b].1)).unwrap_or(0),
        };
        let runner = (0..best.len()).filter(|&i| i != win).max_by(|&a, &b| best[a].1.total_cmp(&best[b].1));
        let nearest = exact.unwrap_or(best[win].0);
        let g = Grounding {
            prompt: prompt.to_string(),
            label: labels[win].to_string(),
            nearest: self.phrases[nearest].phrase.clone(),
            cosine: sims[nearest],
            runner_up: runner.map(|i| labels[i].to_string()).unwrap_or_default(),
            margin: runner.map_or(f32::INFINITY, |i| sims[nearest] - best[i].1),
            exact: exact.is_some(),
        };
        if let Some(r) = runner.filter(|_| !g.exact && g.margin < min_margin) {
            return Err(Error::Runtime(format!(
                "prompt '{prompt}' is ambiguous for the affordance net ({}): nearest '{}' (via '{}', cos {:.3}) and '{}' (via '{}', cos {:.3}), margin {:.3} < {min_margin}; name one of: {}",
                self.source.display(),
                g.label,
                g.nearest,
                g.cosine,
                g.runner_up,
                self.phrases[best[r].0].phrase,
                best[r].1,
                g.margin,
                labels.join(", ")
            )));
        }
        Ok(g)
    }

    /// The vocabulary without `phrase` (leave-one-out); `None` when `phrase` is a label (the
    /// net's canonical prompt: the vocabulary cannot go without it).
    pub fn without(&self, phrase: &str) -> Option<Vocabulary> {
        let key = normalize_prompt(phrase);
        if self.phrases.iter().any(|p| p.label == key) {
            return None;
        }
        Some(Vocabulary { phrases: self.phrases.iter().filter(|p| p.phrase != key).cloned().collect(), source: self.source.clone() })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn vocab() -> Vocabulary {
        let p = |a: &str, b: &str| Phrase { phrase: a.into(), label: b.into() };
        Vocabulary::new(&[p("hold", "hold"), p("grasp", "hold"), p("pour", "pour"), p("Pour_Into", "pour"), p("grasp", "hold")], Path::new("m.json")).unwrap()
    }

    fn unit(v: &[f32]) -> Vec<f32> {
        let n = v.iter().map(|x| x * x).sum::<f32>().sqrt();
        v.iter().map(|x| x / n).collect()
    }

    #[test]
    fn a_prompt_takes_its_nearest_phrases_label_and_an_ambiguous_one_is_refused() {
        let v = vocab();
        assert_eq!(v.phrases.len(), 4, "normalised and de-duplicated");
        assert_eq!(v.labels(), ["hold", "pour"]);
        // hold, grasp along x; pour, pour_into along y.
        let e = vec![unit(&[1.0, 0.0, 0.1]), unit(&[0.9, 0.1, 0.0]), unit(&[0.0, 1.0, 0.1]), unit(&[0.1, 0.9, 0.0])];
        let g = v.ground_with("seize", &unit(&[0.9, 0.2, 0.0]), &e, 0.03, Centre::None).unwrap();
        assert_eq!((g.label.as_str(), g.nearest.as_str(), g.runner_up.as_str(), g.exact), ("hold", "grasp", "pour", false));
        assert!((g.margin - (cosine(&unit(&[0.9, 0.2, 0.0]), &e[1]) - cosine(&unit(&[0.9, 0.2, 0.0]), &e[3]))).abs() < 1e-6);
        // Half-way between the labels: refused, naming both and the choices.
        let err = v.ground("nudge", &unit(&[1.0, 1.0, 0.0]), &e, 0.03).unwrap_err().to_string();
        assert!(err.contains("'nudge' is ambiguous") && err.contains("m.json") && err.contains("name one of: hold, pour"), "{err}");
        // A training phrase grounds by name, whatever its embedding.
        let g = v.ground(" Grasp", &unit(&[1.0, 1.0, 0.0]), &e, 0.03).unwrap();
        assert!(g.exact && g.label == "hold" && g.nearest == "grasp");
        assert!(v.ground("seize", &e[0], &e[..3], 0.03).is_err(), "one embedding per phrase");
    }

    #[test]
    fn centring_removes_what_every_phrase_shares() {
        let v = vocab();
        // A large shared component (the template) and a small label-specific one.
        let shared = |a: f32, b: f32| unit(&[a, b, 3.0]);
        let e = vec![shared(1.0, 0.0), shared(0.8, 0.1), shared(0.0, 1.0), shared(0.1, 0.8)];
        let q = shared(0.7, 0.3);
        let plain = v.ground_with("seize", &q, &e, 0.0, Centre::None).unwrap();
        let centred = v.ground_with("seize", &q, &e, 0.0, Centre::VocabularyMean).unwrap();
        assert_eq!((plain.label.as_str(), centred.label.as_str()), ("hold", "hold"));
        assert!(centred.margin > 5.0 * plain.margin, "plain {} centred {}", plain.margin, centred.margin);
    }

    #[test]
    fn a_bad_vocabulary_is_named_by_field() {
        let p = |a: &str, b: &str| Phrase { phrase: a.into(), label: b.into() };
        let src = Path::new("models/affordance.json");
        let e = Vocabulary::new(&[p("grasp", "hold")], src).unwrap_err().to_string();
        assert!(e.contains("affordance.json") && e.contains("phrases") && e.contains("'hold' is not among"), "{e}");
        let e = Vocabulary::new(&[p("hold", "hold"), p("pour", "pour"), p("hold", "pour")], src).unwrap_err().to_string();
        assert!(e.contains("both 'hold' and 'pour'"), "{e}");
        assert!(Vocabulary::new(&[], src).unwrap_err().to_string().contains("no phrases"));
        let v = vocab();
        assert!(v.without("hold").is_none(), "a label cannot be left out");
        assert_eq!(v.without("grasp").unwrap().phrases.len(), 3);
    }

    #[test]
    fn the_record_beside_the_weights_gives_the_vocabulary() {
        let scratch = crate::testing::scratch();
        let dir = scratch.path().to_path_buf();
        let w = dir.join("affordance.safetensors");
        assert!(Vocabulary::beside(&w).unwrap().is_none(), "no record: none");
        std::fs::write(dir.join("affordance.json"), r#"{"labels": ["hold"]}"#).unwrap();
        assert!(Vocabulary::beside(&w).unwrap().is_none(), "no phrases field: none");
        std::fs::write(dir.join("affordance.json"), r#"{"phrases": [{"phrase": "hold", "label": "hold"}, {"phrase": "grasp", "label": "hold"}]}"#).unwrap();
        assert_eq!(Vocabulary::beside(&w).unwrap().unwrap().phrases.len(), 2);
        std::fs::write(dir.join("affordance.json"), r#"{"phrases": [{"phrase": "hold"}]}"#).unwrap();
        let e = Vocabulary::beside(&w).unwrap_err().to_string();
        assert!(e.contains("affordance.json") && e.contains("phrases") && e.contains("label"), "{e}");
        std::fs::remove_dir_all(&dir).ok();
    }
}
