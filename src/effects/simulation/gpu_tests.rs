//! The GPU weather frame's kernels against their CPU twins, on one hand-made state: the
//! freeze rule, snapping and drops (`weather_freeze.wgsl` vs `freeze_and_snap`) and the
//! accumulation (`weather_deposit.wgsl` vs `MpmSolver::add_static_mass_at`). Whole runs are
//! compared in `tests/gpu_weather.rs`.

use glam::{Quat, Vec3};

use super::*;
use crate::effects::builtin_preset;
use crate::mesh::box_mesh;
use crate::rng::SplitMix64;

/// A snowfall at 32³ in a rotated, scaled scene frame, with a box on the ground as the
/// collision mesh, a patch of stationary Gaussians hanging in the air (static mass with no
/// surface under it) and a footprint covering 60 % of the box; `n` particles placed at random,
/// each with a previous position that either settled (|Δy| below the threshold) or fell.
fn state(n: usize) -> WeatherSimulation {
    state_of("snowfall", n)
}

/// [`state`] for the built-in preset `name`.
fn state_of(name: &str, n: usize) -> WeatherSimulation {
    let mut preset = builtin_preset(name).expect("preset");
    preset.grid_resolution = 32;
    let rotation = Quat::from_rotation_y(0.5);
    let frame =
        SimFrame::from_parts(rotation, Vec3::new(0.3, -0.2, 0.1), 0.8, Vec3::new(0.0, 0.1, 0.0)).expect("frame");
    let scene = |p: Vec3| frame.to_scene(p);
    // Standing on the ground (its bottom 0.016 below it).
    let mesh = box_mesh(scene(Vec3::new(0.5, 0.18, 0.5)), Vec3::new(0.15, 0.12, 0.1), rotation.inverse());
    let mesh = CollisionMesh::new(mesh).expect("mesh");
    let hanging: Vec<Vec3> = (0..400)
        .map(|i| scene(Vec3::new(0.15 + 0.005 * (i % 20) as f32, 0.7, 0.15 + 0.005 * (i / 20) as f32)))
        .collect();
    let covered = (0..4096).map(|i| Vec3::new((i % 64) as f32 / 64.0 * 0.6, 0.1, (i / 64) as f32 / 64.0));
    let footprint = Footprint::from_points(covered, FOOTPRINT_RESOLUTION);
    let mut sim = WeatherSimulation::new(SimulationSetup {
        preset: &preset,
        frame,
        stationary: &hanging,
        mesh: Some(mesh),
        footprint,
        seed: 1,
    })
    .expect("setup");
    let mut rng = SplitMix64::new(77);
    let threshold = preset.freeze.threshold;
    let mut now = Vec::with_capacity(n);
    let mut prev = Vec::with_capacity(n);
    for i in 0..n {
        // Mostly near the surfaces (ground, box, hanging patch), some anywhere, a few out.
        let p = match i % 4 {
            0 => Vec3::new(rng.range_f32(0.0, 1.0), rng.range_f32(0.09, 0.3), rng.range_f32(0.0, 1.0)),
            1 => Vec3::new(rng.range_f32(0.3, 0.7), rng.range_f32(0.3, 0.45), rng.range_f32(0.35, 0.65)),
            2 => Vec3::new(rng.range_f32(0.1, 0.3), rng.range_f32(0.6, 0.8), rng.range_f32(0.1, 0.3)),
            _ => Vec3::new(rng.range_f32(-0.05, 1.05), rng.range_f32(-0.02, 1.0), rng.range_f32(-0.05, 1.05)),
        };
        let dy = if rng.next_f32() < 0.7 { rng.range_f32(-0.9, 0.9) * threshold } else { -0.01 };
        now.push(p);
        prev.push(p - Vec3::new(0.0, dy, 0.0));
    }
    let zero = vec![Vec3::ZERO; n];
    sim.solver.add_particles(&now, &zero, sim.material).expect("particles");
    sim.prev = prev;
    sim
}

/// The freeze kernel collides the particles the CPU collides (all but those whose snap
/// distance is within a distance-grid cell of the 4-cell limit, or of a mesh–ground tie),
/// puts them within a distance-grid cell of the CPU's exact snap — and the offset off the
/// exact surface — and drops the same ones.
#[test]
fn the_freeze_kernel_collides_and_drops_what_the_cpu_does() {
    let Some(ctx) = crate::sim::gpu::tests::context() else { return };
    let n = 20_000;
    let mut cpu = state(n);
    let (cpu_events, cpu_dropped) = cpu.freeze_and_snap(0).expect("cpu");
    let mut sim = state(n);
    sim.use_gpu(ctx).expect("gpu");
    let mut gpu = sim.gpu.take().expect("resident");
    let frame = gpu.end_frame(0, 0).expect("gpu frame");
    assert!(cpu_events.len() > 2000 && cpu_dropped > 500, "{} collided, {cpu_dropped} dropped", cpu_events.len());
    // A distance-grid cell in scene units (DISTANCE_CELLS_PER_CELL per MPM cell).
    let cell = cpu.frame.length_to_scene(1.0 / (32.0 * gpu::DISTANCE_CELLS_PER_CELL));
    let by_id: std::collections::HashMap<u32, &FreezeEvent> = cpu_events.iter().map(|e| (e.id, e)).collect();
    let (mut common, mut far) = (0, 0);
    for e in &frame.freezes {
        if let Some(c) = by_id.get(&e.id) {
            common += 1;
            far += usize::from(e.position.distance(c.position) > cell);
        }
    }
    let differ = cpu_events.len() + frame.freezes.len() - 2 * common;
    eprintln!(
        "collided: CPU {}, GPU {}, {differ} differ, {far} snapped over a cell apart; dropped: CPU {cpu_dropped}, GPU {}",
        cpu_events.len(),
        frame.freezes.len(),
        frame.removed
    );
    assert!(differ * 200 <= cpu_events.len(), "{differ} of {} collided differently", cpu_events.len());
    // Over a cell apart: points near the box's medial axis, equally near two faces.
    assert!(far * 200 <= common, "{far} of {common} snaps over a grid cell {cell} from the CPU's");
    assert!(cpu_dropped.abs_diff(frame.removed) * 200 <= cpu_dropped, "dropped {cpu_dropped} vs {}", frame.removed);
    assert_eq!(gpu.len(), n - frame.freezes.len() - frame.removed, "the compaction keeps the rest");
    assert_eq!(frame.freezes.windows(2).filter(|w| w[0].id >= w[1].id).count(), 0, "events sorted by id");
    let mesh = cpu.mesh.as_ref().expect("mesh");
    // Particles placed inside the box's buried bottom snap to the ground plane inside it on
    // both (the ground is nearer): no other GPU snap is inside.
    let cpu_inside: std::collections::HashSet<u32> =
        cpu_events.iter().filter(|e| mesh.contains(e.position)).map(|e| e.id).collect();
    let inside: Vec<u32> = frame
        .freezes
        .iter()
        .filter(|e| mesh.contains(e.position) && !cpu_inside.contains(&e.id))
        .map(|e| e.id)
        .collect();
    assert!(inside.is_empty(), "GPU snaps inside the closed box where the CPU's are not: {inside:?}");
    // Every mesh snap sits the offset off the exact surface, to within a grid cell.
    let offset = cpu.preset.appearance.collided.surface_offset;
    let up = cpu.frame.up_in_scene();
    let ground = cpu.frame.to_scene(Vec3::new(0.0, cpu.frame.ground_height(), 0.0));
    for e in frame.freezes.iter().filter(|e| (e.position - ground).dot(up) > offset + 1e-4) {
        let gap = mesh.closest_point(e.position).distance;
        let on_static = e.normal == up && gap > 4.0 * cell;
        assert!(on_static || (gap - offset).abs() <= cell, "particle {} sits {gap} off the box", e.id);
    }
}

/// The deposit kernel adds what `add_static_mass_at` adds, to the rounding of its terms
/// (½ P2G mass unit each), and taking the same particles back out leaves the field as it was
/// to within that rounding.
#[test]
fn the_deposit_kernel_adds_the_cpu_static_mass() {
    let Some(ctx) = crate::sim::gpu::tests::context() else { return };
    let mut cpu = state(10);
    let mut sim = state(10);
    sim.use_gpu(ctx).expect("gpu");
    let mut gpu = sim.gpu.take().expect("resident");
    let before = cpu.solver.static_mass().mass().to_vec();
    let mut rng = SplitMix64::new(3);
    // Clustered, so nodes sum many terms; some partly off the grid.
    let at: Vec<Vec3> = (0..5000)
        .map(|i| {
            let c = if i % 2 == 0 { Vec3::new(0.5, 0.35, 0.5) } else { Vec3::new(0.01, 0.2, 0.99) };
            c + Vec3::new(rng.range_f32(-0.03, 0.03), rng.range_f32(-0.03, 0.03), rng.range_f32(-0.03, 0.03))
        })
        .collect();
    let m = cpu.particle_mass;
    for &p in &at {
        cpu.solver.add_static_mass_at(p, m);
    }
    gpu.deposit_at(&at, m).expect("deposit");
    let got = gpu.static_masses().expect("read");
    let want = cpu.solver.static_mass().mass();
    let unit = crate::sim::gpu::fixed::units(m).0;
    let mut worst = 0.0f32;
    let mut touched = 0;
    for ((&g, &w), &b) in got.iter().zip(want).zip(&before) {
        touched += usize::from(w != b);
        // The GPU: ≤ ½ unit per term of the ≤ 2500 terms a node gets (one cluster), then one
        // f32 conversion; the CPU's sequential f32 sum of K terms: ≤ K·ε/2·|sum| (Higham 2002,
        // §4.2), which at K = 2500 is the larger part.
        let terms = 2500.0;
        let bound = 0.5 * unit * terms + 0.5 * terms * f32::EPSILON * w.abs() + f32::EPSILON * w.abs();
        worst = worst.max((g - w).abs() / bound);
    }
    eprintln!("deposit: {touched} nodes, worst error {worst:.3} of the bound");
    assert!(touched > 100 && worst <= 1.0, "{touched} nodes, worst {worst} of the bound");
    let total: f64 = got.iter().zip(&before).map(|(&g, &b)| f64::from(g - b)).sum();
    let landed: f64 = want.iter().zip(&before).map(|(&w, &b)| f64::from(w - b)).sum();
    assert!((total - landed).abs() <= 1e-5 * landed, "GPU added {total} kg, CPU {landed} kg");
    gpu.deposit_at(&at, -m).expect("release");
    let back = gpu.static_masses().expect("read");
    let residue = back.iter().zip(&before).fold(0.0f32, |r, (&g, &b)| r.max((g - b).abs()));
    assert!(residue <= 1e-6 * m + 4.0 * f32::EPSILON * 400.0 * m, "residue {residue} after taking it all back");
}

#[test]
fn the_freeze_shader_uses_the_rust_constants() {
    use crate::mesh::distance_grid::{SNAP_CLEARANCE, SNAP_ITERATIONS, SNAP_TOLERANCE};
    use crate::wgsl_consts::wgsl_constant;
    let c = |name: &str| wgsl_constant(gpu::FREEZE, name).map(|v| v[0]);
    assert_eq!(c("SNAP_ITERATIONS"), Some(f64::from(SNAP_ITERATIONS)));
    assert_eq!(c("SNAP_TOLERANCE").map(|v| v as f32), Some(SNAP_TOLERANCE));
    assert_eq!(c("SNAP_CLEARANCE").map(|v| v as f32), Some(SNAP_CLEARANCE));
    let count = wgsl_constant(gpu::DEPOSIT, "COUNT_IN_HEADER").map(|v| v[0]);
    assert_eq!(count, Some(f64::from(gpu::COUNT_IN_HEADER)), "the deposit kernel's count word");
}

#[test]
fn the_look_shader_uses_the_rust_constants() {
    use crate::splat::cloud::{LOGIT_CLAMP, ZERO_QUAT_NORM2};
    use crate::wgsl_consts::wgsl_constant;
    let c = |name: &str| wgsl_constant(gpu_look::PACK, name).map(|v| v[0] as f32);
    assert_eq!(c("F32_EPSILON"), Some(f32::EPSILON));
    assert_eq!(c("ALPHA_THRESHOLD"), Some(crate::splat::packed::ALPHA_THRESHOLD));
    assert_eq!(c("MIN_QUAT_NORM2"), Some(ZERO_QUAT_NORM2));
    assert_eq!(c("OPACITY_CLAMP"), Some(LOGIT_CLAMP));
    assert_eq!(c("SH_C0"), Some(crate::splat::SH_C0));
    let tau = wgsl_constant(gpu_look::TRAITS_SHADER, "TAU").map(|v| v[0] as f32);
    assert_eq!(tau, Some(std::f32::consts::TAU));
    // A refinement is the state the compaction moves with its particle.
    let vec4s = wgsl_constant(gpu_look::REFINE, "REFINE_VEC4S").map(|v| v[0] as u32);
    assert_eq!(vec4s.map(|v| 4 * v), Some(gpu::REFINE_WORDS));
}

/// The look kernel writes, slot for slot, the Gaussians the CPU's `Look` gives the same
/// particles (read back from the GPU run), packed as the plugin packs them: positions to 1e-6
/// of the scene, opacity to 1e-5, covariance to 1e-4 of its scale, the same drawable flags —
/// for a snowfall with size, opacity and spin variation and streaks, and a sandstorm's clones.
#[test]
fn the_look_kernel_writes_the_cpu_look() {
    use crate::effects::look::{ActiveParticle, FrameParticles, Look, WeatherSource};
    use crate::splat::packed::GpuGaussian;
    let Some(ctx) = crate::sim::gpu::tests::context() else { return };
    for (name, frames) in [("snowfall", 60), ("sandstorm", 40)] {
        let mut preset = builtin_preset(name).expect("preset");
        preset.grid_resolution = 32;
        preset.appearance.active.streak = 0.6;
        preset.appearance.active.spin = 3.0;
        preset.appearance.active.size_variation = 0.3;
        preset.appearance.active.opacity_variation = 0.4;
        preset.appearance.active.warmup_frames = 100;
        preset.appearance.edge_fade = 0.05;
        preset.emitter.rate = crate::effects::preset::EmissionRate::PerBatch(400);
        let frame =
            SimFrame::from_parts(Quat::from_rotation_y(0.5), Vec3::new(0.3, -0.2, 0.1), 0.8, Vec3::new(0.0, 0.1, 0.0))
                .expect("frame");
        let covered = (0..4096).map(|i| Vec3::new((i % 64) as f32 / 64.0 * 0.6, 0.1, (i / 64) as f32 / 64.0));
        let setup = SimulationSetup {
            preset: &preset,
            frame,
            stationary: &[],
            mesh: None,
            footprint: Footprint::from_points(covered, FOOTPRINT_RESOLUTION),
            seed: 5,
        };
        let mut sim = WeatherSimulation::new(setup).expect("setup");
        sim.use_gpu(ctx.clone()).expect("gpu");
        let look = Look::new(&preset, frame, sim.volume().clone(), 5);
        let mut record = None;
        for _ in 0..frames {
            record = Some(sim.step().expect("step").record);
        }
        let r = record.expect("frames");
        let t = r.frame;
        let slots = sim.draw_on_gpu(&look, t).expect("draw").expect("on the GPU");
        let (g_buf, sh_buf, len) = (slots.gaussians.clone(), slots.sh.clone(), slots.len);
        let got: Vec<GpuGaussian> = ctx.read_buffer(&g_buf, (len * 48) as u64).expect("read");
        let sh: Vec<[f32; 3]> = ctx.read_buffer(&sh_buf, (len * 12) as u64).expect("read");
        let active: Vec<ActiveParticle> = (0..r.ids.len())
            .map(|k| ActiveParticle {
                id: r.ids[k],
                position: r.positions[k],
                rotation: look.physical_rotation(r.ids[k], t, Quat::IDENTITY),
                velocity: r.velocities[k],
            })
            .collect();
        let frame_particles = FrameParticles { look: &look, t, active: &active, collided: &[] };
        let clones = preset.appearance.clones.as_ref().map_or(0, |c| c.count_per_particle);
        assert_eq!(len, active.len() * (1 + clones as usize), "{name}: slots");
        assert!(active.len() > 200, "{name}: {} particles", active.len());
        let scale = frame.length_to_scene(1.0);
        let mut drawn = 0;
        for (slot, g) in got.iter().enumerate() {
            let source = if slot < active.len() {
                WeatherSource::Active(slot)
            } else {
                let k = slot - active.len();
                WeatherSource::Clone(k / clones as usize, (k % clones as usize) as u32)
            };
            let want = frame_particles.splat(source);
            let cloud = crate::effects::look::encode_splats([want], 1);
            let drawable = crate::splat::packed::is_drawable(&cloud, 0);
            assert_eq!(g.cov_b[2] == 1.0, drawable, "{name} slot {slot}: drawable");
            if !drawable {
                continue;
            }
            drawn += 1;
            let p = Vec3::from_array(g.position);
            assert!(
                (p - want.position).length() <= 1e-6 * scale.max(1.0),
                "{name} slot {slot}: {p} vs {}",
                want.position
            );
            let o = crate::splat::sigmoid(cloud.opacity_logits[0]);
            assert!((g.opacity - o).abs() <= 1e-5, "{name} slot {slot}: opacity {} vs {o}", g.opacity);
            let c = cloud.covariance(0);
            let cw = [c.x_axis.x, c.y_axis.x, c.z_axis.x, c.y_axis.y, c.z_axis.y, c.z_axis.z];
            let cg = [g.cov_a[0], g.cov_a[1], g.cov_a[2], g.cov_a[3], g.cov_b[0], g.cov_b[1]];
            let size = cw[0].max(cw[3]).max(cw[5]);
            // A flake falling nearly straight down (1 + v̂·y below 64 ε) is where glam's
            // `from_rotation_arc` is ill-conditioned: its w = 1 + v̂·y cancels (a tilt error of
            // ~2ε/θ rad at a tilt θ), and within 2ε it takes the antiparallel branch, dropping
            // the tilt. The last bits of f32 vs f64 velocities move it, so there only the
            // variance along v and the trace, which both keep, are compared.
            let v = match source {
                WeatherSource::Active(i) => active[i].velocity,
                WeatherSource::Clone(..) | WeatherSource::Collided(_) => Vec3::ZERO,
            };
            let at_branch = v.length() > 0.0 && v.normalize().y < -1.0 + 64.0 * f32::EPSILON;
            if at_branch {
                let sym =
                    |c: &[f32; 6]| glam::Mat3::from_cols_array(&[c[0], c[1], c[2], c[1], c[3], c[4], c[2], c[4], c[5]]);
                let (mg, mw) = (sym(&cg), sym(&cw));
                let d = v.normalize();
                let (along_g, along_w) = (d.dot(mg * d), d.dot(mw * d));
                assert!((along_g - along_w).abs() <= 1e-4 * size, "{name} slot {slot}: variance along v");
                assert!((cg[0] + cg[3] + cg[5] - size_trace(&cw)).abs() <= 1e-4 * size, "{name} slot {slot}: trace");
            } else {
                for (a, b) in cg.iter().zip(cw) {
                    assert!((a - b).abs() <= 1e-4 * size, "{name} slot {slot}: covariance {cg:?} vs {cw:?}");
                }
            }
            let dc = cloud.sh_dc[0];
            assert!((Vec3::from_array(sh[slot]) - dc).abs().max_element() <= 1e-6, "{name} slot {slot}: colour");
        }
        eprintln!("{name}: {len} slots, {drawn} drawn");
        assert!(drawn > 100, "{name}: only {drawn} drawable");
    }
}

/// The collided look kernel writes, slot for slot, the collided Gaussians the CPU composer
/// makes of the same freeze events (slot `base + j` for event j of the events buffer), packed
/// as the plugin packs them — snow as it lands, sand flattened along the surface normal, both
/// faded at the side walls; each slot keeps its particle's box position; the buffers keep
/// their slots when they grow; recycling the oldest takes their static mass back out exactly
/// where the deposit put it (from the slots' positions, nothing read back) and leaves the rest
/// in order at the front.
#[test]
fn the_collided_kernel_writes_the_cpu_collided_look() {
    use crate::effects::compose::FrameComposer;
    use crate::effects::look::Look;
    use crate::effects::trajectory::FrameRecord;
    use crate::splat::packed::GpuGaussian;
    let Some(ctx) = crate::sim::gpu::tests::context() else { return };
    for name in ["snowfall", "sandstorm"] {
        let mut sim = state_of(name, 7_000);
        sim.preset.appearance.edge_fade = 0.05;
        sim.use_gpu(ctx.clone()).expect("gpu");
        let mut gpu = sim.gpu.take().expect("resident");
        let frame = gpu.end_frame(0, 0).expect("gpu frame");
        let n = frame.freezes.len();
        // At least two appends fit the first 4,096 slots, the last grows them.
        assert!((300..2048).contains(&n), "{name}: {n} collided");
        let copies = 4096 / n + 1;
        let mut collided = gpu_collided::GpuCollided::new(ctx.clone(), &sim.preset, &sim.volume, LookRefinement::None)
            .expect("kernel");
        for _ in 0..copies {
            collided.append(&gpu, n).expect("append");
        }
        assert_eq!(collided.len(), copies * n);
        let read = |c: &gpu_collided::GpuCollided| {
            let s = c.splats();
            let g: Vec<GpuGaussian> = ctx.read_buffer(s.gaussians, (s.len * 48) as u64).expect("read");
            let sh: Vec<[f32; 3]> = ctx.read_buffer(s.sh, (s.len * 12) as u64).expect("read");
            (g, sh)
        };
        let (got, sh) = read(&collided);

        let look = Look::new(&sim.preset, sim.frame, sim.volume.clone(), 1);
        let mut composer = FrameComposer::new(look, sim.mesh.as_ref().map(CollisionMesh::bounds));
        let freezes: Vec<FreezeEvent> = frame
            .freezes
            .iter()
            .map(|e| FreezeEvent { id: e.id, position: e.position, normal: e.normal, frame: 0 })
            .collect();
        composer.push(&FrameRecord { freezes, ..FrameRecord::default() });
        assert_eq!(composer.collided_count(), n, "{name}: the CPU draws every event");
        let (mut faded, mut tilted) = (0, 0);
        for (i, e) in frame.freezes.iter().enumerate() {
            let want = composer.collided()[i];
            let cloud = crate::effects::look::encode_splats([want], 1);
            let o = crate::splat::sigmoid(cloud.opacity_logits[0]);
            let c = cloud.covariance(0);
            let cw = [c.x_axis.x, c.y_axis.x, c.z_axis.x, c.y_axis.y, c.z_axis.y, c.z_axis.z];
            let size = cw[0].max(cw[3]).max(cw[5]);
            faded += usize::from(want.opacity < 0.999 * sim.preset.appearance.collided.opacity);
            tilted += usize::from(want.rotation.angle_between(Quat::IDENTITY) > 0.1);
            for copy in 0..copies {
                let slot = copy * n + e.slot as usize;
                let g = &got[slot];
                let drawable = crate::splat::packed::is_drawable(&cloud, 0);
                assert_eq!(g.cov_b[2] == 1.0, drawable, "{name} slot {slot}: drawable");
                assert_eq!(Vec3::from_array(g.position), want.position, "{name} slot {slot}: position");
                if !drawable {
                    continue;
                }
                assert!((g.opacity - o).abs() <= 1e-5, "{name} slot {slot}: opacity {} vs {o}", g.opacity);
                let cg = [g.cov_a[0], g.cov_a[1], g.cov_a[2], g.cov_a[3], g.cov_b[0], g.cov_b[1]];
                for (a, b) in cg.iter().zip(cw) {
                    assert!((a - b).abs() <= 1e-4 * size, "{name} slot {slot}: covariance {cg:?} vs {cw:?}");
                }
                assert!((Vec3::from_array(sh[slot]) - cloud.sh_dc[0]).abs().max_element() <= 1e-6, "{name}: colour");
            }
        }
        eprintln!("{name}: {n} events, {faded} faded at the walls, {tilted} turned off the identity");
        assert!(faded > 0, "{name}: some events lie in the side fade");
        if sim.preset.collision.flatten {
            assert!(tilted * 4 > n, "{name}: turned onto the normals ({tilted} of {n})");
        } else {
            assert_eq!(tilted, 0, "{name}: not flattened");
        }

        let mut at = vec![Vec3::ZERO; n];
        frame.freezes.iter().for_each(|e| at[e.slot as usize] = e.sim);
        let kept: Vec<[f32; 4]> = ctx.read_buffer(collided.positions(), (copies * n * 16) as u64).expect("read");
        assert!(kept.iter().enumerate().all(|(i, p)| p[..3] == at[i % n].to_array()), "{name}: the slots' positions");
        // Recycling the first copy takes each event's mass once; adding it back from the
        // positions read here restores the field but for the f32 rounding of the two adds.
        let k = n;
        let before: Vec<[f32; 4]> =
            got.iter().map(|g| [g.position[0], g.position[1], g.position[2], g.opacity]).collect();
        let field = gpu.static_masses().expect("read");
        let m = sim.particle_mass;
        let released = collided.recycle(k, &mut gpu).expect("recycle");
        assert_eq!(released, k as f32 * m, "{name}: the mass released");
        gpu.deposit_at(&at, m).expect("deposit");
        let back = gpu.static_masses().expect("read");
        let residue = back.iter().zip(&field).fold(0.0f32, |r, (&g, &b)| r.max((g - b).abs() / b.abs().max(m)));
        assert!(residue <= 1e-6, "{name}: residue {residue} of the node mass after the release and the deposit");
        let (rest, rest_sh) = read(&collided);
        assert_eq!(rest.len(), copies * n - k);
        for (j, g) in rest.iter().enumerate() {
            assert_eq!(
                [g.position[0], g.position[1], g.position[2], g.opacity],
                before[k + j],
                "{name}: slot {j} kept"
            );
            assert_eq!(rest_sh[j], sh[k + j]);
        }
        // A second drop copies back into the first pair.
        collided.drop_oldest(n / 2).expect("drop");
        let (rest2, _) = read(&collided);
        assert_eq!(rest2.len(), copies * n - k - n / 2);
        assert_eq!(rest2.first().map(|g| g.position), rest.get(n / 2).map(|g| g.position));
        sim.gpu = Some(gpu);
    }
}

fn size_trace(c: &[f32; 6]) -> f32 {
    c[0] + c[3] + c[5]
}

/// A deposit that leaves the fixed-point range is reported as an overflow, not wrapped: a
/// term too large for an `i32`, and sums that wrap past 2³¹.
#[test]
fn an_accumulation_overflow_is_reported_not_wrapped() {
    let Some(ctx) = crate::sim::gpu::tests::context() else { return };
    for (count, mass_factor) in [(1, 1e4f32), (3000, 400.0)] {
        let mut sim = state(10);
        sim.use_gpu(ctx.clone()).expect("gpu");
        let mut gpu = sim.gpu.take().expect("resident");
        let at = vec![Vec3::new(0.5, 0.5, 0.5); count];
        let err = gpu.deposit_at(&at, mass_factor * sim.particle_mass).expect_err("an overflow");
        assert!(matches!(err, crate::sim::gpu::GpuError::Overflow { .. }), "{count} × {mass_factor}: {err}");
    }
}

/// The built-in preset `name` at 32³ in the unit box with no mesh, `batch` particles a batch
/// emitted low (landing from frame ~10 on), on the GPU of `ctx`.
fn low_batches_on_gpu(
    ctx: &std::sync::Arc<crate::sim::gpu::GpuContext>,
    name: &str,
    batch: u32,
    seed: u64,
) -> WeatherSimulation {
    let mut preset = builtin_preset(name).expect("preset");
    preset.grid_resolution = 32;
    preset.emitter.rate = crate::effects::preset::EmissionRate::PerBatch(batch);
    preset.emitter.region.min = Vec3::new(0.2, 0.12, 0.2);
    preset.emitter.region.max = Vec3::new(0.8, 0.16, 0.8);
    let setup = SimulationSetup {
        preset: &preset,
        frame: SimFrame::from_parts(Quat::IDENTITY, Vec3::ZERO, 1.0, Vec3::ZERO).expect("frame"),
        stationary: &[],
        mesh: None,
        footprint: None,
        seed,
    };
    let mut sim = WeatherSimulation::new(setup).expect("setup");
    sim.use_gpu(ctx.clone()).expect("gpu");
    sim
}

/// A resident frame that records no moving particles waits on the device once: for the
/// status (with the survivors' signal speed, from which the next frame's plan kernel picks
/// its substeps with the batch's), the events' counts and the events together (a frame with
/// over twice the last frame's landings reads the rest in a second wait) — the first frame
/// too, which reduces the speed on the GPU before planning — over 60 frames of a snowfall
/// that lands from frame ~10 on, except the frames whose batch outgrew the buffers (the
/// state is read back and uploaded again, see `grow`). The speed left in the status is the
/// survivors' own.
#[test]
fn a_resident_frame_waits_on_the_device_once() {
    if crate::sim::gpu::tests::context().is_none() {
        return;
    }
    // A device of its own: the shared one counts the waits of the tests running beside it.
    let ctx = std::sync::Arc::new(crate::sim::gpu::GpuContext::headless().expect("a second device"));
    let mut sim = low_batches_on_gpu(&ctx, "snowfall", 300, 3);
    sim.set_reads_moving(false);
    let (mut landed, mut extra, mut waits, mut grown) = (0, 0, Vec::new(), 0);
    let capacity = |sim: &WeatherSimulation| sim.gpu.as_ref().map(|g| g.capacity());
    for _ in 0..60 {
        let (before, room) = (ctx.reads(), capacity(&sim));
        let r = sim.step().expect("step").record;
        let n = ctx.reads() - before;
        landed += r.freezes.len();
        if capacity(&sim) != room {
            grown += 1;
            continue;
        }
        // The speed carried into the next frame is the survivors' own (bit for bit).
        let (carried, fresh) = sim.gpu.as_mut().expect("on the GPU").speeds().expect("speeds");
        assert_eq!(carried.map(f32::to_bits), Some(fresh.to_bits()), "frame {}: carried speed", r.frame);
        waits.push(n);
        assert!((1..=2).contains(&n), "frame {}: {n} waits", r.frame);
        extra += usize::from(n == 2);
    }
    eprintln!("{landed} landed; waits per frame {waits:?}; {grown} frames grew the buffers");
    assert!(landed > 2000 && grown <= 3, "the snow lands ({landed}), the buffers grew {grown} times");
    assert!(extra <= 6, "{extra} frames needed a third wait: {waits:?}");
}

/// A frame recorded with fewer substeps than the CPU rule gives at its signal speed is
/// skipped whole on the GPU (nothing moves, nothing lands, the wetness does not dry) and
/// replayed with enough: a rainfall on a 32³ box whose every third frame is recorded with one
/// substep is, frame for frame, the run recorded by the rule — the same substeps (7 or more,
/// the reference count, so every forced frame is replayed), the same landings and bit-identical particles —
/// and it counts one replay per forced frame.
#[test]
fn a_frame_recorded_with_too_few_substeps_is_skipped_and_replayed_to_the_same_frame() {
    let Some(ctx) = crate::sim::gpu::tests::context() else { return };
    let run = |force: bool| {
        let mut sim = low_batches_on_gpu(&ctx, "rainfall", 200, 11);
        let mut frames = Vec::new();
        for f in 0..30 {
            if force && f % 3 == 1 {
                sim.gpu.as_mut().expect("on the GPU").record_substeps_next(1);
            }
            let out = sim.step().expect("step");
            frames.push((out.substeps, out.record.freezes.len(), out.record.positions, out.record.velocities));
        }
        let replays = sim.gpu_replays();
        (frames, replays, sim.totals().collided)
    };
    let (want, none, landed) = run(false);
    let (got, replays, _) = run(true);
    assert_eq!(none, 0, "the rule's own recording is never short");
    assert_eq!(replays, 10, "one replay per forced frame");
    assert!(landed > 100, "the rain lands ({landed})");
    for (f, (a, b)) in want.iter().zip(&got).enumerate() {
        assert!(a.0 >= 7, "frame {f}: {} substeps", a.0);
        assert_eq!((a.0, a.1), (b.0, b.1), "frame {f}: substeps and landings");
        let bits = |v: &[Vec3]| v.iter().flat_map(|p| p.to_array().map(f32::to_bits)).collect::<Vec<_>>();
        assert_eq!(bits(&a.2), bits(&b.2), "frame {f}: positions");
        assert_eq!(bits(&a.3), bits(&b.3), "frame {f}: velocities");
    }
}
