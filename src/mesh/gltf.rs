//! glTF 2.0 (`.glb` and `.gltf`) as collision geometry: every triangle primitive of every
//! mesh instanced in the scene, in scene space.
//!
//! The JSON is parsed and validated by the `gltf` crate (Khronos glTF 2.0 specification,
//! §3.6 buffers and accessors, §3.7.2 primitive modes); everything that touches bytes is done
//! here, with checked ranges, so a malformed file gives an error naming the chunk, buffer,
//! accessor or index concerned instead of a panic:
//! - the GLB container (§4.4: 12-byte header, then a JSON and an optional BIN chunk);
//! - buffers: the BIN chunk, base64 `data:` URIs (decoded here) or files next to the `.gltf`.
//!   A buffer URI is percent-decoded (RFC 3986 §2.1) and must stay inside the file's folder:
//!   an absolute path, a `..` that climbs out or a link that leads out is refused, so a mesh
//!   cannot read arbitrary files. Every buffer's declared `byteLength` is bounded by
//!   [`MAX_BUFFER_BYTES`] before anything is read or decoded, a data URI longer than its
//!   declared length is refused before decoding, and only the declared bytes of a file are
//!   read;
//! - accessors: `FLOAT VEC3` positions, `UNSIGNED_BYTE/SHORT/INT` indices, with strides; each
//!   range is checked against its buffer view and buffer before anything is allocated.
//!
//! The scene: the default scene (`scene`), else every scene, else every root node, else
//! (no nodes at all) every mesh untransformed. Node transforms compose down the hierarchy
//! (`world = parent · T · R · S`, or the node's matrix). TRIANGLES, TRIANGLE_STRIP and
//! TRIANGLE_FAN become triangles (strips alternate winding as §3.7.2.1 prescribes; the
//! degenerate triangles strips use as joints are dropped); POINTS and LINES* are skipped
//! with a note. Files that *require* a compression extension (Draco, meshopt) are refused
//! with an error naming it: their accessors hold no plain data.

use std::collections::HashSet;
use std::io::Read;
use std::path::{Component, Path, PathBuf};

use glam::{Affine3A, Mat4, Quat, Vec3};
use gltf::accessor::{DataType, Dimensions};
use gltf::mesh::Mode;

use super::TriangleMesh;
use super::collision::{CollisionMeshError, LoadedMesh, MeshFormat};

/// Extensions that change how geometry is stored; a file requiring one cannot be read as
/// plain accessors.
pub const GEOMETRY_EXTENSIONS: [&str; 4] =
    ["KHR_draco_mesh_compression", "EXT_meshopt_compression", "KHR_mesh_quantization", "EXT_mesh_gpu_instancing"];
/// Most vertices a file may expand to once every mesh instance is placed: far beyond any
/// collision mesh we simulate against (2DGS meshes have ≤ ~10 M), so a file past it is one
/// mesh instanced absurdly often, and is refused before it exhausts memory.
pub const MAX_SCENE_VERTICES: usize = 1 << 27;

/// Largest buffer a glTF file may declare: 1 GiB holds ~45 M triangles as f32 positions and
/// u32 indices, beyond any collision mesh we simulate against; a larger `byteLength` is
/// refused before any allocation.
pub const MAX_BUFFER_BYTES: usize = 1 << 30;

const GLB_MAGIC: &[u8; 4] = b"glTF";
const GLB_HEADER_LEN: usize = 12;
const CHUNK_HEADER_LEN: usize = 8;
const CHUNK_JSON: u32 = 0x4E4F_534A;
const CHUNK_BIN: u32 = 0x004E_4942;

struct Ctx<'a> {
    file: &'a str,
    format: MeshFormat,
}

impl Ctx<'_> {
    fn err(&self, problem: impl Into<String>) -> CollisionMeshError {
        CollisionMeshError::invalid(self.file, self.format, problem)
    }
}

/// Refuses a primitive whose attribute, index or morph-target accessor does not exist.
/// gltf-json 1.4's validation indexes the POSITION accessor before it checks that the index is
/// in range, so an out-of-range one would panic inside `Document::from_json` (found by
/// `tests/fuzz_readers.rs`; regression input `tests/fixtures/fuzz/gltf/`).
fn check_primitive_accessors(root: &gltf::json::Root, ctx: &Ctx<'_>) -> Result<(), CollisionMeshError> {
    let count = root.accessors.len();
    for (m, mesh) in root.meshes.iter().enumerate() {
        for (p, primitive) in mesh.primitives.iter().enumerate() {
            let targets = primitive.targets.iter().flatten().flat_map(|t| [&t.positions, &t.normals, &t.tangents]);
            let indices = primitive
                .attributes
                .values()
                .chain(primitive.indices.as_ref())
                .chain(targets.flatten())
                .map(|i| i.value());
            if let Some(bad) = indices.into_iter().find(|&i| i >= count) {
                return Err(ctx.err(format!(
                    "meshes[{m}].primitives[{p}] uses accessor {bad}, but the file has {count} accessors"
                )));
            }
        }
    }
    Ok(())
}

/// Parses a `.glb` (starts with `glTF`) or `.gltf` (JSON) file's bytes; `file` names it in
/// errors and `base_dir` is where relative buffer URIs are looked up (`None`: refused).
pub fn parse_gltf(bytes: &[u8], file: &str, base_dir: Option<&Path>) -> Result<LoadedMesh, CollisionMeshError> {
    let is_json = bytes.iter().find(|b| !b.is_ascii_whitespace()) == Some(&b'{');
    let format = if is_json { MeshFormat::Gltf } else { MeshFormat::Glb };
    let ctx = Ctx { file, format };
    let (json, bin) = if is_json { (bytes, None) } else { split_glb(bytes, &ctx)? };
    let mut root = gltf::json::Root::from_slice(json).map_err(|e| ctx.err(format!("invalid JSON: {e}")))?;
    if let Some(ext) = root.extensions_required.iter().find(|e| GEOMETRY_EXTENSIONS.contains(&e.as_str())) {
        return Err(CollisionMeshError::UnsupportedExtension { file: file.to_string(), extension: ext.clone() });
    }
    // Other required extensions (materials, lights, texture transforms) do not touch geometry.
    root.extensions_required.clear();
    check_primitive_accessors(&root, &ctx)?;
    let doc = gltf::Document::from_json(root).map_err(|e| ctx.err(e.to_string()))?;
    let buffers = doc.buffers().map(|b| load_buffer(&b, bin, base_dir, &ctx)).collect::<Result<Vec<_>, _>>()?;
    let mut scene =
        SceneBuilder { ctx: &ctx, doc: &doc, buffers: &buffers, cache: Vec::new(), out: LoadedMesh::empty(format) };
    scene.cache.resize_with(doc.meshes().len(), || None);
    let roots = root_nodes(&doc);
    if roots.is_empty() && doc.nodes().len() == 0 {
        for mesh in doc.meshes() {
            scene.place_mesh(mesh.index(), Affine3A::IDENTITY)?;
        }
    }
    let mut visited = HashSet::new();
    for node in roots {
        if visited.contains(&node.index()) {
            continue; // shared by two scenes: place it once
        }
        scene.place_node(node, Affine3A::IDENTITY, &mut visited)?;
    }
    Ok(scene.out)
}

impl LoadedMesh {
    fn empty(format: MeshFormat) -> Self {
        Self { mesh: TriangleMesh::new(), format, notes: Vec::new() }
    }
}

/// The JSON and BIN chunks of a GLB container.
fn split_glb<'a>(bytes: &'a [u8], ctx: &Ctx) -> Result<(&'a [u8], Option<&'a [u8]>), CollisionMeshError> {
    if bytes.len() < GLB_HEADER_LEN {
        return Err(ctx.err(format!("truncated: {} bytes, shorter than the 12-byte GLB header", bytes.len())));
    }
    if &bytes[..4] != GLB_MAGIC {
        let found: Vec<String> = bytes[..4].iter().map(|b| format!("{b:02x}")).collect();
        return Err(ctx.err(format!("bad magic {} (a GLB file starts with `glTF`)", found.join(" "))));
    }
    let version = read_u32(bytes, 4);
    if version != 2 {
        return Err(ctx.err(format!("GLB version {version} is not supported (only glTF 2.0)")));
    }
    let declared = read_u32(bytes, 8) as usize;
    if declared > bytes.len() {
        return Err(ctx.err(format!("truncated: the header declares {declared} bytes, the file has {}", bytes.len())));
    }
    let bytes = &bytes[..declared.max(GLB_HEADER_LEN)];
    let (mut json, mut bin, mut offset) = (None, None, GLB_HEADER_LEN);
    for chunk in 0.. {
        if offset >= bytes.len() {
            break;
        }
        if bytes.len() - offset < CHUNK_HEADER_LEN {
            return Err(ctx.err(format!(
                "truncated chunk {chunk}: its 8-byte header starts at byte {offset}, {} bytes remain",
                bytes.len() - offset
            )));
        }
        let (len, kind) = (read_u32(bytes, offset) as usize, read_u32(bytes, offset + 4));
        let start = offset + CHUNK_HEADER_LEN;
        if len > bytes.len() - start {
            return Err(ctx.err(format!(
                "truncated chunk {chunk} ({}): it declares {len} bytes at byte {start}, only {} remain",
                chunk_name(kind),
                bytes.len() - start
            )));
        }
        let data = &bytes[start..start + len];
        match (chunk, kind) {
            (0, CHUNK_JSON) => json = Some(data),
            (0, _) => return Err(ctx.err(format!("the first chunk is {} (it must be JSON)", chunk_name(kind)))),
            (1, CHUNK_BIN) => bin = Some(data),
            _ => {} // further chunks are ignored, as the specification requires
        }
        offset = start + len;
    }
    let json = json.ok_or_else(|| ctx.err("no JSON chunk"))?;
    Ok((json, bin))
}

fn chunk_name(kind: u32) -> String {
    match kind {
        CHUNK_JSON => "JSON".into(),
        CHUNK_BIN => "BIN".into(),
        other => format!("unknown type 0x{other:08x}"),
    }
}

fn read_u32(bytes: &[u8], at: usize) -> u32 {
    u32::from_le_bytes([bytes[at], bytes[at + 1], bytes[at + 2], bytes[at + 3]])
}

fn load_buffer(
    buffer: &gltf::Buffer,
    bin: Option<&[u8]>,
    base_dir: Option<&Path>,
    ctx: &Ctx,
) -> Result<Vec<u8>, CollisionMeshError> {
    let index = buffer.index();
    let declared = buffer.length();
    if declared > MAX_BUFFER_BYTES {
        return Err(
            ctx.err(format!("buffer {index}: byteLength {declared} exceeds the limit of {MAX_BUFFER_BYTES} bytes"))
        );
    }
    let data = match buffer.source() {
        gltf::buffer::Source::Bin => bin
            .ok_or_else(|| ctx.err(format!("buffer {index} refers to the GLB binary chunk, which is missing")))?
            .to_vec(),
        gltf::buffer::Source::Uri(uri) if uri.starts_with("data:") => {
            let (_, payload) = uri
                .split_once(";base64,")
                .ok_or_else(|| ctx.err(format!("buffer {index}: data URI is not base64 (no `;base64,`)")))?;
            // Base64 holds 3 bytes per 4 characters; a payload for more than the declared
            // length (plus padding) is not this buffer.
            let decoded = payload.trim_end_matches('=').len() / 4 * 3;
            if decoded > declared + 3 {
                return Err(ctx.err(format!(
                    "buffer {index}: data URI holds ~{decoded} bytes but byteLength declares {declared}"
                )));
            }
            decode_base64(payload).map_err(|e| ctx.err(format!("buffer {index}: bad base64 data URI: {e}")))?
        }
        gltf::buffer::Source::Uri(uri) if uri.contains("://") => {
            return Err(
                ctx.err(format!("buffer {index}: URI `{uri}` is not a local file (only relative paths and data URIs)"))
            );
        }
        gltf::buffer::Source::Uri(uri) => {
            let dir = base_dir
                .ok_or_else(|| ctx.err(format!("buffer {index}: external file `{uri}` but no folder to look in")))?;
            let path = local_buffer_path(dir, uri).map_err(|e| ctx.err(format!("buffer {index}: URI `{uri}` {e}")))?;
            read_declared(&path, declared)
                .map_err(|e| ctx.err(format!("buffer {index}: cannot read {}: {e}", path.display())))?
        }
    };
    if data.len() < buffer.length() {
        return Err(ctx.err(format!(
            "buffer {index} declares byteLength {} but holds {} bytes",
            buffer.length(),
            data.len()
        )));
    }
    Ok(data)
}

/// The file a relative buffer URI names inside `dir`: percent-decoded, then refused when it is
/// absolute, climbs out of `dir` with `..`, or (once both exist) resolves through a link to
/// a place outside `dir`.
fn local_buffer_path(dir: &Path, uri: &str) -> Result<PathBuf, String> {
    let decoded = percent_decode(uri)?;
    let relative = Path::new(&decoded);
    let mut depth = 0usize;
    for component in relative.components() {
        match component {
            Component::Normal(_) => depth += 1,
            Component::CurDir => {}
            Component::ParentDir if depth > 0 => depth -= 1,
            Component::ParentDir => return Err("leaves the glTF file's folder (`..`)".into()),
            Component::RootDir | Component::Prefix(_) => {
                return Err("is an absolute path (only paths relative to the glTF file)".into());
            }
        }
    }
    let path = dir.join(relative);
    // A link inside the folder may still lead out of it.
    if let (Ok(real), Ok(root)) = (path.canonicalize(), dir.canonicalize())
        && !real.starts_with(&root)
    {
        return Err(format!("leads out of the glTF file's folder (to {})", real.display()));
    }
    Ok(path)
}

/// `%XX` escapes decoded (RFC 3986 §2.1); the result must be UTF-8 without NUL.
fn percent_decode(uri: &str) -> Result<String, String> {
    let bytes = uri.as_bytes();
    let mut out = Vec::with_capacity(bytes.len());
    let mut i = 0;
    while i < bytes.len() {
        if bytes[i] == b'%' {
            let hex = bytes.get(i + 1..i + 3).and_then(|h| std::str::from_utf8(h).ok());
            let byte = hex.and_then(|h| u8::from_str_radix(h, 16).ok()).ok_or("has a malformed %-escape")?;
            out.push(byte);
            i += 3;
        } else {
            out.push(bytes[i]);
            i += 1;
        }
    }
    if out.contains(&0) {
        return Err("contains a NUL byte".into());
    }
    String::from_utf8(out).map_err(|_| "is not UTF-8 once %-decoded".into())
}

/// The first `declared` bytes of a file (fewer when it is shorter; the caller checks), never
/// more, whatever the file's size.
fn read_declared(path: &Path, declared: usize) -> std::io::Result<Vec<u8>> {
    let file = std::fs::File::open(path)?;
    let mut data = Vec::new();
    file.take(declared as u64).read_to_end(&mut data)?;
    Ok(data)
}

/// Standard-alphabet base64 (RFC 4648 §4), padding optional; the output is ¾ of the input,
/// so its size is bounded by the file's.
fn decode_base64(text: &str) -> Result<Vec<u8>, String> {
    let text = text.trim_end_matches('=');
    let mut out = Vec::with_capacity(text.len() / 4 * 3 + 3);
    let (mut acc, mut bits) = (0u32, 0u32);
    for (i, c) in text.bytes().enumerate() {
        let v = match c {
            b'A'..=b'Z' => c - b'A',
            b'a'..=b'z' => c - b'a' + 26,
            b'0'..=b'9' => c - b'0' + 52,
            b'+' => 62,
            b'/' => 63,
            _ => return Err(format!("character {:?} at {i} is not base64", c as char)),
        };
        acc = (acc << 6) | u32::from(v);
        bits += 6;
        if bits >= 8 {
            bits -= 8;
            out.push((acc >> bits) as u8);
        }
    }
    Ok(out)
}

/// The nodes the scene starts from (see the module notes).
fn root_nodes(doc: &gltf::Document) -> Vec<gltf::Node<'_>> {
    if let Some(scene) = doc.default_scene() {
        return scene.nodes().collect();
    }
    if doc.scenes().len() > 0 {
        return doc.scenes().flat_map(|s| s.nodes()).collect();
    }
    let children: HashSet<usize> = doc.nodes().flat_map(|n| n.children().map(|c| c.index())).collect();
    doc.nodes().filter(|n| !children.contains(&n.index())).collect()
}

struct SceneBuilder<'a> {
    ctx: &'a Ctx<'a>,
    doc: &'a gltf::Document,
    buffers: &'a [Vec<u8>],
    /// Each mesh's triangles in its own space, decoded on first use.
    cache: Vec<Option<TriangleMesh>>,
    out: LoadedMesh,
}

impl SceneBuilder<'_> {
    fn place_node(
        &mut self,
        node: gltf::Node,
        parent: Affine3A,
        visited: &mut HashSet<usize>,
    ) -> Result<(), CollisionMeshError> {
        // Depth-first with an explicit stack: a deep chain of nodes cannot overflow ours.
        let mut stack = vec![(node, parent)];
        while let Some((node, parent)) = stack.pop() {
            if !visited.insert(node.index()) {
                return Err(self.ctx.err(format!("node {} has two parents or lies on a cycle", node.index())));
            }
            let world = parent * local_transform(&node);
            if let Some(mesh) = node.mesh() {
                self.place_mesh(mesh.index(), world)?;
            }
            stack.extend(node.children().map(|child| (child, world)));
        }
        Ok(())
    }

    fn place_mesh(&mut self, index: usize, world: Affine3A) -> Result<(), CollisionMeshError> {
        if self.cache[index].is_none() {
            let decoded = self.decode_mesh(index)?;
            self.cache[index] = Some(decoded);
        }
        let Some(local) = self.cache[index].as_ref() else { return Ok(()) };
        if self.out.mesh.positions.len() + local.positions.len() > MAX_SCENE_VERTICES {
            return Err(self.ctx.err(format!(
                "the scene places more than {MAX_SCENE_VERTICES} vertices (mesh {index} instanced too often)"
            )));
        }
        self.out.mesh.append(&local.transformed(world));
        Ok(())
    }

    fn decode_mesh(&mut self, index: usize) -> Result<TriangleMesh, CollisionMeshError> {
        let mut mesh = TriangleMesh::new();
        let Some(json_mesh) = self.doc.meshes().nth(index) else { return Ok(mesh) };
        for primitive in json_mesh.primitives() {
            let at = format!("mesh {index} primitive {}", primitive.index());
            let mode = primitive.mode();
            if matches!(mode, Mode::Points | Mode::Lines | Mode::LineLoop | Mode::LineStrip) {
                self.out.notes.push(format!("{at}: mode {mode:?} skipped (no triangles)"));
                continue;
            }
            let positions = primitive
                .get(&gltf::Semantic::Positions)
                .ok_or_else(|| self.ctx.err(format!("{at}: no POSITION attribute")))?;
            let positions = self.read_positions(&positions, &at)?;
            let n = positions.len();
            let indices = match primitive.indices() {
                Some(acc) => self.read_indices(&acc, &at)?,
                None => (0..u32::try_from(n).map_err(|_| self.ctx.err(format!("{at}: too many vertices")))?).collect(),
            };
            if let Some((k, &i)) = indices.iter().enumerate().find(|&(_, &i)| i as usize >= n) {
                return Err(self
                    .ctx
                    .err(format!("{at}: index {i} (entry {k}) is out of range: the primitive has {n} vertices")));
            }
            let (triangles, dropped) = assemble(&indices, mode);
            if dropped > 0 {
                self.out.notes.push(format!("{at}: {dropped} degenerate or incomplete triangles dropped"));
            }
            let offset =
                u32::try_from(mesh.positions.len()).map_err(|_| self.ctx.err(format!("{at}: too many vertices")))?;
            mesh.positions.extend_from_slice(&positions);
            mesh.indices.extend(triangles.into_iter().map(|t| t.map(|i| i + offset)));
        }
        Ok(mesh)
    }

    /// The bytes of each element of an accessor, after checking its whole range.
    fn elements<'b>(&'b self, acc: &gltf::Accessor, what: &str) -> Result<Vec<&'b [u8]>, CollisionMeshError> {
        let id = acc.index();
        let err = |p: String| self.ctx.err(format!("accessor {id} ({what}): {p}"));
        if acc.sparse().is_some() {
            return Err(err("sparse accessors are not supported".into()));
        }
        let view = acc.view().ok_or_else(|| err("no bufferView (only sparse accessors may omit it)".into()))?;
        let element = acc.data_type().size() * acc.dimensions().multiplicity();
        let stride = view.stride().unwrap_or(element);
        if stride < element {
            return Err(err(format!(
                "byteStride {stride} of buffer view {} is less than the {element}-byte element",
                view.index()
            )));
        }
        let buffer = &self.buffers[view.buffer().index()];
        let view_end = view.offset().checked_add(view.length()).filter(|&e| e <= buffer.len()).ok_or_else(|| {
            err(format!(
                "buffer view {} spans bytes {}..{} of buffer {}, which holds {} bytes",
                view.index(),
                view.offset(),
                view.offset().saturating_add(view.length()),
                view.buffer().index(),
                buffer.len()
            ))
        })?;
        let count = acc.count();
        if count == 0 {
            return Ok(Vec::new());
        }
        let needed = (count - 1)
            .checked_mul(stride)
            .and_then(|n| n.checked_add(element))
            .and_then(|n| n.checked_add(acc.offset()));
        if needed.is_none_or(|n| n > view.length()) {
            return Err(err(format!(
                "out of range: {count} elements of {element} bytes (stride {stride}) from byte {} of buffer view {} need {} bytes, the view has {}",
                acc.offset(),
                view.index(),
                needed.map_or_else(|| "more than usize".to_string(), |n| n.to_string()),
                view.length()
            )));
        }
        let data = &buffer[view.offset()..view_end];
        Ok((0..count).map(|k| &data[acc.offset() + k * stride..acc.offset() + k * stride + element]).collect())
    }

    fn read_positions(&self, acc: &gltf::Accessor, at: &str) -> Result<Vec<Vec3>, CollisionMeshError> {
        let what = format!("POSITION of {at}");
        if acc.data_type() != DataType::F32 || acc.dimensions() != Dimensions::Vec3 {
            return Err(self.ctx.err(format!(
                "accessor {} ({what}): must be FLOAT VEC3, found {:?} {:?}",
                acc.index(),
                acc.data_type(),
                acc.dimensions()
            )));
        }
        let elements = self.elements(acc, &what)?;
        let mut out = Vec::with_capacity(elements.len());
        for (k, e) in elements.iter().enumerate() {
            let f = |i: usize| f32::from_le_bytes([e[4 * i], e[4 * i + 1], e[4 * i + 2], e[4 * i + 3]]);
            let p = Vec3::new(f(0), f(1), f(2));
            if !p.is_finite() {
                return Err(self.ctx.err(format!("accessor {} ({what}): vertex {k} is not finite ({p})", acc.index())));
            }
            out.push(p);
        }
        Ok(out)
    }

    fn read_indices(&self, acc: &gltf::Accessor, at: &str) -> Result<Vec<u32>, CollisionMeshError> {
        let what = format!("indices of {at}");
        let ty = acc.data_type();
        if acc.dimensions() != Dimensions::Scalar || !matches!(ty, DataType::U8 | DataType::U16 | DataType::U32) {
            return Err(self.ctx.err(format!(
                "accessor {} ({what}): must be an unsigned byte/short/int SCALAR, found {ty:?} {:?}",
                acc.index(),
                acc.dimensions()
            )));
        }
        let elements = self.elements(acc, &what)?;
        Ok(elements
            .iter()
            .map(|e| match ty {
                DataType::U8 => u32::from(e[0]),
                DataType::U16 => u32::from(u16::from_le_bytes([e[0], e[1]])),
                _ => u32::from_le_bytes([e[0], e[1], e[2], e[3]]),
            })
            .collect())
    }
}

/// A node's own transform: its matrix, or `T · R · S` (the rotation normalised).
fn local_transform(node: &gltf::Node) -> Affine3A {
    match node.transform() {
        gltf::scene::Transform::Matrix { matrix } => Affine3A::from_mat4(Mat4::from_cols_array_2d(&matrix)),
        gltf::scene::Transform::Decomposed { translation, rotation, scale } => {
            let q = Quat::from_array(rotation);
            let rotation = if q.length_squared() > 0.0 && q.is_finite() { q.normalize() } else { Quat::IDENTITY };
            Affine3A::from_scale_rotation_translation(Vec3::from(scale), rotation, Vec3::from(translation))
        }
    }
}

/// Triangles of a triangle-list, strip or fan index sequence, with the number dropped
/// (repeated vertices, or an incomplete trailing triangle of a list).
fn assemble(indices: &[u32], mode: Mode) -> (Vec<[u32; 3]>, usize) {
    let raw: Vec<[u32; 3]> = match mode {
        Mode::TriangleStrip => (0..indices.len().saturating_sub(2))
            .map(|i| {
                let [a, b, c] = [indices[i], indices[i + 1], indices[i + 2]];
                if i % 2 == 0 { [a, b, c] } else { [a, c, b] }
            })
            .collect(),
        Mode::TriangleFan => {
            (1..indices.len().saturating_sub(1)).map(|i| [indices[i], indices[i + 1], indices[0]]).collect()
        }
        _ => indices.chunks_exact(3).map(|t| [t[0], t[1], t[2]]).collect(),
    };
    let incomplete = if matches!(mode, Mode::Triangles) { usize::from(!indices.len().is_multiple_of(3)) } else { 0 };
    let total = raw.len();
    let kept: Vec<[u32; 3]> = raw.into_iter().filter(|[a, b, c]| a != b && b != c && a != c).collect();
    let dropped = total - kept.len() + incomplete;
    (kept, dropped)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn base64_decodes_with_and_without_padding() {
        assert_eq!(decode_base64("TWFu").expect("ok"), b"Man");
        assert_eq!(decode_base64("TWE=").expect("ok"), b"Ma");
        assert_eq!(decode_base64("TQ").expect("ok"), b"M");
        assert!(decode_base64("T$==").expect_err("bad").contains("'$'"));
    }

    #[test]
    fn strips_alternate_winding_and_fans_pivot_on_the_first_vertex() {
        let (strip, dropped) = assemble(&[0, 1, 2, 3, 3, 4], Mode::TriangleStrip);
        assert_eq!(strip, vec![[0, 1, 2], [1, 3, 2]]);
        assert_eq!(dropped, 2, "the two joint triangles repeat vertex 3");
        assert_eq!(assemble(&[0, 1, 2, 3], Mode::TriangleFan).0, vec![[1, 2, 0], [2, 3, 0]]);
        assert_eq!(assemble(&[0, 1, 2, 3], Mode::Triangles), (vec![[0, 1, 2]], 1));
    }

    #[test]
    fn a_primitive_naming_a_missing_accessor_is_an_error_not_a_panic() {
        let json =
            br#"{"asset":{"version":"2.0"},"meshes":[{"primitives":[{"attributes":{"POSITION":0},"indices":3}]}]}"#;
        let e = parse_gltf(json, "bad.gltf", None).expect_err("no accessors");
        let msg = e.to_string();
        assert!(msg.contains("bad.gltf") && msg.contains("meshes[0].primitives[0] uses accessor"), "{msg}");
    }
}
