//! Particle state of the MPM solver, as a structure of arrays.
//!
//! Per particle: position `x` (m), velocity `v` (m/s), the APIC affine velocity `C` (1/s,
//! Jiang et al. 2015; `C ≈ ∇v`), the elastic deformation gradient `F`, the plastic state `Jp`
//! (volume ratio; log-volume correction for sand), the Kirchhoff stress `τ` produced by the last
//! constitutive update, the right singular vectors `V` of its last SVD (the warm start of the
//! next one), the material, the `active` flag, a stable id, and the block key of the parallel
//! P2G. Inactive particles keep their state but are skipped by P2G, G2P and advection.

use glam::{Mat3, Vec3};

use super::blocks::KEY_INACTIVE;

/// Index of a material registered with the solver.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct MaterialId(pub(super) u16);

impl MaterialId {
    /// Position in the solver's material table.
    pub fn index(self) -> usize {
        usize::from(self.0)
    }
}

/// The particle arrays (read access through [`MpmSolver`](super::MpmSolver)).
#[derive(Debug, Clone, Default)]
pub struct Particles {
    pub(super) x: Vec<Vec3>,
    pub(super) v: Vec<Vec3>,
    pub(super) c: Vec<Mat3>,
    pub(super) f: Vec<Mat3>,
    pub(super) jp: Vec<f32>,
    pub(super) tau: Vec<Mat3>,
    /// Right singular vectors of the last constitutive update: the warm start of the next SVD.
    pub(super) svd_v: Vec<Mat3>,
    pub(super) material: Vec<MaterialId>,
    pub(super) active: Vec<bool>,
    pub(super) id: Vec<u64>,
    pub(super) key: Vec<u32>,
}

impl Particles {
    /// Number of particles, active or not.
    pub fn len(&self) -> usize {
        self.x.len()
    }

    /// Whether there are no particles.
    pub fn is_empty(&self) -> bool {
        self.x.is_empty()
    }

    /// Appends one undeformed, stress-free particle (`C = 0`, `F = I`, `τ = 0`); its key is set
    /// by the caller.
    pub(super) fn push(&mut self, x: Vec3, v: Vec3, material: MaterialId, jp: f32, id: u64) {
        self.x.push(x);
        self.v.push(v);
        self.c.push(Mat3::ZERO);
        self.f.push(Mat3::IDENTITY);
        self.jp.push(jp);
        self.tau.push(Mat3::ZERO);
        self.svd_v.push(Mat3::IDENTITY);
        self.material.push(material);
        self.active.push(true);
        self.id.push(id);
        self.key.push(KEY_INACTIVE);
    }

    /// Keeps only the particles for which `keep` is true, preserving their order.
    pub(super) fn retain(&mut self, keep: &[bool]) {
        fn filter<T: Copy>(v: &mut Vec<T>, keep: &[bool]) {
            let mut k = keep.iter();
            v.retain(|_| k.next().copied().unwrap_or(false));
        }
        filter(&mut self.x, keep);
        filter(&mut self.v, keep);
        filter(&mut self.c, keep);
        filter(&mut self.f, keep);
        filter(&mut self.jp, keep);
        filter(&mut self.tau, keep);
        filter(&mut self.svd_v, keep);
        filter(&mut self.material, keep);
        filter(&mut self.active, keep);
        filter(&mut self.id, keep);
        filter(&mut self.key, keep);
    }
}
