//! Playing baked networks over a simulated run: a stage after the simulation step, fed the
//! same [`FrameComposer`] the physics-only frames come from.
//!
//! As the paper renders, the recurrence runs from the first frame over the whole run: each
//! particle starts from the preset's appearance when it appears (emitted, or collided) and
//! is stepped by its class's network every later frame it is seen in. Call
//! [`BakedPlayback::advance`] after every [`FrameComposer::push`], then draw with
//! [`BakedPlayback::weather_gaussians`]. With untrained (zero-head) networks the result
//! equals [`FrameComposer::weather_gaussians`] bit for bit.

use glam::Vec3;

use super::draw::{FrameStates, draw_weather, match_ids};
#[cfg(feature = "gpu")]
use super::mlp::Activations;
use super::model::NeuralDynamics;
use super::recurrence::{ActiveState, AppearanceDelta, CollidedState, Forward, Recurrence};
use crate::effects::compose::FrameComposer;
use crate::effects::look::encode_splats;
use crate::scene::frame::SimFrame;
use crate::splat::GaussianCloud;

/// A baked effect being played frame by frame.
#[derive(Debug, Clone)]
pub struct BakedPlayback {
    dynamics: NeuralDynamics,
    recurrence: Recurrence,
    /// Frame of the states (None before the first advance).
    frame: Option<u32>,
    ids: Vec<u32>,
    active: Vec<ActiveState>,
    collided: Vec<CollidedState>,
    /// The networks' inference on the GPU ([`BakedPlayback::use_gpu`]).
    #[cfg(feature = "gpu")]
    gpu: Option<std::sync::Arc<GpuNets>>,
}

/// Both networks on the GPU (encoder and MLP), and the last error that sent a forward pass
/// back to the CPU.
#[cfg(feature = "gpu")]
struct GpuNets {
    active: super::gpu_encode::GpuNetwork,
    collided: super::gpu_encode::GpuNetwork,
    error: std::sync::Mutex<Option<String>>,
}

#[cfg(feature = "gpu")]
impl std::fmt::Debug for GpuNets {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("GpuNets")
    }
}

#[cfg(feature = "gpu")]
impl GpuNets {
    /// `net`'s inputs encoded and run on the GPU, as `Mlp::forward` gives it (no hidden
    /// activations or input rows kept); the CPU's when the GPU fails.
    fn forward(
        &self,
        gpu: &super::gpu_encode::GpuNetwork,
        cpu: &super::model::ParticleNetwork,
        inputs: &[super::model::ParticleInput],
        t: u32,
    ) -> Activations {
        match gpu.forward_inputs(inputs, t) {
            Ok(out) => Activations {
                rows: inputs.len(),
                appearance: out.appearance,
                motion: if cpu.mlp.motion_head.is_some() { out.motion } else { Vec::new() },
                ..Activations::default()
            },
            Err(e) => {
                if let Ok(mut slot) = self.error.lock() {
                    *slot = Some(e.to_string());
                }
                cpu.mlp.forward(cpu.encode_rows(inputs, t), inputs.len())
            }
        }
    }
}

impl BakedPlayback {
    /// Plays `dynamics` over the frames `composer` is fed (its preset, its clone key) in the
    /// box `frame`.
    pub fn new(dynamics: NeuralDynamics, composer: &FrameComposer, frame: SimFrame) -> Self {
        let preset = composer.preset();
        Self {
            dynamics,
            recurrence: Recurrence::for_preset(preset, frame),
            frame: None,
            ids: Vec::new(),
            active: Vec::new(),
            collided: Vec::new(),
            #[cfg(feature = "gpu")]
            gpu: None,
        }
    }

    /// Runs both networks on the GPU of `context` from the next frame on: the input rows
    /// (embeddings included) are built there and fed to the MLP kernel (the recurrence stays
    /// on the CPU).
    #[cfg(feature = "gpu")]
    pub fn use_gpu(
        &mut self,
        context: std::sync::Arc<crate::sim::gpu::GpuContext>,
    ) -> Result<(), crate::sim::gpu::GpuError> {
        let active = super::gpu_encode::GpuNetwork::new(context.clone(), &self.dynamics.active)?;
        let collided = super::gpu_encode::GpuNetwork::new(context, &self.dynamics.collided)?;
        self.gpu = Some(std::sync::Arc::new(GpuNets { active, collided, error: std::sync::Mutex::new(None) }));
        Ok(())
    }

    /// The last GPU error that made a frame's inference fall back to the CPU, if any.
    #[cfg(feature = "gpu")]
    pub fn gpu_error(&self) -> Option<String> {
        self.gpu.as_ref().and_then(|g| g.error.lock().ok().and_then(|e| e.clone()))
    }

    /// The networks.
    pub fn dynamics(&self) -> &NeuralDynamics {
        &self.dynamics
    }

    /// The recurrence's bases and box frame.
    pub fn recurrence(&self) -> &Recurrence {
        &self.recurrence
    }

    /// Steps every particle to the composer's current frame.
    pub fn advance(&mut self, composer: &FrameComposer) {
        let t = composer.frame();
        let continuing = self.frame.is_some_and(|f| f + 1 == t);
        let frame_active = composer.active();
        let now_ids: Vec<u32> = frame_active.iter().map(|p| p.id).collect();
        let previous = if continuing { match_ids(&self.ids, &now_ids) } else { vec![None; now_ids.len()] };
        // Particles seen last frame are stepped; new ones start fresh.
        let mut stepped_at = Vec::new();
        let mut prev = Vec::new();
        let mut sim = Vec::new();
        for (k, (p, m)) in frame_active.iter().zip(&previous).enumerate() {
            if let Some(j) = *m {
                stepped_at.push(k);
                prev.push(self.active[j]);
                sim.push((p.position, p.rotation));
            }
        }
        let tape = self.with_forward(true, |forward| {
            self.recurrence.step_active_with(&self.dynamics, t, prev, &sim, false, forward)
        });
        let mut next: Vec<ActiveState> =
            frame_active.iter().map(|p| ActiveState::fresh(p.position, p.rotation, Vec3::ZERO)).collect();
        for (k, s) in stepped_at.into_iter().zip(tape.next) {
            next[k] = s;
        }
        self.ids = now_ids;
        self.active = next;

        let drawn = composer.collided();
        let old = if continuing { self.collided.len().min(drawn.len()) } else { 0 };
        let prev: Vec<CollidedState> = self.collided.drain(..).take(old).collect();
        let mut collided = self
            .with_forward(false, |forward| self.recurrence.step_collided_with(&self.dynamics, t, prev, false, forward))
            .next;
        collided.extend(drawn[old..].iter().map(|s| CollidedState {
            position: s.position,
            rotation: s.rotation,
            delta: AppearanceDelta::default(),
        }));
        self.collided = collided;
        self.frame = Some(t);
    }

    /// Calls `step` with the active (or collided) network's forward pass: on the GPU from
    /// the raw inputs after [`use_gpu`](Self::use_gpu), else on the CPU.
    fn with_forward<T>(&self, active: bool, step: impl FnOnce(Forward<'_>) -> T) -> T {
        let net = if active { &self.dynamics.active } else { &self.dynamics.collided };
        #[cfg(feature = "gpu")]
        if let Some(g) = &self.gpu {
            let gpu = if active { &g.active } else { &g.collided };
            let forward = |inputs: &[super::model::ParticleInput], t: u32| g.forward(gpu, net, inputs, t);
            return step(Forward::Inputs(&forward));
        }
        let cpu = |rows, n| net.mlp.forward(rows, n);
        step(Forward::Rows(&cpu))
    }

    /// Drops the `n` oldest collided particles (endless mode, in step with
    /// [`FrameComposer::drop_oldest_collided`]).
    pub fn drop_oldest_collided(&mut self, n: usize) {
        let n = n.min(self.collided.len());
        self.collided.drain(..n);
    }

    /// The baked weather Gaussians of the current frame: the composer's Gaussians, in its
    /// drawing order, refined by the networks' states.
    pub fn weather_gaussians(&self, composer: &FrameComposer) -> GaussianCloud {
        let physics = composer.particles();
        let sources = physics.sources();
        let states = FrameStates { physics, active: &self.active, collided: &self.collided };
        let splats = draw_weather(&self.recurrence, &self.dynamics, &states, &sources);
        let n = splats.len();
        encode_splats(splats, n)
    }

    /// Mean distance between the drawn and the simulated positions of the active particles
    /// this frame, scene units, and how many there are (the paper's Avg. Drift, Eq. 9, for
    /// one frame).
    pub fn drift(&self) -> (f64, usize) {
        let n = self.active.len();
        if n == 0 {
            return (0.0, 0);
        }
        let total: f64 =
            self.active.iter().map(|s| f64::from(self.recurrence.frame.vector_to_scene(s.offset).length())).sum();
        (total / n as f64, n)
    }

    /// The rotation corrections are all the identity and the appearance deltas zero (an
    /// untrained or motion-free bake).
    pub fn is_physics(&self) -> bool {
        self.active
            .iter()
            .all(|s| s.offset == Vec3::ZERO && s.spin == glam::Vec4::W && s.delta == AppearanceDelta::default())
            && self.collided.iter().all(|s| s.delta == AppearanceDelta::default())
    }

    /// The state of active particle `k` of the current frame (tests and reports).
    pub fn active_state(&self, k: usize) -> Option<&ActiveState> {
        self.active.get(k)
    }
}
