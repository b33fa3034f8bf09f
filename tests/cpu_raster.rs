//! The CPU reference rasteriser against closed-form truth: the analytic footprint of a
//! projected Gaussian, SH colour from a directly written basis, the compositing equation for
//! layered splats, the INRIA constants (0.99 alpha clamp, 10⁻⁴ transmittance stop), depth maps,
//! culling, a real trained scene, and PNG / GIF round trips through independent decoders.

mod common;

use std::f32::consts::PI;

use bevy_splat_weather::glam::{Affine3A, Quat, Vec3};
use bevy_splat_weather::render::{self, GifWriter, ImageError, RenderOptions, RenderOutput};
use bevy_splat_weather::scene::Camera;
use bevy_splat_weather::splat::{self, GaussianCloud, LoadOptions, logit, rgb_to_sh_dc};

/// Camera at the world origin with world axes = camera axes (x right, y down, z forward).
fn origin_camera(size: u32, focal: f32) -> Camera {
    Camera::new(size, size, focal, focal, Affine3A::IDENTITY)
}

fn push(cloud: &mut GaussianCloud, position: Vec3, scale: Vec3, rotation: Quat, opacity: f32, rgb: Vec3) {
    let rest = vec![Vec3::ZERO; cloud.rest_coeffs()];
    cloud.push(position, scale.map(f32::ln), rotation, logit(opacity), rgb_to_sh_dc(rgb), &rest);
}

fn centre(out: &RenderOutput) -> usize {
    out.pixel_index(out.width / 2, out.height / 2)
}

fn close(a: Vec3, b: Vec3, tol: f32) -> bool {
    (a - b).abs().max_element() <= tol
}

/// Compares every pixel of `out` with `opacity · rgb · exp(−½ dᵀ Σ⁻¹ d)` for the 2D covariance
/// `[[sxx, sxy], [sxy, syy]]` centred on the image centre. `opacity` is small enough that the
/// splat's alpha at its 3σ radius is below 1/255, so the truth needs no tile or radius rule.
fn assert_footprint(out: &RenderOutput, opacity: f32, rgb: Vec3, sxx: f32, sxy: f32, syy: f32) {
    let det = sxx * syy - sxy * sxy;
    let (a, b, c) = (syy / det, -sxy / det, sxx / det);
    let (u0, v0) = (out.width as f32 * 0.5, out.height as f32 * 0.5);
    let mut lit = 0;
    for y in 0..out.height {
        for x in 0..out.width {
            let (dx, dy) = (x as f32 + 0.5 - u0, y as f32 + 0.5 - v0);
            let alpha = opacity * (-0.5 * (a * dx * dx + 2.0 * b * dx * dy + c * dy * dy)).exp();
            if (alpha - 1.0 / 255.0).abs() < 1e-5 {
                continue; // on the skip threshold itself either answer is right
            }
            let want = if alpha < 1.0 / 255.0 { Vec3::ZERO } else { alpha * rgb };
            lit += usize::from(alpha >= 1.0 / 255.0);
            let got = out.color[out.pixel_index(x, y)];
            assert!(close(got, want, 2e-6), "pixel ({x}, {y}): {got} vs analytic {want}");
        }
    }
    assert!(lit > 20, "footprint covers {lit} pixels");
}

#[test]
fn isotropic_gaussian_renders_the_analytic_2d_gaussian() {
    let (f, z, s, opacity) = (100.0, 4.0, 0.2, 0.3);
    let rgb = Vec3::new(0.9, 0.5, 0.2);
    let mut cloud = GaussianCloud::with_degree(0);
    push(&mut cloud, Vec3::new(0.0, 0.0, z), Vec3::splat(s), Quat::IDENTITY, opacity, rgb);
    let out = render::render(&cloud, &origin_camera(81, f), &RenderOptions::default());
    // Peak: the projected centre (40.5, 40.5) is pixel (40, 40)'s sample point.
    assert!(close(out.color[centre(&out)], opacity * rgb, 1e-6), "peak {}", out.color[centre(&out)]);
    // σ² = (f·s/z)² + 0.3 (EWA + INRIA's low-pass).
    let var = (f * s / z).powi(2) + 0.3;
    assert_footprint(&out, opacity, rgb, var, 0.0, var);
}

#[test]
fn rotated_anisotropic_gaussian_matches_its_analytic_conic() {
    let (f, z, theta, opacity) = (100.0, 4.0, 0.6f32, 0.3);
    let (sx, sy) = (0.3, 0.1);
    let rgb = Vec3::new(0.3, 0.8, 0.6);
    let mut cloud = GaussianCloud::with_degree(0);
    // A rotation about the optical axis, stored un-normalised (×2.5) as trained files may be.
    let q = Quat::from_rotation_z(theta) * 2.5;
    push(&mut cloud, Vec3::new(0.0, 0.0, z), Vec3::new(sx, sy, 0.25), q, opacity, rgb);
    let out = render::render(&cloud, &origin_camera(81, f), &RenderOptions::default());
    // On the axis, J = diag(f/z, f/z) (its depth column vanishes), so
    // Σ2D = (f/z)² R diag(sx², sy²) Rᵀ + 0.3 I with R the 2D rotation by θ.
    let k = (f / z).powi(2);
    let (cs, sn) = (theta.cos(), theta.sin());
    let sxx = k * (cs * cs * sx * sx + sn * sn * sy * sy) + 0.3;
    let syy = k * (sn * sn * sx * sx + cs * cs * sy * sy) + 0.3;
    let sxy = k * cs * sn * (sx * sx - sy * sy);
    assert_footprint(&out, opacity, rgb, sxx, sxy, syy);
}

/// Real SH basis up to degree 3, written out from its textbook normalisations (√(2l+1)/(4π)
/// factors) with the sign convention of INRIA's `sh_utils.py`.
fn direct_sh(dc: Vec3, rest: &[Vec3], d: Vec3) -> Vec3 {
    let (x, y, z) = (d.x, d.y, d.z);
    let c0 = 0.5 / PI.sqrt();
    let c1 = (3.0 / (4.0 * PI)).sqrt();
    let c2a = 0.5 * (15.0 / PI).sqrt();
    let c2b = 0.25 * (5.0 / PI).sqrt();
    let c2c = 0.25 * (15.0 / PI).sqrt();
    let c3a = 0.25 * (35.0 / (2.0 * PI)).sqrt();
    let c3b = 0.5 * (105.0 / PI).sqrt();
    let c3c = 0.25 * (21.0 / (2.0 * PI)).sqrt();
    let c3d = 0.25 * (7.0 / PI).sqrt();
    let c3e = 0.25 * (105.0 / PI).sqrt();
    let basis = [
        -c1 * y,
        c1 * z,
        -c1 * x,
        c2a * x * y,
        -c2a * y * z,
        c2b * (2.0 * z * z - x * x - y * y),
        -c2a * x * z,
        c2c * (x * x - y * y),
        -c3a * y * (3.0 * x * x - y * y),
        c3b * x * y * z,
        -c3c * y * (4.0 * z * z - x * x - y * y),
        c3d * z * (2.0 * z * z - 3.0 * x * x - 3.0 * y * y),
        -c3c * x * (4.0 * z * z - x * x - y * y),
        c3e * z * (x * x - y * y),
        -c3a * x * (x * x - 3.0 * y * y),
    ];
    let sum = rest.iter().zip(basis).fold(c0 * dc, |acc, (k, b)| acc + *k * b);
    (sum + Vec3::splat(0.5)).max(Vec3::ZERO)
}

#[test]
fn degree_3_sh_colour_follows_the_viewing_direction() {
    let position = Vec3::new(0.3, -0.2, 0.5);
    let dc = Vec3::new(0.4, -0.3, 0.1);
    // Distinct values per (channel, coefficient).
    let rest: Vec<Vec3> = (0..15)
        .map(|k| {
            let k = k as f32;
            Vec3::new(0.03 * (k + 1.0) * (-1f32).powi(k as i32), 0.02 * (7.0 - k), -0.015 * (k - 4.0))
        })
        .collect();
    let opacity = 0.8;
    let mut cloud = GaussianCloud::with_degree(3);
    cloud.push(position, Vec3::splat(0.05f32.ln()), Quat::IDENTITY, logit(opacity), dc, &rest);
    for eye_offset in [
        Vec3::new(0.0, 0.0, -3.0),
        Vec3::new(2.0, 1.0, 1.5),
        Vec3::new(-1.0, -2.5, 0.7),
        Vec3::new(0.4, 3.0, -0.3),
        Vec3::new(-2.2, 0.3, -1.9),
    ] {
        let up = if eye_offset.normalize().dot(Vec3::Y).abs() > 0.9 { Vec3::Z } else { Vec3::Y };
        let camera = Camera::look_at(position + eye_offset, position, up, 33, 33, 0.8);
        let out = render::render(&cloud, &camera, &RenderOptions::default());
        let want = opacity * direct_sh(dc, &rest, -eye_offset.normalize());
        let got = out.color[centre(&out)];
        assert!(close(got, want, 1e-4), "from {eye_offset}: {got} vs {want}");

        let dc_only = render::render(&cloud, &camera, &RenderOptions { max_sh_degree: 0, ..Default::default() });
        let want_dc = opacity * direct_sh(dc, &[], Vec3::Z);
        assert!(close(dc_only.color[centre(&dc_only)], want_dc, 1e-4), "max_sh_degree 0 is DC only");
    }
}

#[test]
fn overlapping_splats_composite_in_depth_order_not_index_order() {
    let (o1, o2) = (0.6, 0.7);
    let (c1, c2) = (Vec3::new(1.0, 0.2, 0.1), Vec3::new(0.1, 0.3, 0.9));
    let camera = origin_camera(33, 60.0);
    for (z_a, z_b) in [(2.0, 3.0), (3.0, 2.0)] {
        for a_first in [true, false] {
            let mut cloud = GaussianCloud::with_degree(0);
            let a = (Vec3::new(0.0, 0.0, z_a), o1, c1);
            let b = (Vec3::new(0.0, 0.0, z_b), o2, c2);
            for (p, o, c) in if a_first { [a, b] } else { [b, a] } {
                push(&mut cloud, p, Vec3::splat(0.5), Quat::IDENTITY, o, c);
            }
            let out = render::render(&cloud, &camera, &RenderOptions::default());
            let ((n_o, n_c), (f_o, f_c)) = if z_a < z_b { ((o1, c1), (o2, c2)) } else { ((o2, c2), (o1, c1)) };
            let want = n_o * n_c + (1.0 - n_o) * f_o * f_c;
            let got = out.color[centre(&out)];
            assert!(close(got, want, 1e-6), "z = ({z_a}, {z_b}), a first: {a_first}: {got} vs {want}");
            let alpha = 1.0 - (1.0 - n_o) * (1.0 - f_o);
            assert!((out.alpha[centre(&out)] - alpha).abs() < 1e-6);
        }
    }
}

#[test]
fn near_plane_culls_and_background_shows_where_nothing_is() {
    let bg = Vec3::new(0.2, 0.4, 0.6);
    let options = RenderOptions { background: bg, ..Default::default() };
    let mut cloud = GaussianCloud::with_degree(0);
    push(&mut cloud, Vec3::new(0.0, 0.0, 0.15), Vec3::splat(0.004), Quat::IDENTITY, 0.9, Vec3::ONE);
    let mut camera = origin_camera(33, 60.0);
    let culled = render::render(&cloud, &camera, &options);
    assert!(culled.alpha.iter().all(|&a| a == 0.0), "z = 0.15 is inside the 0.2 near plane");
    assert!(culled.color.iter().all(|&c| c == bg));
    camera.near = 0.1;
    let shown = render::render(&cloud, &camera, &options);
    let k = centre(&shown);
    assert!((shown.alpha[k] - 0.9).abs() < 1e-6);
    assert!(close(shown.color[k], 0.9 * Vec3::ONE + 0.1 * bg, 1e-6), "C + T·bg");
    assert_eq!(shown.color[0], bg, "a corner far from the splat is background");
    assert_eq!((shown.alpha[0], shown.expected_depth[0], shown.median_depth[0]), (0.0, 0.0, 0.0));
}

#[test]
fn alpha_is_clamped_to_0_99_and_compositing_stops_below_1e_4_transmittance() {
    let camera = origin_camera(33, 60.0);
    let mut saturated = GaussianCloud::with_degree(0);
    saturated.push(Vec3::new(0.0, 0.0, 2.0), Vec3::splat(0.3f32.ln()), Quat::IDENTITY, f32::INFINITY, Vec3::ZERO, &[]);
    let out = render::render(&saturated, &camera, &RenderOptions { background: Vec3::ONE, ..Default::default() });
    // Opacity 1 is clamped to α = 0.99; DC 0 is grey 0.5.
    assert!(close(out.color[centre(&out)], Vec3::splat(0.99 * 0.5 + 0.01), 1e-6));
    assert!((out.alpha[centre(&out)] - 0.99).abs() < 1e-6);

    // Three layers of α = 0.98: T goes 1 → 0.02 → 4·10⁻⁴; the third would give 8·10⁻⁶ < 10⁻⁴, so
    // INRIA stops before blending it.
    let mut layers = GaussianCloud::with_degree(0);
    let colours = [Vec3::new(0.2, 0.0, 0.0), Vec3::new(0.0, 0.5, 0.0), Vec3::ONE];
    for (k, c) in colours.iter().enumerate() {
        push(&mut layers, Vec3::new(0.0, 0.0, 2.0 + k as f32), Vec3::splat(0.5), Quat::IDENTITY, 0.98, *c);
    }
    let out = render::render(&layers, &camera, &RenderOptions::default());
    let want = 0.98 * colours[0] + 0.02 * 0.98 * colours[1];
    assert!(close(out.color[centre(&out)], want, 1e-6), "{} vs {want}", out.color[centre(&out)]);
    assert!((out.alpha[centre(&out)] - (1.0 - 0.02 * 0.02)).abs() < 1e-6);
}

#[test]
fn expected_and_median_depth_of_two_layers_match_the_formulas() {
    let camera = origin_camera(33, 60.0);
    let (z1, z2) = (2.0f32, 5.0f32);
    // (α1, α2, median): T after both layers is (1 − α1)(1 − α2).
    for (a1, a2, median) in [(0.3f32, 0.6f32, z2), (0.6, 0.5, z1), (0.2, 0.3, 0.0)] {
        let mut cloud = GaussianCloud::with_degree(0);
        // The far layer first in index order: depth decides.
        push(&mut cloud, Vec3::new(0.0, 0.0, z2), Vec3::splat(2.0), Quat::IDENTITY, a2, Vec3::ONE);
        push(&mut cloud, Vec3::new(0.0, 0.0, z1), Vec3::splat(0.8), Quat::IDENTITY, a1, Vec3::ONE);
        let out = render::render(&cloud, &camera, &RenderOptions::default());
        let k = centre(&out);
        let (w1, w2) = (a1, (1.0 - a1) * a2);
        let expected = (w1 * z1 + w2 * z2) / (w1 + w2);
        assert!((out.expected_depth[k] - expected).abs() < 1e-5, "{} vs {expected}", out.expected_depth[k]);
        assert_eq!(out.median_depth[k], median, "alphas ({a1}, {a2})");
        assert!((out.alpha[k] - (w1 + w2)).abs() < 1e-6);
    }
}

#[test]
fn render_is_deterministic_and_an_empty_camera_gives_an_empty_image() {
    let mut cloud = GaussianCloud::with_degree(0);
    let mut rng = bevy_splat_weather::rng::SplitMix64::new(11);
    for _ in 0..2_000 {
        let p = Vec3::new(rng.range_f32(-1.0, 1.0), rng.range_f32(-1.0, 1.0), rng.range_f32(2.0, 2.1));
        let c = Vec3::new(rng.next_f32(), rng.next_f32(), rng.next_f32());
        push(&mut cloud, p, Vec3::splat(rng.range_f32(0.01, 0.1)), Quat::IDENTITY, rng.range_f32(0.1, 0.9), c);
    }
    let camera = Camera::new(97, 61, 50.0, 50.0, Affine3A::IDENTITY);
    let a = render::render(&cloud, &camera, &RenderOptions::default());
    let b = render::render(&cloud, &camera, &RenderOptions::default());
    assert_eq!(a, b);
    assert_eq!((a.color.len(), a.alpha.len()), (97 * 61, 97 * 61));
    let empty = render::render(&cloud, &Camera { width: 0, ..camera }, &RenderOptions::default());
    assert!(empty.color.is_empty() && empty.alpha.is_empty() && empty.expected_depth.is_empty());
}

#[test]
fn fox_renders_with_real_coverage_from_a_camera_at_its_centre() {
    let Some(path) = common::testdata("splats/fox.ply") else { return };
    let cloud = splat::read_splat_file(&path, LoadOptions::default()).expect("fox.ply loads").cloud;
    let target = cloud.bounds().expect("bounds").center();
    // The fox is z-up; look at it horizontally from 3 m.
    let camera = Camera::look_at(target + Vec3::new(3.0, -0.5, 0.3), target, Vec3::Z, 160, 120, 0.9);
    let out = render::render(&cloud, &camera, &RenderOptions::default());
    assert!(out.color.iter().all(|c| c.is_finite()) && out.alpha.iter().all(|a| a.is_finite()));
    assert!(out.alpha.iter().all(|a| (0.0..=1.0).contains(a)));
    let covered = out.alpha.iter().filter(|&&a| a > 0.5).count() as f32 / out.alpha.len() as f32;
    assert!((0.05..0.9).contains(&covered), "fox covers {covered} of the image");
    // Depths of covered pixels lie within the fox's extent around the 3 m distance.
    let dist = Vec3::new(3.0, -0.5, 0.3).length();
    for (k, &a) in out.alpha.iter().enumerate() {
        if a > 0.5 {
            for d in [out.expected_depth[k], out.median_depth[k]] {
                assert!((dist - 2.0..dist + 2.0).contains(&d), "pixel {k}: depth {d} for a fox {dist} m away");
            }
        }
    }
    let lit = out.color.iter().filter(|c| c.max_element() > 0.05).count();
    assert!(lit as f32 > 0.05 * out.color.len() as f32, "the fox is not black");
}

#[test]
fn png_round_trips_through_the_png_decoder() {
    let dir = tempfile::tempdir().expect("temp dir");
    let path = dir.path().join("frame.png");
    let (w, h) = (7u32, 5u32);
    let rgba: Vec<u8> = (0..w * h * 4).map(|i| (i * 37 % 251) as u8).collect();
    render::write_png(&path, w, h, &rgba).expect("write png");
    let decoder = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(&path).expect("open")));
    let mut reader = decoder.read_info().expect("png header");
    let mut buf = vec![0; reader.output_buffer_size().expect("size")];
    let info = reader.next_frame(&mut buf).expect("png frame");
    assert_eq!((info.width, info.height, info.color_type), (w, h, png::ColorType::Rgba));
    assert_eq!(&buf[..info.buffer_size()], &rgba[..]);
    assert_eq!(std::fs::read_dir(dir.path()).expect("list").count(), 1, "no temporary file left");

    let short = render::write_png(&dir.path().join("bad.png"), w, h, &rgba[1..]);
    assert!(matches!(short, Err(ImageError::BufferSize { expected: 140, actual: 139, .. })), "{short:?}");
    assert!(!dir.path().join("bad.png").exists());
}

#[test]
fn gif_round_trips_frames_through_the_gif_decoder() {
    let dir = tempfile::tempdir().expect("temp dir");
    let path = dir.path().join("anim.gif");
    let (w, h) = (12u32, 8u32);
    // Few colours per frame, so NeuQuant keeps them exactly.
    let frames: Vec<Vec<u8>> = (0..4u8)
        .map(|f| {
            (0..w * h)
                .flat_map(|p| if (p + u32::from(f)) % 3 == 0 { [200, 30, 60 * f, 255] } else { [10, 240, 90, 255] })
                .collect()
        })
        .collect();
    let mut gif_out = GifWriter::create(&path, w, h, 20).expect("create gif");
    assert_eq!(gif_out.delay_centiseconds(), 5);
    for f in &frames {
        gif_out.push_frame(f).expect("frame");
    }
    assert!(matches!(gif_out.push_frame(&frames[0][4..]), Err(ImageError::BufferSize { .. })));
    assert!(!path.exists(), "nothing at the target before finish");
    gif_out.finish().expect("finish");

    let mut options = gif::DecodeOptions::new();
    options.set_color_output(gif::ColorOutput::RGBA);
    let mut decoder = options.read_info(std::fs::File::open(&path).expect("open")).expect("gif header");
    assert_eq!((u32::from(decoder.width()), u32::from(decoder.height())), (w, h));
    let mut decoded = Vec::new();
    while let Some(frame) = decoder.read_next_frame().expect("gif frame") {
        assert_eq!(frame.delay, 5);
        decoded.push(frame.buffer.to_vec());
    }
    assert_eq!(decoded, frames);
    assert_eq!(std::fs::read_dir(dir.path()).expect("list").count(), 1, "no temporary file left");

    let abandoned = dir.path().join("abandoned.gif");
    let mut partial = GifWriter::create(&abandoned, w, h, 10).expect("create");
    partial.push_frame(&frames[0]).expect("frame");
    drop(partial);
    assert!(!abandoned.exists(), "a writer dropped without finish leaves no file");
    assert!(matches!(GifWriter::create(&abandoned, 70_000, 2, 10), Err(ImageError::Dimensions { .. })));
    assert!(matches!(GifWriter::create(&abandoned, 2, 2, 0), Err(ImageError::FrameRate { .. })));
}
