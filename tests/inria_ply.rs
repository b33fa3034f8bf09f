//! The INRIA PLY reader against real files written by others (`../shared/testdata`), the
//! facts in its README, and round trips through our writers.

mod common;

use bevy_splat_weather::splat::{
    self, DecodeOrUnknown, GaussianCloud, LoadOptions, NonFinitePolicy, SplatFormat, decode_bytes, encode,
};

fn load(rel: &str) -> Option<(Vec<u8>, GaussianCloud)> {
    let path = common::testdata(rel)?;
    let bytes = std::fs::read(&path).expect("read test file");
    let loaded = splat::read_splat_file(&path, LoadOptions::default()).expect("load");
    assert_eq!(loaded.format, SplatFormat::InriaPly);
    Some((bytes, loaded.cloud))
}

#[test]
fn fox_matches_the_published_statistics() {
    let Some((_, fox)) = load("splats/fox.ply") else { return };
    let s = fox.stats();
    // 37 opacity logits are +inf (opacity exactly 1): kept, counted, not rejected.
    assert_eq!((s.count, s.sh_degree, s.non_finite, s.saturated_opacity, s.unusable), (50_000, 0, 37, 37, 0));
    let b = s.bounds.expect("bounds");
    assert!(b.min.x >= -1.0 && b.max.x <= 1.0 && b.min.y >= -1.0 && b.max.y <= 1.0, "{b:?}");
    assert!((b.min.z - 0.02).abs() < 0.01 && (b.max.z - 2.50).abs() < 0.01, "{b:?}");
    let o = s.opacity.expect("opacity");
    assert!((o.mean - 0.588).abs() < 0.001, "mean opacity {}", o.mean);
    let sc = s.scale.expect("scale");
    assert!((sc.min / 9.1e-5 - 1.0).abs() < 0.01 && (sc.max - 0.254).abs() < 0.001, "{sc:?}");
    let q = s.quat_norm.expect("quat");
    assert!(q.min >= 0.9995 && q.max <= 1.0065, "{q:?}");
    assert!((s.dc_color_in_unit - 0.995).abs() < 0.003, "{}", s.dc_color_in_unit);
}

#[test]
fn kacy_is_sh3_with_unnormalised_quaternions_and_rewrites_byte_for_byte() {
    let Some((bytes, kacy)) = load("splats/kacy_iter7000.ply") else { return };
    let s = kacy.stats();
    assert_eq!((s.count, s.sh_degree), (9_080, 3));
    let q = s.quat_norm.expect("quat");
    assert!((q.min - 0.62).abs() < 0.01 && (q.max - 1.15).abs() < 0.01, "{q:?}");
    assert!((s.opacity.expect("opacity").mean - 0.123).abs() < 0.001);
    let dc_min = kacy.sh_dc.iter().map(|d| d.min_element()).fold(f32::INFINITY, f32::min);
    let dc_max = kacy.sh_dc.iter().map(|d| d.max_element()).fold(f32::NEG_INFINITY, f32::max);
    assert!((dc_min + 1.79).abs() < 0.01 && (dc_max - 4.05).abs() < 0.01, "{dc_min} {dc_max}");
    // INRIA wrote this file; our writer writes what INRIA writes, so the bytes must match.
    let ours = encode(&kacy, SplatFormat::InriaPly).expect("encode");
    assert_eq!(ours.len(), bytes.len());
    assert!(ours == bytes, "re-encoded kacy differs from the original file");
}

#[test]
fn fox_round_trips_bit_exactly_through_ply() {
    let Some((_, fox)) = load("splats/fox.ply") else { return };
    let bytes = encode(&fox, SplatFormat::InriaPly).expect("encode");
    let back = decode_bytes(&bytes, None, LoadOptions::default()).expect("decode").cloud;
    assert_eq!(back.len(), fox.len());
    let bits = |c: &GaussianCloud| -> Vec<u32> {
        let mut v = Vec::new();
        for i in 0..c.len() {
            v.extend(c.positions[i].to_array().map(f32::to_bits));
            v.extend(c.log_scales[i].to_array().map(f32::to_bits));
            v.extend(c.rotations[i].to_array().map(f32::to_bits));
            v.push(c.opacity_logits[i].to_bits());
            v.extend(c.sh_dc[i].to_array().map(f32::to_bits));
        }
        v
    };
    assert!(bits(&back) == bits(&fox));
}

/// .splat keeps position and scale as f32 (log/exp round trip), colour and opacity as u8
/// and the quaternion as u8 per component, so the tolerances are those quantisation steps.
#[test]
fn fox_round_trips_through_dot_splat_within_its_precision() {
    let Some((_, fox)) = load("splats/fox.ply") else { return };
    let splat_bytes = encode(&fox, SplatFormat::Splat).expect("encode .splat");
    assert_eq!(splat_bytes.len(), 32 * fox.len());
    let via = decode_bytes(&splat_bytes, Some("splat"), LoadOptions { non_finite: NonFinitePolicy::Reject })
        .unwrap_or_else(|e| panic!("{e:?}"))
        .cloud;
    let ply_again = decode_bytes(&encode(&via, SplatFormat::InriaPly).expect("encode"), None, LoadOptions::default())
        .expect("decode")
        .cloud;
    assert_eq!(ply_again.len(), fox.len());
    let mut worst = [0.0f32; 5];
    for i in 0..fox.len() {
        worst[0] = worst[0].max((ply_again.positions[i] - fox.positions[i]).abs().max_element());
        worst[1] = worst[1].max((ply_again.scale(i) / fox.scale(i) - 1.0).abs().max_element());
        worst[2] = worst[2].max((ply_again.opacity(i) - fox.opacity(i)).abs());
        let (a, b) = (ply_again.base_color(i), fox.base_color(i).clamp(glam::Vec3::ZERO, glam::Vec3::ONE));
        worst[3] = worst[3].max((a - b).abs().max_element());
        worst[4] = worst[4].max(1.0 - ply_again.rotation(i).dot(fox.rotation(i)).abs());
    }
    assert_eq!(worst[0], 0.0, "positions are f32 in .splat");
    assert!(worst[1] < 1e-5, "scale rel err {}", worst[1]);
    assert!(worst[2] <= 0.5 / 255.0 + 1e-6, "opacity err {}", worst[2]);
    assert!(worst[3] <= 0.5 / 255.0 + 1e-6, "colour err {}", worst[3]);
    assert!(worst[4] < 2e-3, "rotation 1-|dot| {}", worst[4]);
}

#[test]
fn unrecognised_and_empty_files_are_named_errors() {
    let dir = tempfile::tempdir().expect("tempdir");
    let empty = dir.path().join("empty.ply");
    std::fs::write(&empty, b"").expect("write");
    let e = splat::read_splat_file(&empty, LoadOptions::default()).expect_err("empty must fail").to_string();
    assert!(e.contains("empty.ply") && e.contains("empty"), "{e}");
    let junk = dir.path().join("junk.bin");
    std::fs::write(&junk, b"GIF89a not a splat").expect("write");
    let e = splat::read_splat_file(&junk, LoadOptions::default()).expect_err("junk must fail").to_string();
    assert!(e.contains("junk.bin") && e.contains("unrecognised"), "{e}");
    let missing = dir.path().join("nope.ply");
    let e = splat::read_splat_file(&missing, LoadOptions::default()).expect_err("missing").to_string();
    assert!(e.contains("nope.ply") && e.contains("cannot read"), "{e}");
    assert!(matches!(decode_bytes(b"", None, LoadOptions::default()), Err(DecodeOrUnknown::Unknown(_))));
}
