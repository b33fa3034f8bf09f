//! Emission on the GPU: a [`BatchPlan`] drawn by `shaders/emit.wgsl`, one thread per
//! particle, straight into particle buffers in the MPM kernels' layout. The CPU twin is
//! [`BatchPlan::particle`]; both read the emitter's counter-based SplitMix64 stream, so they
//! emit the same particles (to the rounding of `lo + (hi − lo) u`, which a GPU may fuse).
//!
//! The GPU weather frame (`effects::simulation::gpu`) emits with it, straight after the
//! particles its buffers hold.

use std::sync::Arc;

use bytemuck::{Pod, Zeroable};
use glam::{Mat3, Vec3};
use wgpu::util::DeviceExt;

use super::emitter::{BatchPlan, DRAWS_PER_PARTICLE, REDRAW_STREAM};
use super::gpu_frame::{SCENE_FRAME_SHADER, SceneFrameUniform};
use crate::scene::frame::SimFrame;
use crate::sim::gpu::distance_grid::SAMPLE_SHADER;
use crate::sim::gpu::pipeline::{ComputeKernel, MAX_WORKGROUPS, Slot};
use crate::sim::gpu::{GpuContext, GpuError, mat_from_gpu};
use crate::sim::gpu::{GpuDistanceGrid, StateBuffers};

const SHADER: &str = include_str!("../../shaders/emit.wgsl");
/// SplitMix64 in WGSL, prefixed to the kernels that draw the CPU's streams.
pub(crate) const SPLITMIX_SHADER: &str = include_str!("../../shaders/splitmix.wgsl");
/// Threads per workgroup of the `emit` kernel.
const WORKGROUP: usize = 64;
/// Bytes of one `mat3x3<f32>` in a storage buffer (three 16-byte columns).
const MAT3_BYTES: u64 = 48;
/// The first id [`emit_and_read`] gives (a value with bits in both halves of the word, so a
/// kernel that dropped or shifted it would show).
pub const EMIT_AND_READ_FIRST_ID: u32 = 0x0001_0203;

/// `Plan` of the WGSL.
#[repr(C)]
#[derive(Debug, Clone, Copy, Pod, Zeroable)]
struct PlanUniform {
    rng_state: [u32; 2],
    count: u32,
    offset: u32,
    lo: [f32; 4],
    hi: [f32; 4],
    variation: [f32; 4],
    base_velocity: [f32; 4],
    initial_jp: f32,
    flags: u32,
    first_id: u32,
    pad: u32,
    redraw_state: [u32; 2],
    has_mesh: u32,
    pad2: u32,
    frame: SceneFrameUniform,
}

/// A collision mesh the emission re-draws spawn points out of: its distance grid, and the
/// scene ↔ box transform (the grid is in scene space).
pub struct EmitMesh<'a> {
    /// The mesh's distance grid.
    pub grid: &'a GpuDistanceGrid,
    /// Scene ↔ box.
    pub frame: &'a SimFrame,
}

/// The particle buffers an emission writes into (the MPM kernels' layout: `x` and `v` as
/// `vec4<f32>`, `C`, `F`, `τ` as `mat3x3<f32>`, one flags word each).
pub struct ParticleBuffers<'a> {
    /// The particle state (the initial `Jp` goes into `x.w`).
    pub state: StateBuffers<'a>,
    /// Particle ids (`u32`): slot `offset + i` gets `first_id + i`.
    pub ids: &'a wgpu::Buffer,
    /// The id of the batch's first particle.
    pub first_id: u32,
    /// The collision mesh spawn points are re-drawn out of, if any.
    pub mesh: Option<EmitMesh<'a>>,
    /// Particles the buffers hold.
    pub capacity: usize,
}

/// The compiled emission kernel.
pub struct GpuEmitter {
    ctx: Arc<GpuContext>,
    kernel: ComputeKernel,
    no_grid_info: wgpu::Buffer,
    no_grid_values: wgpu::Buffer,
}

impl GpuEmitter {
    /// Compiles the kernel on `ctx`'s device.
    pub fn new(ctx: Arc<GpuContext>) -> Result<Self, GpuError> {
        use Slot::{Read, Uniform, Write};
        let slots = [Uniform, Write, Write, Write, Write, Write, Write, Write, Uniform, Read];
        let source = format!("{SPLITMIX_SHADER}\n{SAMPLE_SHADER}\n{SCENE_FRAME_SHADER}\n{SHADER}");
        let kernel = ComputeKernel::new(&ctx, "emit", &source, "emit", &slots)?;
        // Bound when there is no mesh (never read: `has_mesh` is 0).
        let no_grid_info = ctx.device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("emit: no distance grid"),
            contents: &[0u8; 32],
            usage: wgpu::BufferUsages::UNIFORM,
        });
        let no_grid_values = crate::sim::gpu::pipeline::storage_buffer(&ctx.device, "emit: no distance grid", 16);
        Ok(Self { ctx, kernel, no_grid_info, no_grid_values })
    }

    /// Workgroups of the emission of `count` particles (one thread each).
    pub fn workgroups(count: usize) -> u32 {
        u32::try_from(count.div_ceil(WORKGROUP)).unwrap_or(u32::MAX)
    }

    /// Records the emission of `plan`'s particles into slots `offset …` of `buffers`, each
    /// with `initial_jp` and the flags word `flags`. With `indirect`, the dispatch takes its
    /// workgroups from those arguments (a planned frame's, `GpuSolver::record_planned_frame`:
    /// [`Self::workgroups`], or none when the frame is skipped).
    #[allow(clippy::too_many_arguments)]
    pub fn record(
        &self,
        encoder: &mut wgpu::CommandEncoder,
        plan: &BatchPlan,
        buffers: &ParticleBuffers<'_>,
        offset: usize,
        initial_jp: f32,
        flags: u32,
        indirect: Option<(&wgpu::Buffer, u64)>,
    ) -> Result<(), GpuError> {
        if plan.count == 0 {
            return Ok(());
        }
        let fits = offset.checked_add(plan.count).is_some_and(|end| end <= buffers.capacity);
        let draws_fit = (plan.count as u64).checked_mul(DRAWS_PER_PARTICLE).is_some_and(|d| d < u64::from(u32::MAX));
        let groups = u32::try_from(plan.count.div_ceil(WORKGROUP)).ok().filter(|&g| g as usize <= MAX_WORKGROUPS);
        let (Some(groups), true, true) = (groups, fits, draws_fit) else {
            return Err(GpuError::Step(format!(
                "cannot emit {} particles at slot {offset} into buffers of {} (at most {} per dispatch)",
                plan.count,
                buffers.capacity,
                MAX_WORKGROUPS * WORKGROUP
            )));
        };
        let v4 = |v: Vec3, w: f32| v.extend(w).to_array();
        let redraw_state = plan.rng_state ^ REDRAW_STREAM;
        let uniform = PlanUniform {
            rng_state: [plan.rng_state as u32, (plan.rng_state >> 32) as u32],
            count: plan.count as u32,
            offset: offset as u32,
            lo: v4(plan.lo, 0.0),
            hi: v4(plan.hi, 0.0),
            variation: v4(plan.variation, 0.0),
            base_velocity: v4(plan.base_velocity, 0.0),
            initial_jp,
            flags,
            first_id: buffers.first_id,
            pad: 0,
            redraw_state: [redraw_state as u32, (redraw_state >> 32) as u32],
            has_mesh: u32::from(buffers.mesh.is_some()),
            pad2: 0,
            frame: buffers.mesh.as_ref().map_or(SceneFrameUniform::zeroed(), |m| SceneFrameUniform::of(m.frame)),
        };
        let uniform = self.ctx.device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("emit plan"),
            contents: bytemuck::bytes_of(&uniform),
            usage: wgpu::BufferUsages::UNIFORM,
        });
        let (b, st) = (buffers, &buffers.state);
        let (info, values) = match &b.mesh {
            Some(m) => (m.grid.info_uniform(), m.grid.values()),
            None => (&self.no_grid_info, &self.no_grid_values),
        };
        let bind_group =
            self.kernel.bind(&self.ctx, &[&uniform, st.x, st.v, st.c, st.f, st.tau, st.flags, b.ids, info, values]);
        match indirect {
            Some((args, at)) => self.kernel.dispatch_indirect(encoder, &bind_group, args, at),
            None => self.kernel.dispatch(encoder, &bind_group, groups),
        }
        Ok(())
    }
}

/// New particles as the GPU wrote them (read back, for tests and tools).
#[derive(Debug, Clone, PartialEq)]
pub struct EmittedParticles {
    /// Positions.
    pub x: Vec<Vec3>,
    /// `Jp` from `x.w`.
    pub jp: Vec<f32>,
    /// Velocities.
    pub v: Vec<Vec3>,
    /// `C`, `F`, `τ`.
    pub c: Vec<Mat3>,
    /// See `c`.
    pub f: Vec<Mat3>,
    /// See `c`.
    pub tau: Vec<Mat3>,
    /// Flags words.
    pub flags: Vec<u32>,
    /// Particle ids.
    pub ids: Vec<u32>,
}

/// Emits `plan` into fresh buffers of `capacity` particles at `offset` (re-drawing spawn
/// points out of `mesh`, if given) and reads every slot back (the unwritten ones are zero).
pub fn emit_and_read(
    emitter: &GpuEmitter,
    plan: &BatchPlan,
    capacity: usize,
    offset: usize,
    initial_jp: f32,
    flags: u32,
    mesh: Option<EmitMesh<'_>>,
) -> Result<EmittedParticles, GpuError> {
    let ctx = &emitter.ctx;
    let buffer = |label: &str, bytes: u64| {
        ctx.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some(label),
            size: bytes.max(16),
            usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC,
            mapped_at_creation: false,
        })
    };
    let n = capacity as u64;
    let (x, v) = (buffer("emit x", 16 * n), buffer("emit v", 16 * n));
    let (c, f, tau) =
        (buffer("emit c", MAT3_BYTES * n), buffer("emit f", MAT3_BYTES * n), buffer("emit tau", MAT3_BYTES * n));
    let flag_words = buffer("emit flags", 4 * n);
    let id_words = buffer("emit ids", 4 * n);
    let buffers = ParticleBuffers {
        state: StateBuffers { x: &x, v: &v, c: &c, f: &f, tau: &tau, flags: &flag_words },
        ids: &id_words,
        first_id: EMIT_AND_READ_FIRST_ID,
        mesh,
        capacity,
    };
    let mut encoder = ctx.device.create_command_encoder(&Default::default());
    emitter.record(&mut encoder, plan, &buffers, offset, initial_jp, flags, None)?;
    ctx.queue.submit([encoder.finish()]);
    let x4: Vec<[f32; 4]> = ctx.read_buffer(&x, 16 * n)?;
    let v4: Vec<[f32; 4]> = ctx.read_buffer(&v, 16 * n)?;
    let mats = |buffer: &wgpu::Buffer| -> Result<Vec<Mat3>, GpuError> {
        let raw: Vec<[f32; 12]> = ctx.read_buffer(buffer, MAT3_BYTES * n)?;
        Ok(raw.iter().map(|m| mat_from_gpu(m)).collect())
    };
    Ok(EmittedParticles {
        x: x4.iter().map(|a| Vec3::new(a[0], a[1], a[2])).collect(),
        jp: x4.iter().map(|a| a[3]).collect(),
        v: v4.iter().map(|a| Vec3::new(a[0], a[1], a[2])).collect(),
        c: mats(&c)?,
        f: mats(&f)?,
        tau: mats(&tau)?,
        flags: ctx.read_buffer(&flag_words, 4 * n)?,
        ids: ctx.read_buffer(&id_words, 4 * n)?,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::{GOLDEN_GAMMA, MIX_MULTIPLIERS};
    use crate::wgsl_consts::wgsl_constant;

    fn plan(count: usize, rng_state: u64) -> BatchPlan {
        BatchPlan {
            count,
            rng_state,
            lo: Vec3::new(0.05, 0.8, 0.05),
            hi: Vec3::new(0.95, 0.95, 0.95),
            variation: Vec3::new(0.1, 0.02, 0.1),
            base_velocity: Vec3::new(0.3, -0.5, 0.0),
        }
    }

    /// The GPU emits what the CPU emitter emits: every particle's position and velocity within
    /// one rounding of the region's extent (most bit-equal), the initial state exact, the
    /// slots before `offset` and after the batch untouched. The states cover carries through
    /// both 32-bit halves (a state just below 2⁶⁴ wraps).
    #[test]
    fn gpu_emission_equals_the_cpu_emitter() {
        let Some(ctx) = crate::sim::gpu::tests::context() else { return };
        let emitter = GpuEmitter::new(ctx).expect("kernel");
        for (count, state) in [
            (1, 0),
            (1000, 0x0123_4567_89AB_CDEF),
            (20_000, 0u64.wrapping_sub(5u64.wrapping_mul(GOLDEN_GAMMA))),
            (777, 1 << 32),
        ] {
            let plan = plan(count, state);
            let (offset, capacity) = (5, count + 9);
            let got = emit_and_read(&emitter, &plan, capacity, offset, 1.0, 0x8000_0002, None).expect("emit");
            let cpu = plan.draw();
            let mut exact = 0;
            for i in 0..count {
                let k = offset + i;
                let (gx, gv, cx, cv) = (got.x[k], got.v[k], cpu.positions[i], cpu.velocities[i]);
                assert!((gx - cx).abs().max_element() <= 1.2e-7, "count {count}, particle {i}: x {gx} vs {cx}");
                assert!((gv - cv).abs().max_element() <= 1.2e-7, "count {count}, particle {i}: v {gv} vs {cv}");
                exact += usize::from(gx == cx && gv == cv);
                assert_eq!((got.jp[k], got.flags[k]), (1.0, 0x8000_0002));
                assert_eq!(got.ids[k], EMIT_AND_READ_FIRST_ID + i as u32);
                assert_eq!((got.c[k], got.f[k], got.tau[k]), (Mat3::ZERO, Mat3::IDENTITY, Mat3::ZERO));
            }
            assert!(exact * 2 >= count, "count {count}: only {exact} bit-equal");
            for k in (0..offset).chain(offset + count..capacity) {
                assert_eq!(
                    (got.x[k], got.flags[k], got.f[k], got.ids[k]),
                    (Vec3::ZERO, 0, Mat3::ZERO, 0),
                    "slot {k} was written"
                );
            }
        }
    }

    /// With a mesh, the spawn points inside it are re-drawn from the batch's re-draw stream
    /// as `BatchPlan::draw_outside` does (here with the same inside test, φ < 0 on the grid):
    /// equal to 1.2e-7 but where f32 against f64 puts a point on the other side of φ = 0.
    #[test]
    fn spawn_points_inside_the_mesh_are_re_drawn_as_on_the_cpu() {
        use glam::Quat;

        use crate::mesh::{CollisionMesh, DistanceGrid, box_mesh};
        let Some(ctx) = crate::sim::gpu::tests::context() else { return };
        let emitter = GpuEmitter::new(ctx.clone()).expect("kernel");
        let frame = SimFrame::from_parts(Quat::from_rotation_y(0.4), Vec3::new(0.2, -0.1, 0.3), 0.9, Vec3::ZERO)
            .expect("frame");
        // A box filling a third of the emission band.
        let mesh = box_mesh(frame.to_scene(Vec3::new(0.5, 0.85, 0.5)), Vec3::new(0.25, 0.1, 0.2), Quat::IDENTITY);
        let mesh = CollisionMesh::new(mesh).expect("mesh");
        let grid = DistanceGrid::build(&mesh, 48).expect("grid");
        let gpu_grid = GpuDistanceGrid::new(ctx, &grid).expect("upload");
        let plan = plan(5000, 0x5eed_0000_0000_0001);
        let inside = |p: Vec3| grid.sample(frame.to_scene(p)).is_some_and(|(phi, _)| phi < 0.0);
        let cpu = plan.draw_outside(inside);
        let mesh_arg = Some(EmitMesh { grid: &gpu_grid, frame: &frame });
        let got = emit_and_read(&emitter, &plan, plan.count, 0, 1.0, 0x8000_0002, mesh_arg).expect("emit");
        let redrawn = (0..plan.count).filter(|&i| cpu.positions[i] != plan.particle(i).0).count();
        let differ = (0..plan.count).filter(|&i| (got.x[i] - cpu.positions[i]).abs().max_element() > 1.2e-7).count();
        let still_inside = (0..plan.count).filter(|&i| inside(got.x[i])).count();
        eprintln!("{redrawn} re-drawn, {differ} differ, {still_inside} still inside");
        assert!(redrawn > 500, "only {redrawn} spawn points were inside the box");
        assert!(differ * 200 <= plan.count, "{differ} of {} differ from the CPU's", plan.count);
        assert!(still_inside * 100 <= redrawn, "{still_inside} still inside after the re-draws");
        for i in 0..plan.count {
            assert_eq!(got.v[i], cpu.velocities[i], "particle {i}: re-drawing keeps the velocity");
        }
    }

    #[test]
    fn a_batch_that_does_not_fit_is_refused() {
        let Some(ctx) = crate::sim::gpu::tests::context() else { return };
        let emitter = GpuEmitter::new(ctx).expect("kernel");
        let err = emit_and_read(&emitter, &plan(10, 0), 12, 5, 1.0, 0, None).expect_err("over capacity");
        assert!(err.to_string().contains("cannot emit 10 particles at slot 5 into buffers of 12"), "{err}");
    }

    #[test]
    fn the_shader_constants_are_the_rust_ones() {
        let source = format!("{SPLITMIX_SHADER}\n{SHADER}");
        let c = |name: &str| wgsl_constant(&source, name).map(|v| v[0] as u64);
        let word = |name: &str| (c(&format!("{name}_HI")).unwrap() << 32) | c(&format!("{name}_LO")).unwrap();
        assert_eq!(word("GAMMA"), GOLDEN_GAMMA);
        assert_eq!([word("MIX1"), word("MIX2")], MIX_MULTIPLIERS);
        assert_eq!(c("DRAWS_PER_PARTICLE"), Some(DRAWS_PER_PARTICLE));
        assert_eq!(c("MAX_SPAWN_REDRAWS"), Some(u64::from(crate::effects::emitter::MAX_SPAWN_REDRAWS)));
    }
}
