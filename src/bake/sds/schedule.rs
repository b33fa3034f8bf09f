//! The CogVideoX noise schedule and the annealed timestep sampler of the bake.
//!
//! **ᾱ table** (diffusers `CogVideoXDDIMScheduler.__init__`, in float64 as torch keeps it;
//! CogVideoXDPMScheduler gives bit-identical values):
//!
//! ```text
//! β_i = linspace(√β_start, √β_end, T)_i²          scaled_linear, T = 1000
//! ᾱ_t = Π_{i≤t} (1 − β_i)
//! ᾱ_t ← ᾱ_t / (s + (1 − s)·ᾱ_t)                   SNR shift (SNR/s; s = snr_shift_scale = 3 for 2B)
//! √ᾱ_t ← (√ᾱ_t − √ᾱ_{T−1})·√ᾱ_0 / (√ᾱ_0 − √ᾱ_{T−1})   zero terminal SNR (Lin et al. 2024)
//! ```
//!
//! After the rescale ᾱ_999 = 0 exactly (x_999 is pure noise), so nothing may divide by √ᾱ
//! there. `linspace` is computed as torch does (from both ends, `start + i·step` for the first
//! half and `end − (T−1−i)·step` for the second) so the table matches diffusers' to the last
//! bits, not merely to 1e-15.
//!
//! **Timesteps** (the authors' `optimize.py`): t ~ U{t_min … t_max} inclusive, t_min = 20,
//! `t_max = int(980·(1 − p) + (20 + 0.75·960)·p)` with p the training progress, so the upper end
//! anneals from 980 to 740: late steps see less noise and refine instead of re-imagining.

use serde::{Deserialize, Serialize};

use crate::rng::SplitMix64;

/// CogVideoX-2B's `scheduler_config.json` (THUDM/CogVideoX-2b), the fields that define ᾱ.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SchedulerConfig {
    /// Training timesteps T (1000).
    pub num_train_timesteps: u32,
    /// β at t = 0 (0.00085).
    pub beta_start: f64,
    /// β at t = T − 1 (0.012).
    pub beta_end: f64,
    /// `scaled_linear` (the only one CogVideoX uses).
    pub beta_schedule: String,
    /// The SNR shift s (3 for 2B, 1 for 5B).
    pub snr_shift_scale: f64,
    /// Whether √ᾱ is rescaled to a zero terminal SNR (true for CogVideoX).
    pub rescale_betas_zero_snr: bool,
    /// `v_prediction` (what the guidance algebra assumes).
    pub prediction_type: String,
}

impl Default for SchedulerConfig {
    /// CogVideoX-2B's values.
    fn default() -> Self {
        Self {
            num_train_timesteps: 1000,
            beta_start: 0.00085,
            beta_end: 0.012,
            beta_schedule: "scaled_linear".into(),
            snr_shift_scale: 3.0,
            rescale_betas_zero_snr: true,
            prediction_type: "v_prediction".into(),
        }
    }
}

/// The ᾱ table of a scheduler config (see the module notes).
#[derive(Debug, Clone, PartialEq)]
pub struct NoiseSchedule {
    alphas_cumprod: Vec<f64>,
}

impl NoiseSchedule {
    /// CogVideoX-2B's schedule.
    pub fn cogvideox_2b() -> Self {
        Self::from_config(&SchedulerConfig::default()).unwrap_or_else(|_| unreachable!("the default config is valid"))
    }

    /// The schedule of `config`; `Err` names the first setting it cannot reproduce.
    pub fn from_config(config: &SchedulerConfig) -> Result<Self, String> {
        if config.beta_schedule != "scaled_linear" {
            return Err(format!(
                "beta_schedule {:?}: only \"scaled_linear\" (CogVideoX's) is implemented",
                config.beta_schedule
            ));
        }
        let n = config.num_train_timesteps as usize;
        if n < 2 {
            return Err(format!("num_train_timesteps {n}: expected at least 2"));
        }
        let valid = |b: f64| b.is_finite() && b > 0.0 && b < 1.0;
        if !valid(config.beta_start) || !valid(config.beta_end) {
            return Err(format!(
                "beta_start {} / beta_end {}: expected values in (0, 1)",
                config.beta_start, config.beta_end
            ));
        }
        let s = config.snr_shift_scale;
        if !(s.is_finite() && s > 0.0) {
            return Err(format!("snr_shift_scale {s}: expected a finite value > 0"));
        }
        let (lo, hi) = (config.beta_start.sqrt(), config.beta_end.sqrt());
        let step = (hi - lo) / (n - 1) as f64;
        let mut alphas = Vec::with_capacity(n);
        let mut prod = 1.0f64;
        for i in 0..n {
            // torch.linspace: from the start for the first half, from the end for the second.
            let root = if i < n / 2 { lo + step * i as f64 } else { hi - step * (n - 1 - i) as f64 };
            prod *= 1.0 - root * root;
            alphas.push(prod);
        }
        for a in &mut alphas {
            *a /= s + (1.0 - s) * *a;
        }
        if config.rescale_betas_zero_snr {
            let first = alphas[0].sqrt();
            let last = alphas[n - 1].sqrt();
            for a in &mut alphas {
                let r = (a.sqrt() - last) * first / (first - last);
                *a = r * r;
            }
        }
        Ok(Self { alphas_cumprod: alphas })
    }

    /// ᾱ_t; `None` past the table.
    pub fn alpha_bar(&self, t: u32) -> Option<f64> {
        self.alphas_cumprod.get(t as usize).copied()
    }

    /// The whole table, t = 0 … T − 1.
    pub fn alphas_cumprod(&self) -> &[f64] {
        &self.alphas_cumprod
    }

    /// T.
    pub fn len(&self) -> u32 {
        self.alphas_cumprod.len() as u32
    }

    /// Whether the table is empty (never, for a built schedule).
    pub fn is_empty(&self) -> bool {
        self.alphas_cumprod.is_empty()
    }

    /// DDIM's `trailing` timesteps for `steps` inference steps:
    /// `round(arange(T, 0, −T/steps)) − 1`, e.g. 999, 979, …, 19 for 50.
    pub fn ddim_trailing_timesteps(&self, steps: u32) -> Vec<u32> {
        let t = f64::from(self.len());
        let stride = t / f64::from(steps.max(1));
        let mut out = Vec::new();
        let mut k = 0u32;
        loop {
            let v = t - f64::from(k) * stride;
            if v <= 0.0 {
                break;
            }
            // numpy rounds half to even; the values here are integers or far from .5.
            out.push((v.round_ties_even() as i64 - 1).max(0) as u32);
            k += 1;
        }
        out
    }
}

/// The authors' lowest timestep.
pub const T_MIN: u32 = 20;
/// The upper end at the start of the bake.
pub const T_MAX_START: u32 = 980;
/// The upper end at the end of the bake: 20 + 0.75·960.
pub const T_MAX_END: u32 = 740;

/// The annealed timestep sampler (see the module notes).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct TimestepSampler {
    /// Lowest timestep (20).
    pub t_min: u32,
    /// t_max at progress 0 (980).
    pub t_max_start: u32,
    /// t_max at progress 1 (740).
    pub t_max_end: u32,
}

impl Default for TimestepSampler {
    fn default() -> Self {
        Self { t_min: T_MIN, t_max_start: T_MAX_START, t_max_end: T_MAX_END }
    }
}

impl TimestepSampler {
    /// `int(t_max_start·(1 − p) + t_max_end·p)`, p clamped to [0, 1], never below t_min.
    pub fn t_max(&self, progress: f32) -> u32 {
        let p = f64::from(progress.clamp(0.0, 1.0));
        let t = f64::from(self.t_max_start) * (1.0 - p) + f64::from(self.t_max_end) * p;
        (t as u32).max(self.t_min)
    }

    /// One draw of t ~ U{t_min … t_max(p)}: a single `below` call on `rng`.
    pub fn sample(&self, progress: f32, rng: &mut SplitMix64) -> u32 {
        let hi = self.t_max(progress);
        self.t_min + rng.below(hi - self.t_min + 1)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn terminal_alpha_bar_is_exactly_zero_and_the_table_decreases() {
        let s = NoiseSchedule::cogvideox_2b();
        assert_eq!(s.len(), 1000);
        assert_eq!(s.alpha_bar(999), Some(0.0));
        assert!(s.alphas_cumprod().windows(2).all(|w| w[1] < w[0]));
        assert!((s.alpha_bar(0).unwrap_or(0.0) - 0.997_454_327_643_006_9).abs() < 1e-15);
    }

    #[test]
    fn t_max_anneals_from_980_to_740() {
        let s = TimestepSampler::default();
        assert_eq!(s.t_max(0.0), 980);
        assert_eq!(s.t_max(1.0), 740);
        assert_eq!(s.t_max(0.5), 860);
    }
}
