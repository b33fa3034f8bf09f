//! Quadratic B-spline interpolation weights of MLS-MPM.
//!
//! A particle at `x` touches the 3 × 3 × 3 grid nodes `base + o`, `o ∈ {0,1,2}³`, with
//! `base = floor(x/dx − 0.5)` and the fractional offset `fx = x/dx − base ∈ [0.5, 1.5)`.
//! Per axis the quadratic B-spline weights are (Stomakhin et al. 2013, eq. 4; Hu et al. 2018):
//!
//! ```text
//! w0 = ½ (1.5 − fx)²,   w1 = ¾ − (fx − 1)²,   w2 = ½ (fx − 0.5)²
//! ```
//!
//! and the node weight is the product over the three axes. They form a partition of unity
//! (`Σ w = 1`), reproduce linear functions (`Σ w (x_i − x_p) = 0`), and their second moment is
//! `D_p = Σ w (x_i − x_p)(x_i − x_p)ᵀ = dx²/4 · I`, which is where the factor `4/dx²` of the APIC
//! transfer comes from (Jiang et al. 2016, APIC course notes §10.2).

use glam::Vec3;

/// Nodes of the quadratic stencil along each axis.
pub const STENCIL: usize = 3;

/// The 27-node interpolation stencil of one particle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Stencil {
    /// Lowest node index along each axis, `floor(x/dx − 0.5)`.
    pub base: [i32; 3],
    /// Fractional position `x/dx − base`, in units of cells, each component in `[0.5, 1.5)`.
    pub fx: Vec3,
    /// `w[o][axis]`: the 1-D weight of node `base + o` along `axis`.
    pub w: [[f32; 3]; STENCIL],
}

impl Stencil {
    /// The stencil of a particle at `x` on a grid of spacing `1/inv_dx`.
    #[inline]
    pub fn new(x: Vec3, inv_dx: f32) -> Self {
        let xg = x * inv_dx;
        let base_f = floor3(xg - Vec3::splat(0.5));
        let fx = xg - base_f;
        let w0 = 0.5 * (Vec3::splat(1.5) - fx) * (Vec3::splat(1.5) - fx);
        let w1 = Vec3::splat(0.75) - (fx - Vec3::ONE) * (fx - Vec3::ONE);
        let w2 = 0.5 * (fx - Vec3::splat(0.5)) * (fx - Vec3::splat(0.5));
        Self {
            base: [base_f.x as i32, base_f.y as i32, base_f.z as i32],
            fx,
            w: [w0.to_array(), w1.to_array(), w2.to_array()],
        }
    }

    /// The weight of node `base + o`.
    #[inline]
    pub fn weight(&self, o: [usize; 3]) -> f32 {
        self.w[o[0]][0] * self.w[o[1]][1] * self.w[o[2]][2]
    }
}

/// `floor(x/dx − 0.5)`: the stencil base of a particle at `x` (what [`Stencil::new`] computes,
/// without the weights).
#[inline]
pub fn stencil_base(x: Vec3, inv_dx: f32) -> [i32; 3] {
    let b = floor3(x * inv_dx - Vec3::splat(0.5));
    [b.x as i32, b.y as i32, b.z as i32]
}

/// Component-wise `floor`, bit-identical to `f32::floor` for every input, without the libm
/// call that baseline x86-64 (no SSE4.1 `roundps`) makes for it: below 2²³ in magnitude
/// truncate through `i32` and step down where truncation rounded up; from 2²³ on (and for
/// ±∞, NaN) the value is already integral.
#[inline(always)]
fn floor3(v: Vec3) -> Vec3 {
    #[inline(always)]
    fn floor1(x: f32) -> f32 {
        if x.abs() < 8_388_608.0 {
            // `copysign` keeps floor(−0.0) = −0.0.
            let t = (x as i32 as f32).copysign(x);
            if t > x { t - 1.0 } else { t }
        } else {
            x
        }
    }
    Vec3::new(floor1(v.x), floor1(v.y), floor1(v.z))
}

/// `round(x/dx)` per axis (half away from zero): the grid node nearest to `x`, computed
/// branch-free from the stencil base as `floor(x/dx − 0.5) + 1`.
///
/// The two agree wherever `−0.5 < x/dx < 2²²`: with `g = x/dx`, `g − 0.5` is exact for
/// `g ≥ 0.25` (Sterbenz; below, both sides give 0), and `floor(g − 0.5) + 1` is `k` for
/// `g ∈ (k − 0.5, k + 0.5)` and `k + 1` at `g = k + 0.5 ≥ 0.5`, which is `round`. Outside that
/// range `round` lies off any grid ([`super::solver`] accepts at most 1024³). (`f32::round` is a libm
/// call on baseline x86-64 and a hand-written one branches on the fraction, which a flake's
/// position makes unpredictable.)
#[inline]
pub fn nearest_node(x: Vec3, inv_dx: f32) -> Vec3 {
    floor3(x * inv_dx - Vec3::splat(0.5)) + Vec3::ONE
}

/// Whether the whole stencil of a particle at `x` lies on an `n`³ grid of spacing `1/inv_dx`:
/// `0 ≤ floor(x/dx − 0.5)` and `floor(x/dx − 0.5) + 2 ≤ n − 1` on every axis. NaN is outside.
#[inline]
pub fn stencil_inside(x: Vec3, inv_dx: f32, n: usize) -> bool {
    let g = x * inv_dx - Vec3::splat(0.5);
    let hi = (n as f32) - 2.0;
    g.x >= 0.0 && g.y >= 0.0 && g.z >= 0.0 && g.x < hi && g.y < hi && g.z < hi
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::SplitMix64;

    #[test]
    fn weights_are_a_partition_of_unity_with_zero_first_moment_and_dx2_over_4_second_moment() {
        let mut rng = SplitMix64::new(3);
        let inv_dx = 32.0;
        let dx = 1.0 / inv_dx;
        for _ in 0..1000 {
            let x = Vec3::new(rng.range_f32(0.1, 0.9), rng.range_f32(0.1, 0.9), rng.range_f32(0.1, 0.9));
            let s = Stencil::new(x, inv_dx);
            for axis in 0..3 {
                assert!((0.5..1.5).contains(&s.fx[axis]), "fx = {}", s.fx[axis]);
                let (mut sum, mut first, mut second) = (0.0f64, 0.0f64, 0.0f64);
                for o in 0..STENCIL {
                    let w = f64::from(s.w[o][axis]);
                    let d = (f64::from(s.base[axis]) + o as f64) * f64::from(dx) - f64::from(x[axis]);
                    sum += w;
                    first += w * d;
                    second += w * d * d;
                }
                assert!((sum - 1.0).abs() < 1e-6, "Σw = {sum}");
                assert!(first.abs() < 1e-6 * f64::from(dx), "Σw(x_i − x_p) = {first}");
                let d_p = f64::from(dx * dx) / 4.0;
                assert!((second - d_p).abs() < 1e-5 * d_p, "D_p = {second}, expected {d_p}");
            }
            let total: f32 = (0..27).map(|k| s.weight([k / 9, (k / 3) % 3, k % 3])).sum();
            assert!((total - 1.0).abs() < 1e-6);
        }
    }

    #[test]
    fn fast_floor_is_bit_identical_to_f32_floor_and_nearest_node_to_round() {
        let mut rng = SplitMix64::new(17);
        let special = [0.0, -0.0, 0.5, -0.5, 1.0, -1.0, 8_388_607.5, -8_388_607.5, 8_388_608.0, 1e30, -1e30];
        let specials = special.into_iter().chain([f32::INFINITY, f32::NEG_INFINITY, f32::MIN_POSITIVE, -f32::EPSILON]);
        let randoms = (0..20_000).map(|k| rng.range_f32(-100.0, 100.0) * if k % 2 == 0 { 1.0 } else { 1e-3 });
        for x in specials.chain(randoms) {
            assert_eq!(floor3(Vec3::splat(x)).x.to_bits(), x.floor().to_bits(), "floor({x})");
        }
        assert!(floor3(Vec3::splat(f32::NAN)).x.is_nan());
        // The nearest node equals `round` at random points, at half-integers and at their
        // neighbours one ulp either side.
        let mut rng = SplitMix64::new(18);
        let halves = (0..2048).map(|k| k as f32 * 0.5 - 1.0);
        let ulps =
            halves.flat_map(|g| [g, f32::from_bits(g.to_bits() + 1), f32::from_bits(g.to_bits().wrapping_sub(1))]);
        let randoms = (0..20_000).map(|k| rng.range_f32(-2.0, 1030.0) * if k % 2 == 0 { 1.0 } else { 1e-3 });
        for g in ulps.filter(|g| g.is_finite()).chain(randoms).chain([0.0, -0.0, 0.49999997, 4_194_303.5]) {
            let got = nearest_node(Vec3::splat(g), 1.0).x;
            if g <= -0.5 {
                assert!(g.round() < 0.0, "round({g}) is off the grid");
                continue;
            }
            assert!(got == g.round() || (got == 0.0 && g.round() == 0.0), "nearest({g}) = {got}, round {}", g.round());
        }
        for x in [Vec3::new(0.3, 0.71, 0.999), Vec3::splat(0.02), Vec3::new(-0.1, 2.0, 0.5)] {
            assert_eq!(stencil_base(x, 64.0), Stencil::new(x, 64.0).base);
        }
    }

    #[test]
    fn stencil_inside_rejects_the_outer_half_cell_and_nan() {
        let n = 32;
        let inv_dx = n as f32;
        assert!(stencil_inside(Vec3::splat(0.5), inv_dx, n));
        assert!(stencil_inside(Vec3::splat(0.5 / inv_dx), inv_dx, n));
        assert!(!stencil_inside(Vec3::new(0.49 / inv_dx, 0.5, 0.5), inv_dx, n));
        assert!(!stencil_inside(Vec3::new(0.5, (n as f32 - 1.5) / inv_dx, 0.5), inv_dx, n));
        assert!(stencil_inside(Vec3::new(0.5, (n as f32 - 1.51) / inv_dx, 0.5), inv_dx, n));
        assert!(!stencil_inside(Vec3::new(f32::NAN, 0.5, 0.5), inv_dx, n));
        assert!(!stencil_inside(Vec3::new(0.5, f32::INFINITY, 0.5), inv_dx, n));
    }
}
