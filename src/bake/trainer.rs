//! The bake loop (the authors' `optimize.py`): N steps, each a random training view and clip
//! start, forward, guidance, backward, Adam.
//!
//! **Objective** of a step (supplement §8.1, the authors' code):
//!
//! ```text
//! L = L_guid + sg(|L_guid|)·[λ_xyz L_xyz + λ_vel L_vel + λ_rot L_rot
//!                            + λ_σ^a L_σ^a + λ_S^a L_S^a + λ_C^a L_C^a + λ_σ^c L_σ^c + λ_S^c L_S^c + λ_C^c L_C^c]
//! ```
//!
//! with the λ of the preset's `bake.regularisation`, each regulariser a per-frame mean
//! averaged over the clip's F frames ([`crate::dynamics::recurrence`]). The factor is the
//! detached guidance loss ("SDS-adaptive"), or a constant ([`Weighting::Constant`], the
//! paper's constant-λ ablations). The ablation switches of the paper are options: constant
//! λ, *w/o PG* (`DynamicsConfig::motion` off), fixed rotation, fixed appearance, and each
//! regulariser off ([`Regularisers`]).
//!
//! **Schedule**: Adam (0.9, 0.999, 1e-8), lr 1e-4 with cosine annealing to 0.05·lr over the
//! steps. **Sampling**: each step draws a view (uniform over the training cameras) and a clip
//! start t₀ uniform over the frames where the whole clip fits (t₀ ≥ 1: the clip starts from
//! the simulation at t₀ − 1), from one seeded generator that the checkpoints store, so a
//! resumed bake is the same computation as an uninterrupted one.

use std::time::Instant;

use glam::Vec3;
use serde::{Deserialize, Serialize};

use super::BakeError;
use super::clip::{self, ClipContext};
use super::guidance::{Guidance, GuidanceStep, RenderedClip};
use super::run::TrainingRun;
use crate::dynamics::model::{DynamicsConfig, NeuralDynamics};
use crate::dynamics::optim::{Adam, AdamSettings, CosineSchedule};
use crate::dynamics::recurrence::{Recurrence, StepLosses, StepWeights};
use crate::effects::EffectPreset;
use crate::effects::compose::weather_scene;
use crate::effects::preset::RegularisationWeights;
use crate::render::diff::{Cutoff, DiffOptions, DiffRasterizer};
use crate::rng::SplitMix64;
use crate::scene::Camera;
use crate::splat::GaussianCloud;

/// How the regularisers are scaled.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum Weighting {
    /// By the detached guidance loss |L_guid| (the paper's SDS-adaptive weights).
    Adaptive,
    /// By a constant instead (the paper's constant-λ ablations: 1, 10², 10⁴, 10⁶).
    Constant(f64),
}

/// Where a training clip starts from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum ClipStart {
    /// The simulation at t₀ − 1 with the preset's appearance (the authors' code). Playing a
    /// bake runs from frame 0, so what the networks do over a long life is never trained —
    /// the paper's known train/test mismatch.
    Simulation,
    /// The states the current networks reach when played from frame 0, as a player sees
    /// them: every `refresh` steps the networks are played over the whole run (no gradient)
    /// and the states after every `interval`-th frame are kept; a clip starts from the kept
    /// states at or before t₀ − 1, played on to t₀ − 1.
    Played {
        /// Steps between replays of the whole run.
        refresh: u32,
        /// Frames between kept states.
        interval: u32,
    },
}

/// Which regularisers are on (the paper's "w/o L_xyz" … ablations switch one off).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Regularisers {
    /// L_xyz.
    pub position: bool,
    /// L_vel.
    pub velocity: bool,
    /// L_rot.
    pub rotation: bool,
    /// L_σ, L_S, L_C of both classes.
    pub appearance: bool,
}

impl Default for Regularisers {
    fn default() -> Self {
        Self { position: true, velocity: true, rotation: true, appearance: true }
    }
}

/// Everything that defines a bake besides its inputs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BakeOptions {
    /// Optimisation steps (authors: 1000).
    pub steps: u32,
    /// Frames per clip (authors: 9, which CogVideoX encodes to 3 latent frames).
    pub clip_frames: u32,
    /// Render width, pixels (authors: 720).
    pub width: u32,
    /// Render height, pixels (authors: 480).
    pub height: u32,
    /// Seed of the networks' initialisation and of the view / clip / noise draws.
    pub seed: u64,
    /// Initial learning rate (1e-4).
    pub learning_rate: f32,
    /// Final learning rate as a fraction of the initial one (0.05).
    pub learning_rate_floor: f32,
    /// Adam's constants.
    pub adam: AdamSettings,
    /// Adaptive or constant regulariser scale.
    pub weighting: Weighting,
    /// Which regularisers are on.
    pub regularisers: Regularisers,
    /// Network sizes and the ablation switches.
    pub dynamics: DynamicsConfig,
    /// Back-propagate through the whole clip instead of detaching the state between frames.
    pub through_time: bool,
    /// Where clips start.
    pub clip_start: ClipStart,
    /// Background colour of the renders.
    pub background: Vec3,
    /// Keep the networks' hidden activations for the backward pass while they take at most
    /// this many bytes per clip; above it they are recomputed (the authors' gradient
    /// checkpointing): slower, smaller.
    pub max_activation_bytes: u64,
}

impl Default for BakeOptions {
    /// The authors' settings: 1000 steps of 9-frame 720×480 clips, detached state.
    fn default() -> Self {
        Self {
            steps: 1000,
            clip_frames: 9,
            width: 720,
            height: 480,
            seed: 0,
            learning_rate: 1e-4,
            learning_rate_floor: 0.05,
            adam: AdamSettings::default(),
            weighting: Weighting::Adaptive,
            regularisers: Regularisers::default(),
            dynamics: DynamicsConfig::default(),
            through_time: false,
            clip_start: ClipStart::Simulation,
            background: Vec3::ZERO,
            max_activation_bytes: 4 << 30,
        }
    }
}

/// Seconds per stage of one step.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StepTimings {
    /// Projecting and caching the scene for the view (0 when reused).
    pub scene: f64,
    /// Playing the networks to the clip's start ([`ClipStart::Played`]; 0 otherwise).
    #[serde(default)]
    pub played: f64,
    /// Networks and drawing, forward.
    pub forward_networks: f64,
    /// Rasterising the clip.
    pub forward_render: f64,
    /// The guidance.
    pub guidance: f64,
    /// Rasteriser backward.
    pub backward_render: f64,
    /// Drawing and networks, backward.
    pub backward_networks: f64,
    /// The optimiser.
    pub adam: f64,
    /// The whole step.
    pub total: f64,
}

/// What one step did.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StepRecord {
    /// Step index (0-based).
    pub step: u32,
    /// Training view.
    pub view: u32,
    /// First frame of the clip.
    pub first_frame: u32,
    /// Learning rate used.
    pub learning_rate: f32,
    /// |L_guid|.
    pub guidance: f64,
    /// The regularisers' scale (|L_guid| or the constant).
    pub factor: f64,
    /// Regulariser values of the active particles (clip means).
    pub active: LossValues,
    /// Regulariser values of the collided particles.
    pub collided: LossValues,
    /// L_guid + factor·Σλ L.
    pub total: f64,
    /// Mean ‖x − p^sim‖ over the clip's active particles, scene units.
    pub drift: f64,
    /// Stage timings.
    pub timings: StepTimings,
    /// The guidance's own stage timings.
    pub guidance_stages: Vec<(String, f64)>,
}

/// Regulariser values, serialisable.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LossValues {
    /// L_xyz.
    pub position: f64,
    /// L_vel.
    pub velocity: f64,
    /// L_rot.
    pub rotation: f64,
    /// L_σ.
    pub opacity: f64,
    /// L_S.
    pub scale: f64,
    /// L_C.
    pub color: f64,
}

impl From<StepLosses> for LossValues {
    fn from(l: StepLosses) -> Self {
        Self {
            position: l.position,
            velocity: l.velocity,
            rotation: l.rotation,
            opacity: l.opacity,
            scale: l.scale,
            color: l.color,
        }
    }
}

/// The part of a bake that changes as it runs (what a checkpoint stores).
#[derive(Debug, Clone)]
pub struct BakeState {
    /// The networks.
    pub dynamics: NeuralDynamics,
    /// Adam's moments.
    pub adam: Adam,
    /// The view / clip / noise generator.
    pub rng: SplitMix64,
    /// Steps done.
    pub step: u32,
    /// One record per step done.
    pub history: Vec<StepRecord>,
    /// With [`ClipStart::Played`]: the step of the last replay and the networks it played
    /// (a resumed bake replays them again to continue identically).
    pub played_networks: Option<(u32, NeuralDynamics)>,
}

/// The inputs of a bake.
pub struct BakeInputs<'a> {
    /// The scene's Gaussians (forward only).
    pub scene: &'a GaussianCloud,
    /// The simulated run.
    pub run: &'a TrainingRun,
    /// Training views (ignored when the guidance brings its own).
    pub cameras: Vec<Camera>,
    /// The objective.
    pub guidance: Box<dyn Guidance + 'a>,
}

/// A bake in progress.
pub struct Bake<'a> {
    options: BakeOptions,
    preset: EffectPreset,
    scene: &'a GaussianCloud,
    run: &'a TrainingRun,
    cameras: Vec<Camera>,
    guidance: Box<dyn Guidance + 'a>,
    recurrence: Recurrence,
    weights: RegularisationWeights,
    schedule: CosineSchedule,
    /// Clip starts are drawn from `first..=last`.
    starts: (u32, u32),
    state: BakeState,
    /// The rasteriser of the last step: (view, frame of its surface grids, rasteriser).
    cached: Option<(usize, Option<u32>, DiffRasterizer)>,
    /// With [`ClipStart::Played`]: the replay of `state.played_networks`.
    played: Option<(u32, clip::PlayedStates)>,
}

impl<'a> Bake<'a> {
    /// Sets a bake up, checking every input against the others before any work.
    pub fn new(options: BakeOptions, inputs: BakeInputs<'a>) -> Result<Self, BakeError> {
        let BakeInputs { scene, run, cameras, guidance } = inputs;
        let preset = run.header.preset.clone();
        let f = options.clip_frames;
        if f == 0 || options.steps == 0 || options.width == 0 || options.height == 0 {
            return Err(BakeError::Input("steps, clip frames and the image size must be at least 1".into()));
        }
        if run.header.scene_gaussians != 0 && run.header.scene_gaussians != scene.len() as u64 {
            return Err(BakeError::Input(format!(
                "the trajectory was simulated on a scene of {} Gaussians, this scene has {}: pass the scene it was simulated on",
                run.header.scene_gaussians,
                scene.len()
            )));
        }
        if let Some((frames, w, h)) = guidance.clip_shape()
            && (frames, w, h) != (f, options.width, options.height)
        {
            return Err(BakeError::Input(format!(
                "{} takes clips of {frames} frames at {w}×{h}; the bake renders {f} frames at {}×{} (--clip-frames, --size)",
                guidance.describe(),
                options.width,
                options.height
            )));
        }
        let cameras = match guidance.views() {
            Some(v) => v,
            None => cameras.iter().map(|c| c.resized(options.width, options.height)).collect(),
        };
        if cameras.is_empty() {
            return Err(BakeError::Input("no training cameras: pass --cameras or let the bake generate views".into()));
        }
        // t0 ≥ 1 and t0 + F ≤ frames; within the guidance's frames.
        let (lo, end) = guidance.frame_range().unwrap_or((0, run.len()));
        let first = lo.max(1);
        let end = end.min(run.len());
        if end < first + f {
            return Err(BakeError::Input(format!(
                "a clip of {f} frames does not fit: the run has {} frames{}, and a clip starts at frame 1 or later",
                run.len(),
                guidance
                    .frame_range()
                    .map(|(a, b)| format!(" and the guidance covers frames {a}..{b}"))
                    .unwrap_or_default()
            )));
        }
        let starts = (first, end - f);
        let mut weights = preset.bake.regularisation.clone();
        let r = options.regularisers;
        if !r.position {
            weights.position = 0.0;
        }
        if !r.velocity {
            weights.velocity = 0.0;
        }
        if !r.rotation {
            weights.rotation = 0.0;
        }
        if !r.appearance {
            for w in [
                &mut weights.active_opacity,
                &mut weights.active_scale,
                &mut weights.active_color,
                &mut weights.collided_opacity,
                &mut weights.collided_scale,
                &mut weights.collided_color,
            ] {
                *w = 0.0;
            }
        }
        let dynamics = NeuralDynamics::new(options.dynamics.clone(), options.seed);
        let lengths: Vec<usize> = dynamics.tensors().iter().map(|t| t.len()).collect();
        let state = BakeState {
            adam: Adam::new(options.adam, &lengths),
            dynamics,
            rng: SplitMix64::new(options.seed ^ 0x5eed_ba4e),
            step: 0,
            history: Vec::new(),
            played_networks: None,
        };
        let schedule =
            CosineSchedule { lr: options.learning_rate, floor: options.learning_rate_floor, steps: options.steps };
        let recurrence = Recurrence::for_preset(&preset, run.header.frame);
        Ok(Self {
            options,
            preset,
            scene,
            run,
            cameras,
            guidance,
            recurrence,
            weights,
            schedule,
            starts,
            state,
            cached: None,
            played: None,
        })
    }

    /// The options.
    pub fn options(&self) -> &BakeOptions {
        &self.options
    }

    /// The effect being baked (the trajectory's).
    pub fn preset(&self) -> &EffectPreset {
        &self.preset
    }

    /// The training views.
    pub fn cameras(&self) -> &[Camera] {
        &self.cameras
    }

    /// The guidance.
    pub fn guidance(&self) -> &dyn Guidance {
        self.guidance.as_ref()
    }

    /// The recurrence (the preset's appearances in the run's box).
    pub fn recurrence(&self) -> &Recurrence {
        &self.recurrence
    }

    /// The state so far.
    pub fn state(&self) -> &BakeState {
        &self.state
    }

    /// Replaces the state (resuming from a checkpoint).
    pub fn restore(&mut self, state: BakeState) {
        self.state = state;
        self.played = None;
    }

    /// Whether every step is done.
    pub fn finished(&self) -> bool {
        self.state.step >= self.options.steps
    }

    /// The rasteriser of `view` for a clip starting at `t0`, reusing the last one when the
    /// view and the scene's surface grids (wetness, snow cover) are the same.
    fn rasterizer(&mut self, view: usize, t0: u32) -> (f64, &DiffRasterizer) {
        let kept = self.run.surfaces_at(t0);
        let wet = kept.map(|(f, _)| f);
        let reuse = matches!(&self.cached, Some((v, w, _)) if *v == view && *w == wet);
        let started = Instant::now();
        if !reuse {
            let scene = match kept {
                Some((_, surfaces)) => weather_scene(self.scene, surfaces, &self.run.look),
                None => self.scene.clone(),
            };
            let options =
                DiffOptions { background: self.options.background, cutoff: Cutoff::Hard, ..DiffOptions::default() };
            let r = DiffRasterizer::new(&scene, &self.cameras[view], &options);
            self.cached = Some((view, wet, r));
        }
        let secs = started.elapsed().as_secs_f64();
        let r = &self.cached.as_ref().expect("set above").2;
        (secs, r)
    }

    /// Regulariser weights of one class's step gradients: λ × factor ÷ F.
    fn step_weights(&self, factor: f64) -> (StepWeights, StepWeights) {
        let s = (factor / f64::from(self.options.clip_frames)) as f32;
        let w = &self.weights;
        let active = StepWeights {
            position: w.position * s,
            velocity: w.velocity * s,
            rotation: w.rotation * s,
            opacity: w.active_opacity * s,
            scale: w.active_scale * s,
            color: w.active_color * s,
        };
        let collided = StepWeights {
            opacity: w.collided_opacity * s,
            scale: w.collided_scale * s,
            color: w.collided_color * s,
            ..StepWeights::default()
        };
        (active, collided)
    }

    /// Σ λ_i L_i of a clip.
    fn weighted(&self, a: &StepLosses, c: &StepLosses) -> f64 {
        let w = &self.weights;
        f64::from(w.position) * a.position
            + f64::from(w.velocity) * a.velocity
            + f64::from(w.rotation) * a.rotation
            + f64::from(w.active_opacity) * a.opacity
            + f64::from(w.active_scale) * a.scale
            + f64::from(w.active_color) * a.color
            + f64::from(w.collided_opacity) * c.opacity
            + f64::from(w.collided_scale) * c.scale
            + f64::from(w.collided_color) * c.color
    }

    /// Bytes of hidden activations a clip of the peak particle count would keep.
    fn activation_bytes(&self) -> u64 {
        let rows = (self.run.peak_active() + self.run.collided.len()) as u64;
        rows * 2 * self.options.dynamics.hidden as u64 * 4 * u64::from(self.options.clip_frames)
    }

    /// One optimisation step.
    pub fn step(&mut self) -> Result<StepRecord, BakeError> {
        let started = Instant::now();
        let step = self.state.step;
        let view = self.state.rng.below(self.cameras.len() as u32) as usize;
        let (lo, hi) = self.starts;
        let t0 = lo + self.state.rng.below(hi - lo + 1);
        let frames = self.options.clip_frames;
        let needs_images = self.guidance.needs_images();
        let keep_hidden = self.activation_bytes() <= self.options.max_activation_bytes;
        let mut timings = StepTimings::default();
        // Borrow the rasteriser and everything else separately.
        let scene_secs;
        let rasterizer = if needs_images {
            let (secs, _) = self.rasterizer(view, t0);
            scene_secs = secs;
            self.cached.as_ref().map(|c| &c.2)
        } else {
            scene_secs = 0.0;
            None
        };
        timings.scene = scene_secs;
        let ctx = ClipContext { run: self.run, recurrence: &self.recurrence, rasterizer, keep_hidden };
        let start = match self.options.clip_start {
            ClipStart::Simulation => clip::simulated_states(self.run, &self.recurrence, t0 - 1),
            ClipStart::Played { refresh, interval } => {
                let played_at = Instant::now();
                // Replay at every multiple of `refresh`; after a resume, replay the networks the
                // checkpoint says the interrupted bake replayed.
                let due = step.is_multiple_of(refresh.max(1));
                if due && self.state.played_networks.as_ref().is_none_or(|(s, _)| *s != step) {
                    self.state.played_networks = Some((step, self.state.dynamics.clone()));
                }
                let (at, nets) = self.state.played_networks.clone().unwrap_or((step, self.state.dynamics.clone()));
                if self.played.as_ref().is_none_or(|(s, _)| *s != at) {
                    self.played = Some((at, clip::PlayedStates::play(&ctx, &nets, interval)));
                }
                let states = self.played.as_ref().map(|(_, p)| p.at(&ctx, &self.state.dynamics, t0 - 1));
                timings.played = played_at.elapsed().as_secs_f64();
                states.unwrap_or_else(|| clip::simulated_states(self.run, &self.recurrence, t0 - 1))
            }
        };
        let (forward, ft) = clip::forward(&ctx, &self.state.dynamics, start, frames)?;
        timings.forward_networks = ft.networks;
        timings.forward_render = ft.render;

        let guided_at = Instant::now();
        let images: Vec<Vec<Vec3>> =
            forward.iter().map(|f| f.image().map(<[Vec3]>::to_vec).unwrap_or_default()).collect();
        let clip = RenderedClip {
            width: self.options.width,
            height: self.options.height,
            first_frame: t0,
            view,
            frames: &images,
        };
        let progress = step as f32 / self.options.steps as f32;
        let mut gstep = GuidanceStep { progress, rng: &mut self.state.rng };
        let guided = self.guidance.guide(&clip, &mut gstep)?;
        timings.guidance = guided_at.elapsed().as_secs_f64();

        let factor = match self.options.weighting {
            Weighting::Adaptive => guided.loss.abs(),
            Weighting::Constant(c) => c,
        };
        let (la, lc) = clip::clip_losses(&forward, &self.state.dynamics);
        let drift = forward.iter().map(|f| f.drift(&self.recurrence).0).sum::<f64>() / f64::from(frames);
        let weights = self.step_weights(factor);
        let (grad, bt) = clip::backward(
            &ctx,
            &self.state.dynamics,
            &forward,
            &guided.grad,
            (&weights.0, &weights.1),
            self.options.through_time,
        )?;
        timings.backward_render = bt.render;
        timings.backward_networks = bt.networks;

        let adam_at = Instant::now();
        let lr = self.schedule.rate(step);
        let grads = grad.tensors();
        let mut params = self.state.dynamics.tensors_mut();
        self.state.adam.step(&mut params, &grads, lr);
        timings.adam = adam_at.elapsed().as_secs_f64();
        timings.total = started.elapsed().as_secs_f64();

        let record = StepRecord {
            step,
            view: view as u32,
            first_frame: t0,
            learning_rate: lr,
            guidance: guided.loss,
            factor,
            active: la.into(),
            collided: lc.into(),
            total: guided.loss + factor * self.weighted(&la, &lc),
            drift,
            timings,
            guidance_stages: guided.timings.iter().map(|(n, s)| ((*n).to_owned(), *s)).collect(),
        };
        self.state.step += 1;
        self.state.history.push(record.clone());
        Ok(record)
    }
}
