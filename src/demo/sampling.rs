//! Turning triangle surfaces into Gaussians: a budget split across surfaces, area-weighted
//! uniform points on each, and one flat disc-shaped Gaussian per point.
//!
//! A point is drawn by picking a triangle with probability proportional to its area and a
//! uniform barycentric point inside it, so centres lie exactly on the mesh. Points that
//! would be invisible (under the ground, inside another foliage cluster) are redrawn, so
//! the visible part of each surface gets the whole budget.

use glam::{Quat, Vec3};

use super::appearance::{Material, Palette};
use crate::mesh::TriangleMesh;
use crate::rng::SplitMix64;
use crate::splat::{GaussianCloud, logit, rgb_to_sh_dc};

/// Tangent standard deviation of a disc, in units of the local sample spacing √(A / N): at
/// one spacing, neighbouring discs overlap enough to close the gaps of random sampling.
const TANGENT_SIGMA_PER_SPACING: f32 = 1.0;
/// Relative spread of each tangent axis (uniform in [1 − x, 1 + x]), so discs are not all
/// identical circles.
const TANGENT_SIGMA_SPREAD: f32 = 0.25;
/// Discs are this many times thinner along the normal than across.
const NORMAL_FLATTENING: f32 = 10.0;
/// Range of activated opacities: nearly opaque, as trained surface splats are.
const OPACITY_RANGE: (f32, f32) = (0.90, 0.98);
/// A surface gives up after this many draws per requested Gaussian (only a surface that is
/// almost entirely hidden can reach it; it then gets fewer Gaussians).
const MAX_DRAWS_PER_GAUSSIAN: usize = 50;

/// Something that hides part of a surface, so no Gaussians are placed there.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum Hider {
    /// Points under the terrain.
    BelowGround,
    /// Points strictly inside the axis-aligned analytic ellipsoid (centre, radii).
    InsideEllipsoid(Vec3, Vec3),
}

/// One shape of the scene as the sampler sees it.
#[derive(Debug, Clone)]
pub(super) struct Surface {
    pub(super) name: &'static str,
    pub(super) mesh: TriangleMesh,
    pub(super) material: Material,
    /// Relative Gaussians per visible square metre: small, detailed objects get more.
    pub(super) density: f32,
    pub(super) hidden_by: Vec<Hider>,
}

impl Surface {
    fn is_hidden(&self, p: Vec3, ground_height: &impl Fn(f32, f32) -> f32) -> bool {
        self.hidden_by.iter().any(|hider| match *hider {
            Hider::BelowGround => p.y < ground_height(p.x, p.z),
            Hider::InsideEllipsoid(center, radii) => ((p - center) / radii).length_squared() < 1.0,
        })
    }

    /// Area of the triangles whose centroid is visible: the estimate the budget and the
    /// disc size use.
    pub(super) fn visible_area(&self, ground_height: &impl Fn(f32, f32) -> f32) -> f32 {
        (0..self.mesh.triangle_count())
            .filter(|&i| {
                let [a, b, c] = self.mesh.triangle(i);
                !self.is_hidden((a + b + c) / 3.0, ground_height)
            })
            .map(|i| f64::from(self.mesh.triangle_area(i)))
            .sum::<f64>() as f32
    }
}

/// Splits `total` Gaussians in proportion to `weights`, giving every part at least
/// `min(floor, total / parts)`: parts whose share falls short are raised to the floor and
/// the rest re-split (water filling); remainders go by largest fraction, so the counts sum
/// to `total` exactly.
pub(super) fn allocate_counts(weights: &[f64], total: usize, floor: usize) -> Vec<usize> {
    let floor = floor.min(total / weights.len().max(1));
    let mut at_floor = vec![false; weights.len()];
    loop {
        let free_weight: f64 = weights.iter().zip(&at_floor).filter(|(_, f)| !**f).map(|(w, _)| w.max(0.0)).sum();
        let budget = (total - floor * at_floor.iter().filter(|f| **f).count()) as f64;
        let share = |w: f64| if free_weight > 0.0 { budget * w.max(0.0) / free_weight } else { 0.0 };
        let newly: Vec<usize> =
            (0..weights.len()).filter(|&i| !at_floor[i] && share(weights[i]) < floor as f64).collect();
        if newly.is_empty() {
            let exact: Vec<f64> =
                (0..weights.len()).map(|i| if at_floor[i] { floor as f64 } else { share(weights[i]) }).collect();
            return round_preserving_sum(&exact, total);
        }
        newly.into_iter().for_each(|i| at_floor[i] = true);
    }
}

/// Floors every value and hands the missing units to the largest fractions (ties: lowest index).
fn round_preserving_sum(exact: &[f64], total: usize) -> Vec<usize> {
    let mut counts: Vec<usize> = exact.iter().map(|x| x.floor() as usize).collect();
    let mut order: Vec<usize> = (0..exact.len()).collect();
    order.sort_by(|&a, &b| (exact[b] - exact[b].floor()).total_cmp(&(exact[a] - exact[a].floor())).then(a.cmp(&b)));
    let missing = total.saturating_sub(counts.iter().sum());
    for &i in order.iter().cycle().take(if exact.is_empty() { 0 } else { missing }) {
        counts[i] += 1;
    }
    counts
}

/// Picks triangles with probability proportional to their area.
struct AreaSampler<'a> {
    mesh: &'a TriangleMesh,
    cumulative: Vec<f64>,
}

impl<'a> AreaSampler<'a> {
    fn new(mesh: &'a TriangleMesh) -> Self {
        let mut sum = 0.0;
        let cumulative = (0..mesh.triangle_count())
            .map(|i| {
                sum += f64::from(mesh.triangle_area(i));
                sum
            })
            .collect();
        Self { mesh, cumulative }
    }

    /// A uniform point of the surface and the triangle it lies on; `None` for zero area.
    fn sample(&self, rng: &mut SplitMix64) -> Option<(usize, Vec3)> {
        let total = *self.cumulative.last()?;
        if total <= 0.0 {
            return None;
        }
        let u = f64::from(rng.next_f32()) * total;
        let t = self.cumulative.partition_point(|&c| c <= u).min(self.cumulative.len() - 1);
        let [a, b, c] = self.mesh.triangle(t);
        let (mut r1, mut r2) = (rng.next_f32(), rng.next_f32());
        if r1 + r2 > 1.0 {
            (r1, r2) = (1.0 - r1, 1.0 - r2); // reflect into the triangle
        }
        Some((t, a + r1 * (b - a) + r2 * (c - a)))
    }
}

/// Appends `count` disc Gaussians on the visible part of `surface` to `cloud`.
pub(super) fn sample_surface(
    surface: &Surface,
    count: usize,
    ground_height: &impl Fn(f32, f32) -> f32,
    palette: &Palette,
    rng: &mut SplitMix64,
    cloud: &mut GaussianCloud,
) {
    let sampler = AreaSampler::new(&surface.mesh);
    let area = surface.visible_area(ground_height).max(f32::MIN_POSITIVE);
    let spacing = (area / count.max(1) as f32).sqrt();
    let (mut placed, mut draws) = (0, 0);
    while placed < count && draws < count * MAX_DRAWS_PER_GAUSSIAN {
        draws += 1;
        let Some((triangle, p)) = sampler.sample(rng) else { return };
        if surface.is_hidden(p, ground_height) {
            continue;
        }
        let normal = surface.mesh.face_normal(triangle);
        let rgb = palette.color(surface.material, p, normal, rng);
        push_surface_disc(cloud, p, normal, spacing, rgb, rng);
        placed += 1;
    }
}

/// One flat Gaussian at `p`: tangent std-devs about `spacing`, ten times thinner along the
/// unit `normal`, local z turned onto the normal and spun randomly about it.
fn push_surface_disc(cloud: &mut GaussianCloud, p: Vec3, normal: Vec3, spacing: f32, rgb: Vec3, rng: &mut SplitMix64) {
    let sigma = spacing * TANGENT_SIGMA_PER_SPACING;
    let tangent = |rng: &mut SplitMix64| sigma * rng.range_f32(1.0 - TANGENT_SIGMA_SPREAD, 1.0 + TANGENT_SIGMA_SPREAD);
    let (sx, sy) = (tangent(rng), tangent(rng));
    let sz = 0.5 * (sx + sy) / NORMAL_FLATTENING;
    let spin = Quat::from_rotation_z(rng.range_f32(0.0, std::f32::consts::TAU));
    let rotation = (Quat::from_rotation_arc(Vec3::Z, normal) * spin).normalize();
    let opacity = logit(rng.range_f32(OPACITY_RANGE.0, OPACITY_RANGE.1));
    cloud.push(p, Vec3::new(sx.ln(), sy.ln(), sz.ln()), rotation, opacity, rgb_to_sh_dc(rgb), &[]);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn allocation_sums_to_the_total_and_respects_the_floor() {
        let counts = allocate_counts(&[36.0, 1.0, 0.1, 20.0], 50_000, 3_000);
        assert_eq!(counts.iter().sum::<usize>(), 50_000);
        assert!(counts.iter().all(|&c| c >= 3_000), "{counts:?}");
        assert_eq!(&counts[1..3], &[3_000, 3_000]);
        assert!(counts[0] > counts[3]);
        assert_eq!(allocate_counts(&[1.0, 1.0], 1_000, 3_000), vec![500, 500]);
        assert_eq!(allocate_counts(&[1.0, 2.0], 0, 3_000), vec![0, 0]);
    }

    #[test]
    fn area_sampler_points_lie_on_their_triangle() {
        let mesh = crate::mesh::box_mesh(Vec3::ONE, Vec3::new(1.0, 0.1, 0.5), Quat::from_rotation_y(0.3));
        let sampler = AreaSampler::new(&mesh);
        let mut rng = SplitMix64::new(4);
        for _ in 0..500 {
            let (t, p) = sampler.sample(&mut rng).expect("positive area");
            let q = crate::mesh::closest_point_on_triangle(p, mesh.triangle(t));
            assert!(q.distance(p) < 1e-5, "{p} is {} m off triangle {t}", q.distance(p));
        }
    }

    #[test]
    fn discs_are_unit_rotations_taking_z_to_the_normal() {
        let mut cloud = GaussianCloud::with_degree(0);
        let mut rng = SplitMix64::new(1);
        let normal = Vec3::new(0.3, -0.8, 0.2).normalize();
        push_surface_disc(&mut cloud, Vec3::ZERO, normal, 0.02, Vec3::splat(0.5), &mut rng);
        let q = cloud.rotations[0];
        assert!((q.length() - 1.0).abs() < 1e-6 && (q * Vec3::Z).distance(normal) < 1e-5);
        let s = cloud.scale(0);
        assert!(s.z * NORMAL_FLATTENING * 0.99 < s.x.max(s.y) && s.x > 0.014 && s.y < 0.026);
    }
}
