//! The recurrent update of the weather particles, one frame at a time, and its backward pass
//! (the authors' `GaussianMatrices.forward` and the clip loop of `optimize.py`).
//!
//! **Active particles** (present at t − 1 and t), with the network output
//! h = MLP(input(state_{t−1}, t)) = (Δσ̃, Δs̃, Δc, Δv, ω):
//!
//! ```text
//! v_t    = v^sim_t + Δv·dt                 v^sim_t = p^sim_t − p^sim_{t−1}   (box units per frame)
//! x_t    = x_{t−1} + v_t                   kept as the offset d_t = x_t − p^sim_t = d_{t−1} + Δv·dt
//! q_t    = normalize(dq(ω) ⊗ q'_{t−1}) ⊗ q^sim_t     (q' the correction of the simulated rotation)
//! σ̃_t = σ̃_{t−1} + Δσ̃,  s̃_t = s̃_{t−1} + Δs̃,  c_t = c_{t−1} + Δc
//! drawn: σ = sigmoid(σ̃_t), S = exp(s̃_t), C = clamp(c_t, 0, 1)
//! ```
//!
//! This is the authors' recurrence (their v_t = v^sim_t + Δv, x_t = x_{t−1} + v_t,
//! q_t = normalize(dq ⊗ q_{t−1})) with three stated choices: Δv is a velocity in box units
//! **per second** (× dt = one frame), so one Adam step moves a flake by a fraction of its own
//! per-frame motion rather than several times it; the position is kept as an offset from the
//! simulation (the same numbers, and an untrained network gives exactly p^sim); and ω
//! corrects the simulated rotation instead of replacing it (identical to theirs when the
//! simulation does not rotate particles, as theirs does not). Appearance is kept as
//! accumulated deltas on top of the Gaussian the physics draws for the particle this frame
//! ([`crate::effects::look`]: preset look, warm-up, per-particle variation): σ̃ is that
//! opacity's logit plus the summed Δσ̃, s̃ its log-scale plus the summed Δs̃, c its colour
//! plus the summed Δc ([`Recurrence::draw`]). A zero delta draws the physics' value itself, so
//! an untrained bake reproduces the physics-only frames bit for bit. The networks' inputs
//! see the preset's appearance plus the deltas.
//!
//! **Collided particles** keep their snapped position and rotation; only the appearance
//! deltas apply (network input: the simulated position).
//!
//! A particle first seen at t starts from the preset appearance with zero offset and zero
//! velocity (the authors give new ids zero velocity); the network steps it from t + 1 on.
//!
//! **Regularisers** of one step (means over the particles stepped, box units):
//! `L_xyz = ⟨‖d_t‖²⟩`, `L_vel = ⟨‖Δv‖²⟩` (per second), `L_rot = ⟨‖q^sim_t − q_t‖²⟩`,
//! `L_σ = ⟨Δσ̃²⟩`, `L_S = ⟨‖Δs̃‖²⟩`, `L_C = ⟨‖Δc‖²⟩` (per class): penalties on each
//! step's change, as the authors' code has them, not on the distance from the start.
//!
//! **Backward.** Given ∂L/∂(drawn parameters) of each particle (from the rasteriser), the
//! chain above is reversed to ∂L/∂h and through the MLP to its weights. With
//! `through_time`, ∂L/∂state_{t−1} is returned too (offset, velocity, rotation correction and
//! appearance, including the paths through the network's inputs), so clips can be
//! differentiated end to end; without it each frame's gradient stops at its own step (the
//! authors' `.detach()` between frames).

use glam::{Quat, Vec3, Vec4};
use rayon::prelude::*;

use super::mlp::{APPEARANCE_OUTPUTS, Activations, MOTION_OUTPUTS};
use super::model::{NeuralDynamics, ParticleInput, ParticleInputGrad};
use super::quat;
use crate::effects::EffectPreset;
use crate::effects::collision::collided_gaussian;
use crate::effects::look::WeatherSplat;
use crate::scene::frame::SimFrame;
use crate::splat::{logit, sigmoid};

/// How a step runs its network: what [`super::mlp::Mlp::forward`] computes, on the CPU or
/// elsewhere.
#[derive(Clone, Copy)]
pub enum Forward<'a> {
    /// Over the rows the step encodes on the CPU (`rows × inputs`, and the row count).
    Rows(&'a (dyn Fn(Vec<f32>, usize) -> Activations + Sync)),
    /// From the particles' raw inputs at frame `t`, encoded where the network runs (the GPU
    /// encoder, `dynamics::gpu_encode`).
    Inputs(&'a (dyn Fn(&[ParticleInput], u32) -> Activations + Sync)),
}

impl Forward<'_> {
    /// The network's activations for `inputs` at frame `t`, encoding them first for `Rows`.
    fn run(self, net: &super::model::ParticleNetwork, inputs: &[ParticleInput], t: u32) -> Activations {
        match self {
            Forward::Rows(forward) => forward(net.encode_rows(inputs, t), inputs.len()),
            Forward::Inputs(forward) => forward(inputs, t),
        }
    }
}

/// The preset's look of one class, before any delta.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BaseAppearance {
    /// Opacity in (0, 1] (before the warm-up ramp).
    pub opacity: f32,
    /// Natural-log scale, scene units.
    pub log_scale: Vec3,
    /// Linear RGB.
    pub color: Vec3,
}

/// Accumulated appearance deltas (or their gradient).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct AppearanceDelta {
    /// Δσ̃ summed.
    pub opacity_logit: f32,
    /// Δs̃ summed.
    pub log_scale: Vec3,
    /// Δc summed.
    pub color: Vec3,
}

impl AppearanceDelta {
    fn from_row(h: &[f32]) -> Self {
        Self { opacity_logit: h[0], log_scale: Vec3::from_slice(&h[1..4]), color: Vec3::from_slice(&h[4..7]) }
    }

    fn write_row(&self, h: &mut [f32]) {
        h[0] = self.opacity_logit;
        h[1..4].copy_from_slice(&self.log_scale.to_array());
        h[4..7].copy_from_slice(&self.color.to_array());
    }

    fn add(self, o: Self) -> Self {
        Self {
            opacity_logit: self.opacity_logit + o.opacity_logit,
            log_scale: self.log_scale + o.log_scale,
            color: self.color + o.color,
        }
    }
}

/// ∂L/∂ of a drawn [`WeatherSplat`] (rotation as (x, y, z, w)).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct DrawnGrad {
    /// ∂position.
    pub position: Vec3,
    /// ∂log-scale.
    pub log_scale: Vec3,
    /// ∂rotation.
    pub rotation: Vec4,
    /// ∂opacity.
    pub opacity: f32,
    /// ∂colour.
    pub color: Vec3,
}

impl std::ops::AddAssign for DrawnGrad {
    fn add_assign(&mut self, o: Self) {
        self.position += o.position;
        self.log_scale += o.log_scale;
        self.rotation += o.rotation;
        self.opacity += o.opacity;
        self.color += o.color;
    }
}

/// One active particle between frames.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ActiveState {
    /// p^sim of the state's frame, scene space.
    pub sim_position: Vec3,
    /// q^sim of the state's frame.
    pub sim_rotation: Quat,
    /// d = x − p^sim, box units.
    pub offset: Vec3,
    /// v, box units per frame.
    pub velocity: Vec3,
    /// q', the correction of the simulated rotation, (x, y, z, w).
    pub spin: Vec4,
    /// Appearance deltas.
    pub delta: AppearanceDelta,
}

impl ActiveState {
    /// A particle as simulated, with the preset appearance: at birth (zero velocity) or at a
    /// training clip's start (the simulated velocity).
    pub fn fresh(sim_position: Vec3, sim_rotation: Quat, velocity: Vec3) -> Self {
        Self {
            sim_position,
            sim_rotation,
            offset: Vec3::ZERO,
            velocity,
            spin: Vec4::W,
            delta: AppearanceDelta::default(),
        }
    }
}

/// ∂L/∂ of an [`ActiveState`].
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ActiveStateGrad {
    /// ∂offset.
    pub offset: Vec3,
    /// ∂velocity.
    pub velocity: Vec3,
    /// ∂spin.
    pub spin: Vec4,
    /// ∂deltas.
    pub delta: AppearanceDelta,
}

/// One collided particle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CollidedState {
    /// Snapped position, scene space.
    pub position: Vec3,
    /// Orientation (the surface frame for flattened sand, else the identity).
    pub rotation: Quat,
    /// Appearance deltas.
    pub delta: AppearanceDelta,
}

/// Everything per run besides the networks.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Recurrence {
    /// Scene ↔ box.
    pub frame: SimFrame,
    /// Seconds per frame.
    pub frame_dt: f32,
    /// Active particles' preset look.
    pub active: BaseAppearance,
    /// Collided particles' preset look.
    pub collided: BaseAppearance,
}

/// The active-particle step of one frame, kept for its backward pass.
#[derive(Debug, Clone, Default)]
pub struct ActiveTape {
    /// Frame index t.
    pub frame: u32,
    /// The states at t − 1.
    pub prev: Vec<ActiveState>,
    /// The states at t.
    pub next: Vec<ActiveState>,
    inputs: Vec<ParticleInput>,
    acts: Option<Activations>,
}

/// The collided-particle step of one frame.
#[derive(Debug, Clone, Default)]
pub struct CollidedTape {
    /// Frame index t.
    pub frame: u32,
    /// The states at t − 1.
    pub prev: Vec<CollidedState>,
    /// The states at t.
    pub next: Vec<CollidedState>,
    inputs: Vec<ParticleInput>,
    acts: Option<Activations>,
}

/// Unweighted regulariser values of one step (means; 0 for an empty class).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct StepLosses {
    /// L_xyz.
    pub position: f64,
    /// L_vel.
    pub velocity: f64,
    /// L_rot.
    pub rotation: f64,
    /// L_σ, L_S, L_C of the class.
    pub opacity: f64,
    /// L_S.
    pub scale: f64,
    /// L_C.
    pub color: f64,
}

/// Weights on each regulariser's gradient (λ_i × the guidance factor ÷ clip frames).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct StepWeights {
    /// On L_xyz.
    pub position: f32,
    /// On L_vel.
    pub velocity: f32,
    /// On L_rot.
    pub rotation: f32,
    /// On L_σ.
    pub opacity: f32,
    /// On L_S.
    pub scale: f32,
    /// On L_C.
    pub color: f32,
}

/// Opacity from a base and a logit delta; a zero delta gives the base itself (exactly).
fn opacity_of(base: f32, delta: f32) -> f32 {
    if delta == 0.0 { base } else { sigmoid(logit(base) + delta) }
}

impl Recurrence {
    /// The recurrence of `preset` in the box `frame`: the preset's appearances as bases.
    pub fn for_preset(preset: &EffectPreset, frame: SimFrame) -> Self {
        let a = &preset.appearance;
        let c = collided_gaussian(preset, Vec3::ZERO, Vec3::Y);
        Self {
            frame,
            frame_dt: preset.frame_dt,
            active: BaseAppearance { opacity: a.active.opacity, log_scale: a.active.scale.ln(), color: a.active.color },
            collided: BaseAppearance { opacity: c.opacity, log_scale: c.scale.ln(), color: c.color },
        }
    }

    /// A Gaussian as the physics draws it (`phys`, [`crate::effects::look`]) refined by a
    /// particle's state: moved by `offset` (box units), turned by `spin`, its appearance
    /// changed by `delta`. Zero offset, identity spin and zero deltas give `phys` exactly.
    pub fn draw(&self, phys: &WeatherSplat, offset: Vec3, spin: Vec4, delta: &AppearanceDelta) -> WeatherSplat {
        WeatherSplat {
            position: phys.position + self.frame.vector_to_scene(offset),
            log_scale: phys.log_scale + delta.log_scale,
            rotation: Quat::from_vec4(quat::mul(spin, Vec4::from(phys.rotation))),
            opacity: opacity_of(phys.opacity, delta.opacity_logit),
            color: (phys.color + delta.color).clamp(Vec3::ZERO, Vec3::ONE),
        }
    }

    /// ∂L/∂(offset, spin, delta) of [`Recurrence::draw`] from ∂L/∂(drawn Gaussian).
    pub fn draw_backward(
        &self,
        phys: &WeatherSplat,
        spin: Vec4,
        delta: &AppearanceDelta,
        g: &DrawnGrad,
    ) -> (Vec3, Vec4, AppearanceDelta) {
        let (dspin, _) = quat::mul_backward(spin, Vec4::from(phys.rotation), g.rotation);
        let o = sigmoid(logit(phys.opacity) + delta.opacity_logit);
        let c = phys.color + delta.color;
        let inside = Vec3::select(c.cmpge(Vec3::ZERO) & c.cmple(Vec3::ONE), Vec3::ONE, Vec3::ZERO);
        let d = AppearanceDelta {
            opacity_logit: g.opacity * o * (1.0 - o),
            log_scale: g.log_scale,
            color: g.color * inside,
        };
        (self.frame.direction_to_sim(g.position) / self.frame.scale(), dspin, d)
    }

    fn box_log_scale(&self, scene_log_scale: Vec3) -> Vec3 {
        scene_log_scale + Vec3::splat(self.frame.scale().ln())
    }

    fn active_input(&self, s: &ActiveState) -> ParticleInput {
        ParticleInput {
            opacity_logit: logit(self.active.opacity) + s.delta.opacity_logit,
            log_scale: self.box_log_scale(self.active.log_scale + s.delta.log_scale),
            color: self.active.color + s.delta.color,
            rotation: Quat::from_vec4(quat::mul(s.spin, Vec4::from(s.sim_rotation))),
            position: self.frame.to_sim(s.sim_position) + s.offset,
            velocity: s.velocity / self.frame_dt,
        }
    }

    fn collided_input(&self, s: &CollidedState) -> ParticleInput {
        ParticleInput {
            opacity_logit: logit(self.collided.opacity) + s.delta.opacity_logit,
            log_scale: self.box_log_scale(self.collided.log_scale + s.delta.log_scale),
            color: self.collided.color + s.delta.color,
            rotation: s.rotation,
            position: self.frame.to_sim(s.position),
            velocity: Vec3::ZERO,
        }
    }

    /// Steps the active particles `prev` (states at t − 1) to frame t, where the simulation
    /// has them at `sim` (position, rotation, scene space; aligned with `prev`).
    /// `keep_hidden` keeps the hidden activations for the backward pass (else they are
    /// recomputed there, trading time for memory).
    pub fn step_active(
        &self,
        dynamics: &NeuralDynamics,
        t: u32,
        prev: Vec<ActiveState>,
        sim: &[(Vec3, Quat)],
        keep_hidden: bool,
    ) -> ActiveTape {
        let cpu = |rows, n| dynamics.active.mlp.forward(rows, n);
        self.step_active_with(dynamics, t, prev, sim, keep_hidden, Forward::Rows(&cpu))
    }

    /// [`step_active`](Self::step_active) with the network's forward pass given (e.g. on the
    /// GPU; it must compute what `dynamics.active.mlp.forward` does).
    pub fn step_active_with(
        &self,
        dynamics: &NeuralDynamics,
        t: u32,
        prev: Vec<ActiveState>,
        sim: &[(Vec3, Quat)],
        keep_hidden: bool,
        forward: Forward<'_>,
    ) -> ActiveTape {
        let inputs: Vec<ParticleInput> = prev.par_iter().map(|s| self.active_input(s)).collect();
        let mut acts = forward.run(&dynamics.active, &inputs, t);
        let config = &dynamics.config;
        let next: Vec<ActiveState> = prev
            .par_iter()
            .zip(sim)
            .enumerate()
            .map(|(i, (s, &(p, q)))| {
                let app = &acts.appearance[i * APPEARANCE_OUTPUTS..(i + 1) * APPEARANCE_OUTPUTS];
                let v_sim = self.frame.vector_to_sim(p - s.sim_position);
                let mut n = ActiveState { sim_position: p, sim_rotation: q, velocity: v_sim, ..*s };
                if !config.shared_appearance {
                    n.delta = s.delta.add(AppearanceDelta::from_row(app));
                }
                if config.motion && !acts.motion.is_empty() {
                    let m = &acts.motion[i * MOTION_OUTPUTS..(i + 1) * MOTION_OUTPUTS];
                    let dv = Vec3::from_slice(&m[0..3]) * self.frame_dt;
                    n.offset = s.offset + dv;
                    n.velocity = v_sim + dv;
                    if config.rotation {
                        n.spin = quat::normalize(quat::mul(quat::from_axis_angle(Vec3::from_slice(&m[3..6])), s.spin));
                    }
                }
                n
            })
            .collect();
        if !keep_hidden {
            acts.h1 = Vec::new();
            acts.h2 = Vec::new();
        }
        ActiveTape { frame: t, prev, next, inputs, acts: Some(acts) }
    }

    /// Steps the collided particles `prev` to frame t.
    pub fn step_collided(
        &self,
        dynamics: &NeuralDynamics,
        t: u32,
        prev: Vec<CollidedState>,
        keep_hidden: bool,
    ) -> CollidedTape {
        let cpu = |rows, n| dynamics.collided.mlp.forward(rows, n);
        self.step_collided_with(dynamics, t, prev, keep_hidden, Forward::Rows(&cpu))
    }

    /// [`step_collided`](Self::step_collided) with the network's forward pass given.
    pub fn step_collided_with(
        &self,
        dynamics: &NeuralDynamics,
        t: u32,
        prev: Vec<CollidedState>,
        keep_hidden: bool,
        forward: Forward<'_>,
    ) -> CollidedTape {
        if dynamics.config.shared_appearance {
            // Nothing is predicted: the shared appearance is drawn as is.
            return CollidedTape { frame: t, next: prev.clone(), prev, inputs: Vec::new(), acts: None };
        }
        let inputs: Vec<ParticleInput> = prev.par_iter().map(|s| self.collided_input(s)).collect();
        let mut acts = forward.run(&dynamics.collided, &inputs, t);
        let next = prev
            .par_iter()
            .enumerate()
            .map(|(i, s)| {
                let app = &acts.appearance[i * APPEARANCE_OUTPUTS..(i + 1) * APPEARANCE_OUTPUTS];
                CollidedState { delta: s.delta.add(AppearanceDelta::from_row(app)), ..*s }
            })
            .collect();
        if !keep_hidden {
            acts.h1 = Vec::new();
            acts.h2 = Vec::new();
        }
        CollidedTape { frame: t, prev, next, inputs, acts: Some(acts) }
    }
}

impl ActiveTape {
    /// The regularisers of this step.
    pub fn losses(&self, dynamics: &NeuralDynamics) -> StepLosses {
        let n = self.prev.len();
        let Some(acts) = self.acts.as_ref().filter(|_| n > 0) else { return StepLosses::default() };
        let mean = |f: &(dyn Fn(usize) -> f64 + Sync)| (0..n).into_par_iter().map(f).sum::<f64>() / n as f64;
        let motion = !acts.motion.is_empty();
        let dv = |i: usize| {
            if motion { Vec3::from_slice(&acts.motion[i * MOTION_OUTPUTS..i * MOTION_OUTPUTS + 3]) } else { Vec3::ZERO }
        };
        let app = |i: usize| {
            AppearanceDelta::from_row(&acts.appearance[i * APPEARANCE_OUTPUTS..(i + 1) * APPEARANCE_OUTPUTS])
        };
        let shared = dynamics.config.shared_appearance;
        StepLosses {
            position: mean(&|i| f64::from(self.next[i].offset.length_squared())),
            velocity: mean(&|i| f64::from(dv(i).length_squared())),
            rotation: mean(&|i| {
                let n = &self.next[i];
                let q = quat::mul(n.spin, Vec4::from(n.sim_rotation));
                f64::from((q - Vec4::from(n.sim_rotation)).length_squared())
            }),
            opacity: if shared { 0.0 } else { mean(&|i| f64::from(app(i).opacity_logit.powi(2))) },
            scale: if shared { 0.0 } else { mean(&|i| f64::from(app(i).log_scale.length_squared())) },
            color: if shared { 0.0 } else { mean(&|i| f64::from(app(i).color.length_squared())) },
        }
    }

    /// Backward pass of this step: `d_next[i]` is ∂L/∂state_t of particle i (from drawing
    /// it and from later frames), `w` the regulariser weights. Returns the MLP gradient and,
    /// with `through_time`, ∂L/∂state_{t−1}.
    pub fn backward(
        &self,
        recurrence: &Recurrence,
        dynamics: &NeuralDynamics,
        d_next: &[ActiveStateGrad],
        w: &StepWeights,
        through_time: bool,
    ) -> (super::mlp::Mlp, Option<Vec<ActiveStateGrad>>) {
        let net = &dynamics.active;
        let config = &dynamics.config;
        let n = self.prev.len();
        let Some(acts) = self.acts.as_ref() else {
            return (net.mlp.zeros_like(), through_time.then(|| d_next.to_vec()));
        };
        let motion = !acts.motion.is_empty();
        let inv_n = if n > 0 { 1.0 / n as f32 } else { 0.0 };
        let dt = recurrence.frame_dt;
        let mut d_app = vec![0.0f32; n * APPEARANCE_OUTPUTS];
        let mut d_motion = vec![0.0f32; if motion { n * MOTION_OUTPUTS } else { 0 }];
        // Per particle: ∂h and the direct part of ∂state_{t−1}.
        let motion_rows: Vec<Option<&mut [f32]>> = if motion {
            d_motion.chunks_mut(MOTION_OUTPUTS).map(Some).collect()
        } else {
            (0..n).map(|_| None).collect()
        };
        let direct: Vec<ActiveStateGrad> = d_app
            .par_chunks_mut(APPEARANCE_OUTPUTS)
            .zip(motion_rows.into_par_iter())
            .enumerate()
            .map(|(i, (da, dm))| {
                let (s, nx) = (&self.prev[i], &self.next[i]);
                let mut g = d_next[i];
                // L_xyz on d_t, L_rot on the drawn rotation.
                g.offset += nx.offset * (2.0 * w.position * inv_n);
                let q_t = quat::mul(nx.spin, Vec4::from(nx.sim_rotation));
                let dq_t = (q_t - Vec4::from(nx.sim_rotation)) * (2.0 * w.rotation * inv_n);
                g.spin += quat::mul_backward(nx.spin, Vec4::from(nx.sim_rotation), dq_t).0;
                let mut prev_g = ActiveStateGrad::default();
                if !config.shared_appearance {
                    let h = AppearanceDelta::from_row(
                        &acts.appearance[i * APPEARANCE_OUTPUTS..(i + 1) * APPEARANCE_OUTPUTS],
                    );
                    let reg = AppearanceDelta {
                        opacity_logit: h.opacity_logit * 2.0 * w.opacity * inv_n,
                        log_scale: h.log_scale * (2.0 * w.scale * inv_n),
                        color: h.color * (2.0 * w.color * inv_n),
                    };
                    g.delta.add(reg).write_row(da);
                    prev_g.delta = g.delta;
                }
                if let Some(dm) = dm {
                    let m = &acts.motion[i * MOTION_OUTPUTS..(i + 1) * MOTION_OUTPUTS];
                    let dv = Vec3::from_slice(&m[0..3]);
                    // d_t = d_{t−1} + Δv·dt and v_t = v^sim + Δv·dt.
                    let d_dv = (g.offset + g.velocity) * dt + dv * (2.0 * w.velocity * inv_n);
                    dm[0..3].copy_from_slice(&d_dv.to_array());
                    prev_g.offset = g.offset;
                    if config.rotation {
                        let omega = Vec3::from_slice(&m[3..6]);
                        let dqw = quat::from_axis_angle(omega);
                        let u = quat::mul(dqw, s.spin);
                        let du = quat::normalize_backward(u, g.spin);
                        let (d_dq, d_spin_prev) = quat::mul_backward(dqw, s.spin, du);
                        dm[3..6].copy_from_slice(&quat::from_axis_angle_backward(omega, d_dq).to_array());
                        prev_g.spin = d_spin_prev;
                    } else {
                        prev_g.spin = g.spin;
                    }
                } else {
                    prev_g.offset = g.offset;
                    prev_g.spin = g.spin;
                }
                prev_g
            })
            .collect();
        let recomputed;
        let acts = if acts.h1.is_empty() && n > 0 {
            recomputed = net.mlp.forward(acts.input.clone(), n);
            &recomputed
        } else {
            acts
        };
        let (grad, d_rows) = net.mlp.backward(acts, &d_app, &d_motion, through_time);
        let prev = d_rows.map(|rows| {
            let width = net.input_width();
            direct
                .par_iter()
                .enumerate()
                .map(|(i, pg)| {
                    let s = &self.prev[i];
                    let gi: ParticleInputGrad = net.encode_backward(&self.inputs[i], &rows[i * width..(i + 1) * width]);
                    let mut out = *pg;
                    out.delta.opacity_logit += gi.opacity_logit;
                    out.delta.log_scale += gi.log_scale;
                    out.delta.color += gi.color;
                    // input q = spin ⊗ q^sim (glam order x, y, z, w).
                    out.spin += quat::mul_backward(s.spin, Vec4::from(s.sim_rotation), gi.rotation).0;
                    // input position = to_sim(p^sim) + offset; velocity = v / dt.
                    out.offset += gi.position;
                    out.velocity += gi.velocity / dt;
                    out
                })
                .collect()
        });
        (grad, prev)
    }
}

impl CollidedTape {
    /// The appearance regularisers of this step.
    pub fn losses(&self) -> StepLosses {
        let n = self.prev.len();
        let Some(acts) = self.acts.as_ref().filter(|_| n > 0) else { return StepLosses::default() };
        let app = |i: usize| {
            AppearanceDelta::from_row(&acts.appearance[i * APPEARANCE_OUTPUTS..(i + 1) * APPEARANCE_OUTPUTS])
        };
        let mean = |f: &(dyn Fn(usize) -> f64 + Sync)| (0..n).into_par_iter().map(f).sum::<f64>() / n as f64;
        StepLosses {
            opacity: mean(&|i| f64::from(app(i).opacity_logit.powi(2))),
            scale: mean(&|i| f64::from(app(i).log_scale.length_squared())),
            color: mean(&|i| f64::from(app(i).color.length_squared())),
            ..StepLosses::default()
        }
    }

    /// Backward pass: `d_next[i]` is ∂L/∂deltas_t of particle i. Returns the MLP gradient
    /// and, with `through_time`, ∂L/∂deltas_{t−1}.
    pub fn backward(
        &self,
        dynamics: &NeuralDynamics,
        d_next: &[AppearanceDelta],
        w: &StepWeights,
        through_time: bool,
    ) -> (super::mlp::Mlp, Option<Vec<AppearanceDelta>>) {
        let net = &dynamics.collided;
        let n = self.prev.len();
        let Some(acts) = self.acts.as_ref() else {
            return (net.mlp.zeros_like(), through_time.then(|| d_next.to_vec()));
        };
        let inv_n = if n > 0 { 1.0 / n as f32 } else { 0.0 };
        let mut d_app = vec![0.0f32; n * APPEARANCE_OUTPUTS];
        d_app.par_chunks_mut(APPEARANCE_OUTPUTS).enumerate().for_each(|(i, da)| {
            let h = AppearanceDelta::from_row(&acts.appearance[i * APPEARANCE_OUTPUTS..(i + 1) * APPEARANCE_OUTPUTS]);
            let reg = AppearanceDelta {
                opacity_logit: h.opacity_logit * 2.0 * w.opacity * inv_n,
                log_scale: h.log_scale * (2.0 * w.scale * inv_n),
                color: h.color * (2.0 * w.color * inv_n),
            };
            d_next[i].add(reg).write_row(da);
        });
        let recomputed;
        let acts = if acts.h1.is_empty() && n > 0 {
            recomputed = net.mlp.forward(acts.input.clone(), n);
            &recomputed
        } else {
            acts
        };
        let (grad, d_rows) = net.mlp.backward(acts, &d_app, &[], through_time);
        let prev = d_rows.map(|rows| {
            let width = net.input_width();
            (0..n)
                .into_par_iter()
                .map(|i| {
                    let gi = net.encode_backward(&self.inputs[i], &rows[i * width..(i + 1) * width]);
                    d_next[i].add(AppearanceDelta {
                        opacity_logit: gi.opacity_logit,
                        log_scale: gi.log_scale,
                        color: gi.color,
                    })
                })
                .collect()
        });
        (grad, prev)
    }
}
