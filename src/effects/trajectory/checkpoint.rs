//! Checkpoints of a trajectory being simulated, so a killed run continues where it was.
//!
//! A resumable run ([`TrajectoryFileWriter::create_resumable`]) writes its frames to
//! `<out>.partial` beside the destination, and every few frames
//! ([`TrajectoryFileWriter::checkpoint`]) flushes and syncs that file and writes
//! `<out>.checkpoint`: the partial file's length and frame count at that moment, the frame
//! coder's state, and the whole [`SimulationState`]. The checkpoint is written to a
//! temporary file, synced and renamed, so it is always either the previous one or the new
//! one, and it never claims bytes the partial file does not hold. After a kill,
//! [`TrajectoryFileWriter::resume`] truncates the partial file to the checkpoint's length
//! (dropping the frames written after it), restores the simulation and continues; the
//! finished file is byte-identical to an uninterrupted run's (`tests/cli.rs` kills a run
//! with SIGKILL and compares). [`finish`](TrajectoryFileWriter::finish) renames the partial
//! file into place and deletes the checkpoint.
//!
//! The **run key** ties a checkpoint to its run: the FNV-1a 64 of the encoded trajectory
//! header (preset, seed, scene frame, volume, flags) continued with the caller's key for
//! what the header does not hold (the scene's and the mesh's content, the backend). A
//! checkpoint of another run is refused by name, never continued.
//!
//! ```text
//! file    := magic: b"WTCKPT\0\0"  version: u32 = 1  payload  checksum: u64
//!            checksum = FNV-1a 64 of everything before it
//! payload := u64 run_key  u64 frames  u64 trajectory_bytes  u32 trajectory_version
//!            [coder state, version 3]  simulation state (see `encode_state`)
//! ```
//! Every count is bounded by the bytes that remain before anything is allocated.

use std::path::{Path, PathBuf};

use glam::{Mat3, Vec3};

use super::codec::{Decoder, Encoder, encode_header};
use super::compact::CompactState;
use super::error::{Location, TrajectoryError, TrajectoryErrorKind as Kind};
use super::{TrajectoryHeader, VERSION};
use crate::effects::simulation::{EmitterState, SimulationState, SimulationTotals, SurfaceState};
use crate::hash::{FNV_OFFSET, fnv1a64, fnv1a64_update};
use crate::sim::SolverState;

/// The first 8 bytes of a checkpoint file.
pub const CHECKPOINT_MAGIC: [u8; 8] = *b"WTCKPT\0\0";
/// The checkpoint format version.
pub const CHECKPOINT_VERSION: u32 = 1;

/// Where a resumable run writes its frames before the rename: `<out>.partial`.
pub fn partial_path(out: &Path) -> PathBuf {
    beside(out, "partial")
}

/// Where a resumable run keeps its checkpoint: `<out>.checkpoint`.
pub fn checkpoint_path(out: &Path) -> PathBuf {
    beside(out, "checkpoint")
}

fn beside(out: &Path, suffix: &str) -> PathBuf {
    let mut name = out.file_name().map(|n| n.to_os_string()).unwrap_or_default();
    name.push(".");
    name.push(suffix);
    out.with_file_name(name)
}

/// The key a checkpoint must carry to continue the run of `header` with the caller's
/// `inputs` key (module notes).
pub fn run_key(header: &TrajectoryHeader, inputs: u64) -> Result<u64, TrajectoryError> {
    Ok(fnv1a64_update(fnv1a64(&encode_header(header)?), &inputs.to_le_bytes()))
}

/// A checkpoint's content.
#[derive(Debug, Clone)]
pub struct Checkpoint {
    /// The run it belongs to ([`run_key`]).
    pub run_key: u64,
    /// Frame records in the partial file at the checkpoint.
    pub frames: u64,
    /// Bytes of the partial file at the checkpoint.
    pub trajectory_bytes: u64,
    /// The trajectory's format version.
    pub trajectory_version: u32,
    /// Version 3's frame coder state.
    pub(crate) coder: Option<CompactState>,
    /// The simulation after frame `frames − 1`.
    pub state: SimulationState,
}

fn mat3(e: &mut Encoder, m: &Mat3) {
    m.to_cols_array().into_iter().for_each(|c| e.f32(c));
}

fn vec3s(e: &mut Encoder, v: &[Vec3]) {
    e.u32(v.len() as u32);
    v.iter().for_each(|&x| e.vec3(x));
}

fn mat3s(e: &mut Encoder, v: &[Mat3]) {
    e.u32(v.len() as u32);
    v.iter().for_each(|m| mat3(e, m));
}

fn f32s(e: &mut Encoder, v: &[f32]) {
    e.u32(v.len() as u32);
    v.iter().for_each(|&x| e.f32(x));
}

fn too_long(field: &'static str) -> TrajectoryError {
    let kind = Kind::InvalidValue(format!("more than {} entries", u32::MAX));
    TrajectoryError::new(Location::Checkpoint, field, kind)
}

/// The simulation state's bytes (every array a u32 count, then its entries).
fn encode_state(e: &mut Encoder, s: &SimulationState) -> Result<(), TrajectoryError> {
    let p = &s.solver;
    if u32::try_from(p.len()).is_err() || u32::try_from(p.static_mass.len()).is_err() {
        return Err(too_long("particles"));
    }
    vec3s(e, &p.x);
    vec3s(e, &p.v);
    mat3s(e, &p.c);
    mat3s(e, &p.f);
    f32s(e, &p.jp);
    mat3s(e, &p.tau);
    mat3s(e, &p.svd_v);
    e.u32(p.material.len() as u32);
    p.material.iter().for_each(|&m| e.0.extend_from_slice(&m.to_le_bytes()));
    e.u32(p.active.len() as u32);
    p.active.iter().for_each(|&a| e.u8(u8::from(a)));
    e.u32(p.id.len() as u32);
    p.id.iter().for_each(|&id| e.u64(id));
    e.u64(p.next_id);
    f32s(e, &p.static_mass);
    e.f64(p.static_total);
    e.f32(p.last_dt);
    e.u32(p.last_substeps);
    let m = &s.emitter;
    e.f64(m.carry);
    e.u64(m.rng);
    e.f32(m.intensity);
    e.vec3(m.wind);
    e.u64(m.max_batch.unwrap_or(u64::MAX));
    match &s.surface {
        None => e.u8(0),
        Some(g) => {
            e.u8(1);
            f32s(e, &g.values);
            e.u32(g.idle_frames);
            e.u8(u8::from(g.landed));
        }
    }
    vec3s(e, &s.prev);
    e.u32(s.frame_index);
    let t = &s.totals;
    [t.emitted, t.collided, t.removed, t.particle_substeps, t.substeps].into_iter().for_each(|v| e.u64(v));
    Ok(())
}

fn read_vec3s(d: &mut Decoder<'_>, field: &'static str) -> Result<Vec<Vec3>, TrajectoryError> {
    let n = d.count(field, 12, 0)?;
    (0..n).map(|_| d.vec3(field)).collect()
}

fn read_mat3s(d: &mut Decoder<'_>, field: &'static str) -> Result<Vec<Mat3>, TrajectoryError> {
    let n = d.count(field, 36, 0)?;
    (0..n)
        .map(|_| {
            let mut c = [0f32; 9];
            for v in &mut c {
                *v = d.f32(field)?;
            }
            Ok(Mat3::from_cols_array(&c))
        })
        .collect()
}

fn read_f32s(d: &mut Decoder<'_>, field: &'static str) -> Result<Vec<f32>, TrajectoryError> {
    let n = d.count(field, 4, 0)?;
    (0..n).map(|_| d.f32(field)).collect()
}

fn read_bool(d: &mut Decoder<'_>, field: &'static str) -> Result<bool, TrajectoryError> {
    match d.u8(field)? {
        0 => Ok(false),
        1 => Ok(true),
        b => Err(d.error(field, Kind::InvalidValue(format!("flag byte {b}, expected 0 or 1")))),
    }
}

fn decode_state(d: &mut Decoder<'_>) -> Result<SimulationState, TrajectoryError> {
    let x = read_vec3s(d, "x")?;
    let v = read_vec3s(d, "v")?;
    let c = read_mat3s(d, "c")?;
    let f = read_mat3s(d, "f")?;
    let jp = read_f32s(d, "jp")?;
    let tau = read_mat3s(d, "tau")?;
    let svd_v = read_mat3s(d, "svd_v")?;
    let n = d.count("material", 2, 0)?;
    let material =
        (0..n).map(|_| d.take(2, "material").map(|b| u16::from_le_bytes([b[0], b[1]]))).collect::<Result<_, _>>()?;
    let n = d.count("active", 1, 0)?;
    let active = (0..n).map(|_| read_bool(d, "active")).collect::<Result<_, _>>()?;
    let n = d.count("id", 8, 0)?;
    let id = (0..n).map(|_| d.u64("id")).collect::<Result<_, _>>()?;
    let next_id = d.u64("next_id")?;
    let static_mass = read_f32s(d, "static_mass")?;
    let static_total = d.f64("static_total")?;
    let last_dt = d.f32("last_dt")?;
    let last_substeps = d.u32("last_substeps")?;
    let solver = SolverState {
        x,
        v,
        c,
        f,
        jp,
        tau,
        svd_v,
        material,
        active,
        id,
        next_id,
        static_mass,
        static_total,
        last_dt,
        last_substeps,
    };
    let emitter = EmitterState {
        carry: d.f64("emitter carry")?,
        rng: d.u64("emitter rng")?,
        intensity: d.f32("emitter intensity")?,
        wind: d.vec3("emitter wind")?,
        max_batch: Some(d.u64("emitter max_batch")?).filter(|&b| b != u64::MAX),
    };
    let surface = if read_bool(d, "surface")? {
        Some(SurfaceState {
            values: read_f32s(d, "surface values")?,
            idle_frames: d.u32("surface idle_frames")?,
            landed: read_bool(d, "surface landed")?,
        })
    } else {
        None
    };
    let prev = read_vec3s(d, "prev")?;
    let frame_index = d.u32("frame_index")?;
    let mut t = [0u64; 5];
    for v in &mut t {
        *v = d.u64("totals")?;
    }
    let totals =
        SimulationTotals { emitted: t[0], collided: t[1], removed: t[2], particle_substeps: t[3], substeps: t[4] };
    Ok(SimulationState { solver, emitter, surface, prev, frame_index, totals })
}

impl Checkpoint {
    /// The file's bytes.
    pub(crate) fn encode(&self) -> Result<Vec<u8>, TrajectoryError> {
        let mut e = Encoder::default();
        e.0.extend_from_slice(&CHECKPOINT_MAGIC);
        e.u32(CHECKPOINT_VERSION);
        e.u64(self.run_key);
        e.u64(self.frames);
        e.u64(self.trajectory_bytes);
        e.u32(self.trajectory_version);
        if let Some(coder) = &self.coder {
            coder.encode(&mut e);
        }
        encode_state(&mut e, &self.state)?;
        let checksum = fnv1a64_update(FNV_OFFSET, &e.0);
        e.u64(checksum);
        Ok(e.0)
    }

    /// Parses a checkpoint file's bytes; errors carry [`Location::Checkpoint`] and the field.
    pub fn decode(bytes: &[u8]) -> Result<Self, TrajectoryError> {
        let at = |field, kind| TrajectoryError::new(Location::Checkpoint, field, kind);
        if bytes.len() < CHECKPOINT_MAGIC.len() + 4 + 8 {
            let kind = Kind::Truncated { needed: (CHECKPOINT_MAGIC.len() + 12) as u64, available: bytes.len() as u64 };
            return Err(at("file", kind));
        }
        if bytes[..8] != CHECKPOINT_MAGIC {
            return Err(at("magic", Kind::InvalidValue("not a weather checkpoint (magic is not WTCKPT)".into())));
        }
        let (body, tail) = bytes.split_at(bytes.len() - 8);
        let stored = u64::from_le_bytes(tail.try_into().unwrap_or_default());
        let computed = fnv1a64_update(FNV_OFFSET, body);
        if stored != computed {
            return Err(at("checksum", Kind::ChecksumMismatch { stored, computed }));
        }
        let mut d = Decoder::new(&body[8..], Location::Checkpoint);
        let version = d.u32("version")?;
        if version != CHECKPOINT_VERSION {
            return Err(at("version", Kind::InvalidValue(format!("checkpoint version {version}, this build reads 1"))));
        }
        let run_key = d.u64("run_key")?;
        let frames = d.u64("frames")?;
        let trajectory_bytes = d.u64("trajectory_bytes")?;
        let trajectory_version = d.u32("trajectory_version")?;
        let coder = match trajectory_version {
            2 => None,
            VERSION => Some(CompactState::decode(&mut d)?),
            other => return Err(at("trajectory_version", Kind::UnsupportedVersion { found: other })),
        };
        let state = decode_state(&mut d)?;
        d.finish("state")?;
        Ok(Self { run_key, frames, trajectory_bytes, trajectory_version, coder, state })
    }

    /// Reads and parses a checkpoint file (read whole: its size is the file's, not a claim).
    pub fn read(path: &Path) -> Result<Self, TrajectoryError> {
        let named = |e: TrajectoryError| e.with_path(Some(path));
        let bytes =
            std::fs::read(path).map_err(|e| named(TrajectoryError::new(Location::Checkpoint, "file", e.into())))?;
        Self::decode(&bytes).map_err(named)
    }

    /// Writes the checkpoint to `path` atomically: a synced temporary file renamed over it.
    pub(crate) fn write_atomically(&self, path: &Path) -> Result<(), TrajectoryError> {
        let bytes = self.encode()?;
        crate::splat::write_atomically(path, &bytes)
            .map_err(|e| TrajectoryError::new(Location::Checkpoint, "file", e.into()).with_path(Some(path)))
    }
}
