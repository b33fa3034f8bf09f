//! Niantic `.spz` (placeholder, being written).
use super::{DecodeError, Decoded, SplatFormat};
/// True when the bytes start with the gzip magic or `NGSP`.
pub fn has_spz_magic(_bytes: &[u8]) -> bool {
    false
}
/// Decodes an `.spz` file.
pub fn decode(_bytes: &[u8]) -> Result<Decoded, DecodeError> {
    Err(DecodeError::new(SplatFormat::Spz, "not implemented yet"))
}
