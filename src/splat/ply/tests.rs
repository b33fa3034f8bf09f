//! Unit tests of the INRIA PLY reader and writer on hand-built files.

use glam::{Quat, Vec3};

use super::*;
use crate::splat::sh::{SH_C0, SH_C1, SH_C2};
use crate::splat::{DecodeOrUnknown, LoadOptions, NonFinitePolicy, decode_bytes};

/// Builds a PLY with arbitrary property names/types and rows (values as f64).
pub(crate) fn build_ply(encoding: PlyEncoding, props: &[(&str, &str)], rows: &[Vec<f64>]) -> Vec<u8> {
    let mut out = format!("ply\nformat {} 1.0\ncomment test\nelement vertex {}\n", encoding.keyword(), rows.len());
    for (name, ty) in props {
        out.push_str(&format!("property {ty} {name}\n"));
    }
    out.push_str("end_header\n");
    let mut bytes = out.into_bytes();
    for row in rows {
        if encoding == PlyEncoding::Ascii {
            let words: Vec<String> = row.iter().map(|v| format!("{v}")).collect();
            bytes.extend_from_slice(words.join(" ").as_bytes());
            bytes.push(b'\n');
            continue;
        }
        let be = encoding == PlyEncoding::BinaryBigEndian;
        for ((_, ty), v) in props.iter().zip(row) {
            let b: Vec<u8> = match *ty {
                "float" => {
                    if be {
                        (*v as f32).to_be_bytes().to_vec()
                    } else {
                        (*v as f32).to_le_bytes().to_vec()
                    }
                }
                "double" => {
                    if be {
                        v.to_be_bytes().to_vec()
                    } else {
                        v.to_le_bytes().to_vec()
                    }
                }
                "uchar" => vec![*v as u8],
                "int" => {
                    if be {
                        (*v as i32).to_be_bytes().to_vec()
                    } else {
                        (*v as i32).to_le_bytes().to_vec()
                    }
                }
                other => panic!("test helper: type {other}"),
            };
            bytes.extend_from_slice(&b);
        }
    }
    bytes
}

const BASIC: [(&str, &str); 14] = [
    ("x", "float"),
    ("y", "float"),
    ("z", "float"),
    ("f_dc_0", "float"),
    ("f_dc_1", "float"),
    ("f_dc_2", "float"),
    ("opacity", "float"),
    ("scale_0", "float"),
    ("scale_1", "float"),
    ("scale_2", "float"),
    ("rot_0", "float"),
    ("rot_1", "float"),
    ("rot_2", "float"),
    ("rot_3", "float"),
];

fn basic_rows() -> Vec<Vec<f64>> {
    vec![
        vec![1.0, 2.0, 3.0, 0.1, 0.2, 0.3, 0.5, -1.0, -2.0, -3.0, 1.0, 0.0, 0.0, 0.0],
        vec![-1.5, 0.25, 8.0, -0.1, 0.0, 0.7, -2.0, -4.0, -4.5, -5.0, 0.5, 0.5, 0.5, 0.5],
    ]
}

fn load(bytes: &[u8]) -> Result<GaussianCloud, String> {
    decode_bytes(bytes, Some("ply"), LoadOptions::default()).map(|l| l.cloud).map_err(|e| match e {
        DecodeOrUnknown::Decode(d) => d.to_string(),
        DecodeOrUnknown::Unknown(u) => format!("unrecognised: {u}"),
    })
}

#[test]
fn every_encoding_and_precision_decodes_to_the_same_gaussians() {
    let le = load(&build_ply(PlyEncoding::BinaryLittleEndian, &BASIC, &basic_rows())).unwrap();
    assert_eq!(le.len(), 2);
    assert_eq!(le.positions[1], Vec3::new(-1.5, 0.25, 8.0));
    assert_eq!(le.rotations[1], Quat::from_xyzw(0.5, 0.5, 0.5, 0.5));
    assert_eq!(le.sh_degree, 0);
    let be = load(&build_ply(PlyEncoding::BinaryBigEndian, &BASIC, &basic_rows())).unwrap();
    let ascii = load(&build_ply(PlyEncoding::Ascii, &BASIC, &basic_rows())).unwrap();
    let doubles: Vec<(&str, &str)> = BASIC.iter().map(|(n, _)| (*n, "double")).collect();
    let dbl = load(&build_ply(PlyEncoding::BinaryLittleEndian, &doubles, &basic_rows())).unwrap();
    assert_eq!(le, be);
    assert_eq!(le, ascii);
    assert_eq!(le, dbl);
}

#[test]
fn property_order_is_free_and_unknown_properties_and_normals_are_ignored() {
    let mut props: Vec<(&str, &str)> = BASIC.iter().rev().copied().collect();
    props.insert(3, ("nx", "float"));
    props.push(("segment_id", "uchar"));
    let rows: Vec<Vec<f64>> = basic_rows()
        .into_iter()
        .map(|r| {
            let mut v: Vec<f64> = r.into_iter().rev().collect();
            v.insert(3, 0.0);
            v.push(7.0);
            v
        })
        .collect();
    let shuffled = load(&build_ply(PlyEncoding::BinaryLittleEndian, &props, &rows)).unwrap();
    let plain = load(&build_ply(PlyEncoding::BinaryLittleEndian, &BASIC, &basic_rows())).unwrap();
    assert_eq!(shuffled, plain);
}

/// f_rest values distinct per (channel, coefficient): value = 100·c + k. Reading must map
/// `f_rest[c*R + k]` to coefficient k+1 of channel c, and `evaluate_sh` must reproduce a
/// colour computed by hand from the INRIA formula.
#[test]
fn sh_rest_is_channel_major_and_evaluates_to_the_hand_computed_colour() {
    let mut props: Vec<(String, &str)> = BASIC.iter().map(|(n, t)| (n.to_string(), *t)).collect();
    let r = 15;
    for i in 0..3 * r {
        props.push((format!("f_rest_{i}"), "float"));
    }
    let scale = 1e-3; // keep the colour in a sane range
    let mut row = basic_rows()[0].clone();
    for c in 0..3 {
        for k in 0..r {
            row.push(scale * (100.0 * c as f64 + k as f64 + 1.0));
        }
    }
    let refs: Vec<(&str, &str)> = props.iter().map(|(n, t)| (n.as_str(), *t)).collect();
    let cloud = load(&build_ply(PlyEncoding::BinaryLittleEndian, &refs, &[row])).unwrap();
    assert_eq!(cloud.sh_degree, 3);
    let rest = cloud.rest(0);
    assert_eq!(rest.len(), r);
    for (k, coeff) in rest.iter().enumerate() {
        for (c, got) in coeff.to_array().into_iter().enumerate() {
            let want = (scale * (100.0 * c as f64 + k as f64 + 1.0)) as f32;
            assert_eq!(got, want, "coefficient {k} channel {c}");
        }
    }
    // Hand evaluation along d = (0.6, 0, 0.8) (unit), degrees 0–2 written out; degree-3
    // terms evaluated from the INRIA formulas as well.
    let d = Vec3::new(0.6, 0.0, 0.8);
    let (x, y, z) = (0.6f64, 0.0f64, 0.8f64);
    let coef = |c: usize, k: usize| scale * (100.0 * c as f64 + k as f64 + 1.0);
    let c3 = [
        -0.5900435899266435,
        2.890611442640554,
        -0.4570457994644658,
        0.3731763325901154,
        -0.4570457994644658,
        1.445305721320277,
        -0.5900435899266435,
    ];
    let cam = Vec3::ZERO;
    let mut c_at = Vec3::ZERO;
    for c in 0..3 {
        let dc = [0.1, 0.2, 0.3][c];
        let mut v = f64::from(SH_C0) * dc;
        let c1 = f64::from(SH_C1);
        v += -c1 * y * coef(c, 0) + c1 * z * coef(c, 1) - c1 * x * coef(c, 2);
        let c2: Vec<f64> = SH_C2.iter().map(|&v| f64::from(v)).collect();
        v += c2[0] * x * y * coef(c, 3)
            + c2[1] * y * z * coef(c, 4)
            + c2[2] * (2.0 * z * z - x * x - y * y) * coef(c, 5)
            + c2[3] * x * z * coef(c, 6)
            + c2[4] * (x * x - y * y) * coef(c, 7);
        v += c3[0] * y * (3.0 * x * x - y * y) * coef(c, 8)
            + c3[1] * x * y * z * coef(c, 9)
            + c3[2] * y * (4.0 * z * z - x * x - y * y) * coef(c, 10)
            + c3[3] * z * (2.0 * z * z - 3.0 * x * x - 3.0 * y * y) * coef(c, 11)
            + c3[4] * x * (4.0 * z * z - x * x - y * y) * coef(c, 12)
            + c3[5] * z * (x * x - y * y) * coef(c, 13)
            + c3[6] * x * (x * x - 3.0 * y * y) * coef(c, 14);
        c_at[c] = (v + 0.5).max(0.0) as f32;
    }
    // Put the Gaussian at d from a camera at the origin.
    let mut moved = cloud.clone();
    moved.positions[0] = d;
    let got = moved.color(0, cam);
    assert!((got - c_at).abs().max_element() < 1e-5, "got {got}, want {c_at}");
}

#[test]
fn binary_round_trip_is_bit_exact_in_every_encoding() {
    let mut props: Vec<(String, &str)> = BASIC.iter().map(|(n, t)| (n.to_string(), *t)).collect();
    for i in 0..9 {
        props.push((format!("f_rest_{i}"), "float"));
    }
    let refs: Vec<(&str, &str)> = props.iter().map(|(n, t)| (n.as_str(), *t)).collect();
    let rows: Vec<Vec<f64>> = (0..50)
        .map(|i| (0..refs.len()).map(|j| ((i * 31 + j * 7) as f64).sin() * 3.0 + 1e-7 * j as f64).collect())
        .collect();
    let cloud = load(&build_ply(PlyEncoding::BinaryLittleEndian, &refs, &rows)).unwrap();
    for enc in [PlyEncoding::BinaryLittleEndian, PlyEncoding::BinaryBigEndian, PlyEncoding::Ascii] {
        let bytes = encode(&cloud, enc);
        let back = load(&bytes).unwrap();
        assert_eq!(back, cloud, "{enc:?}");
        assert_eq!(encode(&back, enc), bytes, "{enc:?}: writing twice gives identical bytes");
    }
}

fn expect_err(bytes: &[u8], needle: &str) {
    let e = load(bytes).expect_err("must fail");
    assert!(e.contains(needle), "error `{e}` should mention `{needle}`");
}

#[test]
fn malformed_files_get_precise_errors() {
    let good = build_ply(PlyEncoding::BinaryLittleEndian, &BASIC, &basic_rows());
    expect_err(b"", "empty");
    expect_err(b"hello world, not a splat", "unrecognised");
    expect_err(&good[..good.len() - 5], "only 107 bytes remain");
    // A header that claims a billion vertices in a tiny file: rejected before allocating.
    let lying = String::from_utf8_lossy(&good).replacen("element vertex 2", "element vertex 1000000000", 1);
    expect_err(lying.as_bytes(), "1000000000 rows");
    let missing: Vec<(&str, &str)> = BASIC.iter().copied().filter(|(n, _)| *n != "scale_1").collect();
    let rows: Vec<Vec<f64>> = basic_rows().iter().map(|r| r[..13].to_vec()).collect();
    expect_err(&build_ply(PlyEncoding::BinaryLittleEndian, &missing, &rows), "`scale_1`: missing required property");
    let mut wrong = BASIC.to_vec();
    wrong[0] = ("x", "int");
    expect_err(&build_ply(PlyEncoding::BinaryLittleEndian, &wrong, &basic_rows()), "`x`: property has type `int`");
    let list = b"ply\nformat binary_little_endian 1.0\nelement vertex 1\nproperty float x\nproperty list uchar float rot\nend_header\n";
    expect_err(list, "`rot`: list property");
    expect_err(b"ply\nformat ascii 1.0\nelement face 0\nend_header\n", "no `vertex` element");
    let mut ascii = build_ply(PlyEncoding::Ascii, &BASIC, &basic_rows());
    ascii.truncate(ascii.len() - 10);
    expect_err(&ascii, "ends before this property");
    let bad_num =
        String::from_utf8_lossy(&build_ply(PlyEncoding::Ascii, &BASIC, &basic_rows())).replacen("0.25", "0.2.5", 1);
    expect_err(bad_num.as_bytes(), "`0.2.5` is not a number");
}

#[test]
fn non_finite_values_and_zero_quaternions_follow_the_policy() {
    let mut rows = basic_rows();
    rows.push(rows[0].clone());
    rows[1][6] = f64::NAN; // opacity of Gaussian 1
    rows[2][10..14].copy_from_slice(&[0.0; 4]); // zero quaternion on Gaussian 2
    let bytes = build_ply(PlyEncoding::BinaryLittleEndian, &BASIC, &rows);
    let e = load(&bytes).unwrap_err();
    assert!(e.contains("`opacity`") && e.contains("Gaussian 1") && e.contains("non-finite"), "{e}");
    let dropped = decode_bytes(&bytes, None, LoadOptions { non_finite: NonFinitePolicy::Drop }).unwrap();
    assert_eq!((dropped.cloud.len(), dropped.dropped), (1, 2));
    let kept = decode_bytes(&bytes, None, LoadOptions { non_finite: NonFinitePolicy::Keep }).unwrap();
    let stats = kept.cloud.stats();
    assert_eq!((stats.count, stats.non_finite, stats.zero_quaternions), (3, 1, 1));
    let mut only_zero = basic_rows();
    only_zero[0][10..14].copy_from_slice(&[0.0; 4]);
    let e = load(&build_ply(PlyEncoding::BinaryLittleEndian, &BASIC, &only_zero)).unwrap_err();
    assert!(e.contains("zero quaternion") && e.contains("Gaussian 0"), "{e}");
}
