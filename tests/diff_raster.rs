//! The differentiable rasteriser against independent truth: its forward against the CPU
//! reference renderer, its gradients against central finite differences (smooth cutoff, every
//! parameter kind, overlapping and occluded splats), occlusion by an opaque scene, and
//! determinism across thread counts.

use bevy_splat_weather::glam::{Quat, Vec3, Vec4};
use bevy_splat_weather::render::diff::{Cutoff, DiffOptions, DiffRasterizer, WeatherGradients};
use bevy_splat_weather::render::{RenderOptions, render};
use bevy_splat_weather::rng::SplitMix64;
use bevy_splat_weather::scene::Camera;
use bevy_splat_weather::splat::{GaussianCloud, logit, rgb_to_sh_dc};

fn camera(width: u32, height: u32) -> Camera {
    Camera::look_at(Vec3::new(0.3, -0.2, -4.0), Vec3::ZERO, Vec3::NEG_Y, width, height, 0.7)
}

fn push(cloud: &mut GaussianCloud, p: Vec3, scale: Vec3, q: Quat, opacity: f32, rgb: Vec3) {
    let rest = vec![Vec3::ZERO; cloud.rest_coeffs()];
    cloud.push(p, scale.map(f32::ln), q, logit(opacity), rgb_to_sh_dc(rgb), &rest);
}

/// `n` Gaussians in the cube ±extent with log-scales in `log_scale` and opacities in `opacity`.
fn random_cloud(
    rng: &mut SplitMix64,
    n: usize,
    degree: u8,
    extent: f32,
    log_scale: (f32, f32),
    opacity: (f32, f32),
) -> GaussianCloud {
    let scale = log_scale;
    let mut c = GaussianCloud::with_degree(degree);
    for _ in 0..n {
        let p =
            Vec3::new(rng.range_f32(-extent, extent), rng.range_f32(-extent, extent), rng.range_f32(-extent, extent));
        let q = Quat::from_xyzw(rng.normal_f32(), rng.normal_f32(), rng.normal_f32(), rng.normal_f32());
        let s = Vec3::new(
            rng.range_f32(scale.0, scale.1),
            rng.range_f32(scale.0, scale.1),
            rng.range_f32(scale.0, scale.1),
        );
        let rest: Vec<Vec3> = (0..c.rest_coeffs())
            .map(|_| Vec3::new(rng.normal_f32(), rng.normal_f32(), rng.normal_f32()) * 0.2)
            .collect();
        let rgb = Vec3::new(rng.next_f32(), rng.next_f32(), rng.next_f32());
        c.push(p, s, q, logit(rng.range_f32(opacity.0, opacity.1)), rgb_to_sh_dc(rgb), &rest);
    }
    c
}

/// A scalar loss of an image: Σ_pixel w_pixel · colour, with fixed random weights, in f64.
fn weighted_loss(colors: &[Vec3], weights: &[Vec3]) -> f64 {
    colors
        .iter()
        .zip(weights)
        .map(|(c, w)| {
            f64::from(c.x) * f64::from(w.x) + f64::from(c.y) * f64::from(w.y) + f64::from(c.z) * f64::from(w.z)
        })
        .sum()
}

fn random_weights(rng: &mut SplitMix64, n: usize) -> Vec<Vec3> {
    (0..n).map(|_| Vec3::new(rng.range_f32(-1.0, 1.0), rng.range_f32(-1.0, 1.0), rng.range_f32(-1.0, 1.0))).collect()
}

#[test]
fn hard_forward_equals_the_reference_render_of_scene_then_weather() {
    let mut rng = SplitMix64::new(11);
    let scene = random_cloud(&mut rng, 600, 2, 1.2, (-2.6, -1.4), (0.05, 0.99));
    let weather = random_cloud(&mut rng, 400, 0, 1.2, (-3.5, -2.5), (0.2, 0.9));
    let cam = camera(83, 61);
    let bg = Vec3::new(0.1, 0.2, 0.3);
    let diff = DiffRasterizer::new(&scene, &cam, &DiffOptions { background: bg, ..DiffOptions::default() });
    let frame = diff.forward(&weather).expect("degree-0 weather");
    let mut composed = scene.clone();
    composed.append(&weather);
    let reference = render(&composed, &cam, &RenderOptions { background: bg, ..RenderOptions::default() });
    assert_eq!(frame.image.color, reference.color, "colour must equal the reference bit for bit");
    assert_eq!(frame.image.alpha, reference.alpha);
    let lit = reference.alpha.iter().filter(|a| **a > 0.5).count();
    assert!(lit > reference.alpha.len() / 3, "the test scene covers the image ({lit} pixels)");
    assert!(diff.cached_scene_contributions() > 1000);
}

/// Adds a step to one parameter of a cloud.
type Perturb = Box<dyn Fn(&mut GaussianCloud, f32)>;

/// Every parameter of every weather Gaussian against a central difference of the loss.
fn check_gradients(
    scene: &GaussianCloud,
    weather: &GaussianCloud,
    cam: &Camera,
    cutoff: Cutoff,
    eps: f32,
    kinds: &[&str],
) {
    let options = DiffOptions { background: Vec3::new(0.2, 0.1, 0.4), cutoff, ..DiffOptions::default() };
    let diff = DiffRasterizer::new(scene, cam, &options);
    let mut rng = SplitMix64::new(3);
    let weights = random_weights(&mut rng, (cam.width * cam.height) as usize);
    let frame = diff.forward(weather).expect("render");
    let grads: WeatherGradients = diff.backward(&frame, weather, &weights).expect("backward");
    let loss = |w: &GaussianCloud| weighted_loss(&diff.forward(w).expect("render").image.color, &weights);
    let mut checked = 0;
    let mut max_err = 0.0f64;
    for i in 0..weather.len() {
        let g = grads.get(i);
        let mut params: Vec<(&str, f64, Perturb)> = Vec::new();
        for axis in 0..3 {
            params.push(("position", f64::from(g.position[axis]), Box::new(move |c, d| c.positions[i][axis] += d)));
            params.push(("log_scale", f64::from(g.log_scale[axis]), Box::new(move |c, d| c.log_scales[i][axis] += d)));
            params.push(("sh_dc", f64::from(g.sh_dc[axis]), Box::new(move |c, d| c.sh_dc[i][axis] += d)));
        }
        for k in 0..4 {
            params.push((
                "rotation",
                f64::from(g.rotation[k]),
                Box::new(move |c, d| {
                    let mut v = Vec4::from(c.rotations[i]);
                    v[k] += d;
                    c.rotations[i] = Quat::from_vec4(v);
                }),
            ));
        }
        params.push(("opacity_logit", f64::from(g.opacity_logit), Box::new(move |c, d| c.opacity_logits[i] += d)));
        for (kind, analytic, perturb) in params.iter().filter(|(k, ..)| kinds.contains(k)) {
            let mut plus = weather.clone();
            perturb(&mut plus, eps);
            let mut minus = weather.clone();
            perturb(&mut minus, -eps);
            let numeric = (loss(&plus) - loss(&minus)) / (2.0 * f64::from(eps));
            let err = (numeric - analytic).abs();
            // Brush's tolerance (1 % relative) plus an absolute term at the f32 rounding noise
            // of a loss summed over the whole image (≈ 2e-3 here at ε = 1e-3).
            let tol = 2e-3 + 0.01 * numeric.abs().max(analytic.abs());
            assert!(err <= tol, "Gaussian {i} {kind}: analytic {analytic:.6} vs finite difference {numeric:.6}");
            max_err = max_err.max(err);
            checked += 1;
        }
    }
    assert!(checked >= weather.len() * kinds.len(), "checked {checked}");
    eprintln!("{checked} gradients, max abs error {max_err:.2e}");
}

/// Weather Gaussians that overlap each other and sit in front of, among and behind
/// semi-transparent scene Gaussians.
fn layered_scene() -> (GaussianCloud, GaussianCloud, Camera) {
    let cam = Camera::look_at(Vec3::new(0.0, 0.0, -3.0), Vec3::ZERO, Vec3::NEG_Y, 48, 40, 0.6);
    let mut scene = GaussianCloud::with_degree(1);
    push(
        &mut scene,
        Vec3::new(0.05, 0.0, 0.3),
        Vec3::new(0.25, 0.18, 0.1),
        Quat::from_rotation_z(0.4),
        0.6,
        Vec3::new(0.9, 0.4, 0.1),
    );
    push(
        &mut scene,
        Vec3::new(-0.1, 0.08, -0.2),
        Vec3::new(0.12, 0.2, 0.05),
        Quat::from_rotation_x(0.7),
        0.45,
        Vec3::new(0.1, 0.8, 0.3),
    );
    push(&mut scene, Vec3::new(0.0, 0.0, 1.0), Vec3::new(0.6, 0.5, 0.2), Quat::IDENTITY, 0.8, Vec3::new(0.3, 0.3, 0.9));
    let mut weather = GaussianCloud::with_degree(0);
    let q = |x: f32, y: f32, z: f32, w: f32| Quat::from_xyzw(x, y, z, w);
    push(
        &mut weather,
        Vec3::new(0.02, 0.03, -0.5),
        Vec3::new(0.08, 0.05, 0.06),
        q(0.2, -0.3, 0.1, 0.9),
        0.7,
        Vec3::new(0.95, 0.9, 0.8),
    );
    push(
        &mut weather,
        Vec3::new(0.09, -0.02, -0.45),
        Vec3::new(0.05, 0.09, 0.04),
        q(-0.1, 0.4, 0.3, 0.8),
        0.55,
        Vec3::new(0.3, 0.6, 0.9),
    );
    push(
        &mut weather,
        Vec3::new(-0.12, 0.05, 0.0),
        Vec3::new(0.07, 0.06, 0.1),
        q(0.5, 0.1, -0.2, 0.7),
        0.8,
        Vec3::new(0.7, 0.2, 0.4),
    );
    push(
        &mut weather,
        Vec3::new(0.15, 0.1, 0.6),
        Vec3::new(0.1, 0.07, 0.05),
        q(0.0, 0.0, 0.6, 0.8),
        0.6,
        Vec3::new(0.5, 0.9, 0.2),
    );
    (scene, weather, cam)
}

#[test]
fn smooth_cutoff_gradients_match_finite_differences_for_every_parameter() {
    let (scene, weather, cam) = layered_scene();
    check_gradients(
        &scene,
        &weather,
        &cam,
        Cutoff::Smooth,
        1e-3,
        &["position", "log_scale", "rotation", "opacity_logit", "sh_dc"],
    );
}

#[test]
fn hard_cutoff_colour_gradient_is_exact() {
    // The colour enters linearly and moves no threshold: finite differences hold with the
    // reference's hard rules too.
    let (scene, weather, cam) = layered_scene();
    check_gradients(&scene, &weather, &cam, Cutoff::Hard, 1e-2, &["sh_dc"]);
}

#[test]
fn a_weather_gaussian_behind_an_opaque_scene_gets_no_gradient() {
    let cam = Camera::look_at(Vec3::new(0.0, 0.0, -3.0), Vec3::ZERO, Vec3::NEG_Y, 32, 32, 0.6);
    let mut scene = GaussianCloud::with_degree(0);
    // Three nearly opaque layers covering the image: T falls below 10⁻⁴ before z = 0.5.
    for z in [0.0, 0.1, 0.2] {
        push(
            &mut scene,
            Vec3::new(0.0, 0.0, z),
            Vec3::new(3.0, 3.0, 0.01),
            Quat::IDENTITY,
            0.999,
            Vec3::new(0.2, 0.5, 0.3),
        );
    }
    let mut weather = GaussianCloud::with_degree(0);
    push(&mut weather, Vec3::new(0.0, 0.0, 0.8), Vec3::splat(0.08), Quat::IDENTITY, 0.9, Vec3::ONE); // behind
    push(&mut weather, Vec3::new(0.05, 0.0, -0.5), Vec3::splat(0.08), Quat::IDENTITY, 0.9, Vec3::ONE); // in front
    let grad = vec![Vec3::ONE; 32 * 32];
    for cutoff in [Cutoff::Hard, Cutoff::Smooth] {
        let diff = DiffRasterizer::new(&scene, &cam, &DiffOptions { cutoff, ..DiffOptions::default() });
        let frame = diff.forward(&weather).expect("render");
        let g = diff.backward(&frame, &weather, &grad).expect("backward");
        let front = g.get(1);
        assert!(
            front.color.length() > 1.0 && front.position.length() > 1e-3,
            "the front splat gets gradient: {front:?}"
        );
        let behind = g.get(0);
        let bound = if cutoff == Cutoff::Hard { 0.0 } else { 1e-5 * front.color.length() };
        for v in
            [behind.color.length(), behind.position.length(), behind.log_scale.length(), behind.opacity_logit.abs()]
        {
            assert!(v <= bound, "{cutoff:?}: the occluded splat's gradient {behind:?} exceeds {bound}");
        }
    }
}

#[test]
fn gradients_have_the_same_bits_on_one_and_two_threads() {
    let mut rng = SplitMix64::new(5);
    let scene = random_cloud(&mut rng, 300, 1, 1.0, (-2.5, -1.5), (0.1, 0.9));
    let weather = random_cloud(&mut rng, 300, 0, 1.0, (-3.5, -2.5), (0.2, 0.9));
    let cam = camera(64, 48);
    let weights = random_weights(&mut rng, 64 * 48);
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().expect("pool");
        pool.install(|| {
            let diff = DiffRasterizer::new(&scene, &cam, &DiffOptions::default());
            let frame = diff.forward(&weather).expect("render");
            diff.backward(&frame, &weather, &weights).expect("backward")
        })
    };
    let (one, two) = (run(1), run(2));
    assert_eq!(one, two);
    assert!(one.position.iter().filter(|p| p.length() > 0.0).count() > 100);
}

#[test]
fn weather_with_view_dependent_colour_or_a_wrong_gradient_size_is_refused() {
    let (scene, weather, cam) = layered_scene();
    let diff = DiffRasterizer::new(&scene, &cam, &DiffOptions::default());
    let mut sh1 = GaussianCloud::with_degree(1);
    push(&mut sh1, Vec3::ZERO, Vec3::splat(0.1), Quat::IDENTITY, 0.5, Vec3::ONE);
    assert!(diff.forward(&sh1).is_err());
    let frame = diff.forward(&weather).expect("render");
    assert!(diff.backward(&frame, &weather, &[Vec3::ONE; 3]).is_err());
    let mut fewer = weather.clone();
    fewer.retain_indices(|i| i > 0);
    assert!(diff.backward(&frame, &fewer, &vec![Vec3::ONE; 48 * 40]).is_err());
}
