//! Per-frame and whole-run statistics of a trajectory, accumulated while reading (what
//! `splat-weather sim-stats` prints). Speeds are in scene units per second, as stored.

use std::fmt;

use super::FrameRecord;

/// Statistics of one frame.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct FrameStats {
    /// Frame index, as stored.
    pub frame: u32,
    /// Simulated seconds at the end of the frame.
    pub time: f64,
    /// Active (moving) particles.
    pub live: u64,
    /// Particles that froze this frame.
    pub collided: u64,
    /// Particles collided up to and including this frame.
    pub collided_total: u64,
    /// Mean speed of the active particles (0 when there are none), scene units / s.
    pub mean_speed: f32,
    /// Largest speed of the active particles, scene units / s.
    pub max_speed: f32,
}

/// Statistics of a whole trajectory (or of the frames read so far).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct TrajectorySummary {
    /// One entry per frame record, in file order.
    pub frames: Vec<FrameStats>,
    /// Particles collided over the run.
    pub total_collided: u64,
    /// Most active particles in any frame.
    pub peak_live: u64,
    /// Largest speed in any frame, scene units / s.
    pub max_speed: f32,
    /// Mean speed over all particle-frames, scene units / s.
    pub mean_speed: f32,
    speed_sum: f64,
    particle_frames: u64,
}

impl TrajectorySummary {
    /// Adds one frame's statistics.
    pub fn add(&mut self, frame: &FrameRecord) {
        let speeds = frame.velocities.iter().map(|v| f64::from(v.length()));
        let (sum, max) = speeds.fold((0.0f64, 0.0f64), |(s, m), v| (s + v, m.max(v)));
        let live = frame.velocities.len() as u64;
        let collided = frame.freezes.len() as u64;
        self.total_collided += collided;
        self.peak_live = self.peak_live.max(live);
        self.max_speed = self.max_speed.max(max as f32);
        self.speed_sum += sum;
        self.particle_frames += live;
        self.mean_speed =
            if self.particle_frames == 0 { 0.0 } else { (self.speed_sum / self.particle_frames as f64) as f32 };
        self.frames.push(FrameStats {
            frame: frame.frame,
            time: frame.time,
            live,
            collided,
            collided_total: self.total_collided,
            mean_speed: if live == 0 { 0.0 } else { (sum / live as f64) as f32 },
            max_speed: max as f32,
        });
    }
}

impl fmt::Display for TrajectorySummary {
    /// A table: one line per frame, then the totals.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "{:>6} {:>9} {:>9} {:>8} {:>10} {:>10} {:>10}",
            "frame", "time s", "live", "collided", "collided Σ", "mean v", "max v"
        )?;
        for s in &self.frames {
            writeln!(
                f,
                "{:>6} {:>9.4} {:>9} {:>8} {:>10} {:>10.4} {:>10.4}",
                s.frame, s.time, s.live, s.collided, s.collided_total, s.mean_speed, s.max_speed
            )?;
        }
        write!(
            f,
            "{} frames, peak live {}, collided {}, mean speed {:.4}, max speed {:.4} (scene units/s)",
            self.frames.len(),
            self.peak_live,
            self.total_collided,
            self.mean_speed,
            self.max_speed
        )
    }
}
