//! Frame composition: which weather Gaussians a frame draws (active, clones, collided), how
//! they look (warm-up ramp, collided shape, sand flattened along the normal), and how rain's
//! wetness darkens the scene — on hand-built records and on a real short simulation.

mod common;

use common::weather::{block, composer, frame, plain, small};

use bevy_splat_weather::effects::collision::collided_gaussian;
use bevy_splat_weather::effects::compose::{ComposeError, FrameComposer};
use bevy_splat_weather::effects::simulation::WeatherSimulation;
use bevy_splat_weather::effects::trajectory::{FrameRecord, FreezeEvent, TrajectoryHeader};
use bevy_splat_weather::effects::{EffectPreset, builtin_preset};
use bevy_splat_weather::rng::SplitMix64;
use bevy_splat_weather::splat::{GaussianCloud, sigmoid};
use glam::{Quat, Vec3};

fn preset(name: &str) -> EffectPreset {
    builtin_preset(name).expect("built-in preset")
}

/// A record with `n` active particles (ids `first..first+n`) and the given freezes.
fn record(frame: u32, first: u32, n: u32, freezes: Vec<FreezeEvent>) -> FrameRecord {
    let ids: Vec<u32> = (first..first + n).collect();
    let positions = ids.iter().map(|&i| Vec3::new(0.1 + 0.01 * i as f32, 0.5, 0.3)).collect();
    let rotations = ids.iter().map(|&i| Quat::from_rotation_y(0.1 * i as f32)).collect();
    let velocities = vec![Vec3::new(0.0, -1.0, 0.0); n as usize];
    FrameRecord {
        frame,
        time: 0.004 * f64::from(frame + 1),
        ids,
        positions,
        velocities,
        rotations,
        freezes,
        wetness: None,
    }
}

/// A freeze on a surface point with normal `n` (the event holds surface + n × offset).
fn freeze(preset: &EffectPreset, id: u32, surface: Vec3, n: Vec3, frame: u32) -> FreezeEvent {
    let n = n.normalize();
    FreezeEvent { id, position: surface + n * preset.appearance.collided.surface_offset, normal: n, frame }
}

/// Equal rotations (up to f32 rounding): the images of the axes agree. (An angle from
/// `acos` of the dot product cannot resolve differences below ~1e-3 rad.)
fn same_rotation(a: Quat, b: Quat) -> bool {
    [Vec3::X, Vec3::Y, Vec3::Z].iter().all(|&v| (a * v - b * v).length() < 1e-6)
}

fn assert_all_finite(cloud: &GaussianCloud) {
    assert!(cloud.is_consistent());
    for i in 0..cloud.len() {
        assert!(cloud.is_finite_at(i), "Gaussian {i} has a non-finite parameter");
    }
}

#[test]
fn counts_are_active_plus_clones_plus_accumulated_collided() {
    let sand = preset("sandstorm");
    let clones = sand.appearance.clones.as_ref().expect("sand has clones").count_per_particle as usize;
    let mut c = composer(&sand, &frame(), None, 1);
    let f0 = (0..3).map(|i| freeze(&sand, 100 + i, Vec3::new(0.2, 0.0, 0.2 + 0.1 * i as f32), Vec3::Y, 0)).collect();
    c.push(&record(0, 0, 5, f0));
    assert_eq!(c.weather_gaussians().len(), 5 * (1 + clones) + 3);
    let f1 = (0..2).map(|i| freeze(&sand, 200 + i, Vec3::new(0.4, 0.0, 0.2 + 0.1 * i as f32), Vec3::Y, 1)).collect();
    c.push(&record(1, 10, 4, f1));
    assert_eq!((c.frame(), c.collided_count()), (1, 5));
    assert_eq!(c.weather_gaussians().len(), 4 * (1 + clones) + 5);

    // Recycling drops the oldest collided Gaussians first: the three of frame 0 (z 0.2..0.4 at
    // x 0.2) go, the two of frame 1 (x 0.4) stay.
    let before = c.weather_gaussians();
    assert_eq!(c.drop_oldest_collided(3), 3);
    let after = c.weather_gaussians();
    assert_eq!(after.len(), before.len() - 3);
    let collided_x: Vec<f32> = after.positions[after.len() - 2..].iter().map(|p| p.x).collect();
    assert!(collided_x.iter().all(|&x| (x - 0.4).abs() < 0.01), "{collided_x:?}");
    assert_eq!(c.drop_oldest_collided(10), 2, "never more than there are");
    assert_eq!(c.collided_count(), 0);

    // Fog does not accumulate; fallen rain has opacity 0 and is not emitted.
    for name in ["fog", "rainfall"] {
        let p = preset(name);
        let mut c = composer(&p, &frame(), None, 1);
        c.push(&record(3, 0, 6, vec![freeze(&p, 50, Vec3::new(0.5, 0.0, 0.5), Vec3::Y, 3)]));
        assert_eq!((c.collided_count(), c.weather_gaussians().len()), (0, 6), "{name}");
    }
}

#[test]
fn warmup_ramps_the_active_opacity_exactly() {
    let mut snow = plain(&preset("snowfall"));
    snow.appearance.active.warmup_frames = 250;
    let base = snow.appearance.active.opacity;
    let mut c = composer(&snow, &frame(), None, 3);
    c.push(&record(0, 0, 4, Vec::new()));
    assert_eq!(c.weather_gaussians().len(), 0, "zero opacity at frame 0 is not emitted");
    for (t, want) in [(1, base / 250.0), (25, base * 0.1), (125, base * 0.5), (250, base), (400, base)] {
        c.push(&record(t, 0, 4, Vec::new()));
        let w = c.weather_gaussians();
        assert_eq!(w.len(), 4);
        for i in 0..w.len() {
            assert!((w.opacity(i) - want).abs() < 1e-6, "frame {t}: {} vs {want}", w.opacity(i));
        }
    }
}

#[test]
fn active_gaussians_carry_the_records_pose_and_the_preset_look() {
    let rain = plain(&preset("rainfall"));
    let a = &rain.appearance.active;
    let mut c = composer(&rain, &frame(), None, 3);
    let r = record(7, 0, 5, Vec::new());
    c.push(&r);
    let w = c.weather_gaussians();
    assert_eq!((w.sh_degree, w.len()), (0, 5));
    for i in 0..5 {
        assert_eq!(w.positions[i], r.positions[i]);
        assert!(same_rotation(w.rotation(i), r.rotations[i]));
        assert!((w.scale(i) - a.scale).abs().max_element() < 1e-6 * a.scale.max_element());
        assert!((w.base_color(i) - a.color).abs().max_element() < 1e-6);
        assert!((sigmoid(w.opacity_logits[i]) - a.opacity).abs() < 1e-6);
    }
}

#[test]
fn collided_gaussians_are_shaped_by_collided_gaussian() {
    let sand = plain(&preset("sandstorm"));
    let mut c = composer(&sand, &frame(), None, 3);
    let mut rng = SplitMix64::new(11);
    let surfaces: Vec<(Vec3, Vec3)> = (0..20)
        .map(|_| {
            let p = Vec3::new(rng.next_f32(), rng.next_f32() * 0.3, rng.next_f32());
            let n = Vec3::new(rng.range_f32(-1.0, 1.0), rng.range_f32(0.1, 1.0), rng.range_f32(-1.0, 1.0)).normalize();
            (p, n)
        })
        .collect();
    let events = surfaces.iter().enumerate().map(|(i, &(p, n))| freeze(&sand, i as u32, p, n, 2)).collect();
    c.push(&record(2, 0, 0, events));
    let w = c.weather_gaussians();
    assert_eq!(w.len(), surfaces.len());
    for (i, &(p, n)) in surfaces.iter().enumerate() {
        let g = collided_gaussian(&sand, p, n);
        assert!((w.positions[i] - g.position).length() < 1e-6);
        assert!(same_rotation(w.rotation(i), g.rotation));
        assert!((w.scale(i) - g.scale).abs().max_element() < 1e-6 * g.scale.max_element());
        assert!((w.opacity(i) - g.opacity).abs() < 1e-6);
        assert!((w.base_color(i) - g.color).abs().max_element() < 1e-6);

        // Flattening: the normal is the covariance's smallest axis. Σn = λn with λ the
        // squared thin scale, and every other direction's Rayleigh quotient is larger.
        let cov = w.covariance(i);
        let thin = (sand.appearance.collided.scale.z * sand.appearance.collided.anisotropy).powi(2);
        assert!((cov * n - thin * n).length() < 1e-3 * thin, "Σn ≠ λn at {i}");
        for _ in 0..50 {
            let u = Vec3::new(rng.range_f32(-1.0, 1.0), rng.range_f32(-1.0, 1.0), rng.range_f32(-1.0, 1.0));
            let u = u.normalize();
            assert!(u.dot(cov * u) >= n.dot(cov * n) * (1.0 - 1e-4), "a thinner axis than the normal");
        }
    }
    // Snow is not flattened: isotropic, identity rotation.
    let snow = preset("snowfall");
    let mut c = composer(&snow, &frame(), None, 3);
    c.push(&record(2, 0, 0, vec![freeze(&snow, 0, Vec3::ZERO, Vec3::X, 2)]));
    let w = c.weather_gaussians();
    assert_eq!(w.rotations[0], Quat::IDENTITY);
    assert!((w.scale(0) - snow.appearance.collided.scale).abs().max_element() < 1e-7);
}

#[test]
fn clones_are_offset_per_axis_within_range_and_follow_their_particle() {
    let sand = plain(&preset("sandstorm"));
    let cl = sand.appearance.clones.clone().expect("clones");
    let mut c = composer(&sand, &frame(), None, 5);
    c.push(&record(0, 0, 8, Vec::new()));
    let first = c.weather_gaussians();
    let offsets = |w: &GaussianCloud| -> Vec<Vec3> { (0..8).map(|i| w.positions[8 + i] - w.positions[i]).collect() };
    let a = offsets(&first);
    for (i, d) in a.iter().enumerate() {
        assert!(d.min_element() >= cl.offset_min - 1e-6 && d.max_element() <= cl.offset_max + 1e-6, "{d}");
        assert!((first.opacity(8 + i) - cl.opacity).abs() < 1e-6);
    }
    // The particles move; each clone keeps its offset (a function of seed and id).
    let mut moved = record(1, 0, 8, Vec::new());
    moved.positions.iter_mut().for_each(|p| *p += Vec3::new(0.05, -0.1, 0.0));
    c.push(&moved);
    let b = offsets(&c.weather_gaussians());
    for (x, y) in a.iter().zip(&b) {
        assert!((*x - *y).length() < 1e-6);
    }
    let mut other = composer(&sand, &frame(), None, 6);
    other.push(&record(0, 0, 8, Vec::new()));
    assert!(offsets(&other.weather_gaussians()) != a, "another seed gives other clone offsets");
}

/// A scene cloud of SH degree 3 with random coefficients at the given points.
fn scene_at(points: &[Vec3], seed: u64) -> GaussianCloud {
    let mut rng = SplitMix64::new(seed);
    let mut s = GaussianCloud::with_degree(3);
    for &p in points {
        let rest: Vec<Vec3> =
            (0..15).map(|_| Vec3::new(rng.normal_f32(), rng.normal_f32(), rng.normal_f32()) * 0.1).collect();
        let dc = Vec3::new(rng.range_f32(-1.0, 1.5), rng.range_f32(-1.0, 1.5), rng.range_f32(-1.0, 1.5));
        s.push(p, Vec3::splat(-4.0), Quat::IDENTITY, 0.5, dc, &rest);
    }
    s
}

#[test]
fn rain_wetness_darkens_scene_colours_by_the_darkening_factor() {
    let rain = preset("rainfall");
    let mut c = composer(&rain, &frame(), None, 1);
    let points: Vec<Vec3> = (0..40).map(|i| Vec3::new(0.3 + 0.01 * i as f32, 0.0, 0.5)).collect();
    let hit = points[20];
    for t in 0..4 {
        let events = (0..20).map(|k| freeze(&rain, t * 20 + k, points[k as usize * 2], Vec3::Y, t)).collect();
        c.push(&record(t, 0, 0, events));
    }
    let scene = scene_at(&points, 2);
    let dark = c.weathered_scene(&scene);
    let grid = c.wetness().expect("rain has a grid");
    let max_darkening = rain.collision.wetness.as_ref().expect("wetness").darkening;
    let mut darkened = 0;
    for (i, &p) in points.iter().enumerate() {
        let f = 1.0 - max_darkening * grid.value_at(p);
        darkened += usize::from(f < 0.99);
        for eye in [Vec3::new(0.0, 1.0, 0.0), Vec3::new(2.0, 0.5, -1.0)] {
            let (before, after) = (scene.color(i, eye), dark.color(i, eye));
            assert!((after - f * before).abs().max_element() < 1e-5, "at {i}: {after} vs {f}·{before}");
        }
        assert_eq!((dark.positions[i], dark.log_scales[i], dark.opacity_logits[i]), (p, scene.log_scales[i], 0.5));
    }
    assert!(darkened > 5, "only {darkened} Gaussians darkened");
    let at_hit = 1.0 - max_darkening * grid.value_at(hit);
    assert!(at_hit < 0.99 && at_hit >= 1.0 - max_darkening, "factor {at_hit} at a wetted point");

    // compose = darkened scene ++ weather, at the scene's SH degree.
    c.push(&record(4, 0, 3, Vec::new()));
    let all = c.compose(&scene);
    assert_eq!((all.len(), all.sh_degree), (scene.len() + 3, 3));
    assert_eq!(all.sh_dc[..scene.len()], c.weathered_scene(&scene).sh_dc[..]);
    assert!(all.sh_rest[scene.len() * 15..].iter().all(|v| *v == Vec3::ZERO));
    assert_all_finite(&all);
}

#[test]
fn non_finite_particles_and_events_are_not_emitted() {
    let sand = preset("sandstorm");
    let mut c = composer(&sand, &frame(), None, 1);
    let mut r = record(3, 0, 4, vec![freeze(&sand, 9, Vec3::ZERO, Vec3::Y, 3)]);
    r.positions[1] = Vec3::NAN;
    r.rotations[2] = Quat::from_xyzw(f32::INFINITY, 0.0, 0.0, 1.0);
    r.freezes.push(FreezeEvent { id: 10, position: Vec3::NAN, normal: Vec3::Y, frame: 3 });
    c.push(&r);
    let w = c.weather_gaussians();
    assert_eq!(w.len(), 2 * 2 + 1);
    assert_all_finite(&w);
}

#[test]
fn from_header_needs_the_mesh_bounds_only_for_mesh_wetness() {
    let mut header = TrajectoryHeader::new(preset("rainfall"), frame());
    assert!(FrameComposer::from_header(&header, None).is_ok());
    header.flags.collision_mesh = true;
    assert!(matches!(FrameComposer::from_header(&header, None), Err(ComposeError::MissingMeshBounds)));
    assert!(FrameComposer::from_header(&header, Some(block().bounds())).is_ok());
    let snow = TrajectoryHeader { flags: header.flags, ..TrajectoryHeader::new(preset("snowfall"), frame()) };
    assert!(FrameComposer::from_header(&snow, None).is_ok());
}

// --- a real short simulation -----------------------------------------------------------

fn simulation(preset: &EffectPreset, seed: u64) -> WeatherSimulation {
    common::weather::block_simulation(preset, seed)
}

#[test]
fn a_simulated_snowfall_composes_every_live_and_frozen_particle() {
    let mut snow = plain(&small("snowfall", 120));
    snow.appearance.active.warmup_frames = 20;
    let mut sim = simulation(&snow, 4);
    let mut c = composer(&snow, sim.sim_frame(), Some(block().bounds()), 4);
    let mut again = composer(&snow, sim.sim_frame(), Some(block().bounds()), 4);
    for _ in 0..60 {
        let r = sim.step().expect("step").record;
        c.push(&r);
        again.push(&r);
        let live = if r.frame == 0 { 0 } else { r.ids.len() };
        assert_eq!(c.collided_count() as u64, sim.totals().collided);
        let w = c.weather_gaussians();
        assert_eq!(w.len(), live + c.collided_count(), "frame {}", r.frame);
        assert_all_finite(&w);
        assert!(w == again.weather_gaussians(), "composition is deterministic");
    }
    assert!(c.collided_count() > 50, "only {} froze", c.collided_count());
}

#[test]
fn replayed_rain_wetness_matches_the_simulated_grid() {
    let rain = small("rainfall", 150);
    let mut sim = simulation(&rain, 5);
    let mut c = composer(&rain, sim.sim_frame(), Some(block().bounds()), 5);
    let mut landed = 0;
    for _ in 0..70 {
        let r = sim.step().expect("step").record;
        landed += r.freezes.len();
        c.push(&r);
        let (ours, theirs) = (c.wetness().expect("grid"), sim.wetness().expect("grid"));
        assert_eq!(ours.bounds, theirs.bounds);
        let diff = ours.values.iter().zip(&theirs.values).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
        if r.wetness.is_some() {
            assert_eq!(diff, 0.0, "frame {}: a snapshot is applied exactly", r.frame);
        } else {
            assert!(diff < 1e-5, "frame {}: replay drifted by {diff}", r.frame);
        }
    }
    assert!(landed > 100 && c.collided_count() == 0, "{landed} drops, none drawn");
    let top = Vec3::new(0.5, 0.2, 0.5);
    let scene = scene_at(&[top], 1);
    let f =
        1.0 - rain.collision.wetness.as_ref().expect("wetness").darkening * sim.wetness().expect("grid").value_at(top);
    assert!(f < 1.0);
    let dark = c.weathered_scene(&scene);
    assert!((dark.base_color(0) - f * scene.base_color(0)).abs().max_element() < 1e-5);
}
