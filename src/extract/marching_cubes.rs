//! Marching cubes over the sparse TSDF (Lorensen & Cline 1987), an indexed mesh with one
//! vertex per crossed lattice edge.
//!
//! **Cells.** A cell joins voxels `v … v + (1, 1, 1)`; it is meshed only when all eight
//! corners have weight > `min_weight` (0: observed at least once, as Open3D), so unobserved
//! space never makes a surface. Cell `v` belongs to the block holding `v`; its far corners
//! may sit in the +x/+y/+z neighbour blocks.
//!
//! **Vertices.** Corner `c` is inside when its value is < 0 (behind the surface). On a crossed
//! edge between values `a` (at `p`) and `b` (at `q`) the vertex is the linear zero crossing
//! `p + a/(a − b)·(q − p)`. It is keyed by the edge (lower voxel, axis), so the cells around
//! an edge share one vertex and a closed zero set gives a closed, consistently wound mesh
//! (the case tables in [`super::tables`] cut every face the same way from both sides).
//!
//! **Parallelism.** Blocks are meshed in parallel. Edges inside a block get their vertex
//! locally; an edge on a block's boundary layer (a perpendicular local coordinate 0 or 8) may
//! be shared with a neighbour block and is merged by key afterwards, in block order, so the
//! output is deterministic.

use glam::{IVec3, Vec3};
use rayon::prelude::*;

use super::tables::{CORNERS, EDGES, tables};
use super::tsdf::{BLOCK_EDGE, Block, FastMap, TsdfVolume, voxel_index};
use crate::mesh::TriangleMesh;

/// Local edge slots of one block: lower voxels 0..=8 on each axis, 3 axes.
const SLOTS: usize = 9 * 9 * 9 * 3;
/// Marks an empty slot.
const NONE: u32 = u32::MAX;

/// A block's mesh before merging: vertices owned locally, vertices on shared edges (by key),
/// and triangles indexing both (shared ones as `SHARED_BIT | k`).
struct BlockMesh {
    local: Vec<Vec3>,
    shared: Vec<(u128, Vec3)>,
    triangles: Vec<[u32; 3]>,
}

/// Marks a triangle index into `BlockMesh::shared`.
const SHARED_BIT: u32 = 1 << 31;

/// The global key of the edge from voxel `v` along `axis`.
fn edge_key(v: IVec3, axis: usize) -> u128 {
    let pack = |c: i32| u128::from(c as u32);
    pack(v.x) | pack(v.y) << 32 | pack(v.z) << 64 | (axis as u128) << 96
}

/// Extracts the zero level set of `volume` (see the module notes).
pub fn marching_cubes(volume: &TsdfVolume, min_weight: f32) -> TriangleMesh {
    let keys = volume.block_keys();
    let per_block: Vec<BlockMesh> =
        (0..keys.len()).into_par_iter().map(|b| mesh_block(volume, keys[b], min_weight)).collect();
    let mut mesh = TriangleMesh::new();
    let local_total: usize = per_block.iter().map(|m| m.local.len()).sum();
    mesh.positions.reserve(local_total);
    let mut shared_index: FastMap<u128, u32> = FastMap::default();
    let mut remap = Vec::new();
    for block in per_block {
        let base = mesh.positions.len() as u32;
        mesh.positions.extend_from_slice(&block.local);
        remap.clear();
        for (key, p) in block.shared {
            let next = mesh.positions.len() as u32;
            let i = *shared_index.entry(key).or_insert(next);
            if i == next {
                mesh.positions.push(p);
            }
            remap.push(i);
        }
        let resolve = |i: u32| if i & SHARED_BIT != 0 { remap[(i & !SHARED_BIT) as usize] } else { base + i };
        mesh.indices.extend(block.triangles.iter().map(|t| t.map(resolve)));
    }
    mesh
}

fn mesh_block(volume: &TsdfVolume, key: IVec3, min_weight: f32) -> BlockMesh {
    let blocks = volume.blocks();
    // The block and its +x/+y/+z neighbours, by offset bits (x | y << 1 | z << 2).
    let neighbours: [Option<&Block>; 8] = std::array::from_fn(|o| {
        let off = IVec3::new((o & 1) as i32, ((o >> 1) & 1) as i32, ((o >> 2) & 1) as i32);
        volume.block_index(key + off).map(|i| &blocks[i as usize])
    });
    let mut out = BlockMesh { local: Vec::new(), shared: Vec::new(), triangles: Vec::new() };
    let Some(_) = neighbours[0] else { return out };
    let t = tables();
    let mut slots = vec![NONE; SLOTS];
    let fetch = |l: IVec3| -> Option<(f32, f32)> {
        let o = (l.x / BLOCK_EDGE) as usize | ((l.y / BLOCK_EDGE) as usize) << 1 | ((l.z / BLOCK_EDGE) as usize) << 2;
        let b = neighbours[o]?;
        let i = voxel_index(l.x % BLOCK_EDGE, l.y % BLOCK_EDGE, l.z % BLOCK_EDGE);
        Some((b.tsdf[i], b.weight[i]))
    };
    let block_origin = key * BLOCK_EDGE;
    let voxel = volume.voxel();
    for z in 0..BLOCK_EDGE {
        for y in 0..BLOCK_EDGE {
            for x in 0..BLOCK_EDGE {
                let cell = IVec3::new(x, y, z);
                let mut values = [0.0f32; 8];
                let mut case = 0usize;
                let mut complete = true;
                for (c, off) in CORNERS.iter().enumerate() {
                    let l = cell + IVec3::new(i32::from(off[0]), i32::from(off[1]), i32::from(off[2]));
                    match fetch(l) {
                        Some((f, w)) if w > min_weight => {
                            values[c] = f;
                            if f < 0.0 {
                                case |= 1 << c;
                            }
                        }
                        _ => {
                            complete = false;
                            break;
                        }
                    }
                }
                if !complete || t.edges[case] == 0 {
                    continue;
                }
                let mut edge_vertex = [NONE; 12];
                for (e, &[a, b]) in EDGES.iter().enumerate() {
                    if t.edges[case] & (1 << e) == 0 {
                        continue;
                    }
                    let (ca, cb) = (CORNERS[usize::from(a)], CORNERS[usize::from(b)]);
                    let axis = (0..3).find(|&k| ca[k] != cb[k]).unwrap_or(0);
                    let lo = if ca[axis] < cb[axis] { ca } else { cb };
                    let l = cell + IVec3::new(i32::from(lo[0]), i32::from(lo[1]), i32::from(lo[2]));
                    let slot = ((l.x * 9 + l.y) * 9 + l.z) as usize * 3 + axis;
                    if slots[slot] == NONE {
                        let (va, vb) = (values[usize::from(a)], values[usize::from(b)]);
                        let pa = (block_origin + cell + as_ivec(ca)).as_vec3() * voxel;
                        let pb = (block_origin + cell + as_ivec(cb)).as_vec3() * voxel;
                        let p = pa + (pb - pa) * (va / (va - vb));
                        let on_boundary = (0..3).any(|k| k != axis && (l[k] == 0 || l[k] == BLOCK_EDGE));
                        slots[slot] = if on_boundary {
                            out.shared.push((edge_key(block_origin + l, axis), p));
                            SHARED_BIT | (out.shared.len() as u32 - 1)
                        } else {
                            out.local.push(p);
                            out.local.len() as u32 - 1
                        };
                    }
                    edge_vertex[e] = slots[slot];
                }
                for tri in t.triangles[case].as_slice() {
                    out.triangles.push(tri.map(|e| edge_vertex[usize::from(e)]));
                }
            }
        }
    }
    out
}

fn as_ivec(c: [u8; 3]) -> IVec3 {
    IVec3::new(i32::from(c[0]), i32::from(c[1]), i32::from(c[2]))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::SplitMix64;

    /// A volume sampling `f` at every voxel of `lo..=hi`, weight 1.
    fn volume_of(voxel: f32, lo: IVec3, hi: IVec3, mut f: impl FnMut(IVec3, Vec3) -> f32) -> TsdfVolume {
        let mut v = TsdfVolume::new(voxel, 1.0, None, usize::MAX);
        for z in lo.z..=hi.z {
            for y in lo.y..=hi.y {
                for x in lo.x..=hi.x {
                    let i = IVec3::new(x, y, z);
                    let value = f(i, i.as_vec3() * voxel);
                    v.set(i, value, 1.0);
                }
            }
        }
        v
    }

    #[test]
    fn a_sphere_field_gives_a_closed_outward_sphere() {
        let (r, voxel) = (0.8f32, 0.05f32);
        let centre = Vec3::new(0.013, -0.021, 0.007); // off the lattice's symmetry
        let n = IVec3::splat(20);
        let vol = volume_of(voxel, -n, n, |_, p| (p - centre).length() - r);
        let mesh = marching_cubes(&vol, 0.0);
        assert!(mesh.is_closed() && mesh.has_consistent_winding(), "watertight and consistently wound");
        let exact = 4.0 / 3.0 * std::f32::consts::PI * r.powi(3);
        let v = mesh.signed_volume();
        assert!(v > 0.0 && (v - exact).abs() / exact < 0.01, "volume {v} vs {exact}: outward winding");
        // Linear interpolation of an exact distance puts vertices within a sliver of the sphere.
        let worst = mesh.positions.iter().map(|p| ((*p - centre).length() - r).abs()).fold(0.0, f32::max);
        assert!(worst < 0.02 * voxel, "worst vertex {worst}");
    }

    #[test]
    fn random_fields_give_closed_meshes_across_blocks() {
        let mut rng = SplitMix64::new(11);
        for trial in 0..4 {
            // Random signs (some exact zeros) inside, positive on the border: the zero set is
            // closed, however tangled, and spans blocks on both sides of the origin.
            let (lo, hi) = (IVec3::new(-9, -5, -12), IVec3::new(10, 11, 4));
            let vol = volume_of(0.1, lo, hi, |i, _| {
                let border = (i.cmpeq(lo) | i.cmpeq(hi)).any();
                if border {
                    1.0
                } else if rng.below(20) == 0 {
                    0.0
                } else {
                    rng.range_f32(-1.0, 1.0)
                }
            });
            let mesh = marching_cubes(&vol, 0.0);
            assert!(mesh.triangle_count() > 1000, "trial {trial}");
            assert!(mesh.is_closed(), "trial {trial}: every edge shared by two triangles");
            assert!(mesh.has_consistent_winding(), "trial {trial}");
            assert!(mesh.signed_volume() > 0.0, "trial {trial}: outward");
        }
    }

    #[test]
    fn unobserved_corners_leave_cells_empty() {
        let (r, voxel) = (0.5f32, 0.05f32);
        let n = IVec3::splat(14);
        let mut vol = volume_of(voxel, -n, n, |_, p| p.length() - r);
        // Unobserve the voxels above z = 0.3: the cap of the sphere there must vanish.
        for z in 6..=14 {
            for y in -14..=14 {
                for x in -14..=14 {
                    vol.set(IVec3::new(x, y, z), 1.0, 0.0);
                }
            }
        }
        let mesh = marching_cubes(&vol, 0.0);
        assert!(mesh.triangle_count() > 100);
        assert!(mesh.positions.iter().all(|p| p.z <= 5.0 * voxel + 1e-6));
        assert!(!mesh.is_closed(), "the cut leaves a hole");
    }
}
