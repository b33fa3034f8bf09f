//! The solver's state between frames, taken out and put back for checkpoints.
//!
//! A [`SolverState`] is everything a later frame reads: the particle arrays (position,
//! velocity, APIC `C`, deformation `F`, plastic `Jp`, Kirchhoff stress, the SVD warm start,
//! material, active flag, id), the next id, and the static mass field (the scene and, for
//! accumulating effects, the collided particles' piles). The grid and the block bins are
//! rebuilt from the particles every substep, the P2G records are rebuilt after any change
//! of the particle set (which every frame ends with), and each particle's block key is a
//! function of its position, so none of them is stored. Restoring into a solver built with
//! the same configuration and materials continues bit-identically (the resume test in
//! `effects::trajectory::checkpoint` holds a whole run to that).

use glam::{Mat3, Vec3};

use super::blocks::KEY_INACTIVE;
use super::particles::{MaterialId, Particles};
use super::{MaterialKind, MpmSolver, SimError};

/// The state of an [`MpmSolver`] between frames (see the module notes).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct SolverState {
    /// Positions, simulation units.
    pub x: Vec<Vec3>,
    /// Velocities, simulation units per second.
    pub v: Vec<Vec3>,
    /// APIC affine velocity matrices.
    pub c: Vec<Mat3>,
    /// Elastic deformation gradients.
    pub f: Vec<Mat3>,
    /// Plastic volume ratios.
    pub jp: Vec<f32>,
    /// Kirchhoff stresses of the last constitutive update.
    pub tau: Vec<Mat3>,
    /// Right singular vectors of the last SVD (the next one's warm start).
    pub svd_v: Vec<Mat3>,
    /// Material index of each particle.
    pub material: Vec<u16>,
    /// Whether each particle is simulated.
    pub active: Vec<bool>,
    /// Stable particle ids.
    pub id: Vec<u64>,
    /// The id the next added particle gets.
    pub next_id: u64,
    /// Static mass per grid node (`n³`, the grid's layout), kg.
    pub static_mass: Vec<f32>,
    /// Its running total (kept, not re-summed, so it stays bit-identical), kg.
    pub static_total: f64,
    /// Substep length of the last frame, seconds.
    pub last_dt: f32,
    /// Substeps of the last frame.
    pub last_substeps: u32,
}

impl SolverState {
    /// Number of particles.
    pub fn len(&self) -> usize {
        self.x.len()
    }

    /// Whether there are no particles.
    pub fn is_empty(&self) -> bool {
        self.x.is_empty()
    }
}

fn invalid(field: &'static str, problem: String) -> SimError {
    SimError::InvalidState { field, problem }
}

impl MpmSolver {
    /// The state a checkpoint needs (see the module notes).
    pub fn state(&self) -> SolverState {
        let p = &self.particles;
        SolverState {
            x: p.x.clone(),
            v: p.v.clone(),
            c: p.c.clone(),
            f: p.f.clone(),
            jp: p.jp.clone(),
            tau: p.tau.clone(),
            svd_v: p.svd_v.clone(),
            material: p.material.iter().map(|m| m.0).collect(),
            active: p.active.clone(),
            id: p.id.clone(),
            next_id: self.next_id,
            static_mass: self.static_mass.mass().to_vec(),
            static_total: self.static_mass.total(),
            last_dt: self.last_dt,
            last_substeps: self.last_substeps,
        }
    }

    /// Replaces the particles, ids and static mass with `state`, taken from a solver with
    /// this one's configuration and materials. Lengths, material indices and the static
    /// field's size are checked first; on an error the solver is unchanged.
    pub fn restore(&mut self, state: SolverState) -> Result<(), SimError> {
        let n = state.len();
        let lengths = [
            ("v", state.v.len()),
            ("c", state.c.len()),
            ("f", state.f.len()),
            ("jp", state.jp.len()),
            ("tau", state.tau.len()),
            ("svd_v", state.svd_v.len()),
            ("material", state.material.len()),
            ("active", state.active.len()),
            ("id", state.id.len()),
        ];
        if let Some((field, len)) = lengths.into_iter().find(|&(_, len)| len != n) {
            return Err(invalid(field, format!("{len} entries for {n} particles")));
        }
        for &m in &state.material {
            match self.materials.get(usize::from(m)) {
                None => return Err(invalid("material", format!("index {m}, the solver has {}", self.materials.len()))),
                Some(p) if p.kind == MaterialKind::Stationary => {
                    return Err(invalid("material", format!("index {m} is the stationary material")));
                }
                Some(_) => {}
            }
        }
        let nodes = self.static_mass.mass().len();
        if state.static_mass.len() != nodes {
            return Err(invalid(
                "static_mass",
                format!("{} nodes, the {}³ grid has {nodes}", state.static_mass.len(), self.n),
            ));
        }
        if let Some(&bad) = state.id.iter().find(|&&id| id >= state.next_id) {
            return Err(invalid("id", format!("id {bad} is not below next_id {}", state.next_id)));
        }
        self.static_mass.replace(state.static_mass, state.static_total);
        let SolverState { x, v, c, f, jp, tau, svd_v, material, active, id, .. } = state;
        let key = x.iter().zip(&active).map(|(&x, &a)| if a { self.key_of(x) } else { KEY_INACTIVE }).collect();
        let material = material.into_iter().map(MaterialId).collect();
        self.particles = Particles { x, v, c, f, jp, tau, svd_v, material, active, id, key };
        self.next_id = state.next_id;
        self.last_dt = state.last_dt;
        self.last_substeps = state.last_substeps;
        self.records_dt = None;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::{MaterialParams, SolverConfig};

    fn solver() -> (MpmSolver, MaterialId) {
        let mut s = MpmSolver::new(SolverConfig { resolution: 16, ..SolverConfig::default() }).expect("solver");
        let snow = s.add_material(MaterialParams::paper_snow()).expect("snow");
        (s, snow)
    }

    #[test]
    fn a_restored_solver_continues_bit_identically() {
        let (mut a, snow) = solver();
        let xs: Vec<Vec3> = (0..40).map(|i| Vec3::new(0.3 + 0.01 * i as f32, 0.6, 0.5)).collect();
        a.add_particles(&xs, &vec![Vec3::new(0.0, -0.5, 0.0); xs.len()], snow).expect("add");
        a.add_static_mass_at(Vec3::new(0.5, 0.2, 0.5), 1e-3);
        for _ in 0..3 {
            a.step_frame(1.0 / 30.0).expect("step");
        }
        let saved = a.state();
        let (mut b, _) = solver();
        b.restore(saved.clone()).expect("restore");
        assert_eq!(b.state(), saved);
        for _ in 0..3 {
            a.step_frame(1.0 / 30.0).expect("step a");
            b.step_frame(1.0 / 30.0).expect("step b");
        }
        assert_eq!(a.state(), b.state(), "the restored solver diverged");
        assert_ne!(a.state().x, saved.x, "the particles moved");
    }

    #[test]
    fn an_inconsistent_state_is_refused_and_leaves_the_solver_unchanged() {
        let (mut a, snow) = solver();
        a.add_particles(&[Vec3::splat(0.5)], &[Vec3::ZERO], snow).expect("add");
        let before = a.state();
        let mut short = before.clone();
        short.jp.clear();
        let mut bad_material = before.clone();
        bad_material.material[0] = 7;
        let mut bad_grid = before.clone();
        bad_grid.static_mass.pop();
        let mut bad_id = before.clone();
        bad_id.next_id = 0;
        for (state, field) in [(short, "jp"), (bad_material, "material"), (bad_grid, "static_mass"), (bad_id, "id")] {
            match a.restore(state) {
                Err(SimError::InvalidState { field: f, .. }) => assert_eq!(f, field),
                other => panic!("{field}: expected InvalidState, got {other:?}"),
            }
            assert_eq!(a.state(), before);
        }
    }
}
