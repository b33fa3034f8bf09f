//! INRIA PLY (placeholder, being written).
use super::{DecodeError, Decoded, GaussianCloud, SplatFormat};
/// Decodes an INRIA PLY.
pub fn decode(_bytes: &[u8]) -> Result<Decoded, DecodeError> {
    Err(DecodeError::new(SplatFormat::InriaPly, "not implemented yet"))
}
/// Encodes a cloud as binary little-endian INRIA PLY.
pub fn encode_binary(_cloud: &GaussianCloud) -> Vec<u8> {
    Vec::new()
}
