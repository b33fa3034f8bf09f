//! The GPU kernels against their CPU twins (module notes of [`super`]). Without an adapter
//! the tests skip with a message, and fail under `CI=true` (`.ci/run` installs lavapipe).

use std::sync::{Arc, OnceLock};

use glam::{Mat3, Vec3};

use super::{GpuContext, GpuSolver, P2gMethod};
use crate::rng::SplitMix64;
use crate::sim::{MaterialKind, MaterialParams, MaterialSpec, MpmSolver, SolverConfig};

/// The shared test device, or `None` (with a message) when no adapter opens — which fails
/// under `CI=true`.
pub(crate) fn context() -> Option<Arc<GpuContext>> {
    static CONTEXT: OnceLock<Option<Arc<GpuContext>>> = OnceLock::new();
    CONTEXT
        .get_or_init(|| match GpuContext::headless() {
            Ok(c) => {
                eprintln!("GPU tests on {}", c.adapter);
                Some(Arc::new(c))
            }
            Err(e) => {
                let ci = std::env::var("CI").is_ok_and(|v| v == "true");
                assert!(!ci, "CI=true but {e}");
                eprintln!("skipping the GPU solver tests: {e}");
                None
            }
        })
        .clone()
}

/// A solver with `n` particles of `kind` in a block, random velocities and deformations.
fn scene(kind: MaterialKind, n: usize, seed: u64, config: SolverConfig) -> MpmSolver {
    let mut s = MpmSolver::new(config).expect("solver");
    let spec = match kind {
        MaterialKind::Water => MaterialSpec::new(kind, 0.08, 0.45, 1000.0),
        MaterialKind::Sand => MaterialSpec::new(kind, 0.08, 0.3, 1600.0),
        _ => MaterialSpec::new(kind, 0.14, 0.2, 400.0),
    };
    let m = s.add_material(MaterialParams::new(&spec).expect("material")).expect("add");
    let mut rng = SplitMix64::new(seed);
    let xs: Vec<Vec3> =
        (0..n).map(|_| Vec3::new(rng.range_f32(0.3, 0.7), rng.range_f32(0.2, 0.5), rng.range_f32(0.3, 0.7))).collect();
    let vs: Vec<Vec3> = (0..n)
        .map(|_| Vec3::new(rng.range_f32(-1.0, 1.0), rng.range_f32(-2.0, 0.5), rng.range_f32(-1.0, 1.0)))
        .collect();
    s.add_particles(&xs, &vs, m).expect("particles");
    s
}

fn max_abs(m: Mat3) -> f32 {
    m.to_cols_array().iter().fold(0.0f32, |a, &b| a.max(b.abs()))
}

fn config(n: usize, ground: Option<f32>) -> SolverConfig {
    SolverConfig {
        resolution: n,
        gravity: Vec3::new(0.0, -9.8, 0.0),
        ground_height: ground,
        walls: true,
        dispersed: false,
    }
}

/// A CPU solver a few substeps into a run (so C, F and τ are not trivial), with scene mass.
fn warmed(kind: MaterialKind, n: usize, seed: u64) -> MpmSolver {
    let mut cpu = scene(kind, n, seed, config(32, Some(0.15)));
    let stationary = cpu.add_material(MaterialParams::stationary(1000.0).expect("stationary")).expect("add");
    let floor: Vec<Vec3> =
        (0..400).map(|i| Vec3::new(0.3 + 0.02 * (i % 20) as f32, 0.18, 0.3 + 0.02 * (i / 20) as f32)).collect();
    cpu.add_stationary_particles(&floor, stationary).expect("floor");
    for _ in 0..5 {
        cpu.substep(2e-4);
    }
    cpu
}

#[test]
fn p2g_sums_equal_the_cpu_within_the_fixed_point_bound() {
    let Some(ctx) = context() else { return };
    for kind in [MaterialKind::Snow, MaterialKind::Water, MaterialKind::Sand] {
        let mut cpu = warmed(kind, 3000, 1);
        let mut gpu = GpuSolver::from_cpu(ctx.clone(), &cpu).expect("upload");
        let dt = 2e-4;
        cpu.p2g(dt);
        gpu.p2g_only(dt).expect("p2g");
        let (mu, qu, _) = gpu.units();
        let sums = gpu.grid_sums().expect("read");
        let scale = cpu.grid().nodes().iter().fold(0.0f32, |a, n| a.max(n.abs().max_element()));
        let (mut worst_m, mut worst_q) = (0.0f32, 0.0f32);
        for (c, g) in cpu.grid().nodes().iter().zip(&sums) {
            worst_m = worst_m.max((c.w - g.w).abs());
            worst_q = worst_q.max((c.truncate() - g.truncate()).abs().max_element());
        }
        eprintln!(
            "{kind:?}: P2G worst |Δm| {worst_m:e} ({:.1} units), |Δ(mv)| {worst_q:e} ({:.1} units)",
            worst_m / mu,
            worst_q / qu
        );
        // At most ~150 terms land on a node here: 75 units of rounding, plus the CPU's f32.
        assert!(worst_m <= 100.0 * mu + 1e-6 * scale, "{kind:?}: mass off by {worst_m}");
        assert!(worst_q <= 100.0 * qu + 1e-6 * scale, "{kind:?}: momentum off by {worst_q}");
    }
}

#[test]
fn grid_update_equals_the_cpu() {
    let Some(ctx) = context() else { return };
    let mut cpu = warmed(MaterialKind::Snow, 3000, 2);
    let mut gpu = GpuSolver::from_cpu(ctx, &cpu).expect("upload");
    let dt = 2e-4;
    cpu.p2g(dt);
    gpu.p2g_only(dt).expect("p2g");
    cpu.grid_update(dt);
    gpu.grid_update_only(dt);
    let g = gpu.grid_velocities().expect("read");
    let (_, _, m_p) = gpu.units();
    let mut compared = 0;
    for (i, (c, g)) in cpu.grid().nodes().iter().zip(&g).enumerate() {
        assert_eq!(g.w, cpu.static_mass().mass()[i], "node {i}: the static mass is carried in w");
        if c.w > 0.01 * m_p {
            compared += 1;
            let d = (c.truncate() - g.truncate()).abs().max_element();
            assert!(d <= 2e-3 + 1e-5 * c.truncate().length(), "node {i}: v {} vs {}", c.truncate(), g.truncate());
        }
    }
    assert!(compared > 1000, "{compared} nodes compared");
}

#[test]
fn g2p_on_the_cpu_grid_equals_the_cpu() {
    let Some(ctx) = context() else { return };
    for kind in [MaterialKind::Snow, MaterialKind::Water, MaterialKind::Sand] {
        let mut cpu = warmed(kind, 2000, 3);
        let mut gpu = GpuSolver::from_cpu(ctx.clone(), &cpu).expect("upload");
        let dt = 2e-4;
        cpu.p2g(dt);
        cpu.grid_update(dt);
        // The GPU gathers from exactly the CPU's grid (its w: the static mass, as the kernel).
        let nodes: Vec<glam::Vec4> =
            cpu.grid().nodes().iter().zip(cpu.static_mass().mass()).map(|(n, &sm)| n.truncate().extend(sm)).collect();
        gpu.write_grid_velocities(&nodes);
        gpu.g2p_only(dt);
        cpu.g2p(dt);
        let p = gpu.particles().expect("read");
        let q = &cpu.particles;
        let tau_scale = q.tau.iter().map(|&t| max_abs(t)).fold(1.0f32, f32::max);
        let mut worst = [0.0f32; 5];
        for i in 0..p.x.len() {
            worst[0] = worst[0].max((p.x[i] - q.x[i]).abs().max_element());
            worst[1] = worst[1].max((p.v[i] - q.v[i]).abs().max_element());
            worst[2] = worst[2].max(max_abs(p.c[i] - q.c[i]));
            worst[3] = worst[3].max(max_abs(p.f[i] - q.f[i]));
            worst[4] = worst[4].max(max_abs(p.tau[i] - q.tau[i]) / tau_scale);
            assert!(
                (p.jp[i] - q.jp[i]).abs() <= 1e-4 * q.jp[i].abs().max(1.0),
                "{kind:?} {i}: Jp {} vs {}",
                p.jp[i],
                q.jp[i]
            );
        }
        eprintln!(
            "{kind:?}: G2P worst |Δx| {:e} |Δv| {:e} |ΔC| {:e} |ΔF| {:e} |Δτ|/max τ {:e}",
            worst[0], worst[1], worst[2], worst[3], worst[4]
        );
        assert!(
            worst[0] < 1e-6 && worst[1] < 1e-4 && worst[2] < 1e-2 && worst[3] < 1e-5 && worst[4] < 1e-3,
            "{kind:?}: {worst:?}"
        );
    }
}

#[test]
fn the_wgsl_svd_agrees_with_the_cpu_svd() {
    let Some(ctx) = context() else { return };
    let mut cpu = scene(MaterialKind::Water, 600, 4, config(16, None));
    let mut rng = SplitMix64::new(5);
    let m = |r: &mut SplitMix64, a: f32| Mat3::from_cols_array(&std::array::from_fn(|_| r.range_f32(-a, a)));
    for (i, f) in cpu.particles.f.iter_mut().enumerate() {
        *f = match i % 4 {
            0 => Mat3::IDENTITY + m(&mut rng, 0.05), // MPM's deformations: near a rotation
            1 => m(&mut rng, 1.0),                   // anything
            2 => {
                let a = m(&mut rng, 1.0);
                Mat3::from_cols(a.x_axis, a.y_axis, a.x_axis * 0.7 + a.y_axis * 1e-4) // nearly singular
            }
            _ => {
                Mat3::from_quat(glam::Quat::from_rotation_y(rng.range_f32(0.0, 6.0)))
                    * Mat3::from_diagonal(Vec3::new(1.0, 1.0, -0.98))
            } // inverted
        };
    }
    let mut gpu = GpuSolver::from_cpu(ctx, &cpu).expect("upload");
    let svds = gpu.svd_of_deformations().expect("svd");
    for (i, ((u, sigma, v), f)) in svds.iter().zip(&cpu.particles.f).enumerate() {
        let want = crate::svd::svd3(*f);
        let s0 = want.sigma.x.abs().max(1e-6);
        assert!((*sigma - want.sigma).abs().max_element() <= 2e-5 * s0, "{i}: σ {sigma} vs {}", want.sigma);
        let back = *u * Mat3::from_diagonal(*sigma) * v.transpose();
        assert!(max_abs(back - *f) <= 2e-5 * s0, "{i}: U Σ Vᵀ ≠ F");
        assert!((u.determinant() - 1.0).abs() < 1e-4 && (v.determinant() - 1.0).abs() < 1e-4, "{i}: not rotations");
        if i % 4 != 2 {
            let polar = want.u * want.v.transpose();
            assert!(max_abs(*u * v.transpose() - polar) < 1e-3, "{i}: polar factor");
        }
    }
}

#[test]
fn free_fall_is_the_closed_form_of_symplectic_euler() {
    let Some(ctx) = context() else { return };
    let cfg = SolverConfig {
        resolution: 32,
        gravity: Vec3::new(0.0, -9.8, 0.0),
        ground_height: None,
        walls: false,
        dispersed: false,
    };
    let mut cpu = MpmSolver::new(cfg).expect("solver");
    let water = cpu.add_material(MaterialParams::paper_rain()).expect("water");
    let v0 = Vec3::new(0.3, 0.5, -0.2);
    let xs: Vec<Vec3> = (0..512)
        .map(|i| {
            Vec3::new(0.4 + 0.01 * (i % 8) as f32, 0.6 + 0.01 * ((i / 8) % 8) as f32, 0.4 + 0.01 * (i / 64) as f32)
        })
        .collect();
    cpu.add_particles(&xs, &vec![v0; xs.len()], water).expect("particles");
    let mut gpu = GpuSolver::from_cpu(ctx, &cpu).expect("upload");
    let (k, dt) = (200u32, 2e-4f32);
    gpu.substeps(k, dt).expect("substeps");
    let p = gpu.particles().expect("read");
    let kf = k as f32;
    let drop = cfg.gravity * (dt * dt * kf * (kf + 1.0) / 2.0);
    for (i, (x, x0)) in p.x.iter().zip(&xs).enumerate() {
        let want = *x0 + v0 * (kf * dt) + drop;
        assert!((*x - want).length() < 2e-5, "{i}: {x} vs {want}");
        assert!((p.v[i] - (v0 + cfg.gravity * kf * dt)).length() < 1e-4, "{i}: v {}", p.v[i]);
    }
}

#[test]
fn a_short_snowfall_on_the_gpu_follows_the_cpu_run() {
    let Some(ctx) = context() else { return };
    let mut cfg = config(32, Some(0.15));
    cfg.dispersed = true;
    let mut cpu = scene(MaterialKind::Snow, 2000, 6, cfg);
    let mut gpu = GpuSolver::from_cpu(ctx, &cpu).expect("upload");
    for frame in 0..10 {
        let c = cpu.step_frame(4e-3).expect("cpu frame");
        let g = gpu.step_frame(4e-3).expect("gpu frame");
        assert_eq!(g, c.substeps, "frame {frame}: the same substeps");
    }
    let p = gpu.particles().expect("read");
    let q = &cpu.particles;
    let n = p.x.len() as f32;
    let mean = p.x.iter().zip(&q.x).map(|(a, b)| (*a - *b).length()).sum::<f32>() / n;
    let worst = p.x.iter().zip(&q.x).map(|(a, b)| (*a - *b).length()).fold(0.0f32, f32::max);
    let com = |x: &[Vec3]| x.iter().copied().sum::<Vec3>() / n;
    eprintln!(
        "after 10 frames: mean |Δx| {mean:e} m, worst {worst:e} m, centre of mass Δ {:e}",
        (com(&p.x) - com(&q.x)).length()
    );
    assert!(mean < 1e-4 && worst < 2e-3, "mean {mean}, worst {worst}");
    assert!((com(&p.x) - com(&q.x)).length() < 2e-5);
    assert_eq!(p.active, q.active);
}

#[test]
fn fixed_point_overflow_is_reported_not_wrapped() {
    let Some(ctx) = context() else { return };
    let mut cpu = MpmSolver::new(config(16, None)).expect("solver");
    let water = cpu.add_material(MaterialParams::paper_rain()).expect("water");
    // 1,500 particles on one point: its nearest node gets 0.42 × 1,500 > 512 particle masses.
    let xs = vec![Vec3::splat(0.5); 1500];
    cpu.add_particles(&xs, &vec![Vec3::ZERO; xs.len()], water).expect("particles");
    let mut ok = MpmSolver::new(config(16, None)).expect("solver");
    let water = ok.add_material(MaterialParams::paper_rain()).expect("water");
    ok.add_particles(&xs[..1000], &vec![Vec3::ZERO; 1000], water).expect("particles");
    for method in [P2gMethod::Scatter, P2gMethod::Gather] {
        let mut gpu = GpuSolver::from_cpu(ctx.clone(), &cpu).expect("upload");
        gpu.set_p2g_method(method);
        let err = gpu.p2g_only(1e-4).expect_err("overflow");
        assert!(err.to_string().contains("overflow"), "{method:?}: {err}");
        // 1,000 are within range.
        let mut gpu = GpuSolver::from_cpu(ctx.clone(), &ok).expect("upload");
        gpu.set_p2g_method(method);
        gpu.p2g_only(1e-4).unwrap_or_else(|e| panic!("{method:?}: in range: {e}"));
    }
}

/// Block of a particle's stencil base, as `mpm_bin.wgsl` and `sim::blocks` bin it.
fn block_of(x: Vec3, n: usize) -> usize {
    let nb = n.div_ceil(crate::sim::blocks::BLOCK);
    let b = crate::sim::kernel::stencil_base(x, n as f32).map(|c| c.clamp(0, n as i32 - 1) as usize / 4);
    (b[0] * nb + b[1]) * nb + b[2]
}

#[test]
fn the_gpu_bins_are_a_counting_sort_of_the_active_particles_by_block() {
    let Some(ctx) = context() else { return };
    let mut cpu = warmed(MaterialKind::Snow, 5000, 7);
    // Some particles inactive: the bins leave them out.
    for i in (0..cpu.particles.len()).step_by(7) {
        cpu.particles.active[i] = false;
    }
    let mut gpu = GpuSolver::from_cpu(ctx, &cpu).expect("upload");
    gpu.set_p2g_method(P2gMethod::Gather);
    gpu.p2g_only(2e-4).expect("p2g");
    let (starts, sorted) = gpu.bins().expect("bins");
    let n = cpu.config().resolution;
    let blocks = starts.len() - 1;
    let mut want = vec![0u32; blocks + 1];
    let active: Vec<usize> = (0..cpu.particles.len()).filter(|&i| cpu.particles.active[i]).collect();
    for &i in &active {
        want[block_of(cpu.particles.x[i], n) + 1] += 1;
    }
    for b in 0..blocks {
        want[b + 1] += want[b];
    }
    assert_eq!(starts, want, "block starts are the prefix sums of the counts");
    let mut seen = vec![false; cpu.particles.len()];
    for b in 0..blocks {
        for &p in &sorted[starts[b] as usize..starts[b + 1] as usize] {
            assert_eq!(block_of(cpu.particles.x[p as usize], n), b, "particle {p} binned in block {b}");
            assert!(!std::mem::replace(&mut seen[p as usize], true), "particle {p} twice");
        }
    }
    assert_eq!(sorted.len(), active.len());
    assert!(active.iter().all(|&i| seen[i]), "every active particle is binned");
}

#[test]
fn the_gather_p2g_gives_the_scatter_sums() {
    let Some(ctx) = context() else { return };
    for kind in [MaterialKind::Snow, MaterialKind::Water, MaterialKind::Sand] {
        let cpu = warmed(kind, 4000, 8);
        let sums = |method: P2gMethod| {
            let mut gpu = GpuSolver::from_cpu(ctx.clone(), &cpu).expect("upload");
            gpu.set_p2g_method(method);
            gpu.p2g_only(2e-4).expect("p2g");
            gpu.grid_sums().expect("read")
        };
        let (scatter, gather) = (sums(P2gMethod::Scatter), sums(P2gMethod::Gather));
        let (mu, qu) = {
            let gpu = GpuSolver::from_cpu(ctx.clone(), &cpu).expect("upload");
            let (mu, qu, _) = gpu.units();
            (mu, qu)
        };
        let nonzero = scatter.iter().filter(|s| s.w != 0.0).count();
        let differ = scatter.iter().zip(&gather).filter(|(a, b)| a != b).count();
        // Worst difference in units of the fixed point (the sums are integers × unit).
        let worst = scatter.iter().zip(&gather).fold(0.0f32, |w, (a, b)| {
            let d = *a - *b;
            w.max((d.w / mu).abs()).max((d.truncate() / qu).abs().max_element())
        });
        eprintln!("{kind:?}: {nonzero} nodes with mass; {differ} differ, by at most {worst} units");
        assert!(nonzero > 1000, "{nonzero} nodes with mass");
        // The same terms with the same rounding, summed as integers: the same sums, but for
        // a term that the two shaders' compiled f32 arithmetic (fused multiply-adds placed
        // differently) puts on the other side of a rounding boundary: ±1 unit per such term.
        assert!(worst <= 3.0, "{kind:?}: gather and scatter sums differ by {worst} units");
        assert!(differ * 100 <= nonzero, "{kind:?}: {differ} of {nonzero} nodes differ");
    }
}

#[test]
fn a_snowfall_with_the_gather_p2g_is_the_scatter_run() {
    let Some(ctx) = context() else { return };
    let mut cfg = config(32, Some(0.15));
    cfg.dispersed = true;
    let cpu = scene(MaterialKind::Snow, 2000, 9, cfg);
    let run = |method: P2gMethod| {
        let mut gpu = GpuSolver::from_cpu(ctx.clone(), &cpu).expect("upload");
        gpu.set_p2g_method(method);
        let substeps: Vec<u32> = (0..5).map(|_| gpu.step_frame(4e-3).expect("frame")).collect();
        (substeps, gpu.particles().expect("read"))
    };
    let (a, b) = (run(P2gMethod::Scatter), run(P2gMethod::Gather));
    assert_eq!(a.0, b.0, "substeps");
    let dx = a.1.x.iter().zip(&b.1.x).map(|(p, q)| (*p - *q).length()).fold(0.0f32, f32::max);
    let df = a.1.f.iter().zip(&b.1.f).map(|(p, q)| max_abs(*p - *q)).fold(0.0f32, f32::max);
    eprintln!("after 5 frames, gather vs scatter: worst |Δx| {dx:e} m, |ΔF| {df:e}");
    // Unit-sized differences of a few sums (see the test above) move particles by far less
    // than the fixed point's own velocity bound integrated over the run (sim::gpu::fixed).
    assert!(dx < 1e-5 && df < 1e-4, "|Δx| {dx}, |ΔF| {df}");
    assert!(a.1.active == b.1.active, "the same particles active");
}

#[test]
fn the_mpm_shaders_use_the_rust_constants() {
    use crate::wgsl_consts::wgsl_constant;
    let common = include_str!("../../../shaders/mpm_common.wgsl");
    let g2p = include_str!("../../../shaders/mpm_g2p.wgsl");
    let grid = include_str!("../../../shaders/mpm_grid.wgsl");
    let value = |src: &str, name: &str| -> f64 {
        let v = wgsl_constant(src, name).unwrap_or_else(|| panic!("no const {name} in the shader"));
        assert_eq!(v.len(), 1, "{name} is a scalar");
        v[0]
    };
    let f32s = [
        (common, "NO_GROUND", super::solver::NO_GROUND),
        (g2p, "JP_MIN", crate::sim::constitutive::JP_MIN),
        (g2p, "JP_MAX", crate::sim::constitutive::JP_MAX),
        (g2p, "SAND_MIN_SIGMA", crate::sim::constitutive::SAND_MIN_SIGMA),
        (g2p, "SAND_NORM_EPS", crate::sim::constitutive::SAND_NORM_EPS),
    ];
    for (src, name, rust) in f32s {
        assert_eq!(value(src, name) as f32, rust, "{name}");
    }
    let ints = [
        (common, "FLAG_ACTIVE", u64::from(super::solver::FLAG_ACTIVE)),
        (common, "MATERIAL_MASK", u64::from(super::solver::MATERIAL_MASK)),
        (common, "STATUS_MAX_SPEED", super::solver::STATUS_MAX_SPEED as u64),
        (common, "WORKGROUP", u64::from(super::solver::WORKGROUP)),
        (common, "BLOCK", crate::sim::blocks::BLOCK as u64),
        (grid, "BOUNDARY_CELLS", crate::sim::grid::BOUNDARY_CELLS as u64),
    ];
    for (src, name, rust) in ints {
        assert_eq!(value(src, name), rust as f64, "{name}");
    }
    // The materials table, sized on both sides.
    let materials = common.split("array<Material, ").nth(1).and_then(|s| s.split('>').next());
    assert_eq!(materials, Some(super::solver::MAX_MATERIALS.to_string().as_str()), "MAX_MATERIALS");
}
