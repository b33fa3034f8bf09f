//! The baked recurrence of the moving weather on the GPU (feature `gpu`): the particles stay
//! in the resident solver's buffers, each carrying its recurrence state
//! ([`crate::effects::simulation::REFINE_WORDS`] and `MOTION_WORDS`, moved with it by the
//! compaction), and one submission per frame runs `shaders/dynamics_step.wgsl`'s `inputs`,
//! the encoder and MLP kernels ([`super::gpu_encode`], [`super::gpu`]) and `apply`. Nothing
//! crosses the bus but two small uniforms and the time features (48 floats); the look kernel
//! then draws the refined Gaussians in place (`shaders/weather_refine.wgsl`).
//!
//! The collided particles' appearance deltas step likewise over the collided slots on the GPU
//! ([`GpuRecurrence::step_collided`], `shaders/dynamics_collided.wgsl`), which
//! `WeatherSimulation::redraw_collided_on_gpu` then redraws.
//!
//! CPU twin: [`super::BakedPlayback::advance`]
//! ([`super::recurrence::Recurrence::step_active_with`], `step_collided_with`); the tests
//! compare states and drawn Gaussians over whole runs.

use std::sync::Arc;

use bytemuck::{Pod, Zeroable};
use wgpu::util::DeviceExt;

use super::gpu::OUTPUTS;
use super::gpu_encode::{GpuNetwork, MAX_ROWS as MAX_ENCODE_ROWS, RAW_INPUTS, ResidentRun};
use super::model::NeuralDynamics;
use super::recurrence::Recurrence;
use crate::effects::gpu_emit::SPLITMIX_SHADER;
use crate::effects::gpu_frame::{SCENE_FRAME_SHADER, SceneFrameUniform};
use crate::effects::look::Look;
use crate::effects::simulation::{
    FrameFollower, FrameGate, GpuCollidedParticles, GpuParticles, LookRefinement, REFINE_SHADER, TRAITS_SHADER,
};
use crate::sim::gpu::pipeline::{ComputeKernel, Slot, grid_stride_groups, storage_buffer};
use crate::sim::gpu::{GpuContext, GpuError};
use crate::splat::logit;

const SHADER: &str = include_str!("../../shaders/dynamics_step.wgsl");
const COLLIDED_SHADER: &str = include_str!("../../shaders/dynamics_collided.wgsl");
const WORKGROUP: usize = 64;

/// `StepParams` of the WGSL.
#[repr(C)]
#[derive(Debug, Clone, Copy, Pod, Zeroable)]
struct StepUniform {
    count: u32,
    motion: u32,
    rotation: u32,
    shared_appearance: u32,
    key: [u32; 2],
    spin: f32,
    frame_dt: f32,
    time_prev: f32,
    first: u32,
    pad: [u32; 2],
    base: [f32; 4],
    log_scale: [f32; 4],
}

/// `CollidedStep` of `dynamics_collided.wgsl`.
#[repr(C)]
#[derive(Debug, Clone, Copy, Pod, Zeroable)]
struct CollidedUniform {
    frame: SceneFrameUniform,
    count: u32,
    shared_appearance: u32,
    first: u32,
    pad: u32,
    base: [f32; 4],
    log_scale: [f32; 4],
}

/// The raw inputs and the network's buffers, for up to `rows` particles.
struct Rows {
    raw: wgpu::Buffer,
    run: ResidentRun,
}

/// Rows one pass may take: the most whose raw inputs, encoded rows and outputs each fit the
/// device's storage-binding limit (e.g. 128 MiB holds 714,000 rows of the authors' active
/// network, 47 floats each), and the encoder's dispatch.
fn pass_rows(ctx: &GpuContext, network: &GpuNetwork) -> usize {
    let limit = ctx.device.limits().max_storage_buffer_binding_size;
    let widest = 4 * RAW_INPUTS.max(network.width()).max(OUTPUTS) as u64;
    usize::try_from(limit / widest).unwrap_or(usize::MAX).clamp(1, MAX_ENCODE_ROWS)
}

/// `rows`, grown (to a power of two, at most `most`) when they hold fewer than `count` rows.
fn rows_for<'a>(
    ctx: &GpuContext,
    network: &GpuNetwork,
    rows: &'a mut Option<Rows>,
    count: usize,
    most: usize,
) -> Result<&'a Rows, GpuError> {
    let count = count.min(most);
    if rows.as_ref().is_none_or(|r| r.run.rows < count) {
        let n = count.next_power_of_two().min(most);
        let raw = storage_buffer(&ctx.device, "dynamics raw inputs", (n * RAW_INPUTS * 4) as u64);
        let run = network.resident_run(&raw, n)?;
        *rows = Some(Rows { raw, run });
    }
    rows.as_ref().ok_or_else(|| GpuError::Step("no rows".into()))
}

/// The collided network and its step kernels.
struct CollidedPart {
    network: GpuNetwork,
    inputs: ComputeKernel,
    apply: ComputeKernel,
    uniform: wgpu::Buffer,
    params: CollidedUniform,
    rows: Option<Rows>,
    /// The shared deltas (the ablation).
    shared: [f32; 7],
    /// Rows per pass at most ([`pass_rows`]).
    pass: usize,
}

/// The active network and the step kernels (see the module notes).
pub struct GpuRecurrence {
    ctx: Arc<GpuContext>,
    network: GpuNetwork,
    inputs: ComputeKernel,
    apply: ComputeKernel,
    uniform: wgpu::Buffer,
    params: StepUniform,
    refinement: LookRefinement,
    rows: Option<Rows>,
    collided: CollidedPart,
    /// Rows per pass at most ([`pass_rows`]).
    pass: usize,
}

impl GpuRecurrence {
    /// Uploads `dynamics`' active network for a run drawn with `look`, whose recurrence is
    /// `recurrence` (its preset's bases and the box frame).
    pub fn new(
        ctx: Arc<GpuContext>,
        dynamics: &NeuralDynamics,
        recurrence: &Recurrence,
        look: &Look,
    ) -> Result<Self, GpuError> {
        let network = GpuNetwork::new(ctx.clone(), &dynamics.active)?;
        let config = &dynamics.config;
        let base = &recurrence.active;
        let params = StepUniform {
            count: 0,
            motion: u32::from(config.motion && dynamics.active.mlp.motion_head.is_some()),
            rotation: u32::from(config.rotation),
            shared_appearance: u32::from(config.shared_appearance),
            key: [look.key as u32, (look.key >> 32) as u32],
            spin: look.preset.appearance.active.spin,
            frame_dt: recurrence.frame_dt,
            time_prev: 0.0,
            first: 0,
            pad: [0; 2],
            base: [logit(base.opacity), base.color.x, base.color.y, base.color.z],
            log_scale: base.log_scale.extend(recurrence.frame.scale().ln()).to_array(),
        };
        let uniform = ctx.device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("dynamics step"),
            contents: bytemuck::bytes_of(&params),
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
        });
        let source = format!("{SPLITMIX_SHADER}\n{TRAITS_SHADER}\n{REFINE_SHADER}\n{SHADER}");
        use Slot::{Read, Uniform, Write};
        let slots = [Uniform, Write, Write, Read, Read, Write, Read];
        let inputs = ComputeKernel::new(&ctx, "dynamics_inputs", &source, "inputs", &slots)?;
        let apply = ComputeKernel::new(&ctx, "dynamics_apply", &source, "apply", &slots)?;
        let refinement = match &dynamics.shared {
            Some([active, _]) => LookRefinement::Shared(active.delta),
            None => LookRefinement::PerParticle,
        };
        let collided = CollidedPart::new(&ctx, dynamics, recurrence)?;
        let pass = pass_rows(&ctx, &network);
        Ok(Self { ctx, network, inputs, apply, uniform, params, refinement, rows: None, collided, pass })
    }

    /// Takes at most `rows` particles (or collided slots) per pass, for bounded memory: the
    /// raw inputs, encoded rows and outputs are sized for one pass (by default as many as the
    /// device's binding limit allows).
    pub fn set_pass_rows(&mut self, rows: usize) {
        self.pass = rows.clamp(1, pass_rows(&self.ctx, &self.network));
        self.collided.pass = rows.clamp(1, pass_rows(&self.ctx, &self.collided.network));
        self.rows = None;
        self.collided.rows = None;
    }

    /// How the look kernel draws the states this recurrence keeps.
    pub fn refinement(&self) -> LookRefinement {
        self.refinement
    }

    /// How the collided redraw applies the collided deltas.
    pub fn collided_refinement(&self) -> LookRefinement {
        match self.refinement {
            LookRefinement::Shared(_) => LookRefinement::Shared(self.collided.shared),
            other => other,
        }
    }

    /// Steps the appearance deltas of the collided slots held before frame `t` from t − 1 to
    /// t (the frame's new slots start at zero); nothing with a shared appearance.
    pub fn step_collided(&mut self, slots: &GpuCollidedParticles<'_>, t: u32) -> Result<(), GpuError> {
        if !Arc::ptr_eq(slots.context, &self.ctx) {
            return Err(GpuError::Step("the collided slots live on another device than the networks".into()));
        }
        let c = &mut self.collided;
        let count = slots.stepped;
        if count == 0 || c.params.shared_appearance != 0 {
            return Ok(());
        }
        let rows = rows_for(&self.ctx, &c.network, &mut c.rows, count, c.pass)?;
        let buffers = [&c.uniform, slots.bases, slots.deltas, &rows.raw, &rows.run.outputs];
        let inputs = c.inputs.bind(&self.ctx, &buffers);
        let apply = c.apply.bind(&self.ctx, &buffers);
        for first in (0..count).step_by(rows.run.rows) {
            let n = rows.run.rows.min(count - first);
            let params = CollidedUniform { count: n as u32, first: first as u32, ..c.params };
            self.ctx.queue.write_buffer(&c.uniform, 0, bytemuck::bytes_of(&params));
            let mut encoder = self.ctx.device.create_command_encoder(&Default::default());
            c.inputs.dispatch(&mut encoder, &inputs, groups(n));
            c.network.record(&rows.run, &mut encoder, n, t)?;
            c.apply.dispatch(&mut encoder, &apply, groups(n));
            self.ctx.queue.submit([encoder.finish()]);
        }
        Ok(())
    }

    /// Steps every particle of `particles` (as the frame `t` just simulated left them) from
    /// its state at t − 1 to t; particles not yet seen start as simulated. (A run whose
    /// frames are submitted back to back steps through [`FrameFollower`] instead.)
    pub fn step(&mut self, particles: &GpuParticles<'_>, t: u32) -> Result<(), GpuError> {
        self.step_gated(particles, t, None)
    }

    /// [`Self::step`], the kernels that read and write the states run from `gate` when given
    /// (zero workgroups for a frame the GPU skipped: nothing changes).
    fn step_gated(
        &mut self,
        particles: &GpuParticles<'_>,
        t: u32,
        gate: Option<FrameGate<'_>>,
    ) -> Result<(), GpuError> {
        if !Arc::ptr_eq(particles.context, &self.ctx) {
            return Err(GpuError::Step("the particles live on another device than the networks".into()));
        }
        let count = particles.count;
        if count == 0 {
            return Ok(());
        }
        let rows = rows_for(&self.ctx, &self.network, &mut self.rows, count, self.pass)?;
        let buffers = [
            &self.uniform,
            particles.refine,
            particles.motion,
            particles.x,
            particles.ids,
            &rows.raw,
            &rows.run.outputs,
        ];
        let inputs = self.inputs.bind(&self.ctx, &buffers);
        let apply = self.apply.bind(&self.ctx, &buffers);
        let time_prev = t.saturating_sub(1) as f32 * self.params.frame_dt;
        // One submission per pass: each sees its own uniform.
        for first in (0..count).step_by(rows.run.rows) {
            let n = rows.run.rows.min(count - first);
            let params = StepUniform { count: n as u32, first: first as u32, time_prev, ..self.params };
            self.ctx.queue.write_buffer(&self.uniform, 0, bytemuck::bytes_of(&params));
            let mut encoder = self.ctx.device.create_command_encoder(&Default::default());
            match gate {
                Some(g) => self.inputs.dispatch_indirect(&mut encoder, &inputs, g.args, g.offset),
                None => self.inputs.dispatch(&mut encoder, &inputs, groups(n)),
            }
            self.network.record(&rows.run, &mut encoder, n, t)?;
            match gate {
                Some(g) => self.apply.dispatch_indirect(&mut encoder, &apply, g.args, g.offset),
                None => self.apply.dispatch(&mut encoder, &apply, groups(n)),
            }
            self.ctx.queue.submit([encoder.finish()]);
        }
        Ok(())
    }
}

/// The moving particles' recurrence follows every resident frame: recorded right after it,
/// on its slots, its `inputs` and `apply` kernels (which loop over their rows) gated by the
/// frame — so frames of a baked effect are submitted back to back, and a frame the GPU skips
/// and replays steps the states once.
impl FrameFollower for GpuRecurrence {
    fn workgroups(&self, slots: usize) -> u32 {
        groups(slots.min(self.pass))
    }

    fn follow(&mut self, particles: &GpuParticles<'_>, f: u32, gate: Option<FrameGate<'_>>) -> Result<(), GpuError> {
        self.step_gated(particles, f, gate)
    }
}

impl CollidedPart {
    fn new(ctx: &Arc<GpuContext>, dynamics: &NeuralDynamics, recurrence: &Recurrence) -> Result<Self, GpuError> {
        let network = GpuNetwork::new(ctx.clone(), &dynamics.collided)?;
        let base = &recurrence.collided;
        let params = CollidedUniform {
            frame: SceneFrameUniform::of(&recurrence.frame),
            count: 0,
            shared_appearance: u32::from(dynamics.config.shared_appearance),
            first: 0,
            pad: 0,
            base: [logit(base.opacity), base.color.x, base.color.y, base.color.z],
            log_scale: base.log_scale.extend(recurrence.frame.scale().ln()).to_array(),
        };
        let uniform = ctx.device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("dynamics collided step"),
            contents: bytemuck::bytes_of(&params),
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
        });
        let source = format!("{SCENE_FRAME_SHADER}\n{COLLIDED_SHADER}");
        use Slot::{Read, Uniform, Write};
        let slots = [Uniform, Read, Write, Write, Read];
        let inputs = ComputeKernel::new(ctx, "dynamics_collided_inputs", &source, "inputs", &slots)?;
        let apply = ComputeKernel::new(ctx, "dynamics_collided_apply", &source, "apply", &slots)?;
        let pass = pass_rows(ctx, &network);
        Ok(Self { network, inputs, apply, uniform, params, rows: None, shared: shared_collided(dynamics), pass })
    }
}

/// Workgroups for `n` rows of the step kernels (they loop beyond the dispatch limit).
fn groups(n: usize) -> u32 {
    grid_stride_groups(n, WORKGROUP)
}

/// The shared collided deltas of the *fixed appearance* ablation (zero without).
fn shared_collided(dynamics: &NeuralDynamics) -> [f32; 7] {
    dynamics.shared.as_ref().map_or([0.0; 7], |[_, c]| c.delta)
}

#[cfg(test)]
pub(super) mod tests {
    use glam::{Quat, Vec3, Vec4};

    use super::*;
    use crate::dynamics::{BakedPlayback, DynamicsConfig};
    use crate::effects::builtin_preset;
    use crate::effects::compose::FrameComposer;
    use crate::effects::look::WeatherSource;
    use crate::effects::simulation::{MOTION_WORDS, REFINE_WORDS, SimulationSetup, WeatherSimulation};
    use crate::rng::SplitMix64;
    use crate::scene::frame::SimFrame;
    use crate::splat::packed::GpuGaussian;

    /// Networks of `config` whose heads (and shared deltas) are small random numbers, so every
    /// output moves the states a little each frame.
    pub(in crate::dynamics) fn random_dynamics(config: DynamicsConfig, seed: u64) -> NeuralDynamics {
        let mut d = NeuralDynamics::new(config, seed);
        let mut rng = SplitMix64::new(seed ^ 0x5EED);
        let mut randomise = |t: &mut [f32], r: f32| t.iter_mut().for_each(|w| *w = rng.range_f32(-r, r));
        randomise(&mut d.active.mlp.appearance_head.weight, 0.003);
        randomise(&mut d.active.mlp.appearance_head.bias, 0.01);
        randomise(&mut d.collided.mlp.appearance_head.weight, 0.003);
        randomise(&mut d.collided.mlp.appearance_head.bias, 0.01);
        if let Some(m) = d.active.mlp.motion_head.as_mut() {
            randomise(&mut m.weight, 0.01);
            randomise(&mut m.bias, 0.05);
        }
        if let Some(s) = d.shared.as_mut() {
            randomise(&mut s[0].delta, 0.3);
            randomise(&mut s[1].delta, 0.3);
        }
        d
    }

    fn worst(a: &[f32], b: &[f32]) -> f32 {
        a.iter().zip(b).fold(0.0f32, |m, (x, y)| m.max((x - y).abs()))
    }

    #[test]
    fn the_step_shaders_use_the_rust_sizes() {
        use crate::dynamics::gpu::OUTPUTS;
        use crate::dynamics::mlp::APPEARANCE_OUTPUTS;
        use crate::wgsl_consts::wgsl_constant;
        let value = |src: &str, name: &str| wgsl_constant(src, name).unwrap_or_else(|| panic!("no const {name}"))[0];
        for src in [SHADER, COLLIDED_SHADER] {
            assert_eq!(value(src, "RAW") as usize, RAW_INPUTS);
            assert_eq!(value(src, "OUT") as usize, OUTPUTS);
        }
        assert_eq!(value(SHADER, "APPEARANCE") as usize, APPEARANCE_OUTPUTS);
        assert_eq!(value(SHADER, "SMALL_ANGLE") as f32, crate::dynamics::quat::SMALL_ANGLE);
        // The motion state: last position and velocity, one vec4 each.
        assert_eq!(MOTION_WORDS, 8);
    }

    /// Over whole GPU runs, the recurrence kernels keep the states the CPU playback keeps for
    /// the same particles (offsets, velocities and appearance deltas to 1e-4 of their scale,
    /// rotation corrections to 1e-4), and the look kernel draws the Gaussians the playback
    /// draws (positions to 1e-5 of the scene, opacity 1e-4, covariance 1e-3 of its size,
    /// colour 1e-5), and the collided slots' redrawn Gaussians the playback's collided ones —
    /// for a tumbling snowfall with the authors' networks (stepped in passes of 333 rows), a
    /// sandstorm whose clones share their particle's state, and the *fixed rotation* and *w/o PG*
    /// + *fixed appearance* ablations.
    #[test]
    fn the_gpu_recurrence_keeps_and_draws_the_cpu_playback_states() {
        let Some(ctx) = crate::sim::gpu::tests::context() else { return };
        let ablated = DynamicsConfig { motion: false, shared_appearance: true, ..DynamicsConfig::default() };
        let cases = [
            ("snowfall", DynamicsConfig::default(), 30),
            ("sandstorm", DynamicsConfig::default(), 20),
            ("snowfall", DynamicsConfig { rotation: false, ..DynamicsConfig::default() }, 16),
            ("snowfall", ablated, 16),
        ];
        for (k, (name, config, frames)) in cases.into_iter().enumerate() {
            let label = format!("{name} #{k}");
            let mut preset = builtin_preset(name).expect("preset");
            preset.grid_resolution = 32;
            preset.appearance.active.spin = 2.0;
            preset.appearance.active.streak = 0.0;
            preset.appearance.active.warmup_frames = 0;
            preset.emitter.rate = crate::effects::preset::EmissionRate::PerBatch(300);
            let frame = SimFrame::from_parts(Quat::from_rotation_y(0.4), Vec3::new(0.2, -0.1, 0.3), 0.7, Vec3::ZERO)
                .expect("frame");
            // Emitted just above the ground, so the weather lands within the run.
            let ground = frame.ground_height();
            preset.emitter.region.min.y = ground + 0.03;
            preset.emitter.region.max.y = ground + 0.1;
            let setup =
                SimulationSetup { preset: &preset, frame, stationary: &[], mesh: None, footprint: None, seed: 9 };
            let mut sim = WeatherSimulation::new(setup).expect("setup");
            sim.use_gpu(ctx.clone()).expect("gpu");
            let moves = config.motion;
            let dynamics = random_dynamics(config, 11 + k as u64);
            let look = Look::new(&preset, frame, sim.volume().clone(), 9);
            let mut composer = FrameComposer::new(look.clone(), None);
            let mut playback = BakedPlayback::new(dynamics.clone(), &composer, frame);
            let mut gpu = GpuRecurrence::new(ctx.clone(), &dynamics, playback.recurrence(), &look).expect("upload");
            if k == 0 {
                // Passes of 333 rows: the moving particles and the collided slots cross pass
                // boundaries every frame.
                gpu.set_pass_rows(333);
            }
            assert!(sim.refine_on_gpu(gpu.refinement()).expect("refine"), "{label}: on the GPU");
            assert!(sim.draw_collided_on_gpu(), "{label}: collided drawn on the GPU");
            assert!(sim.refine_collided_on_gpu(gpu.collided_refinement()), "{label}: collided refined");
            let mut t = 0;
            for _ in 0..frames {
                let record = sim.step().expect("step").record;
                t = record.frame;
                composer.push(&record);
                playback.advance(&composer);
                gpu.step(&sim.gpu_particles().expect("particles"), t).expect("gpu step");
                if let Some(slots) = sim.gpu_collided_particles() {
                    gpu.step_collided(&slots, t).expect("collided step");
                }
                sim.redraw_collided_on_gpu();
            }
            let n = composer.active().len();
            assert!(n > 300, "{label}: {n} particles");
            let particles = sim.gpu_particles().expect("particles");
            assert_eq!(particles.count, n, "{label}: particles held");
            let refine: Vec<[f32; 4]> =
                ctx.read_buffer(particles.refine, (n * REFINE_WORDS as usize * 4) as u64).expect("read");
            let motion: Vec<[f32; 4]> =
                ctx.read_buffer(particles.motion, (n * MOTION_WORDS as usize * 4) as u64).expect("read");
            let (mut offsets, mut want_offsets, mut deltas, mut want_deltas) = (vec![], vec![], vec![], vec![]);
            let (mut velocities, mut want_velocities) = (vec![], vec![]);
            let mut spin_error = 0.0f32;
            for i in 0..n {
                let s = playback.active_state(i).expect("state");
                let r = &refine[4 * i..4 * i + 4];
                assert_eq!(r[0][3], 1.0, "{label} particle {i}: seen");
                offsets.extend_from_slice(&r[0][..3]);
                want_offsets.extend_from_slice(&s.offset.to_array());
                velocities.extend_from_slice(&motion[2 * i + 1][..3]);
                want_velocities.extend_from_slice(&s.velocity.to_array());
                deltas.extend(r[2].iter().chain(&r[3][..3]));
                let d = &s.delta;
                want_deltas.extend([d.opacity_logit].iter().chain(&d.log_scale.to_array()).chain(&d.color.to_array()));
                let q = Vec4::from_array(r[1]);
                // q and −q are the same rotation.
                spin_error = spin_error.max((q - s.spin).length().min((q + s.spin).length()));
            }
            let scale_of = |v: &[f32]| v.iter().fold(0.0f32, |m, x| m.max(x.abs())).max(1e-3);
            for (what, got, want) in [
                ("offset", &offsets, &want_offsets),
                ("velocity", &velocities, &want_velocities),
                ("deltas", &deltas, &want_deltas),
            ] {
                let (e, s) = (worst(got, want), scale_of(want));
                eprintln!("{label}: {what} off by {e:.2e} of {s:.2e}");
                assert!(e <= 1e-4 * s, "{label}: {what} off by {e} (scale {s})");
            }
            eprintln!("{label}: spin off by {spin_error:.2e}");
            assert!(spin_error <= 1e-4, "{label}: spin off by {spin_error}");
            if moves {
                assert!(scale_of(&want_offsets) > 1e-3, "{label}: the networks moved the particles");
            }

            // The refined draw.
            let want = playback.weather_gaussians(&composer);
            let splats = sim.draw_on_gpu(&look, t).expect("draw").expect("on the GPU");
            let len = splats.len;
            let got: Vec<GpuGaussian> = ctx.read_buffer(splats.gaussians, (len * 48) as u64).expect("read");
            let sh: Vec<[f32; 3]> = ctx.read_buffer(splats.sh, (len * 12) as u64).expect("read");
            assert!(want.len() >= len, "{label}: {} CPU Gaussians for {len} slots", want.len());
            let scene = frame.length_to_scene(1.0).max(1.0);
            // The CPU draws only the visible particles' sources; the GPU writes every slot
            // (particles, then clones) and flags the invisible ones.
            let clones = preset.appearance.clones.as_ref().map_or(0, |c| c.count_per_particle as usize);
            let mut cpu_index = vec![None; len];
            for (at, source) in composer.particles().sources().into_iter().enumerate() {
                match source {
                    WeatherSource::Active(i) => cpu_index[i] = Some(at),
                    WeatherSource::Clone(i, k) => cpu_index[n + i * clones + k as usize] = Some(at),
                    WeatherSource::Collided(_) => {}
                }
            }
            let mut drawn = 0;
            for (slot, g) in got.iter().enumerate() {
                let Some(slot_cpu) = cpu_index[slot] else {
                    assert!(g.cov_b[2] != 1.0, "{label} slot {slot}: drawn where the CPU draws nothing");
                    continue;
                };
                let drawable = crate::splat::packed::is_drawable(&want, slot_cpu);
                assert_eq!(g.cov_b[2] == 1.0, drawable, "{label} slot {slot}: drawable");
                if !drawable {
                    continue;
                }
                let (gpu_slot, slot) = (slot, slot_cpu);
                drawn += 1;
                let p = Vec3::from_array(g.position);
                let e = (p - want.positions[slot]).length();
                assert!(e <= 1e-5 * scene, "{label} slot {slot}: {p} vs {}", want.positions[slot]);
                let o = crate::splat::sigmoid(want.opacity_logits[slot]);
                assert!((g.opacity - o).abs() <= 1e-4, "{label} slot {slot}: opacity {} vs {o}", g.opacity);
                let c = want.covariance(slot);
                let cw = [c.x_axis.x, c.y_axis.x, c.z_axis.x, c.y_axis.y, c.z_axis.y, c.z_axis.z];
                let cg = [g.cov_a[0], g.cov_a[1], g.cov_a[2], g.cov_a[3], g.cov_b[0], g.cov_b[1]];
                let size = cw[0].max(cw[3]).max(cw[5]);
                assert!(worst(&cg, &cw) <= 1e-3 * size, "{label} slot {slot}: covariance {cg:?} vs {cw:?}");
                let dc = want.sh_dc[slot];
                let e = (Vec3::from_array(sh[gpu_slot]) - dc).abs().max_element();
                assert!(e <= 1e-5, "{label} slot {slot}: colour {:?} vs {dc}", sh[gpu_slot]);
            }
            eprintln!("{label}: {len} slots, {drawn} drawn");
            assert!(drawn > 300, "{label}: only {drawn} drawable");

            // The collided weather: the GPU's slots (appended in no fixed order within a
            // frame) against the CPU's collided Gaussians, both sorted by position (the same
            // bits: the CPU's came from the GPU's events).
            let collided = sim.collided_on_gpu().expect("collided on the GPU");
            let m = collided.len;
            assert!(m > 100, "{label}: {m} collided");
            let first = want.len() - m;
            assert_eq!(first, cpu_index.iter().flatten().count(), "{label}: CPU collided Gaussians");
            let got: Vec<GpuGaussian> = ctx.read_buffer(collided.gaussians, (m * 48) as u64).expect("read");
            let sh: Vec<[f32; 3]> = ctx.read_buffer(collided.sh, (m * 12) as u64).expect("read");
            let key = |p: [f32; 3]| p.map(f32::to_bits);
            let mut gpu_order: Vec<usize> = (0..m).collect();
            gpu_order.sort_by_key(|&k| key(got[k].position));
            let mut cpu_order: Vec<usize> = (first..first + m).collect();
            cpu_order.sort_by_key(|&k| key(want.positions[k].to_array()));
            let (mut opacity, mut covariance, mut colour) = (0.0f32, 0.0f32, 0.0f32);
            let mut moved = 0.0f32;
            for (&g, &w) in gpu_order.iter().zip(&cpu_order) {
                let gg = &got[g];
                assert_eq!(gg.position, want.positions[w].to_array(), "{label}: collided slot {g} position");
                if !crate::splat::packed::is_drawable(&want, w) {
                    continue;
                }
                let o = crate::splat::sigmoid(want.opacity_logits[w]);
                opacity = opacity.max((gg.opacity - o).abs());
                let c = want.covariance(w);
                let cw = [c.x_axis.x, c.y_axis.x, c.z_axis.x, c.y_axis.y, c.z_axis.y, c.z_axis.z];
                let cg = [gg.cov_a[0], gg.cov_a[1], gg.cov_a[2], gg.cov_a[3], gg.cov_b[0], gg.cov_b[1]];
                let size = cw[0].max(cw[3]).max(cw[5]);
                covariance = covariance.max(worst(&cg, &cw) / size);
                colour = colour.max((Vec3::from_array(sh[g]) - want.sh_dc[w]).abs().max_element());
                let physics = (preset.appearance.collided.color - Vec3::splat(0.5)) / crate::splat::SH_C0;
                moved = moved.max((want.sh_dc[w] - physics).abs().max_element());
            }
            eprintln!("{label}: {m} collided, opacity {opacity:.1e}, covariance {covariance:.1e}, colour {colour:.1e}");
            assert!(opacity <= 1e-4 && covariance <= 1e-3 && colour <= 1e-5, "{label}: collided look");
            assert!(moved > 1e-3, "{label}: the collided network changed the look ({moved})");
        }
    }
}
