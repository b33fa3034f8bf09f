//! The packed splat formats through the public API: the splat-transform conformance
//! fixtures, a real compressed PLY, encode → decode round trips, malformed inputs, and
//! random mutations.

mod common;

use bevy_splat_weather::glam::{Mat3, Quat, Vec3};
use bevy_splat_weather::rng::SplitMix64;
use bevy_splat_weather::splat::spz::{self, SpzVersion};
use bevy_splat_weather::splat::{
    DecodeOrUnknown, GaussianCloud, LoadOptions, LoadedCloud, NonFinitePolicy, SplatFormat, decode_bytes, dot_splat,
    read_splat_file,
};
use proptest::prelude::*;

fn keep() -> LoadOptions {
    LoadOptions { non_finite: NonFinitePolicy::Keep }
}

fn decode(bytes: &[u8], ext: &str) -> Result<LoadedCloud, String> {
    decode_bytes(bytes, Some(ext), LoadOptions::default()).map_err(|e| match e {
        DecodeOrUnknown::Decode(d) => d.to_string(),
        DecodeOrUnknown::Unknown(u) => format!("unknown format: {u}"),
    })
}

fn decode_err(bytes: &[u8], ext: &str) -> String {
    match decode(bytes, ext) {
        Ok(c) => panic!("expected an error, decoded {} Gaussians ({})", c.cloud.len(), c.detail),
        Err(e) => e,
    }
}

// ---------------------------------------------------------------------------------------
// splat-transform fixtures

/// Known quirks of the fixtures, measured from their bytes and the generator
/// (splat-transform `test/fixtures/create-fixtures.mjs`):
/// - `-raw`/`-v2` were hand-written: the colour bytes are the `.splat` bytes, i.e. they
///   skip SPZ's 0.15 colour scale, so they *decode* to different colours, and the positions
///   were stored without the conversion to SPZ's right-up-back axes, so our (spec-correct)
///   reader returns them with y and z negated relative to the `.splat`;
/// - `-v3`/`-v4` were written by the official SPZ library, which converts the PLY's
///   right-down-front axes to right-up-back; our reader converts back, so they match;
/// - the `.splat` rotation bytes (128,128,128,255) read as (w,x,y,z) = (0,0,0,≈1), a
///   180° turn about z, where the SPZ fixtures store the identity; the Gaussians are
///   isotropic, so the covariances are still equal.
#[derive(Clone, Copy)]
struct Fixture {
    name: &'static str,
    position_tolerance: f32,
    axes_flipped: bool,
    colour_bytes_are_splat_bytes: bool,
}

const SPZ_FIXTURES: [Fixture; 4] = [
    Fixture {
        name: "st_minimal-raw.spz",
        position_tolerance: 1.0 / 256.0,
        axes_flipped: true,
        colour_bytes_are_splat_bytes: true,
    },
    Fixture {
        name: "st_minimal-v2.spz",
        position_tolerance: 1.0 / 256.0,
        axes_flipped: true,
        colour_bytes_are_splat_bytes: true,
    },
    Fixture {
        name: "st_minimal-v3.spz",
        position_tolerance: 1.0 / 4096.0,
        axes_flipped: false,
        colour_bytes_are_splat_bytes: false,
    },
    Fixture {
        name: "st_minimal-v4.spz",
        position_tolerance: 1.0 / 4096.0,
        axes_flipped: false,
        colour_bytes_are_splat_bytes: false,
    },
];

/// Colour precision of SPZ: one byte step is C0 / (0.15 · 255) ≈ 0.0074 in rendered colour;
/// half a step each for SPZ and `.splat`, plus rounding slack.
const SPZ_COLOUR_TOLERANCE: f32 = 0.0045;
/// Log-scales are quantised in steps of 1/16.
const LOG_SCALE_TOLERANCE: f32 = 1.0 / 32.0 + 1e-4;
/// Both store alpha as a byte.
const OPACITY_TOLERANCE: f32 = 1.0 / 255.0;

fn load_fixture(name: &str) -> Option<LoadedCloud> {
    let path = common::testdata(&format!("formats/{name}"))?;
    Some(read_splat_file(&path, LoadOptions::default()).unwrap_or_else(|e| panic!("{name}: {e}")))
}

fn covariance_close(a: Mat3, b: Mat3, tol: f32) -> bool {
    (a - b).to_cols_array().iter().all(|d| d.abs() <= tol)
}

#[test]
fn splat_fixture_holds_the_documented_four_splats() {
    let Some(splat) = load_fixture("st_minimal.splat") else { return };
    assert_eq!((splat.format, splat.cloud.len(), splat.cloud.sh_degree), (SplatFormat::Splat, 4, 0));
    let c = &splat.cloud;
    let want = [Vec3::new(-1., 0., -1.), Vec3::new(0., 0., -1.), Vec3::new(-1., 0., 0.), Vec3::ZERO];
    assert_eq!(c.positions, want);
    for i in 0..4 {
        assert!((c.scale(i) - Vec3::splat(0.1)).abs().max_element() < 1e-6);
        assert!((c.opacity(i) - 230.0 / 255.0).abs() < 1e-5);
        assert!(c.rotation(i).z > 0.9999, "bytes 128,128,128,255 are (w,x,y,z) = (0,0,0,1)");
    }
    let rgb: Vec<[f32; 3]> = (0..4).map(|i| (c.base_color(i) * 255.0).round().to_array()).collect();
    assert_eq!(rgb, [[85., 85., 128.], [170., 85., 128.], [85., 170., 128.], [170., 170., 128.]]);
}

#[test]
fn spz_fixtures_decode_to_the_splat_fixture_within_format_precision() {
    let Some(reference) = load_fixture("st_minimal.splat") else { return };
    let r = &reference.cloud;
    for f in SPZ_FIXTURES {
        let Some(loaded) = load_fixture(f.name) else { return };
        let (c, name) = (&loaded.cloud, f.name);
        assert_eq!((loaded.format, c.len(), c.sh_degree), (SplatFormat::Spz, 4, 0), "{name}");
        eprintln!("{name} ({}):", loaded.detail);
        for i in 0..4 {
            eprintln!(
                "  p {} rgb {} a {:.4} s {} q {}",
                c.positions[i],
                c.base_color(i),
                c.opacity(i),
                c.scale(i),
                c.rotation(i)
            );
        }
        for i in 0..4 {
            let want = if f.axes_flipped { r.positions[i] * Vec3::new(1.0, -1.0, -1.0) } else { r.positions[i] };
            let dp = (c.positions[i] - want).abs().max_element();
            assert!(dp <= f.position_tolerance, "{name} #{i}: position {} vs {want}", c.positions[i]);
            let ds = (c.log_scales[i] - r.log_scales[i]).abs().max_element();
            assert!(ds <= LOG_SCALE_TOLERANCE, "{name} #{i}: log-scale off by {ds}");
            assert!((c.opacity(i) - r.opacity(i)).abs() <= OPACITY_TOLERANCE, "{name} #{i}: opacity");
            assert!(covariance_close(c.covariance(i), r.covariance(i), 2e-3), "{name} #{i}: covariance");
            assert!(c.rotation(i).dot(Quat::IDENTITY).abs() > 0.99, "{name} #{i}: SPZ stores the identity");
            let spz_bytes = (c.sh_dc[i] * 0.15 + Vec3::splat(0.5)) * 255.0;
            let splat_bytes = r.base_color(i) * 255.0;
            if f.colour_bytes_are_splat_bytes {
                assert!((spz_bytes - splat_bytes).abs().max_element() < 1e-3, "{name} #{i}: colour bytes");
            } else {
                let d = (c.base_color(i) - r.base_color(i)).abs().max_element();
                assert!(d <= SPZ_COLOUR_TOLERANCE, "{name} #{i}: colour off by {d}");
            }
        }
    }
}

#[test]
fn spz_fixtures_agree_with_each_other_where_written_alike() {
    let loaded: Option<Vec<LoadedCloud>> = SPZ_FIXTURES.iter().map(|f| load_fixture(f.name)).collect();
    let Some(all) = loaded else { return };
    let (raw, v2, v3, v4) = (&all[0].cloud, &all[1].cloud, &all[2].cloud, &all[3].cloud);
    assert_eq!(raw, v2, "v2 is the raw payload gzipped");
    for i in 0..4 {
        assert!((v3.positions[i] - v4.positions[i]).abs().max_element() <= 1.0 / 4096.0);
        assert_eq!(
            (v3.sh_dc[i], v3.log_scales[i], v3.opacity_logits[i]),
            (v4.sh_dc[i], v4.log_scales[i], v4.opacity_logits[i])
        );
        assert!(v3.rotation(i).dot(v4.rotation(i)).abs() > 0.9999);
    }
}

// ---------------------------------------------------------------------------------------
// A real compressed PLY

#[test]
fn guitar_compressed_ply_loads_with_the_documented_statistics() {
    let Some(path) = common::testdata("splats/guitar.compressed.ply") else { return };
    let loaded = read_splat_file(&path, LoadOptions::default()).unwrap_or_else(|e| panic!("{e}"));
    let c = &loaded.cloud;
    assert_eq!(loaded.format, SplatFormat::CompressedPly);
    assert_eq!((c.len(), c.sh_degree), (90_854, 0));
    assert!(loaded.detail.contains("355 chunks"), "{}", loaded.detail);
    let s = c.stats();
    assert_eq!((s.non_finite, s.zero_quaternions), (0, 0));
    let b = s.bounds.unwrap();
    assert!(b.min.y > -4.5 && b.min.y < -4.0 && b.max.y > -0.1 && b.max.y < 0.3, "y range {}…{}", b.min.y, b.max.y);
    let q = s.quat_norm.unwrap();
    assert!(q.min > 0.99 && q.max < 1.01, "|q| in {}…{}", q.min, q.max);
    let o = s.opacity.unwrap();
    assert!(o.min >= 0.0 && o.max <= 1.0 && o.mean > 0.05, "opacity {o:?}");
    eprintln!("guitar: bounds {b:?}, |q| {q:?}, opacity {o:?}, scale {:?}", s.scale);
}

#[test]
fn compressed_ply_chunk_count_mismatch_is_a_precise_error() {
    let Some(path) = common::testdata("splats/guitar.compressed.ply") else { return };
    let mut bytes = std::fs::read(path).unwrap();
    let at = bytes.windows(17).position(|w| w == b"element chunk 355").unwrap();
    bytes[at..at + 17].copy_from_slice(b"element chunk 354");
    let e = decode_err(&bytes, "ply");
    assert!(e.contains("element chunk") && e.contains("declares 354 chunks") && e.contains("= 355"), "{e}");
}

#[test]
fn truncated_compressed_ply_is_rejected_at_every_cut() {
    let Some(bytes) = common::testdata_bytes("splats/guitar.compressed.ply") else { return };
    for cut in [0, 3, 200, 600, 700, 30_000, bytes.len() / 2, bytes.len() - 1] {
        let e = decode_err(&bytes[..cut], "ply");
        assert!(!e.is_empty(), "cut {cut}");
    }
}

// ---------------------------------------------------------------------------------------
// Round trips

fn random_cloud(n: usize, degree: u8, seed: u64) -> GaussianCloud {
    let mut rng = SplitMix64::new(seed);
    let mut c = GaussianCloud::with_degree(degree);
    let rest_n = c.rest_coeffs();
    for _ in 0..n {
        let mut v3 = |lo: f32, hi: f32| Vec3::new(rng.range_f32(lo, hi), rng.range_f32(lo, hi), rng.range_f32(lo, hi));
        let p = v3(-50.0, 50.0);
        let s = v3(-7.0, 1.0);
        let axis = v3(-1.0, 1.0).normalize_or(Vec3::X);
        let dc = v3(-1.5, 1.5);
        let rest: Vec<Vec3> = (0..rest_n).map(|_| v3(-0.9, 0.9)).collect();
        let q = Quat::from_axis_angle(axis, rng.range_f32(0.0, std::f32::consts::TAU));
        c.push(p, s, q, rng.range_f32(-5.0, 5.0), dc, &rest);
    }
    c
}

fn assert_rotation_close(a: Quat, b: Quat, tol: f32, what: &str) {
    let dot = a.dot(b).abs();
    assert!(dot >= 1.0 - tol, "{what}: |q·q'| = {dot}");
}

#[test]
fn spz_round_trips_within_quantisation_for_every_version() {
    let c = random_cloud(500, 3, 7);
    for version in [SpzVersion::V2, SpzVersion::V3, SpzVersion::V4] {
        let bytes = spz::encode(&c, version);
        let d = decode(&bytes, "spz").unwrap_or_else(|e| panic!("{version:?}: {e}")).cloud;
        assert_eq!((d.len(), d.sh_degree), (500, 3), "{version:?}");
        // 50 units need 7 integer bits + sign: 12 fractional bits still fit in 24.
        let mut worst = 1.0f32;
        for i in 0..c.len() {
            let w = format!("{version:?} #{i}");
            assert!((d.positions[i] - c.positions[i]).abs().max_element() <= 0.5 / 4096.0 + 1e-5, "{w} position");
            assert!((d.log_scales[i] - c.log_scales[i]).abs().max_element() <= 1.0 / 32.0 + 1e-5, "{w} scale");
            assert!((d.opacity(i) - c.opacity(i)).abs() <= 0.5 / 255.0 + 1e-6, "{w} opacity");
            assert!((d.sh_dc[i] - c.sh_dc[i]).abs().max_element() <= 0.5 / (255.0 * 0.15) + 1e-5, "{w} dc");
            let dr = d.rest(i).iter().zip(c.rest(i)).map(|(a, b)| (*a - *b).abs().max_element()).fold(0.0, f32::max);
            assert!(dr <= 0.5 / 128.0 + 1e-6, "{w} rest off by {dr}");
            // v2 keeps 8-bit x, y, z and rebuilds w = √(1 − |xyz|²), which is ill-conditioned
            // as w → 0 (the reason v3 moved to smallest-three): up to ~0.3 % off in |q·q'|.
            let tol = if version == SpzVersion::V2 { 5e-3 } else { 2e-5 };
            assert_rotation_close(d.rotation(i), c.rotation(i), tol, &w);
            worst = worst.min(d.rotation(i).dot(c.rotation(i)).abs());
        }
        eprintln!("{version:?}: worst |q·q'| {worst}");
    }
}

#[test]
fn splat_round_trips_within_u8_precision() {
    let c = random_cloud(300, 2, 11);
    let d = decode(&dot_splat::encode(&c), "splat").unwrap().cloud;
    assert_eq!((d.len(), d.sh_degree), (300, 0), ".splat keeps the DC colour only");
    for i in 0..c.len() {
        assert_eq!(d.positions[i], c.positions[i]);
        assert!((d.log_scales[i] - c.log_scales[i]).abs().max_element() < 1e-5);
        let want = c.base_color(i).clamp(Vec3::ZERO, Vec3::ONE);
        assert!((d.base_color(i) - want).abs().max_element() <= 0.5 / 255.0 + 1e-6);
        assert!((d.opacity(i) - c.opacity(i)).abs() <= 0.5 / 255.0 + 1e-6);
        assert_rotation_close(d.rotation(i), c.rotation(i), 1e-3, &format!(".splat #{i}"));
    }
}

// ---------------------------------------------------------------------------------------
// Malformed inputs

fn gzip(data: &[u8]) -> Vec<u8> {
    use std::io::Write;
    let mut e = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::default());
    e.write_all(data).unwrap();
    e.finish().unwrap()
}

fn gunzip(data: &[u8]) -> Vec<u8> {
    use std::io::Read;
    let mut out = Vec::new();
    flate2::read::GzDecoder::new(data).read_to_end(&mut out).unwrap();
    out
}

#[test]
fn truncated_spz_and_splat_files_give_errors_at_every_cut() {
    let c = random_cloud(20, 1, 3);
    let inputs = [
        ("v2", spz::encode(&c, SpzVersion::V2), "spz"),
        ("v3", spz::encode(&c, SpzVersion::V3), "spz"),
        ("v4", spz::encode(&c, SpzVersion::V4), "spz"),
        ("raw", gunzip(&spz::encode(&c, SpzVersion::V3)), "spz"),
        (".splat", dot_splat::encode(&c), "splat"),
    ];
    for (what, bytes, ext) in inputs {
        for cut in [1, 4, 10, 15, 16, 31, 33, 64, bytes.len() / 2, bytes.len() - 1] {
            if ext == "splat" && cut % dot_splat::BYTES_PER_SPLAT == 0 {
                continue; // a headerless file cut at a record boundary is a valid, shorter file
            }
            let e = decode_err(&bytes[..cut.min(bytes.len() - 1)], ext);
            assert!(!e.is_empty(), "{what} cut at {cut}");
        }
    }
    let raw = gunzip(&spz::encode(&c, SpzVersion::V3));
    let e = decode_err(&raw[..raw.len() - 5], "spz");
    assert!(e.contains("`sh`") && e.contains("truncated"), "{e}");
    let e = decode_err(&dot_splat::encode(&c)[..100], "splat");
    assert!(e.contains("100 bytes is not a multiple of the 32-byte record"), "{e}");
}

#[test]
fn wrong_magic_and_unsupported_versions_are_named() {
    let raw = gunzip(&spz::encode(&random_cloud(3, 0, 1), SpzVersion::V2));
    let mut bad = raw.clone();
    bad[0] = b'X';
    let e = decode_err(&gzip(&bad), "spz");
    assert!(e.contains("`magic`") && e.contains("NGSP"), "{e}");
    for (version, needle) in [(1u32, "version 1"), (5, "unsupported version 5"), (4, "version 4 inside a gzip")] {
        let mut v = raw.clone();
        v[4..8].copy_from_slice(&version.to_le_bytes());
        let e = decode_err(&gzip(&v), "spz");
        assert!(e.contains("`version`") && e.contains(needle), "{e}");
    }
    let mut deg = raw.clone();
    deg[12] = 4;
    assert!(decode_err(&gzip(&deg), "spz").contains("SH degree 4 is not supported"));
}

#[test]
fn header_counts_larger_than_the_data_are_rejected_before_allocating() {
    let raw = gunzip(&spz::encode(&random_cloud(4, 0, 2), SpzVersion::V3));
    for points in [5u32, 1 << 27, spz::MAX_POINTS] {
        let mut v = raw.clone();
        v[8..12].copy_from_slice(&points.to_le_bytes());
        for bytes in [gzip(&v), v.clone()] {
            let e = decode_err(&bytes, "spz");
            assert!(e.contains("truncated") && e.contains("stream needs"), "{points}: {e}");
        }
    }
    let mut huge = raw.clone();
    huge[8..12].copy_from_slice(&u32::MAX.to_le_bytes());
    let e = decode_err(&gzip(&huge), "spz");
    assert!(e.contains("`numPoints`") && e.contains("exceeds the supported maximum"), "{e}");
}

#[test]
fn spz_decompressing_to_more_than_the_header_implies_is_rejected() {
    let raw = gunzip(&spz::encode(&random_cloud(4, 1, 5), SpzVersion::V2));
    let mut padded = raw.clone();
    padded.extend_from_slice(&[0u8; 1000]);
    let e = decode_err(&gzip(&padded), "spz");
    assert!(e.contains("decompressed size exceeds what the header implies"), "{e}");
    let e = decode_err(&padded, "spz");
    assert!(e.contains("1000 bytes follow the last stream"), "{e}");
    // A gzip bomb: 64 MiB of zeros after a 1-point header is cut off after one extra byte.
    let mut bomb = raw[..16].to_vec();
    bomb[8..12].copy_from_slice(&1u32.to_le_bytes());
    bomb.resize(64 << 20, 0);
    let e = decode_err(&gzip(&bomb), "spz");
    assert!(e.contains("exceeds what the header implies"), "{e}");
}

#[test]
fn spz_v4_table_of_contents_is_checked_against_the_file() {
    let bytes = spz::encode(&random_cloud(10, 0, 9), SpzVersion::V4);
    let mut past = bytes.clone();
    past[16..20].copy_from_slice(&(bytes.len() as u32 + 100).to_le_bytes());
    let e = decode_err(&past, "spz");
    assert!(e.contains("`tocByteOffset`") && e.contains("extends past the end"), "{e}");
    let mut big = bytes.clone();
    big[32..40].copy_from_slice(&(u64::MAX / 2).to_le_bytes()); // positions: compressed size
    let e = decode_err(&big, "spz");
    assert!(e.contains("`positions`") && e.contains("past the end"), "{e}");
    let mut wrong = bytes.clone();
    wrong[40..48].copy_from_slice(&1000u64.to_le_bytes()); // positions: uncompressed size
    let e = decode_err(&wrong, "spz");
    assert!(e.contains("`positions`") && e.contains("header implies 90"), "{e}");
    let mut streams = bytes.clone();
    streams[15] = 6;
    assert!(decode_err(&streams, "spz").contains("`numStreams`"));
    let e = decode_err(&bytes[..bytes.len() - 3], "spz");
    assert!(e.contains("`rotations`"), "the last stream is cut: {e}");
}

// ---------------------------------------------------------------------------------------
// Random mutations never panic

/// A tiny compressed PLY: one chunk, `n` packed vertices, an SH1 element.
fn small_compressed_ply(n: usize) -> Vec<u8> {
    let mut h = String::from("ply\nformat binary_little_endian 1.0\nelement chunk 1\n");
    for p in ["min_x", "min_y", "min_z", "max_x", "max_y", "max_z"] {
        h += &format!("property float {p}\n");
    }
    for p in ["min_scale_x", "min_scale_y", "min_scale_z", "max_scale_x", "max_scale_y", "max_scale_z"] {
        h += &format!("property float {p}\n");
    }
    h += &format!("element vertex {n}\n");
    for p in ["packed_position", "packed_rotation", "packed_scale", "packed_color"] {
        h += &format!("property uint {p}\n");
    }
    h += &format!("element sh {n}\n");
    (0..9).for_each(|j| h += &format!("property uchar f_rest_{j}\n"));
    h += "end_header\n";
    let mut out = h.into_bytes();
    for v in [-1.0f32, -1.0, -1.0, 1.0, 1.0, 1.0, -6.0, -6.0, -6.0, -1.0, -1.0, -1.0] {
        out.extend_from_slice(&v.to_le_bytes());
    }
    let mut rng = SplitMix64::new(42);
    (0..4 * n).for_each(|_| out.extend_from_slice(&(rng.next_u64() as u32).to_le_bytes()));
    (0..9 * n).for_each(|_| out.push(rng.next_u64() as u8));
    out
}

fn mutation_inputs() -> Vec<(Vec<u8>, &'static str)> {
    let c = random_cloud(6, 1, 99);
    let cp = small_compressed_ply(6);
    assert_eq!(decode(&cp, "ply").unwrap().cloud.len(), 6);
    vec![
        (dot_splat::encode(&c), "splat"),
        (spz::encode(&c, SpzVersion::V2), "spz"),
        (spz::encode(&c, SpzVersion::V3), "spz"),
        (spz::encode(&c, SpzVersion::V4), "spz"),
        (gunzip(&spz::encode(&c, SpzVersion::V3)), "spz"),
        (cp, "ply"),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 200, failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn mutated_or_truncated_files_never_panic(
        which in 0usize..6,
        flips in proptest::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 0..6),
        cut in any::<prop::sample::Index>(),
        truncate in any::<bool>(),
    ) {
        let inputs = mutation_inputs();
        let (mut bytes, ext) = inputs[which].clone();
        for (at, value) in flips {
            let i = at.index(bytes.len());
            bytes[i] = value;
        }
        if truncate {
            bytes.truncate(cut.index(bytes.len()));
        }
        // Any outcome but a panic is fine; a success must be a consistent cloud.
        if let Ok(loaded) = decode_bytes(&bytes, Some(ext), keep()) {
            prop_assert!(loaded.cloud.is_consistent());
        }
    }
}
