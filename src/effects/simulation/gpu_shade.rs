//! The surface grids of a simulation whose frames run on the GPU: deposited there by
//! [`crate::effects::gpu_surface::GpuSurfaces`] in each frame's encoder (the rain's wetness
//! always, a snow cover when an app asks), and read back into the CPU's grid only for the
//! trajectory's wetness snapshots and checkpoints.

use super::{SimulationError, WeatherSimulation};
use crate::effects::gpu_surface::GpuSurfaces;
use crate::effects::surface::SurfaceGrid;
use crate::effects::trajectory::WetnessState;
use crate::sim::gpu::GpuError;

impl WeatherSimulation {
    /// Surface grids for the GPU frames: the wetness grid as it is now, and `cover`; `None`
    /// when there are none, or when they are too large for the device (their values over its
    /// storage-binding limit: they then stay on the CPU, deposited from the events read back).
    pub(super) fn gpu_surfaces_of(
        &self,
        ctx: &std::sync::Arc<crate::sim::gpu::GpuContext>,
        cover: Option<&SurfaceGrid>,
    ) -> Result<Option<GpuSurfaces>, SimulationError> {
        let fade = self.preset.appearance.edge_fade;
        match GpuSurfaces::new(ctx.clone(), [self.wetness.as_ref(), cover], &self.volume, fade) {
            Err(GpuError::TooLarge { .. }) => Ok(None),
            other => Ok(other?),
        }
    }

    /// Deposits `cover` (a snow-cover grid, as [`crate::effects::compose::FrameComposer`]
    /// builds it, in its current state) on the GPU beside the wetness from the next frame on,
    /// so [`gpu_surfaces`](Self::gpu_surfaces) holds both grids in the splat projection's
    /// layout; `None` deposits the wetness alone. Returns whether the grids are deposited on
    /// the GPU: not without GPU frames, nor when both grids together are too large for the
    /// device (nothing changes then).
    pub fn shade_on_gpu(&mut self, cover: Option<&SurfaceGrid>) -> Result<bool, SimulationError> {
        self.read_wetness_from_gpu()?;
        let Some(ctx) = self.gpu_context().cloned() else { return Ok(false) };
        let Some(surfaces) = self.gpu_surfaces_of(&ctx, cover)? else { return Ok(false) };
        if let Some(gpu) = &mut self.gpu {
            gpu.shade(Some(surfaces));
        }
        Ok(true)
    }

    /// The surface grids the GPU frames deposit (wetness first, then the cover of
    /// [`shade_on_gpu`](Self::shade_on_gpu)), for the splat projection to shade the scene
    /// with in place.
    pub fn gpu_surfaces(&self) -> Option<&GpuSurfaces> {
        self.gpu.as_ref().and_then(|g| g.surfaces())
    }

    /// Whether each GPU frame reads its freeze events back into its record (the default). An
    /// app that needs none of them on the CPU turns it off — one that draws the moving and
    /// the collided weather in place ([`Self::draw_on_gpu`], [`Self::draw_collided_on_gpu`])
    /// and shades the scene from [`Self::gpu_surfaces`] — and a frame then reads its status
    /// and the events' counts alone (48 bytes); its records hold no freeze events (the
    /// totals still count them, and the wetness snapshots are still read). Returns whether it
    /// took effect: not without GPU frames, and the events are still read while a wetness grid
    /// too large for the device is deposited on the CPU from them.
    pub fn set_reads_events(&mut self, reads: bool) -> bool {
        let cpu_wetness = self.wetness.is_some() && self.gpu_surfaces().is_none();
        match &mut self.gpu {
            Some(gpu) if reads || !cpu_wetness => {
                gpu.set_reads_events(reads);
                true
            }
            _ => false,
        }
    }

    /// Brings the CPU's wetness grid up to the GPU's.
    pub(super) fn read_wetness_from_gpu(&mut self) -> Result<(), SimulationError> {
        let Some(surfaces) = self.gpu_surfaces() else { return Ok(()) };
        let [wetness, _] = surfaces.read_grids([true, false])?;
        if self.wetness.is_some() {
            self.wetness = wetness;
        }
        Ok(())
    }

    /// The GPU twin of `end_wetness_frame`: the kernels have dried the grid; every
    /// [`super::WETNESS_SNAPSHOT_INTERVAL`] frames and on the last it is read back for the
    /// record — `snapshot`, read with the frame's status, as the frame left it. A grid that
    /// stays on the CPU (too large for the device) is deposited from the frame's `freezes`
    /// here and ends its frame as on the CPU.
    pub(super) fn end_wetness_frame_on_gpu(
        &mut self,
        f: u32,
        freezes: &[crate::effects::trajectory::FreezeEvent],
        snapshot: Option<SurfaceGrid>,
    ) -> Result<Option<WetnessState>, SimulationError> {
        if self.gpu_surfaces().is_none() {
            if let Some(w) = &mut self.wetness {
                let offset = self.preset.appearance.collided.surface_offset;
                for e in freezes {
                    let fade = self.volume.side_fade(self.frame.to_sim(e.position), self.preset.appearance.edge_fade);
                    w.deposit(e.position - e.normal * offset, fade);
                }
            }
            return Ok(self.end_wetness_frame(f));
        }
        if self.wetness.is_none() || !self.snapshots_wetness(f) {
            return Ok(None);
        }
        // Read with the frame's status, as the frame left the grid.
        match snapshot {
            Some(grid) => self.wetness = Some(grid),
            None => self.read_wetness_from_gpu()?,
        }
        Ok(self.wetness.as_ref().map(|w| WetnessState::from_dense(w.resolution, &w.values)))
    }
}
