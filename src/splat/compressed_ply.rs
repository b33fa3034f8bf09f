//! PlayCanvas compressed PLY (placeholder, being written).
use super::{DecodeError, Decoded, SplatFormat};
/// True when a PLY header declares the compressed layout.
pub fn looks_compressed(_bytes: &[u8]) -> bool {
    false
}
/// Decodes a compressed PLY.
pub fn decode(_bytes: &[u8]) -> Result<Decoded, DecodeError> {
    Err(DecodeError::new(SplatFormat::CompressedPly, "not implemented yet"))
}
