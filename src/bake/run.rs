//! The simulated run a bake trains on, held in memory: per frame the active particles (id,
//! position, physical rotation, and velocity for streaking effects) and how many collided
//! particles exist, plus every collided particle as the physics draws it — read once from a
//! `.wtraj` through the same [`FrameComposer`] the renderer uses, so training sees exactly the
//! particles the physics-only frames draw.
//!
//! The surface grids (rain's wetness, snow's cover) are kept at every
//! [`WETNESS_SNAPSHOT_INTERVAL`]-th frame; a training clip weathers the scene with the latest
//! kept grids at or before its first frame (at most 9 frames old: the grids change slowly,
//! and the clip only needs them as a backdrop).

use std::path::Path;

use glam::{Quat, Vec3};

use super::BakeError;
use crate::effects::compose::{FrameComposer, Surfaces};
use crate::effects::look::{ActiveParticle, Look, WeatherSplat};
use crate::effects::simulation::WETNESS_SNAPSHOT_INTERVAL;
use crate::effects::trajectory::{FrameRecord, TrajectoryHeader, TrajectoryReader};
use crate::hash::fnv1a64_update;
use crate::splat::Aabb;

/// One frame of the run.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RunFrame {
    /// Particle ids of the active particles.
    pub ids: Vec<u32>,
    /// Their scene positions.
    pub positions: Vec<Vec3>,
    /// Their physical rotations; empty when all are the identity (particles that neither
    /// tumble nor streak).
    pub rotations: Vec<Quat>,
    /// Their velocities, scene units per second; empty unless the effect streaks.
    pub velocities: Vec<Vec3>,
    /// Collided particles drawn after this frame (a prefix of [`TrainingRun::collided`]).
    pub collided: usize,
}

impl RunFrame {
    /// Rotation of active particle `k`.
    pub fn rotation(&self, k: usize) -> Quat {
        self.rotations.get(k).copied().unwrap_or(Quat::IDENTITY)
    }

    /// Active particle `k` as the composer had it.
    pub fn particle(&self, k: usize) -> ActiveParticle {
        ActiveParticle {
            id: self.ids[k],
            position: self.positions[k],
            rotation: self.rotation(k),
            velocity: self.velocities.get(k).copied().unwrap_or(Vec3::ZERO),
        }
    }

    /// Every active particle of the frame.
    pub fn particles(&self) -> Vec<ActiveParticle> {
        (0..self.ids.len()).map(|k| self.particle(k)).collect()
    }
}

/// The run in memory.
#[derive(Debug, Clone)]
pub struct TrainingRun {
    /// The trajectory's header (preset, frame, seed).
    pub header: TrajectoryHeader,
    /// Frames in order; `frames[t]` is frame t.
    pub frames: Vec<RunFrame>,
    /// Every collided particle, in freeze order.
    pub collided: Vec<WeatherSplat>,
    /// (frame, surface grids after that frame), every few frames, for effects that wet or
    /// cover the scene.
    pub surfaces: Vec<(u32, Surfaces)>,
    /// Content hash of the run: the record checksums of its frames, chained.
    pub content_hash: u64,
    /// The composer's look (preset, box, volume, per-particle key).
    pub look: Look,
}

impl TrainingRun {
    /// Reads a trajectory file. `mesh_bounds` as for [`FrameComposer::from_header`].
    pub fn load(path: &Path, mesh_bounds: Option<Aabb>) -> Result<Self, BakeError> {
        let mut reader = TrajectoryReader::open(path)?;
        let header = reader.header().clone();
        let mut composer = FrameComposer::from_header(&header, mesh_bounds)
            .map_err(|e| BakeError::Input(format!("{}: {e}", path.display())))?;
        let mut run = Self::start(header, &composer);
        while let Some(record) = reader.next_frame()? {
            if record.frame as usize != run.frames.len() {
                return Err(BakeError::Input(format!(
                    "{}: frame record {} follows frame {}: a bake needs every frame from 0",
                    path.display(),
                    record.frame,
                    run.frames.len().saturating_sub(1)
                )));
            }
            run.push(&mut composer, &record);
        }
        run.finish(&composer);
        Ok(run)
    }

    /// A run from records in memory (tests, and the CLI's one-pass demo).
    pub fn from_records(
        header: TrajectoryHeader,
        records: &[FrameRecord],
        mesh_bounds: Option<Aabb>,
    ) -> Result<Self, BakeError> {
        let mut composer =
            FrameComposer::from_header(&header, mesh_bounds).map_err(|e| BakeError::Input(e.to_string()))?;
        let mut run = Self::start(header, &composer);
        for r in records {
            run.push(&mut composer, r);
        }
        run.finish(&composer);
        Ok(run)
    }

    fn start(header: TrajectoryHeader, composer: &FrameComposer) -> Self {
        Self {
            header,
            frames: Vec::new(),
            collided: Vec::new(),
            surfaces: Vec::new(),
            content_hash: crate::hash::FNV_OFFSET,
            look: composer.look().clone(),
        }
    }

    fn push(&mut self, composer: &mut FrameComposer, record: &FrameRecord) {
        composer.push(record);
        self.content_hash = fnv1a64_update(self.content_hash, &record_digest(record).to_le_bytes());
        let active = composer.active();
        let identity = active.iter().all(|p| p.rotation == Quat::IDENTITY);
        let streaks = composer.preset().appearance.active.streak > 0.0;
        self.frames.push(RunFrame {
            ids: active.iter().map(|p| p.id).collect(),
            positions: active.iter().map(|p| p.position).collect(),
            rotations: if identity { Vec::new() } else { active.iter().map(|p| p.rotation).collect() },
            velocities: if streaks { active.iter().map(|p| p.velocity).collect() } else { Vec::new() },
            collided: composer.collided().len(),
        });
        if composer.surfaces().any() && record.frame.is_multiple_of(WETNESS_SNAPSHOT_INTERVAL) {
            self.surfaces.push((record.frame, composer.surfaces().clone()));
        }
    }

    fn finish(&mut self, composer: &FrameComposer) {
        self.collided = composer.collided().to_vec();
    }

    /// Frames held.
    pub fn len(&self) -> u32 {
        self.frames.len() as u32
    }

    /// True when no frame was read.
    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }

    /// The latest kept surface grids at or before `frame`: (their frame, the grids).
    pub fn surfaces_at(&self, frame: u32) -> Option<(u32, &Surfaces)> {
        self.surfaces.iter().rev().find(|(f, _)| *f <= frame).map(|(f, g)| (*f, g))
    }

    /// Largest number of active particles in any frame.
    pub fn peak_active(&self) -> usize {
        self.frames.iter().map(|f| f.ids.len()).max().unwrap_or(0)
    }
}

/// A digest of a frame record's content (ids, positions, rotations, freezes), for the run's
/// content hash: equal runs hash equal whatever file they were read from.
fn record_digest(r: &FrameRecord) -> u64 {
    let mut h = fnv1a64_update(crate::hash::FNV_OFFSET, &r.frame.to_le_bytes());
    h = fnv1a64_update(h, bytemuck::cast_slice(&r.ids));
    h = fnv1a64_update(h, bytemuck::cast_slice(&r.positions));
    let q: Vec<[f32; 4]> = r.rotations.iter().map(|q| q.to_array()).collect();
    h = fnv1a64_update(h, bytemuck::cast_slice(&q));
    for e in &r.freezes {
        h = fnv1a64_update(h, &e.id.to_le_bytes());
        h = fnv1a64_update(h, bytemuck::cast_slice(&[e.position, e.normal]));
    }
    h
}
