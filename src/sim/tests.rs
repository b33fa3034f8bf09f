//! Solver tests that need the internals: P2G conservation, APIC reproduction of rigid fields,
//! and a slow, obvious serial twin of the substep that iterates stationary particles literally.

use glam::{DVec3, Mat3, Vec3};

use super::constitutive;
use super::kernel::{STENCIL, Stencil};
use super::material::MaterialParams;
use super::solver::{MpmSolver, SolverConfig};
use crate::rng::SplitMix64;

fn open_config(n: usize) -> SolverConfig {
    SolverConfig { resolution: n, gravity: Vec3::ZERO, ground_height: None, walls: false, dispersed: false }
}

fn cube(rng: &mut SplitMix64, lo: Vec3, hi: Vec3, count: usize) -> Vec<Vec3> {
    (0..count)
        .map(|_| Vec3::new(rng.range_f32(lo.x, hi.x), rng.range_f32(lo.y, hi.y), rng.range_f32(lo.z, hi.z)))
        .collect()
}

fn grid_totals(solver: &MpmSolver) -> (f64, DVec3) {
    let nodes = solver.grid().nodes();
    (nodes.iter().map(|n| f64::from(n.w)).sum(), nodes.iter().map(|n| n.truncate().as_dvec3()).sum())
}

#[test]
fn p2g_conserves_mass_and_momentum_with_affine_and_stress_terms() {
    let mut rng = SplitMix64::new(1);
    let mut solver = MpmSolver::new(open_config(32)).unwrap();
    let snow = solver.add_material(MaterialParams::paper_snow()).unwrap();
    let x = cube(&mut rng, Vec3::splat(0.3), Vec3::splat(0.7), 400);
    let v: Vec<Vec3> = (0..x.len()).map(|_| Vec3::new(rng.normal_f32(), rng.normal_f32(), rng.normal_f32())).collect();
    solver.add_particles(&x, &v, snow).unwrap();
    let random_mat =
        |rng: &mut SplitMix64, s: f32| Mat3::from_cols_array(&std::array::from_fn(|_| s * rng.normal_f32()));
    {
        let p = &mut solver.particles;
        for i in 0..p.len() {
            p.c[i] = random_mat(&mut rng, 20.0);
            p.tau[i] = random_mat(&mut rng, 1e4);
        }
    }
    let dt = 3e-4;
    solver.bins.bin(&solver.particles.key);
    solver.p2g(dt);
    let (m_grid, p_grid) = grid_totals(&solver);
    let m_particles = solver.active_mass();
    assert!((m_grid - m_particles).abs() <= 1e-6 * m_particles, "mass {m_grid} vs {m_particles}");
    // Scale of the cancelling affine terms: Σ_p |A_p| dx.
    let p_particles = solver.momentum();
    let tol = 1e-5 * (p_particles.length() + 1.0) * m_particles;
    assert!((p_grid - p_particles).length() <= tol, "momentum {p_grid} vs {p_particles}");
}

#[test]
fn uniform_translation_is_reproduced_exactly_on_the_grid() {
    let mut rng = SplitMix64::new(2);
    let mut solver = MpmSolver::new(open_config(32)).unwrap();
    let snow = solver.add_material(MaterialParams::paper_snow()).unwrap();
    let x = cube(&mut rng, Vec3::splat(0.4), Vec3::splat(0.6), 300);
    let v0 = Vec3::new(0.5, -0.25, 1.0); // powers of two: the mass-weighted mean is exact
    solver.add_particles(&x, &vec![v0; x.len()], snow).unwrap();
    solver.bins.bin(&solver.particles.key);
    solver.p2g(1e-4);
    solver.grid_update(1e-4);
    for node in solver.grid().nodes().iter().filter(|n| n.w > 0.0) {
        assert_eq!(node.truncate(), v0);
    }
    solver.g2p(1e-4);
    for (v, c) in solver.velocities().iter().zip(solver.affine_velocities()) {
        assert!((*v - v0).length() <= 1e-6, "v = {v}");
        assert!(c.to_cols_array().iter().all(|x| x.abs() < 1e-4), "C = {c:?}");
    }
}

#[test]
fn rigid_rotation_field_gives_c_equal_to_grad_v() {
    let mut rng = SplitMix64::new(3);
    let mut solver = MpmSolver::new(open_config(32)).unwrap();
    let snow = solver.add_material(MaterialParams::paper_snow()).unwrap();
    let centre = Vec3::splat(0.5);
    let omega = Vec3::new(0.3, -1.2, 2.0);
    let grad_v = Mat3::from_cols(omega.cross(Vec3::X), omega.cross(Vec3::Y), omega.cross(Vec3::Z));
    let x = cube(&mut rng, Vec3::splat(0.4), Vec3::splat(0.6), 400);
    let v: Vec<Vec3> = x.iter().map(|&p| omega.cross(p - centre)).collect();
    solver.add_particles(&x, &v, snow).unwrap();
    solver.particles.c.fill(grad_v);
    let dt = 1e-5;
    solver.bins.bin(&solver.particles.key);
    solver.p2g(dt);
    solver.grid_update(dt);
    let (n, dx) = (solver.grid().resolution(), solver.dx());
    for (idx, node) in solver.grid().nodes().iter().enumerate().filter(|(_, n)| n.w > 0.0) {
        let xi = Vec3::new((idx / (n * n)) as f32, ((idx / n) % n) as f32, (idx % n) as f32) * dx;
        let expected = omega.cross(xi - centre);
        assert!((node.truncate() - expected).length() < 2e-5, "grid v {} vs {expected}", node.truncate());
    }
    let before = x.clone();
    solver.g2p(dt);
    for ((c, v), x) in solver.affine_velocities().iter().zip(solver.velocities()).zip(&before) {
        let err = (*c - grad_v).to_cols_array().iter().fold(0.0f32, |m, e| m.max(e.abs()));
        assert!(err < 1e-3, "C − ∇v = {err}");
        assert!((*v - omega.cross(*x - centre)).length() < 2e-5);
    }
}

/// One particle of the serial twin; stationary ones have `v = 0`, `C = 0`, `τ = 0`, `F = I`.
#[derive(Clone)]
struct TwinParticle {
    x: Vec3,
    v: Vec3,
    c: Mat3,
    f: Mat3,
    jp: f32,
    tau: Mat3,
    material: MaterialParams,
    stationary: bool,
}

/// The reference substep written the obvious way (serial, f64 grid sums, stationary particles
/// iterated like every other particle), sticky ground and no walls.
fn twin_substep(particles: &mut [TwinParticle], n: usize, dt: f32, gravity: Vec3, ground: f32) -> Vec<f64> {
    let (dx, inv_dx) = (1.0 / n as f32, n as f32);
    let vol = dx * dx * dx;
    let mut m = vec![0.0f64; n * n * n];
    let mut mv = vec![DVec3::ZERO; n * n * n];
    let node = |s: &Stencil, o: [usize; 3]| {
        let ijk = [0, 1, 2].map(|d| (s.base[d] + o[d] as i32) as usize);
        ((ijk[0] * n + ijk[1]) * n + ijk[2], Vec3::new(o[0] as f32, o[1] as f32, o[2] as f32) - s.fx)
    };
    for p in particles.iter() {
        let s = Stencil::new(p.x, inv_dx);
        let mass = p.material.density * vol;
        let affine = p.c * mass - p.tau * (dt * vol * 4.0 * inv_dx * inv_dx);
        for o in (0..27).map(|k| [k / 9, (k / 3) % 3, k % 3]) {
            let (i, d) = node(&s, o);
            let w = f64::from(s.weight(o));
            m[i] += w * f64::from(mass);
            mv[i] += w * (p.v * mass + affine * (d * dx)).as_dvec3();
        }
    }
    let v: Vec<Vec3> = (0..m.len())
        .map(|i| {
            let sticky = ((i / n) % n) as f32 * dx < ground;
            if m[i] > 0.0 && !sticky { (mv[i] / m[i]).as_vec3() + dt * gravity } else { Vec3::ZERO }
        })
        .collect();
    for p in particles.iter_mut().filter(|p| !p.stationary) {
        let s = Stencil::new(p.x, inv_dx);
        let (mut vp, mut c) = (Vec3::ZERO, Mat3::ZERO);
        for o in (0..27).map(|k| [k / 9, (k / 3) % 3, k % 3]) {
            let (i, d) = node(&s, o);
            let w = s.weight(o);
            vp += w * v[i];
            c += Mat3::from_cols(v[i] * d.x, v[i] * d.y, v[i] * d.z) * (4.0 * inv_dx * w);
        }
        p.v = vp;
        p.c = c;
        p.x += dt * vp;
        let state = constitutive::update(&p.material, (Mat3::IDENTITY + dt * c) * p.f, p.jp);
        (p.f, p.jp, p.tau) = (state.f, state.jp, state.tau);
    }
    m
}

#[test]
fn static_mass_field_is_equivalent_to_iterating_stationary_particles() {
    let (n, ground, gravity) = (16, 0.15, Vec3::new(0.0, -9.8, 0.0));
    let mut rng = SplitMix64::new(4);
    let snow_params = MaterialParams::paper_snow();
    let stationary_params = MaterialParams::stationary(1000.0).unwrap();
    let block = cube(&mut rng, Vec3::new(0.3, 0.2, 0.3), Vec3::new(0.7, 0.35, 0.7), 300);
    let snow_x = cube(&mut rng, Vec3::new(0.4, 0.38, 0.4), Vec3::new(0.6, 0.48, 0.6), 200);
    let snow_v = vec![Vec3::new(0.3, -2.0, 0.0); snow_x.len()];

    let mut solver = MpmSolver::new(SolverConfig {
        resolution: n,
        gravity,
        ground_height: Some(ground),
        walls: false,
        dispersed: false,
    })
    .unwrap();
    let snow = solver.add_material(snow_params).unwrap();
    let scene = solver.add_material(stationary_params).unwrap();
    solver.add_stationary_particles(&block, scene).unwrap();
    solver.add_particles(&snow_x, &snow_v, snow).unwrap();

    let mut twin: Vec<TwinParticle> = block
        .iter()
        .map(|&x| (x, Vec3::ZERO, stationary_params, true))
        .chain(snow_x.iter().zip(&snow_v).map(|(&x, &v)| (x, v, snow_params, false)))
        .map(|(x, v, material, stationary)| TwinParticle {
            x,
            v,
            c: Mat3::ZERO,
            f: Mat3::IDENTITY,
            jp: material.initial_jp(),
            tau: Mat3::ZERO,
            material,
            stationary,
        })
        .collect();

    let dt = 1e-3;
    for step in 0..30 {
        solver.substep(dt);
        let twin_mass = twin_substep(&mut twin, n, dt, gravity, ground);
        // The grid pass writes the nodes the occupied blocks cover (all that G2P reads), and
        // leaves every other node zero.
        for (idx, (a, b)) in solver.grid().nodes().iter().zip(&twin_mass).enumerate() {
            if solver.bins.node_written([idx / (n * n), (idx / n) % n, idx % n]) {
                assert!((f64::from(a.w) - b).abs() <= 1e-5 * b.max(1e-3), "step {step}: node mass {} vs {b}", a.w);
            } else {
                assert_eq!(*a, glam::Vec4::ZERO, "step {step}: node {idx} outside the occupied regions");
            }
        }
    }
    let moving = &twin[block.len()..];
    let mut slowed = 0;
    for (i, t) in moving.iter().enumerate() {
        let (x, v) = (solver.positions()[i], solver.velocities()[i]);
        assert!((x - t.x).length() < 1e-5, "particle {i}: x {x} vs {}", t.x);
        assert!((v - t.v).length() < 1e-3, "particle {i}: v {v} vs {}", t.v);
        slowed += usize::from(t.v.y > -2.0);
    }
    assert!(slowed > 20, "the snow reached the stationary block ({slowed} slowed)");
    let stationary_field: f64 = solver.static_mass().mass().iter().map(|&m| f64::from(m)).sum();
    let expected = block.len() as f64 * f64::from(stationary_params.density) / (n as f64).powi(3);
    assert!((stationary_field - expected).abs() < 1e-6 * expected);
    assert_eq!(STENCIL, 3);
}

/// A few clusters of snow flying in different directions (some into the walls and the sticky
/// ground) over a static-mass obstacle: the pass over the occupied blocks' regions must give
/// the same particles, bit for bit, as the pass over the whole grid, and the same nodes where
/// it writes (zero elsewhere, never a stale value).
#[test]
fn occupied_region_grid_pass_is_bit_identical_to_the_full_grid_pass() {
    let n = 32;
    let config = SolverConfig {
        resolution: n,
        gravity: Vec3::new(0.0, -9.8, 0.0),
        ground_height: Some(0.12),
        walls: true,
        dispersed: false,
    };
    let mut rng = SplitMix64::new(7);
    let mut solver = MpmSolver::new(config).unwrap();
    let snow = solver.add_material(MaterialParams::paper_snow()).unwrap();
    let rock = solver.add_material(MaterialParams::stationary(1500.0).unwrap()).unwrap();
    let obstacle = cube(&mut rng, Vec3::new(0.4, 0.1, 0.4), Vec3::new(0.6, 0.25, 0.6), 400);
    solver.add_stationary_particles(&obstacle, rock).unwrap();
    let clusters = [
        (Vec3::new(0.45, 0.35, 0.45), Vec3::new(0.55, 0.42, 0.55), Vec3::new(0.0, -3.0, 0.0)),
        (Vec3::new(0.1, 0.6, 0.15), Vec3::new(0.18, 0.7, 0.22), Vec3::new(-4.0, 1.0, 0.5)),
        (Vec3::new(0.7, 0.2, 0.75), Vec3::new(0.8, 0.3, 0.85), Vec3::new(5.0, -2.0, 3.0)),
        (Vec3::new(0.3, 0.8, 0.7), Vec3::new(0.34, 0.84, 0.74), Vec3::new(2.0, 0.0, -6.0)),
    ];
    for (lo, hi, v) in clusters {
        let x = cube(&mut rng, lo, hi, 150);
        let vs: Vec<Vec3> = x.iter().map(|_| v + 0.3 * Vec3::new(rng.normal_f32(), rng.normal_f32(), 0.0)).collect();
        solver.add_particles(&x, &vs, snow).unwrap();
    }
    let mut reference = solver.clone();
    let bits3 = |v: &[Vec3]| v.iter().flat_map(|x| x.to_array().map(f32::to_bits)).collect::<Vec<_>>();
    let bits33 = |m: &[Mat3]| m.iter().flat_map(|x| x.to_cols_array().map(f32::to_bits)).collect::<Vec<_>>();
    let dt = 5e-4;
    let mut blocks_seen = std::collections::BTreeSet::new();
    for step in 0..60 {
        solver.substep(dt);
        reference.substep_full_grid(dt);
        blocks_seen.insert(solver.occupied_blocks());
        assert_eq!(bits3(solver.positions()), bits3(reference.positions()), "step {step}: x");
        assert_eq!(bits3(solver.velocities()), bits3(reference.velocities()), "step {step}: v");
        assert_eq!(bits33(solver.affine_velocities()), bits33(reference.affine_velocities()), "step {step}: C");
        assert_eq!(bits33(solver.deformation_gradients()), bits33(reference.deformation_gradients()), "step {step}: F");
        let jp = |s: &MpmSolver| s.plastic_state().iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(jp(&solver), jp(&reference), "step {step}: Jp");
        assert_eq!(solver.active(), reference.active(), "step {step}: active");
        assert_eq!(solver.take_left(), reference.take_left(), "step {step}: left");
        let (fast, full) = (solver.grid().nodes(), reference.grid().nodes());
        let mut written = 0;
        for (idx, (a, b)) in fast.iter().zip(full).enumerate() {
            if solver.bins.node_written([idx / (n * n), (idx / n) % n, idx % n]) {
                written += 1;
                assert_eq!(a.to_array().map(f32::to_bits), b.to_array().map(f32::to_bits), "step {step}: node {idx}");
            } else {
                assert_eq!(*a, glam::Vec4::ZERO, "step {step}: stale node {idx}");
            }
        }
        assert!(written < fast.len() / 2, "step {step}: {written} of {} nodes written", fast.len());
    }
    assert!(blocks_seen.len() > 3, "the clusters moved across blocks: {blocks_seen:?}");
    let v_mean = solver.momentum().length();
    assert!(v_mean.is_finite() && solver.active_count() > 0);
}

/// Instruction-count workload (run under callgrind, one thread): 20k snow particles in three
/// falling clusters at 64³, 13 substeps; `MPM_GRID_PASS=full` takes the full-grid pass.
#[test]
#[ignore = "benchmark: run in release under callgrind"]
fn bench_clustered_grid_pass() {
    let config = SolverConfig {
        resolution: 64,
        gravity: Vec3::new(0.0, -9.8, 0.0),
        ground_height: Some(0.05),
        walls: true,
        dispersed: false,
    };
    let mut rng = SplitMix64::new(11);
    let mut solver = MpmSolver::new(config).unwrap();
    let snow = solver.add_material(MaterialParams::paper_snow()).unwrap();
    for lo in [Vec3::new(0.2, 0.5, 0.2), Vec3::new(0.6, 0.3, 0.3), Vec3::new(0.4, 0.7, 0.65)] {
        let x = cube(&mut rng, lo, lo + Vec3::splat(0.15), 6667);
        solver.add_particles(&x, &vec![Vec3::new(0.0, -1.0, 0.0); x.len()], snow).unwrap();
    }
    let full = std::env::var("MPM_GRID_PASS").is_ok_and(|s| s == "full");
    for _ in 0..13 {
        if full { solver.substep_full_grid(4e-3 / 13.0) } else { solver.substep(4e-3 / 13.0) }
    }
    eprintln!("full = {full}, occupied blocks {}, momentum {}", solver.occupied_blocks(), solver.momentum());
}
