//! ACT's temporal ensembling (Zhao et al., 2023) for a policy that predicts a chunk of actions
//! per step: the action executed now is the weighted mean of every prediction made for now by
//! the last `chunk` steps, with weight `exp(-k · i)` for the i-th oldest (with k > 0 the oldest
//! prediction weighs most, as in ACT; with k < 0 the newest does, so the executed action
//! follows the latest observation more closely). With a chunk of 1 it is the prediction itself.

use std::collections::VecDeque;

/// ACT's default `k = 0.01`: close to a plain mean over the chunk.
pub const DECAY: f32 = 0.01;

/// One step's prediction: `chunk` deltas (denormalised) and gripper closing probabilities.
struct Prediction {
    delta: Vec<[f32; 6]>,
    grip: Vec<f32>,
}

pub struct Ensemble {
    chunk: usize,
    /// `k` of the weights `exp(-k · i)`.
    decay: f32,
    /// Oldest first; at most `chunk` (older ones predict nothing for now).
    past: VecDeque<Prediction>,
}

impl Ensemble {
    pub fn new(chunk: usize, decay: f32) -> Self {
        Ensemble {
            chunk: chunk.max(1),
            decay,
            past: VecDeque::new(),
        }
    }

    pub fn reset(&mut self) {
        self.past.clear();
    }

    /// Adds this step's chunk (`delta` holds `chunk` deltas, `grip` `chunk` probabilities) and
    /// returns the action to execute now.
    pub fn push(&mut self, delta: Vec<[f32; 6]>, grip: Vec<f32>) -> ([f32; 6], f32) {
        debug_assert!(delta.len() == self.chunk && grip.len() == self.chunk);
        if self.chunk == 1 {
            return (delta[0], grip[0]);
        }
        self.past.push_back(Prediction { delta, grip });
        if self.past.len() > self.chunk {
            self.past.pop_front();
        }
        let newest = self.past.len() - 1;
        let (mut d, mut g, mut wsum) = ([0.0f32; 6], 0.0f32, 0.0f32);
        for (i, p) in self.past.iter().enumerate() {
            // The i-th oldest was made `newest - i` steps ago: its entry for now is that index.
            let at = newest - i;
            let w = libm::expf(-self.decay * i as f32);
            for (a, v) in d.iter_mut().zip(&p.delta[at]) {
                *a += w * v;
            }
            g += w * p.grip[at];
            wsum += w;
        }
        (d.map(|v| v / wsum), g / wsum)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_step_averages_the_predictions_made_for_it() {
        let mut e = Ensemble::new(3, DECAY);
        let chunk = |base: f32| {
            (
                (0..3).map(|k| [base + k as f32; 6]).collect(),
                vec![base / 10.0; 3],
            )
        };
        // Step 0: only its own prediction.
        let (d, g) = {
            let (a, b) = chunk(0.0);
            e.push(a, b)
        };
        assert_eq!((d[0], g), (0.0, 0.0));
        // Step 1: step 0's entry 1 (= 1) and step 1's entry 0 (= 10), oldest weighted exp(0).
        let (d, _) = {
            let (a, b) = chunk(10.0);
            e.push(a, b)
        };
        let w1 = (-DECAY).exp();
        assert!(
            (d[0] - (1.0 + 10.0 * w1) / (1.0 + w1)).abs() < 1e-5,
            "{d:?}"
        );
        // Step 3: step 0's prediction is out of reach (chunk 3); steps 1–3 give 12, 21, 30.
        let _ = {
            let (a, b) = chunk(20.0);
            e.push(a, b)
        };
        let (d, _) = {
            let (a, b) = chunk(30.0);
            e.push(a, b)
        };
        let w = [1.0, w1, (-2.0 * DECAY).exp()];
        let want = (12.0 * w[0] + 21.0 * w[1] + 30.0 * w[2]) / (w[0] + w[1] + w[2]);
        assert!((d[3] - want).abs() < 1e-4, "{} vs {want}", d[3]);
        e.reset();
        let (d, _) = {
            let (a, b) = chunk(5.0);
            e.push(a, b)
        };
        assert_eq!(d[0], 5.0, "reset forgets the old predictions");
    }

    #[test]
    fn a_negative_decay_weighs_the_newest_prediction_most() {
        // Chunk 2, k = -ln 3: the newest prediction weighs 3 times the oldest.
        let mut e = Ensemble::new(2, -(3.0f32).ln());
        e.push(vec![[0.0; 6], [4.0; 6]], vec![0.0, 1.0]);
        let (d, g) = e.push(vec![[8.0; 6], [0.0; 6]], vec![0.0, 0.0]);
        // For this step: the older prediction's entry 1 (4, closing 1), the newer's entry 0 (8, 0).
        assert!((d[0] - (4.0 + 3.0 * 8.0) / 4.0).abs() < 1e-5, "{d:?}");
        assert!((g - 0.25).abs() < 1e-6, "{g}");
    }

    #[test]
    fn a_chunk_of_one_is_the_prediction_itself() {
        let mut e = Ensemble::new(1, DECAY);
        for v in [0.3f32, -1.7, 2.0] {
            assert_eq!(e.push(vec![[v; 6]], vec![0.25]), ([v; 6], 0.25));
        }
    }
}
