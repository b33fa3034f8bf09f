//! A cache of extracted meshes keyed by what determines them: the scene file's bytes, the
//! cameras and the extraction options.
//!
//! The key is FNV-1a 64 ([`crate::hash::fnv1a64`]) of the text
//! `v{CACHE_VERSION} scene {fnv1a64(file bytes)} options {opts:?} cameras {cameras:?}`. Rust
//! prints an `f32` with the shortest digits that read back to the same bits, so equal
//! options always give equal text. [`CACHE_VERSION`] is bumped whenever the pipeline's output
//! changes for the same inputs. The mesh is stored as `<cache>/<scene stem>-<key>.glb`, written
//! atomically. A cached file that no longer loads is rebuilt.

use std::path::{Path, PathBuf};

use super::{ExtractError, ExtractOptions, ExtractReport, Stage, extract_mesh};
use crate::hash::fnv1a64;
use crate::mesh::export::{ExportError, write_mesh};
use crate::mesh::{CollisionMesh, CollisionMeshError, load_collision_mesh};
use crate::scene::Camera;
use crate::splat::GaussianCloud;

/// Version of the extraction output, part of every key.
pub const CACHE_VERSION: u32 = 1;
/// Environment variable naming the cache folder.
pub const CACHE_DIR_ENV: &str = "SPLAT_WEATHER_CACHE";

/// Errors of [`mesh_for_scene`].
#[derive(Debug, thiserror::Error)]
pub enum CacheError {
    /// The scene file or the cache folder could not be read or made.
    #[error("{path}: {action}: {source}", path = path.display())]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// What failed.
        action: &'static str,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// Extraction failed.
    #[error(transparent)]
    Extract(#[from] ExtractError),
    /// Writing the mesh failed.
    #[error(transparent)]
    Export(#[from] ExportError),
    /// The written mesh does not load.
    #[error(transparent)]
    Load(#[from] CollisionMeshError),
}

/// The mesh of a scene, from the cache or freshly extracted.
#[derive(Debug, Clone)]
pub struct SceneMesh {
    /// The collision mesh.
    pub mesh: CollisionMesh,
    /// Where it is stored.
    pub path: PathBuf,
    /// True when an existing file was reused.
    pub reused: bool,
    /// The extraction report (`None` when reused).
    pub report: Option<ExtractReport>,
}

/// The cache folder: `$SPLAT_WEATHER_CACHE`, else `$XDG_CACHE_HOME/bevy_splat_weather/meshes`,
/// else `$HOME/.cache/bevy_splat_weather/meshes`, else one under the temporary folder.
pub fn default_cache_dir() -> PathBuf {
    let var = |k: &str| std::env::var_os(k).filter(|v| !v.is_empty()).map(PathBuf::from);
    if let Some(dir) = var(CACHE_DIR_ENV) {
        return dir;
    }
    let base =
        var("XDG_CACHE_HOME").or_else(|| var("HOME").map(|h| h.join(".cache"))).unwrap_or_else(std::env::temp_dir);
    base.join("bevy_splat_weather").join("meshes")
}

/// The cache key of a scene whose file bytes hash to `scene_hash` (see the module notes).
pub fn cache_key(scene_hash: u64, cameras: &[Camera], opts: &ExtractOptions) -> u64 {
    let text = format!("v{CACHE_VERSION} scene {scene_hash:016x} options {opts:?} cameras {cameras:?}");
    fnv1a64(text.as_bytes())
}

/// Where the mesh of `scene_path` with `key` is stored under `cache_dir`.
pub fn cached_mesh_path(cache_dir: &Path, scene_path: &Path, key: u64) -> PathBuf {
    let stem = scene_path.file_stem().and_then(|s| s.to_str()).unwrap_or("scene");
    let stem: String = stem.chars().map(|c| if c.is_ascii_alphanumeric() || c == '-' { c } else { '_' }).collect();
    cache_dir.join(format!("{stem}-{key:016x}.glb"))
}

/// The collision mesh of the scene file `scene_path` (already loaded as `cloud`): the cached
/// one when it exists and loads, else extracted with [`extract_mesh`], written to the cache
/// and loaded back.
pub fn mesh_for_scene(
    scene_path: &Path,
    cloud: &GaussianCloud,
    cameras: &[Camera],
    opts: &ExtractOptions,
    cache_dir: &Path,
    progress: &mut dyn FnMut(Stage, usize, usize),
) -> Result<SceneMesh, CacheError> {
    let io = |path: &Path, action: &'static str| {
        let path = path.to_path_buf();
        move |source| CacheError::Io { path, action, source }
    };
    let bytes = std::fs::read(scene_path).map_err(io(scene_path, "cannot read the scene"))?;
    let key = cache_key(fnv1a64(&bytes), cameras, opts);
    drop(bytes);
    let path = cached_mesh_path(cache_dir, scene_path, key);
    if path.is_file()
        && let Ok(mesh) = load_collision_mesh(&path)
    {
        return Ok(SceneMesh { mesh, path, reused: true, report: None });
    }
    let report = extract_mesh(cloud, cameras, opts, progress)?;
    std::fs::create_dir_all(cache_dir).map_err(io(cache_dir, "cannot create the cache folder"))?;
    write_mesh(&path, &report.mesh, Some(&report.normals))?;
    let mesh = load_collision_mesh(&path)?;
    Ok(SceneMesh { mesh, path, reused: false, report: Some(report) })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_key_changes_with_scene_options_and_cameras() {
        let opts = ExtractOptions::default();
        let base = cache_key(1, &[], &opts);
        assert_eq!(base, cache_key(1, &[], &opts.clone()));
        assert_ne!(base, cache_key(2, &[], &opts));
        assert_ne!(base, cache_key(1, &[], &ExtractOptions { voxel: 0.0041, ..opts }));
        let cam = Camera::look_at(glam::Vec3::Z, glam::Vec3::ZERO, glam::Vec3::Y, 16, 16, 1.0);
        assert_ne!(base, cache_key(1, &[cam], &opts));
        let p = cached_mesh_path(Path::new("/c"), Path::new("/s/my scene.ply"), 0xab);
        assert_eq!(p, Path::new("/c/my_scene-00000000000000ab.glb"));
    }
}
