//! The baked recurrence of the moving weather on the GPU (feature `gpu`): the particles stay
//! in the resident solver's buffers, each carrying its recurrence state
//! ([`crate::effects::simulation::REFINE_WORDS`] and `MOTION_WORDS`, moved with it by the
//! compaction), and one submission per frame runs `shaders/dynamics_step.wgsl`'s `inputs`,
//! the encoder and MLP kernels ([`super::gpu_encode`], [`super::gpu`]) and `apply`. Nothing
//! crosses the bus but two small uniforms and the time features (48 floats); the look kernel
//! then draws the refined Gaussians in place (`shaders/weather_refine.wgsl`).
//!
//! CPU twin: [`super::BakedPlayback::advance`] for the active particles
//! ([`super::recurrence::Recurrence::step_active_with`]); the tests compare states and drawn
//! Gaussians over whole runs. The collided particles' deltas stay with the CPU playback.

use std::sync::Arc;

use bytemuck::{Pod, Zeroable};
use wgpu::util::DeviceExt;

use super::gpu_encode::{GpuNetwork, RAW_INPUTS, ResidentRun};
use super::model::NeuralDynamics;
use super::recurrence::Recurrence;
use crate::effects::gpu_emit::SPLITMIX_SHADER;
use crate::effects::look::Look;
use crate::effects::simulation::{GpuParticles, LookRefinement, REFINE_SHADER, TRAITS_SHADER};
use crate::sim::gpu::pipeline::{ComputeKernel, Slot, storage_buffer};
use crate::sim::gpu::{GpuContext, GpuError};
use crate::splat::logit;

const SHADER: &str = include_str!("../../shaders/dynamics_step.wgsl");
const WORKGROUP: usize = 64;
const MAX_GROUPS: usize = 65_535;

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
    pad: [u32; 3],
    base: [f32; 4],
    log_scale: [f32; 4],
}

/// The raw inputs and the network's buffers, for up to `rows` particles.
struct Rows {
    raw: wgpu::Buffer,
    run: ResidentRun,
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
            pad: [0; 3],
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
        Ok(Self { ctx, network, inputs, apply, uniform, params, refinement, rows: None })
    }

    /// How the look kernel draws the states this recurrence keeps.
    pub fn refinement(&self) -> LookRefinement {
        self.refinement
    }

    /// Steps every particle of `particles` (as the frame `t` just simulated left them) from
    /// its state at t − 1 to t; particles not yet seen start as simulated.
    pub fn step(&mut self, particles: &GpuParticles<'_>, t: u32) -> Result<(), GpuError> {
        if !Arc::ptr_eq(particles.context, &self.ctx) {
            return Err(GpuError::Step("the particles live on another device than the networks".into()));
        }
        let count = particles.count;
        if count == 0 {
            return Ok(());
        }
        if self.rows.as_ref().is_none_or(|r| r.run.rows < count) {
            let rows = count.next_power_of_two();
            let raw = storage_buffer(&self.ctx.device, "dynamics raw inputs", (rows * RAW_INPUTS * 4) as u64);
            let run = self.network.resident_run(&raw, rows)?;
            self.rows = Some(Rows { raw, run });
        }
        let Some(rows) = self.rows.as_ref() else { return Ok(()) };
        let params = StepUniform {
            count: count as u32,
            time_prev: t.saturating_sub(1) as f32 * self.params.frame_dt,
            ..self.params
        };
        self.ctx.queue.write_buffer(&self.uniform, 0, bytemuck::bytes_of(&params));
        let buffers =
            [&self.uniform, particles.refine, particles.motion, particles.x, particles.ids, &rows.raw, &rows.run.outputs];
        let inputs = self.inputs.bind(&self.ctx, &buffers);
        let apply = self.apply.bind(&self.ctx, &buffers);
        let groups = count.div_ceil(WORKGROUP).clamp(1, MAX_GROUPS) as u32;
        let mut encoder = self.ctx.device.create_command_encoder(&Default::default());
        self.inputs.dispatch(&mut encoder, &inputs, groups);
        self.network.record(&rows.run, &mut encoder, count, t)?;
        self.apply.dispatch(&mut encoder, &apply, groups);
        self.ctx.queue.submit([encoder.finish()]);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use glam::{Quat, Vec3, Vec4};

    use super::*;
    use crate::dynamics::{BakedPlayback, DynamicsConfig};
    use crate::effects::builtin_preset;
    use crate::effects::compose::FrameComposer;
    use crate::effects::simulation::{MOTION_WORDS, REFINE_WORDS, SimulationSetup, WeatherSimulation};
    use crate::rng::SplitMix64;
    use crate::scene::frame::SimFrame;
    use crate::splat::packed::GpuGaussian;

    /// Networks of `config` whose heads (and shared deltas) are small random numbers, so every
    /// output moves the states a little each frame.
    fn random_dynamics(config: DynamicsConfig, seed: u64) -> NeuralDynamics {
        let mut d = NeuralDynamics::new(config, seed);
        let mut rng = SplitMix64::new(seed ^ 0x5EED);
        let mut randomise = |t: &mut [f32], r: f32| t.iter_mut().for_each(|w| *w = rng.range_f32(-r, r));
        randomise(&mut d.active.mlp.appearance_head.weight, 0.003);
        randomise(&mut d.active.mlp.appearance_head.bias, 0.01);
        if let Some(m) = d.active.mlp.motion_head.as_mut() {
            randomise(&mut m.weight, 0.01);
            randomise(&mut m.bias, 0.05);
        }
        if let Some(s) = d.shared.as_mut() {
            randomise(&mut s[0].delta, 0.3);
        }
        d
    }

    fn worst(a: &[f32], b: &[f32]) -> f32 {
        a.iter().zip(b).fold(0.0f32, |m, (x, y)| m.max((x - y).abs()))
    }

    /// Over whole GPU runs, the recurrence kernels keep the states the CPU playback keeps for
    /// the same particles (offsets, velocities and appearance deltas to 1e-4 of their scale,
    /// rotation corrections to 1e-4), and the look kernel draws the Gaussians the playback
    /// draws (positions to 1e-5 of the scene, opacity 1e-4, covariance 1e-3 of its size,
    /// colour 1e-5) — for a tumbling snowfall with the authors' networks, a sandstorm whose
    /// clones share their particle's state, and the *fixed rotation* and *w/o PG* + *fixed
    /// appearance* ablations.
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
            assert!(sim.refine_on_gpu(gpu.refinement()).expect("refine"), "{label}: on the GPU");
            let mut t = 0;
            for _ in 0..frames {
                let record = sim.step().expect("step").record;
                t = record.frame;
                composer.push(&record);
                playback.advance(&composer);
                gpu.step(&sim.gpu_particles().expect("particles"), t).expect("gpu step");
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
            let mut drawn = 0;
            for (slot, g) in got.iter().enumerate() {
                let drawable = crate::splat::packed::is_drawable(&want, slot);
                assert_eq!(g.cov_b[2] == 1.0, drawable, "{label} slot {slot}: drawable");
                if !drawable {
                    continue;
                }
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
                let e = (Vec3::from_array(sh[slot]) - dc).abs().max_element();
                assert!(e <= 1e-5, "{label} slot {slot}: colour {:?} vs {dc}", sh[slot]);
            }
            eprintln!("{label}: {len} slots, {drawn} drawn");
            assert!(drawn > 300, "{label}: only {drawn} drawable");
        }
    }
}
