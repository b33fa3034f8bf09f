//! How the unbaked weather looks, measured: flakes per square metre on scenes of different
//! size, the per-particle distributions against their documented parameters, streaks and
//! tumbling against their formulas, the weather volume on an object capture, and the snow
//! cover on a table (up-facing surfaces whiten, walls and the floor under the table do not,
//! melting gives the colours back).

mod common;

use bevy_splat_weather::effects::compose::{FrameComposer, cover_facing};
use bevy_splat_weather::effects::look::{ActiveParticle, FrameParticles, Look, WeatherSource, particle_traits};
use bevy_splat_weather::effects::simulation::{SimulationSetup, WeatherSimulation, prepare_scene};
use bevy_splat_weather::effects::trajectory::FrameRecord;
use bevy_splat_weather::effects::volume::WeatherVolume;
use bevy_splat_weather::effects::{EffectPreset, EmissionRate, builtin_preset};
use bevy_splat_weather::mesh::{CollisionMesh, TriangleMesh, box_mesh};
use bevy_splat_weather::scene::frame::SimFrame;
use bevy_splat_weather::scene::ground::{GroundOptions, UpAxis};
use bevy_splat_weather::splat::{GaussianCloud, logit, rgb_to_sh_dc};
use glam::{Quat, Vec3};

/// A flat square of Gaussians, `side` scene units, on the y = 0 ground.
fn ground_patch(side: f32, n: usize) -> GaussianCloud {
    let mut cloud = GaussianCloud::with_degree(0);
    let flat = Vec3::new(0.4, 0.05, 0.4) * side / n as f32;
    for i in 0..n {
        for k in 0..n {
            let p =
                Vec3::new(side * ((i as f32 + 0.5) / n as f32 - 0.5), 0.0, side * ((k as f32 + 0.5) / n as f32 - 0.5));
            cloud.push(p, flat.ln(), Quat::IDENTITY, logit(0.9), rgb_to_sh_dc(Vec3::new(0.2, 0.35, 0.15)), &[]);
        }
    }
    cloud
}

/// Landings per second per scene unit² on the middle 60 % of a `side`-wide patch, counted
/// over frames 100–300 (after the first flakes have fallen from the emission band).
fn landing_density(preset: &EffectPreset, side: f32) -> (f64, f64) {
    let cloud = ground_patch(side, 60);
    let up = GroundOptions { up: Some(UpAxis::PosY), ..GroundOptions::default() };
    let prepared = prepare_scene(&cloud, None, &up).expect("prepare");
    let mut sim = WeatherSimulation::new(SimulationSetup {
        preset,
        frame: prepared.frame,
        stationary: &prepared.stationary,
        mesh: None,
        footprint: prepared.footprint.clone(),
        seed: 5,
    })
    .expect("setup");
    let half = 0.3 * side;
    let mut landed = 0usize;
    for f in 0..300 {
        let record = sim.step().expect("step").record;
        if f >= 100 {
            landed += record.freezes.iter().filter(|e| e.position.x.abs() < half && e.position.z.abs() < half).count();
        }
    }
    let seconds = 200.0 * f64::from(preset.frame_dt);
    let density = landed as f64 / (f64::from(2.0 * half).powi(2) * seconds);
    (density, landed as f64)
}

/// The density test: the same preset on a 2-unit and an 8-unit patch lands the same
/// flakes per square unit per second, and that is the rate the preset asks for.
#[test]
fn the_same_density_falls_on_a_small_and_a_large_scene() {
    let mut preset = builtin_preset("snowfall").expect("preset");
    preset.grid_resolution = 32;
    let requested = 1000.0;
    preset.emitter.rate = EmissionRate::Density(requested);
    let (small, n_small) = landing_density(&preset, 2.0);
    let (large, n_large) = landing_density(&preset, 8.0);
    eprintln!("landed per s per unit²: small {small:.0} ({n_small} flakes), large {large:.0} ({n_large})");
    assert!(n_large > 10.0 * n_small, "the large patch gets more flakes in all: {n_small} vs {n_large}");
    for (name, d) in [("small", small), ("large", large)] {
        assert!((d / f64::from(requested) - 1.0).abs() < 0.1, "{name}: {d:.0} per s per unit², asked {requested}");
    }
    assert!((small / large - 1.0).abs() < 0.1, "small {small:.0} vs large {large:.0}");
}

/// The per-particle draws have the documented distributions: ln(size) ~ N(0, σ²), opacity
/// factor ~ U(1 − v, 1), tumbling axis uniform on the sphere, speed ~ spin · U(0.5, 1.5),
/// start angle ~ U(0, 2π).
#[test]
fn per_particle_draws_match_their_documented_distributions() {
    let mut a = builtin_preset("snowfall").expect("preset").appearance.active;
    (a.size_variation, a.opacity_variation, a.spin) = (0.35, 0.5, 8.0);
    let n = 40_000;
    let traits: Vec<_> = (0..n).map(|id| particle_traits(0x5eed, &a, id)).collect();
    let mean = |f: &dyn Fn(usize) -> f64| (0..n as usize).map(f).sum::<f64>() / f64::from(n);
    let ln_size = |i: usize| f64::from(traits[i].size.ln());
    let m = mean(&ln_size);
    let sd = mean(&|i| (ln_size(i) - m).powi(2)).sqrt();
    assert!(m.abs() < 0.01 && (sd / 0.35 - 1.0).abs() < 0.02, "ln size: mean {m}, sd {sd}");
    let o = |i: usize| f64::from(traits[i].opacity);
    let (mo, vo) = (mean(&o), mean(&|i| (o(i) - 0.75).powi(2)));
    assert!((mo - 0.75).abs() < 0.005 && (vo / (0.25 / 12.0) - 1.0).abs() < 0.05, "opacity: mean {mo}, var {vo}");
    assert!(traits.iter().all(|t| (0.5..=1.0).contains(&t.opacity)));
    let axis_mean: Vec3 = traits.iter().map(|t| t.axis).sum::<Vec3>() / n as f32;
    let z2 = mean(&|i| f64::from(traits[i].axis.y).powi(2));
    assert!(axis_mean.length() < 0.02 && (z2 - 1.0 / 3.0).abs() < 0.01, "axis mean {axis_mean}, E[y²] {z2}");
    assert!(traits.iter().all(|t| (t.axis.length() - 1.0).abs() < 1e-5));
    let s = |i: usize| f64::from(traits[i].speed);
    let (ms, vs) = (mean(&s), mean(&|i| (s(i) - 8.0).powi(2)));
    assert!((ms / 8.0 - 1.0).abs() < 0.01 && (vs / (64.0 / 12.0) - 1.0).abs() < 0.05, "speed {ms}, var {vs}");
    let ph = mean(&|i| f64::from(traits[i].phase));
    assert!((ph - std::f64::consts::PI).abs() < 0.03, "phase mean {ph}");
    // Turning a variation off leaves the others' draws as they were.
    let mut b = a.clone();
    b.size_variation = 0.0;
    let t = particle_traits(0x5eed, &b, 17);
    assert_eq!((t.size, t.opacity, t.axis), (1.0, traits[17].opacity, traits[17].axis));
}

fn look(preset: &EffectPreset) -> Look {
    Look::new(preset, SimFrame::identity(), WeatherVolume::of_preset(preset), 9)
}

/// A flake tumbles at its own speed about its own axis: from frame t to t + 1 its rotation
/// turns by exactly speed · frame_dt about the axis; a streak lies along the velocity with
/// σ² + L²/12 there.
#[test]
fn tumbling_and_streaks_follow_their_formulas() {
    let snow = builtin_preset("snowfall").expect("preset");
    let l = look(&snow);
    let q0 = Quat::from_rotation_z(0.3);
    for id in [0, 5, 991] {
        let tr = l.traits(id);
        let (a, b) = (l.physical_rotation(id, 40, q0), l.physical_rotation(id, 41, q0));
        let step = Quat::from_axis_angle(tr.axis, tr.speed * snow.frame_dt);
        assert!((step * a).dot(b).abs() > 1.0 - 1e-6, "id {id}");
    }
    let mut still = snow.clone();
    still.appearance.active.spin = 0.0;
    assert_eq!(look(&still).physical_rotation(3, 40, q0), q0);

    let rain = builtin_preset("rainfall").expect("preset");
    let l = look(&rain);
    let v = Vec3::new(0.3, -4.0, 0.2);
    let active = [ActiveParticle { id: 12, position: Vec3::splat(0.5), rotation: Quat::IDENTITY, velocity: v }];
    let frame = FrameParticles { look: &l, t: 100, active: &active, collided: &[] };
    let s = frame.splat(WeatherSource::Active(0));
    assert!((s.rotation * Vec3::Y - v.normalize()).length() < 1e-5, "the streak lies along v");
    let a = &rain.appearance.active;
    let sigma = a.scale * l.traits(12).size;
    let length = a.streak * rain.frame_dt * v.length();
    let want_y = (sigma.y * sigma.y + length * length / 12.0).sqrt();
    let got = s.log_scale.exp();
    assert!((got.y / want_y - 1.0).abs() < 1e-5 && (got.x / sigma.x - 1.0).abs() < 1e-5, "{got} vs {want_y}");
}

/// Gaussians on the faces of an axis-aligned box standing on y = 0, about `step` apart.
fn box_surface(centre: Vec3, half: Vec3, step: f32) -> Vec<Vec3> {
    let (lo, hi) = (centre - half, centre + half);
    let steps = |a: f32, b: f32| ((b - a) / step).ceil().max(1.0) as usize;
    let lerp = |a: f32, b: f32, i: usize, n: usize| a + (b - a) * i as f32 / n as f32;
    let mut pts = Vec::new();
    let (nx, ny, nz) = (steps(lo.x, hi.x), steps(lo.y, hi.y), steps(lo.z, hi.z));
    for i in 0..=nx {
        for k in 0..=nz {
            pts.push(Vec3::new(lerp(lo.x, hi.x, i, nx), hi.y, lerp(lo.z, hi.z, k, nz)));
        }
        for j in 0..=ny {
            let (x, y) = (lerp(lo.x, hi.x, i, nx), lerp(lo.y, hi.y, j, ny));
            pts.extend([Vec3::new(x, y, lo.z), Vec3::new(x, y, hi.z)]);
        }
    }
    for k in 0..=nz {
        for j in 0..=ny {
            let (z, y) = (lerp(lo.z, hi.z, k, nz), lerp(lo.y, hi.y, j, ny));
            pts.extend([Vec3::new(lo.x, y, z), Vec3::new(hi.x, y, z)]);
        }
    }
    pts
}

/// An object capture (a long block of Gaussians, no ground of its own): the weather region
/// hugs its footprint — narrow across the block — and snow that reaches the bare ground
/// beside it is removed rather than piled into a white square; on the block it lands.
#[test]
fn an_object_capture_gets_weather_around_it_and_no_white_square() {
    let (centre, half) = (Vec3::new(0.5, 0.1, 0.5), Vec3::new(0.4, 0.1, 0.08));
    let mut cloud = GaussianCloud::with_degree(0);
    // Just inside the mesh (the frame takes the points strictly inside the mesh's bounds).
    for p in box_surface(centre, half * 0.99, 1.0 / 160.0) {
        cloud.push(p, Vec3::splat(0.004f32.ln()), Quat::IDENTITY, logit(0.9), rgb_to_sh_dc(Vec3::splat(0.4)), &[]);
    }
    let mesh = CollisionMesh::new(box_mesh(centre, half, Quat::IDENTITY)).expect("mesh");
    let up = GroundOptions { up: Some(UpAxis::PosY), ..GroundOptions::default() };
    let prepared = prepare_scene(&cloud, Some(&mesh), &up).expect("prepare");
    let mut preset = builtin_preset("snowfall").expect("preset");
    preset.grid_resolution = 32;
    preset.emitter.rate = EmissionRate::Density(1500.0);
    let footprint = prepared.footprint.clone().expect("footprint");
    let mut sim = WeatherSimulation::new(SimulationSetup {
        preset: &preset,
        frame: prepared.frame,
        stationary: &prepared.stationary,
        mesh: Some(mesh.clone()),
        footprint: Some(footprint.clone()),
        seed: 2,
    })
    .expect("setup");
    // The region is the block's footprint ± the margin in z (across the block), where the
    // preset's own region is more than twice as deep.
    let (lo, hi) = footprint.bounds();
    let (r, own) = (sim.volume().region, preset.emitter.region);
    eprintln!("footprint {lo} – {hi}; region {:?} – {:?} (preset {:?} – {:?})", r.min, r.max, own.min, own.max);
    assert!((r.min.z - (lo.y - 0.05)).abs() < 1e-5 && (r.max.z - (hi.y + 0.05)).abs() < 1e-5, "{r:?}");
    assert!(r.size().z < 0.5 * own.size().z, "{r:?} vs {own:?}");
    let top = prepared.frame.to_sim(centre + half).y;
    let (mut on_block, mut on_ground) = (0, 0);
    for _ in 0..250 {
        for e in sim.step().expect("step").record.freezes {
            let p = prepared.frame.to_sim(e.position);
            if p.y > top - 0.03 {
                on_block += 1;
            } else if !footprint.is_covered(p.x, p.z) {
                on_ground += 1;
            }
        }
    }
    let t = sim.totals();
    eprintln!("froze {} ({on_block} on the block), removed {}", t.collided, t.removed);
    assert!(on_block > 50, "only {on_block} flakes collided with the block");
    assert_eq!(on_ground, 0, "flakes piled on the bare ground beside the object");
    assert!(t.removed > 20, "the flakes that missed the block fall past the scene: {} removed", t.removed);
}

/// A table: a top on four legs, a floor under it and around it, all Gaussians flat. Snow
/// whitens the table top and the open floor monotonically with the cover, leaves the legs
/// (vertical) and the floor under the table as they were, and melting returns every colour.
#[test]
fn snow_cover_whitens_what_faces_up_and_melts_away() {
    let top = box_mesh(Vec3::new(0.5, 0.25, 0.5), Vec3::new(0.15, 0.01, 0.15), Quat::IDENTITY);
    let mut mesh = TriangleMesh::new();
    mesh.append(&top);
    // The floor, so the open floor lies inside the cover grid's box (the mesh's bounds).
    mesh.append(&box_mesh(Vec3::new(0.5, -0.01, 0.5), Vec3::new(0.48, 0.01, 0.48), Quat::IDENTITY));
    for (x, z) in [(0.37, 0.37), (0.63, 0.37), (0.37, 0.63), (0.63, 0.63)] {
        mesh.append(&box_mesh(Vec3::new(x, 0.12, z), Vec3::new(0.01, 0.12, 0.01), Quat::IDENTITY));
    }
    let mesh = CollisionMesh::new(mesh).expect("table mesh");
    let base = Vec3::new(0.3, 0.25, 0.2);
    let flat = Vec3::new(0.004, 0.0005, 0.004).ln(); // shortest axis y: faces up
    let upright = Vec3::new(0.0005, 0.004, 0.004).ln(); // shortest axis x: a wall
    let mut scene = GaussianCloud::with_degree(0);
    let mut kinds = Vec::new();
    let mut add = |p: Vec3, s: Vec3, kind: &'static str| {
        scene.push(p, s, Quat::IDENTITY, logit(0.9), rgb_to_sh_dc(base), &[]);
        kinds.push(kind);
    };
    for i in 0..12 {
        for k in 0..12 {
            let (u, v) = (i as f32 / 11.0, k as f32 / 11.0);
            add(Vec3::new(0.4 + 0.2 * u, 0.261, 0.4 + 0.2 * v), flat, "top");
            add(Vec3::new(0.43 + 0.14 * u, 0.0, 0.43 + 0.14 * v), flat, "under");
            add(Vec3::new(0.1 + 0.15 * u, 0.0, 0.1 + 0.8 * v), flat, "open");
        }
        add(Vec3::new(0.359, 0.02 * i as f32, 0.37), upright, "leg");
    }
    let frame = common::weather::frame();
    let mut preset = builtin_preset("snowfall").expect("preset");
    preset.grid_resolution = 32;
    preset.emitter.rate = EmissionRate::Density(3000.0);
    preset.emitter.region.min.y = 0.4;
    preset.emitter.region.max.y = 0.45;
    let cover = preset.collision.cover.as_mut().expect("snow has a cover");
    cover.full_seconds = 0.3;
    cover.melt_interval_frames = 20;
    cover.melt_rate = 0.5;
    let stationary: Vec<Vec3> = scene.positions.clone();
    let mut sim = WeatherSimulation::new(SimulationSetup {
        preset: &preset,
        frame,
        stationary: &stationary,
        mesh: Some(mesh.clone()),
        footprint: None,
        seed: 4,
    })
    .expect("setup");
    let look = Look::new(&preset, frame, sim.volume().clone(), 4);
    assert_eq!(cover_facing(&look, Quat::IDENTITY, upright), 0.0);
    assert_eq!(cover_facing(&look, Quat::IDENTITY, flat), 1.0);
    let mut composer = FrameComposer::new(look, Some(mesh.bounds()));
    let brightness = |c: &GaussianCloud, kind: &str| -> Vec<f32> {
        (0..c.len()).filter(|&i| kinds[i] == kind).map(|i| c.base_color(i).element_sum()).collect()
    };
    let original = brightness(&scene, "top");
    let mut previous = (original.clone(), brightness(&scene, "open"));
    for f in 0..150 {
        composer.push(&sim.step().expect("step").record);
        if f % 10 == 9 {
            let w = composer.weathered_scene(&scene);
            let now = (brightness(&w, "top"), brightness(&w, "open"));
            for (a, b) in previous.0.iter().zip(&now.0).chain(previous.1.iter().zip(&now.1)) {
                assert!(b >= &(a - 1e-5), "frame {f}: an up-facing Gaussian darkened, {a} → {b}");
            }
            previous = now;
            for kind in ["leg", "under"] {
                assert_eq!(brightness(&w, kind), brightness(&scene, kind), "frame {f}: the {kind} changed");
            }
        }
    }
    let whitened = |v: &[f32], of: &[f32]| v.iter().zip(of).filter(|(a, b)| *a > &(*b + 0.1)).count();
    let top_white = whitened(&previous.0, &original);
    let open_white = whitened(&previous.1, &brightness(&scene, "open"));
    eprintln!("whitened: {top_white}/144 of the top, {open_white}/144 of the open floor");
    assert!(top_white > 100 && open_white > 60, "top {top_white}, open floor {open_white}");
    // Snowfall stops: the cover melts away and the colours come back exactly.
    for f in 150..500 {
        composer.push(&FrameRecord { frame: f, time: f64::from(f + 1) * 4e-3, ..FrameRecord::default() });
    }
    let w = composer.weathered_scene(&scene);
    assert!(composer.cover().is_some_and(|g| g.values.iter().all(|&v| v == 0.0)), "the cover melted");
    assert!(w.sh_dc == scene.sh_dc, "melting returns the original colours");
}
