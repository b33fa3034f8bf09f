//! Structured mutation of real files (no coverage-guided fuzzer runs on the stable
//! toolchain): each mutant applies one to four edits chosen from bit flips, special byte
//! values, truncation, lying 32- and 64-bit counts and special floats at random offsets,
//! number tokens (header counts, RON and JSON values) replaced by huge, negative or
//! non-finite ones, deleted, duplicated and spliced ranges, and inserted unknown keys.

use bevy_splat_weather::rng::SplitMix64;

/// Values a lying count takes.
const COUNTS: [u32; 8] = [0, 1, 255, 65_536, 1 << 24, 1 << 30, 0x7fff_ffff, u32::MAX];
/// Numbers written over a number token.
const NUMBERS: [&str; 12] = [
    "0",
    "-1",
    "4294967295",
    "4294967296",
    "18446744073709551616",
    "99999999999999999999999",
    "1e39",
    "-1e39",
    "NaN",
    "inf",
    "1e-45",
    "0.5",
];
/// Text inserted at a random point of a text format.
const INSERTS: [&str; 6] = ["unknown_key: 1, ", "\"unknown\": 1, ", "(", "]", "\n", "\0"];

fn below(rng: &mut SplitMix64, n: usize) -> usize {
    if n == 0 { 0 } else { (rng.next_u64() % n as u64) as usize }
}

/// The byte ranges of ASCII number tokens in `bytes` (digits, with a sign, point or
/// exponent), in the first `limit` bytes.
fn number_tokens(bytes: &[u8], limit: usize) -> Vec<(usize, usize)> {
    let mut out = Vec::new();
    let end = bytes.len().min(limit);
    let mut i = 0;
    while i < end {
        if bytes[i].is_ascii_digit() {
            let start = if i > 0 && bytes[i - 1] == b'-' { i - 1 } else { i };
            let mut j = i;
            while j < end && (bytes[j].is_ascii_digit() || matches!(bytes[j], b'.' | b'e' | b'E')) {
                j += 1;
            }
            out.push((start, j));
            i = j;
        } else {
            i += 1;
        }
    }
    out
}

/// One edit of `b`; `text` formats get token edits more often and `header` bounds where a
/// binary format's text header is (PLY).
fn edit(b: &mut Vec<u8>, rng: &mut SplitMix64, text: bool, donor: &[u8]) {
    let len = b.len();
    let kind = below(rng, if text { 12 } else { 10 });
    match kind {
        0 if len > 0 => {
            for _ in 0..1 + below(rng, 4) {
                let i = below(rng, len);
                b[i] ^= 1 << below(rng, 8);
            }
        }
        1 if len > 0 => {
            let i = below(rng, len);
            b[i] = [0x00, 0xff, 0x7f, 0x80, b'0', b'\n'][below(rng, 6)];
        }
        2 => b.truncate(below(rng, len + 1)),
        3 if len >= 4 => {
            let i = below(rng, len - 3);
            b[i..i + 4].copy_from_slice(&COUNTS[below(rng, COUNTS.len())].to_le_bytes());
        }
        4 if len >= 8 => {
            let i = below(rng, len - 7);
            let v = [u64::MAX, 1 << 40, 1 << 33, rng.next_u64()][below(rng, 4)];
            b[i..i + 8].copy_from_slice(&v.to_le_bytes());
        }
        5 if len >= 4 => {
            let i = below(rng, len - 3);
            let f = [f32::NAN, f32::INFINITY, -f32::INFINITY, f32::MAX, 1e-40, -0.0][below(rng, 6)];
            b[i..i + 4].copy_from_slice(&f.to_le_bytes());
        }
        6 | 10 | 11 => {
            // Number tokens: a binary format's text header is at its start.
            let tokens = number_tokens(b, if text { usize::MAX } else { 4096 });
            if !tokens.is_empty() {
                let (s, e) = tokens[below(rng, tokens.len())];
                let with = NUMBERS[below(rng, NUMBERS.len())].as_bytes();
                b.splice(s..e, with.iter().copied());
            }
        }
        7 if len > 0 => {
            let s = below(rng, len);
            let e = (s + 1 + below(rng, 64.min(len - s))).min(len);
            b.drain(s..e);
        }
        8 if len > 0 => {
            let s = below(rng, len);
            let e = (s + 1 + below(rng, 256.min(len - s))).min(len);
            let copy: Vec<u8> = b[s..e].to_vec();
            let at = below(rng, len + 1);
            b.splice(at..at, copy);
        }
        9 if !donor.is_empty() && len > 0 => {
            // Splice a range of another seed over this one.
            let s = below(rng, donor.len());
            let e = (s + 1 + below(rng, 512.min(donor.len() - s))).min(donor.len());
            let at = below(rng, len);
            let end = (at + (e - s)).min(len);
            b.splice(at..end, donor[s..e].iter().copied());
        }
        _ if text => {
            let at = below(rng, len + 1);
            let with = INSERTS[below(rng, INSERTS.len())].as_bytes();
            b.splice(at..at, with.iter().copied());
        }
        _ => {}
    }
}

/// A mutant of `seeds[k]` for a random `k`: one to four edits.
pub fn mutant(seeds: &[Vec<u8>], rng: &mut SplitMix64, text: bool) -> Vec<u8> {
    let k = below(rng, seeds.len());
    let donor = &seeds[below(rng, seeds.len())];
    let mut b = seeds[k].clone();
    for _ in 0..1 + below(rng, 4) {
        edit(&mut b, rng, text, donor);
    }
    b
}

#[test]
fn number_tokens_finds_header_counts() {
    let t = number_tokens(b"element vertex 50000\nproperty float x\n-3.5e2", 4096);
    assert_eq!(t, [(15, 20), (38, 44)]);
}
