//! Gaussian splat data and the file formats users have.
//!
//! | format | read | write | detected by |
//! |---|---|---|---|
//! | INRIA 3DGS PLY (ascii, binary LE/BE, float or double, SH 0–3) | ✓ | ✓ | `ply` magic |
//! | PlayCanvas compressed PLY (chunk + packed vertex [+ sh] elements) | ✓ | | `ply` magic + `element chunk` / `packed_*` |
//! | antimatter15 `.splat` (32 bytes per splat) | ✓ | ✓ | size multiple of 32 and plausible content (no magic) |
//! | Niantic `.spz` v2/v3 (gzip), v4 (zstd streams), raw | ✓ | | gzip magic / `NGSP` |
//!
//! **Non-finite policy.** A Gaussian with a NaN anywhere, ±∞ in its position, scale,
//! rotation or SH, or a zero quaternion, has no meaning; an opacity logit of ±∞ is kept (it
//! is a saturated opacity of 1 or 0, which trained files contain). By default ([`NonFinitePolicy::Reject`]) loading fails with an error naming
//! the first such Gaussian and field; [`NonFinitePolicy::Drop`] removes them and reports
//! how many; [`NonFinitePolicy::Keep`] keeps them verbatim (used by `info` to count them).

pub mod cloud;
pub mod compressed_ply;
pub mod dot_splat;
pub mod error;
pub mod packed;
pub mod ply;
pub mod sh;
pub mod spz;

use std::fmt;

use rayon::prelude::*;
use std::path::Path;

pub use cloud::{Aabb, CloudStats, GaussianCloud, Summary, logit, sigmoid};
pub use error::{DecodeError, SplatError};
pub use sh::{SH_C0, evaluate_sh, rgb_to_sh_dc, sh_dc_to_rgb};

/// A splat file format.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum SplatFormat {
    /// INRIA 3DGS PLY.
    InriaPly,
    /// PlayCanvas / SuperSplat compressed PLY.
    CompressedPly,
    /// antimatter15 `.splat`.
    Splat,
    /// Niantic `.spz`.
    Spz,
}

impl fmt::Display for SplatFormat {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Self::InriaPly => "INRIA PLY",
            Self::CompressedPly => "compressed PLY",
            Self::Splat => ".splat",
            Self::Spz => ".spz",
        })
    }
}

impl SplatFormat {
    /// The output format implied by a file extension (`ply`, `splat`), for writers.
    pub fn from_output_extension(path: &Path) -> Option<Self> {
        match path.extension()?.to_str()?.to_ascii_lowercase().as_str() {
            "ply" => Some(Self::InriaPly),
            "splat" => Some(Self::Splat),
            _ => None,
        }
    }
}

/// What to do with Gaussians that have a non-finite parameter or a zero quaternion.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum NonFinitePolicy {
    /// Fail, naming the first bad Gaussian and field.
    #[default]
    Reject,
    /// Remove them (the count is reported in [`LoadedCloud::dropped`]).
    Drop,
    /// Keep them as they are.
    Keep,
}

/// Options for the readers.
#[derive(Debug, Clone, Copy, Default)]
pub struct LoadOptions {
    /// Non-finite / zero-quaternion policy.
    pub non_finite: NonFinitePolicy,
}

/// The result of a format decoder, before the non-finite policy is applied.
#[derive(Debug, Clone)]
pub struct Decoded {
    /// The Gaussians.
    pub cloud: GaussianCloud,
    /// Format details for `info` (encoding, version, compression).
    pub detail: String,
}

/// A loaded cloud with what was learnt about its file.
#[derive(Debug, Clone)]
pub struct LoadedCloud {
    /// The Gaussians.
    pub cloud: GaussianCloud,
    /// The detected format.
    pub format: SplatFormat,
    /// Format details (encoding, version, compression).
    pub detail: String,
    /// Gaussians removed by [`NonFinitePolicy::Drop`].
    pub dropped: usize,
}

/// Recognises the format from the content; the extension only breaks the tie for `.splat`,
/// which has no magic number.
pub fn detect_format(bytes: &[u8], extension: Option<&str>) -> Option<SplatFormat> {
    if bytes.starts_with(b"ply") {
        return Some(if compressed_ply::looks_compressed(bytes) {
            SplatFormat::CompressedPly
        } else {
            SplatFormat::InriaPly
        });
    }
    if spz::has_spz_magic(bytes) {
        return Some(SplatFormat::Spz);
    }
    let ext_is_splat = extension.is_some_and(|e| e.eq_ignore_ascii_case("splat"));
    if dot_splat::looks_like_splat(bytes, ext_is_splat) {
        return Some(SplatFormat::Splat);
    }
    None
}

/// Decodes a file's bytes in whatever supported format they are.
pub fn decode_bytes(
    bytes: &[u8],
    extension: Option<&str>,
    options: LoadOptions,
) -> Result<LoadedCloud, DecodeOrUnknown> {
    let format = detect_format(bytes, extension).ok_or_else(|| DecodeOrUnknown::Unknown(describe_unknown(bytes)))?;
    let decoded = match format {
        SplatFormat::InriaPly => ply::decode(bytes),
        SplatFormat::CompressedPly => compressed_ply::decode(bytes),
        SplatFormat::Splat => dot_splat::decode(bytes),
        SplatFormat::Spz => spz::decode(bytes),
    }
    .map_err(DecodeOrUnknown::Decode)?;
    let (cloud, dropped) =
        apply_non_finite_policy(decoded.cloud, format, options.non_finite).map_err(DecodeOrUnknown::Decode)?;
    Ok(LoadedCloud { cloud, format, detail: decoded.detail, dropped })
}

/// Why [`decode_bytes`] failed.
#[derive(Debug, Clone, PartialEq)]
pub enum DecodeOrUnknown {
    /// The format was recognised but the content is invalid.
    Decode(DecodeError),
    /// No format matched; what the bytes look like instead.
    Unknown(String),
}

fn describe_unknown(bytes: &[u8]) -> String {
    if bytes.is_empty() {
        return "the file is empty".into();
    }
    let head: String = bytes.iter().take(8).map(|b| format!("{b:02x}")).collect::<Vec<_>>().join(" ");
    format!("{} bytes starting with {head}", bytes.len())
}

/// Checks, before a decoder allocates, that `count` Gaussians of `sh_degree` fit in the
/// memory limit ([`crate::limits`]): the cloud ([`GaussianCloud::bytes_for`]) plus
/// `transient_per_gaussian` bytes a decoder holds beside it (an SPZ's decompressed streams).
pub(crate) fn plan_cloud(
    format: SplatFormat,
    sh_degree: u8,
    count: usize,
    transient_per_gaussian: u64,
) -> Result<(), DecodeError> {
    use crate::limits::{check, grouped, memory_limit};
    let estimate = GaussianCloud::bytes_for(sh_degree, count)
        .saturating_add((count as u64).saturating_mul(transient_per_gaussian));
    check(|| format!("{} Gaussians of SH degree {sh_degree}", grouped(count as u64)), estimate, memory_limit())
        .map_err(|e| DecodeError::field(format, "count", e.to_string()))
}

/// Reads and decodes a splat file of any supported format.
pub fn read_splat_file(path: impl AsRef<Path>, options: LoadOptions) -> Result<LoadedCloud, SplatError> {
    let path = path.as_ref();
    let bytes =
        std::fs::read(path).map_err(|source| SplatError::Io { path: path.into(), action: "cannot read", source })?;
    let ext = path.extension().and_then(|e| e.to_str());
    decode_bytes(&bytes, ext, options).map_err(|e| match e {
        DecodeOrUnknown::Decode(source) => SplatError::decode(path, source),
        DecodeOrUnknown::Unknown(detail) => SplatError::UnknownFormat { path: path.into(), detail },
    })
}

/// Encodes a cloud in a writable format (INRIA PLY or `.splat`).
pub fn encode(cloud: &GaussianCloud, format: SplatFormat) -> Result<Vec<u8>, String> {
    match format {
        SplatFormat::InriaPly => Ok(ply::encode_binary(cloud)),
        SplatFormat::Splat => Ok(dot_splat::encode(cloud)),
        other => Err(format!("writing {other} is not supported (write .ply or .splat)")),
    }
}

/// Writes a cloud atomically: encoded in memory, written to a temporary file beside
/// `path`, then renamed, so a failure never leaves a partial output.
pub fn write_splat_file(path: impl AsRef<Path>, cloud: &GaussianCloud, format: SplatFormat) -> Result<(), SplatError> {
    let path = path.as_ref();
    let bytes =
        encode(cloud, format).map_err(|problem| SplatError::Unwritable { path: path.into(), format, problem })?;
    write_atomically(path, &bytes).map_err(|source| SplatError::Io {
        path: path.into(),
        action: "cannot write",
        source,
    })
}

/// Writes `bytes` to `path` through a temporary file in the same directory and a rename.
pub fn write_atomically(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    use std::io::Write;
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    let mut tmp = tempfile::NamedTempFile::new_in(dir)?;
    tmp.write_all(bytes)?;
    tmp.as_file().sync_all()?;
    tmp.persist(path).map_err(|e| e.error)?;
    Ok(())
}

/// Applies the non-finite policy; returns the cloud and how many Gaussians were dropped.
pub fn apply_non_finite_policy(
    mut cloud: GaussianCloud,
    format: SplatFormat,
    policy: NonFinitePolicy,
) -> Result<(GaussianCloud, usize), DecodeError> {
    if policy == NonFinitePolicy::Keep {
        return Ok((cloud, 0));
    }
    let bad = |c: &GaussianCloud, i: usize| !c.is_usable_at(i);
    let first_bad = (0..cloud.len()).into_par_iter().find_first(|&i| bad(&cloud, i));
    let Some(first) = first_bad else { return Ok((cloud, 0)) };
    match policy {
        NonFinitePolicy::Reject => Err(describe_bad_gaussian(&cloud, first, format)),
        _ => {
            let before = cloud.len();
            let keep: Vec<bool> = (0..before).map(|i| !bad(&cloud, i)).collect();
            cloud.retain_indices(|i| keep[i]);
            let dropped = before - cloud.len();
            Ok((cloud, dropped))
        }
    }
}

fn describe_bad_gaussian(c: &GaussianCloud, i: usize, format: SplatFormat) -> DecodeError {
    let field = if !c.positions[i].is_finite() {
        "position"
    } else if !c.log_scales[i].is_finite() {
        "scale"
    } else if !c.rotations[i].is_finite() {
        "rotation"
    } else if c.opacity_logits[i].is_nan() {
        "opacity"
    } else if !c.sh_dc[i].is_finite() {
        "f_dc"
    } else if !c.rest(i).iter().all(|v| v.is_finite()) {
        "f_rest"
    } else {
        return DecodeError::field(
            format,
            "rotation",
            format!(
                "Gaussian {i} has a zero quaternion (no rotation); load with the drop policy to skip such Gaussians"
            ),
        );
    };
    DecodeError::field(
        format,
        field,
        format!("Gaussian {i} has a non-finite value (NaN or Inf); load with the drop policy to skip such Gaussians"),
    )
}
