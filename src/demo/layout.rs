//! Where the demo scene's objects stand and what they are made of: a 6 × 6 m undulating
//! ground patch, a park bench, a tree and a rock, each as exact triangle meshes.
//!
//! Frame: y-up metres, the ground patch centred on the origin. The bench faces +z (towards
//! the default camera); the tree stands behind it to the right, the rock to the left.
//! Objects are sunk a little into the ground so the heightfield's undulation never leaves
//! them floating; the buried parts stay in the mesh but get no Gaussians.

use glam::{Affine3A, Quat, UVec2, Vec2, Vec3};

use super::appearance::{Material, WaveNoise};
use super::sampling::{Hider, Surface};
use crate::mesh::{TriangleMesh, box_mesh, cylinder, ellipsoid, grid_patch};
use crate::rng::SplitMix64;

/// Side of the square ground patch, metres.
pub(super) const GROUND_SIZE: f32 = 6.0;
/// Quads per side of the ground heightfield: 12.5 cm cells resolve the undulation
/// (wavelength ≥ 1.5 m) with a chord error under a millimetre.
const GROUND_CELLS: u32 = 48;
/// Peak height of the ground's undulation, metres: gentle (slopes under ~12 %).
const GROUND_UNDULATION: f32 = 0.05;
/// Wavelength of the ground's longest undulation, metres.
const GROUND_WAVELENGTH: f32 = 3.0;

/// Bench placement (xz of the seat centre) and yaw about +y.
const BENCH_POSITION: Vec2 = Vec2::new(-0.35, 0.65);
const BENCH_YAW: f32 = 0.22;
/// Top of the seat above the ground, metres (a standard park bench).
const SEAT_HEIGHT: f32 = 0.45;
/// Length of the slats, metres.
const BENCH_LENGTH: f32 = 1.6;
const SEAT_SLATS: usize = 4;
/// Cross-section of one seat slat (width along z, thickness along y) and the gap between.
const SLAT_WIDTH: f32 = 0.085;
const SLAT_THICKNESS: f32 = 0.03;
const SLAT_GAP: f32 = 0.015;
const BACK_SLATS: usize = 3;
/// Height of one backrest slat across its face, its thickness and the gap between slats.
const BACK_SLAT_HEIGHT: f32 = 0.09;
const BACK_SLAT_THICKNESS: f32 = 0.025;
const BACK_SLAT_GAP: f32 = 0.025;
/// Backward lean of the backrest, radians (≈ 12°).
const BACK_TILT: f32 = 0.21;
/// Square cross-section of the iron frame bars, metres.
const FRAME_BAR: f32 = 0.045;
/// Frame distance from each slat end, metres.
const FRAME_INSET: f32 = 0.14;
/// Depth the legs reach below the nominal ground, metres: more than the height change of
/// the undulation across the bench's footprint (slope × half-length ≈ 0.1 × 0.7 m).
const LEG_BURY: f32 = 0.12;

/// Tree placement (xz of the trunk axis).
const TREE_POSITION: Vec2 = Vec2::new(1.45, -1.15);
/// Trunk radius and visible height above the ground, metres.
const TRUNK_RADIUS: f32 = 0.12;
const TRUNK_HEIGHT: f32 = 2.0;
/// Trunk length buried below the ground surface, metres.
const TRUNK_BURY: f32 = 0.2;
/// Facets of the trunk prism: 20 keeps the area within 1 % of the true cylinder.
const TRUNK_SEGMENTS: u32 = 20;
/// Foliage clusters: name, centre offset from the trunk's ground point, radii, tint.
const FOLIAGE: [(&str, Vec3, Vec3, Vec3); 4] = [
    ("foliage crown", Vec3::new(0.0, 2.35, 0.0), Vec3::new(0.85, 0.70, 0.80), Vec3::new(0.20, 0.40, 0.13)),
    ("foliage east", Vec3::new(0.55, 2.05, 0.30), Vec3::new(0.60, 0.50, 0.55), Vec3::new(0.27, 0.46, 0.16)),
    ("foliage west", Vec3::new(-0.52, 2.15, -0.22), Vec3::new(0.62, 0.52, 0.58), Vec3::new(0.16, 0.33, 0.11)),
    ("foliage top", Vec3::new(0.08, 2.85, -0.12), Vec3::new(0.55, 0.45, 0.50), Vec3::new(0.30, 0.49, 0.18)),
];
/// Latitude bands and meridians of a foliage ellipsoid (≈ 1.5 % area error).
const FOLIAGE_RINGS: u32 = 12;
const FOLIAGE_SEGMENTS: u32 = 24;

/// Rock placement (xz), yaw, radii and how far its centre sits above the ground.
const ROCK_POSITION: Vec2 = Vec2::new(-1.75, -0.85);
const ROCK_YAW: f32 = 0.6;
const ROCK_RADII: Vec3 = Vec3::new(0.55, 0.38, 0.45);
const ROCK_CENTER_HEIGHT: f32 = 0.12;
/// Radial displacement of the rock's vertices, as a fraction of the radius: enough to
/// read as irregular, small enough that the smooth noise cannot fold the surface.
const ROCK_ROUGHNESS: f32 = 0.2;
/// Wavelength of the rock's displacement over the unit sphere of directions.
const ROCK_NOISE_WAVELENGTH: f32 = 1.6;
const ROCK_RINGS: u32 = 16;
const ROCK_SEGMENTS: u32 = 32;

/// Relative Gaussian densities per visible m²: the ground is seen from afar and is big;
/// the bench and trunk are small, close and sharp-edged, so they get more.
const GROUND_DENSITY: f32 = 1.0;
const WOOD_DENSITY: f32 = 6.0;
const METAL_DENSITY: f32 = 8.0;
const BARK_DENSITY: f32 = 4.5;
const LEAF_DENSITY: f32 = 4.0;
const STONE_DENSITY: f32 = 4.0;

/// The seeded undulating ground: height of the surface at (x, z).
#[derive(Debug, Clone)]
pub(super) struct Terrain {
    noise: WaveNoise,
}

impl Terrain {
    pub(super) fn new(rng: &mut SplitMix64) -> Self {
        Self { noise: WaveNoise::planar(rng, GROUND_WAVELENGTH, 2) }
    }

    /// Height of the ground at (x, z), metres.
    pub(super) fn height(&self, x: f32, z: f32) -> f32 {
        GROUND_UNDULATION * self.noise.at(Vec3::new(x, 0.0, z))
    }
}

/// Centre (xz) and radius of the tree crown's footprint, for the shade on the ground.
pub(super) fn canopy_footprint() -> (Vec2, f32) {
    (TREE_POSITION, 1.4)
}

/// Centre (xz) and radius of the worn earth in front of the bench.
pub(super) fn worn_ground() -> (Vec2, f32) {
    (BENCH_POSITION + Vec2::new(0.0, 0.55), 0.9)
}

/// Every surface of the scene, in a fixed order: ground, bench (wood, metal), trunk,
/// foliage clusters, rock.
pub(super) fn lay_out_surfaces(terrain: &Terrain, rng: &mut SplitMix64) -> Vec<Surface> {
    let mut surfaces = vec![ground(terrain)];
    surfaces.extend(bench(terrain));
    surfaces.extend(tree(terrain));
    surfaces.push(rock(terrain, rng));
    surfaces
}

fn ground(terrain: &Terrain) -> Surface {
    let mesh =
        grid_patch(Vec3::ZERO, Vec2::splat(GROUND_SIZE), UVec2::splat(GROUND_CELLS), |x, z| terrain.height(x, z));
    let (center, radii) = rock_ellipsoid(terrain);
    Surface {
        name: "ground",
        mesh,
        material: Material::Ground,
        density: GROUND_DENSITY,
        // The ground under the rock is never seen: skip the rock's sure interior.
        hidden_by: vec![Hider::InsideEllipsoid(center, radii * (1.0 - ROCK_ROUGHNESS))],
    }
}

/// The bench as two surfaces, wooden slats and iron frame, in its own frame (x along the
/// slats, +z the front, y up from the ground) and then placed.
fn bench(terrain: &Terrain) -> [Surface; 2] {
    let rotation = Quat::from_rotation_y(BENCH_YAW);
    let feet = [-1.0f32, 1.0].map(|side| [-1.0f32, 1.0].map(|front| Vec3::new(side * 0.7, 0.0, front * 0.2)));
    let heights = feet.as_flattened().iter().map(|&f| {
        let w = Vec3::new(BENCH_POSITION.x, 0.0, BENCH_POSITION.y) + rotation * f;
        terrain.height(w.x, w.z)
    });
    let base_y = heights.sum::<f32>() / 4.0;
    let place = Affine3A::from_rotation_translation(rotation, Vec3::new(BENCH_POSITION.x, base_y, BENCH_POSITION.y));
    let grain_axis = rotation * Vec3::X;
    [
        Surface {
            name: "bench wood",
            mesh: bench_slats().transformed(place),
            material: Material::WeatheredWood { grain_axis },
            density: WOOD_DENSITY,
            hidden_by: vec![],
        },
        Surface {
            name: "bench metal",
            mesh: bench_frame().transformed(place),
            material: Material::DarkMetal,
            density: METAL_DENSITY,
            hidden_by: vec![Hider::BelowGround],
        },
    ]
}

fn seat_depth() -> f32 {
    SEAT_SLATS as f32 * SLAT_WIDTH + (SEAT_SLATS - 1) as f32 * SLAT_GAP
}

/// Rotation of the backrest (leaning back: its up axis tips towards −z) and the point on
/// the back edge of the seat it rises from.
fn backrest_frame() -> (Quat, Vec3) {
    (Quat::from_rotation_x(-BACK_TILT), Vec3::new(0.0, SEAT_HEIGHT + 0.05, -0.5 * seat_depth() - 0.02))
}

fn bench_slats() -> TriangleMesh {
    let mut mesh = TriangleMesh::new();
    let half_len = 0.5 * BENCH_LENGTH;
    for i in 0..SEAT_SLATS {
        let z = 0.5 * seat_depth() - 0.5 * SLAT_WIDTH - i as f32 * (SLAT_WIDTH + SLAT_GAP);
        let center = Vec3::new(0.0, SEAT_HEIGHT - 0.5 * SLAT_THICKNESS, z);
        mesh.append(&box_mesh(center, Vec3::new(half_len, 0.5 * SLAT_THICKNESS, 0.5 * SLAT_WIDTH), Quat::IDENTITY));
    }
    let (tilt, pivot) = backrest_frame();
    for j in 0..BACK_SLATS {
        let along = 0.5 * BACK_SLAT_HEIGHT + j as f32 * (BACK_SLAT_HEIGHT + BACK_SLAT_GAP);
        let half = Vec3::new(half_len, 0.5 * BACK_SLAT_HEIGHT, 0.5 * BACK_SLAT_THICKNESS);
        mesh.append(&box_mesh(pivot + tilt * (Vec3::Y * along), half, tilt));
    }
    mesh
}

/// Per side: a front leg, a rear leg, a rail under the seat and a backrest upright.
fn bench_frame() -> TriangleMesh {
    let mut mesh = TriangleMesh::new();
    let (tilt, pivot) = backrest_frame();
    let behind_back = tilt * (-Vec3::Z * (0.5 * BACK_SLAT_THICKNESS + 0.5 * FRAME_BAR));
    let upright_base = pivot + behind_back - tilt * (Vec3::Y * 0.03);
    let back_length = BACK_SLATS as f32 * (BACK_SLAT_HEIGHT + BACK_SLAT_GAP) + 0.03;
    let under_seat = SEAT_HEIGHT - SLAT_THICKNESS;
    let front_z = 0.5 * seat_depth() - 0.05;
    let bar = 0.5 * FRAME_BAR;
    for side in [-1.0f32, 1.0] {
        let x = side * (0.5 * BENCH_LENGTH - FRAME_INSET);
        mesh.append(&vertical_bar(Vec3::new(x, -LEG_BURY, front_z), under_seat + LEG_BURY));
        mesh.append(&vertical_bar(Vec3::new(x, -LEG_BURY, upright_base.z), upright_base.y + LEG_BURY));
        let rail_span = front_z - upright_base.z;
        let rail_center = Vec3::new(x, under_seat - bar, 0.5 * (front_z + upright_base.z));
        mesh.append(&box_mesh(rail_center, Vec3::new(bar, bar, 0.5 * rail_span + bar), Quat::IDENTITY));
        let upright_center = Vec3::new(x, upright_base.y, upright_base.z) + tilt * (Vec3::Y * 0.5 * back_length);
        mesh.append(&box_mesh(upright_center, Vec3::new(bar, 0.5 * back_length, bar), tilt));
    }
    mesh
}

/// A square frame bar standing on `foot`, `height` tall.
fn vertical_bar(foot: Vec3, height: f32) -> TriangleMesh {
    let half = Vec3::new(0.5 * FRAME_BAR, 0.5 * height, 0.5 * FRAME_BAR);
    box_mesh(foot + Vec3::Y * (0.5 * height), half, Quat::IDENTITY)
}

/// The trunk, then one surface per foliage cluster; a cluster hides what is inside the others.
fn tree(terrain: &Terrain) -> Vec<Surface> {
    let ground_y = terrain.height(TREE_POSITION.x, TREE_POSITION.y);
    let root = Vec3::new(TREE_POSITION.x, ground_y, TREE_POSITION.y);
    let clusters: Vec<(Vec3, Vec3)> = FOLIAGE.iter().map(|&(_, offset, radii, _)| (root + offset, radii)).collect();
    let trunk_base = root - Vec3::Y * TRUNK_BURY;
    let mut trunk_hidden = vec![Hider::BelowGround];
    trunk_hidden.extend(clusters.iter().map(|&(c, r)| Hider::InsideEllipsoid(c, r)));
    let mut surfaces = vec![Surface {
        name: "tree trunk",
        mesh: cylinder(trunk_base, TRUNK_RADIUS, TRUNK_HEIGHT + TRUNK_BURY, TRUNK_SEGMENTS),
        material: Material::Bark,
        density: BARK_DENSITY,
        hidden_by: trunk_hidden,
    }];
    for (i, &(name, _, _, tint)) in FOLIAGE.iter().enumerate() {
        let (center, radii) = clusters[i];
        let others = clusters.iter().enumerate().filter(|&(j, _)| j != i);
        surfaces.push(Surface {
            name,
            mesh: ellipsoid(center, radii, FOLIAGE_RINGS, FOLIAGE_SEGMENTS),
            material: Material::Leaves { tint },
            density: LEAF_DENSITY,
            hidden_by: others.map(|(_, &(c, r))| Hider::InsideEllipsoid(c, r)).collect(),
        });
    }
    surfaces
}

/// Centre and nominal radii of the rock before displacement (axis-aligned; the yaw only
/// matters for the displaced surface).
fn rock_ellipsoid(terrain: &Terrain) -> (Vec3, Vec3) {
    let y = terrain.height(ROCK_POSITION.x, ROCK_POSITION.y) + ROCK_CENTER_HEIGHT;
    let r = ROCK_RADII.min_element();
    (Vec3::new(ROCK_POSITION.x, y, ROCK_POSITION.y), Vec3::splat(r))
}

/// A closed ellipsoid with every vertex pushed radially by smooth seeded noise, then
/// turned and set into the ground.
fn rock(terrain: &Terrain, rng: &mut SplitMix64) -> Surface {
    let noise = WaveNoise::spatial(rng, ROCK_NOISE_WAVELENGTH, 3);
    let mut mesh = ellipsoid(Vec3::ZERO, ROCK_RADII, ROCK_RINGS, ROCK_SEGMENTS);
    for p in &mut mesh.positions {
        *p *= 1.0 + ROCK_ROUGHNESS * noise.at(p.normalize_or_zero());
    }
    let (center, _) = rock_ellipsoid(terrain);
    let mesh = mesh.transformed(Affine3A::from_rotation_translation(Quat::from_rotation_y(ROCK_YAW), center));
    Surface {
        name: "rock",
        mesh,
        material: Material::Stone,
        density: STONE_DENSITY,
        hidden_by: vec![Hider::BelowGround],
    }
}
