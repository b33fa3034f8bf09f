//! Adam (Kingma & Ba 2015, PyTorch's `torch.optim.Adam` without weight decay) and the cosine
//! learning-rate schedule (`CosineAnnealingLR`), as the authors train (lr 1e-4 annealed to
//! 0.05·lr over the run).
//!
//! Per parameter, at step k = 1, 2, … with gradient g:
//! `m ← β₁m + (1 − β₁)g`, `v ← β₂v + (1 − β₂)g²`,
//! `p ← p − lr·(m/(1 − β₁ᵏ)) / (√(v/(1 − β₂ᵏ)) + ε)`.
//! The schedule's rate for step index s (0-based) of S:
//! `lr_s = η_min + (lr₀ − η_min)·(1 + cos(π s / S))/2`.

use serde::{Deserialize, Serialize};

/// Adam's constants.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AdamSettings {
    /// β₁ (0.9).
    pub beta1: f32,
    /// β₂ (0.999).
    pub beta2: f32,
    /// ε (1e-8).
    pub epsilon: f32,
}

impl Default for AdamSettings {
    fn default() -> Self {
        Self { beta1: 0.9, beta2: 0.999, epsilon: 1e-8 }
    }
}

/// Adam's moments for a list of tensors.
#[derive(Debug, Clone, PartialEq)]
pub struct Adam {
    /// Constants.
    pub settings: AdamSettings,
    /// Steps taken.
    pub steps: u64,
    /// First moments, one vector per tensor.
    pub m: Vec<Vec<f32>>,
    /// Second moments.
    pub v: Vec<Vec<f32>>,
}

impl Adam {
    /// Zero moments for tensors of the given lengths.
    pub fn new(settings: AdamSettings, lengths: &[usize]) -> Self {
        Self {
            settings,
            steps: 0,
            m: lengths.iter().map(|&n| vec![0.0; n]).collect(),
            v: lengths.iter().map(|&n| vec![0.0; n]).collect(),
        }
    }

    /// One step at learning rate `lr` over `params` with gradients `grads` (same shapes, same
    /// order as at construction).
    pub fn step(&mut self, params: &mut [&mut [f32]], grads: &[&[f32]], lr: f32) {
        self.steps += 1;
        let AdamSettings { beta1, beta2, epsilon } = self.settings;
        let k = self.steps as i32;
        let bias1 = 1.0 - f64::from(beta1).powi(k);
        let bias2 = 1.0 - f64::from(beta2).powi(k);
        let step_size = (f64::from(lr) / bias1) as f32;
        let root_bias2 = bias2.sqrt() as f32;
        for (((p, g), m), v) in params.iter_mut().zip(grads).zip(&mut self.m).zip(&mut self.v) {
            for (((p, g), m), v) in p.iter_mut().zip(g.iter()).zip(m.iter_mut()).zip(v.iter_mut()) {
                *m = beta1 * *m + (1.0 - beta1) * g;
                *v = beta2 * *v + (1.0 - beta2) * g * g;
                let denom = v.sqrt() / root_bias2 + epsilon;
                *p -= step_size * *m / denom;
            }
        }
    }
}

/// `CosineAnnealingLR(T_max = steps, eta_min = floor · lr)`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CosineSchedule {
    /// Initial rate (1e-4).
    pub lr: f32,
    /// Final rate as a fraction of `lr` (0.05).
    pub floor: f32,
    /// Steps of the whole run.
    pub steps: u32,
}

impl CosineSchedule {
    /// The rate of step `s` (0-based).
    pub fn rate(&self, s: u32) -> f32 {
        let eta_min = f64::from(self.lr) * f64::from(self.floor);
        let progress = if self.steps == 0 { 0.0 } else { f64::from(s.min(self.steps)) / f64::from(self.steps) };
        (eta_min + (f64::from(self.lr) - eta_min) * 0.5 * (1.0 + (std::f64::consts::PI * progress).cos())) as f32
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn adam_matches_hand_computed_steps() {
        let mut p = vec![1.0f32, -2.0];
        let mut adam = Adam::new(AdamSettings::default(), &[2]);
        // Step 1: m = 0.1 g, v = 0.001 g², m̂ = g, v̂ = g² → p −= lr·g/(|g| + ε).
        adam.step(&mut [&mut p], &[&[0.5, -4.0]], 0.1);
        assert!((p[0] - (1.0 - 0.1 * 0.5 / (0.5 + 1e-8))).abs() < 1e-7);
        assert!((p[1] - (-2.0 + 0.1 * 4.0 / (4.0 + 1e-8))).abs() < 1e-7);
        // Step 2 with g = (1, 2): m = 0.09·(0.5, −4) + 0.1·(1, 2), v = 0.999·0.001·g₁² + 0.001·g₂².
        adam.step(&mut [&mut p], &[&[1.0, 2.0]], 0.1);
        let m: [f64; 2] = [0.9 * 0.05 + 0.1, 0.9 * -0.4 + 0.2];
        let v: [f64; 2] = [0.999 * 0.001 * 0.25 + 0.001, 0.999 * 0.001 * 16.0 + 0.001 * 4.0];
        let (b1, b2) = (1.0 - 0.9f64.powi(2), 1.0 - 0.999f64.powi(2));
        let want0 = (1.0 - 0.1 * 0.5 / (0.5 + 1e-8)) - 0.1 * (m[0] / b1) / ((v[0] / b2).sqrt() + 1e-8);
        let want1 = (-2.0 + 0.1 * 4.0 / (4.0 + 1e-8)) - 0.1 * (m[1] / b1) / ((v[1] / b2).sqrt() + 1e-8);
        assert!((f64::from(p[0]) - want0).abs() < 1e-6, "{} vs {want0}", p[0]);
        assert!((f64::from(p[1]) - want1).abs() < 1e-6, "{} vs {want1}", p[1]);
    }

    #[test]
    fn zero_gradients_never_move_parameters() {
        let mut p = vec![0.25f32; 5];
        let mut adam = Adam::new(AdamSettings::default(), &[5]);
        for _ in 0..10 {
            adam.step(&mut [&mut p], &[&[0.0; 5]], 1e-4);
        }
        assert_eq!(p, vec![0.25; 5]);
    }

    #[test]
    fn cosine_schedule_anneals_from_lr_to_its_floor() {
        let s = CosineSchedule { lr: 1e-4, floor: 0.05, steps: 1000 };
        assert!((s.rate(0) - 1e-4).abs() < 1e-12);
        assert!((s.rate(500) - 0.5 * (1e-4 + 5e-6)).abs() < 1e-11);
        assert!((s.rate(1000) - 5e-6).abs() < 1e-12);
        // PyTorch's closed form at a quarter: η_min + (lr − η_min)(1 + cos(π/4))/2.
        let q = 5e-6 + (1e-4 - 5e-6) * (1.0 + std::f64::consts::FRAC_1_SQRT_2) / 2.0;
        assert!((f64::from(s.rate(250)) - q).abs() < 1e-11);
    }
}
