//! Sparse truncated signed distance field: a hash map of 8³-voxel blocks, allocated only
//! near observed surface points (Nießner et al. 2013, "Real-time 3D Reconstruction at Scale
//! using Voxel Hashing"; Open3D's `ScalableTSDFVolume` / `VoxelBlockGrid`).
//!
//! **Lattice.** Voxel `(i, j, k)` samples the world point `(i, j, k)·voxel`; block `b` holds
//! voxels `8b … 8b + 7` on each axis. Memory is [`BLOCK_BYTES`] per block, so it grows with
//! the observed surface area (× the 2·trunc band), not with the bounding volume.
//!
//! **Allocation.** For each valid pixel with depth `d` the ray `x(z) = C⁻¹(z·K⁻¹(u + ½, v + ½, 1))`
//! is walked from `z = d − trunc − voxel` to `d + trunc + voxel` in steps of at most half a
//! block, and every block it passes through is allocated: the band of voxels within `trunc` of
//! the surface along the viewing rays (as Open3D's `DepthTouch`), plus one voxel for the far
//! corners of the marching-cubes cells. Neighbouring pixels' rays fill the band laterally.
//!
//! **Integration** (Curless & Levoy 1996, "A Volumetric Method for Building Complex Models
//! from Range Images"; Newcombe et al. 2011, KinectFusion). For every block in the view's
//! [`IntegrationScope`] and each of its voxels `p` with camera-space `(x, y, z)`:
//!
//! ```text
//! pixel (⌊fx·x/z + cx⌋, ⌊fy·y/z + cy⌋);  d = its depth, skipped if invalid
//! sdf = d − z                               (projective distance along the optical axis, as Open3D)
//! skip if sdf < −trunc                      (occluded: behind the surface by more than trunc)
//! t = min(1, sdf / trunc)
//! F ← (W·F + t) / (W + 1);  W ← W + 1       (weight 1 per observation)
//! ```
//!
//! A pixel is invalid when its depth is ≤ 0, not finite or beyond `depth_trunc`; the depth
//! maps encode masked (low-alpha) pixels as 0. Blocks are independent, so integration runs
//! in parallel over blocks (rayon).

use std::collections::HashMap;
use std::hash::{BuildHasherDefault, Hasher};

use glam::{IVec3, Vec3};
use rayon::prelude::*;

use super::depth::DepthMap;
use crate::scene::Camera;
use crate::splat::Aabb;

/// Voxels along a block edge (Open3D's `block_resolution` default, 8; ScalableTSDF's 16 volume
/// units are coarser). 8³ = 512 voxels keeps a block's 4 KiB within a page.
pub const BLOCK_EDGE: i32 = 8;
/// Voxels per block.
pub const BLOCK_VOXELS: usize = (BLOCK_EDGE * BLOCK_EDGE * BLOCK_EDGE) as usize;
/// Bytes of voxel data per block: an f32 distance and an f32 weight per voxel.
pub const BLOCK_BYTES: usize = BLOCK_VOXELS * 2 * size_of::<f32>();

/// FxHash (the rustc compiler's hasher): one multiply-rotate per word. The keys are block
/// and edge coordinates that no one outside chooses, so a fast non-cryptographic hash is
/// safe, and it is several times faster than SipHash on these small keys.
#[derive(Default, Clone, Copy)]
pub struct FxHasher(u64);

/// The Fx multiplier (rustc-hash).
const FX_SEED: u64 = 0x51_7c_c1_b7_27_22_0a_95;

impl Hasher for FxHasher {
    fn write(&mut self, bytes: &[u8]) {
        for chunk in bytes.chunks(8) {
            let mut word = [0u8; 8];
            word[..chunk.len()].copy_from_slice(chunk);
            self.write_u64(u64::from_le_bytes(word));
        }
    }
    fn write_u64(&mut self, v: u64) {
        self.0 = (self.0.rotate_left(5) ^ v).wrapping_mul(FX_SEED);
    }
    fn write_u32(&mut self, v: u32) {
        self.write_u64(u64::from(v));
    }
    fn write_i32(&mut self, v: i32) {
        self.write_u64(u64::from(v as u32));
    }
    fn finish(&self) -> u64 {
        self.0
    }
}

/// A hash map with [`FxHasher`].
pub type FastMap<K, V> = HashMap<K, V, BuildHasherDefault<FxHasher>>;

/// One 8³ block: normalised truncated distances in [−1, 1] (× trunc = scene units) and
/// weights, voxel `(x, y, z)` at `x + 8(y + 8z)`.
#[derive(Debug, Clone)]
pub struct Block {
    /// F, the weighted mean of `min(1, sdf / trunc)`; 1 where never observed.
    pub tsdf: [f32; BLOCK_VOXELS],
    /// W, the number of observations.
    pub weight: [f32; BLOCK_VOXELS],
}

impl Block {
    fn empty() -> Self {
        Self { tsdf: [1.0; BLOCK_VOXELS], weight: [0.0; BLOCK_VOXELS] }
    }
}

/// Index of local voxel `(x, y, z)` (each in 0..8) in a block.
#[inline]
pub fn voxel_index(x: i32, y: i32, z: i32) -> usize {
    (x + BLOCK_EDGE * (y + BLOCK_EDGE * z)) as usize
}

/// Errors of integration.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TsdfError {
    /// A depth map's size differs from its camera's.
    #[error("view {view}: depth map is {map_w}×{map_h} but the camera is {cam_w}×{cam_h}")]
    SizeMismatch {
        /// Index of the view.
        view: usize,
        /// Depth map width.
        map_w: u32,
        /// Depth map height.
        map_h: u32,
        /// Camera width.
        cam_w: u32,
        /// Camera height.
        cam_h: u32,
    },
    /// The grid would need more blocks than its memory limit allows.
    #[error(
        "the sparse grid needs more than {limit} blocks ({} MiB) after view {view}; use a larger voxel or a smaller depth_trunc",
        limit * BLOCK_BYTES / (1 << 20)
    )]
    TooManyBlocks {
        /// Index of the view being integrated.
        view: usize,
        /// The block limit.
        limit: usize,
    },
    /// Voxel coordinates would overflow (a voxel absurdly small for the scene).
    #[error("a surface point at {point} is {ratio:.3e} voxels from the origin, beyond the grid's ±2^30 range")]
    OutOfRange {
        /// The point.
        point: Vec3,
        /// Its distance in voxels.
        ratio: f32,
    },
}

/// Which allocated blocks a view updates.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum IntegrationScope {
    /// Every allocated block in the view's frustum (Nießner et al. 2013): voxels seen in
    /// free space are carved (pulled towards +1) by every view, which removes floaters and
    /// the fins of soft silhouettes. Costs O(blocks) per view.
    Frustum,
    /// Only the blocks the view's own depth points touch (Open3D's `VoxelBlockGrid`
    /// `compute_unique_block_coordinates` + `integrate`): O(touched blocks) per view.
    #[default]
    Touched,
}

/// What one view contributed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct IntegrateStats {
    /// Pixels with a valid depth.
    pub valid_pixels: usize,
    /// Blocks newly allocated for this view.
    pub new_blocks: usize,
    /// Blocks in the view's frustum that were integrated.
    pub integrated_blocks: usize,
}

/// The sparse TSDF volume.
#[derive(Debug, Clone)]
pub struct TsdfVolume {
    voxel: f32,
    trunc: f32,
    region: Option<Aabb>,
    max_blocks: usize,
    scope: IntegrationScope,
    index: FastMap<IVec3, u32>,
    keys: Vec<IVec3>,
    blocks: Vec<Block>,
}

/// Largest voxel coordinate magnitude accepted (edge keys and block sums stay in i32).
const MAX_VOXEL_COORD: f32 = (1u32 << 30) as f32;

impl TsdfVolume {
    /// An empty volume with voxel size `voxel` and truncation `trunc` (scene units, both
    /// positive and finite), fusing only surface points inside `region` when given, and
    /// refusing to grow past `max_blocks` blocks.
    ///
    /// # Panics
    /// When `voxel` or `trunc` is not positive and finite (the caller validates options).
    pub fn new(voxel: f32, trunc: f32, region: Option<Aabb>, max_blocks: usize) -> Self {
        assert!(voxel > 0.0 && voxel.is_finite() && trunc > 0.0 && trunc.is_finite(), "voxel {voxel}, trunc {trunc}");
        Self {
            voxel,
            trunc,
            region,
            max_blocks,
            scope: IntegrationScope::default(),
            index: FastMap::default(),
            keys: Vec::new(),
            blocks: Vec::new(),
        }
    }

    /// The volume with another [`IntegrationScope`].
    pub fn with_scope(self, scope: IntegrationScope) -> Self {
        Self { scope, ..self }
    }

    /// Voxel edge, scene units.
    pub fn voxel(&self) -> f32 {
        self.voxel
    }

    /// Truncation distance, scene units.
    pub fn trunc(&self) -> f32 {
        self.trunc
    }

    /// Number of allocated blocks.
    pub fn block_count(&self) -> usize {
        self.blocks.len()
    }

    /// Bytes held by the blocks and their index (an estimate of the hash map's overhead).
    pub fn memory_bytes(&self) -> usize {
        let per_entry = size_of::<(IVec3, u32)>() + 1;
        self.blocks.capacity() * size_of::<Block>()
            + self.keys.capacity() * size_of::<IVec3>()
            + self.index.capacity() * per_entry
    }

    /// Block coordinates, in allocation order.
    pub fn block_keys(&self) -> &[IVec3] {
        &self.keys
    }

    /// The blocks, in allocation order (parallel to [`Self::block_keys`]).
    pub fn blocks(&self) -> &[Block] {
        &self.blocks
    }

    /// The block at block coordinate `key`.
    pub fn block(&self, key: IVec3) -> Option<&Block> {
        self.index.get(&key).map(|&i| &self.blocks[i as usize])
    }

    /// Index of the block at `key` in [`Self::blocks`].
    pub fn block_index(&self, key: IVec3) -> Option<u32> {
        self.index.get(&key).copied()
    }

    /// Voxels observed at least once.
    pub fn observed_voxels(&self) -> usize {
        self.blocks.par_iter().map(|b| b.weight.iter().filter(|&&w| w > 0.0).count()).sum()
    }

    /// World position of voxel `v`.
    pub fn voxel_position(&self, v: IVec3) -> Vec3 {
        v.as_vec3() * self.voxel
    }

    /// Distance (scene units, truncated) and weight at global voxel `v`; `None` where no
    /// block is allocated.
    pub fn sample(&self, v: IVec3) -> Option<(f32, f32)> {
        let block = self.block(v.div_euclid(IVec3::splat(BLOCK_EDGE)))?;
        let l = v.rem_euclid(IVec3::splat(BLOCK_EDGE));
        let i = voxel_index(l.x, l.y, l.z);
        Some((block.tsdf[i] * self.trunc, block.weight[i]))
    }

    /// Sets global voxel `v` to distance `sdf` (scene units; stored as `sdf / trunc` clamped
    /// to [−1, 1]) and weight `weight`, allocating its block (beyond the block limit too):
    /// for building fields directly, e.g. from an analytic distance in tests.
    pub fn set(&mut self, v: IVec3, sdf: f32, weight: f32) {
        let key = v.div_euclid(IVec3::splat(BLOCK_EDGE));
        let b = match self.index.get(&key) {
            Some(&b) => b as usize,
            None => {
                self.index.insert(key, self.blocks.len() as u32);
                self.keys.push(key);
                self.blocks.push(Block::empty());
                self.blocks.len() - 1
            }
        };
        let l = v.rem_euclid(IVec3::splat(BLOCK_EDGE));
        let i = voxel_index(l.x, l.y, l.z);
        self.blocks[b].tsdf[i] = (sdf / self.trunc).clamp(-1.0, 1.0);
        self.blocks[b].weight[i] = weight;
    }

    /// The surface point of pixel `(x, y)` at depth `d`, in world space.
    fn unproject(camera: &Camera, c2w: &glam::Affine3A, x: u32, y: u32, d: f32) -> Vec3 {
        let p =
            Vec3::new((x as f32 + 0.5 - camera.cx) / camera.fx * d, (y as f32 + 0.5 - camera.cy) / camera.fy * d, d);
        c2w.transform_point3(p)
    }

    /// The blocks that the valid pixels of `depth` need (sorted, unique).
    fn blocks_touched(&self, camera: &Camera, depth: &DepthMap, depth_trunc: f32) -> Result<Vec<IVec3>, TsdfError> {
        let c2w = camera.camera_to_world();
        let (voxel, trunc) = (self.voxel, self.trunc);
        let block_len = voxel * BLOCK_EDGE as f32;
        let origin = camera.center();
        let region = self.region.map(|r| Aabb { min: r.min - Vec3::splat(trunc), max: r.max + Vec3::splat(trunc) });
        let rows: Result<Vec<Vec<IVec3>>, TsdfError> = (0..depth.height)
            .into_par_iter()
            .map(|y| {
                let mut keys = Vec::new();
                for x in 0..depth.width {
                    let d = depth.at(x, y);
                    if !is_valid_depth(d, depth_trunc) {
                        continue;
                    }
                    let p = Self::unproject(camera, &c2w, x, y, d);
                    if region.is_some_and(|r| (p.cmplt(r.min) | p.cmpgt(r.max)).any()) || !p.is_finite() {
                        continue;
                    }
                    let ratio = p.abs().max_element() / voxel;
                    if ratio > MAX_VOXEL_COORD {
                        return Err(TsdfError::OutOfRange { point: p, ratio });
                    }
                    // Along the ray, z from d − trunc − voxel to d + trunc + voxel, in steps of
                    // at most half a block (in world length), so no block it crosses is missed.
                    let ray = c2w.transform_vector3(Vec3::new(
                        (x as f32 + 0.5 - camera.cx) / camera.fx,
                        (y as f32 + 0.5 - camera.cy) / camera.fy,
                        1.0,
                    ));
                    let reach = trunc + voxel;
                    let steps = (2.0 * reach * ray.length() / (0.5 * block_len)).ceil().max(1.0) as u32;
                    for k in 0..=steps {
                        let z = d - reach + 2.0 * reach * k as f32 / steps as f32;
                        let q = origin + ray * z;
                        let key = (q / voxel).floor().as_ivec3().div_euclid(IVec3::splat(BLOCK_EDGE));
                        if keys.last() != Some(&key) {
                            keys.push(key);
                        }
                    }
                }
                keys.sort_unstable_by_key(|k| (k.z, k.y, k.x));
                keys.dedup();
                Ok(keys)
            })
            .collect();
        let mut keys: Vec<IVec3> = rows?.into_iter().flatten().collect();
        keys.par_sort_unstable_by_key(|k| (k.z, k.y, k.x));
        keys.dedup();
        Ok(keys)
    }

    /// Allocates the blocks that `depth` (seen through `camera`) needs, without integrating;
    /// returns how many were new. `view` names the view in errors.
    pub fn allocate(
        &mut self,
        view: usize,
        camera: &Camera,
        depth: &DepthMap,
        depth_trunc: f32,
    ) -> Result<usize, TsdfError> {
        Ok(self.allocate_touched(view, camera, depth, depth_trunc)?.0)
    }

    /// As [`Self::allocate`], also returning the indices of every block the view touches.
    fn allocate_touched(
        &mut self,
        view: usize,
        camera: &Camera,
        depth: &DepthMap,
        depth_trunc: f32,
    ) -> Result<(usize, Vec<u32>), TsdfError> {
        let keys = self.blocks_touched(camera, depth, depth_trunc)?;
        let mut new = 0;
        let mut touched = Vec::with_capacity(keys.len());
        for key in keys {
            if let Some(&i) = self.index.get(&key) {
                touched.push(i);
                continue;
            }
            if self.blocks.len() >= self.max_blocks {
                return Err(TsdfError::TooManyBlocks { view, limit: self.max_blocks });
            }
            touched.push(self.blocks.len() as u32);
            self.index.insert(key, self.blocks.len() as u32);
            self.keys.push(key);
            self.blocks.push(Block::empty());
            new += 1;
        }
        Ok((new, touched))
    }

    /// Fuses one depth map (see the module notes). `view` names the view in errors.
    pub fn integrate(
        &mut self,
        view: usize,
        camera: &Camera,
        depth: &DepthMap,
        depth_trunc: f32,
    ) -> Result<IntegrateStats, TsdfError> {
        if (camera.width, camera.height) != (depth.width, depth.height) {
            return Err(TsdfError::SizeMismatch {
                view,
                map_w: depth.width,
                map_h: depth.height,
                cam_w: camera.width,
                cam_h: camera.height,
            });
        }
        let valid_pixels = depth.depth.iter().filter(|&&d| is_valid_depth(d, depth_trunc)).count();
        if valid_pixels == 0 {
            return Ok(IntegrateStats::default());
        }
        let (new_blocks, touched) = self.allocate_touched(view, camera, depth, depth_trunc)?;
        let mut in_scope = vec![self.scope == IntegrationScope::Frustum; self.blocks.len()];
        touched.iter().for_each(|&i| in_scope[i as usize] = true);
        let (voxel, trunc) = (self.voxel, self.trunc);
        let w2c = camera.world_to_camera;
        let rot = glam::Mat3::from(w2c.matrix3);
        let block_len = voxel * BLOCK_EDGE as f32;
        let block_radius = 0.5 * 3f32.sqrt() * block_len;
        let (w, h) = (depth.width as f32, depth.height as f32);
        let integrated: usize = self
            .keys
            .par_iter()
            .zip(self.blocks.par_iter_mut())
            .zip(in_scope.par_iter())
            .map(|((&key, block), &in_scope)| {
                if !in_scope {
                    return 0;
                }
                let origin = key.as_vec3() * block_len;
                let centre = w2c.transform_point3(origin + Vec3::splat(0.5 * (block_len - voxel)));
                if centre.z + block_radius <= 0.0 || centre.z - block_radius > depth_trunc + trunc {
                    return 0;
                }
                if centre.z - block_radius > 0.0 {
                    // Conservative frustum test on the block's bounding sphere.
                    let z_near = centre.z - block_radius;
                    let (u, v) =
                        (camera.fx * centre.x / centre.z + camera.cx, camera.fy * centre.y / centre.z + camera.cy);
                    let (mx, my) = (camera.fx * block_radius / z_near, camera.fy * block_radius / z_near);
                    if u + mx < 0.0 || u - mx > w || v + my < 0.0 || v - my > h {
                        return 0;
                    }
                }
                let base = w2c.transform_point3(origin);
                let (dx, dy, dz) = (rot.x_axis * voxel, rot.y_axis * voxel, rot.z_axis * voxel);
                for z in 0..BLOCK_EDGE {
                    for y in 0..BLOCK_EDGE {
                        let row = base + dy * y as f32 + dz * z as f32;
                        for x in 0..BLOCK_EDGE {
                            let p = row + dx * x as f32;
                            if p.z <= 0.0 {
                                continue;
                            }
                            let inv_z = 1.0 / p.z;
                            let u = camera.fx * p.x * inv_z + camera.cx;
                            let v = camera.fy * p.y * inv_z + camera.cy;
                            if !(u >= 0.0 && v >= 0.0 && u < w && v < h) {
                                continue;
                            }
                            let d = depth.at(u as u32, v as u32);
                            if !is_valid_depth(d, depth_trunc) {
                                continue;
                            }
                            let sdf = d - p.z;
                            if sdf < -trunc {
                                continue;
                            }
                            let t = (sdf / trunc).min(1.0);
                            let i = voxel_index(x, y, z);
                            let wt = block.weight[i];
                            block.tsdf[i] = (block.tsdf[i] * wt + t) / (wt + 1.0);
                            block.weight[i] = wt + 1.0;
                        }
                    }
                }
                1
            })
            .sum();
        Ok(IntegrateStats { valid_pixels, new_blocks, integrated_blocks: integrated })
    }
}

/// A depth that takes part in fusion: positive, finite and at most `depth_trunc`.
#[inline]
pub fn is_valid_depth(d: f32, depth_trunc: f32) -> bool {
    d > 0.0 && d <= depth_trunc && d.is_finite()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A camera at the origin looking along +z at a wall at depth `wall` filling the image.
    fn wall_view(wall: f32) -> (Camera, DepthMap) {
        let cam = Camera::look_at(Vec3::ZERO, Vec3::Z, Vec3::NEG_Y, 32, 32, 1.0);
        let depth = DepthMap { width: 32, height: 32, depth: vec![wall; 32 * 32] };
        (cam, depth)
    }

    #[test]
    fn a_wall_gives_the_truncated_projective_distance() {
        let (voxel, trunc, wall) = (0.01, 0.05, 1.0);
        let mut vol = TsdfVolume::new(voxel, trunc, None, usize::MAX);
        let (cam, depth) = wall_view(wall);
        for pass in 1..=2 {
            let stats = vol.integrate(0, &cam, &depth, 10.0).expect("integrate");
            assert_eq!(stats.valid_pixels, 32 * 32);
            assert_eq!(stats.new_blocks == 0, pass == 2, "the second pass allocates nothing");
            for k in 90..=110 {
                let v = IVec3::new(0, 0, k);
                let z = k as f32 * voxel;
                let sdf = wall - z;
                match vol.sample(v) {
                    Some((f, w)) if sdf >= -trunc => {
                        assert_eq!(w, pass as f32, "voxel {k}: one observation per pass");
                        assert!((f - sdf.min(trunc)).abs() < 1e-5, "voxel {k}: {f} vs {sdf}");
                    }
                    Some((_, w)) => assert_eq!(w, 0.0, "voxel {k} is occluded by more than trunc"),
                    None => assert!(sdf < -trunc || sdf > trunc, "voxel {k} near the wall has a block"),
                }
            }
        }
        // Blocks lie only in the band the wall's points reach.
        let block_len = voxel * BLOCK_EDGE as f32;
        for key in vol.block_keys() {
            let (z0, z1) = (key.z as f32 * block_len, (key.z + 1) as f32 * block_len);
            assert!(z1 >= wall - trunc - voxel && z0 <= wall + trunc + voxel, "block {key} far from the wall");
        }
        assert!(vol.memory_bytes() >= vol.block_count() * BLOCK_BYTES);
    }

    #[test]
    fn invalid_pixels_and_mismatched_maps() {
        let mut vol = TsdfVolume::new(0.01, 0.05, None, usize::MAX);
        let (cam, mut depth) = wall_view(1.0);
        depth.depth.iter_mut().for_each(|d| *d = f32::NAN);
        depth.depth[0] = -1.0;
        depth.depth[1] = 20.0; // beyond depth_trunc
        assert_eq!(vol.integrate(0, &cam, &depth, 10.0).expect("integrate").valid_pixels, 0);
        assert_eq!(vol.block_count(), 0);
        let small = DepthMap { width: 8, height: 8, depth: vec![1.0; 64] };
        let err = vol.integrate(3, &cam, &small, 10.0).expect_err("size");
        assert!(err.to_string().contains("view 3: depth map is 8×8 but the camera is 32×32"), "{err}");
        // A region keeps points outside it from allocating anything.
        let mut clipped = TsdfVolume::new(0.01, 0.05, Some(Aabb { min: Vec3::splat(5.0), max: Vec3::splat(6.0) }), 10);
        let (cam, depth) = wall_view(1.0);
        assert_eq!(clipped.integrate(0, &cam, &depth, 10.0).expect("clipped").new_blocks, 0);
    }
}
