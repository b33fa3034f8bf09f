//! Primitive shapes as exact triangle meshes: boxes, vertical cylinders, UV ellipsoids and
//! heightfield patches.
//!
//! Closed shapes share their vertices (one vertex per corner, per ring point, per pole), so
//! [`TriangleMesh::is_closed`] holds, and wind every triangle counter-clockwise seen from
//! outside. Ring points run counter-clockwise about +y: angle φ maps to
//! `(cos φ, 0, −sin φ)`, the direction a right-handed rotation about +y by φ takes +x.

use std::f32::consts::{PI, TAU};

use glam::{Quat, UVec2, Vec2, Vec3};

use super::TriangleMesh;

/// Fewest segments around a cylinder or ellipsoid: a triangle is the smallest closed ring.
pub const MIN_SEGMENTS: u32 = 3;
/// Fewest latitude bands of an ellipsoid: two bands make a double pyramid.
pub const MIN_RINGS: u32 = 2;

/// Box corners by index bits: bit 0 = +x, bit 1 = +y, bit 2 = +z.
const BOX_CORNER_SIGNS: [Vec3; 8] = [
    Vec3::new(-1.0, -1.0, -1.0),
    Vec3::new(1.0, -1.0, -1.0),
    Vec3::new(-1.0, 1.0, -1.0),
    Vec3::new(1.0, 1.0, -1.0),
    Vec3::new(-1.0, -1.0, 1.0),
    Vec3::new(1.0, -1.0, 1.0),
    Vec3::new(-1.0, 1.0, 1.0),
    Vec3::new(1.0, 1.0, 1.0),
];

/// The six faces as corner quads, counter-clockwise seen from outside (−x, +x, −y, +y, −z, +z).
const BOX_FACES: [[u32; 4]; 6] = [[0, 4, 6, 2], [1, 3, 7, 5], [0, 1, 5, 4], [2, 6, 7, 3], [0, 2, 3, 1], [4, 5, 7, 6]];

/// A box of the given half extents (absolute values are used), rotated by `rotation`
/// (normalised) about its centre: 8 vertices, 12 triangles.
pub fn box_mesh(center: Vec3, half_extents: Vec3, rotation: Quat) -> TriangleMesh {
    let rotation = rotation.normalize();
    let half = half_extents.abs();
    let mut mesh = TriangleMesh::new();
    for sign in BOX_CORNER_SIGNS {
        mesh.push_vertex(center + rotation * (half * sign));
    }
    for quad in BOX_FACES {
        push_quad(&mut mesh, quad);
    }
    mesh
}

/// A closed vertical cylinder standing on `base_center` (its bottom cap), `height` tall
/// along +y, approximated by a prism over a regular `segments`-gon inscribed in the circle
/// (at least [`MIN_SEGMENTS`]). Caps are fans around a centre vertex.
pub fn cylinder(base_center: Vec3, radius: f32, height: f32, segments: u32) -> TriangleMesh {
    let n = segments.max(MIN_SEGMENTS);
    let mut mesh = TriangleMesh::new();
    let bottom = push_ring(&mut mesh, base_center, Vec2::splat(radius), n);
    let top = push_ring(&mut mesh, base_center + Vec3::Y * height, Vec2::splat(radius), n);
    let bottom_center = mesh.push_vertex(base_center);
    let top_center = mesh.push_vertex(base_center + Vec3::Y * height);
    for k in 0..n {
        let next = (k + 1) % n;
        push_quad(&mut mesh, [bottom + k, bottom + next, top + next, top + k]);
        mesh.push_triangle([top_center, top + k, top + next]);
        mesh.push_triangle([bottom_center, bottom + next, bottom + k]);
    }
    mesh
}

/// A closed UV ellipsoid with semi-axes `radii` along x, y, z: poles on the y axis,
/// `rings` latitude bands (at least [`MIN_RINGS`]) and `segments` meridians (at least
/// [`MIN_SEGMENTS`]). Every vertex lies exactly on the analytic ellipsoid (an inscribed
/// polyhedron). Ring `i` sits at polar angle θᵢ = π·i / rings.
pub fn ellipsoid(center: Vec3, radii: Vec3, rings: u32, segments: u32) -> TriangleMesh {
    let (rings, n) = (rings.max(MIN_RINGS), segments.max(MIN_SEGMENTS));
    let mut mesh = TriangleMesh::new();
    let north = mesh.push_vertex(center + Vec3::Y * radii.y);
    let first_ring = mesh.positions.len() as u32;
    for i in 1..rings {
        let theta = PI * i as f32 / rings as f32;
        let ring_center = center + Vec3::Y * (radii.y * theta.cos());
        push_ring(&mut mesh, ring_center, Vec2::new(radii.x, radii.z) * theta.sin(), n);
    }
    let south = mesh.push_vertex(center - Vec3::Y * radii.y);
    let ring_start = |i: u32| first_ring + (i - 1) * n;
    let last = ring_start(rings - 1);
    for k in 0..n {
        let next = (k + 1) % n;
        mesh.push_triangle([north, first_ring + k, first_ring + next]);
        for i in 1..rings - 1 {
            let (upper, lower) = (ring_start(i), ring_start(i + 1));
            push_quad(&mut mesh, [lower + k, lower + next, upper + next, upper + k]);
        }
        mesh.push_triangle([south, last + next, last + k]);
    }
    mesh
}

/// An open heightfield patch over the xz rectangle of `size` centred on `center`, split
/// into `cells.x × cells.y` quads of two triangles each, facing +y. Vertex (x, z) sits at
/// height `center.y + height(x, z)` (x, z in world coordinates). Empty when a cell count
/// is zero.
pub fn grid_patch(center: Vec3, size: Vec2, cells: UVec2, height: impl Fn(f32, f32) -> f32) -> TriangleMesh {
    let mut mesh = TriangleMesh::new();
    if cells.x == 0 || cells.y == 0 {
        return mesh;
    }
    let origin = Vec2::new(center.x, center.z) - 0.5 * size;
    let step = size / cells.as_vec2();
    for j in 0..=cells.y {
        for i in 0..=cells.x {
            let xz = origin + step * UVec2::new(i, j).as_vec2();
            mesh.push_vertex(Vec3::new(xz.x, center.y + height(xz.x, xz.y), xz.y));
        }
    }
    let row = cells.x + 1;
    for j in 0..cells.y {
        for i in 0..cells.x {
            let v = j * row + i;
            // Corners (x0,z0), (x0,z1), (x1,z1), (x1,z0): counter-clockwise seen from +y.
            push_quad(&mut mesh, [v, v + row, v + row + 1, v + 1]);
        }
    }
    mesh
}

/// Pushes `n` points of the ellipse with semi-axes `radii` (x, z) about `center` in the
/// plane y = `center.y`; returns the index of the first.
fn push_ring(mesh: &mut TriangleMesh, center: Vec3, radii: Vec2, n: u32) -> u32 {
    let first = mesh.positions.len() as u32;
    for k in 0..n {
        let phi = TAU * k as f32 / n as f32;
        mesh.push_vertex(center + Vec3::new(radii.x * phi.cos(), 0.0, -radii.y * phi.sin()));
    }
    first
}

/// Pushes the quad `abcd` (counter-clockwise seen from outside) as triangles `abc`, `acd`.
fn push_quad(mesh: &mut TriangleMesh, [a, b, c, d]: [u32; 4]) {
    mesh.push_triangle([a, b, c]);
    mesh.push_triangle([a, c, d]);
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every face of a convex closed shape points away from an interior point.
    fn faces_point_away_from(mesh: &TriangleMesh, inside: Vec3) -> bool {
        (0..mesh.triangle_count()).all(|i| {
            let [a, b, c] = mesh.triangle(i);
            mesh.face_normal(i).dot((a + b + c) / 3.0 - inside) > 0.0
        })
    }

    fn relative_error(got: f32, want: f64) -> f64 {
        ((f64::from(got) - want) / want).abs()
    }

    #[test]
    fn box_is_closed_outward_and_has_the_exact_area_and_volume() {
        let (c, h) = (Vec3::new(1.0, 2.0, -0.5), Vec3::new(0.8, 0.015, 0.0425));
        let mesh = box_mesh(c, h, Quat::from_euler(glam::EulerRot::YXZ, 0.4, -0.2, 0.1));
        assert_eq!((mesh.positions.len(), mesh.triangle_count()), (8, 12));
        assert!(mesh.is_closed() && mesh.has_consistent_winding() && faces_point_away_from(&mesh, c));
        let area = 8.0 * f64::from(h.x * h.y + h.y * h.z + h.z * h.x);
        assert!(relative_error(mesh.area(), area) < 1e-6, "area {} vs {area}", mesh.area());
        assert!(relative_error(mesh.signed_volume(), 8.0 * f64::from(h.x * h.y * h.z)) < 1e-4);
    }

    /// The inscribed n-gon prism has side area n·2r·sin(π/n)·h and caps 2·(n/2)·r²·sin(2π/n);
    /// against the true cylinder its relative error is below (π/n)²/6 + (2π/n)²/6 (Taylor
    /// bounds of sin x / x and sin 2x / 2x).
    #[test]
    fn cylinder_is_closed_and_its_area_matches_the_inscribed_prism() {
        let (base, r, h, n) = (Vec3::new(0.5, -0.2, 1.0), 0.12f64, 2.3f64, 20u32);
        let mesh = cylinder(base, r as f32, h as f32, n);
        assert!(mesh.is_closed() && mesh.has_consistent_winding());
        assert!(faces_point_away_from(&mesh, base + Vec3::Y * 1.0));
        let nf = f64::from(n);
        let prism =
            nf * 2.0 * r * (std::f64::consts::PI / nf).sin() * h + nf * r * r * (std::f64::consts::TAU / nf).sin();
        assert!(relative_error(mesh.area(), prism) < 1e-5, "{} vs {prism}", mesh.area());
        let exact = std::f64::consts::TAU * r * (r + h);
        let bound = ((std::f64::consts::PI / nf).powi(2) + (std::f64::consts::TAU / nf).powi(2)) / 6.0;
        assert!(relative_error(mesh.area(), exact) < bound);
    }

    /// Area of the inscribed UV sphere computed band by band, independently of the mesh:
    /// each band is n isosceles trapezoids (the pole bands n isosceles triangles).
    fn uv_sphere_area(r: f64, rings: u32, n: u32) -> f64 {
        let half_chord = (std::f64::consts::PI / f64::from(n)).sin();
        let ring = |i: u32| {
            let theta = std::f64::consts::PI * f64::from(i) / f64::from(rings);
            (r * theta.sin(), r * theta.cos())
        };
        (0..rings)
            .map(|i| {
                let ((rho0, y0), (rho1, y1)) = (ring(i), ring(i + 1));
                let slant =
                    ((y0 - y1).powi(2) + ((rho0 - rho1) * (std::f64::consts::PI / f64::from(n)).cos()).powi(2)).sqrt();
                f64::from(n) * half_chord * (rho0 + rho1) * slant
            })
            .sum()
    }

    #[test]
    fn ellipsoid_is_closed_and_a_sphere_matches_its_inscribed_polyhedron() {
        let (c, r, rings, n) = (Vec3::new(-1.0, 0.3, 2.0), 0.7f64, 12, 24);
        let mesh = ellipsoid(c, Vec3::splat(r as f32), rings, n);
        assert_eq!(mesh.positions.len() as u32, 2 + (rings - 1) * n);
        assert!(mesh.is_closed() && mesh.has_consistent_winding() && faces_point_away_from(&mesh, c));
        let poly = uv_sphere_area(r, rings, n);
        assert!(relative_error(mesh.area(), poly) < 1e-5, "{} vs {poly}", mesh.area());
        // Inscribed: smaller than 4πr², by at most the chord errors of both directions.
        let exact = 4.0 * std::f64::consts::PI * r * r;
        let bound =
            ((std::f64::consts::PI / f64::from(rings)).powi(2) + (std::f64::consts::PI / f64::from(n)).powi(2)) / 3.0;
        assert!(f64::from(mesh.area()) < exact && relative_error(mesh.area(), exact) < bound);
    }

    /// Prolate spheroid (a, c, a), c > a: S = 2πa²(1 + c·asin(e)/(a·e)), e² = 1 − a²/c².
    #[test]
    fn spheroid_area_converges_to_the_closed_form() {
        let (a, c) = (0.4f64, 0.9f64);
        let e = (1.0 - a * a / (c * c)).sqrt();
        let exact = std::f64::consts::TAU * a * a * (1.0 + c * e.asin() / (a * e));
        let coarse = ellipsoid(Vec3::ZERO, Vec3::new(a as f32, c as f32, a as f32), 12, 24);
        let fine = ellipsoid(Vec3::ZERO, Vec3::new(a as f32, c as f32, a as f32), 48, 96);
        assert!(coarse.is_closed() && faces_point_away_from(&coarse, Vec3::ZERO));
        let (ec, ef) = (relative_error(coarse.area(), exact), relative_error(fine.area(), exact));
        assert!(ec < 0.03 && ef < 0.002 && ef < ec / 8.0, "errors {ec}, {ef}");
    }

    #[test]
    fn grid_patch_faces_up_and_follows_the_height_function() {
        let mesh =
            grid_patch(Vec3::new(0.0, 1.0, 0.0), Vec2::new(6.0, 4.0), UVec2::new(6, 4), |x, z| 0.1 * x + 0.2 * z);
        assert_eq!((mesh.positions.len(), mesh.triangle_count()), (35, 48));
        assert!(!mesh.is_closed() && mesh.has_consistent_winding());
        assert!((0..mesh.triangle_count()).all(|i| mesh.face_normal(i).y > 0.9));
        assert!(mesh.positions.iter().all(|p| (p.y - (1.0 + 0.1 * p.x + 0.2 * p.z)).abs() < 1e-6));
        let plane_area = 24.0 * (1.0f64 + 0.01 + 0.04).sqrt();
        assert!(relative_error(mesh.area(), plane_area) < 1e-5);
        assert_eq!(grid_patch(Vec3::ZERO, Vec2::ONE, UVec2::new(0, 3), |_, _| 0.0).triangle_count(), 0);
    }
}
