//! PLY header parsing (Turk 1994, "The PLY Polygon File Format"), shared by the INRIA and
//! the PlayCanvas compressed readers.
//!
//! The header is ASCII lines from `ply` to `end_header`. Nothing is allocated from the
//! element counts it declares: [`PlyHeader::binary_layout`] checks every count against
//! the bytes actually present (with checked arithmetic) before a reader reserves memory.

use std::ops::Range;

use crate::splat::{DecodeError, SplatFormat};

/// Headers longer than this are rejected: a real Gaussian PLY header is ~2 KiB (62
/// properties); 1 MiB leaves room for long comments while bounding the scan of a file
/// that merely starts with `ply`.
pub const MAX_HEADER_BYTES: usize = 1 << 20;

/// How the body is encoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PlyEncoding {
    /// Whitespace-separated decimal text, one row per line.
    Ascii,
    /// Packed binary, little-endian.
    BinaryLittleEndian,
    /// Packed binary, big-endian.
    BinaryBigEndian,
}

impl PlyEncoding {
    /// The name used on the `format` line.
    pub fn keyword(self) -> &'static str {
        match self {
            Self::Ascii => "ascii",
            Self::BinaryLittleEndian => "binary_little_endian",
            Self::BinaryBigEndian => "binary_big_endian",
        }
    }
}

/// A PLY scalar type.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ScalarType {
    /// `char` / `int8`.
    I8,
    /// `uchar` / `uint8`.
    U8,
    /// `short` / `int16`.
    I16,
    /// `ushort` / `uint16`.
    U16,
    /// `int` / `int32`.
    I32,
    /// `uint` / `uint32`.
    U32,
    /// `float` / `float32`.
    F32,
    /// `double` / `float64`.
    F64,
}

impl ScalarType {
    /// Parses a type keyword (both the classic and the sized spellings).
    pub fn parse(word: &str) -> Option<Self> {
        Some(match word {
            "char" | "int8" => Self::I8,
            "uchar" | "uint8" => Self::U8,
            "short" | "int16" => Self::I16,
            "ushort" | "uint16" => Self::U16,
            "int" | "int32" => Self::I32,
            "uint" | "uint32" => Self::U32,
            "float" | "float32" => Self::F32,
            "double" | "float64" => Self::F64,
            _ => return None,
        })
    }

    /// Size in bytes in a binary body.
    pub fn size(self) -> usize {
        match self {
            Self::I8 | Self::U8 => 1,
            Self::I16 | Self::U16 => 2,
            Self::I32 | Self::U32 | Self::F32 => 4,
            Self::F64 => 8,
        }
    }

    /// The classic keyword.
    pub fn keyword(self) -> &'static str {
        match self {
            Self::I8 => "char",
            Self::U8 => "uchar",
            Self::I16 => "short",
            Self::U16 => "ushort",
            Self::I32 => "int",
            Self::U32 => "uint",
            Self::F32 => "float",
            Self::F64 => "double",
        }
    }

    /// True for `float` and `double`.
    pub fn is_float(self) -> bool {
        matches!(self, Self::F32 | Self::F64)
    }
}

/// One property of an element.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PlyProperty {
    /// Property name.
    pub name: String,
    /// Value type (the item type for a list).
    pub ty: ScalarType,
    /// For a list property, the type of its length prefix.
    pub list_count: Option<ScalarType>,
}

/// One element (a table of rows).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PlyElement {
    /// Element name (`vertex`, `chunk`, `sh`, `face`, ...).
    pub name: String,
    /// Declared row count (untrusted until checked against the body).
    pub count: u64,
    /// Properties in file order.
    pub properties: Vec<PlyProperty>,
}

impl PlyElement {
    /// Bytes per row in a binary body, or `None` when a list property makes rows variable.
    pub fn row_size(&self) -> Option<usize> {
        self.properties.iter().map(|p| p.list_count.is_none().then_some(p.ty.size())).sum()
    }

    /// Index of a property by name.
    pub fn property_index(&self, name: &str) -> Option<usize> {
        self.properties.iter().position(|p| p.name == name)
    }

    /// Byte offset of a (non-list) property inside a binary row, with its type.
    pub fn binary_offset(&self, name: &str) -> Option<(usize, ScalarType)> {
        let mut off = 0;
        for p in &self.properties {
            if p.name == name {
                return p.list_count.is_none().then_some((off, p.ty));
            }
            off += p.ty.size();
        }
        None
    }
}

/// A parsed header.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PlyHeader {
    /// Body encoding.
    pub encoding: PlyEncoding,
    /// Elements in file order.
    pub elements: Vec<PlyElement>,
    /// Byte offset of the body (just after `end_header` and its newline).
    pub body_offset: usize,
}

impl PlyHeader {
    /// The element with this name.
    pub fn element(&self, name: &str) -> Option<&PlyElement> {
        self.elements.iter().find(|e| e.name == name)
    }

    /// Byte range of each element's rows in a binary body of a `file_len`-byte file,
    /// checking that every declared count fits in the bytes present. Elements after the
    /// last one needed (`upto`, inclusive) may use list properties and are not checked.
    pub fn binary_layout(
        &self,
        file_len: usize,
        upto: usize,
        format: SplatFormat,
    ) -> Result<Vec<Range<usize>>, DecodeError> {
        let mut ranges = Vec::with_capacity(upto + 1);
        let mut offset = self.body_offset;
        for e in self.elements.iter().take(upto + 1) {
            let row = e.row_size().ok_or_else(|| {
                DecodeError::field(format, &e.name, "element has a list property, which this reader does not support")
            })?;
            let len = usize::try_from(e.count)
                .ok()
                .and_then(|n| n.checked_mul(row))
                .filter(|&l| offset.checked_add(l).is_some_and(|end| end <= file_len))
                .ok_or_else(|| {
                    let available = file_len.saturating_sub(offset);
                    DecodeError::field(
                        format,
                        format!("element {}", e.name),
                        format!(
                            "header declares {} rows of {row} bytes but only {available} bytes remain in the file (truncated body or lying header)",
                            e.count
                        ),
                    )
                })?;
            ranges.push(offset..offset + len);
            offset += len;
        }
        Ok(ranges)
    }
}

/// Parses the header of a PLY file.
pub fn parse_header(bytes: &[u8], format: SplatFormat) -> Result<PlyHeader, DecodeError> {
    let err = |msg: String| DecodeError::field(format, "header", msg);
    if !bytes.starts_with(b"ply\n") && !bytes.starts_with(b"ply\r\n") {
        return Err(DecodeError::new(format, "not a PLY file (it does not start with `ply`)"));
    }
    let scan = &bytes[..bytes.len().min(MAX_HEADER_BYTES)];
    let end = find_end_header(scan).ok_or_else(|| {
        if bytes.len() > MAX_HEADER_BYTES {
            err(format!("no `end_header` line within the first {MAX_HEADER_BYTES} bytes"))
        } else {
            err("truncated: the file ends before `end_header`".into())
        }
    })?;
    let text = std::str::from_utf8(&bytes[..end.0]).map_err(|_| err("header is not ASCII text".into()))?;

    let mut encoding = None;
    let mut elements: Vec<PlyElement> = Vec::new();
    for (no, raw) in text.lines().enumerate().skip(1) {
        let line_no = no + 1;
        let mut words = raw.split_ascii_whitespace();
        match words.next() {
            None | Some("comment") | Some("obj_info") => {}
            Some("format") => {
                let kind = words.next().unwrap_or("");
                let version = words.next().unwrap_or("");
                encoding = Some(match kind {
                    "ascii" => PlyEncoding::Ascii,
                    "binary_little_endian" => PlyEncoding::BinaryLittleEndian,
                    "binary_big_endian" => PlyEncoding::BinaryBigEndian,
                    other => return Err(err(format!("line {line_no}: unknown format `{other}`"))),
                });
                if version != "1.0" {
                    return Err(err(format!("line {line_no}: unsupported PLY version `{version}` (expected 1.0)")));
                }
            }
            Some("element") => {
                let name = words.next().ok_or_else(|| err(format!("line {line_no}: element without a name")))?;
                let count = words
                    .next()
                    .and_then(|c| c.parse::<u64>().ok())
                    .ok_or_else(|| err(format!("line {line_no}: element `{name}` has no valid row count")))?;
                elements.push(PlyElement { name: name.to_string(), count, properties: Vec::new() });
            }
            Some("property") => {
                let element =
                    elements.last_mut().ok_or_else(|| err(format!("line {line_no}: property before any element")))?;
                let first = words.next().unwrap_or("");
                let prop = if first == "list" {
                    let ct = words.next().unwrap_or("");
                    let it = words.next().unwrap_or("");
                    let name = words.next().unwrap_or("");
                    let count_ty = ScalarType::parse(ct)
                        .ok_or_else(|| err(format!("line {line_no}: list `{name}` has unknown count type `{ct}`")))?;
                    let ty = ScalarType::parse(it)
                        .ok_or_else(|| err(format!("line {line_no}: list `{name}` has unknown item type `{it}`")))?;
                    PlyProperty { name: name.to_string(), ty, list_count: Some(count_ty) }
                } else {
                    let name = words.next().unwrap_or("");
                    let ty = ScalarType::parse(first)
                        .ok_or_else(|| err(format!("line {line_no}: property `{name}` has unknown type `{first}`")))?;
                    PlyProperty { name: name.to_string(), ty, list_count: None }
                };
                if prop.name.is_empty() {
                    return Err(err(format!("line {line_no}: property without a name")));
                }
                if element.properties.iter().any(|p| p.name == prop.name) {
                    return Err(err(format!("line {line_no}: property `{}` declared twice", prop.name)));
                }
                element.properties.push(prop);
            }
            Some(other) => return Err(err(format!("line {line_no}: unknown header keyword `{other}`"))),
        }
    }
    let encoding = encoding.ok_or_else(|| err("no `format` line".into()))?;
    Ok(PlyHeader { encoding, elements, body_offset: end.1 })
}

/// Finds the `end_header` line: returns (end of header text, start of body).
fn find_end_header(scan: &[u8]) -> Option<(usize, usize)> {
    const KEY: &[u8] = b"end_header";
    let mut from = 0;
    while let Some(pos) = scan[from..].windows(KEY.len()).position(|w| w == KEY) {
        let start = from + pos;
        let at_line_start = start > 0 && scan[start - 1] == b'\n';
        let rest = &scan[start + KEY.len()..];
        let body = if rest.starts_with(b"\r\n") {
            Some(start + KEY.len() + 2)
        } else if rest.starts_with(b"\n") {
            Some(start + KEY.len() + 1)
        } else {
            None
        };
        if let (true, Some(body)) = (at_line_start, body) {
            return Some((start, body));
        }
        from = start + 1;
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_elements_properties_and_body_offset() {
        let h = b"ply\nformat binary_big_endian 1.0\ncomment hi\nelement vertex 3\nproperty float x\nproperty double y\nelement face 1\nproperty list uchar int vertex_indices\nend_header\nBODY";
        let hdr = parse_header(h, SplatFormat::InriaPly).unwrap();
        assert_eq!(hdr.encoding, PlyEncoding::BinaryBigEndian);
        assert_eq!(hdr.elements.len(), 2);
        assert_eq!(hdr.elements[0].row_size(), Some(12));
        assert_eq!(hdr.elements[1].row_size(), None);
        assert_eq!(&h[hdr.body_offset..], b"BODY");
        assert_eq!(hdr.elements[0].binary_offset("y"), Some((4, ScalarType::F64)));
    }

    #[test]
    fn layout_rejects_counts_the_file_cannot_hold() {
        let mut h = b"ply\nformat binary_little_endian 1.0\nelement vertex 18446744073709551615\nproperty float x\nend_header\n".to_vec();
        h.extend_from_slice(&[0; 8]);
        let hdr = parse_header(&h, SplatFormat::InriaPly).unwrap();
        let e = hdr.binary_layout(h.len(), 0, SplatFormat::InriaPly).unwrap_err();
        assert!(e.to_string().contains("only 8 bytes remain"), "{e}");
    }

    #[test]
    fn missing_end_header_and_bad_keywords_are_reported() {
        let e = parse_header(b"ply\nformat ascii 1.0\nelement vertex 1\n", SplatFormat::InriaPly).unwrap_err();
        assert!(e.to_string().contains("ends before `end_header`"), "{e}");
        let e = parse_header(
            b"ply\nformat ascii 1.0\nelement vertex 1\nproperty quad x\nend_header\n",
            SplatFormat::InriaPly,
        )
        .unwrap_err();
        assert!(e.to_string().contains("line 4") && e.to_string().contains("`quad`"), "{e}");
    }
}
