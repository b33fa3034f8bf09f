//! Payload encoding and checked decoding shared by the writer and the reader: the FNV-1a
//! checksum, the little-endian field writers, a bounds-checked cursor, and the header and
//! frame payload codecs (the layout is documented in the module root).

use glam::{Quat, Vec2, Vec3};

use super::compact::{CompactState, decode_particles, encode_particles};
use super::error::{Location, TrajectoryError, TrajectoryErrorKind as Kind};
use super::{FrameRecord, FreezeEvent, MAX_WETNESS_RESOLUTION, TrajectoryFlags, TrajectoryHeader, WetnessState};
use crate::effects::preset::{EffectPreset, EmissionRegion};
use crate::effects::volume::{Footprint, MAX_FOOTPRINT_RESOLUTION, WeatherVolume};
use crate::scene::frame::SimFrame;

pub use crate::hash::fnv1a64;
pub(crate) use crate::hash::{FNV_OFFSET, fnv1a64_update};

/// Bytes per active particle: id u32 + position f32×3 + velocity f32×3 + rotation f32×4.
pub(crate) const PARTICLE_BYTES: u64 = 4 + 12 + 12 + 16;
/// Bytes per freeze event: id u32 + position f32×3 + normal f32×3 + frame u32.
pub(crate) const FREEZE_BYTES: u64 = 4 + 12 + 12 + 4;
/// Bytes per sparse wetness cell: cell u32 + value f32.
pub(crate) const WETNESS_CELL_BYTES: u64 = 8;

/// The checksum of a record.
pub(crate) fn record_checksum(tag: [u8; 4], payload: &[u8]) -> u64 {
    let state = fnv1a64_update(FNV_OFFSET, &tag);
    let state = fnv1a64_update(state, &(payload.len() as u64).to_le_bytes());
    fnv1a64_update(state, payload)
}

/// Little-endian field writer.
#[derive(Default)]
pub(crate) struct Encoder(pub Vec<u8>);

impl Encoder {
    pub(crate) fn u8(&mut self, v: u8) {
        self.0.push(v);
    }
    pub(crate) fn u32(&mut self, v: u32) {
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    pub(crate) fn u64(&mut self, v: u64) {
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    pub(crate) fn f32(&mut self, v: f32) {
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    pub(crate) fn f64(&mut self, v: f64) {
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    pub(crate) fn vec3(&mut self, v: Vec3) {
        v.to_array().into_iter().for_each(|c| self.f32(c));
    }
    pub(crate) fn quat(&mut self, q: Quat) {
        q.to_array().into_iter().for_each(|c| self.f32(c));
    }
}

/// A bounds-checked reader over one record's payload. Errors carry the location and field.
pub(crate) struct Decoder<'a> {
    bytes: &'a [u8],
    pos: usize,
    location: Location,
}

impl<'a> Decoder<'a> {
    pub(crate) fn new(bytes: &'a [u8], location: Location) -> Self {
        Self { bytes, pos: 0, location }
    }

    fn remaining(&self) -> u64 {
        (self.bytes.len() - self.pos) as u64
    }

    pub(crate) fn error(&self, field: &'static str, kind: Kind) -> TrajectoryError {
        TrajectoryError::new(self.location, field, kind)
    }

    pub(crate) fn take(&mut self, n: usize, field: &'static str) -> Result<&'a [u8], TrajectoryError> {
        if (n as u64) > self.remaining() {
            let kind = Kind::CountMismatch { count: n as u64, needed: n as u64, remaining: self.remaining() };
            return Err(self.error(field, kind));
        }
        let s = &self.bytes[self.pos..self.pos + n];
        self.pos += n;
        Ok(s)
    }

    fn array<const N: usize>(&mut self, field: &'static str) -> Result<[u8; N], TrajectoryError> {
        let mut out = [0u8; N];
        out.copy_from_slice(self.take(N, field)?);
        Ok(out)
    }

    pub(crate) fn u8(&mut self, field: &'static str) -> Result<u8, TrajectoryError> {
        Ok(self.array::<1>(field)?[0])
    }
    pub(crate) fn u32(&mut self, field: &'static str) -> Result<u32, TrajectoryError> {
        self.array(field).map(u32::from_le_bytes)
    }
    pub(crate) fn u64(&mut self, field: &'static str) -> Result<u64, TrajectoryError> {
        self.array(field).map(u64::from_le_bytes)
    }
    pub(crate) fn f32(&mut self, field: &'static str) -> Result<f32, TrajectoryError> {
        self.array(field).map(f32::from_le_bytes)
    }
    pub(crate) fn f64(&mut self, field: &'static str) -> Result<f64, TrajectoryError> {
        self.array(field).map(f64::from_le_bytes)
    }
    pub(crate) fn vec3(&mut self, field: &'static str) -> Result<Vec3, TrajectoryError> {
        Ok(Vec3::new(self.f32(field)?, self.f32(field)?, self.f32(field)?))
    }
    pub(crate) fn quat(&mut self, field: &'static str) -> Result<Quat, TrajectoryError> {
        Ok(Quat::from_xyzw(self.f32(field)?, self.f32(field)?, self.f32(field)?, self.f32(field)?))
    }

    /// Reads a count whose items take `item_bytes` each, checked against the bytes left
    /// (counting `reserve` bytes that must follow the items).
    pub(crate) fn count(
        &mut self,
        field: &'static str,
        item_bytes: u64,
        reserve: u64,
    ) -> Result<usize, TrajectoryError> {
        let count = u64::from(self.u32(field)?);
        let needed = count.saturating_mul(item_bytes);
        let remaining = self.remaining();
        if needed.saturating_add(reserve) > remaining {
            return Err(self.error(field, Kind::CountMismatch { count, needed, remaining }));
        }
        Ok(count as usize)
    }

    /// Checks that `count` items of `item_bytes` each (and `reserve` bytes after them) fit
    /// in what is left.
    pub(crate) fn check_room(
        &self,
        count: u64,
        item_bytes: u64,
        reserve: u64,
        field: &'static str,
    ) -> Result<(), TrajectoryError> {
        let needed = count.saturating_mul(item_bytes);
        let remaining = self.remaining();
        if needed.saturating_add(reserve) > remaining {
            return Err(self.error(field, Kind::CountMismatch { count, needed, remaining }));
        }
        Ok(())
    }

    /// The footer's frame count.
    pub(crate) fn footer_count(&mut self) -> Result<u64, TrajectoryError> {
        self.u64("frame_count")
    }

    /// Checks the payload was consumed exactly.
    pub(crate) fn finish(&self, field: &'static str) -> Result<(), TrajectoryError> {
        match self.remaining() {
            0 => Ok(()),
            extra => Err(self.error(field, Kind::TrailingBytes { extra })),
        }
    }
}

/// The header payload.
pub(crate) fn encode_header(h: &TrajectoryHeader) -> Result<Vec<u8>, TrajectoryError> {
    let mut e = Encoder::default();
    let text = h.preset.to_ron_string();
    let len = u32::try_from(text.len()).map_err(|_| {
        TrajectoryError::new(Location::Header, "preset", Kind::InvalidValue("preset text over 4 GiB".into()))
    })?;
    e.u32(len);
    e.0.extend_from_slice(text.as_bytes());
    e.quat(h.frame.rotation());
    e.vec3(h.frame.origin());
    e.f32(h.frame.scale());
    e.vec3(h.frame.translation());
    e.u32(h.frames_planned);
    e.u64(h.seed);
    e.u64(h.scene_gaussians);
    e.u32(h.grid_resolution);
    e.u32(h.flags.to_bits());
    encode_volume(&mut e, &h.volume);
    Ok(e.0)
}

/// The weather volume: region, then the footprint (resolution 0: none) bit-packed.
fn encode_volume(e: &mut Encoder, v: &WeatherVolume) {
    e.vec3(v.region.min);
    e.vec3(v.region.max);
    match &v.footprint {
        None => e.u32(0),
        Some(f) => {
            e.u32(f.resolution());
            let (lo, hi) = f.bounds();
            [lo.x, lo.y, hi.x, hi.y].into_iter().for_each(|c| e.f32(c));
            for chunk in f.mask().chunks(8) {
                e.u8(chunk.iter().enumerate().fold(0u8, |b, (i, &c)| b | (u8::from(c) << i)));
            }
        }
    }
}

fn decode_volume(d: &mut Decoder<'_>) -> Result<WeatherVolume, TrajectoryError> {
    let region = EmissionRegion { min: d.vec3("volume.region.min")?, max: d.vec3("volume.region.max")? };
    let ordered = region.min.is_finite() && region.max.is_finite() && region.min.cmplt(region.max).all();
    if !ordered {
        let problem = format!("{:?} – {:?} is not a finite box with min < max", region.min, region.max);
        return Err(d.error("volume.region", Kind::InvalidValue(problem)));
    }
    let res = d.u32("volume.footprint.resolution")?;
    if res == 0 {
        return Ok(WeatherVolume { region, footprint: None });
    }
    if res > MAX_FOOTPRINT_RESOLUTION {
        let problem = format!("{res} cells per side, at most {MAX_FOOTPRINT_RESOLUTION}");
        return Err(d.error("volume.footprint.resolution", Kind::InvalidValue(problem)));
    }
    let (lo, hi) = (
        Vec2::new(d.f32("volume.footprint.bounds")?, d.f32("volume.footprint.bounds")?),
        Vec2::new(d.f32("volume.footprint.bounds")?, d.f32("volume.footprint.bounds")?),
    );
    let cells = (res as usize).pow(2);
    let packed = d.take(cells.div_ceil(8), "volume.footprint.mask")?;
    let mask = (0..cells).map(|i| packed[i / 8] >> (i % 8) & 1 == 1).collect();
    let footprint = Footprint::from_parts(res, mask, lo, hi).ok_or_else(|| {
        d.error("volume.footprint.bounds", Kind::InvalidValue(format!("{lo} – {hi} is not a finite, ordered box")))
    })?;
    Ok(WeatherVolume { region, footprint: Some(footprint) })
}

/// Parses and validates the header payload.
pub(crate) fn decode_header(payload: &[u8]) -> Result<TrajectoryHeader, TrajectoryError> {
    let mut d = Decoder::new(payload, Location::Header);
    let len = d.count("preset", 1, 0)?;
    let text = std::str::from_utf8(d.take(len, "preset")?).map_err(|e| d.error("preset", Kind::InvalidUtf8(e)))?;
    let preset = EffectPreset::from_ron_str(text, "trajectory header")
        .map_err(|e| d.error("preset", Kind::InvalidPreset(e.to_string())))?;
    let (rotation, origin, scale) = (d.quat("frame.rotation")?, d.vec3("frame.origin")?, d.f32("frame.scale")?);
    let translation = d.vec3("frame.translation")?;
    let frame = SimFrame::from_parts(rotation, origin, scale, translation)
        .map_err(|e| d.error("frame", Kind::InvalidValue(e.to_string())))?;
    let frames_planned = d.u32("frames_planned")?;
    let seed = d.u64("seed")?;
    let scene_gaussians = d.u64("scene_gaussians")?;
    let grid_resolution = d.u32("grid_resolution")?;
    let bits = d.u32("flags")?;
    let flags = TrajectoryFlags::from_bits(bits)
        .ok_or_else(|| d.error("flags", Kind::InvalidValue(format!("unknown flag bits in {bits:#010x}"))))?;
    let volume = decode_volume(&mut d)?;
    d.finish("volume")?;
    Ok(TrajectoryHeader { preset, frame, frames_planned, seed, scene_gaussians, grid_resolution, flags, volume })
}

/// Checks a frame's internal consistency (shared by writer and reader).
pub(crate) fn check_frame(f: &FrameRecord, flags: TrajectoryFlags, location: Location) -> Result<(), TrajectoryError> {
    let err = |field, msg: String| TrajectoryError::new(location, field, Kind::InvalidValue(msg));
    let n = f.ids.len();
    for (field, len) in
        [("positions", f.positions.len()), ("velocities", f.velocities.len()), ("rotations", f.rotations.len())]
    {
        if len != n {
            return Err(err(field, format!("{len} entries for {n} ids")));
        }
    }
    if u32::try_from(n).is_err() || u32::try_from(f.freezes.len()).is_err() {
        return Err(err("ids", "more than u32::MAX particles in one frame".into()));
    }
    match &f.wetness {
        Some(_) if !flags.has_wetness => {
            Err(err("wetness", "a wetness grid, but the header has no wetness flag".into()))
        }
        Some(w) => check_wetness(w).map_err(|msg| err("wetness", msg)),
        None => Ok(()),
    }
}

fn check_wetness(w: &WetnessState) -> Result<(), String> {
    if w.resolution == 0 || w.resolution > MAX_WETNESS_RESOLUTION {
        return Err(format!("resolution {} outside 1..={MAX_WETNESS_RESOLUTION}", w.resolution));
    }
    let cells = u64::from(w.resolution).pow(3);
    let mut previous: Option<u32> = None;
    for &(cell, value) in &w.cells {
        if u64::from(cell) >= cells {
            return Err(format!("cell {cell} outside the {}³ grid", w.resolution));
        }
        if previous.is_some_and(|p| cell <= p) {
            return Err(format!("cell {cell} after {}: cells must increase", previous.unwrap_or(0)));
        }
        if !value.is_finite() {
            return Err(format!("cell {cell} has the non-finite value {value}"));
        }
        previous = Some(cell);
    }
    Ok(())
}

/// The frame payload (the frame must have passed [`check_frame`]): version 3's compact
/// particles when `compact` holds the run's frame and the coder state, else version 2's.
pub(crate) fn encode_frame(f: &FrameRecord, compact: Option<(&SimFrame, &mut CompactState)>) -> Vec<u8> {
    let n = f.ids.len() as u64;
    let m = f.freezes.len() as u64;
    let k = f.wetness.as_ref().map_or(0, |w| w.cells.len() as u64);
    let particles = if compact.is_some() { n * 8 } else { n * PARTICLE_BYTES };
    let size = 4 + 8 + 4 + 5 + particles + 4 + m * FREEZE_BYTES + 1 + 8 + k * WETNESS_CELL_BYTES;
    let mut e = Encoder(Vec::with_capacity(size as usize));
    e.u32(f.frame);
    e.f64(f.time);
    e.u32(n as u32);
    match compact {
        Some((frame, state)) => {
            encode_particles(&mut e, frame, state, f);
        }
        None => {
            f.ids.iter().for_each(|&id| e.u32(id));
            f.positions.iter().for_each(|&p| e.vec3(p));
            f.velocities.iter().for_each(|&v| e.vec3(v));
            f.rotations.iter().for_each(|&q| e.quat(q));
        }
    }
    e.u32(m as u32);
    for ev in &f.freezes {
        e.u32(ev.id);
        e.vec3(ev.position);
        e.vec3(ev.normal);
        e.u32(ev.frame);
    }
    match &f.wetness {
        None => e.u8(0),
        Some(w) => {
            e.u8(1);
            e.u32(w.resolution);
            e.u32(w.cells.len() as u32);
            w.cells.iter().for_each(|&(cell, v)| {
                e.u32(cell);
                e.f32(v);
            });
        }
    }
    e.0
}

/// Parses a frame payload: version 3's when `compact` holds the run's frame and the coder
/// state, else version 2's.
pub(crate) fn decode_frame(
    payload: &[u8],
    location: Location,
    flags: TrajectoryFlags,
    compact: Option<(&SimFrame, &mut CompactState)>,
) -> Result<FrameRecord, TrajectoryError> {
    let mut d = Decoder::new(payload, location);
    let frame = d.u32("frame_index")?;
    let time = d.f64("time")?;
    let (ids, positions, velocities, rotations) = match compact {
        Some((sim, state)) => {
            let n = d.u32("ids")?;
            decode_particles(&mut d, n, sim, state, time)?
        }
        None => {
            // After the particles: freeze count (4) and wetness tag (1).
            let n = d.count("ids", PARTICLE_BYTES, 5)?;
            let ids = (0..n).map(|_| d.u32("ids")).collect::<Result<Vec<_>, _>>()?;
            let positions = (0..n).map(|_| d.vec3("positions")).collect::<Result<Vec<_>, _>>()?;
            let velocities = (0..n).map(|_| d.vec3("velocities")).collect::<Result<Vec<_>, _>>()?;
            let rotations = (0..n).map(|_| d.quat("rotations")).collect::<Result<Vec<_>, _>>()?;
            (ids, positions, velocities, rotations)
        }
    };
    let m = d.count("freezes", FREEZE_BYTES, 1)?;
    let freezes = (0..m).map(|_| decode_freeze(&mut d)).collect::<Result<Vec<_>, _>>()?;
    let wetness = decode_wetness(&mut d)?;
    d.finish("wetness")?;
    let record = FrameRecord { frame, time, ids, positions, velocities, rotations, freezes, wetness };
    check_frame(&record, flags, location)?;
    Ok(record)
}

fn decode_freeze(d: &mut Decoder<'_>) -> Result<FreezeEvent, TrajectoryError> {
    Ok(FreezeEvent {
        id: d.u32("freezes.id")?,
        position: d.vec3("freezes.position")?,
        normal: d.vec3("freezes.normal")?,
        frame: d.u32("freezes.frame")?,
    })
}

fn decode_wetness(d: &mut Decoder<'_>) -> Result<Option<WetnessState>, TrajectoryError> {
    match d.u8("wetness")? {
        0 => Ok(None),
        1 => {
            let resolution = d.u32("wetness.resolution")?;
            let k = d.count("wetness.cells", WETNESS_CELL_BYTES, 0)?;
            let cells =
                (0..k).map(|_| Ok((d.u32("wetness.cells")?, d.f32("wetness.cells")?))).collect::<Result<_, _>>()?;
            Ok(Some(WetnessState { resolution, cells }))
        }
        tag => Err(d.error("wetness", Kind::InvalidValue(format!("presence tag {tag}, expected 0 or 1")))),
    }
}
