//! Building a [`GpuSolver`]: the kernels' parameter and material layouts, the particle
//! arrays in the kernels' layout, the shader modules, pipelines and bind groups.

use std::sync::Arc;

use bytemuck::{Pod, Zeroable};
use glam::{Mat3, Vec3};
use wgpu::util::DeviceExt;

use super::pipeline::{STORAGE_USAGE, Slot, bind_group_layout, storage_buffer};
use super::solver::{FLAG_ACTIVE, GpuSolver, Kernel, MATERIAL_MASK, MAX_MATERIALS, NO_GROUND, P2gMethod};
use super::{GpuContext, GpuError, fixed};
use crate::sim::MpmSolver;
use crate::sim::blocks::BLOCK;
use crate::sim::material::{MaterialKind, MaterialParams};
use crate::sim::solver::CONTACT_CELLS;

const COMMON: &str = include_str!("../../../shaders/mpm_common.wgsl");
const P2G: &str = include_str!("../../../shaders/mpm_p2g.wgsl");
const GRID: &str = include_str!("../../../shaders/mpm_grid.wgsl");
const G2P: &str = include_str!("../../../shaders/mpm_g2p.wgsl");
const BIN: &str = include_str!("../../../shaders/mpm_bin.wgsl");
const P2G_GATHER: &str = include_str!("../../../shaders/mpm_p2g_gather.wgsl");

/// `Params` of the WGSL.
#[repr(C)]
#[derive(Debug, Clone, Copy, Pod, Zeroable)]
pub(super) struct Params {
    pub(super) n: u32,
    pub(super) count: u32,
    pub(super) walls: u32,
    pub(super) dispersed: u32,
    pub(super) dx: f32,
    pub(super) inv_dx: f32,
    pub(super) dt: f32,
    pub(super) stress_scale: f32,
    pub(super) gravity: [f32; 4],
    pub(super) mass_unit: f32,
    pub(super) momentum_unit: f32,
    pub(super) contact_cells: f32,
    pub(super) p_vol: f32,
}

/// `Material` of the WGSL.
#[repr(C)]
#[derive(Debug, Clone, Copy, Pod, Zeroable)]
struct GpuMaterial {
    kind: u32,
    mu0: f32,
    lambda0: f32,
    density: f32,
    hardening: f32,
    critical_compression: f32,
    critical_stretch: f32,
    alpha: f32,
}

impl From<&MaterialParams> for GpuMaterial {
    fn from(m: &MaterialParams) -> Self {
        let kind = match m.kind {
            MaterialKind::Snow => 0,
            MaterialKind::Water => 1,
            MaterialKind::Sand => 2,
            MaterialKind::Stationary => 3,
        };
        Self {
            kind,
            mu0: m.mu0,
            lambda0: m.lambda0,
            density: m.density,
            hardening: m.hardening,
            critical_compression: m.critical_compression,
            critical_stretch: m.critical_stretch,
            alpha: m.alpha,
        }
    }
}

/// A 3×3 matrix as WGSL stores it: three columns of 16 bytes.
fn mat_to_gpu(m: &Mat3) -> [f32; 12] {
    let (a, b, c) = (m.x_axis, m.y_axis, m.z_axis);
    [a.x, a.y, a.z, 0.0, b.x, b.y, b.z, 0.0, c.x, c.y, c.z, 0.0]
}

/// A CPU solver's particle state in the kernels' layout, padded to `capacity` particles
/// (the padding inactive).
pub(super) struct ParticleArrays {
    pub(super) x: Vec<[f32; 4]>,
    pub(super) v: Vec<[f32; 4]>,
    pub(super) c: Vec<[f32; 12]>,
    pub(super) f: Vec<[f32; 12]>,
    pub(super) tau: Vec<[f32; 12]>,
    pub(super) flags: Vec<u32>,
}

impl ParticleArrays {
    pub(super) fn of(cpu: &MpmSolver, capacity: usize) -> Self {
        let p = &cpu.particles;
        let pad = capacity.saturating_sub(p.len());
        let vec4 = |v: &[Vec3], w: &dyn Fn(usize) -> f32| -> Vec<[f32; 4]> {
            let mut out: Vec<[f32; 4]> = v.iter().enumerate().map(|(i, a)| [a.x, a.y, a.z, w(i)]).collect();
            out.resize(out.len() + pad, [0.0; 4]);
            out
        };
        let mats = |m: &[Mat3]| -> Vec<[f32; 12]> {
            let mut out: Vec<[f32; 12]> = m.iter().map(mat_to_gpu).collect();
            out.resize(out.len() + pad, mat_to_gpu(&Mat3::IDENTITY));
            out
        };
        let mut flags: Vec<u32> = (0..p.len())
            .map(|i| (p.material[i].index() as u32 & MATERIAL_MASK) | if p.active[i] { FLAG_ACTIVE } else { 0 })
            .collect();
        flags.resize(flags.len() + pad, 0);
        Self {
            x: vec4(&p.x, &|i| p.jp[i]),
            v: vec4(&p.v, &|_| 0.0),
            c: mats(&p.c),
            f: mats(&p.f),
            tau: mats(&p.tau),
            flags,
        }
    }
}

fn kernel(
    device: &wgpu::Device,
    module: &wgpu::ShaderModule,
    entry: &str,
    slots: &[Slot],
    buffers: &[&wgpu::Buffer],
) -> Kernel {
    let bgl = bind_group_layout(device, entry, slots);
    let pipeline_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
        label: Some(entry),
        bind_group_layouts: &[Some(&bgl)],
        immediate_size: 0,
    });
    let pipeline = device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
        label: Some(entry),
        layout: Some(&pipeline_layout),
        module,
        entry_point: Some(entry),
        compilation_options: Default::default(),
        cache: None,
    });
    let entries: Vec<wgpu::BindGroupEntry> = buffers
        .iter()
        .enumerate()
        .map(|(i, b)| wgpu::BindGroupEntry { binding: i as u32, resource: b.as_entire_binding() })
        .collect();
    let bind_group =
        device.create_bind_group(&wgpu::BindGroupDescriptor { label: Some(entry), layout: &bgl, entries: &entries });
    Kernel { pipeline, bind_group }
}

fn module(device: &wgpu::Device, label: &str, body: &str) -> wgpu::ShaderModule {
    let source = format!("{COMMON}\n{body}");
    device.create_shader_module(wgpu::ShaderModuleDescriptor {
        label: Some(label),
        source: wgpu::ShaderSource::Wgsl(source.into()),
    })
}

/// Builds the GPU state from a CPU solver.
pub(super) fn upload(ctx: Arc<GpuContext>, cpu: &MpmSolver, capacity: usize) -> Result<GpuSolver, GpuError> {
    let device = &ctx.device;
    let config = *cpu.config();
    let materials: Vec<MaterialParams> = cpu.materials().to_vec();
    if materials.len() > MAX_MATERIALS {
        return Err(GpuError::TooManyMaterials(materials.len()));
    }
    let p = &cpu.particles;
    let count = p.len();
    let capacity = capacity.max(count).max(1);
    let limit = device.limits().max_storage_buffer_binding_size;
    let mat_bytes = (capacity * 48) as u64;
    if mat_bytes > limit {
        return Err(GpuError::TooLarge { what: "particle matrices", bytes: mat_bytes, limit });
    }
    let n = config.resolution;
    let grid_bytes = (n * n * n * 16) as u64;
    if grid_bytes > limit {
        return Err(GpuError::TooLarge { what: "grid", bytes: grid_bytes, limit });
    }
    let blocks = n.div_ceil(BLOCK).pow(3);
    let bins_bytes = ((blocks + 1 + capacity) * 4) as u64;
    if bins_bytes > limit {
        return Err(GpuError::TooLarge { what: "particle bins", bytes: bins_bytes, limit });
    }
    let dx = 1.0 / n as f32;
    let p_vol = dx * dx * dx;
    let particle_mass = materials.iter().map(|m| m.density * p_vol).fold(0.0f32, f32::max);
    let (mass_unit, momentum_unit) = fixed::units(particle_mass);
    let params = Params {
        n: n as u32,
        count: count as u32,
        walls: u32::from(config.walls),
        dispersed: u32::from(config.dispersed),
        dx,
        inv_dx: n as f32,
        dt: 0.0,
        stress_scale: 0.0,
        gravity: config.gravity.extend(config.ground_height.unwrap_or(NO_GROUND)).to_array(),
        mass_unit,
        momentum_unit,
        contact_cells: CONTACT_CELLS,
        p_vol,
    };
    let mut table = [GpuMaterial::zeroed(); MAX_MATERIALS];
    for (slot, m) in table.iter_mut().zip(&materials) {
        *slot = m.into();
    }
    let storage = STORAGE_USAGE;
    // Every buffer has at least one element (capacity ≥ 1), as wgpu requires of a binding.
    let init = |label: &str, contents: &[u8], usage: wgpu::BufferUsages| {
        device.create_buffer_init(&wgpu::util::BufferInitDescriptor { label: Some(label), contents, usage })
    };
    let state = ParticleArrays::of(cpu, capacity);
    let params_buf =
        init("mpm params", bytemuck::bytes_of(&params), wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST);
    let materials_buf = init("mpm materials", bytemuck::cast_slice(&table), wgpu::BufferUsages::UNIFORM);
    let x = init("mpm x", bytemuck::cast_slice(&state.x), storage);
    let v = init("mpm v", bytemuck::cast_slice(&state.v), storage);
    let c = init("mpm C", bytemuck::cast_slice(&state.c), storage);
    let f = init("mpm F", bytemuck::cast_slice(&state.f), storage);
    let tau = init("mpm tau", bytemuck::cast_slice(&state.tau), storage);
    let flags_buf = init("mpm flags", bytemuck::cast_slice(&state.flags), storage);
    let grid = storage_buffer(device, "mpm grid sums", grid_bytes);
    let grid_v = storage_buffer(device, "mpm grid velocities", grid_bytes);
    let static_mass = init("mpm static mass", bytemuck::cast_slice(cpu.static_mass().mass()), storage);
    let status = init("mpm status", bytemuck::cast_slice(&[0u32; super::plan::STATUS_WORDS]), storage);
    let counts = storage_buffer(device, "mpm block counts", (blocks * 4) as u64);
    let bins = storage_buffer(device, "mpm particle bins", bins_bytes);

    use Slot::{Read, Uniform, Write};
    // Shader or pipeline errors come back as a `GpuError`, not as wgpu's panicking handler.
    let scope = device.push_error_scope(wgpu::ErrorFilter::Validation);
    let p2g_module = module(device, "mpm_p2g", P2G);
    let grid_module = module(device, "mpm_grid", GRID);
    let g2p_module = module(device, "mpm_g2p", G2P);
    let bin_module = module(device, "mpm_bin", BIN);
    let gather_module = module(device, "mpm_p2g_gather", P2G_GATHER);
    let p2g = kernel(
        device,
        &p2g_module,
        "p2g",
        &[Uniform, Uniform, Read, Read, Read, Read, Read, Write, Write],
        &[&params_buf, &materials_buf, &x, &v, &c, &tau, &flags_buf, &grid, &status],
    );
    let bin_slots = [Uniform, Read, Read, Write, Write];
    let bin_buffers = [&params_buf, &x, &flags_buf, &counts, &bins];
    let bin_count = kernel(device, &bin_module, "bin_count", &bin_slots, &bin_buffers);
    let bin_scan = kernel(device, &bin_module, "bin_scan", &bin_slots, &bin_buffers);
    let bin_place = kernel(device, &bin_module, "bin_place", &bin_slots, &bin_buffers);
    let p2g_gather = kernel(
        device,
        &gather_module,
        "p2g_gather",
        &[Uniform, Uniform, Read, Read, Read, Read, Read, Write, Write, Read],
        &[&params_buf, &materials_buf, &x, &v, &c, &tau, &flags_buf, &grid, &status, &bins],
    );
    let grid_update = kernel(
        device,
        &grid_module,
        "grid_update",
        &[Uniform, Write, Read, Write],
        &[&params_buf, &grid, &static_mass, &grid_v],
    );
    let g2p_slots = [Uniform, Uniform, Write, Write, Write, Write, Write, Write, Read, Write];
    let g2p_buffers = [&params_buf, &materials_buf, &x, &v, &c, &f, &tau, &flags_buf, &grid_v, &status];
    let g2p = kernel(device, &g2p_module, "g2p", &g2p_slots, &g2p_buffers);
    let max_speed = kernel(device, &g2p_module, "max_speed", &g2p_slots, &g2p_buffers);
    let svd_check = kernel(device, &g2p_module, "svd_check", &g2p_slots, &g2p_buffers);
    if let Some(e) = futures_lite::future::block_on(scope.pop()) {
        return Err(GpuError::Device(format!("the MPM kernels do not build: {e}")));
    }
    Ok(GpuSolver {
        ctx: ctx.clone(),
        capacity,
        static_mass,
        config,
        params,
        particle_mass,
        params_buf,
        x,
        v,
        c,
        f,
        tau,
        flags: flags_buf,
        grid,
        grid_v,
        status,
        counts,
        bins,
        blocks,
        p2g_method: P2gMethod::default(),
        p2g,
        bin_count,
        bin_scan,
        bin_place,
        p2g_gather,
        grid_update,
        g2p,
        max_speed,
        svd_check,
        last_substeps: 0,
        last_dt_cfl: f32::INFINITY,
        planner: None,
    })
}
