//! The two networks and their inputs: [`NeuralDynamics`] holds one [`ParticleNetwork`] for
//! active (moving) particles and one for collided (landed) ones, as the authors' code does
//! (`GaussianMatrices(mode='full')` and `mode='appearance'`).
//!
//! **Inputs** of one particle, in this order (widths for the default [`DynamicsConfig`]):
//!
//! | part | active | collided | what |
//! |---|---|---|---|
//! | σ̃ | 1 | 1 | opacity logit of the previous state |
//! | s̃ | 3 | 3 | log-scale of the previous state, **in simulation-box units** |
//! | c | 3 | 3 | colour of the previous state (unclamped) |
//! | q | 4 | 4 | rotation of the previous state, (w, x, y, z) |
//! | γ_t(t) | 12 | 12 | time embedding of the frame index |
//! | γ_x | 12 | 12 | Fourier features of the position (previous refined position; collided: the simulated one), box units × `position_scale` |
//! | γ_v | 12 | — | Fourier features of the previous velocity, box units **per second** × `velocity_scale` |
//!
//! 47 and 35 values, the authors' widths. **Where we differ from the authors' code, and
//! why:** they embed world-space positions and per-frame world displacements, so the
//! features' bandwidth depends on the capture's arbitrary scale (and per-frame velocities of
//! a few thousandths give sin ≈ 0, cos ≈ 1: no information). We embed in the simulation box,
//! which every scene is normalised into, with stated input scales (positions ×10: about the
//! span, in radians, of the authors' features on their ~10-unit Mip-NeRF 360 scenes;
//! velocities per second ×1). The log-scale input is in box units for the same reason.

use glam::{Quat, Vec3};
use serde::{Deserialize, Serialize};

use super::embedding::{FourierEmbedding, time_embedding};
use super::mlp::Mlp;
use crate::rng::SplitMix64;

/// Network sizes and the ablation switches of the paper.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DynamicsConfig {
    /// Hidden width of both backbone layers (authors and supplement: 128).
    pub hidden: usize,
    /// Width of γ_x, a multiple of 6 (authors' code: 12, the default; supplement: 24).
    pub position_embedding: usize,
    /// Width of γ_v, a multiple of 6 (12; supplement 24).
    pub velocity_embedding: usize,
    /// Width of γ_t, even (12; supplement 24).
    pub time_embedding: usize,
    /// Box-unit positions are multiplied by this before γ_x.
    pub position_scale: f32,
    /// Box-unit-per-second velocities are multiplied by this before γ_v.
    pub velocity_scale: f32,
    /// The active network predicts Δv and ω and sees γ_v (physics guidance). False is the
    /// paper's *w/o PG* ablation: trajectories fixed to the simulation, appearance only.
    pub motion: bool,
    /// ω is applied. False is the *fixed rotation* ablation.
    pub rotation: bool,
    /// One learned appearance per class instead of per-particle recurrent deltas: the
    /// *fixed appearance* ablation.
    pub shared_appearance: bool,
}

impl Default for DynamicsConfig {
    /// The authors' code: 128 hidden, 12-wide embeddings, every head on.
    fn default() -> Self {
        Self {
            hidden: 128,
            position_embedding: 12,
            velocity_embedding: 12,
            time_embedding: 12,
            position_scale: 10.0,
            velocity_scale: 1.0,
            motion: true,
            rotation: true,
            shared_appearance: false,
        }
    }
}

impl DynamicsConfig {
    /// The supplement's variant: 24-wide embeddings.
    pub fn supplement() -> Self {
        Self { position_embedding: 24, velocity_embedding: 24, time_embedding: 24, ..Self::default() }
    }

    /// Input width of a network: 11 state values plus the embeddings.
    pub fn input_width(&self, class: ParticleClass) -> usize {
        let velocity = if class == ParticleClass::Active && self.motion { self.velocity_embedding } else { 0 };
        STATE_INPUTS + self.time_embedding + self.position_embedding + velocity
    }
}

/// σ̃ (1), s̃ (3), c (3), q (4).
pub const STATE_INPUTS: usize = 11;

/// Which network.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum ParticleClass {
    /// Moving particles: appearance and motion.
    Active,
    /// Collided particles (landed on a surface): appearance only.
    Collided,
}

impl ParticleClass {
    /// Lower-case name.
    pub fn label(self) -> &'static str {
        match self {
            ParticleClass::Active => "active",
            ParticleClass::Collided => "collided",
        }
    }
}

/// One particle's network inputs before embedding.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ParticleInput {
    /// σ̃.
    pub opacity_logit: f32,
    /// s̃ in box units.
    pub log_scale: Vec3,
    /// c.
    pub color: Vec3,
    /// q.
    pub rotation: Quat,
    /// Position, box units.
    pub position: Vec3,
    /// Velocity, box units per second (active only).
    pub velocity: Vec3,
}

/// ∂L/∂ of a [`ParticleInput`] (the rotation as (w, x, y, z) components in glam order x, y, z, w).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ParticleInputGrad {
    /// ∂σ̃.
    pub opacity_logit: f32,
    /// ∂s̃.
    pub log_scale: Vec3,
    /// ∂c.
    pub color: Vec3,
    /// ∂q, (x, y, z, w).
    pub rotation: glam::Vec4,
    /// ∂position (box).
    pub position: Vec3,
    /// ∂velocity (box per second).
    pub velocity: Vec3,
}

/// One class's network and its embeddings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ParticleNetwork {
    /// Backbone and heads.
    pub mlp: Mlp,
    /// γ_x.
    pub position: FourierEmbedding,
    /// γ_v (active with motion only).
    pub velocity: Option<FourierEmbedding>,
    /// Width of γ_t.
    pub time_width: usize,
}

impl ParticleNetwork {
    /// A freshly initialised network for `class`.
    pub fn new(config: &DynamicsConfig, class: ParticleClass, rng: &mut SplitMix64) -> Self {
        let motion = class == ParticleClass::Active && config.motion;
        let position = FourierEmbedding::new(config.position_embedding, config.position_scale, rng);
        let velocity = motion.then(|| FourierEmbedding::new(config.velocity_embedding, config.velocity_scale, rng));
        let mlp = Mlp::new(config.input_width(class), config.hidden, motion, rng);
        Self { mlp, position, velocity, time_width: config.time_embedding }
    }

    /// Input width.
    pub fn input_width(&self) -> usize {
        STATE_INPUTS + self.time_width + self.position.width() + self.velocity.as_ref().map_or(0, |v| v.width())
    }

    /// Writes the input row of one particle at frame `t`.
    pub fn encode(&self, input: &ParticleInput, t: u32, row: &mut [f32]) {
        row[0] = input.opacity_logit;
        row[1..4].copy_from_slice(&input.log_scale.to_array());
        row[4..7].copy_from_slice(&input.color.to_array());
        let q = input.rotation;
        row[7..11].copy_from_slice(&[q.w, q.x, q.y, q.z]);
        let mut k = STATE_INPUTS;
        time_embedding(t, self.time_width, &mut row[k..k + self.time_width]);
        k += self.time_width;
        let w = self.position.width();
        self.position.encode(input.position, &mut row[k..k + w]);
        k += w;
        if let Some(v) = &self.velocity {
            v.encode(input.velocity, &mut row[k..k + v.width()]);
        }
    }

    /// The input rows of `inputs` at frame `t` (`inputs.len() × input_width()`, row-major).
    pub fn encode_rows(&self, inputs: &[ParticleInput], t: u32) -> Vec<f32> {
        use rayon::prelude::*;
        let width = self.input_width();
        let mut rows = vec![0.0f32; inputs.len() * width];
        rows.par_chunks_mut(width.max(1)).zip(inputs).for_each(|(row, input)| self.encode(input, t, row));
        rows
    }

    /// ∂L/∂input from ∂L/∂row (the time embedding has no gradient).
    pub fn encode_backward(&self, input: &ParticleInput, d_row: &[f32]) -> ParticleInputGrad {
        let mut g = ParticleInputGrad {
            opacity_logit: d_row[0],
            log_scale: Vec3::from_slice(&d_row[1..4]),
            color: Vec3::from_slice(&d_row[4..7]),
            rotation: glam::Vec4::new(d_row[8], d_row[9], d_row[10], d_row[7]),
            ..ParticleInputGrad::default()
        };
        let mut k = STATE_INPUTS + self.time_width;
        let w = self.position.width();
        g.position = self.position.backward(input.position, &d_row[k..k + w]);
        k += w;
        if let Some(v) = &self.velocity {
            g.velocity = v.backward(input.velocity, &d_row[k..k + v.width()]);
        }
        g
    }
}

/// A learned appearance shared by every particle of a class (the *fixed appearance*
/// ablation): Δσ̃, Δs̃, Δc added once, not per step.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SharedAppearance {
    /// The 7 deltas: Δσ̃, Δs̃ (3), Δc (3).
    pub delta: [f32; 7],
}

/// Both networks.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NeuralDynamics {
    /// Sizes and switches.
    pub config: DynamicsConfig,
    /// The active particles' network.
    pub active: ParticleNetwork,
    /// The collided particles' network.
    pub collided: ParticleNetwork,
    /// Shared appearances (active, collided) with `config.shared_appearance`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub shared: Option<[SharedAppearance; 2]>,
}

impl NeuralDynamics {
    /// Freshly initialised networks (zero heads: the physics exactly) from `seed`.
    pub fn new(config: DynamicsConfig, seed: u64) -> Self {
        let mut rng = SplitMix64::new(seed);
        let active = ParticleNetwork::new(&config, ParticleClass::Active, &mut rng);
        let collided = ParticleNetwork::new(&config, ParticleClass::Collided, &mut rng);
        let shared = config.shared_appearance.then(|| [SharedAppearance::default(), SharedAppearance::default()]);
        Self { config, active, collided, shared }
    }

    /// The network of `class`.
    pub fn network(&self, class: ParticleClass) -> &ParticleNetwork {
        match class {
            ParticleClass::Active => &self.active,
            ParticleClass::Collided => &self.collided,
        }
    }

    /// Every trainable tensor in a fixed order: active MLP, collided MLP, shared appearances.
    pub fn tensors(&self) -> Vec<&[f32]> {
        let mut out = self.active.mlp.tensors();
        out.extend(self.collided.mlp.tensors());
        if let Some(s) = &self.shared {
            out.extend(s.iter().map(|a| a.delta.as_slice()));
        }
        out
    }

    /// Every trainable tensor, mutable, in the order of [`NeuralDynamics::tensors`].
    pub fn tensors_mut(&mut self) -> Vec<&mut [f32]> {
        let mut out = self.active.mlp.tensors_mut();
        out.extend(self.collided.mlp.tensors_mut());
        if let Some(s) = &mut self.shared {
            out.extend(s.iter_mut().map(|a| a.delta.as_mut_slice()));
        }
        out
    }

    /// Trainable parameters in total.
    pub fn parameter_count(&self) -> usize {
        self.tensors().iter().map(|t| t.len()).sum()
    }

    /// Zero gradients with this model's shapes.
    pub fn zero_grad(&self) -> DynamicsGrad {
        DynamicsGrad {
            active: self.active.mlp.zeros_like(),
            collided: self.collided.mlp.zeros_like(),
            shared: self.shared.as_ref().map(|_| [SharedAppearance::default(), SharedAppearance::default()]),
        }
    }
}

/// Gradients of every trainable tensor of a [`NeuralDynamics`].
#[derive(Debug, Clone, PartialEq)]
pub struct DynamicsGrad {
    /// Active MLP.
    pub active: Mlp,
    /// Collided MLP.
    pub collided: Mlp,
    /// Shared appearances.
    pub shared: Option<[SharedAppearance; 2]>,
}

impl DynamicsGrad {
    /// The tensors in the order of [`NeuralDynamics::tensors`].
    pub fn tensors(&self) -> Vec<&[f32]> {
        let mut out = self.active.tensors();
        out.extend(self.collided.tensors());
        if let Some(s) = &self.shared {
            out.extend(s.iter().map(|a| a.delta.as_slice()));
        }
        out
    }

    /// Adds `other` into `self`.
    pub fn add(&mut self, other: &DynamicsGrad) {
        self.active.add(&other.active);
        self.collided.add(&other.collided);
        if let (Some(a), Some(b)) = (self.shared.as_mut(), other.shared.as_ref()) {
            for (x, y) in a.iter_mut().zip(b) {
                x.delta.iter_mut().zip(&y.delta).for_each(|(p, q)| *p += q);
            }
        }
    }

    /// The MLP gradient of `class`, mutable.
    pub fn mlp_mut(&mut self, class: ParticleClass) -> &mut Mlp {
        match class {
            ParticleClass::Active => &mut self.active,
            ParticleClass::Collided => &mut self.collided,
        }
    }
}
