//! Unit tests of the `.wtraj` codec: checksum vectors, flags, framing, the checked cursor,
//! and version 3's compact particles against their error bound.

use glam::{Quat, Vec3};

use super::codec::{Decoder, PARTICLE_BYTES, decode_frame, encode_frame, encode_header, record_checksum};
use super::compact::{CompactState, POSITION_STEP, VELOCITY_STEP};
use super::*;
use crate::effects::builtin_preset;

fn header(has_wetness: bool) -> TrajectoryHeader {
    let preset = builtin_preset("snowfall").unwrap();
    let frame =
        SimFrame::from_parts(Quat::from_rotation_z(0.1), Vec3::new(1.0, -2.0, 0.5), 0.4, Vec3::splat(0.5)).unwrap();
    let mut h = TrajectoryHeader::new(preset, frame);
    h.flags.has_wetness = has_wetness;
    h.seed = 42;
    h
}

fn frame(i: u32) -> FrameRecord {
    let ids = vec![i, i + 1];
    FrameRecord {
        frame: i,
        time: f64::from(i + 1) * 4e-3,
        positions: vec![Vec3::new(0.1, 0.2, 0.3), Vec3::new(-1.0, 2.0, 3.5)],
        velocities: vec![Vec3::new(3.0, 4.0, 0.0), Vec3::ZERO],
        rotations: vec![Quat::IDENTITY, Quat::from_rotation_y(1.0)],
        ids,
        freezes: vec![FreezeEvent { id: 7, position: Vec3::ONE, normal: Vec3::Y, frame: i }],
        wetness: Some(WetnessState { resolution: 4, cells: vec![(3, 0.5), (60, 0.25)] }),
    }
}

#[test]
fn flags_round_trip_and_reject_unknown_bits() {
    for (w, m) in [(false, false), (true, false), (false, true), (true, true)] {
        let f = TrajectoryFlags { has_wetness: w, collision_mesh: m };
        assert_eq!(TrajectoryFlags::from_bits(f.to_bits()), Some(f));
    }
    assert_eq!(TrajectoryFlags::from_bits(1 << 7), None);
}

#[test]
fn frame_payload_round_trips_and_is_consumed_exactly() {
    let f = frame(3);
    let flags = TrajectoryFlags { has_wetness: true, collision_mesh: false };
    let bytes = encode_frame(&f, None);
    assert_eq!(decode_frame(&bytes, Location::Frame(0), flags, None).unwrap(), f);
    let mut longer = bytes.clone();
    longer.push(0);
    let err = decode_frame(&longer, Location::Frame(0), flags, None).unwrap_err();
    assert!(matches!(err.kind, TrajectoryErrorKind::TrailingBytes { extra: 1 }), "{err}");
}

#[test]
fn a_count_larger_than_the_record_is_rejected_before_allocating() {
    let mut bytes = encode_frame(&frame(0), None);
    bytes[12..16].copy_from_slice(&u32::MAX.to_le_bytes()); // the active-particle count
    let flags = TrajectoryFlags { has_wetness: true, collision_mesh: false };
    let err = decode_frame(&bytes, Location::Frame(5), flags, None).unwrap_err();
    match err.kind {
        TrajectoryErrorKind::CountMismatch { count, needed, .. } => {
            assert_eq!(count, u64::from(u32::MAX));
            assert_eq!(needed, u64::from(u32::MAX) * PARTICLE_BYTES);
        }
        other => panic!("unexpected {other}"),
    }
    assert_eq!((err.location, err.field), (Location::Frame(5), "ids"));
}

#[test]
fn wetness_needs_the_flag_and_increasing_cells() {
    let no_flag = TrajectoryFlags::default();
    let bytes = encode_frame(&frame(0), None);
    let err = decode_frame(&bytes, Location::Frame(0), no_flag, None).unwrap_err();
    assert_eq!(err.field, "wetness");
    let mut f = frame(0);
    f.wetness = Some(WetnessState { resolution: 4, cells: vec![(5, 1.0), (5, 1.0)] });
    let flags = TrajectoryFlags { has_wetness: true, collision_mesh: false };
    let err = decode_frame(&encode_frame(&f, None), Location::Frame(0), flags, None).unwrap_err();
    assert!(err.to_string().contains("cells must increase"), "{err}");
    f.wetness = Some(WetnessState { resolution: 4, cells: vec![(64, 1.0)] });
    assert!(decode_frame(&encode_frame(&f, None), Location::Frame(0), flags, None).is_err());
}

#[test]
fn dense_wetness_round_trips_through_the_sparse_form() {
    let mut dense = vec![0.0f32; 27];
    dense[4] = 0.5;
    dense[26] = 1.0;
    let sparse = WetnessState::from_dense(3, &dense);
    assert_eq!(sparse.cells, vec![(4, 0.5), (26, 1.0)]);
    assert_eq!(sparse.to_dense(), dense);
}

#[test]
fn stream_round_trip_with_summary() {
    let h = header(true);
    let mut w = TrajectoryWriter::new(Vec::new(), &h).unwrap();
    for i in 0..3 {
        w.write_frame(&frame(i)).unwrap();
    }
    let bytes = w.finish().unwrap();
    let mut r = TrajectoryReader::new(bytes.as_slice()).unwrap();
    assert_eq!(r.header(), &h);
    for i in 0..3 {
        assert_close(&h.frame, &r.next_frame().unwrap().unwrap(), &frame(i));
    }
    assert_eq!(r.next_frame().unwrap(), None);
    assert_eq!(r.next_frame().unwrap(), None);
    let s = r.summary();
    assert_eq!((s.frames.len(), s.total_collided, s.peak_live), (3, 3, 2));
    // Velocities are quantised to 2⁻¹² box units/s (the header's box is 0.4 scene units).
    assert!((s.max_speed - 5.0).abs() < 1e-3, "{}", s.max_speed);
    assert!((s.frames[0].mean_speed - 2.5).abs() < 1e-3, "{}", s.frames[0].mean_speed);
    assert!(s.to_string().contains("3 frames"));
}

#[test]
fn writer_rejects_mismatched_lengths_and_then_stops_nothing() {
    let mut w = TrajectoryWriter::new(Vec::new(), &header(false)).unwrap();
    let mut f = frame(0);
    f.wetness = None;
    f.velocities.pop();
    let err = w.write_frame(&f).unwrap_err();
    assert_eq!((err.location, err.field), (Location::Frame(0), "velocities"));
    // A rejected frame writes nothing, so the stream stays valid.
    f.velocities.push(Vec3::ZERO);
    w.write_frame(&f).unwrap();
    let bytes = w.finish().unwrap();
    let mut r = TrajectoryReader::new(bytes.as_slice()).unwrap();
    assert_close(&header(false).frame, &r.next_frame().unwrap().unwrap(), &f);
}

#[test]
fn decoder_reports_short_payloads_as_count_mismatch() {
    let mut d = Decoder::new(&[1, 2], Location::Header);
    let err = d.footer_count().unwrap_err();
    assert!(matches!(err.kind, TrajectoryErrorKind::CountMismatch { remaining: 2, .. }), "{err}");
}

/// `got` equals `want` but for the compact format's quantisation: positions within ½ step
/// (+ f32 rounding) of the box, velocities within ½ step in box units per second.
fn assert_close(frame: &SimFrame, got: &FrameRecord, want: &FrameRecord) {
    assert_eq!((got.frame, got.time, &got.ids), (want.frame, want.time, &want.ids));
    assert_eq!((&got.rotations, &got.freezes, &got.wetness), (&want.rotations, &want.freezes, &want.wetness));
    for (g, w) in got.positions.iter().zip(&want.positions) {
        let d = (frame.to_sim(*g) - frame.to_sim(*w)).abs().max_element();
        assert!(f64::from(d) <= POSITION_STEP / 2.0 + 1e-6 && d <= 2e-5, "position {g} vs {w}: {d} box units");
    }
    for (g, w) in got.velocities.iter().zip(&want.velocities) {
        let d = (frame.vector_to_sim(*g) - frame.vector_to_sim(*w)).abs().max_element();
        assert!(f64::from(d) <= VELOCITY_STEP / 2.0 + 1e-5, "velocity {g} vs {w}: {d} box units/s");
    }
}

/// Snow falling through a frame: `n` particles (ids with gaps), steady fall, a little drift.
fn falling(frame_index: u32, n: u32) -> FrameRecord {
    let t = f64::from(frame_index + 1) * 4e-3;
    let ids: Vec<u32> = (0..n).map(|i| 3 * i + frame_index / 50).collect();
    let positions = ids
        .iter()
        .map(|&id| {
            let k = id as f32;
            let y = 1.0 - 0.5 * t as f32 - 0.0001 * (k % 17.0);
            Vec3::new((k * 0.618).fract() * 2.0 - 1.0, y, (k * 0.414).fract() * 2.0 - 1.0)
        })
        .collect();
    let velocities = ids.iter().map(|&id| Vec3::new(0.01 * ((id % 5) as f32 - 2.0), -0.5, 0.0)).collect();
    FrameRecord {
        frame: frame_index,
        time: t,
        rotations: vec![Quat::IDENTITY; ids.len()],
        ids,
        positions,
        velocities,
        freezes: Vec::new(),
        wetness: None,
    }
}

#[test]
fn compact_frames_round_trip_within_the_bound_and_shrink_a_steady_fall() {
    let h = header(false);
    let mut w = TrajectoryWriter::new(Vec::new(), &h).unwrap();
    let frames: Vec<FrameRecord> = (0..20).map(|i| falling(i, 2000)).collect();
    let mut raw = 0;
    for f in &frames {
        raw += encode_frame(f, None).len();
        w.write_frame(f).unwrap();
    }
    let bytes = w.finish().unwrap();
    let mut r = TrajectoryReader::new(bytes.as_slice()).unwrap();
    for f in &frames {
        assert_close(&h.frame, &r.next_frame().unwrap().unwrap(), f);
    }
    let per_particle = bytes.len() as f64 / (20.0 * 2000.0);
    eprintln!("v3: {} bytes ({per_particle:.2} B per particle-frame), v2: {raw} bytes", bytes.len());
    // 44 bytes per particle raw; quantised, predicted and compressed a steady fall is a few.
    assert!(per_particle < 6.0, "{per_particle} bytes per particle-frame");
}

#[test]
fn frames_the_compact_codec_cannot_hold_are_stored_raw_and_exactly() {
    let h = header(false);
    let mut frames: Vec<FrameRecord> = (0..3).map(|i| falling(i, 50)).collect();
    frames[1].positions[7] = Vec3::new(1e9, 0.0, 0.0); // beyond the integer range
    frames[2].rotations[3] = Quat::from_rotation_x(0.3); // a rotation that is not the identity
    let mut w = TrajectoryWriter::new(Vec::new(), &h).unwrap();
    frames.iter().for_each(|f| w.write_frame(f).unwrap());
    let bytes = w.finish().unwrap();
    let mut r = TrajectoryReader::new(bytes.as_slice()).unwrap();
    assert_close(&h.frame, &r.next_frame().unwrap().unwrap(), &frames[0]);
    assert_eq!(r.next_frame().unwrap().unwrap(), frames[1], "the raw frame is exact");
    assert_close(&h.frame, &r.next_frame().unwrap().unwrap(), &frames[2]);
}

/// A version-2 file of `frames`, framed by hand (the writer writes version 3).
fn version_2_file(h: &TrajectoryHeader, frames: &[FrameRecord]) -> Vec<u8> {
    let mut out = MAGIC.to_vec();
    out.extend(2u32.to_le_bytes());
    let mut record = |tag: [u8; 4], payload: Vec<u8>| {
        out.extend(tag);
        out.extend((payload.len() as u64).to_le_bytes());
        out.extend(&payload);
        out.extend(record_checksum(tag, &payload).to_le_bytes());
    };
    record(TAG_HEADER, encode_header(h).unwrap());
    for f in frames {
        record(TAG_FRAME, encode_frame(f, None));
    }
    record(TAG_FOOTER, (frames.len() as u64).to_le_bytes().to_vec());
    out
}

#[test]
fn the_writer_writes_version_2_on_request_byte_for_byte_as_framed_by_hand() {
    let h = header(true);
    let frames: Vec<FrameRecord> = (0..3).map(frame).collect();
    let mut w = TrajectoryWriter::with_version(Vec::new(), &h, 2).unwrap();
    frames.iter().for_each(|f| w.write_frame(f).unwrap());
    assert_eq!(w.finish().unwrap(), version_2_file(&h, &frames));
    assert!(TrajectoryWriter::with_version(Vec::new(), &h, 4).is_err());
}

#[test]
fn version_2_files_still_read_exactly() {
    let h = header(true);
    let frames: Vec<FrameRecord> = (0..3).map(frame).collect();
    let bytes = version_2_file(&h, &frames);
    let mut r = TrajectoryReader::new(bytes.as_slice()).unwrap();
    for f in &frames {
        assert_eq!(&r.next_frame().unwrap().unwrap(), f);
    }
    assert!(r.next_frame().unwrap().is_none());
    let mut v1 = bytes.clone();
    v1[8..12].copy_from_slice(&1u32.to_le_bytes());
    let Err(err) = TrajectoryReader::new(v1.as_slice()) else { panic!("version 1 read") };
    assert!(matches!(err.kind, TrajectoryErrorKind::UnsupportedVersion { found: 1 }), "{err}");
}

#[test]
fn corrupt_compact_particles_get_named_errors() {
    let sim = header(false).frame;
    let f = falling(0, 100);
    let bytes = encode_frame(&f, Some((&sim, &mut CompactState::default())));
    let decode = |b: &[u8]| {
        decode_frame(b, Location::Frame(2), TrajectoryFlags::default(), Some((&sim, &mut CompactState::default())))
    };
    assert_close(&sim, &decode(&bytes).unwrap(), &f);
    // Header offsets: frame u32, time f64, n u32, codec u8, zstd length u32, then zstd.
    let (codec, zstd_at) = (16, 21);
    let mut bad_codec = bytes.clone();
    bad_codec[codec] = 9;
    assert!(decode(&bad_codec).unwrap_err().to_string().contains("codec 9"));
    let mut garbage = bytes.clone();
    garbage[zstd_at..zstd_at + 4].copy_from_slice(b"junk");
    let err = decode(&garbage).unwrap_err();
    assert_eq!(err.field, "particles.zstd", "{err}");
    // More particles declared than the stream holds.
    let mut more = bytes.clone();
    more[12..16].copy_from_slice(&101u32.to_le_bytes());
    let err = decode(&more).unwrap_err();
    assert_eq!(err.field, "particles.zstd", "{err}");
    // A stream that ends after the first particle's id.
    let ends = zstd::bulk::compress(&[0x02], 3).unwrap();
    let mut cut = bytes[..12].to_vec();
    cut.extend(1u32.to_le_bytes());
    cut.push(1);
    cut.extend((ends.len() as u32).to_le_bytes());
    cut.extend(&ends);
    cut.extend(&bytes[bytes.len() - 5..]);
    let err = decode(&cut).unwrap_err().to_string();
    assert!(err.contains("ends before its 1 particles"), "{err}");
    // Fewer: the stream has bytes left over, or past the bound for 10 particles.
    let mut fewer = bytes.clone();
    fewer[12..16].copy_from_slice(&10u32.to_le_bytes());
    assert_eq!(decode(&fewer).unwrap_err().field, "particles.zstd");
    // An absurd count is refused before anything is decompressed.
    let mut absurd = bytes.clone();
    absurd[12..16].copy_from_slice(&u32::MAX.to_le_bytes());
    assert!(decode(&absurd).unwrap_err().to_string().contains("at most"));
    // A bomb: a tiny zstd frame of 10 MB of zeros declared for 100 particles.
    let bomb = zstd::bulk::compress(&vec![0u8; 10 << 20], 3).unwrap();
    let mut bombed = bytes[..zstd_at - 4].to_vec();
    bombed.extend((bomb.len() as u32).to_le_bytes());
    bombed.extend(&bomb);
    bombed.extend(&bytes[bytes.len() - 5..]); // freeze count and wetness tag
    let err = decode(&bombed).unwrap_err();
    assert!(err.to_string().contains("decompresses past"), "{err}");
}
