//! A [`WeatherSimulation`] frame on the CPU solver (the reference every GPU kernel is tested
//! against): emission, the solver's frame, the freeze rule with snapping, accumulation and
//! wetting (steps 1–4 of the driver's module notes), compaction and the frame's record.

use glam::{Quat, Vec3};
use rayon::prelude::*;

use super::{
    FrameOutcome, MAX_SNAP_DISTANCE_CELLS, RESTING_STATIC_MASS_FRACTION, SimulationError, WETNESS_SNAPSHOT_INTERVAL,
    WeatherSimulation, trajectory_id,
};
use crate::effects::collision::{FreezeReason, freeze_test};
use crate::effects::trajectory::{FrameRecord, FreezeEvent, WetnessState};

impl WeatherSimulation {
    /// One frame on the CPU solver.
    pub(super) fn step_on_cpu(&mut self) -> Result<FrameOutcome, SimulationError> {
        let f = self.frame_index;
        let emitted = self.emit(f)?;
        let entering = self.solver.active_count() as u64;
        let report = self.solver.step_frame(self.preset.frame_dt)?;
        let (freezes, left_box) = self.freeze_and_snap(f)?;
        let removed = left_box + report.left.len();
        // Compact (drop collided and departed particles); `prev` becomes this frame's end.
        self.solver.remove_inactive();
        self.prev.clear();
        self.prev.extend_from_slice(self.solver.positions());
        let wetness = self.end_wetness_frame(f);

        self.totals.emitted += emitted as u64;
        self.totals.collided += freezes.len() as u64;
        self.totals.removed += removed as u64;
        self.totals.substeps += u64::from(report.substeps);
        self.totals.particle_substeps += entering * u64::from(report.substeps);
        self.frame_index += 1;
        let time = f64::from(self.frame_index) * f64::from(self.preset.frame_dt);
        Ok(FrameOutcome {
            record: self.record(f, time, freezes, wetness),
            substeps: report.substeps,
            dt: report.dt,
            emitted,
            removed,
        })
    }

    /// The wetness grid's end of frame `f` (drying) and, every
    /// [`WETNESS_SNAPSHOT_INTERVAL`] frames and on the last, its state for the trajectory.
    pub(super) fn end_wetness_frame(&mut self, f: u32) -> Option<WetnessState> {
        let last = f + 1 == self.preset.frames;
        self.wetness.as_mut().and_then(|w| {
            w.end_frame(f);
            (last || f.is_multiple_of(WETNESS_SNAPSHOT_INTERVAL))
                .then(|| WetnessState::from_dense(w.resolution, &w.values))
        })
    }

    fn emit(&mut self, f: u32) -> Result<usize, SimulationError> {
        let Some(plan) = self.emitter.plan_batch(f).filter(|p| p.count > 0) else { return Ok(0) };
        let holding = self.solver.len() + plan.count;
        if holding > self.max_particles {
            Self::plan_particles(self.preset.grid_resolution, holding, self.limit)?;
        }
        let frame = self.frame;
        let batch = match &self.mesh {
            Some(mesh) => plan.draw_outside(|p| mesh.contains(frame.to_scene(p))),
            None => plan.draw(),
        };
        self.solver.add_particles(&batch.positions, &batch.velocities, self.material)?;
        self.prev.extend_from_slice(&batch.positions);
        Ok(batch.len())
    }

    /// Applies the freeze rule; returns the freeze events and how many particles left the box.
    pub(super) fn freeze_and_snap(&mut self, f: u32) -> Result<(Vec<FreezeEvent>, usize), SimulationError> {
        let rule = self.preset.freeze.rule;
        let threshold = self.preset.freeze.threshold;
        let positions = self.solver.positions();
        let active = self.solver.active();
        let mut removed = Vec::new();
        let mut candidates = Vec::new();
        for (i, (&now, &prev)) in positions.iter().zip(&self.prev).enumerate() {
            if !active[i] {
                continue; // the solver already deactivated it: it left the grid
            }
            match freeze_test(rule, threshold, prev, now) {
                Some(FreezeReason::LeftBox) => removed.push(i),
                Some(FreezeReason::Landed) => candidates.push(i),
                None => {}
            }
        }
        // (where it lands, whether that is bare ground past the scene)
        let snaps: Vec<Option<(Snap, bool)>> = candidates
            .par_iter()
            .map(|&i| self.snap(positions[i]).map(|s| (s, s.on_ground && !self.volume.on_scene(positions[i]))))
            .collect();
        let ids = self.solver.ids().to_vec();
        let mut events = Vec::new();
        for (&i, snap) in candidates.iter().zip(snaps) {
            let Some((snap, fell_past)) = snap else { continue };
            if fell_past {
                removed.push(i);
                continue;
            }
            self.solver.freeze(i)?;
            if self.accumulates_mass() {
                self.solver.add_static_mass_at(self.frame.to_sim(snap.position), self.particle_mass);
            }
            if let Some(w) = &mut self.wetness {
                let fade = self.volume.side_fade(self.frame.to_sim(snap.position), self.preset.appearance.edge_fade);
                w.deposit(snap.surface, fade);
            }
            events.push(FreezeEvent {
                id: trajectory_id(ids[i]),
                position: snap.position,
                normal: snap.normal,
                frame: f,
            });
        }
        for &i in &removed {
            self.solver.freeze(i)?;
        }
        Ok((events, removed.len()))
    }

    /// Where a landed particle at `x` (simulation units) lands, or `None` if it is too far
    /// from every surface to have landed.
    fn snap(&self, x: Vec3) -> Option<Snap> {
        let max = MAX_SNAP_DISTANCE_CELLS / self.preset.grid_resolution as f32;
        let offset = self.preset.appearance.collided.surface_offset;
        let ground_h = self.frame.ground_height();
        let ground_distance = (x.y - ground_h).max(0.0);
        let up = self.frame.up_in_scene();
        let ground = || {
            let surface = self.frame.to_scene(Vec3::new(x.x, ground_h, x.z));
            Snap { surface, position: surface + up * offset, normal: up, on_ground: true }
        };
        let mesh_snap = self.mesh.as_ref().map(|m| {
            let s = m.nearest_surface_point_outside(self.frame.to_scene(x), offset);
            (
                self.frame.length_to_sim(s.hit.distance),
                Snap { surface: s.hit.point, position: s.position, normal: s.normal, on_ground: false },
            )
        });
        // The mesh wins when it is nearer, unless its snap would put the particle under the
        // ground (a particle that reached the ground inside an object's footprint).
        let above_ground = |s: &Snap| self.frame.to_sim(s.position).y >= ground_h;
        let snapped = match mesh_snap {
            Some((d, snap)) if d.is_finite() && d <= ground_distance && above_ground(&snap) => {
                (d <= max).then_some(snap)
            }
            _ => (ground_distance <= max).then(ground),
        };
        // Without a nearby mesh surface, a particle that stopped *on the scene's stationary
        // Gaussians* (static mass at its node) has landed on the scene: collided where it is.
        snapped.or_else(|| {
            (self.solver.static_mass().mass_near(x) >= RESTING_STATIC_MASS_FRACTION * self.particle_mass).then(|| {
                let p = self.frame.to_scene(x);
                Snap { surface: p, position: p, normal: up, on_ground: false }
            })
        })
    }

    fn record(&self, f: u32, time: f64, freezes: Vec<FreezeEvent>, wetness: Option<WetnessState>) -> FrameRecord {
        let frame = &self.frame;
        let n = self.solver.active_count();
        let mut record = FrameRecord {
            frame: f,
            time,
            ids: Vec::with_capacity(n),
            positions: Vec::with_capacity(n),
            velocities: Vec::with_capacity(n),
            rotations: Vec::with_capacity(n),
            freezes,
            wetness,
        };
        let (x, v, ids, active) =
            (self.solver.positions(), self.solver.velocities(), self.solver.ids(), self.solver.active());
        for i in (0..x.len()).filter(|&i| active[i]) {
            record.ids.push(trajectory_id(ids[i]));
            record.positions.push(frame.to_scene(x[i]));
            record.velocities.push(frame.vector_to_scene(v[i]));
            // MPM particles carry no orientation: tumbling and streaks are the look's
            // (effects::look), drawn from these velocities.
            record.rotations.push(Quat::IDENTITY);
        }
        record
    }
}

/// Where a collided particle ends up (scene space).
#[derive(Debug, Clone, Copy)]
struct Snap {
    /// The surface point.
    surface: Vec3,
    /// Surface point + normal × offset.
    position: Vec3,
    /// Whether it landed on the ground plane (not on the mesh or the scene's Gaussians).
    on_ground: bool,
    /// Unit surface normal.
    normal: Vec3,
}

#[cfg(test)]
mod tests {
    use glam::{Quat, Vec3};

    use crate::effects::builtin_preset;
    use crate::effects::simulation::{SimulationSetup, WeatherSimulation};
    use crate::effects::trajectory::FreezeEvent;
    use crate::scene::frame::SimFrame;

    /// A 32³ snowfall/rainfall with a low emission band over the bare ground: scene space is
    /// the box shifted down by its ground height.
    fn small_run(name: &str, frames: u32) -> (WeatherSimulation, Vec<FreezeEvent>) {
        let mut preset = builtin_preset(name).expect("preset");
        preset.grid_resolution = 32;
        preset.emitter.rate = crate::effects::preset::EmissionRate::PerBatch(60);
        preset.emitter.region.min = Vec3::new(0.3, 0.12, 0.3);
        preset.emitter.region.max = Vec3::new(0.7, 0.16, 0.7);
        let frame = SimFrame::from_parts(Quat::IDENTITY, Vec3::ZERO, 1.0, Vec3::new(0.0, 0.05, 0.0)).expect("frame");
        let mut sim = WeatherSimulation::new(SimulationSetup {
            preset: &preset,
            frame,
            stationary: &[],
            mesh: None,
            footprint: None,
            seed: 3,
        })
        .expect("setup");
        let events = (0..frames).flat_map(|_| sim.step().expect("step").record.freezes).collect();
        (sim, events)
    }

    #[test]
    fn releasing_frozen_snow_takes_exactly_its_static_mass_back_out() {
        let (mut sim, events) = small_run("snowfall", 60);
        assert!(events.len() > 50, "only {} froze", events.len());
        let added = sim.solver().static_mass().total();
        let expected = events.len() as f64 * f64::from(sim.particle_mass);
        assert!(
            (added - expected).abs() < 1e-4 * expected,
            "static mass {added} vs {expected} for the collided flakes"
        );
        let (old, new) = events.split_at(events.len() / 2);
        let removed = sim.release_collided(old).expect("release");
        let want = old.len() as f32 * sim.particle_mass;
        assert!((removed - want).abs() < 1e-4 * want, "removed {removed}, want {want}");
        let left = sim.solver().static_mass().total();
        let want_left = new.len() as f64 * f64::from(sim.particle_mass);
        assert!((left - want_left).abs() < 1e-4 * expected, "left {left}, want {want_left}");
        sim.release_collided(new).expect("release");
        let residue = sim.solver().static_mass().mass().iter().fold(0f32, |m, &x| m.max(x.abs()));
        assert!(residue < 1e-5 * sim.particle_mass, "residue {residue} on a node after releasing every flake");
    }

    #[test]
    fn releasing_rain_removes_nothing_because_rain_adds_no_mass() {
        let (mut sim, events) = small_run("rainfall", 40);
        assert!(!events.is_empty() && !sim.accumulates_mass());
        assert_eq!(sim.solver().static_mass().total(), 0.0);
        assert_eq!(sim.release_collided(&events).expect("release"), 0.0);
        assert_eq!(sim.solver().static_mass().total(), 0.0);
    }
}
