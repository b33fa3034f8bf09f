//! Race-free, deterministic parallel P2G by particle binning into 4³-cell blocks.
//!
//! A particle whose stencil base is `base` belongs to block `base / 4`. All 27 nodes it touches
//! lie in the block's `(4 + 2)³`-node *local buffer* (nodes `4b … 4b + 5` per axis), so:
//!
//! 1. **bin**: a stable counting sort groups the particles by block (particle-index order
//!    within a block) and lists the occupied blocks in increasing order;
//! 2. **scatter**: each occupied block, in parallel, zeroes its private local buffer and adds
//!    its particles into it one after another (no shared writes, no atomics);
//! 3. **gather**: each grid node that some local buffer covers, in parallel, sums the up to 2³
//!    local buffers that cover it, always in the same (block-index) order. The grid is walked
//!    by 4³-node block regions and only the regions that an occupied block's buffer overlaps
//!    are computed (at 10–50k particles most of a 64³ grid is empty); the rest stays zero.
//!
//! Every sum therefore has a fixed order that does not depend on how rayon splits the work:
//! results are bit-identical for any thread count. This is the CPU analogue of the gather P2G
//! of `slosh`/Gao et al. 2018; the alternative, 8-colour block scheduling writing straight into
//! the grid, needs `unsafe` shared writes and 8 barriers per substep for no measurable gain at
//! our particle densities.

use glam::Vec4;
use rayon::prelude::*;

/// Cells per block edge.
pub const BLOCK: usize = 4;
/// Nodes per local-buffer edge: a block plus the two extra nodes of the quadratic stencil.
pub const LOCAL: usize = BLOCK + 2;
/// Nodes in one local buffer.
pub const LOCAL_NODES: usize = LOCAL * LOCAL * LOCAL;
/// Particle key: not simulated (collided, or not yet placed).
pub const KEY_INACTIVE: u32 = u32::MAX;
/// Particle key: its stencil left the grid during the last substep; to be reported.
pub const KEY_LEFT: u32 = u32::MAX - 1;

/// Particles binned by block, and the blocks' local P2G buffers (all reused across substeps).
#[derive(Debug, Clone, Default)]
pub struct BlockBins {
    blocks_per_axis: usize,
    /// `offsets[b] .. offsets[b + 1]` is block `b`'s range in `sorted`.
    offsets: Vec<u32>,
    sorted: Vec<u32>,
    occupied: Vec<u32>,
    /// Block → its index in `occupied`, or `u32::MAX`.
    slot: Vec<u32>,
    local: Vec<Vec4>,
    /// Region → whether the last step 3 wrote it (see
    /// [`gather_occupied_with`](Self::gather_occupied_with)).
    written: Vec<bool>,
    /// Scratch for the live regions of the next step 3.
    live: Vec<bool>,
}

impl BlockBins {
    /// Bins for an `n`³ grid.
    pub fn new(n: usize) -> Self {
        let blocks_per_axis = n.div_ceil(BLOCK);
        let blocks = blocks_per_axis.pow(3);
        Self {
            blocks_per_axis,
            offsets: vec![0; blocks + 1],
            slot: vec![u32::MAX; blocks],
            written: vec![false; blocks],
            ..Self::default()
        }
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
        for &b in &self.occupied {
            self.slot[b as usize] = u32::MAX;
        }
        self.offsets.fill(0);
        for &k in keys {
            if k < KEY_LEFT {
                self.offsets[k as usize + 1] += 1;
            }
        }
        self.occupied.clear();
        for b in 0..self.slot.len() {
            if self.offsets[b + 1] > 0 {
                self.slot[b] = self.occupied.len() as u32;
                self.occupied.push(b as u32);
            }
            self.offsets[b + 1] += self.offsets[b];
        }
        let total = self.offsets[self.slot.len()] as usize;
        self.sorted.resize(total, 0);
        // Fill using `offsets[b]` as a cursor, then shift back (stable: index order).
        for (p, &k) in keys.iter().enumerate() {
            if k < KEY_LEFT {
                let cursor = &mut self.offsets[k as usize];
                self.sorted[*cursor as usize] = p as u32;
                *cursor += 1;
            }
        }
        for b in (1..=self.slot.len()).rev() {
            self.offsets[b] = self.offsets[b - 1];
        }
        self.offsets[0] = 0;
        self.local.resize(self.occupied.len() * LOCAL_NODES, Vec4::ZERO);
    }

    /// Step 2: for every occupied block in parallel, zero its buffer and call
    /// `block(particles, ahead, local, origin)` once with the block's particle indices
    /// (ascending) and the up to `lookahead` indices that follow them in the binned order (the
    /// next blocks' first particles, e.g. to prefetch). `origin` is the block's first node, and
    /// `local[(x · 6 + y) · 6 + z]` is node `origin + (x, y, z)`.
    pub fn scatter_blocks<F>(&mut self, lookahead: usize, block: F)
    where
        F: Fn(&[u32], &[u32], &mut [Vec4], [i32; 3]) + Sync,
    {
        let nb = self.blocks_per_axis;
        let (offsets, sorted) = (&self.offsets, &self.sorted);
        self.local.par_chunks_mut(LOCAL_NODES).zip(self.occupied.par_iter()).for_each(|(local, &b)| {
            local.fill(Vec4::ZERO);
            let b = b as usize;
            let origin = [(b / (nb * nb)) * BLOCK, ((b / nb) % nb) * BLOCK, (b % nb) * BLOCK].map(|c| c as i32);
            let (start, end) = (offsets[b] as usize, offsets[b + 1] as usize);
            let ahead = &sorted[end..(end + lookahead).min(sorted.len())];
            block(&sorted[start..end], ahead, local, origin);
        });
    }

    /// Step 3 over the whole grid (the slow reference of
    /// [`gather_occupied_with`](Self::gather_occupied_with)): `nodes[i] = Σ` of the local
    /// buffers covering node `i`, in block order.
    pub fn gather(&mut self, nodes: &mut [Vec4], n: usize) {
        self.gather_with(nodes, n, |sum, _, _| sum);
    }

    /// Step 3 fused with a per-node map over the whole grid (the slow reference of
    /// [`gather_occupied_with`](Self::gather_occupied_with)): every node, covered or not, gets
    /// `node_fn(Σ, i, [x, y, z])`, nodes no block covers `node_fn(0, …)`.
    pub fn gather_with<F>(&mut self, nodes: &mut [Vec4], n: usize, node_fn: F)
    where
        F: Fn(Vec4, usize, [usize; 3]) -> Vec4 + Sync,
    {
        let all = vec![true; self.slot.len()];
        self.gather_regions(nodes, n, &all, &all, node_fn);
        self.written = all;
    }

    /// Step 3 fused with a per-node map, on the nodes that G2P reads: `nodes[i] = node_fn(Σ, i,
    /// [x, y, z])` with `Σ` the sum of the local buffers covering node `i = (x · n + y) · n + z`,
    /// added lower block first (the block index order, so the sum never depends on the thread
    /// count).
    ///
    /// Every node lies in exactly one *owner* 4³-node block region, and the buffers covering
    /// it belong to the owner block and its up to 7 lower neighbours (−1 along any combination
    /// of axes), whose 2-node halo overlaps the region. Only the regions with an occupied owner
    /// or lower neighbour are *live*: their union is the union of the occupied blocks' 6³
    /// buffers, which holds every node of every binned particle's stencil. Live regions are
    /// written in full; regions live in the previous pass but not in this one are zeroed; the
    /// rest of the grid is left as it is (zero). A node outside the live regions is therefore
    /// zero, never a stale value; its `node_fn(0, …)` (e.g. the stationary mass alone) is not
    /// formed, as no particle reads it.
    pub fn gather_occupied_with<F>(&mut self, nodes: &mut [Vec4], n: usize, node_fn: F)
    where
        F: Fn(Vec4, usize, [usize; 3]) -> Vec4 + Sync,
    {
        let nb = self.blocks_per_axis;
        self.written.resize(self.slot.len(), false);
        let mut live = std::mem::take(&mut self.live);
        live.clear();
        live.resize(self.slot.len(), false);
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
        self.gather_regions(nodes, n, &live, &self.written, node_fn);
        self.live = std::mem::replace(&mut self.written, live);
    }

    /// The region walk of step 3: region `r` (a 4³-node block region) gets `node_fn` of its
    /// sums where `process[r]`, zeros where `!process[r] && clear[r]`, and is skipped otherwise.
    ///
    /// The grid is walked one region at a time: the up to 2³ buffers covering a region (the
    /// block itself and its lower neighbours, whose 2-node halo overlaps it) are looked up once
    /// per region, not per node.
    fn gather_regions<F>(&self, nodes: &mut [Vec4], n: usize, process: &[bool], clear: &[bool], node_fn: F)
    where
        F: Fn(Vec4, usize, [usize; 3]) -> Vec4 + Sync,
    {
        const HALO: usize = LOCAL - BLOCK;
        let nb = self.blocks_per_axis;
        nodes.par_chunks_mut(BLOCK * n * n).enumerate().for_each(|(bx, slab)| {
            let x0 = bx * BLOCK;
            let nx = slab.len() / (n * n);
            for by in 0..nb {
                let (y0, ny) = (by * BLOCK, BLOCK.min(n - by * BLOCK));
                for bz in 0..nb {
                    let (z0, nz) = (bz * BLOCK, BLOCK.min(n - bz * BLOCK));
                    let region = (bx * nb + by) * nb + bz;
                    if !process[region] {
                        if clear[region] {
                            for lx in 0..nx {
                                for ly in 0..ny {
                                    let row = (lx * n + y0 + ly) * n + z0;
                                    slab[row..row + nz].fill(Vec4::ZERO);
                                }
                            }
                        }
                        continue;
                    }
                    // src[d], d = (δx, δy, δz) as bits 2..0: the buffer of block b − δ.
                    let mut src = [usize::MAX; 8];
                    let mut any = false;
                    for (d, entry) in src.iter_mut().enumerate() {
                        let (ddx, ddy, ddz) = (d >> 2, (d >> 1) & 1, d & 1);
                        if bx >= ddx && by >= ddy && bz >= ddz {
                            let slot = self.slot[((bx - ddx) * nb + by - ddy) * nb + bz - ddz];
                            if slot != u32::MAX {
                                *entry = slot as usize * LOCAL_NODES;
                                any = true;
                            }
                        }
                    }
                    // Sum the covering buffers block by block, lower block first (δ = 7, 6, …, 0
                    // is (δx, δy, δz) lexicographic with 1 before 0): every node receives its
                    // terms in block-index order. Block b − δ covers the region's first
                    // `LOCAL − BLOCK` nodes along each axis where δ = 1, all of them where δ = 0.
                    let mut acc = [Vec4::ZERO; BLOCK * BLOCK * BLOCK];
                    if any {
                        for d in (0..8).rev() {
                            let base = src[d];
                            if base == usize::MAX {
                                continue;
                            }
                            let delta = [d >> 2, (d >> 1) & 1, d & 1];
                            let [ex, ey, ez] = [(0, nx), (1, ny), (2, nz)]
                                .map(|(axis, len)| if delta[axis] == 1 { len.min(HALO) } else { len });
                            for lx in 0..ex {
                                for ly in 0..ey {
                                    let from = base
                                        + ((lx + BLOCK * delta[0]) * LOCAL + ly + BLOCK * delta[1]) * LOCAL
                                        + BLOCK * delta[2];
                                    let to = (lx * BLOCK + ly) * BLOCK;
                                    for (a, l) in acc[to..to + ez].iter_mut().zip(&self.local[from..from + ez]) {
                                        *a += *l;
                                    }
                                }
                            }
                        }
                    }
                    for lx in 0..nx {
                        for ly in 0..ny {
                            let row = (lx * n + y0 + ly) * n + z0;
                            let sums = &acc[(lx * BLOCK + ly) * BLOCK..][..nz];
                            for (lz, (node, &sum)) in slab[row..row + nz].iter_mut().zip(sums).enumerate() {
                                let (x, y, z) = (x0 + lx, y0 + ly, z0 + lz);
                                *node = node_fn(sum, (x * n + y) * n + z, [x, y, z]);
                            }
                        }
                    }
                }
            }
        });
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
