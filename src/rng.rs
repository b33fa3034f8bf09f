//! A tiny seeded random number generator shared by every stochastic part of the crate.
//!
//! SplitMix64 (Steele, Lea & Flood, *Fast splittable pseudorandom number generators*,
//! OOPSLA 2014): one 64-bit add and a 3-round mix per draw. It passes BigCrush, is
//! trivially reproducible across platforms and thread counts, and has no dependency whose
//! output could change under a version bump — which matters because runs must be
//! bit-identical for a given seed.

/// Seeded pseudorandom generator (SplitMix64).
#[derive(Debug, Clone)]
pub struct SplitMix64 {
    state: u64,
}

/// The golden-ratio increment of SplitMix64 (2^64 / φ, odd).
pub const GOLDEN_GAMMA: u64 = 0x9E37_79B9_7F4A_7C15;

/// The multipliers of SplitMix64's output mix (Stafford's "Mix13" variant, as published).
pub const MIX_MULTIPLIERS: [u64; 2] = [0xBF58_476D_1CE4_E5B9, 0x94D0_49BB_1331_11EB];

/// SplitMix64's output function (a 3-round mix of the state).
#[inline]
fn mix(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(MIX_MULTIPLIERS[0]);
    z = (z ^ (z >> 27)).wrapping_mul(MIX_MULTIPLIERS[1]);
    z ^ (z >> 31)
}

/// Draw `j` (from 0) of a generator in state `state`, without stepping it: SplitMix64 is
/// counter-based (draw `j` is `mix(state + (j + 1) γ)`), so parallel code — a GPU thread per
/// particle — draws exactly the sequence the serial generator would.
#[inline]
pub fn draw_at(state: u64, j: u64) -> u64 {
    mix(state.wrapping_add(j.wrapping_add(1).wrapping_mul(GOLDEN_GAMMA)))
}

/// 64 random bits as a uniform `f32` in [0, 1): the top 24 bits, each value exact.
#[inline]
pub fn unit_f32(bits: u64) -> f32 {
    (bits >> 40) as f32 * (1.0 / (1u64 << 24) as f32)
}

impl SplitMix64 {
    /// A generator whose sequence is fully determined by `seed`.
    pub fn new(seed: u64) -> Self {
        Self { state: seed }
    }

    /// The generator's whole state: `SplitMix64::new(g.state())` continues exactly where `g`
    /// is (for checkpoints).
    pub fn state(&self) -> u64 {
        self.state
    }

    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(GOLDEN_GAMMA);
        mix(self.state)
    }

    /// Steps the generator past `draws` draws at once (what [`draw_at`] readers consumed).
    pub fn skip(&mut self, draws: u64) {
        self.state = self.state.wrapping_add(draws.wrapping_mul(GOLDEN_GAMMA));
    }

    /// Uniform in [0, 1), with 24 bits of precision (every value exactly representable).
    pub fn next_f32(&mut self) -> f32 {
        unit_f32(self.next_u64())
    }

    /// Uniform in [lo, hi).
    pub fn range_f32(&mut self, lo: f32, hi: f32) -> f32 {
        lo + (hi - lo) * self.next_f32()
    }

    /// Standard normal sample (Box–Muller; one of the pair is discarded for simplicity).
    pub fn normal_f32(&mut self) -> f32 {
        let u1 = 1.0 - self.next_f32(); // (0, 1]
        let u2 = self.next_f32();
        (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos()
    }

    /// Uniform integer in [0, n) (n > 0), by Lemire's multiply-shift (bias < 2^-32 for n < 2^32).
    pub fn below(&mut self, n: u32) -> u32 {
        (((self.next_u64() >> 32) * u64::from(n)) >> 32) as u32
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counter_draws_and_skip_follow_the_serial_sequence() {
        for seed in [0, 7, u64::MAX - 3] {
            let mut serial = SplitMix64::new(seed);
            for j in 0..1000 {
                assert_eq!(serial.next_u64(), draw_at(seed, j), "seed {seed}, draw {j}");
            }
            let mut skipped = SplitMix64::new(seed);
            skipped.skip(1000);
            assert_eq!(skipped.next_u64(), serial.next_u64());
        }
        // The published first output of SplitMix64 seeded with 0 (Vigna's splitmix64.c).
        assert_eq!(draw_at(0, 0), 0xE220_A839_7B1D_CDAF);
    }

    #[test]
    fn same_seed_gives_same_sequence_and_uniform_mean() {
        let mut a = SplitMix64::new(7);
        let mut b = SplitMix64::new(7);
        let mut sum = 0.0f64;
        for _ in 0..100_000 {
            let x = a.next_f32();
            assert_eq!(x.to_bits(), b.next_f32().to_bits());
            assert!((0.0..1.0).contains(&x));
            sum += f64::from(x);
        }
        // Mean of U(0,1) over 1e5 draws: σ = 1/sqrt(12e5) ≈ 9e-4; 5σ bound.
        assert!((sum / 100_000.0 - 0.5).abs() < 4.5e-3);
    }

    #[test]
    fn normal_samples_have_unit_variance() {
        let mut r = SplitMix64::new(1);
        let n = 200_000;
        let xs: Vec<f64> = (0..n).map(|_| f64::from(r.normal_f32())).collect();
        let mean = xs.iter().sum::<f64>() / n as f64;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64;
        assert!(mean.abs() < 0.01, "mean {mean}");
        assert!((var - 1.0).abs() < 0.02, "var {var}");
    }
}
