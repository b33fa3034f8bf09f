//! The fuzz seeds: the real files of `../shared/testdata` cut down to a few hundred records
//! with their own headers (so mutants parse in microseconds and millions fit in a long run),
//! and files this crate writes for the formats the test data has no sample of.

use bevy_splat_weather::bake::BakedEffect;
use bevy_splat_weather::dynamics::{DynamicsConfig, NeuralDynamics};
use bevy_splat_weather::effects::trajectory::checkpoint::checkpoint_path;
use bevy_splat_weather::effects::trajectory::{TrajectoryFileWriter, TrajectoryWriter};
use bevy_splat_weather::mesh::export::ply_bytes;
use bevy_splat_weather::mesh::gltf::parse_gltf;
use bevy_splat_weather::mesh::{box_mesh, ellipsoid};
use glam::{Quat, Vec3};

use crate::common::weather::{block_simulation, simulate, small};
use crate::common::{testdata, testdata_bytes};

/// Bytes per value of a PLY scalar type.
fn ply_type_size(t: &str) -> Option<usize> {
    Some(match t {
        "char" | "uchar" | "int8" | "uint8" => 1,
        "short" | "ushort" | "int16" | "uint16" => 2,
        "int" | "uint" | "float" | "int32" | "uint32" | "float32" => 4,
        "double" | "float64" => 8,
        _ => return None,
    })
}

/// A binary PLY cut to the first `keep(element)` records of each element, its header's
/// counts rewritten (every other header line kept as the file has it).
pub fn shrink_ply(bytes: &[u8], keep: impl Fn(&str) -> usize) -> Vec<u8> {
    let end = bytes.windows(11).position(|w| w == b"end_header\n").expect("a PLY header") + 11;
    let header = std::str::from_utf8(&bytes[..end]).expect("an ASCII header");
    let mut elements: Vec<(String, usize, usize)> = Vec::new(); // name, count, record bytes
    let mut out = String::new();
    for line in header.lines() {
        let words: Vec<&str> = line.split_whitespace().collect();
        match words.as_slice() {
            ["element", name, count] => {
                let count: usize = count.parse().expect("a count");
                let kept = keep(name).min(count);
                elements.push(((*name).to_owned(), count, 0));
                out.push_str(&format!("element {name} {kept}\n"));
                continue;
            }
            ["property", t, _] => {
                let e = elements.last_mut().expect("a property after an element");
                e.2 += ply_type_size(t).expect("a scalar property");
            }
            _ => {}
        }
        out.push_str(line);
        out.push('\n');
    }
    let mut shrunk = out.into_bytes();
    let mut at = end;
    for (name, count, record) in &elements {
        let kept = keep(name).min(*count);
        shrunk.extend_from_slice(&bytes[at..at + kept * record]);
        at += count * record;
    }
    shrunk
}

/// Seeds of one reader; `None` when the test data they come from is absent (skipped, or a
/// failure under CI, as [`testdata`] says).
pub type Seeds = Option<Vec<Vec<u8>>>;

pub fn inria_ply() -> Seeds {
    let fox = testdata_bytes("splats/fox.ply")?;
    let kacy = testdata_bytes("splats/kacy_iter7000.ply")?;
    Some(vec![shrink_ply(&fox, |_| 200), shrink_ply(&kacy, |_| 40)])
}

pub fn compressed_ply() -> Seeds {
    let guitar = testdata_bytes("splats/guitar.compressed.ply")?;
    Some(vec![shrink_ply(&guitar, |e| if e == "chunk" { 2 } else { 512 })])
}

pub fn dot_splat() -> Seeds {
    Some(vec![testdata_bytes("formats/st_minimal.splat")?])
}

pub fn spz() -> Seeds {
    ["raw", "v2", "v3", "v4"].iter().map(|v| testdata_bytes(&format!("formats/st_minimal-{v}.spz"))).collect()
}

pub fn gltf() -> Seeds {
    Some(vec![testdata_bytes("meshes/torus.glb")?])
}

fn torus() -> Option<bevy_splat_weather::mesh::TriangleMesh> {
    let path = testdata("meshes/torus.glb")?;
    let bytes = std::fs::read(&path).expect("read torus.glb");
    Some(parse_gltf(&bytes, "torus.glb", None).expect("torus.glb loads").mesh)
}

pub fn ply_mesh() -> Seeds {
    let torus = torus()?;
    let normals = torus.vertex_normals();
    Some(vec![
        ply_bytes(&torus, Some(&normals)).expect("ply"),
        ply_bytes(&box_mesh(Vec3::ONE, Vec3::ONE, Quat::IDENTITY), None).expect("ply"),
    ])
}

pub fn obj() -> Seeds {
    let torus = torus()?;
    let small = ellipsoid(Vec3::ZERO, Vec3::new(1.0, 0.5, 0.25), 4, 6);
    Some(vec![torus.to_obj_string().into_bytes(), small.to_obj_string().into_bytes()])
}

pub fn cameras_json() -> Seeds {
    let text = testdata_bytes("cameras/bicycle_cameras.json")?;
    let all: serde_json::Value = serde_json::from_slice(&text).expect("cameras.json parses");
    let first: Vec<serde_json::Value> = all.as_array().expect("an array").iter().take(6).cloned().collect();
    Some(vec![serde_json::to_vec_pretty(&first).expect("json")])
}

pub fn weather_ron() -> Seeds {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/effects");
    let seeds = ["snowfall", "rainfall", "sandstorm", "fog"]
        .iter()
        .map(|n| std::fs::read(dir.join(format!("{n}.weather.ron"))).expect("a built-in preset"))
        .collect();
    Some(seeds)
}

pub fn baked_ron() -> Seeds {
    let config = DynamicsConfig {
        hidden: 8,
        position_embedding: 6,
        velocity_embedding: 6,
        time_embedding: 6,
        ..DynamicsConfig::default()
    };
    let metadata = crate::common::baked::metadata();
    let preset = bevy_splat_weather::effects::builtin_preset("snowfall").expect("preset");
    let baked = BakedEffect::new(preset, NeuralDynamics::new(config, 7), metadata);
    Some(vec![baked.to_ron_string().into_bytes()])
}

pub fn wtraj() -> Seeds {
    let mut seeds = Vec::new();
    for (name, version) in [("snowfall", 3), ("rainfall", 3), ("rainfall", 2)] {
        let mut p = small(name, 12);
        p.frames = 6;
        let (header, records) = simulate(&p, 6, 1);
        let mut w = TrajectoryWriter::with_version(Vec::new(), &header, version).expect("writer");
        records.iter().for_each(|r| w.write_frame(r).expect("frame"));
        seeds.push(w.finish().expect("finish"));
    }
    Some(seeds)
}

pub fn checkpoint() -> Seeds {
    let dir = tempfile::tempdir().expect("temp dir");
    let out = dir.path().join("run.wtraj");
    let mut p = small("rainfall", 8);
    (p.frames, p.grid_resolution) = (8, 16);
    if let Some(w) = p.collision.wetness.as_mut() {
        w.resolution = 16;
    }
    let mut sim = block_simulation(&p, 2);
    let header = crate::common::weather::block_header(&p, p.frames, 2);
    let mut w = TrajectoryFileWriter::create_resumable(&out, &header, 0).expect("writer");
    for _ in 0..4 {
        w.write_frame(&sim.step().expect("step").record).expect("frame");
    }
    w.checkpoint(&mut sim).expect("checkpoint");
    Some(vec![std::fs::read(checkpoint_path(&out)).expect("read the checkpoint")])
}
