//! A small, checked reader of NumPy `.npy` files (the export's text embeddings, the test
//! references).
//!
//! Format (numpy `lib/format.py`): the magic `\x93NUMPY`, a major/minor version byte pair,
//! the header length (u16 little-endian in 1.0, u32 in 2.0 and 3.0), an ASCII (3.0: UTF-8)
//! Python dict literal `{'descr': '<f4', 'fortran_order': False, 'shape': (226, 4096), }`
//! padded with spaces to a multiple of 64 bytes, then the raw array.
//!
//! Taken: little-endian `f4`, `f8` and `i8` (`<`, or `|`/`=` on a little-endian host), C order.
//! Nothing is allocated from the header's word: the element count is a checked product of
//! the shape, and it must account for exactly the bytes the file holds after the header.

use std::path::Path;

use super::VideoSdsError;

/// The magic string every `.npy` file starts with.
const MAGIC: &[u8; 6] = b"\x93NUMPY";
/// The longest header accepted (numpy writes ≤ a few hundred bytes; 1 MiB is generous and
/// keeps a hostile length from mattering).
const MAX_HEADER_BYTES: usize = 1 << 20;

/// The elements of an array.
#[derive(Debug, Clone, PartialEq)]
pub enum NpyData {
    /// `<f4`.
    F32(Vec<f32>),
    /// `<f8`.
    F64(Vec<f64>),
    /// `<i8`.
    I64(Vec<i64>),
}

/// An array read from a `.npy` file: its shape and its elements in C order.
#[derive(Debug, Clone, PartialEq)]
pub struct NpyArray {
    /// The shape (empty for a scalar).
    pub shape: Vec<usize>,
    /// The elements.
    pub data: NpyData,
}

impl NpyArray {
    /// The number of elements.
    pub fn len(&self) -> usize {
        match &self.data {
            NpyData::F32(v) => v.len(),
            NpyData::F64(v) => v.len(),
            NpyData::I64(v) => v.len(),
        }
    }

    /// Whether it has no elements.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The numpy `descr` of the elements.
    pub fn dtype(&self) -> &'static str {
        match &self.data {
            NpyData::F32(_) => "<f4",
            NpyData::F64(_) => "<f8",
            NpyData::I64(_) => "<i8",
        }
    }

    /// The elements if they are `f32`.
    pub fn into_f32(self) -> Option<Vec<f32>> {
        match self.data {
            NpyData::F32(v) => Some(v),
            _ => None,
        }
    }
}

/// Reads a `.npy` file (see the module notes).
pub fn read_npy(path: &Path) -> Result<NpyArray, VideoSdsError> {
    let bytes = std::fs::read(path).map_err(|source| VideoSdsError::Io {
        path: path.to_path_buf(),
        action: "cannot read",
        source,
    })?;
    parse_npy(&bytes).map_err(|reason| VideoSdsError::Npy { path: path.to_path_buf(), reason })
}

/// Parses the bytes of a `.npy` file; `Err` says what is wrong.
pub fn parse_npy(bytes: &[u8]) -> Result<NpyArray, String> {
    if bytes.len() < 10 || &bytes[..6] != MAGIC {
        return Err("no \\x93NUMPY magic at the start".into());
    }
    let (major, minor) = (bytes[6], bytes[7]);
    let (len, start) = match major {
        1 => (usize::from(u16::from_le_bytes([bytes[8], bytes[9]])), 10),
        2 | 3 => {
            let b = bytes.get(8..12).ok_or("the header length is cut off")?;
            (u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as usize, 12)
        }
        _ => return Err(format!("format version {major}.{minor}: expected 1.0, 2.0 or 3.0")),
    };
    if len > MAX_HEADER_BYTES {
        return Err(format!("a header of {len} bytes (at most {MAX_HEADER_BYTES} taken)"));
    }
    let header = bytes
        .get(start..start + len)
        .ok_or_else(|| format!("the header says {len} bytes, the file ends after {}", bytes.len() - start))?;
    let header = std::str::from_utf8(header).map_err(|_| "the header is not text".to_string())?;
    let descr = dict_value(header, "descr")?;
    let fortran = dict_value(header, "fortran_order")?;
    let shape = parse_shape(dict_value(header, "shape")?)?;
    let descr = descr.trim_matches(|c| c == '\'' || c == '"');
    let little = cfg!(target_endian = "little");
    let kind = match descr {
        "<f4" => 0,
        "<f8" => 1,
        "<i8" => 2,
        "=f4" | "|f4" if little => 0,
        "=f8" | "|f8" if little => 1,
        "=i8" | "|i8" if little => 2,
        other => {
            return Err(format!("dtype {other}: expected little-endian float32 (<f4), float64 (<f8) or int64 (<i8)"));
        }
    };
    match fortran {
        "False" => {}
        "True" => return Err("Fortran (column-major) order: expected C order".into()),
        other => return Err(format!("fortran_order {other}: expected False")),
    }
    let count = shape
        .iter()
        .try_fold(1usize, |acc, &d| acc.checked_mul(d))
        .ok_or_else(|| format!("shape {shape:?} has more elements than fit in memory"))?;
    let body = &bytes[start + len..];
    let item = if kind == 0 { 4 } else { 8 };
    let expected =
        count.checked_mul(item).ok_or_else(|| format!("shape {shape:?} has more bytes than fit in memory"))?;
    if body.len() != expected {
        return Err(format!(
            "shape {shape:?} of {descr} needs {expected} data bytes, the file has {} (truncated or padded)",
            body.len()
        ));
    }
    let data = match kind {
        0 => NpyData::F32(body.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect()),
        1 => NpyData::F64(body.chunks_exact(8).map(|c| f64::from_le_bytes(le8(c))).collect()),
        _ => NpyData::I64(body.chunks_exact(8).map(|c| i64::from_le_bytes(le8(c))).collect()),
    };
    Ok(NpyArray { shape, data })
}

/// An 8-byte chunk as an array.
fn le8(c: &[u8]) -> [u8; 8] {
    let mut b = [0; 8];
    b.copy_from_slice(c);
    b
}

/// The text of the value of `key` in the header dict (up to the next top-level comma).
fn dict_value<'h>(header: &'h str, key: &str) -> Result<&'h str, String> {
    let quoted = [format!("'{key}'"), format!("\"{key}\"")];
    let at = quoted
        .iter()
        .find_map(|q| header.find(q.as_str()).map(|i| i + q.len()))
        .ok_or_else(|| format!("the header has no '{key}'"))?;
    let rest = header[at..].trim_start();
    let rest = rest.strip_prefix(':').ok_or_else(|| format!("the header's '{key}' has no value"))?.trim_start();
    let mut depth = 0i32;
    for (i, c) in rest.char_indices() {
        match c {
            '(' | '[' => depth += 1,
            ')' | ']' => depth -= 1,
            ',' | '}' if depth == 0 => return Ok(rest[..i].trim()),
            _ => {}
        }
    }
    Err(format!("the header's '{key}' is not terminated"))
}

/// `(226, 4096)`, `(5,)` or `()`.
fn parse_shape(text: &str) -> Result<Vec<usize>, String> {
    let inner = text
        .strip_prefix('(')
        .and_then(|t| t.strip_suffix(')'))
        .ok_or_else(|| format!("shape {text}: expected a tuple"))?;
    inner
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| s.trim_end_matches('L').parse::<usize>().map_err(|_| format!("shape {text}: {s} is not a dimension")))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn npy(header: &str, body: &[u8]) -> Vec<u8> {
        let mut h = header.to_owned();
        while !(10 + h.len() + 1).is_multiple_of(64) {
            h.push(' ');
        }
        h.push('\n');
        let mut out = MAGIC.to_vec();
        out.extend([1, 0]);
        out.extend((h.len() as u16).to_le_bytes());
        out.extend(h.as_bytes());
        out.extend(body);
        out
    }

    #[test]
    fn reads_f32_f64_and_i64() {
        let body: Vec<u8> = [1.5f32, -2.0, 3.25].iter().flat_map(|v| v.to_le_bytes()).collect();
        let a = parse_npy(&npy("{'descr': '<f4', 'fortran_order': False, 'shape': (3,), }", &body)).expect("f4");
        assert_eq!(a.shape, vec![3]);
        assert_eq!(a.data, NpyData::F32(vec![1.5, -2.0, 3.25]));
        let body: Vec<u8> = [0.1f64, 0.2].iter().flat_map(|v| v.to_le_bytes()).collect();
        let a = parse_npy(&npy("{'descr': '<f8', 'fortran_order': False, 'shape': (1, 2), }", &body)).expect("f8");
        assert_eq!((a.shape.clone(), a.data), (vec![1, 2], NpyData::F64(vec![0.1, 0.2])));
        let body: Vec<u8> = [-7i64].iter().flat_map(|v| v.to_le_bytes()).collect();
        let a = parse_npy(&npy("{'descr': '<i8', 'fortran_order': False, 'shape': (), }", &body)).expect("i8");
        assert_eq!((a.shape.len(), a.data), (0, NpyData::I64(vec![-7])));
    }

    #[test]
    fn refuses_truncation_huge_shapes_big_endian_and_fortran_order() {
        let body = [0u8; 8];
        let h = |s: &str| format!("{{'descr': '<f4', 'fortran_order': False, 'shape': {s}, }}");
        assert!(parse_npy(&npy(&h("(3,)"), &body)).unwrap_err().contains("needs 12 data bytes, the file has 8"));
        let huge = h("(4294967296, 4294967296, 16)");
        assert!(parse_npy(&npy(&huge, &body)).unwrap_err().contains("more elements than fit"));
        let be = "{'descr': '>f4', 'fortran_order': False, 'shape': (2,), }";
        assert!(parse_npy(&npy(be, &body)).unwrap_err().contains(">f4"));
        let f = "{'descr': '<f4', 'fortran_order': True, 'shape': (2,), }";
        assert!(parse_npy(&npy(f, &body)).unwrap_err().contains("Fortran"));
        assert!(parse_npy(b"PK\x03\x04 not numpy").unwrap_err().contains("magic"));
        let mut cut = npy(&h("(2,)"), &body);
        cut.truncate(20);
        assert!(parse_npy(&cut).unwrap_err().contains("the header says"));
    }
}
