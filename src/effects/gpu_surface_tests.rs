//! `weather_surface.wgsl` against its CPU twin [`SurfaceGrid`]: the same landings deposited
//! into both, frame by frame, with both kinds of decay; and the fixed-point overflow reported.

use glam::Vec3;

use super::*;
use crate::effects::preset::EmissionRegion;
use crate::effects::surface::GridParams;
use crate::rng::SplitMix64;
use crate::sim::gpu::pipeline::STORAGE_USAGE;
use crate::splat::Aabb;

/// One landing: its box position (for the side fade) and its surface point (scene).
#[derive(Clone, Copy)]
struct Landing {
    sim: Vec3,
    surface: Vec3,
}

/// An events buffer (16-byte header, then 64 bytes per event) with room for `capacity`.
fn events_buffer(ctx: &GpuContext, capacity: usize) -> wgpu::Buffer {
    storage_buffer(&ctx.device, "test events", 16 + capacity as u64 * 64)
}

fn write_events(ctx: &GpuContext, buffer: &wgpu::Buffer, landings: &[Landing]) {
    let mut words: Vec<u32> = vec![landings.len() as u32, 0, 0, 0];
    for l in landings {
        let f = |v: Vec3, w: u32| [v.x.to_bits(), v.y.to_bits(), v.z.to_bits(), w];
        words.extend(f(l.surface, 7)); // scene position: unused by the kernel
        words.extend(f(l.sim, 0));
        words.extend(f(Vec3::Y, 0));
        words.extend(f(l.surface, 0));
    }
    ctx.queue.write_buffer(buffer, 0, bytemuck::cast_slice(&words));
}

fn status_buffer(ctx: &GpuContext) -> wgpu::Buffer {
    ctx.device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
        label: Some("test status"),
        contents: bytemuck::cast_slice(&[0u32; 4]),
        usage: STORAGE_USAGE,
    })
}

/// Runs one frame of `landings` on the GPU and returns the status word `STATUS_OVERFLOW`.
fn gpu_frame(s: &mut GpuSurfaces, events: &wgpu::Buffer, status: &wgpu::Buffer, landings: &[Landing], f: u32) -> u32 {
    let ctx = s.ctx.clone();
    write_events(&ctx, events, landings);
    let mut encoder = ctx.device.create_command_encoder(&Default::default());
    s.record(&mut encoder, events, landings.len(), status, f, None);
    ctx.queue.submit([encoder.finish()]);
    ctx.read_buffer::<u32>(status, 4).expect("status")[0]
}

#[test]
fn the_gpu_grids_deposit_and_decay_as_the_cpu_grids() {
    let Some(ctx) = crate::sim::gpu::tests::context() else { return };
    let bounds = Aabb { min: Vec3::new(-1.0, 0.0, -0.5), max: Vec3::new(1.0, 1.2, 0.7) };
    let wet = GridParams {
        resolution: 24,
        deposit: 0.3,
        kernel_radius: 2,
        decay_rate: 0.8,
        decay_interval_frames: 3,
        decay: Decay::Always,
    };
    let cover = GridParams {
        resolution: 16,
        deposit: 0.05,
        kernel_radius: 1,
        decay_rate: 0.6,
        decay_interval_frames: 2,
        decay: Decay::WhenIdle,
    };
    let mut cpu = [SurfaceGrid::new(bounds, &wet), SurfaceGrid::new(bounds, &cover)];
    let volume = WeatherVolume {
        region: EmissionRegion { min: Vec3::new(0.1, 0.0, 0.1), max: Vec3::new(0.9, 1.0, 0.9) },
        footprint: None,
    };
    let edge_fade = 0.1;
    let mut gpu = GpuSurfaces::new(ctx.clone(), [Some(&cpu[0]), Some(&cpu[1])], &volume, edge_fade)
        .expect("kernels")
        .expect("two grids");
    assert_eq!(gpu.cover_offset(), 24 * 24 * 24, "the cover follows the wetness, as the projection reads them");
    let capacity = 300;
    let (events, status) = (events_buffer(&ctx, capacity), status_buffer(&ctx));
    let padded = cpu[0].bounds;
    let mut rng = SplitMix64::new(5);
    let mut point =
        |lo: Vec3, hi: Vec3| Vec3::new(rng.range_f32(lo.x, hi.x), rng.range_f32(lo.y, hi.y), rng.range_f32(lo.z, hi.z));
    let (mut worst, mut peak, mut terms) = ([0.0f32; 2], [0.0f32; 2], 0usize);
    for f in 0..40u32 {
        // Frames 24..33 land nothing: the cover melts after two idle frames, every two.
        let n = if (24..33).contains(&f) { 0 } else { (f as usize * 37) % capacity };
        let landings: Vec<Landing> = (0..n)
            .map(|i| {
                let surface = match i % 10 {
                    // the grid's border and beyond (clipped kernels, nothing deposited)
                    0 => point(padded.min - 0.1, padded.max + 0.1),
                    1 => Vec3::new(f32::NAN, 0.5, 0.0),
                    // a few spots hit again and again
                    2 | 3 => Vec3::new(0.25, 0.5, 0.1) + point(Vec3::splat(-0.01), Vec3::splat(0.01)),
                    _ => point(bounds.min, bounds.max),
                };
                // Some beyond the side walls (fade 0), some on them (fading), most inside.
                Landing { sim: point(Vec3::splat(-0.05), Vec3::splat(1.05)), surface }
            })
            .collect();
        for l in &landings {
            let weight = volume.side_fade(l.sim, edge_fade);
            for g in &mut cpu {
                g.deposit(l.surface, weight);
            }
        }
        let decayed: Vec<bool> = cpu.iter_mut().map(|g| g.end_frame(f)).collect();
        assert_eq!(gpu_frame(&mut gpu, &events, &status, &landings, f), 0, "frame {f}: no overflow");
        terms += n;
        let read = gpu.read().expect("read");
        for (k, (g, c)) in read.iter().zip(&cpu).enumerate() {
            let g = g.as_ref().expect("grid");
            assert_eq!(g.state().1, c.state().1, "grid {k}, frame {f}: idle frames");
            assert_eq!(g.state().2, c.state().2, "grid {k}, frame {f}: the landed flag is spent");
            // Each value is at most `terms` rounded terms (½ unit each) off, plus the CPU's
            // own f32 sums.
            let top = c.values.iter().fold(0.0, |m: f32, &v| m.max(v));
            peak[k] = peak[k].max(top);
            let bound = terms as f32 * 0.5 * unit(c.params().deposit) + 1e-6 * top;
            for (i, (a, b)) in g.values.iter().zip(&c.values).enumerate() {
                let e = (a - b).abs();
                worst[k] = worst[k].max(e);
                assert!(e <= bound, "grid {k}, frame {f}, cell {i}: GPU {a} vs CPU {b} (bound {bound})");
            }
            let (tg, tc) = (g.total(), c.total());
            assert!((tg - tc).abs() <= 1e-5 * tc.max(1e-3), "grid {k}, frame {f}: total {tg} vs {tc}");
        }
        if f == 29 {
            assert!(decayed[1] && !decayed[0], "the test reaches an idle-frame melt on a frame the rain does not dry");
        }
    }
    assert!(cpu[0].total() > 1.0 && cpu[1].cells_above(0.0) > 0, "the run deposited something");
    eprintln!(
        "surface grids: worst |GPU − CPU| wetness {:.2e} (largest value {:.1}), cover {:.2e} (largest {:.2})",
        worst[0], peak[0], worst[1], peak[1]
    );
}

#[test]
fn an_overflowing_cell_is_reported_not_wrapped() {
    let Some(ctx) = crate::sim::gpu::tests::context() else { return };
    let bounds = Aabb { min: Vec3::ZERO, max: Vec3::ONE };
    let params = GridParams {
        resolution: 4,
        deposit: 1.0,
        kernel_radius: 0,
        decay_rate: 1.0,
        decay_interval_frames: 1,
        decay: Decay::Always,
    };
    let grid = SurfaceGrid::new(bounds, &params);
    let volume = WeatherVolume { region: EmissionRegion { min: Vec3::ZERO, max: Vec3::ONE }, footprint: None };
    let at = Landing { sim: Vec3::splat(0.5), surface: Vec3::splat(0.5) };
    let events = events_buffer(&ctx, 3000);
    // 2047 whole deposits fit one cell's i32 sum in a frame; 2048 reach 2¹¹ · 2²⁰ = 2³¹.
    let fits = vec![at; 2047];
    let mut gpu = GpuSurfaces::new(ctx.clone(), [Some(&grid), None], &volume, 0.0).expect("kernels").expect("grid");
    let status = status_buffer(&ctx);
    assert_eq!(gpu_frame(&mut gpu, &events, &status, &fits, 0), 0);
    let read = gpu.read().expect("read");
    let values = &read[0].as_ref().expect("grid").values;
    assert_eq!(values.iter().copied().fold(0.0, f32::max), 2047.0, "whole deposits sum exactly");
    assert_eq!(values.iter().filter(|&&v| v != 0.0).count(), 1, "a radius-0 kernel fills one cell");
    let over = vec![at; 2049];
    assert_eq!(gpu_frame(&mut gpu, &events, &status, &over, 1), 1, "the overflow sets the status word");
}

#[test]
fn the_surface_shader_uses_the_rust_sizes() {
    use crate::wgsl_consts::wgsl_constant;
    let c = |name: &str| wgsl_constant(SURFACE, name).map(|v| v[0]);
    assert_eq!(c("STATE_WORDS"), Some(STATE_WORDS as f64));
    assert_eq!(c("DECAY_ALWAYS"), Some(f64::from(DECAY_ALWAYS)));
    assert_eq!(c("DECAY_WHEN_IDLE"), Some(f64::from(DECAY_WHEN_IDLE)));
    assert_eq!(wgsl_constant(COMMON, "WORKGROUP").map(|v| v[0]), Some(WORKGROUP as f64));
    // WGSL: two 64-byte `Grid`s, two vec4s, four words.
    assert_eq!((size_of::<GridUniform>(), size_of::<SurfacesUniform>()), (64, 176));
}
