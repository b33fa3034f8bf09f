//! `.wtraj`: the simulated weather trajectory — what `splat-weather simulate` writes and the
//! renderer, the bake and `splat-weather sim-stats` read.
//!
//! A versioned little-endian binary format, written and read as a stream: one header record,
//! one record per simulated frame, one footer record. Every record carries its length and a
//! checksum, so truncation and corruption are detected and reported with the file, the frame
//! and the field; no length read from a file is trusted before it has been bounded.
//!
//! # Byte layout (version 3; version 2 is read too)
//!
//! All integers and floats are little-endian; `f32×3` is x, y, z; quaternions are stored
//! x, y, z, w (glam's order).
//!
//! ```text
//! file    := magic version header-record frame-record* footer-record      (then end of file)
//! magic   := b"WTRAJ\0\0\0"                                                 8 bytes
//! version := u32 = 3 (or 2)                                                 4 bytes
//!
//! record  := tag: [u8; 4]  length: u64  payload: [u8; length]  checksum: u64
//!            tag is b"HEAD", b"FRAM" or b"FOOT"; checksum = FNV-1a 64 of tag ‖ length ‖ payload
//!
//! HEAD payload:
//!   u32 preset_len, preset_len bytes     the EffectPreset as RON text (UTF-8), validated on read
//!   f32×4 rotation  f32×3 origin  f32 scale  f32×3 translation      the SimFrame (11 × f32)
//!   u32 frames_planned  u64 seed  u64 scene_gaussians  u32 grid_resolution
//!   u32 flags                            bit 0: frames may carry wetness; bit 1: a collision
//!                                        mesh was used (else the ground plane only);
//!                                        other bits must be 0
//!   f32×3 region_min  f32×3 region_max   the weather volume's region, box units
//!   u32 footprint_resolution r           0: no footprint (and nothing follows)
//!   [f32×4 bounds  ⌈r²/8⌉ bytes mask]    footprint: x–z bounds (min x, min z, max x, max z)
//!                                        and the r² covered flags, x fastest, bit i of
//!                                        byte i/8 (least significant first)
//!
//! FRAM payload:
//!   u32 frame_index  f64 time            time = simulated seconds at the end of the frame
//!   u32 n                                active (moving) particles
//!   version 3: the compact particle block ([`compact`]: a codec byte, then the ids as
//!              gaps, positions and velocities quantised in the simulation box and predicted
//!              from the previous frame, rotations only when not all identity, zstd; or the
//!              version-2 arrays below when a value does not fit)
//!   version 2:
//!   n × u32 id                           emission-order particle ids
//!   n × f32×3 position                   scene space
//!   n × f32×3 velocity                   scene units per second
//!   n × f32×4 rotation                   quaternion, scene space
//!   u32 m                                particles that landed this frame
//!   m × (u32 id, f32×3 position, f32×3 normal, u32 frame)
//!                                        position snapped to the surface (scene space),
//!                                        unit surface normal, frame it froze in
//!   u8 wetness                           0: none this frame; 1: sparse grid follows
//!   [u32 resolution  u32 k  k × (u32 cell, f32 value)]
//!                                        the k nonzero cells of the resolution³ grid,
//!                                        cell = x + r·(y + r·z), strictly increasing
//!
//! FOOT payload:
//!   u64 frame_count                      frame records written
//! ```
//!
//! **Size.** Version 2 spends 44 bytes per moving particle per frame, version 3 a few (its
//! positions within 1.53e-5 box units of those written; see [`compact`] for the bounds).
//! The wetness grid is stored **sparse**: rain wets only the cells near surfaces, so a 64³
//! grid (262,144 cells, 1 MiB dense) typically has a few thousand nonzero cells, and a dense
//! copy every frame would dominate the file.
//!
//! # Checked lengths
//! A record's length is accepted only if it is at most the bytes left in the file (when the
//! size is known, as for [`TrajectoryReader::open`]) and at most [`MAX_RECORD_BYTES`]; payloads
//! are read incrementally, so a short stream never causes the claimed length to be allocated.
//! Inside a payload every count is checked against the bytes that remain before anything is
//! allocated, and the payload must be consumed exactly.
//!
//! ```
//! use bevy_splat_weather::effects::builtin_preset;
//! use bevy_splat_weather::effects::trajectory::*;
//! use bevy_splat_weather::scene::frame::SimFrame;
//!
//! let header = TrajectoryHeader::new(builtin_preset("snowfall")?, SimFrame::identity());
//! let mut writer = TrajectoryWriter::new(Vec::new(), &header)?;
//! writer.write_frame(&FrameRecord { frame: 0, time: 4e-3, ..FrameRecord::default() })?;
//! let bytes = writer.finish()?;
//! let mut reader = TrajectoryReader::new(bytes.as_slice())?;
//! assert_eq!(reader.next_frame()?.map(|f| f.frame), Some(0));
//! assert!(reader.next_frame()?.is_none());
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

pub mod checkpoint;
mod codec;
pub mod compact;
pub mod error;
pub mod reader;
pub mod summary;
pub mod writer;

#[cfg(test)]
mod tests;

use glam::{Quat, Vec3};

use super::preset::EffectPreset;
use super::volume::WeatherVolume;
use crate::scene::frame::SimFrame;

pub use checkpoint::Checkpoint;
pub use codec::fnv1a64;
pub use error::{Location, TrajectoryError, TrajectoryErrorKind};
pub use reader::{TrajectoryReader, summarize_trajectory};
pub use summary::{FrameStats, TrajectorySummary};
pub use writer::{TrajectoryFileWriter, TrajectoryWriter};

/// The first 8 bytes of every `.wtraj` file.
pub const MAGIC: [u8; 8] = *b"WTRAJ\0\0\0";
/// The format version this build writes: 3, whose frames store the moving particles
/// quantised, predicted and compressed ([`compact`]).
pub const VERSION: u32 = 3;
/// The oldest version this build reads: 2 (raw f32 particles; version 1 had no weather volume,
/// and its presets an older emitter).
pub const OLDEST_READABLE_VERSION: u32 = 2;
/// File extension, without the dot.
pub const TRAJECTORY_EXTENSION: &str = "wtraj";
/// The largest record accepted, bytes (1 GiB). A frame at the reference solver's capacity of
/// 2²¹ particles takes 2²¹ × 44 B = 88 MiB for the moving particles plus at most as many
/// freeze events (32 B each, 64 MiB) and a sparse 64³ wetness grid (2 MiB): under 160 MiB.
/// 1 GiB leaves 6× headroom for larger runs while an absurd length from a corrupt or hostile
/// stream of unknown size cannot make the reader allocate more.
pub const MAX_RECORD_BYTES: u64 = 1 << 30;
/// The largest wetness grid side: 1024³ = 2³⁰ cells, so every cell index fits a u32.
pub const MAX_WETNESS_RESOLUTION: u32 = 1024;

/// Record tags.
pub(crate) const TAG_HEADER: [u8; 4] = *b"HEAD";
pub(crate) const TAG_FRAME: [u8; 4] = *b"FRAM";
pub(crate) const TAG_FOOTER: [u8; 4] = *b"FOOT";

/// Header flags (the `flags` word).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct TrajectoryFlags {
    /// Frames may carry a wetness grid (rain).
    pub has_wetness: bool,
    /// Particles collided with a collision mesh; false: only the ground plane collided.
    pub collision_mesh: bool,
}

impl TrajectoryFlags {
    const WETNESS: u32 = 1 << 0;
    const COLLISION_MESH: u32 = 1 << 1;
    const KNOWN: u32 = Self::WETNESS | Self::COLLISION_MESH;

    /// The flags word.
    pub fn to_bits(self) -> u32 {
        (if self.has_wetness { Self::WETNESS } else { 0 })
            | (if self.collision_mesh { Self::COLLISION_MESH } else { 0 })
    }

    /// Decodes a flags word; `None` if an unknown bit is set.
    pub fn from_bits(bits: u32) -> Option<Self> {
        (bits & !Self::KNOWN == 0).then_some(Self {
            has_wetness: bits & Self::WETNESS != 0,
            collision_mesh: bits & Self::COLLISION_MESH != 0,
        })
    }
}

/// Everything a trajectory's frames depend on.
#[derive(Debug, Clone, PartialEq)]
pub struct TrajectoryHeader {
    /// The effect that was simulated.
    pub preset: EffectPreset,
    /// The scene ↔ simulation transform the run used.
    pub frame: SimFrame,
    /// Frames the run was asked for (the file may hold fewer if it was stopped).
    pub frames_planned: u32,
    /// The run's random seed.
    pub seed: u64,
    /// Gaussians of the scene the run collided with.
    pub scene_gaussians: u64,
    /// MPM grid cells per side.
    pub grid_resolution: u32,
    /// Flags.
    pub flags: TrajectoryFlags,
    /// Where the run's weather lived ([`super::simulation::WeatherSimulation::volume`]).
    pub volume: WeatherVolume,
}

impl TrajectoryHeader {
    /// A header with the preset's frame count, grid resolution and own region, seed 0, no
    /// scene, no flags.
    pub fn new(preset: EffectPreset, frame: SimFrame) -> Self {
        let (frames_planned, grid_resolution) = (preset.frames, preset.grid_resolution);
        let flags = TrajectoryFlags { has_wetness: preset.collision.wetness.is_some(), collision_mesh: false };
        let volume = WeatherVolume::of_preset(&preset);
        Self { preset, frame, frames_planned, seed: 0, scene_gaussians: 0, grid_resolution, flags, volume }
    }
}

/// A particle that froze (collided) this frame.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct FreezeEvent {
    /// Particle id.
    pub id: u32,
    /// Snapped position: closest surface point plus normal × surface offset, scene space.
    pub position: Vec3,
    /// Unit surface normal there, scene space.
    pub normal: Vec3,
    /// Frame in which it froze.
    pub frame: u32,
}

/// The rain wetness grid, sparse: the nonzero cells of a `resolution`³ grid.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct WetnessState {
    /// Cells per side.
    pub resolution: u32,
    /// `(cell, value)` with `cell = x + r·(y + r·z)`, strictly increasing, values finite
    /// (zero cells are normally left out).
    pub cells: Vec<(u32, f32)>,
}

impl WetnessState {
    /// The nonzero cells of a dense grid (x fastest).
    pub fn from_dense(resolution: u32, values: &[f32]) -> Self {
        let cells = (0u32..).zip(values).filter(|&(_, v)| *v != 0.0).map(|(i, v)| (i, *v)).collect();
        Self { resolution, cells }
    }

    /// The dense grid (x fastest), `resolution³` values.
    pub fn to_dense(&self) -> Vec<f32> {
        let r = self.resolution as usize;
        let mut dense = vec![0.0; r * r * r];
        for &(cell, v) in &self.cells {
            if let Some(slot) = dense.get_mut(cell as usize) {
                *slot = v;
            }
        }
        dense
    }
}

/// One simulated frame.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct FrameRecord {
    /// Frame index (0-based).
    pub frame: u32,
    /// Simulated seconds at the end of the frame.
    pub time: f64,
    /// Ids of the active (moving) particles.
    pub ids: Vec<u32>,
    /// Their positions, scene space (same length as `ids`).
    pub positions: Vec<Vec3>,
    /// Their velocities, scene units per second.
    pub velocities: Vec<Vec3>,
    /// Their orientations, scene space.
    pub rotations: Vec<Quat>,
    /// Particles that froze this frame.
    pub freezes: Vec<FreezeEvent>,
    /// The wetness grid after this frame, when the effect has one.
    pub wetness: Option<WetnessState>,
}
