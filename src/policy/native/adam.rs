//! AdamW on a flat parameter vector, the update of `candle_nn::AdamW` (decoupled weight decay
//! on every parameter, bias-corrected moments, β = (0.9, 0.999), ε = 1e-8), so the native
//! trainer follows the recipe the candle one did.

#[derive(Debug, Clone)]
pub struct AdamW {
    pub lr: f64,
    pub weight_decay: f64,
    m: Vec<f32>,
    v: Vec<f32>,
    t: i32,
}

const BETA1: f32 = 0.9;
const BETA2: f32 = 0.999;
const EPS: f32 = 1e-8;

impl AdamW {
    pub fn new(len: usize, lr: f64, weight_decay: f64) -> Self {
        AdamW { lr, weight_decay, m: vec![0.0; len], v: vec![0.0; len], t: 0 }
    }

    pub fn step(&mut self, weights: &mut [f32], grad: &[f32]) {
        self.t += 1;
        let (lr, decay) = (self.lr as f32, 1.0 - (self.lr * self.weight_decay) as f32);
        let scale_m = 1.0 / (1.0 - BETA1.powi(self.t));
        let scale_v = 1.0 / (1.0 - BETA2.powi(self.t));
        for (((w, g), m), v) in weights.iter_mut().zip(grad).zip(self.m.iter_mut()).zip(self.v.iter_mut()) {
            *m = *m * BETA1 + g * (1.0 - BETA1);
            *v = *v * BETA2 + g * g * (1.0 - BETA2);
            let step = (*m * scale_m) / ((*v * scale_v).sqrt() + EPS);
            *w = *w * decay - step * lr;
        }
    }
}
