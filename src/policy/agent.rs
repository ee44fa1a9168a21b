//! The agent: observations in, actions out. `KeypointAgent` runs the keypoint pipeline (first
//! frame: affordance → anchors matched in the mask; later frames: tracking) and the policy on
//! the keypoint history. It sees only `Observation`s; the pipeline's oracle backend alone reads
//! their ground truth.

use std::sync::Arc;
use std::time::Instant;

use crate::error::{Error, Result};
use crate::keypoints::{FirstFrame, Keypoints, Pipeline};
use crate::policy::ensemble::Ensemble;
use crate::policy::features::{KeypointFrame, standard_global, token_features};
use crate::policy::native::NativePolicy;
use crate::policy::onnx::OnnxPolicy;
use crate::policy::{Checkpoint, PolicyConfig};
use crate::types::{Action, Agent, Decision, Needs, Observation, Privileged};

/// Where the policy's forward pass runs.
#[derive(Debug, Clone, PartialEq, Default)]
pub enum Runtime {
    /// The native engine: the same actions on every CPU.
    #[default]
    Native,
    /// onnxruntime on the exported graph at this path (`scripts/export_onnx.py`).
    Onnx(std::path::PathBuf),
}

enum Engine {
    /// One network per ensemble member.
    Native(Vec<NativePolicy>),
    Onnx(Box<OnnxPolicy>),
}

pub struct KeypointAgent {
    pub checkpoint: Arc<Checkpoint>,
    pub pipeline: Pipeline,
    net: Engine,
    history: Vec<KeypointFrame>,
    /// The episode's first keypoint frame (for `PolicyConfig::since_start`).
    start: Option<KeypointFrame>,
    ensemble: Ensemble,
    keypoints: Option<Keypoints>,
    first: Option<FirstFrame>,
    /// Decisions made since the episode began (for `PolicyConfig::clock`).
    steps: usize,
    /// Every frame keeps its colour image, whatever the pipeline reads (recordings).
    watched: bool,
}

impl KeypointAgent {
    pub fn new(checkpoint: Arc<Checkpoint>) -> Result<Self> {
        Self::on(checkpoint, &Runtime::Native)
    }

    /// The agent with its policy on `runtime`.
    pub fn on(checkpoint: Arc<Checkpoint>, runtime: &Runtime) -> Result<Self> {
        let pipeline = checkpoint.meta.perception.build()?;
        let c = &checkpoint.policy.config;
        let net = match runtime {
            Runtime::Native => Engine::Native(
                (0..c.members())
                    .map(|i| {
                        let m = checkpoint.policy.member(i)?;
                        NativePolicy::from_params(&m.config, &m.params)
                    })
                    .collect::<Result<_>>()?,
            ),
            // An ensemble's export is one graph that gives its members' mean already.
            Runtime::Onnx(path) => Engine::Onnx(Box::new(OnnxPolicy::load(path, c)?)),
        };
        let ensemble = Ensemble::new(c.chunk(), c.te_decay);
        Ok(KeypointAgent { checkpoint, pipeline, net, history: Vec::new(), start: None, ensemble, keypoints: None, first: None, steps: 0, watched: false })
    }

    /// The agent executing its chunks with temporal-ensemble decay `k` instead of the
    /// checkpoint's (`PolicyConfig::te_decay`): an execution setting, the weights unchanged.
    pub fn with_te_decay(mut self, k: f32) -> Self {
        self.ensemble = Ensemble::new(self.checkpoint.policy.config.chunk(), k);
        self
    }

    /// The agent asking for every frame's colour image, for a recording to show, where the
    /// exact-track oracle reads only depth after the first; its decisions are the same.
    pub fn watched(mut self) -> Self {
        self.watched = true;
        self
    }

    /// The keypoints of the last decision (for recordings).
    pub fn keypoints(&self) -> Option<&Keypoints> {
        self.keypoints.as_ref()
    }

    /// The first frame's heatmaps, masks and matches, on the decision that made them.
    pub fn first_frame(&self) -> Option<&FirstFrame> {
        self.first.as_ref()
    }
}

impl Agent for KeypointAgent {
    fn needs(&self) -> Needs {
        // The first frame always renders ground truth (the oracle backends and the embedded
        // detector and segmenter read it there); tracking only for the exact-track oracle.
        Needs {
            frames: true,
            truth_first: true,
            truth_tracking: self.pipeline.tracking_needs_truth(),
            tracking_depth_only: self.pipeline.tracking_reads_depth_only() && !self.watched,
            privileged: false,
            depth: self.checkpoint.policy.config.depth || self.checkpoint.policy.config.xyz,
        }
    }

    fn reset(&mut self) {
        self.history.clear();
        self.start = None;
        self.ensemble.reset();
        self.keypoints = None;
        self.first = None;
        self.steps = 0;
    }

    fn act(&mut self, obs: &Observation, _: Option<&mut dyn Privileged>) -> Result<Decision> {
        let t = Instant::now();
        let (kp, first) = if self.history.is_empty() {
            let f = self.pipeline.start(obs, &self.checkpoint.meta.reference)?;
            (f.keypoints.clone(), Some(f))
        } else {
            (self.pipeline.step(obs)?.0, None)
        };
        let perception_ms = t.elapsed().as_secs_f64() * 1e3;
        let t = Instant::now();
        let c: &PolicyConfig = &self.checkpoint.policy.config;
        self.history.push(KeypointFrame::observed(&kp, obs));
        if self.history.len() > c.history.max(1) {
            self.history.remove(0);
        }
        let start = self.start.get_or_insert_with(|| self.history[0].clone());
        let hist: Vec<&KeypointFrame> = self.history.iter().collect();
        let mut row = token_features(c, start, &hist)?;
        let norm = &self.checkpoint.meta.normalizer;
        norm.features(&mut row);
        let global = standard_global(c, norm, hist[hist.len() - 1], self.steps)?;
        self.steps += 1;
        let sigmoid = |g: &f32| 1.0 / (1.0 + libm::expf(-g));
        let (delta, closing, gate): (Vec<f32>, Vec<f32>, Vec<f32>) = match &mut self.net {
            Engine::Native(nets) => {
                // The ensemble's mean of the (normalised) deltas, closing probabilities and
                // gates; a single network's outputs as they are.
                let mut outs = nets.iter().map(|net| net.forward(&row, &global, 1).map(|o| (o.delta, o.grip.iter().map(sigmoid).collect::<Vec<f32>>(), o.gate)));
                let (mut d, mut g, mut w) = outs.next().ok_or_else(|| Error::Runtime("a policy ensemble with no members".into()))??;
                for o in outs {
                    let (d2, g2, w2) = o?;
                    for (a, b) in d.iter_mut().zip(&d2).chain(g.iter_mut().zip(&g2)).chain(w.iter_mut().zip(&w2)) {
                        *a += b;
                    }
                }
                if nets.len() > 1 {
                    let n = nets.len() as f32;
                    d.iter_mut().chain(g.iter_mut()).chain(w.iter_mut()).for_each(|v| *v /= n);
                }
                (d, g, w)
            }
            Engine::Onnx(net) => {
                let out = net.forward(&row, &global, 1)?;
                let p = out.grip.iter().map(sigmoid).collect();
                (out.delta, p, out.gate)
            }
        };
        let psi = if c.heading_frame { crate::policy::features::heading(start, hist[hist.len() - 1])? } else { 0.0 };
        let deltas = delta.chunks_exact(6).map(|d| norm.denorm_action(d)).map(|d| if c.heading_frame { crate::policy::features::turn(&d, psi) } else { d }).collect();
        let (ee_delta, gripper) = self.ensemble.push(deltas, closing);
        let action = Action { ee_delta, gripper };
        self.keypoints = Some(kp);
        self.first = first;
        Ok(Decision { action, gate, perception_ms, policy_ms: t.elapsed().as_secs_f64() * 1e3 })
    }
}
