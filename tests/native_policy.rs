//! The hand-written policy (`policy::native`) against its candle reference: the same outputs,
//! the gradients of candle's autograd, and central finite differences; and AdamW against
//! candle's.

use afford2act::policy::native::{self, AdamW, DeltaLoss, NativePolicy, Objective};
use afford2act::policy::{KeypointPolicy, PolicyConfig};
use candle_core::{Device, Tensor};
use candle_nn::Optimizer;

fn noise(len: usize, seed: u64, scale: f32) -> Vec<f32> {
    let mut s = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
    (0..len)
        .map(|_| {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((s >> 40) as f32 / (1u64 << 24) as f32 - 0.5) * 2.0 * scale
        })
        .collect()
}

struct Case {
    config: PolicyConfig,
    batch: usize,
    tokens: Vec<f32>,
    global: Vec<f32>,
    delta: Vec<f32>,
    grip: Vec<f32>,
}

fn case(config: PolicyConfig, batch: usize, seed: u64) -> Case {
    let (n, f) = (config.tokens(), config.token_dim());
    Case {
        tokens: noise(batch * n * f, seed, 1.5),
        // The gripper command (0 or 1) first, then any proprioception (standardised: ~N(0, 1)).
        global: noise(batch * config.global_dim(), seed + 1, 1.0).iter().enumerate().map(|(i, v)| if i % config.global_dim() == 0 { (v > &0.0) as u8 as f32 } else { 1.5 * v }).collect(),
        delta: noise(batch * 6 * config.chunk(), seed + 2, 1.0),
        grip: noise(batch * config.chunk(), seed + 3, 0.5).iter().map(|v| v + 0.5).collect(),
        config,
        batch,
    }
}

/// A model whose biases and gains are not their init (so their gradients are exercised).
fn model(config: &PolicyConfig, seed: u64) -> (KeypointPolicy, NativePolicy) {
    let reference = KeypointPolicy::init(config.clone(), seed).unwrap();
    let mut native = NativePolicy::from_params(config, &reference.params).unwrap();
    let jitter = noise(native.weights.len(), seed + 9, 0.05);
    for (w, j) in native.weights.iter_mut().zip(jitter) {
        *w += j;
    }
    let params = native.to_params().unwrap();
    (KeypointPolicy { config: config.clone(), params }, native)
}

fn candle_loss(p: &KeypointPolicy, c: &Case) -> (Tensor, Vec<f32>, Vec<f32>) {
    candle_loss_with(p, c, DeltaLoss::Mse)
}

fn candle_loss_with(p: &KeypointPolicy, c: &Case, dl: DeltaLoss) -> (Tensor, Vec<f32>, Vec<f32>) {
    let (n, f) = (c.config.tokens(), c.config.token_dim());
    let dev = Device::Cpu;
    let tokens = Tensor::from_slice(&c.tokens, (c.batch, n, f), &dev).unwrap();
    let global = Tensor::from_slice(&c.global, (c.batch, c.config.global_dim()), &dev).unwrap();
    let out = p.forward(&tokens, &global).unwrap();
    let ch = c.config.chunk();
    let delta = Tensor::from_slice(&c.delta, (c.batch, 6 * ch), &dev).unwrap();
    let grip = Tensor::from_slice(&c.grip, (c.batch, ch), &dev).unwrap();
    let err = (&out.delta - delta).unwrap();
    let mse = match dl {
        DeltaLoss::Mse => err.sqr().unwrap(),
        DeltaLoss::L1 => err.abs().unwrap(),
    }
    .mean_all()
    .unwrap();
    let x = &out.grip;
    let softplus = (x.relu().unwrap() + (x.abs().unwrap().neg().unwrap().exp().unwrap() + 1.0).unwrap().log().unwrap()).unwrap();
    let bce = (softplus - (x * &grip).unwrap()).unwrap().mean_all().unwrap();
    let loss = (mse + (bce * 0.5).unwrap()).unwrap();
    (loss, out.delta.flatten_all().unwrap().to_vec1().unwrap(), out.gate.flatten_all().unwrap().to_vec1().unwrap())
}

fn configs() -> Vec<PolicyConfig> {
    vec![
        PolicyConfig::default(),
        PolicyConfig { gating: false, ..PolicyConfig::default() },
        PolicyConfig { k_object: 5, layers: 2, heads: 4, d_model: 32, mlp_hidden: 48, history: 3, relative: false, ..PolicyConfig::default() },
        // An action chunk of 4 (the heads predict 4 steps; the loss averages over them).
        PolicyConfig { chunk: 4, history: 5, ..PolicyConfig::default() },
        // The head reading the TCP pose (9 more global inputs) and tokens with their
        // displacement since the first frame.
        PolicyConfig { proprio: afford2act::policy::Proprio::Pose, since_start: true, chunk: 3, ..PolicyConfig::default() },
        PolicyConfig { proprio: afford2act::policy::Proprio::Rotation, ..PolicyConfig::default() },
    ]
}

#[test]
fn forward_matches_the_candle_model() {
    for (i, config) in configs().into_iter().enumerate() {
        let c = case(config.clone(), 5, i as u64);
        let (reference, native) = model(&config, 3 + i as u64);
        let fw = native.forward(&c.tokens, &c.global, c.batch).unwrap();
        let (loss, delta, gate) = candle_loss(&reference, &c);
        for (a, b) in fw.delta.iter().zip(&delta).chain(fw.gate.iter().zip(&gate)) {
            assert!((a - b).abs() < 1e-4, "config {i}: native {a} vs candle {b}");
        }
        let l = native::loss(&fw, &c.delta, &c.grip, Objective::bc(0.5));
        let lc = loss.to_scalar::<f32>().unwrap();
        assert!((l - lc).abs() < 1e-4 * lc.abs().max(1.0), "config {i}: loss {l} vs {lc}");
    }
}

/// The native backward of `obj` against candle's autograd on the same loss and against central
/// differences, on `configs` (each with its own case and model from `seed + i`).
fn assert_gradients(configs: &[PolicyConfig], obj: Objective, seed: u64) {
    for (i, config) in configs.iter().enumerate() {
        let c = case(config.clone(), 4, seed + i as u64);
        let (reference, native) = model(config, seed + 10 + i as u64);
        let fw = native.forward(&c.tokens, &c.global, c.batch).unwrap();
        let mut grad = vec![0.0f32; native.weights.len()];
        native.backward(&fw, &c.delta, &c.grip, obj, c.batch, &mut grad);

        let (loss, _, _) = candle_loss_with(&reference, &c, obj.delta_loss);
        let l = native::loss(&fw, &c.delta, &c.grip, obj);
        let lc = loss.to_scalar::<f32>().unwrap();
        assert!((l - lc).abs() < 1e-4 * lc.abs().max(1.0), "config {i}: loss {l} vs candle's {lc}");
        let store = loss.backward().unwrap();
        for ((name, _, range), (pname, t)) in native.layout.entries.iter().zip(reference.params.iter()) {
            assert_eq!(name, pname);
            let want: Vec<f32> = match store.get(t) {
                Some(g) => g.flatten_all().unwrap().to_vec1().unwrap(),
                None => vec![0.0; range.len()], // gate.* without gating: no path to the loss
            };
            let scale = want.iter().fold(1e-3f32, |m, v| m.max(v.abs()));
            for (k, (a, b)) in grad[range.clone()].iter().zip(&want).enumerate() {
                assert!((a - b).abs() <= 2e-3 * scale, "config {i}, {name}[{k}]: native {a} vs candle {b} (largest {scale})");
            }
        }

        // Central differences in f64 arithmetic of the f32 model, a few coordinates per tensor.
        let eps = 1e-3f32;
        for (name, _, range) in &native.layout.entries {
            for k in [0, range.len() / 2, range.len() - 1] {
                let at = range.start + k;
                let mut p = native.clone();
                p.weights[at] += eps;
                let up = native::loss(&p.forward(&c.tokens, &c.global, c.batch).unwrap(), &c.delta, &c.grip, obj) as f64;
                p.weights[at] -= 2.0 * eps;
                let down = native::loss(&p.forward(&c.tokens, &c.global, c.batch).unwrap(), &c.delta, &c.grip, obj) as f64;
                let fd = (up - down) / (2.0 * eps as f64);
                let g = grad[at] as f64;
                assert!((fd - g).abs() <= 5e-3 + 2e-2 * g.abs(), "config {i}, {name}[{k}]: backward {g:.6} vs finite difference {fd:.6}");
            }
        }
    }
}

#[test]
fn gradients_match_candles_autograd_and_finite_differences() {
    assert_gradients(&configs(), Objective::bc(0.5), 10);
}

#[test]
fn l1_gradients_match_candles_autograd_and_finite_differences() {
    let l1 = Objective { delta_loss: DeltaLoss::L1, ..Objective::bc(0.5) };
    assert_gradients(&configs()[..4], l1, 50);
    // The mean absolute error is not the mean squared one on these errors (|e| ≠ e²).
    let config = PolicyConfig::default();
    let c = case(config.clone(), 4, 3);
    let (_, native) = model(&config, 4);
    let fw = native.forward(&c.tokens, &c.global, c.batch).unwrap();
    let (a, b) = (native::loss(&fw, &c.delta, &c.grip, l1), native::loss(&fw, &c.delta, &c.grip, Objective::bc(0.5)));
    assert!((a - b).abs() > 1e-3, "L1 {a} equals MSE {b}");
}

#[test]
fn training_on_the_l1_loss_learns() {
    use afford2act::policy::train::{self, TrainConfig};
    let config = PolicyConfig { chunk: 1, ..PolicyConfig::default() };
    let all = demos(&config, 24, 30);
    let (tr, val) = train::split_demos(&all, 0.25);
    let norm = train::fit_normalizer(&config, tr).unwrap();
    let tc = TrainConfig { epochs: 40.0, checks: 4, loss: DeltaLoss::L1, ..TrainConfig::default() };
    let (w, s) = trained_on(2, &config, &norm, tr, val, &tc);
    let (initial, last) = (s.losses[0].1, s.val_losses.last().unwrap().1);
    // The same bar as the MSE runs above: a quarter of the untrained loss must go.
    assert!(last < 0.75 * initial, "L1 validation loss {last} did not fall below 3/4 of the untrained {initial}");
    let (w_mse, _) = trained_on(2, &config, &norm, tr, val, &TrainConfig { loss: DeltaLoss::Mse, ..tc.clone() });
    assert_ne!(w, w_mse, "the L1 loss trained the same weights as MSE");
    // The checkpoint records the loss it was trained with; the default stays out of the file.
    assert!(serde_json::to_string(&tc).unwrap().contains("\"loss\":\"l1\""));
    assert!(!serde_json::to_string(&TrainConfig::default()).unwrap().contains("\"loss\""));
}

#[test]
fn training_with_averaged_weights_learns_and_keeps_the_average() {
    use afford2act::policy::train::{self, TrainConfig};
    let config = PolicyConfig { chunk: 1, ..PolicyConfig::default() };
    let all = demos(&config, 40, 30);
    let (tr, val) = train::split_demos(&all, 0.25);
    let norm = train::fit_normalizer(&config, tr).unwrap();
    let tc = TrainConfig { epochs: 40.0, checks: 4, ..TrainConfig::default() };
    let (plain, s_plain) = trained_on(2, &config, &norm, tr, val, &tc);
    let avg = TrainConfig { ema: 0.9, ..tc.clone() };
    let (w, s) = trained_on(2, &config, &norm, tr, val, &avg);
    let (initial, last) = (s.losses[0].1, s.val_losses.last().unwrap().1);
    assert!(last < 0.75 * initial, "averaged validation loss {last} did not fall below 3/4 of the untrained {initial}");
    // The average follows the same trajectory (the training losses are the iterates'), and
    // its weights and checks are its own: apart from the last iterate's, and nearer to them
    // than the untrained weights are.
    assert_eq!(s.losses, s_plain.losses, "averaging changed the optimiser's path");
    assert_ne!(w, plain, "the averaged weights are the last step's");
    assert_ne!(s.val_losses, s_plain.val_losses, "the checks did not read the average");
    let init = NativePolicy::from_params(&config, &KeypointPolicy::init(config.clone(), 1).unwrap().params).unwrap().weights;
    let dist = |a: &[f32], b: &[f32]| a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum::<f32>().sqrt();
    assert!(dist(&w, &plain) < 0.5 * dist(&init, &plain), "the average {} from the last iterate, the start {}", dist(&w, &plain), dist(&init, &plain));
    // A vanishing decay is the last iterate itself.
    let (w0, _) = trained_on(2, &config, &norm, tr, val, &TrainConfig { ema: 1e-9, ..tc.clone() });
    assert!(w0.iter().zip(&plain).all(|(a, b)| (a - b).abs() <= 1e-6 * b.abs().max(1.0)), "decay 1e-9 is not the last iterate");
    assert_eq!(trained_on(1, &config, &norm, tr, val, &avg).0, w, "1 and 2 threads averaged different weights");
    // The checkpoint records the decay; off, it stays out of the file.
    assert!(serde_json::to_string(&avg).unwrap().contains("\"ema\":0.9"));
    assert!(!serde_json::to_string(&tc).unwrap().contains("\"ema\""));
    let mut p = KeypointPolicy::init(config.clone(), 1).unwrap();
    assert!(train::train(&mut p, &norm, tr, val, &TrainConfig { ema: 1.0, ..tc }, &|_, _, _| {}).is_err(), "a decay of 1 never moves: refused");
}

#[test]
fn adamw_follows_candles_update() {
    // loss = Σ c·w + ½ Σ w², gradient c + w: the same gradients on both sides, so only the
    // update rule is compared (through a model, a near-zero gradient's sign flips Adam's step).
    let n = 4096;
    let (w0, c) = (noise(n, 1, 1.0), noise(n, 2, 3.0));
    let var = candle_core::Var::from_slice(&w0, n, &Device::Cpu).unwrap();
    let ct = Tensor::from_slice(&c, n, &Device::Cpu).unwrap();
    let mut copt = candle_nn::AdamW::new(vec![var.clone()], candle_nn::ParamsAdamW { lr: 2e-3, weight_decay: 1e-4, ..Default::default() }).unwrap();
    let mut w = w0.clone();
    let mut opt = AdamW::new(n, 2e-3, 1e-4);
    for _ in 0..5 {
        let loss = ((var.as_tensor() * &ct).unwrap().sum_all().unwrap() + (var.as_tensor().sqr().unwrap().sum_all().unwrap() * 0.5).unwrap()).unwrap();
        copt.backward_step(&loss).unwrap();
        let grad: Vec<f32> = w.iter().zip(&c).map(|(w, c)| c + w).collect();
        opt.step(&mut w, &grad);
    }
    let want = var.as_tensor().to_vec1::<f32>().unwrap();
    for (k, (a, b)) in w.iter().zip(&want).enumerate() {
        assert!((a - b).abs() < 1e-6, "weight {k}: native {a} vs candle {b}");
    }
    let moved = w.iter().zip(&w0).filter(|(a, b)| (*a - *b).abs() > 5e-3).count();
    assert!(moved > n * 9 / 10, "five steps of 2e-3 moved only {moved} of {n} weights by 5e-3");
}

/// Synthetic demonstrations whose action is a fixed function of the keypoints (learnable).
fn demos(config: &PolicyConfig, count: usize, steps: usize) -> Vec<afford2act::policy::train::Demo> {
    use afford2act::policy::features::KeypointFrame;
    let n = config.tokens();
    (0..count)
        .map(|d| {
            let base = noise(2 * n, 100 + d as u64, 0.8);
            let (mut frames, mut actions) = (Vec::new(), Vec::new());
            for t in 0..steps {
                let points: Vec<[f32; 2]> = (0..n).map(|i| [base[2 * i] + 0.01 * t as f32, base[2 * i + 1] - 0.005 * t as f32]).collect();
                let (p0, pe) = (points[0], points[config.k_object]);
                let grip = (t > steps / 2) as u8 as f32;
                actions.push([p0[0] - pe[0], p0[1] - pe[1], 0.1 * p0[0], 0.0, 0.0, 0.2 * pe[1], grip]);
                // A depth per point (the default tokens read it), fixed over the episode.
                let depth = Some((0..n).map(|i| 0.8 + 0.01 * i as f32).collect());
                frames.push(KeypointFrame { points, confidence: vec![1.0; n], visible: vec![true; n], gripper: grip, tcp: None, depth, xyz: None });
            }
            afford2act::policy::train::Demo { seed: d as u64, instance: "synthetic".into(), frames, actions }
        })
        .collect()
}

/// `config` trained from seed 1 in a pool of `threads`: the final weights and the summary.
fn trained_on(threads: usize, config: &PolicyConfig, norm: &afford2act::policy::features::Normalizer, tr: &[afford2act::policy::train::Demo], val: &[afford2act::policy::train::Demo], tc: &afford2act::policy::train::TrainConfig) -> (Vec<f32>, afford2act::policy::train::TrainSummary) {
    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
    pool.install(|| {
        let mut p = KeypointPolicy::init(config.clone(), 1).unwrap();
        let s = afford2act::policy::train::train(&mut p, norm, tr, val, tc, &|_, _, _| {}).unwrap();
        (NativePolicy::from_params(config, &p.params).unwrap().weights, s)
    })
}

#[test]
fn training_learns_keeps_the_best_check_and_is_the_same_on_any_thread_count() {
    use afford2act::policy::train::{self, TrainConfig};
    // The single-step head: these demos' action is a function of the current keypoints only
    // (a chunk's later steps also need the time, which `a_chunked_policy_learns_the_coming_steps`
    // exposes); the default chunk's thread invariance is checked at the end.
    let config = PolicyConfig { chunk: 1, ..PolicyConfig::default() };
    let all = demos(&config, 40, 30);
    let (tr, val) = train::split_demos(&all, 0.25);
    let norm = train::fit_normalizer(&config, tr).unwrap();
    let tc = TrainConfig { epochs: 40.0, checks: 6, keep_best: true, ..TrainConfig::default() };
    let (w1, s1) = trained_on(1, &config, &norm, tr, val, &tc);
    let (w3, s3) = trained_on(3, &config, &norm, tr, val, &tc);
    assert_eq!(w1, w3, "1 and 3 threads trained different weights");
    assert_eq!(s1.losses, s3.losses);
    assert_eq!(s1.steps, (40 * tr.iter().map(|d| d.frames.len()).sum::<usize>()).div_ceil(128));
    assert_eq!(s1.val_losses.len(), 6);
    let first_val = s1.val_losses[0].1;
    let best = s1.val_losses.iter().cloned().fold((0, f32::INFINITY), |b, v| if v.1 < b.1 { v } else { b });
    assert_eq!(s1.selected_step, best.0, "the checkpoint keeps the best validation check");
    let initial = s1.losses[0].1;
    // The untrained model's loss (step 0) against held-out demos: a quarter of it must go.
    assert!(best.1 < 0.75 * initial, "validation loss {} did not fall below 3/4 of the untrained loss {initial}", best.1);
    assert!(best.1 < first_val, "no later check beat the first ({first_val})");
    let chunked = PolicyConfig::default();
    assert_eq!(chunked.chunk, 10);
    let norm = train::fit_normalizer(&chunked, tr).unwrap();
    let tc = TrainConfig { steps: 40, ..TrainConfig::default() };
    let run = |threads| {
        let (w, s) = trained_on(threads, &chunked, &norm, tr, val, &tc);
        (w, s.losses)
    };
    assert_eq!(run(1), run(3), "the default chunk: 1 and 3 threads trained different weights");
}

#[test]
fn a_chunked_policy_learns_the_coming_steps() {
    use afford2act::policy::train::{self, TrainConfig};
    // The chunk's targets include the gripper's switch and, past each demo's end, "stay":
    // predictable once one keypoint tells the time (as a tool's progress does in a task).
    let config = PolicyConfig { chunk: 5, ..PolicyConfig::default() };
    let mut all = demos(&config, 40, 30);
    for d in &mut all {
        for (t, f) in d.frames.iter_mut().enumerate() {
            f.points[1] = [t as f32 / 15.0 - 1.0, 0.5];
        }
    }
    let (tr, val) = train::split_demos(&all, 0.25);
    let norm = train::fit_normalizer(&config, tr).unwrap();
    let tc = TrainConfig { epochs: 40.0, checks: 4, ..TrainConfig::default() };
    let mut p = KeypointPolicy::init(config.clone(), 1).unwrap();
    let s = train::train(&mut p, &norm, tr, val, &tc, &|_, _, _| {}).unwrap();
    let (initial, last) = (s.losses[0].1, s.val_losses.last().unwrap().1);
    assert!(last < 0.75 * initial, "validation loss {last} did not fall below 3/4 of the untrained loss {initial}");
    let native = NativePolicy::from_params(&config, &p.params).unwrap();
    let c = case(config.clone(), 2, 7);
    let fw = native.forward(&c.tokens, &c.global, 2).unwrap();
    assert_eq!((fw.delta.len(), fw.grip.len()), (2 * 6 * 5, 2 * 5), "the heads give 5 steps per sample");
}

#[test]
fn head_dropout_gradients_match_finite_differences_with_the_masks_fixed() {
    use rand::SeedableRng;
    let config = PolicyConfig { dropout: 0.3, ..PolicyConfig::default() };
    let c = case(config.clone(), 4, 31);
    let (_, native) = model(&config, 32);
    let masks = native.dropout_masks(c.batch, 0.3, &mut rand_chacha::ChaCha8Rng::seed_from_u64(3));
    let dropped = masks.0.iter().chain(&masks.1).filter(|k| **k == 0.0).count() as f32 / (2 * c.batch * config.mlp_hidden) as f32;
    assert!((0.2..0.4).contains(&dropped), "dropped {dropped} of the units at p = 0.3");
    assert!(masks.0.iter().all(|k| *k == 0.0 || (*k - 1.0 / 0.7).abs() < 1e-6), "kept units are scaled by 1/(1-p)");
    let run = |p: &NativePolicy| p.forward_masked(&c.tokens, &c.global, c.batch, Some(masks.clone())).unwrap();
    let fw = run(&native);
    assert_ne!(fw.delta, native.forward(&c.tokens, &c.global, c.batch).unwrap().delta, "the masks change the output");
    let mut grad = vec![0.0f32; native.weights.len()];
    native.backward(&fw, &c.delta, &c.grip, Objective::bc(0.5), c.batch, &mut grad);
    let eps = 1e-3f32;
    for name in ["embed.w", "mlp1.w", "mlp1.b", "mlp2.w", "mlp2.b", "delta.w", "grip.b"] {
        let range = native.layout.range(name);
        for k in [0, range.len() / 3, range.len() / 2, range.len() - 1] {
            let at = range.start + k;
            let mut p = native.clone();
            p.weights[at] += eps;
            let up = native::loss(&run(&p), &c.delta, &c.grip, Objective::bc(0.5)) as f64;
            p.weights[at] -= 2.0 * eps;
            let down = native::loss(&run(&p), &c.delta, &c.grip, Objective::bc(0.5)) as f64;
            let fd = (up - down) / (2.0 * eps as f64);
            let g = grad[at] as f64;
            assert!((fd - g).abs() <= 5e-3 + 2e-2 * g.abs(), "{name}[{k}]: backward {g:.6} vs finite difference {fd:.6}");
        }
    }
}

#[test]
fn training_with_head_dropout_is_the_same_on_any_thread_count() {
    use afford2act::policy::train::{self, TrainConfig};
    let config = PolicyConfig { dropout: 0.2, ..PolicyConfig::default() };
    let all = demos(&config, 12, 30);
    let (tr, val) = train::split_demos(&all, 0.25);
    let norm = train::fit_normalizer(&config, tr).unwrap();
    let tc = TrainConfig { epochs: 10.0, ..TrainConfig::default() };
    let run = |threads| {
        let (w, s) = trained_on(threads, &config, &norm, tr, val, &tc);
        (w, s.losses)
    };
    let (w1, l1) = run(1);
    assert_eq!((w1, l1.clone()), run(3), "1 and 3 threads trained different weights with dropout");
    let plain = {
        let c = PolicyConfig::default();
        let mut p = KeypointPolicy::init(c.clone(), 1).unwrap();
        train::train(&mut p, &norm, tr, val, &tc, &|_, _, _| {}).unwrap().losses
    };
    assert_ne!(l1, plain, "dropout changed nothing in training");
}

#[test]
fn an_ensembles_member_zero_is_the_single_network_and_the_others_train_apart() {
    use afford2act::policy::train::{self, TrainConfig};
    let single = PolicyConfig::default();
    let all = demos(&single, 12, 20);
    let (tr, val) = train::split_demos(&all, 0.25);
    let norm = train::fit_normalizer(&single, tr).unwrap();
    let tc = TrainConfig { steps: 15, ..TrainConfig::default() };
    let (w, s) = trained_on(2, &single, &norm, tr, val, &tc);
    let three = PolicyConfig { members: 3, ..single.clone() };
    let pool = rayon::ThreadPoolBuilder::new().num_threads(2).build().unwrap();
    let (p, e) = pool.install(|| {
        let mut p = KeypointPolicy::init(three.clone(), 1).unwrap();
        let s = train::train(&mut p, &norm, tr, val, &tc, &|_, _, _| {}).unwrap();
        (p, s)
    });
    let weights = |i: usize| {
        let m = p.member(i).unwrap();
        NativePolicy::from_params(&m.config, &m.params).unwrap().weights
    };
    // Member 0 is what one network trains to from the same seed, bit for bit.
    assert_eq!(weights(0), w);
    assert_eq!((e.losses.clone(), e.steps), (s.losses.clone(), s.steps));
    // The others start elsewhere and see other batches.
    assert!(weights(1) != w && weights(2) != w && weights(1) != weights(2));
    assert_eq!(e.members.len(), 2);
    assert!(e.members.iter().all(|m| m.steps == s.steps && m.losses != s.losses));
    assert_eq!(e.parameters, 3 * s.parameters);
    // Each member is its own run from `seed + i` (trained side by side, the same as alone),
    // and one thread trains the same ensemble as two.
    let alone = {
        let mut m = KeypointPolicy::init(three.clone(), 1).unwrap().member(2).unwrap();
        train::train(&mut m, &norm, tr, val, &TrainConfig { seed: tc.seed + 2, ..tc.clone() }, &|_, _, _| {}).unwrap();
        NativePolicy::from_params(&m.config, &m.params).unwrap().weights
    };
    assert_eq!(weights(2), alone);
    let serial = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap().install(|| {
        let mut p = KeypointPolicy::init(three.clone(), 1).unwrap();
        train::train(&mut p, &norm, tr, val, &tc, &|_, _, _| {}).unwrap();
        p
    });
    assert!((0..3).all(|i| NativePolicy::from_params(&serial.member(i).unwrap().config, &serial.member(i).unwrap().params).unwrap().weights == weights(i)));
    // An ensemble of no networks is refused by its field, not trained as one.
    let mut none = KeypointPolicy::init(single.clone(), 1).unwrap();
    none.config.members = 0;
    let err = train::train(&mut none, &norm, tr, val, &tc, &|_, _, _| {}).err().expect("0 members refused").to_string();
    assert!(err.contains("policy.members"), "{err}");
    // Nor a transformer of no layers.
    let mut flat = KeypointPolicy::init(single.clone(), 1).unwrap();
    flat.config.layers = 0;
    let err = train::train(&mut flat, &norm, tr, val, &tc, &|_, _, _| {}).err().expect("0 layers refused").to_string();
    assert!(err.contains("policy.layers is 0"), "{err}");
}

#[test]
fn the_gate_penalty_gradient_matches_finite_differences() {
    let config = PolicyConfig::default();
    let c = case(config.clone(), 4, 41);
    let (_, native) = model(&config, 42);
    let fw = native.forward(&c.tokens, &c.global, c.batch).unwrap();
    let obj = Objective { gate_penalty: 0.8, ..Objective::bc(0.5) };
    let (mut with, mut without) = (vec![0.0f32; native.weights.len()], vec![0.0f32; native.weights.len()]);
    native.backward(&fw, &c.delta, &c.grip, obj, c.batch, &mut with);
    native.backward(&fw, &c.delta, &c.grip, Objective::bc(0.5), c.batch, &mut without);
    // The penalty's value: the batch mean of Σ w², between 1/N (uniform) and 1.
    let conc = native::gate_concentration_sum(&fw) / c.batch as f32;
    assert!(conc > 1.0 / config.tokens() as f32 && conc < 1.0, "mean concentration {conc}");
    let bc = native::loss(&fw, &c.delta, &c.grip, Objective::bc(0.5));
    assert!((native::objective(&fw, &c.delta, &c.grip, obj) - bc - 0.8 * conc).abs() < 1e-6);
    let eps = 1e-3f32;
    let mut changed = 0;
    for name in ["gate.w", "gate.b", "lnf.g", "embed.w", "index"] {
        let Some((_, _, range)) = native.layout.entries.iter().find(|(n, _, _)| n == name).cloned() else { continue };
        for k in [0, range.len() / 3, range.len() / 2, range.len() - 1] {
            let at = range.start + k;
            let mut p = native.clone();
            p.weights[at] += eps;
            let up = native::objective(&p.forward(&c.tokens, &c.global, c.batch).unwrap(), &c.delta, &c.grip, obj) as f64;
            p.weights[at] -= 2.0 * eps;
            let down = native::objective(&p.forward(&c.tokens, &c.global, c.batch).unwrap(), &c.delta, &c.grip, obj) as f64;
            let fd = (up - down) / (2.0 * eps as f64);
            let g = with[at] as f64;
            assert!((fd - g).abs() <= 5e-3 + 2e-2 * g.abs(), "{name}[{k}]: backward {g:.6} vs finite difference {fd:.6}");
            changed += usize::from((with[at] - without[at]).abs() > 1e-5);
        }
    }
    assert!(changed > 4, "the penalty moved only {changed} of the checked gradients");
    // Without the gate there is no concentration to penalise: the gradient is the loss's.
    let uniform = PolicyConfig { gating: false, ..PolicyConfig::default() };
    let (_, plain) = model(&uniform, 43);
    let fw = plain.forward(&c.tokens, &c.global, c.batch).unwrap();
    let (mut a, mut b) = (vec![0.0f32; plain.weights.len()], vec![0.0f32; plain.weights.len()]);
    plain.backward(&fw, &c.delta, &c.grip, obj, c.batch, &mut a);
    plain.backward(&fw, &c.delta, &c.grip, Objective::bc(0.5), c.batch, &mut b);
    assert_eq!(a, b);
}

#[test]
fn the_gate_penalty_spreads_the_trained_gate_and_the_policy_still_learns() {
    use afford2act::policy::train::{self, TrainConfig};
    // These demos' action reads token 0 and the end-effector tokens only: a gate free to
    // concentrate does.
    let config = PolicyConfig { chunk: 1, ..PolicyConfig::default() };
    let all = demos(&config, 40, 30);
    let (tr, val) = train::split_demos(&all, 0.25);
    let norm = train::fit_normalizer(&config, tr).unwrap();
    let c = case(config.clone(), 64, 51);
    let run = |gate_penalty: f32| {
        let tc = TrainConfig { epochs: 40.0, checks: 4, gate_penalty, ..TrainConfig::default() };
        let (w, s) = trained_on(2, &config, &norm, tr, val, &tc);
        let net = NativePolicy { config: config.clone(), layout: native::Layout::new(&config), weights: w };
        let fw = net.forward(&c.tokens, &c.global, c.batch).unwrap();
        let k_eff = fw.gate.chunks(config.tokens()).map(afford2act::types::k_eff).sum::<f32>() / c.batch as f32;
        (k_eff, s.losses[0].1, s.val_losses.last().unwrap().1)
    };
    let (free, initial, _) = run(0.0);
    let (mild, _, val) = run(0.1);
    let (strong, _, _) = run(1.0);
    // A stronger penalty spreads the gate further (a sign error in its gradient would
    // concentrate it instead), and at the weight the validation sweep measured (0.1) the
    // policy still learns as the other training tests ask.
    assert!(free < mild && mild < strong, "K_eff {free} (no penalty), {mild} (0.1), {strong} (1.0)");
    assert!(val < 0.75 * initial, "with the penalty the validation loss {val} did not fall below 3/4 of the untrained loss {initial}");
}
