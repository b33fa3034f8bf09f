//! The compact particle block of a version-3 frame: quantised, predicted from the previous
//! frame, and compressed with zstd.
//!
//! **Quantisation.** Positions are stored in the simulation box (the header's [`SimFrame`]) as
//! integers q = round(p / [`POSITION_STEP`]), velocities as round(v / [`VELOCITY_STEP`]) in box
//! units per second. A position read back is within ½ step = 1.53e-5 box units of the one
//! written (plus the f32 rounding of the scene ↔ box transform, ~1e-7 of the scene's extent);
//! a velocity within 1.22e-4 box units/s (on a 7.5 m box, 0.9 mm/s).
//!
//! **Prediction.** A particle that was in the previous frame is predicted to have kept its
//! velocity: q̂_x = q_x′ + round(q_v′ · VELOCITY_STEP · Δt / POSITION_STEP), q̂_v = q_v′; a new
//! particle is predicted at 0. Only the residuals q − q̂ are stored, so a flake falling
//! steadily costs a byte or two per axis. The prediction reads the *quantised* previous
//! frame, which the reader reconstructs exactly, so nothing drifts. Frames are therefore read
//! in order from the first (the readers stream anyway).
//!
//! **Layout** (after the frame's `u32 n`):
//! ```text
//! u8 codec                 0: the particles as version 2 stores them (raw f32; used when a
//!                          position or velocity is out of the integer range or not finite)
//!                          1: compact, as follows
//! u32 c, c bytes           zstd frame of the stream below
//! stream := n × varint id gap      id_0 + 1, then id_i − id_{i−1} (zigzag)
//!           n × 3 × varint         position residuals (zigzag), x y z per particle
//!           n × 3 × varint         velocity residuals (zigzag)
//!           u8 rotations           0: all identity; 1: n × f32×4 follow (x, y, z, w)
//! ```
//! The stream is decompressed incrementally and never beyond [`MAX_STREAM_BYTES_PER_PARTICLE`]
//! × n + 1 bytes (n itself at most [`MAX_FRAME_PARTICLES`]), and it must be consumed exactly.

use std::io::Read;

use glam::{Quat, Vec3};

use super::FrameRecord;
use super::codec::{Decoder, Encoder, PARTICLE_BYTES};
use super::error::{TrajectoryError, TrajectoryErrorKind as Kind};
use crate::scene::frame::SimFrame;

/// Position quantum, box units: 2⁻¹⁵ (½ step = 1.53e-5, under the 2e-5 the format promises).
pub const POSITION_STEP: f64 = 1.0 / 32768.0;
/// Velocity quantum, box units per second: 2⁻¹².
pub const VELOCITY_STEP: f64 = 1.0 / 4096.0;
/// Most particles one frame may declare (8× the reference solver's capacity of 2²¹).
pub const MAX_FRAME_PARTICLES: u32 = 1 << 24;
/// Smallest stream one particle can take: a 1-byte id gap and six 1-byte residuals.
const MIN_STREAM_BYTES_PER_PARTICLE: u64 = 7;
/// Largest stream one particle can need: a 5-byte id gap, six 5-byte residuals, 16 bytes of
/// rotation.
pub const MAX_STREAM_BYTES_PER_PARTICLE: u64 = 5 + 6 * 5 + 16;
/// zstd level of the particle streams: zstd's default (the fox.ply run compresses to 4.5 bytes
/// per particle-frame at it, BENCHMARKS.md).
const ZSTD_LEVEL: i32 = 3;

const CODEC_RAW: u8 = 0;
const CODEC_COMPACT: u8 = 1;

/// One particle's quantised state.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Quantised {
    x: [i32; 3],
    v: [i32; 3],
}

/// What the encoder and the decoder carry from frame to frame: the previous frame's quantised
/// particles sorted by id, and its time.
#[derive(Debug, Clone, Default)]
pub(crate) struct CompactState {
    previous: Vec<(u32, Quantised)>,
    time: f64,
}

fn quantise(value: f32, step: f64) -> Option<i32> {
    let q = (f64::from(value) / step).round();
    (q.is_finite() && q.abs() < f64::from(i32::MAX)).then_some(q as i32)
}

fn quantised(frame: &SimFrame, position: Vec3, velocity: Vec3) -> Option<Quantised> {
    let (p, v) = (frame.to_sim(position), frame.vector_to_sim(velocity));
    let axis = |a: Vec3, step: f64| -> Option<[i32; 3]> {
        Some([quantise(a.x, step)?, quantise(a.y, step)?, quantise(a.z, step)?])
    };
    Some(Quantised { x: axis(p, POSITION_STEP)?, v: axis(v, VELOCITY_STEP)? })
}

fn restored(frame: &SimFrame, q: Quantised) -> (Vec3, Vec3) {
    let axis = |a: [i32; 3], step: f64| Vec3::from_array(a.map(|c| (f64::from(c) * step) as f32));
    (frame.to_scene(axis(q.x, POSITION_STEP)), frame.vector_to_scene(axis(q.v, VELOCITY_STEP)))
}

impl CompactState {
    /// Writes the state into a checkpoint ([`super::checkpoint`]).
    pub(crate) fn encode(&self, e: &mut Encoder) {
        e.f64(self.time);
        e.u32(self.previous.len() as u32);
        for (id, q) in &self.previous {
            e.u32(*id);
            q.x.iter().chain(&q.v).for_each(|&c| e.u32(c as u32));
        }
    }

    /// Reads a state written by [`encode`](Self::encode); ids must be sorted.
    pub(crate) fn decode(d: &mut Decoder<'_>) -> Result<Self, TrajectoryError> {
        let time = d.f64("coder time")?;
        let n = d.count("coder particles", 4 + 6 * 4, 0)?;
        let mut previous = Vec::with_capacity(n);
        for _ in 0..n {
            let id = d.u32("coder id")?;
            let mut c = [0i32; 6];
            for v in &mut c {
                *v = d.u32("coder value")? as i32;
            }
            if previous.last().is_some_and(|&(last, _)| last > id) {
                return Err(d.error("coder id", Kind::InvalidValue(format!("id {id} after a larger one: not sorted"))));
            }
            previous.push((id, Quantised { x: [c[0], c[1], c[2]], v: [c[3], c[4], c[5]] }));
        }
        Ok(Self { previous, time })
    }

    /// The predictions for particles `ids` at `time`: each previous particle moved on at its
    /// velocity, a new one at 0. Ids in increasing order (the simulation's) are matched in
    /// one merge pass; others by binary search.
    fn predict(&self, ids: &[u32], time: f64) -> Vec<Quantised> {
        let ratio = VELOCITY_STEP * (time - self.time) / POSITION_STEP;
        let moved = |p: &Quantised| {
            let axis = |a: usize| {
                let shift = (f64::from(p.v[a]) * ratio).round().clamp(-1e9, 1e9) as i64;
                (i64::from(p.x[a]) + shift).clamp(i64::from(i32::MIN), i64::from(i32::MAX)) as i32
            };
            Quantised { x: [axis(0), axis(1), axis(2)], v: p.v }
        };
        let mut cursor = 0usize;
        let mut last: Option<u32> = None;
        ids.iter()
            .map(|&id| {
                if last.is_some_and(|l| id < l) {
                    cursor = self.previous.partition_point(|&(p, _)| p < id);
                }
                last = Some(id);
                while cursor < self.previous.len() && self.previous[cursor].0 < id {
                    cursor += 1;
                }
                match self.previous.get(cursor) {
                    Some((p, q)) if *p == id => moved(q),
                    _ => Quantised { x: [0; 3], v: [0; 3] },
                }
            })
            .collect()
    }

    fn advance(&mut self, time: f64, particles: impl Iterator<Item = (u32, Quantised)>) {
        self.previous.clear();
        self.previous.extend(particles);
        if !self.previous.is_sorted_by_key(|&(id, _)| id) {
            self.previous.sort_by_key(|&(id, _)| id);
        }
        self.time = time;
    }
}

fn zigzag(v: i64) -> u64 {
    ((v << 1) ^ (v >> 63)) as u64
}

fn unzigzag(u: u64) -> i64 {
    ((u >> 1) as i64) ^ -((u & 1) as i64)
}

fn varint(out: &mut Vec<u8>, mut u: u64) {
    while u >= 0x80 {
        out.push((u as u8) | 0x80);
        u >>= 7;
    }
    out.push(u as u8);
}

/// The particles of a frame as version 2 stores them (codec 0); the reader quantises what it
/// reads the same way for the next frame's prediction.
fn encode_raw(e: &mut Encoder, frame: &SimFrame, state: &mut CompactState, f: &FrameRecord) {
    e.u8(CODEC_RAW);
    f.ids.iter().for_each(|&id| e.u32(id));
    f.positions.iter().for_each(|&p| e.vec3(p));
    f.velocities.iter().for_each(|&v| e.vec3(v));
    f.rotations.iter().for_each(|&q| e.quat(q));
    state.advance(f.time, raw_next(frame, &f.ids, &f.positions, &f.velocities));
}

/// The quantised particles of a raw frame (those in range) for the next prediction.
fn raw_next<'a>(
    frame: &'a SimFrame,
    ids: &'a [u32],
    positions: &'a [Vec3],
    velocities: &'a [Vec3],
) -> impl Iterator<Item = (u32, Quantised)> + 'a {
    ids.iter()
        .zip(positions.iter().zip(velocities))
        .filter_map(|(&id, (&p, &v))| quantised(frame, p, v).map(|q| (id, q)))
}

/// Writes the particles of frame `f` (codec byte onward) and advances `state`.
pub(crate) fn encode_particles(e: &mut Encoder, frame: &SimFrame, state: &mut CompactState, f: &FrameRecord) {
    let (ids, time, rotations) = (&f.ids, f.time, &f.rotations);
    let quantised: Option<Vec<Quantised>> =
        f.positions.iter().zip(&f.velocities).map(|(&p, &v)| quantised(frame, p, v)).collect();
    let Some(quantised) = quantised else {
        return encode_raw(e, frame, state, f);
    };
    let mut stream = Vec::with_capacity(ids.len() * 10);
    let mut last = -1i64;
    for &id in ids {
        varint(&mut stream, zigzag(i64::from(id) - last));
        last = i64::from(id);
    }
    let predictions = state.predict(ids, time);
    for (q, p) in quantised.iter().zip(&predictions) {
        (0..3).for_each(|a| varint(&mut stream, zigzag(i64::from(q.x[a]) - i64::from(p.x[a]))));
    }
    for (q, p) in quantised.iter().zip(&predictions) {
        (0..3).for_each(|a| varint(&mut stream, zigzag(i64::from(q.v[a]) - i64::from(p.v[a]))));
    }
    if rotations.iter().all(|&r| r == Quat::IDENTITY) {
        stream.push(0);
    } else {
        stream.push(1);
        rotations.iter().for_each(|r| r.to_array().iter().for_each(|c| stream.extend_from_slice(&c.to_le_bytes())));
    }
    // zstd fails only when it cannot allocate; the frame is then stored raw.
    let Ok(packed) = zstd::bulk::compress(&stream, ZSTD_LEVEL) else {
        return encode_raw(e, frame, state, f);
    };
    e.u8(CODEC_COMPACT);
    e.u32(packed.len() as u32);
    e.0.extend_from_slice(&packed);
    state.advance(time, ids.iter().copied().zip(quantised));
}

/// A bounds-checked reader over the decompressed stream.
struct Stream<'a> {
    bytes: &'a [u8],
    pos: usize,
}

impl Stream<'_> {
    fn varint(&mut self) -> Option<u64> {
        let mut u = 0u64;
        for shift in (0..64).step_by(7) {
            let b = *self.bytes.get(self.pos)?;
            self.pos += 1;
            u |= u64::from(b & 0x7f) << shift;
            if b & 0x80 == 0 {
                return Some(u);
            }
        }
        None
    }

    fn signed(&mut self) -> Option<i64> {
        self.varint().map(unzigzag)
    }

    fn f32(&mut self) -> Option<f32> {
        let b = self.bytes.get(self.pos..self.pos + 4)?;
        self.pos += 4;
        Some(f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }
}

/// The particles of a frame: ids, positions, velocities, rotations.
pub(crate) type Particles = (Vec<u32>, Vec<Vec3>, Vec<Vec3>, Vec<Quat>);

/// Reads the particles of a version-3 frame (codec byte onward) and advances `state`.
pub(crate) fn decode_particles(
    d: &mut Decoder<'_>,
    n: u32,
    frame: &SimFrame,
    state: &mut CompactState,
    time: f64,
) -> Result<Particles, TrajectoryError> {
    if n > MAX_FRAME_PARTICLES {
        let problem = format!("{n} particles in one frame, at most {MAX_FRAME_PARTICLES}");
        return Err(d.error("ids", Kind::InvalidValue(problem)));
    }
    let n = n as usize;
    match d.u8("particles.codec")? {
        CODEC_RAW => {
            // After the particles: freeze count (4) and wetness tag (1).
            d.check_room(n as u64, PARTICLE_BYTES, 5, "ids")?;
            let ids = (0..n).map(|_| d.u32("ids")).collect::<Result<Vec<_>, _>>()?;
            let positions = (0..n).map(|_| d.vec3("positions")).collect::<Result<Vec<_>, _>>()?;
            let velocities = (0..n).map(|_| d.vec3("velocities")).collect::<Result<Vec<_>, _>>()?;
            let rotations = (0..n).map(|_| d.quat("rotations")).collect::<Result<Vec<_>, _>>()?;
            state.advance(time, raw_next(frame, &ids, &positions, &velocities));
            Ok((ids, positions, velocities, rotations))
        }
        CODEC_COMPACT => {
            let c = d.count("particles.zstd", 1, 5)?;
            let packed = d.take(c, "particles.zstd")?;
            let limit = n as u64 * MAX_STREAM_BYTES_PER_PARTICLE + 1;
            let bad = |problem: String| d.error("particles.zstd", Kind::InvalidValue(problem));
            let mut stream = Vec::new();
            zstd::stream::read::Decoder::new(packed)
                .and_then(|z| z.take(limit + 1).read_to_end(&mut stream))
                .map_err(|e| bad(format!("not a zstd stream: {e}")))?;
            if stream.len() as u64 > limit {
                return Err(bad(format!("decompresses past the {limit} bytes {n} particles can need")));
            }
            let short = || bad(format!("the stream ends before its {n} particles"));
            // Every particle takes at least MIN_STREAM_BYTES_PER_PARTICLE bytes of the stream, so
            // nothing below is sized by the count before the stream has shown it can hold it.
            if (n as u64).saturating_mul(MIN_STREAM_BYTES_PER_PARTICLE) + 1 > stream.len() as u64 {
                return Err(short());
            }
            let mut s = Stream { bytes: &stream, pos: 0 };
            let mut ids = Vec::with_capacity(n);
            let mut last = -1i64;
            for _ in 0..n {
                let id = last + s.signed().ok_or_else(short)?;
                let id = u32::try_from(id).map_err(|_| bad(format!("particle id {id} out of range")))?;
                ids.push(id);
                last = i64::from(id);
            }
            let mut quantised = state.predict(&ids, time);
            for field in 0..2 {
                for q in &mut quantised {
                    let axes = if field == 0 { &mut q.x } else { &mut q.v };
                    for a in axes.iter_mut() {
                        let value = i64::from(*a) + s.signed().ok_or_else(short)?;
                        *a = i32::try_from(value).map_err(|_| bad(format!("quantised value {value} out of range")))?;
                    }
                }
            }
            let rotations = match s.bytes.get(s.pos) {
                Some(0) => {
                    s.pos += 1;
                    vec![Quat::IDENTITY; n]
                }
                Some(1) => {
                    s.pos += 1;
                    let mut r = Vec::with_capacity(n);
                    for _ in 0..n {
                        let c = [s.f32(), s.f32(), s.f32(), s.f32()];
                        let [x, y, z, w] = c.map(|v| v.ok_or_else(short));
                        r.push(Quat::from_xyzw(x?, y?, z?, w?));
                    }
                    r
                }
                Some(tag) => return Err(bad(format!("rotations tag {tag}, expected 0 or 1"))),
                None => return Err(short()),
            };
            if s.pos != stream.len() {
                return Err(bad(format!("{} bytes after the particles", stream.len() - s.pos)));
            }
            let (positions, velocities): (Vec<Vec3>, Vec<Vec3>) = quantised.iter().map(|&q| restored(frame, q)).unzip();
            state.advance(time, ids.iter().copied().zip(quantised));
            Ok((ids, positions, velocities, rotations))
        }
        codec => Err(d.error("particles.codec", Kind::InvalidValue(format!("codec {codec}, expected 0 or 1")))),
    }
}
