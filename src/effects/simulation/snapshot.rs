//! A weather simulation's state between frames, for checkpoints: the solver's
//! ([`SolverState`]), the emitter's carry and generator, the wetness or cover grid, each
//! particle's previous position (the freeze rule compares against it), the frame index and
//! the totals. Everything else — the preset, the scene ↔ box frame, the collision mesh, the
//! volume — is rebuilt from the run's inputs, which the checkpoint's run key ties it to
//! ([`crate::effects::trajectory::checkpoint`]).

use glam::Vec3;

use super::{SimulationError, SimulationTotals, WeatherSimulation};
use crate::sim::SolverState;

/// The emitter's changing state.
#[derive(Debug, Clone, PartialEq)]
pub struct EmitterState {
    /// Fraction of a particle carried to the next batch, in [0, 1).
    pub carry: f64,
    /// The generator's state.
    pub rng: u64,
    /// The intensity factor.
    pub intensity: f32,
    /// Wind, simulation units per second.
    pub wind: Vec3,
    /// The batch bound.
    pub max_batch: Option<u64>,
}

/// The surface grid's changing state.
#[derive(Debug, Clone, PartialEq)]
pub struct SurfaceState {
    /// Values per cell (`resolution³`).
    pub values: Vec<f32>,
    /// Frames since something last landed.
    pub idle_frames: u32,
    /// Whether something landed in the current frame.
    pub landed: bool,
}

/// A [`WeatherSimulation`]'s state between frames (see the module notes).
#[derive(Debug, Clone, PartialEq)]
pub struct SimulationState {
    /// The solver's particles and static mass.
    pub solver: SolverState,
    /// The emitter.
    pub emitter: EmitterState,
    /// The wetness or snow-cover grid, for effects that have one.
    pub surface: Option<SurfaceState>,
    /// Each particle's position at the end of the previous frame.
    pub prev: Vec<Vec3>,
    /// The next frame's index.
    pub frame_index: u32,
    /// Totals so far.
    pub totals: SimulationTotals,
}

fn setup(problem: String) -> SimulationError {
    SimulationError::Setup(format!("checkpoint state: {problem}"))
}

impl WeatherSimulation {
    /// The state to checkpoint after a frame (read back first when the frames run on the GPU,
    /// which keeps no SVD warm start: the state's is the identity there).
    pub fn state(&mut self) -> Result<SimulationState, SimulationError> {
        #[cfg(feature = "gpu")]
        if let Some(gpu) = &self.gpu {
            self.prev = gpu.read_into(&mut self.solver)?;
        }
        #[cfg(feature = "gpu")]
        self.read_wetness_from_gpu()?;
        let (carry, rng) = self.emitter.state();
        Ok(SimulationState {
            solver: self.solver.state(),
            emitter: EmitterState {
                carry,
                rng,
                intensity: self.emitter.intensity,
                wind: self.emitter.wind,
                max_batch: self.emitter.max_batch.map(|b| b as u64),
            },
            surface: self.wetness.as_ref().map(|w| {
                let (values, idle_frames, landed) = w.state();
                SurfaceState { values: values.to_vec(), idle_frames, landed }
            }),
            prev: self.prev.clone(),
            frame_index: self.frame_index,
            totals: self.totals,
        })
    }

    /// Continues from `state`, taken from a simulation built from the same inputs, before
    /// its first frame (or any frame: everything that changes is replaced). Call it before
    /// [`use_gpu`](Self::use_gpu), which uploads the particles. On an error the simulation
    /// may be partly restored and must not be stepped.
    pub fn restore(&mut self, state: SimulationState) -> Result<(), SimulationError> {
        let SimulationState { solver, emitter, surface, prev, frame_index, totals } = state;
        if prev.len() != solver.len() {
            return Err(setup(format!("{} previous positions for {} particles", prev.len(), solver.len())));
        }
        if frame_index > self.preset.frames {
            return Err(setup(format!("frame {frame_index} is past the run's {} frames", self.preset.frames)));
        }
        match (&mut self.wetness, surface) {
            (Some(grid), Some(s)) => grid.restore_state(s.values, s.idle_frames, s.landed).map_err(setup)?,
            (None, None) => {}
            (Some(_), None) => return Err(setup("the effect has a surface grid, the checkpoint none".into())),
            (None, Some(_)) => return Err(setup("the checkpoint has a surface grid, the effect none".into())),
        }
        self.solver.restore(solver)?;
        self.emitter.restore_state(emitter.carry, emitter.rng).map_err(setup)?;
        self.emitter.intensity = emitter.intensity;
        self.emitter.wind = emitter.wind;
        self.emitter.max_batch = emitter.max_batch.map(|b| usize::try_from(b).unwrap_or(usize::MAX));
        self.prev = prev;
        self.frame_index = frame_index;
        self.totals = totals;
        Ok(())
    }
}
