//! Content hashing shared by every stage: FNV-1a 64 (Fowler–Noll–Vo, IETF
//! draft-eastlake-fnv) — the `.wtraj` record checksum, the mesh cache key, and the content
//! hashes a baked effect records of the scene and the run it was trained on.
//!
//! FNV-1a is not cryptographic: it detects corruption and mix-ups (another file, another
//! scene), not tampering.

use crate::splat::GaussianCloud;

/// FNV-1a 64 offset basis.
pub const FNV_OFFSET: u64 = 0xcbf2_9ce4_8422_2325;
/// FNV-1a 64 prime.
const FNV_PRIME: u64 = 0x0000_0100_0000_01b3;

/// FNV-1a 64 of `bytes`, continuing from `state` (start from [`FNV_OFFSET`]).
pub fn fnv1a64_update(mut state: u64, bytes: &[u8]) -> u64 {
    for &b in bytes {
        state ^= u64::from(b);
        state = state.wrapping_mul(FNV_PRIME);
    }
    state
}

/// FNV-1a 64 of `bytes`.
pub fn fnv1a64(bytes: &[u8]) -> u64 {
    fnv1a64_update(FNV_OFFSET, bytes)
}

/// Hash of a cloud's content: its SH degree, count and every stored parameter's bits, in
/// array order. Two clouds hash equal exactly when they hold the same Gaussians in the same
/// order (up to FNV collisions), whatever file format they came from.
pub fn cloud_hash(cloud: &GaussianCloud) -> u64 {
    let mut h = fnv1a64_update(FNV_OFFSET, &[cloud.sh_degree]);
    h = fnv1a64_update(h, &(cloud.len() as u64).to_le_bytes());
    h = fnv1a64_update(h, bytemuck::cast_slice(&cloud.positions));
    h = fnv1a64_update(h, bytemuck::cast_slice(&cloud.log_scales));
    let rotations: Vec<[f32; 4]> = cloud.rotations.iter().map(|q| q.to_array()).collect();
    h = fnv1a64_update(h, bytemuck::cast_slice(&rotations));
    h = fnv1a64_update(h, bytemuck::cast_slice(&cloud.opacity_logits));
    h = fnv1a64_update(h, bytemuck::cast_slice(&cloud.sh_dc));
    fnv1a64_update(h, bytemuck::cast_slice(&cloud.sh_rest))
}

/// A hash as the 16 lower-case hex digits that files and messages show.
pub fn hex(hash: u64) -> String {
    format!("{hash:016x}")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fnv1a64_matches_published_vectors() {
        assert_eq!(fnv1a64(b""), 0xcbf2_9ce4_8422_2325);
        assert_eq!(fnv1a64(b"a"), 0xaf63_dc4c_8601_ec8c);
        assert_eq!(fnv1a64(b"foobar"), 0x8594_4171_f739_67e8);
    }

    #[test]
    fn cloud_hash_changes_with_any_parameter() {
        let mut c = GaussianCloud::with_degree(1);
        let rest = [glam::Vec3::ZERO; 3];
        c.push(glam::Vec3::ONE, glam::Vec3::ZERO, glam::Quat::IDENTITY, 0.5, glam::Vec3::ZERO, &rest);
        let h = cloud_hash(&c);
        assert_eq!(h, cloud_hash(&c.clone()));
        let mut d = c.clone();
        d.sh_rest[2].y = 1e-6;
        assert_ne!(h, cloud_hash(&d));
        let mut e = c.clone();
        e.opacity_logits[0] = 0.25;
        assert_ne!(h, cloud_hash(&e));
    }
}
