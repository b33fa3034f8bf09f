//! `CollisionMesh` through the public API: the BVH against brute force, the inside test
//! against analytic shapes, snapping never ending inside, and the glTF / PLY / OBJ loaders
//! with their errors.

mod common;

use std::path::Path;
use std::sync::OnceLock;

use bevy_splat_weather::demo::{DemoScene, DemoSceneOptions, build_demo_scene};
use bevy_splat_weather::glam::{Affine3A, EulerRot, Mat4, Quat, Vec3};
use bevy_splat_weather::mesh::{
    CollisionMesh, CollisionMeshError, MeshFormat, TriangleMesh, box_mesh, ellipsoid, load_collision_mesh,
    read_mesh_file,
};
use bevy_splat_weather::rng::SplitMix64;

/// Random queries per mesh compared with brute force.
const BRUTE_FORCE_QUERIES: usize = 2_000;
/// Relative tolerance on distances: both sides run the same f32 point–triangle test, so
/// they agree far closer than this.
const DISTANCE_TOLERANCE: f32 = 1e-5;

fn demo() -> &'static DemoScene {
    static SCENE: OnceLock<DemoScene> = OnceLock::new();
    SCENE.get_or_init(|| build_demo_scene(&DemoSceneOptions { seed: 0, target_gaussians: 10_000 }))
}

fn v3(rng: &mut SplitMix64) -> Vec3 {
    Vec3::new(rng.next_f32(), rng.next_f32(), rng.next_f32())
}

/// Queries a third each near the surface (a random surface point moved a few cm along
/// its normal, either side), uniform inside the bounds, and far outside them.
fn queries(mesh: &TriangleMesh, n: usize, seed: u64) -> Vec<Vec3> {
    let mut rng = SplitMix64::new(seed);
    let bounds = mesh.bounds().expect("vertices");
    let size = bounds.size().max_element();
    (0..n)
        .map(|k| match k % 3 {
            0 => {
                let t = rng.below(mesh.triangle_count() as u32) as usize;
                let [a, b, c] = mesh.triangle(t);
                let (mut u, mut v) = (rng.next_f32(), rng.next_f32());
                if u + v > 1.0 {
                    (u, v) = (1.0 - u, 1.0 - v);
                }
                a + u * (b - a) + v * (c - a) + mesh.face_normal(t) * (0.02 * size * rng.normal_f32())
            }
            1 => bounds.min + bounds.size() * v3(&mut rng),
            _ => bounds.center() + (v3(&mut rng) - 0.5) * 6.0 * size,
        })
        .collect()
}

fn assert_matches_brute_force(mesh: &TriangleMesh, seed: u64) {
    let collision = CollisionMesh::new(mesh.clone()).expect("usable mesh");
    let points = queries(mesh, BRUTE_FORCE_QUERIES, seed);
    let hits = collision.closest_points(&points);
    for (p, hit) in points.iter().zip(&hits) {
        let (q, d, t) = mesh.closest_point(*p).expect("non-empty");
        assert!((hit.distance - d).abs() <= DISTANCE_TOLERANCE * d.max(1e-3), "query {p}: {} vs {d}", hit.distance);
        assert!(hit.point.distance(q) <= DISTANCE_TOLERANCE * d.max(1.0), "query {p}: {} vs {q}", hit.point);
        assert_eq!(hit.triangle, t, "ties go to the lowest index, as in brute force");
        assert_eq!(hit.normal, mesh.face_normal(t));
    }
}

/// A closed torus about +y: `rings` around the tube's centre circle, `sides` around the tube.
fn torus(major: f32, minor: f32, rings: u32, sides: u32) -> TriangleMesh {
    let mut mesh = TriangleMesh::new();
    for i in 0..rings {
        let phi = std::f32::consts::TAU * i as f32 / rings as f32;
        for j in 0..sides {
            let theta = std::f32::consts::TAU * j as f32 / sides as f32;
            let r = major + minor * theta.cos();
            mesh.push_vertex(Vec3::new(r * phi.cos(), minor * theta.sin(), -r * phi.sin()));
        }
    }
    let at = |i: u32, j: u32| (i % rings) * sides + (j % sides);
    for i in 0..rings {
        for j in 0..sides {
            mesh.push_triangle([at(i, j), at(i + 1, j), at(i + 1, j + 1)]);
            mesh.push_triangle([at(i, j), at(i + 1, j + 1), at(i, j + 1)]);
        }
    }
    mesh
}

#[test]
fn bvh_matches_brute_force_on_the_demo_scene() {
    assert_matches_brute_force(&demo().mesh, 1);
}

#[test]
fn bvh_matches_brute_force_on_a_torus_and_a_rotated_box() {
    let t = torus(1.0, 0.25, 48, 24);
    assert!(t.is_closed() && t.signed_volume() > 0.0, "the test torus is closed and wound outward");
    assert_matches_brute_force(&t, 2);
    assert_matches_brute_force(
        &box_mesh(Vec3::new(0.3, -1.0, 2.0), Vec3::new(1.0, 0.2, 0.5), Quat::from_rotation_x(0.7)),
        3,
    );
}

#[test]
fn inside_test_agrees_with_analytic_box_and_sphere_containment() {
    let rotation = Quat::from_euler(EulerRot::YXZ, 0.4, -0.3, 0.2);
    let (center, half) = (Vec3::new(0.5, 1.0, -0.5), Vec3::new(0.8, 0.3, 0.5));
    let cube = CollisionMesh::new(box_mesh(center, half, rotation)).expect("box");
    // A UV sphere of 32 segments and 16 rings deviates from the true sphere by < 2 %:
    // points within 3 % of the radius of the surface are not compared.
    let sphere = CollisionMesh::new(ellipsoid(Vec3::ZERO, Vec3::ONE, 16, 32)).expect("sphere");
    let mut rng = SplitMix64::new(4);
    for _ in 0..2_000 {
        let p = center + (v3(&mut rng) - 0.5) * 2.4;
        let local = rotation.inverse() * (p - center);
        assert_eq!(cube.contains(p), local.abs().cmplt(half).all(), "box, {p}");
        let s = (v3(&mut rng) - 0.5) * 2.6;
        if (s.length() - 1.0).abs() > 0.03 {
            assert_eq!(sphere.contains(s), s.length() < 1.0, "sphere, {s}");
        }
    }
    let torus = CollisionMesh::new(torus(1.0, 0.25, 64, 32)).expect("torus");
    assert!(torus.contains(Vec3::new(1.0, 0.0, 0.0)) && !torus.contains(Vec3::ZERO), "the hole is outside");
}

/// Generalised winding number (Jacobson et al. 2013) by brute force over triangles, with
/// the solid angle of Van Oosterom & Strackee (1983): an inside test independent of the
/// ray casting under test. Inside a union of closed, outward meshes it is ≥ 1.
fn winding_number(mesh: &TriangleMesh, triangles: std::ops::Range<usize>, p: Vec3) -> f32 {
    let sum: f64 = triangles
        .map(|t| {
            let [a, b, c] = mesh.triangle(t).map(|v| (v - p).as_dvec3());
            let (la, lb, lc) = (a.length(), b.length(), c.length());
            let det = a.dot(b.cross(c));
            let div = la * lb * lc + a.dot(b) * lc + a.dot(c) * lb + b.dot(c) * la;
            2.0 * det.atan2(div)
        })
        .sum();
    (sum / (4.0 * std::f64::consts::PI)) as f32
}

#[test]
fn snapped_points_never_end_up_inside_the_demo_bench_or_a_box() {
    let scene = demo();
    let mesh = CollisionMesh::new(scene.mesh.clone()).expect("demo mesh");
    let bench: Vec<_> =
        scene.parts.iter().filter(|p| p.name.starts_with("bench")).map(|p| p.triangles.clone()).collect();
    assert_eq!(bench.len(), 2, "bench wood and bench metal");
    let bench_mesh = TriangleMesh {
        positions: scene.mesh.positions.clone(),
        indices: bench.iter().flat_map(|r| scene.mesh.indices[r.clone()].iter().copied()).collect(),
    };
    let bounds = bench_mesh.bounds().expect("bench");
    let mut rng = SplitMix64::new(6);
    let mut pushed = 0;
    for _ in 0..600 {
        let p = bounds.min - 0.05 + (bounds.size() + 0.1) * v3(&mut rng);
        let offset = rng.range_f32(0.001, 0.01);
        let snap = mesh.nearest_surface_point_outside(p, offset);
        let w = winding_number(&bench_mesh, 0..bench_mesh.triangle_count(), snap.position);
        assert!(w < 0.5, "{p} snapped to {} inside the bench (winding number {w})", snap.position);
        assert!(!mesh.contains(snap.position));
        pushed += usize::from(snap.fallback);
    }
    eprintln!("demo bench: {pushed} of 600 snaps needed more than the face-normal offset");

    let (center, half, rotation) = (Vec3::new(0.0, 0.5, 0.0), Vec3::new(0.3, 0.5, 0.02), Quat::from_rotation_z(0.3));
    let cube = CollisionMesh::new(box_mesh(center, half, rotation)).expect("box");
    for _ in 0..600 {
        let p = center + (v3(&mut rng) - 0.5) * 1.2;
        let snap = cube.nearest_surface_point_outside(p, rng.range_f32(0.001, 0.01));
        let local = rotation.inverse() * (snap.position - center);
        assert!(!local.abs().cmplt(half).all(), "{p} snapped to {} inside the box", snap.position);
        assert!((snap.position - snap.hit.point).length() <= 0.0101, "stays at the offset on a convex box");
    }
}

#[test]
fn transformed_mesh_answers_in_the_new_space() {
    let mesh = CollisionMesh::new(torus(1.0, 0.25, 24, 12)).expect("torus");
    let affine = Affine3A::from_scale_rotation_translation(Vec3::splat(0.5), Quat::from_rotation_x(1.0), Vec3::ONE);
    let moved = mesh.transformed(affine).expect("moved");
    let p = Vec3::new(1.6, 0.2, 0.1);
    let (a, b) = (mesh.closest_point(p), moved.closest_point(affine.transform_point3(p)));
    assert!((b.distance - 0.5 * a.distance).abs() < 1e-5 && a.triangle == b.triangle);
    assert!(b.normal.distance(affine.transform_vector3(a.normal).normalize()) < 1e-5);
    assert_eq!(moved.triangle_count(), mesh.triangle_count());
}

#[test]
fn torus_glb_loads_with_its_1152_triangles() {
    let Some(path) = common::testdata("meshes/torus.glb") else { return };
    let loaded = read_mesh_file(&path).expect("torus.glb");
    assert_eq!(loaded.format, MeshFormat::Glb);
    assert_eq!((loaded.mesh.positions.len(), loaded.mesh.triangle_count()), (2_304, 1_152));
    let mesh = load_collision_mesh(&path).expect("collision mesh");
    let b = mesh.bounds();
    assert!(
        b.min.distance(Vec3::new(-1.25, -0.25, -1.25)) < 1e-3 && b.max.distance(Vec3::new(1.25, 0.25, 1.25)) < 1e-3,
        "{b:?}"
    );
    assert!(mesh.contains(Vec3::new(1.0, 0.0, 0.0)) && !mesh.contains(Vec3::ZERO));
    let hit = mesh.closest_point(Vec3::new(0.0, 2.0, 1.0));
    assert!((hit.distance - 1.75).abs() < 0.01 && hit.normal.y > 0.9, "{hit:?}");
}

// --- glTF built in the tests ---------------------------------------------------------------

fn base64(bytes: &[u8]) -> String {
    const ALPHABET: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut out = String::new();
    for chunk in bytes.chunks(3) {
        let n = chunk.iter().enumerate().fold(0u32, |acc, (i, &b)| acc | u32::from(b) << (16 - 8 * i));
        for k in 0..=chunk.len() {
            out.push(ALPHABET[(n >> (18 - 6 * k) & 63) as usize] as char);
        }
    }
    while !out.len().is_multiple_of(4) {
        out.push('=');
    }
    out
}

/// One triangle (3 FLOAT VEC3 positions, then 3 u16 indices padded to 4 bytes) as a buffer.
const TRIANGLE: [Vec3; 3] = [Vec3::new(0.0, 0.0, 0.0), Vec3::new(1.0, 0.0, 0.0), Vec3::new(0.0, 2.0, 0.5)];

fn triangle_buffer(indices: [u16; 3]) -> Vec<u8> {
    let mut bytes: Vec<u8> = TRIANGLE.iter().flat_map(|v| v.to_array()).flat_map(f32::to_le_bytes).collect();
    bytes.extend(indices.iter().flat_map(|i| i.to_le_bytes()));
    bytes.extend([0, 0]);
    bytes
}

/// A glTF document with one triangle mesh, the given nodes / scenes JSON and extra root keys;
/// `buffer_uri` None means the GLB binary chunk.
fn gltf_json(nodes: &str, extra: &str, buffer_uri: Option<String>, position_count: u32) -> String {
    let uri = buffer_uri.map(|u| format!(r#""uri": "{u}","#)).unwrap_or_default();
    format!(
        r#"{{"asset": {{"version": "2.0"}}, {extra}
  "nodes": {nodes},
  "meshes": [{{"primitives": [{{"attributes": {{"POSITION": 0}}, "indices": 1}}]}}],
  "accessors": [
    {{"bufferView": 0, "componentType": 5126, "count": {position_count}, "type": "VEC3", "min": [0, 0, 0], "max": [1, 2, 0.5]}},
    {{"bufferView": 1, "componentType": 5123, "count": 3, "type": "SCALAR"}}],
  "bufferViews": [{{"buffer": 0, "byteOffset": 0, "byteLength": 36}}, {{"buffer": 0, "byteOffset": 36, "byteLength": 6}}],
  "buffers": [{{{uri} "byteLength": 44}}]}}"#
    )
}

fn embedded(nodes: &str, extra: &str) -> String {
    let uri = format!("data:application/octet-stream;base64,{}", base64(&triangle_buffer([0, 1, 2])));
    gltf_json(nodes, extra, Some(uri), 3)
}

fn glb(json: &str, bin: &[u8]) -> Vec<u8> {
    let mut json = json.as_bytes().to_vec();
    json.resize(json.len().next_multiple_of(4), b' ');
    let total = 12 + 8 + json.len() + 8 + bin.len();
    let mut out = b"glTF".to_vec();
    for word in [2, total as u32, json.len() as u32, 0x4E4F_534A] {
        out.extend(word.to_le_bytes());
    }
    out.extend(&json);
    out.extend((bin.len() as u32).to_le_bytes());
    out.extend(0x004E_4942u32.to_le_bytes());
    out.extend(bin);
    out
}

fn write(dir: &Path, name: &str, bytes: &[u8]) -> std::path::PathBuf {
    let path = dir.join(name);
    std::fs::write(&path, bytes).expect("write test file");
    path
}

fn load_error(dir: &Path, name: &str, bytes: &[u8]) -> String {
    let path = write(dir, name, bytes);
    let e = load_collision_mesh(&path).expect_err("malformed file");
    let message = e.to_string();
    assert!(message.contains(name), "the error names the file: {message}");
    message
}

#[test]
fn gltf_node_transforms_compose_down_the_hierarchy() {
    let nodes = r#"[
      {"translation": [1, 2, 3], "rotation": [0, 0.7071067811865476, 0, 0.7071067811865476], "scale": [2, 2, 2], "children": [1]},
      {"matrix": [1,0,0,0, 0,1,0,0, 0,0,1,0, 0,0,5,1], "mesh": 0},
      {"mesh": 0, "scale": [1, 1, -1]}]"#;
    let dir = tempfile::tempdir().expect("temp dir");
    let path =
        write(dir.path(), "nodes.gltf", embedded(nodes, r#""scene": 0, "scenes": [{"nodes": [0, 2]}],"#).as_bytes());
    let loaded = read_mesh_file(&path).expect("valid glTF");
    assert_eq!(loaded.format, MeshFormat::Gltf);
    assert_eq!(loaded.mesh.triangle_count(), 2);
    let parent = Affine3A::from_scale_rotation_translation(
        Vec3::splat(2.0),
        Quat::from_rotation_y(std::f32::consts::FRAC_PI_2),
        Vec3::new(1.0, 2.0, 3.0),
    );
    let child = Affine3A::from_mat4(Mat4::from_translation(Vec3::new(0.0, 0.0, 5.0)));
    let mut instances: Vec<Vec<Vec3>> =
        (0..2).map(|t| loaded.mesh.indices[t].iter().map(|&i| loaded.mesh.positions[i as usize]).collect()).collect();
    instances.sort_by(|a, b| a[0].x.total_cmp(&b[0].x));
    // The mirrored instance: z negated, winding flipped so the face still points out.
    let mirrored: Vec<Vec3> = [0, 2, 1].iter().map(|&k| TRIANGLE[k] * Vec3::new(1.0, 1.0, -1.0)).collect();
    // Nested: v → parent · child · v, i.e. (x, y, z) → (2(z + 5) + 1, 2y + 2, −2x + 3).
    let nested: Vec<Vec3> = TRIANGLE.iter().map(|&v| (parent * child).transform_point3(v)).collect();
    assert!(nested.iter().zip(TRIANGLE).all(|(n, v)| n.distance(Vec3::new(
        2.0 * (v.z + 5.0) + 1.0,
        2.0 * v.y + 2.0,
        -2.0 * v.x + 3.0
    )) < 1e-5));
    for (got, want) in instances.iter().zip([&mirrored, &nested]) {
        assert!(got.iter().zip(want.iter()).all(|(g, w)| g.distance(*w) < 1e-5), "{got:?} vs {want:?}");
    }
}

#[test]
fn gltf_without_scenes_places_every_root_node_and_skips_lines() {
    let uri = format!("data:application/octet-stream;base64,{}", base64(&triangle_buffer([0, 1, 2])));
    let json = gltf_json(r#"[{"mesh": 0, "translation": [0, 0, 1]}]"#, "", Some(uri), 3)
        .replace(r#""indices": 1}]"#, r#""indices": 1}, {"attributes": {"POSITION": 0}, "mode": 1}]"#);
    let dir = tempfile::tempdir().expect("temp dir");
    let loaded = read_mesh_file(&write(dir.path(), "lines.gltf", json.as_bytes())).expect("valid");
    assert_eq!(loaded.mesh.triangle_count(), 1);
    assert!(loaded.mesh.positions.iter().all(|p| p.z >= 1.0));
    assert_eq!(loaded.notes.len(), 1, "{:?}", loaded.notes);
    assert!(loaded.notes[0].contains("Lines"), "{:?}", loaded.notes);
}

#[test]
fn gltf_with_an_external_buffer_reads_u8_u16_and_u32_indices() {
    let dir = tempfile::tempdir().expect("temp dir");
    for (component_type, size) in [(5121u32, 1usize), (5123, 2), (5125, 4)] {
        let mut bin: Vec<u8> = TRIANGLE.iter().flat_map(|v| v.to_array()).flat_map(f32::to_le_bytes).collect();
        for i in [2u32, 1, 0] {
            bin.extend(&i.to_le_bytes()[..size]);
        }
        let json = gltf_json(r#"[{"mesh": 0}]"#, "", Some("tri%20angle.bin".into()), 3)
            .replace(r#""componentType": 5123"#, &format!(r#""componentType": {component_type}"#))
            .replace(r#""byteLength": 6"#, &format!(r#""byteLength": {}"#, 3 * size))
            .replace(r#""byteLength": 44"#, &format!(r#""byteLength": {}"#, bin.len()));
        write(dir.path(), "tri angle.bin", &bin);
        let loaded = read_mesh_file(&write(dir.path(), "external.gltf", json.as_bytes())).expect("external buffer");
        assert_eq!(loaded.mesh.indices, vec![[2, 1, 0]], "component type {component_type}");
    }
    std::fs::remove_file(dir.path().join("tri angle.bin")).expect("remove");
    let message = load_collision_mesh(dir.path().join("external.gltf")).expect_err("missing buffer").to_string();
    assert!(message.contains("tri angle.bin") && message.contains("cannot read"), "{message}");
}

#[test]
fn glb_with_a_binary_chunk_loads_and_malformed_glbs_get_precise_errors() {
    let dir = tempfile::tempdir().expect("temp dir");
    let nodes = r#"[{"mesh": 0}]"#;
    let good = glb(&gltf_json(nodes, "", None, 3), &triangle_buffer([0, 1, 2]));
    let loaded = read_mesh_file(&write(dir.path(), "good.glb", &good)).expect("valid GLB");
    assert_eq!((loaded.format, loaded.mesh.triangle(0)), (MeshFormat::Glb, TRIANGLE));

    let mut bad_magic = good.clone();
    bad_magic[..4].copy_from_slice(b"gLTF");
    assert!(load_error(dir.path(), "magic.glb", &bad_magic).contains("bad magic 67 4c 54 46"));

    let truncated = &good[..good.len() - 10];
    let message = load_error(dir.path(), "short.glb", truncated);
    assert!(message.contains("truncated"), "{message}");
    let mut lying_chunk = good.clone();
    let total = lying_chunk.len() as u32;
    lying_chunk[8..12].copy_from_slice(&total.to_le_bytes());
    lying_chunk[12..16].copy_from_slice(&(total * 2).to_le_bytes());
    let message = load_error(dir.path(), "chunk.glb", &lying_chunk);
    assert!(message.contains("truncated chunk 0 (JSON)"), "{message}");

    let too_many = glb(&gltf_json(nodes, "", None, 4), &triangle_buffer([0, 1, 2]));
    let message = load_error(dir.path(), "accessor.glb", &too_many);
    assert!(
        message.contains("accessor 0 (POSITION of mesh 0 primitive 0): out of range")
            && message.contains("the view has 36"),
        "{message}"
    );

    let bad_index = glb(&gltf_json(nodes, "", None, 3), &triangle_buffer([0, 1, 7]));
    let message = load_error(dir.path(), "index.glb", &bad_index);
    assert!(message.contains("index 7 (entry 2) is out of range: the primitive has 3 vertices"), "{message}");
}

#[test]
fn draco_compressed_gltf_is_refused_naming_the_extension() {
    let dir = tempfile::tempdir().expect("temp dir");
    let extra =
        r#""extensionsUsed": ["KHR_draco_mesh_compression"], "extensionsRequired": ["KHR_draco_mesh_compression"],"#;
    let message = load_error(dir.path(), "draco.gltf", embedded(r#"[{"mesh": 0}]"#, extra).as_bytes());
    assert!(message.contains("KHR_draco_mesh_compression"), "{message}");
    assert!(matches!(
        load_collision_mesh(dir.path().join("draco.gltf")),
        Err(CollisionMeshError::UnsupportedExtension { .. })
    ));
}

// --- PLY and OBJ ----------------------------------------------------------------------------

/// A unit square (as one quad) and a triangle, with extra properties and an edge element.
const PLY_VERTICES: [[f32; 3]; 5] =
    [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.0], [0.5, 0.5, 1.0]];
const PLY_FACES: [&[u32]; 2] = [&[0, 1, 2, 3], &[0, 1, 4]];

fn ply_header(format: &str) -> String {
    format!(
        "ply\nformat {format} 1.0\ncomment test\nelement vertex 5\nproperty double x\nproperty float y\nproperty float z\n\
         property uchar red\nelement face 2\nproperty uchar flags\nproperty list uchar int vertex_indices\n\
         element edge 1\nproperty int vertex1\nproperty int vertex2\nend_header\n"
    )
}

fn binary_ply(big_endian: bool) -> Vec<u8> {
    let mut out = ply_header(if big_endian { "binary_big_endian" } else { "binary_little_endian" }).into_bytes();
    let mut put = |bytes: &mut [u8]| {
        if big_endian {
            bytes.reverse();
        }
        out.extend_from_slice(bytes);
    };
    for v in PLY_VERTICES {
        put(&mut f64::from(v[0]).to_le_bytes());
        put(&mut v[1].to_le_bytes());
        put(&mut v[2].to_le_bytes());
        put(&mut [200]);
    }
    for face in PLY_FACES {
        put(&mut [7]);
        put(&mut [face.len() as u8]);
        for &i in face {
            put(&mut (i as i32).to_le_bytes());
        }
    }
    put(&mut 0i32.to_le_bytes());
    put(&mut 1i32.to_le_bytes());
    out
}

#[test]
fn ply_meshes_in_ascii_and_binary_load_the_same_triangles() {
    let dir = tempfile::tempdir().expect("temp dir");
    let mut ascii = ply_header("ascii");
    for v in PLY_VERTICES {
        ascii += &format!("{} {} {} 200\n", v[0], v[1], v[2]);
    }
    ascii += "7 4 0 1 2 3\n7 3 0 1 4\n0 1\n";
    let want = read_mesh_file(&write(dir.path(), "a.ply", ascii.as_bytes())).expect("ascii").mesh;
    assert_eq!(want.indices, vec![[0, 1, 2], [0, 2, 3], [0, 1, 4]], "the quad is fanned from its first vertex");
    assert_eq!(want.positions, PLY_VERTICES.map(Vec3::from_array).to_vec());
    for (name, bytes) in [("le.ply", binary_ply(false)), ("be.ply", binary_ply(true))] {
        let loaded = read_mesh_file(&write(dir.path(), name, &bytes)).expect(name);
        assert_eq!((loaded.format, &loaded.mesh), (MeshFormat::Ply, &want), "{name}");
    }
    let obj = want.to_obj_string();
    assert_eq!(load_collision_mesh(write(dir.path(), "m.obj", obj.as_bytes())).expect("obj").mesh(), &want);
}

#[test]
fn malformed_ply_meshes_get_precise_errors() {
    let dir = tempfile::tempdir().expect("temp dir");
    let mut ascii = ply_header("ascii");
    for v in PLY_VERTICES {
        ascii += &format!("{} {} {} 200\n", v[0], v[1], v[2]);
    }
    let bad_index = ascii.clone() + "7 4 0 1 2 3\n7 3 0 1 9\n0 1\n";
    let message = load_error(dir.path(), "index.ply", bad_index.as_bytes());
    assert!(message.contains("face index 9 (triangle 2) is out of range: 5 vertices"), "{message}");
    let message = load_error(dir.path(), "short.ply", (ascii.clone() + "7 4 0 1\n").as_bytes());
    assert!(message.contains("element `face` row 0") && message.contains("ends early"), "{message}");
    let message = load_error(dir.path(), "nan.ply", ascii.replacen("0.5 0.5 1", "0.5 nan 1", 1).as_bytes());
    assert!(message.contains("element `vertex` row 4 (line 20): y = NaN is not finite"), "{message}");
    let mut lying = binary_ply(false);
    let at = lying.windows(16).position(|w| w == b"element vertex 5").expect("header");
    lying.splice(at..at + 16, b"element vertex 9".iter().copied());
    assert!(load_error(dir.path(), "lying.ply", &lying).contains("ends early"));
    let message = load_error(dir.path(), "cloud.ply", b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nend_header\n0 0 0\n");
    assert!(message.contains("no `element face`"), "{message}");
    let message = load_error(dir.path(), "what.stl", b"solid x\nendsolid\n");
    assert!(message.contains("unrecognised mesh file"), "{message}");
}

#[test]
fn gltf_buffer_uris_cannot_leave_the_files_folder() {
    let root = tempfile::tempdir().expect("temp dir");
    let dir = root.path().join("mesh");
    std::fs::create_dir(&dir).expect("mesh dir");
    std::fs::create_dir(dir.join("sub")).expect("sub dir");
    let bin = triangle_buffer([0, 1, 2]);
    // A buffer outside the mesh's folder, and one inside it.
    write(root.path(), "outside.bin", &bin);
    write(&dir.join("sub"), "inside.bin", &bin);
    let outside = root.path().join("outside.bin");
    let with_uri = |uri: &str| gltf_json(r#"[{"mesh": 0}]"#, "", Some(uri.to_owned()), 3);
    for (uri, why) in [
        ("../outside.bin", "leaves the glTF file's folder"),
        ("sub/../../outside.bin", "leaves the glTF file's folder"),
        ("%2e%2e/outside.bin", "leaves the glTF file's folder"),
        ("sub%2F..%2F..%2Foutside.bin", "leaves the glTF file's folder"),
        (outside.to_str().expect("utf-8"), "absolute path"),
        ("bad%zzescape.bin", "malformed %-escape"),
        ("nul%00.bin", "NUL"),
    ] {
        let message = load_error(&dir, "escape.gltf", with_uri(uri).as_bytes());
        assert!(message.contains(why) && message.contains("buffer 0"), "{uri}: {message}");
    }
    // A link inside the folder that points out of it is refused too.
    #[cfg(unix)]
    {
        std::os::unix::fs::symlink(&outside, dir.join("link.bin")).expect("symlink");
        let message = load_error(&dir, "link.gltf", with_uri("link.bin").as_bytes());
        assert!(message.contains("leads out of the glTF file's folder"), "{message}");
    }
    // Inside the folder, `..` that stays inside is fine.
    let path = write(&dir, "ok.gltf", with_uri("sub/../sub/inside.bin").as_bytes());
    assert_eq!(read_mesh_file(&path).expect("inside the folder").mesh.indices, vec![[0, 1, 2]]);
}

#[test]
fn gltf_buffer_sizes_are_bounded_before_reading_or_decoding() {
    let dir = tempfile::tempdir().expect("temp dir");
    // A declared length past the limit is refused before anything is read.
    let huge = embedded(r#"[{"mesh": 0}]"#, "").replace(r#""byteLength": 44"#, r#""byteLength": 4000000000"#);
    let message = load_error(dir.path(), "huge.gltf", huge.as_bytes());
    assert!(message.contains("exceeds the limit"), "{message}");
    // A data URI holding far more than its declared length is refused before decoding.
    let long = format!("data:application/octet-stream;base64,{}", "A".repeat(4000));
    let json = gltf_json(r#"[{"mesh": 0}]"#, "", Some(long), 3);
    let message = load_error(dir.path(), "long.gltf", json.as_bytes());
    assert!(message.contains("data URI holds") && message.contains("declares 44"), "{message}");
    // An external file longer than declared: only the declared bytes are read, and it loads.
    let mut bin = triangle_buffer([0, 1, 2]);
    bin.resize(1 << 20, 7);
    write(dir.path(), "padded.bin", &bin);
    let json = gltf_json(r#"[{"mesh": 0}]"#, "", Some("padded.bin".into()), 3);
    let path = write(dir.path(), "padded.gltf", json.as_bytes());
    assert_eq!(read_mesh_file(&path).expect("declared bytes").mesh.indices, vec![[0, 1, 2]]);
}
