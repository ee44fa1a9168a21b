//! The gated keypoint transformer (paper, section 3.B): each keypoint becomes a token
//! `z_i = ψ(p_i)` (a linear embedding of its features plus a learned index embedding), a
//! pre-norm Transformer encoder mixes the tokens, the gating layer scores each token
//! (`s_i = w_gᵀ z̃_i + b_g`, `ŵ = softmax(s)`), the weighted sum `h = Σ ŵ_i z̃_i` (with the
//! gripper state) feeds a shared MLP, and two linear heads give the end-effector delta (6) and
//! the gripper command (1, as a logit).
//!
//! Everything is built from candle ops that have a backward pass (see `nn::layer_norm`).

use candle_core::{D, Tensor};
use serde::{Deserialize, Serialize};

use crate::error::Result;
use crate::nn::{Params, layer_norm, linear};

/// Architecture and input options; stored in the checkpoint.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PolicyConfig {
    /// Object keypoints (the end-effector adds `n_ee`).
    pub k_object: usize,
    pub n_ee: usize,
    pub d_model: usize,
    pub heads: usize,
    pub layers: usize,
    pub mlp_hidden: usize,
    /// Steps of keypoint history per token (1 = the current frame only; each further step adds
    /// the displacement since then).
    pub history: usize,
    /// The softmax gate; off gives uniform weights ŵ_i = 1/K (the ablation).
    pub gating: bool,
    /// Each token also carries its point relative to the end-effector points' centroid (the
    /// paper leaves the token's contents open; this makes "where is the part from the gripper"
    /// a linear read-out).
    pub relative: bool,
    /// Each token also carries the tracker's confidence and visibility.
    pub confidence: bool,
    /// Actions predicted per step (ACT's action chunk): the heads give the next `chunk` steps'
    /// deltas and gripper logits, and the agent executes the temporal ensemble of every
    /// prediction made for the current step (`policy::ensemble`). 1 is the paper's
    /// single-step head; the default, 10, won against it on the validation seeds
    /// (`results/validation/method/`). Left out of the file when 1, and a file without it is
    /// read as 1: checkpoints written before chunking existed (and the sweep cache's hashes of
    /// single-step policies) stay as they were.
    #[serde(default = "one", skip_serializing_if = "is_one")]
    pub chunk: usize,
    /// Dropout on the head MLP's two hidden layers while training (inverted: kept units are
    /// scaled by 1/(1-p), so inference runs the plain network). 0 is the paper's model; left
    /// out of the file when 0.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub dropout: f32,
    /// Each token also carries its point's displacement since the episode's first frame. Where
    /// a task places a prop at reset relative to the object (pour's bowl, cut's food), the
    /// current keypoints stop saying where the prop is once the object has moved; the first
    /// frame's points do. Off is the paper's token; left out of the file when off.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub since_start: bool,
    /// What the head also reads of the robot's proprioception (`Proprio`). Off is the
    /// paper's input; left out of the file when off.
    #[serde(default, skip_serializing_if = "Proprio::is_off")]
    pub proprio: Proprio,
    /// The proprioceptive inputs are read only while the gripper is commanded closed (they
    /// are the training mean, 0 after standardisation, while it is open). The approach to a
    /// grasp is then decided by the keypoints alone, and a held vessel's or tool's pose is
    /// still known. Left out of the file when off.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub proprio_held: bool,
    /// The mirror of `proprio_held`: the proprioceptive inputs are read only while the gripper
    /// is commanded open (the training mean once it closes). The approach to a grasp then
    /// knows the TCP's height over the table, which a few pixels of keypoints carry poorly,
    /// and what follows the grasp is decided by the keypoints alone. Left out of the file
    /// when off; exclusive with `proprio_held`.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub proprio_open: bool,
    /// Independently initialised and trained copies of the network whose predictions the
    /// agent averages (a deep ensemble: each member sees its own batches from its own seed).
    /// Training runs vary a task's success widely (`results/validation/demos/`); the average
    /// of several is what an ensemble steadies. 1 is the paper's single network; left out of
    /// the file when 1. Member 0's weights keep the single network's tensor names, member
    /// `i` prefixes them with `m{i}.`.
    #[serde(default = "one", skip_serializing_if = "is_one")]
    pub members: usize,
    /// The temporal ensemble's `k` (`policy::ensemble`): the prediction made `i` steps after
    /// the oldest still reaching the current step weighs `exp(-k · i)`. ACT's 0.01 (close to a
    /// plain mean) is the default; a negative `k` weighs the newest most. It changes how the
    /// agent executes, not what it learns. Left out of the file when the default.
    #[serde(default = "act_decay", skip_serializing_if = "is_act_decay")]
    pub te_decay: f32,
    /// Each token also carries its keypoint's metric depth along the camera's optical axis, and
    /// that depth relative to the end-effector points' mean (object points from the depth
    /// image at the keypoint, end-effector points from forward kinematics). From one low
    /// external view a centimetre towards the camera moves a point on the table by under a
    /// pixel; a depth camera resolves it. The paper's tokens are 2D. The default since stop 36:
    /// it won on the validation seeds (`results/validation/depth/`). Left out of the file when
    /// off, and a file without it is read as off, so checkpoints and cache keys of 2D
    /// policies stay as they were.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub depth: bool,
    /// The gate's weight `w_g` starts at zero, so training starts from uniform token weights
    /// (the ablation's pooling) and the gate leaves them only where the loss pulls it. With
    /// `w_g` drawn like the other weights, the scores start with about unit spread over
    /// LayerNormed tokens, which already concentrates the softmax (K_eff about 9.6 of 19 for
    /// independent unit-spread scores) by content before anything is learned. The default since
    /// stop 37: it won on the validation seeds (`results/validation/gate_zero_init/`).
    /// No effect without the gate. Training only (a trained model reads it from its
    /// weights); kept in the file for provenance and left out when off, so checkpoints and
    /// cache keys of random-start policies stay as they were.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub gate_zero_init: bool,
    /// The head also reads the episode's clock: the control steps since the episode began,
    /// standardised with the training demonstrations' statistics and clipped at
    /// `CLOCK_CLIP` standard deviations. Where an expert repeats a motion from similar
    /// keypoints (sweep's strokes, stir's turns), the keypoints alone do not say which
    /// repetition the robot is in; its own step count does, on the real robot too. The
    /// paper's input has no clock; left out of the file when off.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub clock: bool,
    /// Each token's point is its keypoint lifted to 3-D in the robot's base frame (metres):
    /// an object point back-projected from the depth image at the keypoint through the
    /// calibrated camera, an end-effector point from forward kinematics. Its history, since-start
    /// and end-effector-relative features are then 3-D displacements in the frame the actions
    /// are in, so "the blade is 2 cm left of the seam" is a difference of two tokens rather than
    /// a function of pixels, depth and the camera's pose that the head must learn from 40
    /// demonstrations (P3PO and Point Policy lift their points the same way). Needs a depth
    /// image, as `depth` does, which adds its own two features when also set. The paper's
    /// tokens are 2D; left out of the file when off.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub xyz: bool,
    /// The head's translation and rotation deltas are in the gripper's heading frame: the base
    /// frame turned about its z axis by the gripper's turn since the episode's first frame
    /// (`features::heading`, the twist of the TCP's rotation about z, so a tilt leaves it
    /// alone). A tool held along the gripper's jaw moves along itself with the same action
    /// whatever its heading on the table, where in the base frame the head must turn every
    /// move by a heading it reads from a few pixels of keypoints (cut's blade, carried 26 cm
    /// along its own axis, comes down 8 ± 14 mm across the seam against an 8 mm tolerance;
    /// with seam keypoints in this frame, 0 ± 8 mm). The labels are turned at training, the
    /// predictions back at run time, so the network and its exports are unchanged. The paper's
    /// actions are in the base frame; left out of the file when off.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub heading_frame: bool,
}

/// The standardised clock's ceiling: an episode that runs longer than the demonstrations reads
/// as the demonstrations' late steps, not as an input the head never saw.
pub const CLOCK_CLIP: f32 = 3.0;

/// Proprioception for the head, in the base frame, standardised with the training
/// demonstrations' statistics: `Rotation` the first two columns of the TCP's rotation (6
/// values), `Pose` its position too (9). A vessel's tilt or a tool's pitch is hard to read from
/// four projected end-effector points; the arm's encoders know it exactly, on the real robot
/// too (RTDE's `actual_TCP_pose`). Files say `"rotation"`, or `true` for the pose (what the
/// option's first, pose-only version wrote, so its checkpoints and cache keys still read).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Proprio {
    #[default]
    Off,
    Rotation,
    Pose,
}

#[derive(Serialize, Deserialize)]
#[serde(untagged)]
enum ProprioRepr {
    Flag(bool),
    Name(String),
}

impl Proprio {
    pub fn is_off(&self) -> bool {
        *self == Proprio::Off
    }

    /// Global inputs it adds.
    pub fn dim(&self) -> usize {
        match self {
            Proprio::Off => 0,
            Proprio::Rotation => 6,
            Proprio::Pose => PROPRIO_DIM,
        }
    }
}

impl std::str::FromStr for Proprio {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s {
            "off" | "false" => Ok(Proprio::Off),
            "rotation" => Ok(Proprio::Rotation),
            "pose" | "true" => Ok(Proprio::Pose),
            other => Err(format!("proprio '{other}' is not off, rotation or pose")),
        }
    }
}

impl Serialize for Proprio {
    fn serialize<S: serde::Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        match self {
            Proprio::Off => ProprioRepr::Flag(false),
            Proprio::Pose => ProprioRepr::Flag(true),
            Proprio::Rotation => ProprioRepr::Name("rotation".into()),
        }
        .serialize(s)
    }
}

impl<'de> Deserialize<'de> for Proprio {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        match ProprioRepr::deserialize(d)? {
            ProprioRepr::Flag(f) => Ok(if f { Proprio::Pose } else { Proprio::Off }),
            ProprioRepr::Name(n) => n.parse().map_err(serde::de::Error::custom),
        }
    }
}

/// For `skip_serializing_if`: an option at its "off" value is left out of the files (here and
/// in `train::TrainConfig`), so older checkpoints and cache keys stay as they were.
pub(crate) fn is_zero(v: &f32) -> bool {
    *v == 0.0
}

fn one() -> usize {
    1
}

fn act_decay() -> f32 {
    crate::policy::ensemble::DECAY
}

fn is_act_decay(v: &f32) -> bool {
    *v == crate::policy::ensemble::DECAY
}

fn is_one(v: &usize) -> bool {
    *v == 1
}

/// The name of ensemble member `i`'s tensor `name`.
pub fn member_name(i: usize, name: &str) -> String {
    if i == 0 { name.to_string() } else { format!("m{i}.{name}") }
}

/// The TCP pose as a keypoint frame records it: position (3) and the rotation's first two
/// columns (6).
pub const PROPRIO_DIM: usize = 9;

impl Default for PolicyConfig {
    fn default() -> Self {
        PolicyConfig { k_object: 15, n_ee: 4, d_model: 64, heads: 2, layers: 1, mlp_hidden: 128, history: 2, gating: true, relative: true, confidence: true, chunk: 10, dropout: 0.0, since_start: false, proprio: Proprio::Off, proprio_held: false, proprio_open: false, members: 1, depth: true, gate_zero_init: true, clock: false, xyz: false, heading_frame: false, te_decay: crate::policy::ensemble::DECAY }
    }
}

impl PolicyConfig {
    pub fn tokens(&self) -> usize {
        self.k_object + self.n_ee
    }

    /// Features per token (see `features::token_features`).
    pub fn token_dim(&self) -> usize {
        let p = self.point_dim();
        p + p * (self.history.max(1) - 1) + if self.since_start { p } else { 0 } + if self.relative { p } else { 0 } + if self.confidence { 2 } else { 0 } + if self.depth { 2 } else { 0 }
    }

    /// Coordinates of a token's point: 3 in the base frame with `xyz`, else 2 (the image).
    pub fn point_dim(&self) -> usize {
        if self.xyz { 3 } else { 2 }
    }

    /// The ensemble sizes a checkpoint, a trainer or a task file accepts.
    pub const MEMBERS: std::ops::RangeInclusive<usize> = 1..=32;

    /// Why `te_decay` cannot weigh this chunk's predictions, if it cannot: it must be finite,
    /// and the newest-to-oldest weight ratio `exp(|k| · (chunk - 1))` must stay far inside
    /// f32's range.
    pub fn te_decay_problem(&self) -> Option<String> {
        let span = self.te_decay.abs() * (self.chunk().saturating_sub(1)) as f32;
        (!self.te_decay.is_finite() || span > 60.0).then(|| format!("is {}: with a chunk of {} it needs |k| · (chunk - 1) ≤ 60", self.te_decay, self.chunk()))
    }

    /// Which phase flag cannot apply, and why, if one cannot: `proprio_held` or `proprio_open`
    /// without any proprioception to hold back, or both (the TCP read in no phase).
    pub fn proprio_problem(&self) -> Option<(&'static str, &'static str)> {
        if self.proprio.is_off() && (self.proprio_held || self.proprio_open) {
            let field = if self.proprio_held { "policy.proprio_held" } else { "policy.proprio_open" };
            return Some((field, "is set, and policy.proprio is off: there is no proprioception to hold back (set it to rotation or pose)"));
        }
        (self.proprio_held && self.proprio_open).then_some(("policy.proprio_open", "is set with policy.proprio_held: the TCP would be read in no phase"))
    }

    /// Networks in the ensemble (at least 1).
    pub fn members(&self) -> usize {
        self.members.max(1)
    }

    /// Every member's tensors (`shapes` is one network's): member 0 under the plain names,
    /// member `i` under `m{i}.`.
    pub fn all_shapes(&self) -> Vec<(String, Vec<usize>)> {
        let one = self.shapes();
        (0..self.members()).flat_map(|i| one.iter().map(move |(n, s)| (member_name(i, n), s.clone()))).collect()
    }

    /// Steps per prediction (at least 1).
    pub fn chunk(&self) -> usize {
        self.chunk.max(1)
    }

    /// Global features appended to `h`: the commanded gripper state, with `proprio` the TCP's
    /// position and two rotation columns, and with `clock` the step count (see
    /// `features::global_features`).
    pub fn global_dim(&self) -> usize {
        1 + self.proprio.dim() + self.clock as usize
    }

    pub fn shapes(&self) -> Vec<(String, Vec<usize>)> {
        let (d, f, n, hd, ch) = (self.d_model, self.token_dim(), self.tokens(), self.mlp_hidden, self.chunk());
        let mut s: Vec<(String, Vec<usize>)> = vec![("embed.w".into(), vec![d, f]), ("embed.b".into(), vec![d]), ("index".into(), vec![n, d])];
        for l in 0..self.layers {
            for (name, shape) in [
                ("ln1.g", vec![d]),
                ("ln1.b", vec![d]),
                ("qkv.w", vec![3 * d, d]),
                ("qkv.b", vec![3 * d]),
                ("out.w", vec![d, d]),
                ("out.b", vec![d]),
                ("ln2.g", vec![d]),
                ("ln2.b", vec![d]),
                ("ff1.w", vec![2 * d, d]),
                ("ff1.b", vec![2 * d]),
                ("ff2.w", vec![d, 2 * d]),
                ("ff2.b", vec![d]),
            ] {
                s.push((format!("l{l}.{name}"), shape));
            }
        }
        s.extend([
            ("lnf.g".into(), vec![d]),
            ("lnf.b".into(), vec![d]),
            ("gate.w".into(), vec![1, d]),
            ("gate.b".into(), vec![1]),
            ("mlp1.w".into(), vec![hd, d + self.global_dim()]),
            ("mlp1.b".into(), vec![hd]),
            ("mlp2.w".into(), vec![hd, hd]),
            ("mlp2.b".into(), vec![hd]),
            ("delta.w".into(), vec![6 * ch, hd]),
            ("delta.b".into(), vec![6 * ch]),
            ("grip.w".into(), vec![ch, hd]),
            ("grip.b".into(), vec![ch]),
        ]);
        s
    }
}

/// What one forward pass gives: normalised deltas `[B, 6 · chunk]` (step-major), gripper
/// logits `[B, chunk]`, gate weights `[B, N]`.
pub struct Output {
    pub delta: Tensor,
    pub grip: Tensor,
    pub gate: Tensor,
}

pub struct KeypointPolicy {
    pub config: PolicyConfig,
    pub params: Params,
}

impl KeypointPolicy {
    /// Seeded init: weights N(0, 1/fan_in), biases 0, LayerNorm gains 1, index embedding
    /// N(0, 0.1²); with `gate_zero_init` the gate's weight is then zeroed (drawn first, so the
    /// stream and every other tensor stay the random start's).
    pub fn init(config: PolicyConfig, seed: u64) -> Result<Self> {
        // One stream for every member: member 0's draws are the single network's.
        let mut params = Params::init(&config.all_shapes(), seed, |name, shape| {
            if name.ends_with(".g") {
                -1.0
            } else if name.ends_with(".b") {
                0.0
            } else if name == "index" {
                0.1
            } else {
                (1.0 / shape[1] as f32).sqrt()
            }
        })?;
        if config.gate_zero_init && config.gating {
            for i in 0..config.members() {
                params.zero(&member_name(i, "gate.w"))?;
            }
        }
        Ok(KeypointPolicy { config, params })
    }

    /// Ensemble member `i` as a single network (its config with one member).
    pub fn member(&self, i: usize) -> Result<KeypointPolicy> {
        let config = PolicyConfig { members: 1, ..self.config.clone() };
        let params = self.params.renamed(&config.shapes().iter().map(|(n, _)| (member_name(i, n), n.clone())).collect::<Vec<_>>())?;
        Ok(KeypointPolicy { config, params })
    }

    /// The ensemble of `members` (single networks of one architecture), member 0 first.
    pub fn join(config: PolicyConfig, members: &[KeypointPolicy]) -> Result<KeypointPolicy> {
        let mut parts = Vec::new();
        for (i, m) in members.iter().enumerate() {
            parts.push(m.params.renamed(&m.config.shapes().iter().map(|(n, _)| (n.clone(), member_name(i, n))).collect::<Vec<_>>())?);
        }
        Ok(KeypointPolicy { config: PolicyConfig { members: members.len(), ..config }, params: Params::concat(parts) })
    }

    fn p(&self, name: &str) -> &Tensor {
        self.params.get(name)
    }

    /// `tokens` `[B, N, F]` (normalised features), `global` `[B, 1]`. An ensemble's forward
    /// pass here is member 0's (the candle model is the training benchmark's reference, one
    /// network; the agent runs every member on the native engine).
    pub fn forward(&self, tokens: &Tensor, global: &Tensor) -> candle_core::Result<Output> {
        let c = &self.config;
        let (b, n, _) = tokens.dims3()?;
        let d = c.d_model;
        let mut z = linear(tokens, self.p("embed.w"), self.p("embed.b"))?.broadcast_add(self.p("index"))?;
        for l in 0..c.layers {
            let q = |s: &str| self.p(&format!("l{l}.{s}"));
            let x = layer_norm(&z, q("ln1.g"), q("ln1.b"))?;
            let qkv = linear(&x, q("qkv.w"), q("qkv.b"))?;
            let dh = d / c.heads;
            let split = |k: usize| qkv.narrow(2, k * d, d)?.reshape((b, n, c.heads, dh))?.transpose(1, 2)?.contiguous();
            let (qh, kh, vh) = (split(0)?, split(1)?, split(2)?);
            let att = (qh.matmul(&kh.transpose(2, 3)?.contiguous()?)? / (dh as f64).sqrt())?;
            let att = candle_nn::ops::softmax(&att, D::Minus1)?;
            let y = att.matmul(&vh)?.transpose(1, 2)?.contiguous()?.reshape((b, n, d))?;
            z = (z + linear(&y, q("out.w"), q("out.b"))?)?;
            let x = layer_norm(&z, q("ln2.g"), q("ln2.b"))?;
            let ff = linear(&linear(&x, q("ff1.w"), q("ff1.b"))?.relu()?, q("ff2.w"), q("ff2.b"))?;
            z = (z + ff)?;
        }
        let z = layer_norm(&z, self.p("lnf.g"), self.p("lnf.b"))?;
        let gate = if c.gating {
            let s = linear(&z, self.p("gate.w"), self.p("gate.b"))?.squeeze(2)?;
            candle_nn::ops::softmax(&s, D::Minus1)?
        } else {
            Tensor::ones((b, n), z.dtype(), z.device())?.affine(1.0 / n as f64, 0.0)?
        };
        let h = z.broadcast_mul(&gate.unsqueeze(2)?)?.sum(1)?;
        let h = Tensor::cat(&[&h, global], 1)?;
        let m = linear(&linear(&h, self.p("mlp1.w"), self.p("mlp1.b"))?.relu()?, self.p("mlp2.w"), self.p("mlp2.b"))?.relu()?;
        Ok(Output { delta: linear(&m, self.p("delta.w"), self.p("delta.b"))?, grip: linear(&m, self.p("grip.w"), self.p("grip.b"))?, gate })
    }
}

pub use crate::types::k_eff;

#[cfg(test)]
mod tests {
    use super::PolicyConfig;

    #[test]
    fn a_phase_flag_without_proprioception_or_both_flags_are_named() {
        use super::Proprio;
        let c = |proprio, held, open| PolicyConfig { proprio, proprio_held: held, proprio_open: open, ..PolicyConfig::default() };
        assert_eq!(c(Proprio::Pose, true, false).proprio_problem(), None);
        assert_eq!(c(Proprio::Rotation, false, true).proprio_problem(), None);
        assert_eq!(c(Proprio::Off, false, false).proprio_problem(), None);
        assert_eq!(c(Proprio::Off, true, false).proprio_problem().map(|p| p.0), Some("policy.proprio_held"));
        assert_eq!(c(Proprio::Off, false, true).proprio_problem().map(|p| p.0), Some("policy.proprio_open"));
        let both = c(Proprio::Pose, true, true).proprio_problem();
        assert!(both.is_some_and(|(f, why)| f == "policy.proprio_open" && why.contains("no phase")), "{both:?}");
    }

    #[test]
    fn a_checkpoint_without_a_chunk_reads_as_the_single_step_head() {
        // The default's 10-step chunk is written; a chunk of 1 is left out of the file.
        let mut json = serde_json::to_value(PolicyConfig::default()).unwrap();
        assert_eq!(json.get("chunk"), Some(&10.into()));
        let c: PolicyConfig = serde_json::from_value(json.clone()).unwrap();
        assert_eq!(c.shapes().iter().find(|s| s.0 == "delta.w").unwrap().1, vec![60, 128]);
        assert!(serde_json::to_value(PolicyConfig { chunk: 1, ..c }).unwrap().get("chunk").is_none());
        // A file without the key (written before chunking existed) is a single-step head.
        json.as_object_mut().unwrap().remove("chunk");
        let old: PolicyConfig = serde_json::from_value(json).unwrap();
        assert_eq!(old.chunk, 1);
        assert_eq!(old.shapes().iter().find(|s| s.0 == "delta.w").unwrap().1, vec![6, 128]);
    }

    #[test]
    fn the_zero_start_gate_weights_tokens_uniformly_and_leaves_every_other_draw_alone() {
        use super::KeypointPolicy;
        use candle_core::{Device, Tensor};
        let zero = PolicyConfig { members: 2, ..PolicyConfig::default() };
        assert!(zero.gate_zero_init, "the default since stop 37");
        let random = PolicyConfig { gate_zero_init: false, ..zero.clone() };
        let (a, b) = (KeypointPolicy::init(zero.clone(), 7).unwrap(), KeypointPolicy::init(random.clone(), 7).unwrap());
        for (name, t) in a.params.iter() {
            let (x, y) = (t.flatten_all().unwrap().to_vec1::<f32>().unwrap(), b.params.get(name).flatten_all().unwrap().to_vec1::<f32>().unwrap());
            if name.ends_with("gate.w") {
                assert!(x.iter().all(|v| *v == 0.0), "{name}");
                assert!(y.iter().any(|v| *v != 0.0), "{name} is drawn in the random start");
            } else {
                assert_eq!(x, y, "{name}");
            }
        }
        // Uniform weights at the first step whatever the tokens say; the random start's are not.
        let n = zero.tokens();
        let tokens = Tensor::randn(0f32, 1.0, (3, n, zero.token_dim()), &Device::Cpu).unwrap();
        let global = Tensor::zeros((3, 1), candle_core::DType::F32, &Device::Cpu).unwrap();
        let gate = |p: &KeypointPolicy| p.forward(&tokens, &global).unwrap().gate.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        assert!(gate(&a).iter().all(|w| (w - 1.0 / n as f32).abs() < 1e-6));
        assert!(gate(&b).iter().any(|w| (w - 1.0 / n as f32).abs() > 1e-3));
        // Left out of the file when off, so random-start checkpoints and cache keys read as before.
        assert!(serde_json::to_value(&random).unwrap().get("gate_zero_init").is_none());
        let back: PolicyConfig = serde_json::from_value(serde_json::to_value(&zero).unwrap()).unwrap();
        assert_eq!(back, zero);
    }

    #[test]
    fn since_start_is_left_out_of_the_file_when_off_and_kept_when_on() {
        let off = serde_json::to_value(PolicyConfig::default()).unwrap();
        assert!(off.get("since_start").is_none(), "{off}");
        let on = PolicyConfig { since_start: true, ..PolicyConfig::default() };
        let back: PolicyConfig = serde_json::from_value(serde_json::to_value(&on).unwrap()).unwrap();
        assert_eq!(back, on);
        assert_eq!(on.shapes()[0].1, vec![64, PolicyConfig::default().token_dim() + 2]);
    }

    #[test]
    fn proprio_reads_as_the_first_version_wrote_it_and_names_the_rotation() {
        use super::Proprio;
        let json = |p: Proprio| serde_json::to_value(PolicyConfig { proprio: p, ..PolicyConfig::default() }).unwrap();
        assert!(json(Proprio::Off).get("proprio").is_none());
        assert_eq!(json(Proprio::Pose)["proprio"], serde_json::Value::Bool(true));
        assert_eq!(json(Proprio::Rotation)["proprio"], "rotation");
        for p in [Proprio::Pose, Proprio::Rotation] {
            let back: PolicyConfig = serde_json::from_value(json(p)).unwrap();
            assert_eq!((back.proprio, back.global_dim()), (p, 1 + p.dim()));
        }
        let mut bad = json(Proprio::Pose);
        bad["proprio"] = "elbow".into();
        let e = serde_json::from_value::<PolicyConfig>(bad).unwrap_err().to_string();
        assert!(e.contains("elbow") && e.contains("rotation"), "{e}");
    }
}
