//! Gaussians on the GPU: the storage-buffer layout the projection kernel reads, and the two
//! ways clouds get there (the [`SplatCloud`] render asset, and per-entity [`DynamicSplats`]
//! uploads).
//!
//! Per Gaussian the kernel reads one [`GpuGaussian`] (48 bytes): the centre, the *activated*
//! opacity sigmoid(logit), and the local-space covariance Σ = R S Sᵀ Rᵀ (R = rotation of q/|q|,
//! S = diag(exp s)) as its six distinct entries. The view-independent culls of
//! [`crate::render::project_gaussian`] step 1 (non-finite parameters, zero quaternion, opacity
//! below 1/255) are decided here, once, and stored as a `drawable` flag; the shortest axis
//! (what surface shading's snow cover reads as the normal) goes in the last word, as
//! [`crate::splat::packed::encode_axis`] writes it. SH coefficients go to a
//! second buffer, `3·(deg + 1)²` floats per Gaussian (DC first, then the rest in basis order,
//! each as r, g, b).
//!
//! [`DynamicSplats`]: crate::plugin::DynamicSplats

use std::sync::Arc;

use bevy::ecs::system::SystemParamItem;
use bevy::ecs::system::lifetimeless::SRes;
use bevy::math::Vec3;
use bevy::prelude::{AssetId, warn};
use bevy::render::render_asset::{PrepareAssetError, RenderAsset};
use bevy::render::render_resource::{Buffer, BufferDescriptor, BufferUsages};
use bevy::render::renderer::{RenderDevice, RenderQueue};
use bytemuck::{Pod, Zeroable};

use crate::plugin::SplatCloud;
use crate::splat::sh::sh_coeffs;
use crate::splat::{GaussianCloud, sigmoid};

pub use crate::splat::packed::{GpuGaussian, is_drawable};
use crate::splat::packed::{encode_axis, shortest_axis};

/// A cloud converted to the GPU layout, still on the CPU.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PackedCloud {
    /// One entry per Gaussian.
    pub gaussians: Vec<GpuGaussian>,
    /// `3·(sh_degree + 1)²` floats per Gaussian.
    pub sh: Vec<f32>,
    /// SH degree of the packed coefficients.
    pub sh_degree: u8,
    /// Local-space centres, kept for the CPU depth sort.
    pub positions: Arc<[Vec3]>,
}

/// The highest SH degree ≤ `degree` whose coefficients for `n` Gaussians fit one storage
/// binding of `limit` bytes (degree 3 needs 192 bytes per Gaussian); 0 when even DC does not.
pub fn sh_degree_that_fits(n: usize, degree: u8, limit: u64) -> u8 {
    (0..=degree.min(3)).rev().find(|&d| (n * sh_coeffs(d) * 3 * 4) as u64 <= limit).unwrap_or(0)
}

/// Converts `cloud` to the GPU layout, keeping SH up to `max_sh_degree` (the kernel never
/// evaluates more than the renderer's `max_sh_degree`, so dropping the rest saves memory only).
pub fn pack_cloud(cloud: &GaussianCloud, max_sh_degree: u8) -> PackedCloud {
    let sh_degree = cloud.sh_degree.min(max_sh_degree).min(3);
    let per = sh_coeffs(sh_degree);
    let mut gaussians = Vec::with_capacity(cloud.len());
    let mut sh = Vec::with_capacity(cloud.len() * per * 3);
    for i in 0..cloud.len() {
        let drawable = is_drawable(cloud, i);
        let mut g = GpuGaussian::zeroed();
        if drawable {
            let c = cloud.covariance(i);
            g.position = cloud.positions[i].to_array();
            g.opacity = sigmoid(cloud.opacity_logits[i]);
            g.cov_a = [c.x_axis.x, c.y_axis.x, c.z_axis.x, c.y_axis.y];
            let axis = shortest_axis(cloud.rotations[i], cloud.log_scales[i]).unwrap_or(Vec3::Z);
            g.cov_b = [c.z_axis.y, c.z_axis.z, 1.0, encode_axis(axis)];
        }
        gaussians.push(g);
        sh.extend_from_slice(&cloud.sh_dc[i].to_array());
        for k in cloud.rest(i).iter().take(per - 1) {
            sh.extend_from_slice(&k.to_array());
        }
    }
    PackedCloud { gaussians, sh, sh_degree, positions: cloud.positions.clone().into() }
}

/// A cloud in GPU storage buffers.
#[derive(Debug, Clone)]
pub struct GpuCloud {
    /// `GpuGaussian` per Gaussian (at least one element, so the binding is never empty).
    pub gaussians: Buffer,
    /// SH coefficients (at least one element).
    pub sh: Buffer,
    /// Number of Gaussians.
    pub count: u32,
    /// SH degree in `sh`.
    pub sh_degree: u32,
    /// Local-space centres for the CPU sort.
    pub positions: Arc<[Vec3]>,
}

/// Bytes for a storage buffer holding `data`, padded to a non-empty binding.
fn storage_bytes<T: Pod>(data: &[T]) -> Vec<u8> {
    let mut bytes = bytemuck::cast_slice(data).to_vec();
    if bytes.len() < 16 {
        bytes.resize(16, 0);
    }
    bytes
}

/// Writes `bytes` into `existing` when it is large enough, else creates a new storage buffer.
pub(super) fn upload(
    device: &RenderDevice,
    queue: &RenderQueue,
    existing: Option<&Buffer>,
    bytes: &[u8],
    label: &str,
) -> Buffer {
    if let Some(buffer) = existing.filter(|b| b.size() >= bytes.len() as u64) {
        queue.write_buffer(buffer, 0, bytes);
        return buffer.clone();
    }
    let buffer = device.create_buffer(&BufferDescriptor {
        label: Some(label),
        size: bytes.len() as u64,
        usage: BufferUsages::STORAGE | BufferUsages::COPY_DST,
        mapped_at_creation: false,
    });
    queue.write_buffer(&buffer, 0, bytes);
    buffer
}

impl GpuCloud {
    /// Uploads `packed`, reusing the buffers of `previous` where they are large enough (a
    /// dynamic cloud that changes every frame keeps its allocation).
    pub fn upload(
        device: &RenderDevice,
        queue: &RenderQueue,
        packed: &PackedCloud,
        previous: Option<&GpuCloud>,
    ) -> Result<Self, String> {
        let limit = device.limits().max_storage_buffer_binding_size;
        let (g, s) = (storage_bytes(&packed.gaussians), storage_bytes(&packed.sh));
        if g.len() as u64 > limit || s.len() as u64 > limit {
            return Err(format!(
                "{} Gaussians need {} + {} bytes of storage, above this GPU's binding limit of {limit} bytes",
                packed.gaussians.len(),
                g.len(),
                s.len()
            ));
        }
        let count = u32::try_from(packed.gaussians.len()).map_err(|_| "more than 2³² Gaussians".to_owned())?;
        Ok(Self {
            gaussians: upload(device, queue, previous.map(|p| &p.gaussians), &g, "splat_gaussians"),
            sh: upload(device, queue, previous.map(|p| &p.sh), &s, "splat_sh"),
            count,
            sh_degree: u32::from(packed.sh_degree),
            positions: packed.positions.clone(),
        })
    }
}

/// [`pack_cloud`] at the highest SH degree this device's storage bindings can hold (warning
/// when that drops coefficients, so a huge degree-3 cloud still renders, view-independently).
pub fn pack_for_device(cloud: &GaussianCloud, device: &RenderDevice) -> PackedCloud {
    let limit = device.limits().max_storage_buffer_binding_size;
    let degree = sh_degree_that_fits(cloud.len(), cloud.sh_degree, limit);
    if degree < cloud.sh_degree {
        warn!(
            "{} Gaussians of SH degree {} exceed this GPU's {limit}-byte storage binding; rendering SH up to degree {degree}",
            cloud.len(),
            cloud.sh_degree
        );
    }
    pack_cloud(cloud, degree)
}

/// The GPU copy of a [`SplatCloud`] asset (re-uploaded by Bevy whenever the asset changes).
#[derive(Debug, Clone)]
pub struct GpuSplatCloud(pub GpuCloud);

impl RenderAsset for GpuSplatCloud {
    type SourceAsset = SplatCloud;
    type Param = (SRes<RenderDevice>, SRes<RenderQueue>);

    fn prepare_asset(
        source: SplatCloud,
        _id: AssetId<SplatCloud>,
        (device, queue): &mut SystemParamItem<Self::Param>,
        previous: Option<&Self>,
    ) -> Result<Self, PrepareAssetError<SplatCloud>> {
        let packed = pack_for_device(&source.cloud, device);
        match GpuCloud::upload(device, queue, &packed, previous.map(|p| &p.0)) {
            Ok(gpu) => Ok(Self(gpu)),
            Err(why) => {
                // Retrying cannot help; an empty cloud renders nothing instead of failing every frame.
                warn!("splat cloud not uploaded: {why}");
                let empty = PackedCloud::default();
                GpuCloud::upload(device, queue, &empty, None)
                    .map(Self)
                    .map_err(|_| PrepareAssetError::RetryNextUpdate(source))
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::Quat;

    #[test]
    fn packing_keeps_the_covariance_and_flags_what_the_projection_culls() {
        let mut cloud = GaussianCloud::with_degree(1);
        let rest = [Vec3::new(0.1, 0.2, 0.3), Vec3::splat(-0.1), Vec3::splat(0.05)];
        let q = Quat::from_xyzw(0.2, -0.4, 0.1, 0.8);
        cloud.push(Vec3::new(1.0, 2.0, 3.0), Vec3::new(-1.0, -2.0, -0.5), q, 0.4, Vec3::splat(0.7), &rest);
        cloud.push(Vec3::ZERO, Vec3::ZERO, Quat::from_xyzw(0.0, 0.0, 0.0, 0.0), 0.0, Vec3::ZERO, &rest);
        cloud.push(Vec3::ZERO, Vec3::ZERO, Quat::IDENTITY, -10.0, Vec3::ZERO, &rest);
        cloud.push(Vec3::ZERO, Vec3::ZERO, Quat::IDENTITY, f32::INFINITY, Vec3::ZERO, &rest);
        let packed = pack_cloud(&cloud, 3);
        let g = packed.gaussians[0];
        let c = cloud.covariance(0);
        assert_eq!(g.cov_a, [c.x_axis.x, c.x_axis.y, c.x_axis.z, c.y_axis.y]);
        assert_eq!([g.cov_b[0], g.cov_b[1]], [c.y_axis.z, c.z_axis.z]);
        assert!((g.opacity - sigmoid(0.4)).abs() < 1e-7);
        let drawable: Vec<f32> = packed.gaussians.iter().map(|g| g.cov_b[2]).collect();
        assert_eq!(drawable, [1.0, 0.0, 0.0, 1.0], "zero quaternion and opacity < 1/255 are culled, +inf kept");
        assert_eq!(packed.gaussians[3].opacity, 1.0);
        assert_eq!(packed.sh.len(), 4 * 4 * 3);
        assert_eq!(&packed.sh[..6], &[0.7, 0.7, 0.7, 0.1, 0.2, 0.3]);
        assert_eq!(pack_cloud(&cloud, 0).sh.len(), 4 * 3, "degree capped: DC only");
    }

    #[test]
    fn the_sh_degree_drops_until_the_coefficients_fit_the_binding() {
        // 192, 108, 48 and 12 bytes per Gaussian at degrees 3, 2, 1, 0.
        assert_eq!(sh_degree_that_fits(1000, 3, 192_000), 3);
        assert_eq!(sh_degree_that_fits(1000, 3, 191_999), 2);
        assert_eq!(sh_degree_that_fits(1000, 3, 50_000), 1);
        assert_eq!(sh_degree_that_fits(1000, 3, 12_000), 0);
        assert_eq!(sh_degree_that_fits(1000, 1, 1 << 30), 1, "never above the cloud's degree");
    }
}
