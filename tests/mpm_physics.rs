//! Physics checks of the MLS-MPM solver through its public API (mpm.md §6): closed-form free
//! fall, momentum balance, CFL time step, dam break against the Ritter bound, sand angle of
//! repose, long-run stability on a stationary block, determinism across thread counts, and
//! particles leaving the box. Grids are 32³ with a few hundred to a few thousand particles.

use bevy_splat_weather::glam::{DVec3, Mat3, Vec3};
use bevy_splat_weather::rng::SplitMix64;
use bevy_splat_weather::sim::{CFL, MaterialParams, MpmSolver, SimError, SolverConfig};

const G: f32 = 9.8;

fn config(n: usize, ground: Option<f32>, walls: bool) -> SolverConfig {
    SolverConfig { resolution: n, gravity: Vec3::new(0.0, -G, 0.0), ground_height: ground, walls, dispersed: false }
}

/// A regular lattice of the given spacing filling the box `[lo, hi]`.
fn lattice(lo: Vec3, hi: Vec3, spacing: f32) -> Vec<Vec3> {
    let count = ((hi - lo) / spacing).floor().as_uvec3();
    let mut out = Vec::new();
    for i in 0..count.x {
        for j in 0..count.y {
            for k in 0..count.z {
                out.push(lo + (Vec3::new(i as f32, j as f32, k as f32) + 0.5) * spacing);
            }
        }
    }
    out
}

fn centre_of_mass(solver: &MpmSolver) -> DVec3 {
    let xs = solver.positions();
    xs.iter().map(|x| x.as_dvec3()).sum::<DVec3>() / xs.len() as f64
}

#[test]
fn free_fall_of_a_snow_cube_matches_the_closed_form() {
    let mut solver = MpmSolver::new(config(32, None, true)).unwrap();
    let snow = solver.add_material(MaterialParams::paper_snow()).unwrap();
    let x0 = lattice(Vec3::new(0.4, 0.6, 0.4), Vec3::new(0.55, 0.75, 0.55), 1.0 / 64.0);
    let v0 = Vec3::new(0.3, 0.5, -0.2);
    solver.add_particles(&x0, &vec![v0; x0.len()], snow).unwrap();
    let c0 = centre_of_mass(&solver);
    let (dt, steps) = (5e-4f32, 200u32);
    for _ in 0..steps {
        solver.substep(dt);
    }
    let n = f64::from(steps);
    let (dt, v0) = (f64::from(dt), v0.as_dvec3());
    let expected = c0 + n * dt * v0 + DVec3::new(0.0, -f64::from(G), 0.0) * dt * dt * n * (n + 1.0) / 2.0;
    let err = (centre_of_mass(&solver) - expected).length();
    println!(
        "free fall: centre-of-mass error {err:.3e} m after {steps} substeps ({:.3} m travelled)",
        (expected - c0).length()
    );
    assert!(err < 2e-5, "centre of mass off by {err}");
    for (f, c) in solver.deformation_gradients().iter().zip(solver.affine_velocities()) {
        assert!((*f - Mat3::IDENTITY).to_cols_array().iter().all(|e| e.abs() < 1e-4), "F = {f:?}");
        assert!(c.to_cols_array().iter().all(|e| e.abs() < 1e-2), "C = {c:?}");
    }
}

#[test]
fn one_substep_without_boundaries_changes_momentum_by_dt_g_total_mass() {
    let mut solver = MpmSolver::new(config(32, None, false)).unwrap();
    let snow = solver.add_material(MaterialParams::paper_snow()).unwrap();
    let mut rng = SplitMix64::new(12);
    let x = lattice(Vec3::splat(0.35), Vec3::splat(0.6), 1.0 / 64.0);
    let v: Vec<Vec3> = x.iter().map(|_| Vec3::new(rng.normal_f32(), rng.normal_f32(), rng.normal_f32())).collect();
    solver.add_particles(&x, &v, snow).unwrap();
    let dt = 2e-4;
    for _ in 0..3 {
        solver.substep(dt); // build up C, F and stress so the affine and stress terms are non-zero
    }
    let before = solver.momentum();
    solver.substep(dt);
    let change = solver.momentum() - before;
    let expected = DVec3::new(0.0, -f64::from(G), 0.0) * f64::from(dt) * solver.active_mass();
    let scale = solver.active_mass() * 1.0; // Σ m |v| with |v| ~ 1 m/s
    assert!((change - expected).length() < 1e-5 * scale, "ΔP = {change}, expected {expected}");
}

#[test]
fn paper_snow_at_64_cubed_takes_13_substeps_per_frame_within_the_cfl_bound() {
    let mut solver = MpmSolver::new(config(64, Some(0.05), true)).unwrap();
    let snow = solver.add_material(MaterialParams::paper_snow()).unwrap();
    let x = lattice(Vec3::new(0.45, 0.8, 0.45), Vec3::new(0.55, 0.85, 0.55), 1.0 / 128.0);
    solver.add_particles(&x, &vec![Vec3::new(0.0, -0.5, 0.0); x.len()], snow).unwrap();
    let report = solver.step_frame(4e-3).unwrap();
    assert_eq!(report.substeps, 13);
    assert_eq!((solver.last_substeps(), solver.last_dt()), (13, 4e-3 / 13.0));
    let c = MaterialParams::paper_snow().wave_speed(1.0);
    assert!(report.dt * c <= CFL / 64.0, "dt {} exceeds the CFL bound", report.dt);

    // A fast particle tightens the bound; the chosen dt still respects it.
    let fast = solver.add_particles(&[Vec3::splat(0.5)], &[Vec3::new(40.0, 0.0, 0.0)], snow).unwrap();
    let report = solver.step_frame(4e-3).unwrap();
    let v_max = solver.velocities()[fast.start].length().max(40.0);
    assert!(report.substeps > 13 && report.dt * v_max <= CFL / 64.0 * 1.0001, "{report:?}");
    assert!(report.dt <= report.dt_cfl);
}

#[test]
fn water_dam_break_front_never_outruns_the_ritter_bound() {
    let n = 32;
    let dx = 1.0 / n as f32;
    let mut solver = MpmSolver::new(config(n, None, true)).unwrap();
    let water = solver.add_material(MaterialParams::paper_rain()).unwrap();
    let (a, h) = (0.15f32, 0.3f32);
    let lo = Vec3::new(3.0 * dx, 3.0 * dx, 0.1);
    let x = lattice(lo, lo + Vec3::new(a, h, 0.2), dx / 2.0);
    solver.add_particles(&x, &vec![Vec3::ZERO; x.len()], water).unwrap();
    let x0 = lo.x + a;
    let ritter_speed = 2.0 * (G * h).sqrt();
    let (mut t, mut front) = (0.0f32, 0.0f32);
    for _ in 0..36 {
        t += solver.step_frame(4e-3).unwrap().dt * solver.last_substeps() as f32;
        front = solver.positions().iter().map(|p| p.x).fold(f32::MIN, f32::max);
        // The lattice's outer particles sit half a spacing inside x0; allow one cell of kernel width.
        assert!(front <= x0 + ritter_speed * t + dx, "t = {t}: front {front} beyond Ritter {}", x0 + ritter_speed * t);
    }
    println!("dam break: front {:.3} m at t = {t:.3} s, Ritter bound {:.3} m", front - x0, ritter_speed * t);
    assert!(front - x0 > 0.5 * a, "the column collapsed (front advanced {})", front - x0);
}

#[test]
fn sand_column_collapses_to_an_angle_of_repose_near_its_friction_angle() {
    let n = 32;
    let dx = 1.0 / n as f32;
    let ground = 0.1f32;
    let phi = 30.0f32;
    let mut solver = MpmSolver::new(config(n, Some(ground), true)).unwrap();
    let sand = solver.add_material(MaterialParams::sand(phi).unwrap()).unwrap();
    let (r0, h0) = (0.08f32, 0.24f32);
    let axis = Vec3::new(0.5, 0.0, 0.5);
    let x: Vec<Vec3> =
        lattice(Vec3::new(0.5 - r0, ground, 0.5 - r0), Vec3::new(0.5 + r0, ground + h0, 0.5 + r0), dx / 2.0)
            .into_iter()
            .filter(|p| (*p - axis).with_y(0.0).length() <= r0)
            .collect();
    solver.add_particles(&x, &vec![Vec3::ZERO; x.len()], sand).unwrap();
    for _ in 0..125 {
        solver.step_frame(4e-3).unwrap();
    }
    let ke_per_kg = solver.kinetic_energy() / solver.active_mass();
    let height = solver.positions().iter().map(|p| p.y).fold(f32::MIN, f32::max) - ground;
    let mut radii: Vec<f32> = solver.positions().iter().map(|p| (*p - axis).with_y(0.0).length()).collect();
    radii.sort_by(f32::total_cmp);
    let radius = radii[radii.len() * 95 / 100];
    let angle = (height / radius).atan().to_degrees();
    println!(
        "sand: pile height {height:.3} m, radius {radius:.3} m, repose angle {angle:.1}° (φ = {phi}°), KE {ke_per_kg:.2e} J/kg"
    );
    assert!(ke_per_kg < 1e-3, "the pile settled");
    assert!(height < 0.8 * h0, "the column collapsed");
    // atan(h/r) of a settled granular pile sits at or below φ (runout flattens the skirt) and
    // far from the column's initial 71.6°: accept [φ − 15°, φ + 10°].
    assert!((phi - 15.0..=phi + 10.0).contains(&angle), "repose angle {angle}° for φ = {phi}°");
}

#[test]
fn snow_piled_on_a_stationary_block_stays_finite_for_2000_substeps() {
    let n = 32;
    let ground = 0.1f32;
    let mut solver = MpmSolver::new(config(n, Some(ground), true)).unwrap();
    let snow = solver.add_material(MaterialParams::paper_snow()).unwrap();
    let scene = solver.add_material(MaterialParams::stationary(1000.0).unwrap()).unwrap();
    let block = lattice(Vec3::new(0.35, ground, 0.35), Vec3::new(0.65, 0.3, 0.65), 1.0 / 64.0);
    solver.add_stationary_particles(&block, scene).unwrap();
    let static_before = solver.static_mass().mass().to_vec();
    let x = lattice(Vec3::new(0.4, 0.45, 0.4), Vec3::new(0.6, 0.55, 0.6), 1.0 / 48.0);
    solver.add_particles(&x, &vec![Vec3::new(0.0, -3.0, 0.0); x.len()], snow).unwrap();
    let mass = solver.active_mass();
    let energy_budget = solver.kinetic_energy() + mass * f64::from(G) * 0.55;
    let mut substeps = 0;
    while substeps < 2000 {
        let report = solver.step_frame(4e-3).unwrap();
        substeps += report.substeps;
        let ke = solver.kinetic_energy();
        assert!(ke.is_finite() && ke <= energy_budget, "substep {substeps}: kinetic energy {ke} > {energy_budget}");
        assert!(solver.positions().iter().all(|p| p.is_finite()) && report.left.is_empty());
        assert!(solver.deformation_gradients().iter().all(|f| f.is_finite()));
    }
    assert_eq!(solver.static_mass().mass(), static_before.as_slice(), "the stationary scene never changes");
    let lowest = solver.positions().iter().map(|p| p.y).fold(f32::MAX, f32::min);
    println!("snow on block: {substeps} substeps, KE {:.3e} J, lowest particle {lowest:.3}", solver.kinetic_energy());
    assert!(solver.kinetic_energy() < 0.05 * energy_budget, "the snow came to rest");
}

fn mixed_scene() -> MpmSolver {
    let mut solver = MpmSolver::new(config(32, Some(0.1), true)).unwrap();
    let snow = solver.add_material(MaterialParams::paper_snow()).unwrap();
    let sand = solver.add_material(MaterialParams::sand(35.0).unwrap()).unwrap();
    let water = solver.add_material(MaterialParams::paper_rain()).unwrap();
    let scene = solver.add_material(MaterialParams::stationary(1000.0).unwrap()).unwrap();
    let mut rng = SplitMix64::new(77);
    let block = lattice(Vec3::new(0.3, 0.1, 0.3), Vec3::new(0.7, 0.25, 0.7), 1.0 / 48.0);
    solver.add_stationary_particles(&block, scene).unwrap();
    for (material, y) in [(snow, 0.3), (sand, 0.5), (water, 0.7)] {
        let x: Vec<Vec3> = (0..700)
            .map(|_| Vec3::new(rng.range_f32(0.2, 0.8), rng.range_f32(y, y + 0.15), rng.range_f32(0.2, 0.8)))
            .collect();
        let v: Vec<Vec3> = x.iter().map(|_| Vec3::new(rng.normal_f32(), -1.0, rng.normal_f32())).collect();
        solver.add_particles(&x, &v, material).unwrap();
    }
    solver
}

fn run_bits(threads: usize) -> Vec<u32> {
    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
    pool.install(|| {
        let mut solver = mixed_scene();
        for _ in 0..4 {
            solver.step_frame(4e-3).unwrap();
        }
        let mut bits: Vec<u32> = solver.positions().iter().flat_map(|p| p.to_array()).map(f32::to_bits).collect();
        bits.extend(solver.velocities().iter().flat_map(|p| p.to_array()).map(f32::to_bits));
        bits.extend(solver.deformation_gradients().iter().flat_map(|f| f.to_cols_array()).map(f32::to_bits));
        bits.extend(solver.plastic_state().iter().map(|x| x.to_bits()));
        bits
    })
}

#[test]
fn same_inputs_give_identical_bits_across_runs_and_thread_counts() {
    let one = run_bits(1);
    let two = run_bits(2);
    let again = run_bits(2);
    assert_eq!(two, again, "two runs differ");
    assert_eq!(one, two, "1-thread and 2-thread runs differ");
    let three = run_bits(3);
    assert_eq!(one, three, "1-thread and 3-thread runs differ");
}

#[test]
fn particles_leaving_the_box_are_reported_deactivated_and_never_indexed() {
    let mut solver =
        MpmSolver::new(SolverConfig { gravity: Vec3::ZERO, walls: false, ..config(32, None, false) }).unwrap();
    let snow = solver.add_material(MaterialParams::paper_snow()).unwrap();
    let x = [Vec3::splat(0.5), Vec3::new(0.9, 0.5, 0.5), Vec3::new(1.2, 0.5, 0.5), Vec3::new(f32::NAN, 0.5, 0.5)];
    let v = [Vec3::ZERO, Vec3::new(5.0, 0.0, 0.0), Vec3::ZERO, Vec3::ZERO];
    solver.add_particles(&x, &v, snow).unwrap();
    let first = solver.step_frame(4e-3).unwrap();
    assert_eq!(first.left, vec![2, 3], "outside and NaN particles are reported at once");
    let mut left = Vec::new();
    for _ in 0..20 {
        left.extend(solver.step_frame(4e-3).unwrap().left);
    }
    assert_eq!(left, vec![1], "the fast particle left through the open side");
    assert_eq!(solver.active(), &[true, false, false, false]);
    let inactive = solver.positions()[1];
    solver.step_frame(4e-3).unwrap();
    assert_eq!(solver.positions()[1], inactive, "inactive particles are not advected");
    assert_eq!(solver.remove_inactive(), 3);
    assert_eq!((solver.len(), solver.ids()), (1, &[0u64][..]));

    // With the walls on, a particle placed in the outer half cell is still reported.
    let mut walled = MpmSolver::new(config(32, None, true)).unwrap();
    let snow = walled.add_material(MaterialParams::paper_snow()).unwrap();
    walled.add_particles(&[Vec3::new(0.5, 0.999, 0.5)], &[Vec3::ZERO], snow).unwrap();
    assert_eq!(walled.step_frame(4e-3).unwrap().left, vec![0]);
}

#[test]
fn bad_inputs_are_rejected_with_precise_errors() {
    assert!(matches!(
        MpmSolver::new(SolverConfig { resolution: 4, ..SolverConfig::default() }),
        Err(SimError::InvalidConfig { field: "resolution", .. })
    ));
    let mut solver = MpmSolver::new(config(16, None, true)).unwrap();
    let snow = solver.add_material(MaterialParams::paper_snow()).unwrap();
    let scene = solver.add_material(MaterialParams::stationary(1000.0).unwrap()).unwrap();
    assert_eq!(
        solver.add_particles(&[Vec3::ZERO], &[], snow),
        Err(SimError::LengthMismatch { positions: 1, velocities: 0 })
    );
    assert_eq!(solver.add_particles(&[Vec3::ZERO], &[Vec3::ZERO], scene), Err(SimError::StationaryParticles));
    assert_eq!(solver.add_stationary_particles(&[Vec3::ZERO], snow), Err(SimError::NotStationary));
    assert_eq!(solver.freeze(3), Err(SimError::NoSuchParticle { index: 3, len: 0 }));
    assert_eq!(solver.step_frame(0.0), Err(SimError::InvalidFrameDt(0.0)));
    solver.add_particles(&[Vec3::splat(0.5)], &[Vec3::new(1e7, 0.0, 0.0)], snow).unwrap();
    assert!(matches!(solver.step_frame(4e-3), Err(SimError::TooManySubsteps { .. })));
}
