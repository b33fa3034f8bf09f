//! PLY writer, as INRIA `gaussian_model.save_ply` writes it: `x y z nx ny nz f_dc_0..2
//! f_rest_0.. opacity scale_0..2 rot_0..3`, all `float`, normals zero, `f_rest`
//! channel-major, no comments.

use std::fmt::Write as _;

use super::PlyEncoding;
use crate::splat::GaussianCloud;

/// The property names in INRIA's order for a cloud of this SH degree.
pub fn inria_property_names(cloud: &GaussianCloud) -> Vec<String> {
    let mut names: Vec<String> =
        ["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"].map(String::from).into();
    names.extend((0..3 * cloud.rest_coeffs()).map(|k| format!("f_rest_{k}")));
    names.extend(["opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"].map(String::from));
    names
}

fn header(cloud: &GaussianCloud, encoding: PlyEncoding) -> String {
    let mut h = format!("ply\nformat {} 1.0\nelement vertex {}\n", encoding.keyword(), cloud.len());
    for name in inria_property_names(cloud) {
        let _ = writeln!(h, "property float {name}");
    }
    h.push_str("end_header\n");
    h
}

/// The values of Gaussian `i` in INRIA's order (see [`inria_property_names`]).
fn row(cloud: &GaussianCloud, i: usize, out: &mut Vec<f32>) {
    out.clear();
    out.extend_from_slice(&cloud.positions[i].to_array());
    out.extend_from_slice(&[0.0; 3]);
    out.extend_from_slice(&cloud.sh_dc[i].to_array());
    let rest = cloud.rest(i);
    for c in 0..3 {
        out.extend(rest.iter().map(|v| v[c]));
    }
    out.push(cloud.opacity_logits[i]);
    out.extend_from_slice(&cloud.log_scales[i].to_array());
    let q = cloud.rotations[i];
    out.extend_from_slice(&[q.w, q.x, q.y, q.z]);
}

/// Encodes a cloud as binary little-endian INRIA PLY.
pub fn encode_binary(cloud: &GaussianCloud) -> Vec<u8> {
    encode(cloud, PlyEncoding::BinaryLittleEndian)
}

/// Encodes a cloud as INRIA PLY in the given encoding.
pub fn encode(cloud: &GaussianCloud, encoding: PlyEncoding) -> Vec<u8> {
    let h = header(cloud, encoding);
    let per_row = 17 + 3 * cloud.rest_coeffs();
    let mut out = Vec::with_capacity(h.len() + cloud.len() * per_row * 4);
    out.extend_from_slice(h.as_bytes());
    let mut values = Vec::with_capacity(per_row);
    for i in 0..cloud.len() {
        row(cloud, i, &mut values);
        match encoding {
            PlyEncoding::BinaryLittleEndian => values.iter().for_each(|v| out.extend_from_slice(&v.to_le_bytes())),
            PlyEncoding::BinaryBigEndian => values.iter().for_each(|v| out.extend_from_slice(&v.to_be_bytes())),
            PlyEncoding::Ascii => {
                let line: Vec<String> = values.iter().map(|v| format!("{v:?}")).collect();
                out.extend_from_slice(line.join(" ").as_bytes());
                out.push(b'\n');
            }
        }
    }
    out
}
