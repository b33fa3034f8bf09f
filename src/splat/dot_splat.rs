//! antimatter15 `.splat` (placeholder, being written).
use super::{DecodeError, Decoded, GaussianCloud, SplatFormat};
/// True when the bytes plausibly are a `.splat` file.
pub fn looks_like_splat(_bytes: &[u8], _ext_is_splat: bool) -> bool {
    false
}
/// Decodes a `.splat` file.
pub fn decode(_bytes: &[u8]) -> Result<Decoded, DecodeError> {
    Err(DecodeError::new(SplatFormat::Splat, "not implemented yet"))
}
/// Encodes a cloud as `.splat`.
pub fn encode(_cloud: &GaussianCloud) -> Vec<u8> {
    Vec::new()
}
