//! Unit tests of the `.wtraj` codec: checksum vectors, flags, framing and the checked cursor.

use glam::{Quat, Vec3};

use super::codec::{Decoder, PARTICLE_BYTES, decode_frame, encode_frame};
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
    let bytes = encode_frame(&f);
    assert_eq!(decode_frame(&bytes, Location::Frame(0), flags).unwrap(), f);
    let mut longer = bytes.clone();
    longer.push(0);
    let err = decode_frame(&longer, Location::Frame(0), flags).unwrap_err();
    assert!(matches!(err.kind, TrajectoryErrorKind::TrailingBytes { extra: 1 }), "{err}");
}

#[test]
fn a_count_larger_than_the_record_is_rejected_before_allocating() {
    let mut bytes = encode_frame(&frame(0));
    bytes[12..16].copy_from_slice(&u32::MAX.to_le_bytes()); // the active-particle count
    let flags = TrajectoryFlags { has_wetness: true, collision_mesh: false };
    let err = decode_frame(&bytes, Location::Frame(5), flags).unwrap_err();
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
    let bytes = encode_frame(&frame(0));
    let err = decode_frame(&bytes, Location::Frame(0), no_flag).unwrap_err();
    assert_eq!(err.field, "wetness");
    let mut f = frame(0);
    f.wetness = Some(WetnessState { resolution: 4, cells: vec![(5, 1.0), (5, 1.0)] });
    let flags = TrajectoryFlags { has_wetness: true, collision_mesh: false };
    let err = decode_frame(&encode_frame(&f), Location::Frame(0), flags).unwrap_err();
    assert!(err.to_string().contains("cells must increase"), "{err}");
    f.wetness = Some(WetnessState { resolution: 4, cells: vec![(64, 1.0)] });
    assert!(decode_frame(&encode_frame(&f), Location::Frame(0), flags).is_err());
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
        assert_eq!(r.next_frame().unwrap(), Some(frame(i)));
    }
    assert_eq!(r.next_frame().unwrap(), None);
    assert_eq!(r.next_frame().unwrap(), None);
    let s = r.summary();
    assert_eq!((s.frames.len(), s.total_frozen, s.peak_live), (3, 3, 2));
    assert_eq!(s.max_speed, 5.0);
    assert_eq!(s.frames[0].mean_speed, 2.5);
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
    assert_eq!(r.next_frame().unwrap(), Some(f));
}

#[test]
fn decoder_reports_short_payloads_as_count_mismatch() {
    let mut d = Decoder::new(&[1, 2], Location::Header);
    let err = d.footer_count().unwrap_err();
    assert!(matches!(err.kind, TrajectoryErrorKind::CountMismatch { remaining: 2, .. }), "{err}");
}
