//! The `.wtraj` format through the public API: round trips (exact in version 2, within the
//! quantisation bound in version 3), precise errors for every
//! kind of damage (magic, version, truncation anywhere, flipped bytes, absurd lengths,
//! inconsistent counts, bad preset text), a bounded proptest of random mutations that must
//! never panic, and the temporary-file writer that never leaves a partial file.

use std::path::Path;

use bevy_splat_weather::effects::builtin_preset;
use bevy_splat_weather::effects::trajectory::TrajectoryError;
use bevy_splat_weather::effects::trajectory::{
    FrameRecord, FreezeEvent, Location, MAX_RECORD_BYTES, TrajectoryErrorKind as Kind, TrajectoryFileWriter,
    TrajectoryHeader, TrajectoryReader, TrajectoryWriter, VERSION, WetnessState, fnv1a64, summarize_trajectory,
};
use bevy_splat_weather::effects::volume::{Footprint, WeatherVolume};
use bevy_splat_weather::rng::SplitMix64;
use bevy_splat_weather::scene::frame::SimFrame;
use glam::{Quat, Vec3};
use proptest::prelude::*;

/// Offset of the header record: after the magic (8) and the version (4).
const HEADER_AT: usize = 12;
/// Offset of the header's payload: record tag (4) and length (8) follow the preamble.
const HEADER_PAYLOAD_AT: usize = HEADER_AT + 12;

fn header() -> TrajectoryHeader {
    let preset = builtin_preset("rainfall").unwrap_or_else(|e| panic!("{e}"));
    let frame = SimFrame::from_parts(Quat::from_rotation_x(-0.4), Vec3::new(0.1, 0.2, 0.3), 0.35, Vec3::splat(0.5))
        .unwrap_or_else(|e| panic!("{e}"));
    let mut h = TrajectoryHeader::new(preset, frame);
    (h.seed, h.scene_gaussians, h.frames_planned) = (0xDEAD_BEEF, 50_000, 3);
    h.flags.collision_mesh = true;
    assert!(h.flags.has_wetness, "rainfall has a wetness grid");
    // An L-shaped scene footprint on a 13² mask (169 bits: not a whole number of bytes).
    let points = (0..40).map(|i| {
        let t = i as f32 / 39.0;
        if i % 2 == 0 { Vec3::new(0.2 + 0.5 * t, 0.1, 0.3) } else { Vec3::new(0.2, 0.1, 0.3 + 0.4 * t) }
    });
    let footprint = Footprint::from_points(points, 13).unwrap_or_else(|| panic!("finite points"));
    h.volume = WeatherVolume::new(&h.preset, Some(footprint));
    h
}

fn vec3(r: &mut SplitMix64) -> Vec3 {
    Vec3::new(r.range_f32(-3.0, 3.0), r.range_f32(-3.0, 3.0), r.range_f32(-3.0, 3.0))
}

fn random_frame(r: &mut SplitMix64, index: u32) -> FrameRecord {
    let n = r.below(40) as usize;
    let quat = |r: &mut SplitMix64| Quat::from_xyzw(r.normal_f32(), r.normal_f32(), r.normal_f32(), r.normal_f32());
    let freezes = (0..r.below(6))
        .map(|_| FreezeEvent { id: r.below(1000), position: vec3(r), normal: vec3(r).normalize(), frame: index })
        .collect();
    let mut cell = 0;
    let cells = (0..r.below(8))
        .map(|_| {
            cell += 1 + r.below(50);
            (cell, r.next_f32() + 0.01)
        })
        .collect();
    FrameRecord {
        frame: index,
        time: f64::from(index + 1) * 4e-3,
        ids: (0..n).map(|_| r.below(u32::MAX)).collect(),
        positions: (0..n).map(|_| vec3(r)).collect(),
        velocities: (0..n).map(|_| vec3(r)).collect(),
        rotations: (0..n).map(|_| quat(r)).collect(),
        freezes,
        wetness: index.is_multiple_of(2).then_some(WetnessState { resolution: 16, cells }),
    }
}

fn frames(seed: u64) -> Vec<FrameRecord> {
    let mut r = SplitMix64::new(seed);
    (0..3).map(|i| random_frame(&mut r, i)).collect()
}

fn encode(frames: &[FrameRecord]) -> Vec<u8> {
    encode_version(frames, VERSION)
}

fn encode_version(frames: &[FrameRecord], version: u32) -> Vec<u8> {
    let mut w = TrajectoryWriter::with_version(Vec::new(), &header(), version).unwrap_or_else(|e| panic!("{e}"));
    frames.iter().for_each(|f| w.write_frame(f).unwrap_or_else(|e| panic!("{e}")));
    w.finish().unwrap_or_else(|e| panic!("{e}"))
}

/// Reads a whole stream (its size known when `sized`); the first error, if any.
fn read_all(bytes: &[u8], sized: bool) -> Result<(TrajectoryHeader, Vec<FrameRecord>), TrajectoryError> {
    let size = sized.then_some(bytes.len() as u64);
    let mut r = TrajectoryReader::with_source(bytes, Some(Path::new("run.wtraj")), size)?;
    let mut out = Vec::new();
    while let Some(f) = r.next_frame()? {
        out.push(f);
    }
    Ok((r.header().clone(), out))
}

fn read_err(bytes: &[u8], sized: bool) -> TrajectoryError {
    match read_all(bytes, sized) {
        Ok(_) => panic!("damaged file read without error"),
        Err(e) => e,
    }
}

/// Start offsets of the records after the preamble.
fn record_starts(bytes: &[u8]) -> Vec<usize> {
    let mut starts = Vec::new();
    let mut s = HEADER_AT;
    while s + 12 <= bytes.len() {
        let len = u64::from_le_bytes(bytes[s + 4..s + 12].try_into().unwrap_or([0; 8]));
        let Some(end) =
            usize::try_from(len).ok().and_then(|l| (s + 12).checked_add(l)).filter(|e| e + 8 <= bytes.len())
        else {
            break;
        };
        starts.push(s);
        s = end + 8;
    }
    starts
}

/// Recomputes every record's checksum, so damage reaches the payload parser.
fn fix_checksums(bytes: &mut [u8]) {
    for s in record_starts(bytes) {
        let len = u64::from_le_bytes(bytes[s + 4..s + 12].try_into().unwrap_or([0; 8])) as usize;
        let sum = fnv1a64(&bytes[s..s + 12 + len]);
        bytes[s + 12 + len..s + 20 + len].copy_from_slice(&sum.to_le_bytes());
    }
}

/// `got` is `want` within version 3's bound: positions within 2e-5 of the simulation box
/// (½ of the 2⁻¹⁵ quantum, plus f32 rounding), velocities within ½ of 2⁻¹² box units/s;
/// everything else exact.
fn assert_within_bound(got: &[FrameRecord], want: &[FrameRecord]) {
    let frame = header().frame;
    assert_eq!(got.len(), want.len());
    for (g, w) in got.iter().zip(want) {
        assert_eq!((g.frame, g.time, &g.ids, &g.rotations), (w.frame, w.time, &w.ids, &w.rotations));
        assert_eq!((&g.freezes, &g.wetness), (&w.freezes, &w.wetness));
        for (a, b) in g.positions.iter().zip(&w.positions) {
            let d = (frame.to_sim(*a) - frame.to_sim(*b)).abs().max_element();
            assert!(d <= 2e-5, "position {a} vs {b}: {d} box units");
        }
        for (a, b) in g.velocities.iter().zip(&w.velocities) {
            let d = (frame.vector_to_sim(*a) - frame.vector_to_sim(*b)).abs().max_element();
            assert!(d <= 1.3e-4, "velocity {a} vs {b}: {d} box units/s");
        }
    }
}

#[test]
fn write_read_round_trip_of_random_frames_is_within_the_bound_and_exact_in_version_2() {
    let fs = frames(1);
    for sized in [true, false] {
        let (h, back) = read_all(&encode(&fs), sized).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(h, header());
        assert_within_bound(&back, &fs);
        let (h, back) = read_all(&encode_version(&fs, 2), sized).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!((h, back), (header(), fs.clone()));
    }
}

#[test]
fn file_writer_round_trips_and_summarises() {
    let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
    let path = dir.path().join("run.wtraj");
    let fs = frames(2);
    let mut w = TrajectoryFileWriter::create(&path, &header()).unwrap_or_else(|e| panic!("{e}"));
    fs.iter().for_each(|f| w.write_frame(f).unwrap_or_else(|e| panic!("{e}")));
    assert!(!path.exists(), "nothing at the final path before finish");
    assert_eq!(w.finish().unwrap_or_else(|e| panic!("{e}")), 3);
    let mut r = TrajectoryReader::open(&path).unwrap_or_else(|e| panic!("{e}"));
    let back: Vec<FrameRecord> = fs.iter().filter_map(|_| r.next_frame().unwrap_or_else(|e| panic!("{e}"))).collect();
    assert_within_bound(&back, &fs);
    assert!(r.next_frame().unwrap_or_else(|e| panic!("{e}")).is_none());
    let (_, summary) = summarize_trajectory(&path).unwrap_or_else(|e| panic!("{e}"));
    let live: Vec<u64> = fs.iter().map(|f| f.ids.len() as u64).collect();
    assert_eq!(summary.frames.iter().map(|s| s.live).collect::<Vec<_>>(), live);
    assert_eq!(summary.total_collided, fs.iter().map(|f| f.freezes.len() as u64).sum::<u64>());
    let max = fs.iter().flat_map(|f| &f.velocities).map(|v| v.length()).fold(0.0, f32::max);
    // Velocities are quantised to 2⁻¹² box units/s (the box is 0.35 scene units).
    assert!((summary.max_speed - max).abs() <= 1e-3 * max, "{} vs {max}", summary.max_speed);
    println!("{summary}");
}

#[test]
fn file_writer_dropped_without_finish_leaves_nothing() {
    let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
    let path = dir.path().join("run.wtraj");
    let old = dir.path().join("old.wtraj");
    std::fs::write(&old, b"previous run").unwrap_or_else(|e| panic!("{e}"));
    for target in [&path, &old] {
        let mut w = TrajectoryFileWriter::create(target, &header()).unwrap_or_else(|e| panic!("{e}"));
        w.write_frame(&frames(3)[0]).unwrap_or_else(|e| panic!("{e}"));
        drop(w);
    }
    assert!(!path.exists());
    assert_eq!(std::fs::read(&old).unwrap_or_default(), b"previous run");
    let names: Vec<_> = std::fs::read_dir(dir.path()).into_iter().flatten().flatten().map(|e| e.file_name()).collect();
    assert_eq!(names, vec![std::ffi::OsString::from("old.wtraj")], "no temporary file left behind");
}

#[test]
fn wrong_magic_is_rejected() {
    let mut bytes = encode(&frames(4));
    bytes[..4].copy_from_slice(b"PLY\n");
    let err = read_err(&bytes, true);
    assert!(matches!(err.kind, Kind::BadMagic { .. }), "{err}");
    assert_eq!((err.location, err.field), (Location::Start, "magic"));
    assert!(err.to_string().starts_with("run.wtraj: file start: field `magic`: not a .wtraj file"), "{err}");
}

#[test]
fn unknown_version_names_both_versions() {
    let mut bytes = encode(&frames(5));
    bytes[8..12].copy_from_slice(&7u32.to_le_bytes());
    let err = read_err(&bytes, false);
    assert!(matches!(err.kind, Kind::UnsupportedVersion { found: 7 }), "{err}");
    assert!(err.to_string().contains(&format!("version 7, this build reads {VERSION}")), "{err}");
}

#[test]
fn header_volume_round_trips_with_its_footprint() {
    let h = header();
    let f = h.volume.footprint.as_ref().unwrap_or_else(|| panic!("footprint"));
    assert!(f.mask().iter().any(|&c| c) && !f.mask().iter().all(|&c| c), "a partial mask");
    let (back, _) = read_all(&encode(&[]), true).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(back.volume, h.volume);
    let mut none = header();
    none.volume.footprint = None;
    let mut w = TrajectoryWriter::new(Vec::new(), &none).unwrap_or_else(|e| panic!("{e}"));
    let bytes = {
        w.write_frame(&frames(9)[0]).unwrap_or_else(|e| panic!("{e}"));
        w.finish().unwrap_or_else(|e| panic!("{e}"))
    };
    let (back, _) = read_all(&bytes, true).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(back.volume, none.volume);
}

#[test]
fn header_volume_that_is_not_a_box_is_named() {
    let mut h = header();
    std::mem::swap(&mut h.volume.region.min.x, &mut h.volume.region.max.x);
    let w = TrajectoryWriter::new(Vec::new(), &h).unwrap_or_else(|e| panic!("{e}"));
    let err = read_err(&w.finish().unwrap_or_else(|e| panic!("{e}")), true);
    assert_eq!((err.location, err.field), (Location::Header, "volume.region"), "{err}");
    assert!(err.to_string().contains("not a finite box"), "{err}");
}

#[test]
fn truncation_at_every_cut_point_is_reported_as_truncated() {
    let bytes = encode(&frames(6));
    let starts = record_starts(&bytes);
    for cut in 0..bytes.len() {
        for sized in [true, false] {
            let err = read_err(&bytes[..cut], sized);
            assert!(matches!(err.kind, Kind::Truncated { .. }), "cut at {cut} (sized {sized}): {err}");
            let expected = match starts.iter().rposition(|&s| s <= cut) {
                None => Location::Start,
                Some(0) => Location::Header,
                Some(k) => Location::Frame(k as u64 - 1),
            };
            assert_eq!(err.location, expected, "cut at {cut}: {err}");
        }
    }
}

#[test]
fn a_flipped_byte_anywhere_is_detected() {
    let bytes = encode(&frames(7));
    let starts = record_starts(&bytes);
    for pos in 0..bytes.len() {
        let mut damaged = bytes.clone();
        damaged[pos] ^= 1 << (pos % 8);
        let err = read_err(&damaged, true);
        // Inside a payload, only the checksum can notice.
        let in_payload = starts.iter().any(|&s| {
            let len = u64::from_le_bytes(bytes[s + 4..s + 12].try_into().unwrap_or([0; 8])) as usize;
            (s + 12..s + 12 + len).contains(&pos)
        });
        if in_payload {
            assert!(matches!(err.kind, Kind::ChecksumMismatch { .. }), "flip at {pos}: {err}");
            assert_eq!(err.field, "checksum");
        }
    }
    let mut damaged = bytes.clone();
    damaged[starts[2] + 40] ^= 0x10; // inside frame 1's payload
    let err = read_err(&damaged, true);
    assert_eq!(err.location, Location::Frame(1));
    assert!(err.to_string().starts_with("run.wtraj: frame 1: field `checksum`: checksum mismatch"), "{err}");
}

#[test]
fn an_absurd_length_prefix_is_rejected_without_allocating() {
    let bytes = encode(&frames(8));
    let starts = record_starts(&bytes);
    for (at, location) in [(starts[0], Location::Header), (starts[2], Location::Frame(1))] {
        for length in [u64::MAX, MAX_RECORD_BYTES + 1] {
            let mut damaged = bytes.clone();
            damaged[at + 4..at + 12].copy_from_slice(&length.to_le_bytes());
            for sized in [true, false] {
                let err = read_err(&damaged, sized);
                assert!(matches!(err.kind, Kind::LengthTooLarge { limit: MAX_RECORD_BYTES, .. }), "{err}");
                assert_eq!((err.location, err.field), (location, "record length"));
            }
        }
        // Plausible for a stream but longer than this file: a truncation.
        let mut damaged = bytes.clone();
        damaged[at + 4..at + 12].copy_from_slice(&(MAX_RECORD_BYTES / 2).to_le_bytes());
        assert!(matches!(read_err(&damaged, true).kind, Kind::Truncated { .. }));
        assert!(matches!(read_err(&damaged, false).kind, Kind::Truncated { .. }));
    }
}

/// The error reading `bytes` with frame 0's particle count replaced by `count`.
fn read_with_count(bytes: &[u8], count: u32) -> TrajectoryError {
    let count_at = record_starts(bytes)[1] + 12 + 4 + 8; // frame 0: after frame_index and time
    let mut damaged = bytes.to_vec();
    damaged[count_at..count_at + 4].copy_from_slice(&count.to_le_bytes());
    fix_checksums(&mut damaged);
    read_err(&damaged, true)
}

#[test]
fn counts_inconsistent_with_the_record_length_are_rejected() {
    let fs = frames(9);
    let n = fs[0].ids.len() as u32;
    assert!(n > 0, "frame 0 of seed 9 has particles");
    // Version 3: an absurd count is refused before anything is decompressed; one off either
    // way does not match the compressed stream.
    let bytes = encode(&fs);
    let err = read_with_count(&bytes, u32::MAX);
    assert_eq!((err.location, err.field), (Location::Frame(0), "ids"), "{err}");
    assert!(err.to_string().contains("4294967295 particles in one frame, at most 16777216"), "{err}");
    for count in [n + 1, n - 1] {
        let err = read_with_count(&bytes, count);
        assert_eq!((err.location, err.field), (Location::Frame(0), "particles.zstd"), "{err}");
    }
    // Version 2: the count is checked against the record's length.
    let bytes = encode_version(&fs, 2);
    let with_count = |count: u32| read_with_count(&bytes, count);
    // More particles than the record can hold: caught at the count, before allocating.
    let err = with_count(u32::MAX);
    assert!(matches!(err.kind, Kind::CountMismatch { count: 0xFFFF_FFFF, .. }), "{err}");
    assert_eq!((err.location, err.field), (Location::Frame(0), "ids"));
    assert!(err.to_string().contains("but the record has"), "{err}");
    // Off by one either way: the fields after the particles no longer fit the record.
    for count in [n + 1, n - 1] {
        let err = with_count(count);
        assert_eq!(err.location, Location::Frame(0), "{err}");
        assert!(matches!(err.kind, Kind::CountMismatch { .. } | Kind::TrailingBytes { .. } | Kind::InvalidValue(_)));
    }
}

#[test]
fn bad_preset_text_is_rejected_with_its_reason() {
    let bytes = encode(&frames(10));
    let text_at = HEADER_PAYLOAD_AT + 4;
    let mut not_utf8 = bytes.clone();
    not_utf8[text_at + 3] = 0xFF;
    fix_checksums(&mut not_utf8);
    let err = read_err(&not_utf8, true);
    assert!(matches!(err.kind, Kind::InvalidUtf8(_)), "{err}");
    assert_eq!((err.location, err.field), (Location::Header, "preset"));
    let text = String::from_utf8_lossy(&bytes[text_at..]).into_owned();
    let at = text.find("poisson_ratio: 0.45").unwrap_or_else(|| panic!("preset text changed"));
    let mut invalid = bytes.clone();
    invalid[text_at + at..text_at + at + 19].copy_from_slice(b"poisson_ratio: 0.75");
    fix_checksums(&mut invalid);
    let err = read_err(&invalid, true);
    assert!(matches!(err.kind, Kind::InvalidPreset(_)), "{err}");
    assert!(err.to_string().contains("material.poisson_ratio"), "{err}");
}

#[test]
fn a_reader_stops_after_an_error_and_trailing_bytes_are_caught() {
    let bytes = encode(&frames(11));
    let starts = record_starts(&bytes);
    let mut damaged = bytes.clone();
    damaged[starts[1] + 20] ^= 1;
    let mut r = TrajectoryReader::new(damaged.as_slice()).unwrap_or_else(|e| panic!("{e}"));
    assert!(matches!(r.next_frame().map_err(|e| e.kind), Err(Kind::ChecksumMismatch { .. })));
    assert!(matches!(r.next_frame().map_err(|e| e.kind), Err(Kind::Stopped)));
    let mut longer = bytes.clone();
    longer.extend_from_slice(b"xyz");
    let err = read_err(&longer, true);
    assert!(matches!(err.kind, Kind::TrailingBytes { extra: 3 }), "{err}");
    assert_eq!(err.location, Location::Footer);
}

/// One random damage to a valid file.
#[derive(Debug, Clone)]
enum Mutation {
    Flip {
        at: usize,
        bit: u8,
    },
    Set {
        at: usize,
        value: u8,
    },
    Truncate {
        at: usize,
    },
    Insert {
        at: usize,
        value: u8,
    },
    /// A little-endian u32 or u64 at `at` (likely a count or a length) set to `value`.
    Number {
        at: usize,
        value: u64,
        wide: bool,
    },
}

fn apply(bytes: &mut Vec<u8>, m: &Mutation) {
    // A file truncated to nothing has no byte to flip or set; inserting still works.
    if bytes.is_empty() && !matches!(m, Mutation::Insert { .. }) {
        return;
    }
    let n = bytes.len().max(1);
    match *m {
        Mutation::Flip { at, bit } => bytes[at % n] ^= 1 << (bit % 8),
        Mutation::Set { at, value } => bytes[at % n] = value,
        Mutation::Truncate { at } => bytes.truncate(at % n),
        Mutation::Insert { at, value } => bytes.insert(at % n, value),
        Mutation::Number { at, value, wide } => {
            let raw = value.to_le_bytes();
            let width = if wide { 8 } else { 4 };
            let at = (at % n).min(bytes.len().saturating_sub(width));
            let end = (at + width).min(bytes.len());
            bytes[at..end].copy_from_slice(&raw[..end - at]);
        }
    }
}

fn mutation() -> impl Strategy<Value = Mutation> {
    prop_oneof![
        (any::<usize>(), any::<u8>()).prop_map(|(at, bit)| Mutation::Flip { at, bit }),
        (any::<usize>(), any::<u8>()).prop_map(|(at, value)| Mutation::Set { at, value }),
        any::<usize>().prop_map(|at| Mutation::Truncate { at }),
        (any::<usize>(), any::<u8>()).prop_map(|(at, value)| Mutation::Insert { at, value }),
        (any::<usize>(), prop_oneof![0u64..64, any::<u64>()], any::<bool>())
            .prop_map(|(at, value, wide)| Mutation::Number { at, value, wide }),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 200, ..ProptestConfig::default() })]

    /// Random damage, with and without repaired checksums (so it reaches the payload
    /// parsers), never panics: every file reads fully or stops with an error.
    #[test]
    fn random_mutations_never_panic(
        mutations in prop::collection::vec(mutation(), 1..5),
        repair in any::<bool>(),
        sized in any::<bool>(),
    ) {
        let mut bytes = encode(&frames(12));
        for m in &mutations {
            apply(&mut bytes, m);
        }
        if repair {
            fix_checksums(&mut bytes);
        }
        if let Err(e) = read_all(&bytes, sized) {
            prop_assert!(!e.to_string().is_empty());
        }
    }
}
