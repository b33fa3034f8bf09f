//! `WIDTHxHEIGHT` image sizes — the `--size` of the CLI and of the examples, parsed once.

/// The largest image side `--size` accepts: 8192 pixels (the CPU rasteriser holds ~16 bytes
/// per pixel, ~1 GiB at 8192²).
pub const MAX_SIZE_SIDE: u32 = 8192;

/// Why a `--size` value was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ImageSizeError {
    /// Not two numbers joined by `x`.
    #[error("--size {0}: expected WIDTHxHEIGHT, e.g. 720x480")]
    Shape(String),
    /// A side is not a whole number.
    #[error("--size {0}: {1} is not a number")]
    NotANumber(String, &'static str),
    /// A side is 0 or above [`MAX_SIZE_SIDE`].
    #[error("--size {0}: each side must be between 1 and {MAX_SIZE_SIDE} pixels")]
    OutOfRange(String),
}

/// Parses `WIDTHxHEIGHT` (or `WIDTHXHEIGHT`), each side in `1..=MAX_SIZE_SIDE`.
pub fn parse_image_size(text: &str) -> Result<(u32, u32), ImageSizeError> {
    let (w, h) = text.split_once(['x', 'X']).ok_or_else(|| ImageSizeError::Shape(text.to_owned()))?;
    let side = |s: &str, which| s.trim().parse::<u32>().map_err(|_| ImageSizeError::NotANumber(text.to_owned(), which));
    let (w, h) = (side(w, "width")?, side(h, "height")?);
    if w == 0 || h == 0 || w > MAX_SIZE_SIDE || h > MAX_SIZE_SIDE {
        return Err(ImageSizeError::OutOfRange(text.to_owned()));
    }
    Ok((w, h))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes_parse_and_bad_ones_say_why() {
        assert_eq!(parse_image_size("720x480"), Ok((720, 480)));
        assert_eq!(parse_image_size(" 64X48 "), Ok((64, 48)));
        assert_eq!(parse_image_size("720"), Err(ImageSizeError::Shape("720".into())));
        assert_eq!(parse_image_size("ax4"), Err(ImageSizeError::NotANumber("ax4".into(), "width")));
        assert_eq!(parse_image_size("0x4"), Err(ImageSizeError::OutOfRange("0x4".into())));
        assert_eq!(parse_image_size("8193x8"), Err(ImageSizeError::OutOfRange("8193x8".into())));
        assert_eq!(parse_image_size("8192x8192"), Ok((8192, 8192)));
    }
}
