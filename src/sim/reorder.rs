//! Particle reordering by grid block, for memory locality.
//!
//! Weather is emitted uniformly over its region, so consecutive particle indices are
//! scattered over the grid: P2G, which visits the particles block by block, reads their
//! records in random order, and G2P, which visits them in index order, reads the grid at
//! random. [`MpmSolver::sort_by_block`] permutes every particle array into block order (a
//! stable counting sort on the block key, Hoetzlein 2014 "Fast fixed-radius nearest neighbors";
//! the same order slosh and Taichi's particle sorting use), so both passes walk memory
//! forward.
//!
//! **Exactness.** The sort is stable, so right after it each block holds its particles in
//! the same sequence as before; once particles cross into other blocks, a block's P2G adds the
//! same terms in another order, so a sorted run agrees with an unsorted one to rounding (the
//! test below: 1e-4 box units after four frames), not bit for bit. Ids travel with their
//! particles; the order is deterministic.
//!
//! **Measured** (`cargo bench --no-default-features --bench mpm_throughput`, 125,000 snow
//! particles, this 2-core machine): 0.95–1.04× the throughput of emission order with the
//! old per-block P2G buffers; 1.04–1.11× (64³–256³) since P2G adds straight into the grid.
//! The weather simulation does not sort: the effect layer's per-particle state is indexed
//! by particle, and the gain does not yet pay for renumbering it (BENCHMARKS.md).

use super::MpmSolver;
use super::blocks::KEY_LEFT;

impl MpmSolver {
    /// Permutes the particles into grid-block order (see the module notes); particles that
    /// left the grid or are inactive go last, in their current order. Indices change, ids
    /// and every particle's state do not.
    pub fn sort_by_block(&mut self) {
        let keys = &self.particles.key;
        let n = keys.len();
        if n < 2 {
            return;
        }
        // Stable counting sort: blocks first in key order, then everything at or past KEY_LEFT.
        let blocks = keys.iter().filter(|&&k| k < KEY_LEFT).map(|&k| k as usize + 1).max().unwrap_or(0);
        let mut start = vec![0usize; blocks + 1];
        for &k in keys {
            if k < KEY_LEFT {
                start[k as usize + 1] += 1;
            }
        }
        for b in 1..=blocks {
            start[b] += start[b - 1];
        }
        let mut rest = start[blocks];
        let mut order = vec![0u32; n];
        for (i, &k) in keys.iter().enumerate() {
            let slot = if k < KEY_LEFT {
                let s = &mut start[k as usize];
                *s += 1;
                *s - 1
            } else {
                rest += 1;
                rest - 1
            };
            order[slot] = i as u32;
        }
        if order.iter().enumerate().all(|(slot, &i)| slot == i as usize) {
            return; // already in block order
        }
        let p = &mut self.particles;
        fn permute<T: Copy>(v: &mut Vec<T>, order: &[u32]) {
            *v = order.iter().map(|&i| v[i as usize]).collect();
        }
        permute(&mut p.x, &order);
        permute(&mut p.v, &order);
        permute(&mut p.c, &order);
        permute(&mut p.f, &order);
        permute(&mut p.jp, &order);
        permute(&mut p.tau, &order);
        permute(&mut p.svd_v, &order);
        permute(&mut p.material, &order);
        permute(&mut p.active, &order);
        permute(&mut p.id, &order);
        permute(&mut p.key, &order);
        self.records_dt = None;
    }
}

#[cfg(test)]
mod tests {
    use glam::Vec3;

    use crate::rng::SplitMix64;
    use crate::sim::{MaterialParams, MpmSolver, SolverConfig};

    fn falling_snow() -> MpmSolver {
        let mut s = MpmSolver::new(SolverConfig { resolution: 32, ..SolverConfig::default() }).expect("solver");
        let snow = s.add_material(MaterialParams::paper_snow()).expect("snow");
        let mut rng = SplitMix64::new(3);
        let x: Vec<Vec3> = (0..3000)
            .map(|_| Vec3::new(rng.range_f32(0.1, 0.9), rng.range_f32(0.1, 0.6), rng.range_f32(0.1, 0.9)))
            .collect();
        let v = vec![Vec3::new(0.0, -1.0, 0.0); x.len()];
        s.add_particles(&x, &v, snow).expect("add");
        s.step_frame(4e-3).expect("a frame gives every particle its key");
        s
    }

    /// Every particle's state by id.
    fn by_id(s: &MpmSolver) -> Vec<(u64, [f32; 6], [f32; 9])> {
        let st = s.state();
        let mut out: Vec<_> = (0..st.len())
            .map(|i| {
                let (x, v) = (st.x[i], st.v[i]);
                (st.id[i], [x.x, x.y, x.z, v.x, v.y, v.z], st.f[i].to_cols_array())
            })
            .collect();
        out.sort_by_key(|e| e.0);
        out
    }

    #[test]
    fn sorted_particles_walk_the_blocks_in_order_and_evolve_alike() {
        let (mut plain, mut sorted) = (falling_snow(), falling_snow());
        sorted.sort_by_block();
        let keys = &sorted.particles.key;
        assert!(keys.windows(2).all(|w| w[0] <= w[1]), "keys are in block order");
        assert_ne!(sorted.ids(), plain.ids(), "the order changed");
        assert_eq!(by_id(&sorted), by_id(&plain), "the same particles");
        for _ in 0..4 {
            plain.step_frame(4e-3).expect("plain");
            sorted.step_frame(4e-3).expect("sorted");
            sorted.sort_by_block();
        }
        let (a, b) = (by_id(&plain), by_id(&sorted));
        let worst = a.iter().zip(&b).map(|(p, q)| (0..3).map(|k| (p.1[k] - q.1[k]).abs()).fold(0.0f32, f32::max));
        let worst = worst.fold(0.0f32, f32::max);
        assert!(worst < 1e-4, "positions agree to rounding: worst {worst}");
        assert_eq!(a.iter().map(|e| e.0).collect::<Vec<_>>(), b.iter().map(|e| e.0).collect::<Vec<_>>());
        let moved = by_id(&plain).iter().zip(by_id(&falling_snow())).filter(|(a, b)| a.1 != b.1).count();
        assert!(moved > 2900, "the particles moved ({moved})");
    }
}
