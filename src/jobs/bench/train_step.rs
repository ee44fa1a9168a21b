//! `bench --suite train-step`: one AdamW step of the policy at batch 128 (the default
//! architecture: 10-step chunk, 69k parameters) on the native engine at 1 and 2 threads and on candle's
//! autograd, on the same batch in one run. `scripts/policy_step_vs_torch.sh` runs PyTorch's
//! figure beside it.

use std::time::Instant;

use candle_nn::Optimizer;

use crate::error::Result;
use crate::jobs::bench::{Figure, median};
use crate::nn::err;
use crate::policy::native::{AdamW, NativePolicy};
use crate::policy::train::{Batch, TrainConfig, Workspace, step};
use crate::policy::{KeypointPolicy, PolicyConfig};

/// A deterministic batch of `batch` samples with standard-normal-like features.
fn batch(config: &PolicyConfig, batch: usize) -> Batch {
    let mut b = Batch::new();
    let mut s = 0x9e3779b97f4a7c15u64;
    let mut next = || {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        (s >> 40) as f32 / (1u64 << 24) as f32 * 2.0 - 1.0
    };
    b.tokens = (0..batch * config.tokens() * config.token_dim()).map(|_| next()).collect();
    // 0/1 like a gripper command (a proprio head reads them as standardised values).
    b.global = (0..batch * config.global_dim()).map(|_| (next() > 0.0) as u8 as f32).collect();
    b.delta = (0..batch * 6 * config.chunk()).map(|_| next()).collect();
    b.grip = (0..batch * config.chunk()).map(|_| 0.5 + 0.5 * next()).collect();
    b.len = batch;
    b
}

/// Median milliseconds of `f` over `reps` rounds of `n` calls, after `n` warm-up calls.
fn time(n: usize, reps: usize, mut f: impl FnMut() -> Result<()>) -> Result<f64> {
    for _ in 0..n {
        f()?;
    }
    let mut ms = Vec::new();
    for _ in 0..reps {
        let t = Instant::now();
        for _ in 0..n {
            f()?;
        }
        ms.push(t.elapsed().as_secs_f64() * 1e3 / n as f64);
    }
    Ok(median(ms))
}

pub fn suite(short: bool) -> Result<Vec<Figure>> {
    let config = PolicyConfig::default();
    let tc = TrainConfig::default();
    let b = batch(&config, tc.batch);
    let (n, reps) = if short { (10, 3) } else { (50, 5) };
    let reference = KeypointPolicy::init(config.clone(), 0)?;
    let params = reference.params.count();
    let mut figures = Vec::new();
    for threads in [1, 2] {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().map_err(|e| crate::Error::Runtime(e.to_string()))?;
        let mut net = NativePolicy::from_params(&config, &reference.params)?;
        let mut opt = AdamW::new(net.weights.len(), tc.lr, tc.weight_decay);
        let mut ws = Workspace::default();
        let ms = pool.install(|| time(n, reps, || step(&mut net, &mut opt, &mut ws, &b, crate::policy::native::Objective::bc(tc.grip_weight), 0).map(|_| ())))?;
        figures.push(Figure::at_most(
            &format!("native_train_step_{threads}t_ms"),
            ms,
            "ms",
            None,
            format!("one AdamW step (forward, backward, update) at batch {}, {params} parameters, native engine, {threads} thread(s), median of {reps}×{n}", tc.batch),
        ));
    }
    let mut opt = candle_nn::AdamW::new(reference.params.vars(), candle_nn::ParamsAdamW { lr: tc.lr, weight_decay: tc.weight_decay, ..Default::default() }).map_err(err("bench"))?;
    let ms = time(n.min(20), reps, || {
        let l = b.candle_loss(&reference, tc.grip_weight, tc.loss).map_err(err("bench"))?;
        opt.backward_step(&l).map_err(err("bench"))
    })?;
    let threads = std::env::var("RAYON_NUM_THREADS").unwrap_or_else(|_| "all cores".into());
    figures.push(Figure::at_most("candle_train_step_ms", ms, "ms", None, format!("the same step on candle's autograd and AdamW (the trainer before issue 17), threads: {threads}")));
    Ok(figures)
}

#[cfg(test)]
mod tests {
    use super::batch;
    use crate::policy::native::{AdamW, NativePolicy};
    use crate::policy::train::{Workspace, step};
    use crate::policy::{KeypointPolicy, PolicyConfig, Proprio};

    #[test]
    fn the_timed_batch_fits_the_default_head_and_a_proprio_one() {
        // The default head predicts a 10-step chunk; a batch sized for one step would not run.
        for config in [PolicyConfig::default(), PolicyConfig { proprio: Proprio::Pose, chunk: 1, ..PolicyConfig::default() }] {
            let b = batch(&config, 40);
            let mut net = NativePolicy::from_params(&config, &KeypointPolicy::init(config.clone(), 0).unwrap().params).unwrap();
            let mut opt = AdamW::new(net.weights.len(), 1e-3, 0.0);
            let loss = step(&mut net, &mut opt, &mut Workspace::default(), &b, crate::policy::native::Objective::bc(0.5), 0).unwrap();
            assert!(loss.is_finite() && loss > 0.0, "{loss}");
        }
    }
}
