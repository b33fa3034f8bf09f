//! Race-free, deterministic parallel P2G by particle binning into 4³-cell blocks.
//!
//! A particle whose stencil base is `base` belongs to block `base / 4`. All 27 nodes it touches
//! lie in the block's `(4 + 2)³`-node *footprint* (nodes `4b … 4b + 5` per axis). The blocks
//! with the same `x` index form a *block row*, whose footprint is the 6 grid planes
//! `4 bx … 4 bx + 5`; the footprints of two even rows (or two odd rows) never overlap, as they
//! lie 8 planes apart. So:
//!
//! 1. **bin**: a stable counting sort groups the particles by block (particle-index order
//!    within a block) and lists the occupied blocks in increasing order;
//! 2. **scatter, even rows**: the grid is cut into slabs of 8 planes, one per even row; each
//!    slab, in parallel, zeroes its live regions and adds the particles of its row straight
//!    into the grid, block after block and particle after particle (safe disjoint `&mut`
//!    slabs: no atomics, no `unsafe`, no private buffers to zero and sum);
//! 3. **scatter, odd rows, and the per-node map**: the same with slabs shifted by 4 planes;
//!    each slab then holds its final sums and applies the grid update to its live regions.
//!
//! Only *live* regions are touched: the 4³-node regions that some occupied block's footprint
//! overlaps (the block's own and its 7 upper neighbours'), which hold every node of every
//! binned particle's stencil (at 10–50k particles most of a 64³ grid is empty). Every node's
//! sum has a fixed order (even row, then odd row; blocks in index order; particles in index
//! order) that does not depend on how rayon splits the work: results are bit-identical for
//! any thread count. This is the CPU analogue of the colour-scheduled scatter of Gao et al.
//! 2018 (GPU MPM), with 2 colours because the slabs only need to be disjoint along `x`. An
//! earlier version scattered into private per-block `6³` buffers and summed them per node
//! (the gather of `slosh`); on the paper's snowfall (~50k flakes over ~80 % of the 4,096
//! blocks) zeroing and summing those buffers took a third of each substep.

use glam::Vec4;
use rayon::prelude::*;

/// Cells per block edge.
pub const BLOCK: usize = 4;
/// Particle key: not simulated (collided, or not yet placed).
pub const KEY_INACTIVE: u32 = u32::MAX;
/// Particle key: its stencil left the grid during the last substep; to be reported.
pub const KEY_LEFT: u32 = u32::MAX - 1;

/// Particles binned by block, and the live regions of the last grid pass (reused across substeps).
#[derive(Debug, Clone, Default)]
pub struct BlockBins {
    blocks_per_axis: usize,
    /// `offsets[b] .. offsets[b + 1]` is block `b`'s range in `sorted`.
    offsets: Vec<u32>,
    sorted: Vec<u32>,
    occupied: Vec<u32>,
    /// Region → whether the last step 3 wrote it (see
    /// [`scatter_and_update`](Self::scatter_and_update)).
    written: Vec<bool>,
    /// Scratch for the live regions of the next step 3.
    live: Vec<bool>,
}

impl BlockBins {
    /// Bins for an `n`³ grid.
    pub fn new(n: usize) -> Self {
        let blocks_per_axis = n.div_ceil(BLOCK);
        let blocks = blocks_per_axis.pow(3);
        Self { blocks_per_axis, offsets: vec![0; blocks + 1], written: vec![false; blocks], ..Self::default() }
    }

    /// The key of a particle whose stencil base is `base` (all components in `[0, n − 3]`).
    #[inline]
    pub fn key(&self, base: [i32; 3]) -> u32 {
        let nb = self.blocks_per_axis;
        let b = base.map(|c| c as usize / BLOCK);
        ((b[0] * nb + b[1]) * nb + b[2]) as u32
    }

    /// Counting sort of the particles by `keys` (entries ≥ [`KEY_LEFT`] are skipped).
    pub fn bin(&mut self, keys: &[u32]) {
        let blocks = self.written.len();
        self.offsets.fill(0);
        for &k in keys {
            if k < KEY_LEFT {
                self.offsets[k as usize + 1] += 1;
            }
        }
        self.occupied.clear();
        for b in 0..blocks {
            if self.offsets[b + 1] > 0 {
                self.occupied.push(b as u32);
            }
            self.offsets[b + 1] += self.offsets[b];
        }
        let total = self.offsets[blocks] as usize;
        self.sorted.resize(total, 0);
        // Fill using `offsets[b]` as a cursor, then shift back (stable: index order).
        for (p, &k) in keys.iter().enumerate() {
            if k < KEY_LEFT {
                let cursor = &mut self.offsets[k as usize];
                self.sorted[*cursor as usize] = p as u32;
                *cursor += 1;
            }
        }
        for b in (1..=blocks).rev() {
            self.offsets[b] = self.offsets[b - 1];
        }
        self.offsets[0] = 0;
    }

    /// Steps 2 and 3 (module notes): P2G straight into the grid, then `node_fn` on the nodes
    /// that G2P reads.
    ///
    /// `scatter(particles, ahead, slab, x0)` is called once per occupied block with the block's
    /// particle indices (ascending), the up to `lookahead` indices that follow them in the
    /// binned order (e.g. to prefetch), and a mutable slab of whole `x` planes starting at
    /// plane `x0` (node `(x, y, z)` is `slab[((x − x0) · n + y) · n + z]`) that holds the
    /// block's `6³`-node footprint. Afterwards every node of a *live* region (module notes;
    /// every region when `full`) becomes `node_fn(Σ, i, [x, y, z])`, regions live in the
    /// previous pass but not in this one are zeroed, and the rest of the grid is left as it is
    /// (zero), so a node outside the live regions is never a stale value.
    pub fn scatter_and_update<S, U>(
        &mut self,
        nodes: &mut [Vec4],
        n: usize,
        lookahead: usize,
        full: bool,
        scatter: S,
        node_fn: U,
    ) where
        S: Fn(&[u32], &[u32], &mut [Vec4], usize) + Sync,
        U: Fn(Vec4, usize, [usize; 3]) -> Vec4 + Sync,
    {
        let nb = self.blocks_per_axis;
        let regions = self.written.len();
        let mut live = std::mem::take(&mut self.live);
        live.clear();
        live.resize(regions, full);
        if !full {
            for &b in &self.occupied {
                let b = b as usize;
                let (bx, by, bz) = (b / (nb * nb), (b / nb) % nb, b % nb);
                for x in bx..(bx + 2).min(nb) {
                    for y in by..(by + 2).min(nb) {
                        for z in bz..(bz + 2).min(nb) {
                            live[(x * nb + y) * nb + z] = true;
                        }
                    }
                }
            }
        }
        // The occupied blocks of block row `bx` (all `y`, `z`) are `occupied[rows[bx]..rows[bx + 1]]`.
        let rows: Vec<usize> =
            (0..=nb).map(|bx| self.occupied.partition_point(|&b| (b as usize) < bx * nb * nb)).collect();
        let slab_len = BLOCK * n * n;
        let (offsets, sorted, occupied) = (&self.offsets, &self.sorted, &self.occupied);
        let scatter_row = |bx: usize, slab: &mut [Vec4], x0: usize| {
            for &b in &occupied[rows[bx]..rows[bx + 1]] {
                let (start, end) = (offsets[b as usize] as usize, offsets[b as usize + 1] as usize);
                let ahead = &sorted[end..(end + lookahead).min(sorted.len())];
                scatter(&sorted[start..end], ahead, slab, x0);
            }
        };
        let (written, live_ref) = (&self.written, &live);
        // Phase 1, the even block rows: slab k holds planes 8k … 8k + 7, which contain the
        // footprint of row 2k (planes 8k … 8k + 5) and no other even row's. Each slab first
        // zeroes its regions that are live or were written last time.
        nodes.par_chunks_mut(2 * slab_len).enumerate().for_each(|(k, slab)| {
            let x0 = 2 * k * BLOCK;
            for_region_rows(slab, x0, n, nb, |r| live_ref[r] || written[r], |row, _, _| row.fill(Vec4::ZERO));
            scatter_row(2 * k, slab, x0);
        });
        // Phase 2, the odd block rows: slab j holds planes 8j + 4 … 8j + 11 (the footprint of
        // row 2j + 1), after a first slab of planes 0 … 3. A slab's nodes receive nothing after
        // its own scatter, so it applies `node_fn` to its live regions at once.
        let (head, tail) = nodes.split_at_mut(slab_len.min(nodes.len()));
        let mut slabs = vec![(0, None, head)];
        slabs.extend(tail.chunks_mut(2 * slab_len).enumerate().map(|(j, s)| ((2 * j + 1) * BLOCK, Some(2 * j + 1), s)));
        slabs.into_par_iter().for_each(|(x0, row, slab)| {
            if let Some(bx) = row.filter(|&bx| bx < nb) {
                scatter_row(bx, slab, x0);
            }
            for_region_rows(
                slab,
                x0,
                n,
                nb,
                |r| live_ref[r],
                |row, start, [x, y, z0]| {
                    for (z, (node, i)) in row.iter_mut().zip(start..).enumerate() {
                        *node = node_fn(*node, i, [x, y, z0 + z]);
                    }
                },
            );
        });
        self.live = std::mem::replace(&mut self.written, live);
    }

    /// Whether the last step 3 wrote node `[x, y, z]` (its owner region was live).
    pub fn node_written(&self, ijk: [usize; 3]) -> bool {
        let nb = self.blocks_per_axis;
        let b = ijk.map(|c| c / BLOCK);
        self.written[(b[0] * nb + b[1]) * nb + b[2]]
    }

    /// Number of blocks holding at least one particle after the last [`bin`](Self::bin).
    pub fn occupied_blocks(&self) -> usize {
        self.occupied.len()
    }
}

/// Calls `row_fn(row, i, [x, y, z])` for every `z` row of the 4³-node regions in `slab` (whole
/// planes from plane `x0`, a multiple of [`BLOCK`]) for which `selected(region)`: `row` is the
/// region's part of the row, `i` the grid index of its first node and `[x, y, z]` that node.
fn for_region_rows(
    slab: &mut [Vec4],
    x0: usize,
    n: usize,
    nb: usize,
    selected: impl Fn(usize) -> bool,
    mut row_fn: impl FnMut(&mut [Vec4], usize, [usize; 3]),
) {
    let planes = slab.len() / (n * n);
    for lx0 in (0..planes).step_by(BLOCK) {
        let bx = (x0 + lx0) / BLOCK;
        for by in 0..nb {
            let (y0, ny) = (by * BLOCK, BLOCK.min(n - by * BLOCK));
            for bz in 0..nb {
                if !selected((bx * nb + by) * nb + bz) {
                    continue;
                }
                let (z0, nz) = (bz * BLOCK, BLOCK.min(n - bz * BLOCK));
                for lx in lx0..(lx0 + BLOCK).min(planes) {
                    for y in y0..y0 + ny {
                        let row = (lx * n + y) * n + z0;
                        row_fn(&mut slab[row..row + nz], x0 * n * n + row, [x0 + lx, y, z0]);
                    }
                }
            }
        }
    }
}
