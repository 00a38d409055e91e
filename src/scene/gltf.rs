//! glTF 2.0 → [`Scene`]: the only module that knows the file format.
//!
//! The loader never trusts the file: every buffer, view and accessor range is checked against the
//! bytes actually present before the `gltf` crate's readers touch them (they index slices and would
//! panic), URIs resolve only inside the scene's folder, and nothing is allocated from a size the
//! file declares until that size has been checked against the data.

use super::{AlphaMode, Frame, Light, LightKind, LightSource, Material, Scene, Triangle};
use base64::Engine as _;
use glam::{DMat4, DVec3, DVec4, Vec3};
use gltf::mesh::Mode;
use std::collections::HashMap;
use std::fmt;
use std::path::{Component, Path, PathBuf};
use std::sync::Arc;

/// Why a scene could not be loaded. Callers branch on the kind (the daemon retries `Io` and
/// `Malformed`, which a half-written save produces); the message says what to fix.
#[derive(Debug)]
pub struct SceneError {
    pub path: PathBuf,
    pub kind: SceneErrorKind,
    pub message: String,
    pub hint: Option<String>,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SceneErrorKind {
    /// The file or one of its resources could not be read.
    Io,
    /// Not parseable as glTF/GLB (truncated, bad JSON, bad chunk layout).
    Malformed,
    /// Requires an extension this loader does not implement.
    UnsupportedExtension,
    /// Parses, but the content is inconsistent or unsafe (bad ranges, NaN, escaping URIs).
    Invalid,
}

impl fmt::Display for SceneError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}: {}", self.path.display(), self.message)?;
        if let Some(hint) = &self.hint {
            write!(f, "\n  hint: {hint}")?;
        }
        Ok(())
    }
}

impl std::error::Error for SceneError {}

/// The files a `.gltf` or `.glb` refers to (external buffers and images, resolved against its
/// folder), for the daemon to know which saves concern which scene. Empty for a file that does
/// not parse: its next save is looked at anyway.
pub fn referenced_files(path: &Path) -> Vec<PathBuf> {
    let Ok(bytes) = std::fs::read(path) else { return Vec::new() };
    let Ok(gltf) = gltf::Gltf::from_slice_without_validation(&bytes) else { return Vec::new() };
    let folder = path.parent().unwrap_or(Path::new("."));
    let buffers = gltf.document.buffers().filter_map(|b| match b.source() {
        gltf::buffer::Source::Uri(uri) => Some(uri),
        gltf::buffer::Source::Bin => None,
    });
    let images = gltf.document.images().filter_map(|i| match i.source() {
        gltf::image::Source::Uri { uri, .. } => Some(uri),
        gltf::image::Source::View { .. } => None,
    });
    buffers.chain(images).filter(|uri| !uri.starts_with("data:")).map(|uri| folder.join(percent_decode(uri))).collect()
}

/// Loads the default scene (or scene 0) of a `.gltf` or `.glb` file, with positions converted to
/// metres by `unit_scale` and moved into a local [`Frame`].
pub fn load(path: &Path, unit_scale: f64) -> Result<Scene, SceneError> {
    load_with(path, unit_scale, None, false).map(|(scene, _)| scene)
}

/// What a loaded scene's triangles, lights and frame were made of, and those: a later load of a
/// file whose geometry is the same (only materials, textures or images changed: a recolour)
/// takes them as they are and reads only the materials.
#[derive(Clone)]
pub struct Geometry {
    /// Of the document less its materials, textures, images and samplers, with their count
    /// (the default material's index follows it), the buffers' bytes and the unit scale.
    key: [u8; 32],
    frame: Frame,
    triangles: Vec<Triangle>,
    closed: Vec<bool>,
    lights: Vec<Light>,
    bounds: super::Aabb,
    /// Whether the glTF's default material was added (some primitive has none).
    default_material: bool,
    /// The warnings of loading the geometry (skipped primitives, a missing scene).
    warnings: Vec<String>,
    /// Each primitive's world triangles, for the next load (kept loads only).
    primitives: Primitives,
}

/// Triangle primitives' world triangles by [`primitive_key`]: a later load takes those of a
/// primitive whose positions, indices, mode, material and world transform are the same, so an
/// edit that moved one object reads and checks only that object's triangles again.
type Primitives = HashMap<[u8; 32], Arc<[WorldTriangle]>>;

/// [`load`], taking the triangles, lights and frame from `previous` if the file's geometry is
/// the same as it was; with the geometry, for the next load.
pub fn load_reusing(path: &Path, unit_scale: f64, previous: Option<&Arc<Geometry>>) -> Result<(Scene, Arc<Geometry>), SceneError> {
    let (scene, geometry) = load_with(path, unit_scale, previous, true)?;
    Ok((scene, geometry.expect("asked for")))
}

/// [`load_reusing`]; the geometry only if `keep` (a one-shot load neither keys nor copies it).
fn load_with(path: &Path, unit_scale: f64, previous: Option<&Arc<Geometry>>, keep: bool) -> Result<(Scene, Option<Arc<Geometry>>), SceneError> {
    let err = |kind, message: String| SceneError { path: path.to_path_buf(), kind, message, hint: None };
    let bytes = std::fs::read(path).map_err(|e| err(SceneErrorKind::Io, format!("cannot read file: {e}")))?;
    if bytes.is_empty() {
        return Err(err(SceneErrorKind::Malformed, "file is empty".into()));
    }
    // Parse without validation first so an unsupported required extension gets its own message
    // instead of the crate's generic validation error.
    let unvalidated = gltf::Gltf::from_slice_without_validation(&bytes)
        .map_err(|e| err(SceneErrorKind::Malformed, format!("not a valid glTF/GLB file: {e}")))?;
    check_required_extensions(&unvalidated).map_err(|(ext, hint)| SceneError {
        path: path.to_path_buf(),
        kind: SceneErrorKind::UnsupportedExtension,
        message: format!("requires the glTF extension(s) {ext}, which lpnnd does not support"),
        hint: Some(hint),
    })?;
    check_position_references(&unvalidated).map_err(|m| err(SceneErrorKind::Invalid, m))?;
    drop(unvalidated);
    // The crate's validator indexes some references before checking them; a panic there is still
    // a bad file, not a crash.
    let gltf = std::panic::catch_unwind(|| gltf::Gltf::from_slice(&bytes))
        .map_err(|_| err(SceneErrorKind::Invalid, "invalid glTF: a reference points to an object that does not exist".into()))?
        .map_err(|e| err(SceneErrorKind::Invalid, format!("invalid glTF: {e}")))?;
    let folder = path.parent().unwrap_or(Path::new(".")).to_path_buf();
    let mut loader = Loader { path, folder, doc: &gltf.document, warnings: Vec::new(), primitives: None };
    let (mut scene, geometry) = loader.load(gltf.blob.as_deref(), unit_scale, previous, keep).map_err(|(kind, message)| err(kind, message))?;
    scene.source_hash = blake3::hash(&bytes).to_hex().to_string();
    Ok((scene, geometry))
}

type Problem = (SceneErrorKind, String);

fn invalid(message: impl Into<String>) -> Problem {
    (SceneErrorKind::Invalid, message.into())
}

/// Extensions whose data the `gltf` crate parses for us (enabled as crate features).
const SUPPORTED_REQUIRED: &[&str] = gltf::json::extensions::ENABLED_EXTENSIONS;

/// Every required extension lpnnd does not support, named at once with a hint for each, so one
/// conversion fixes the file.
fn check_required_extensions(gltf: &gltf::Gltf) -> Result<(), (String, String)> {
    let mut missing: Vec<&str> = gltf.extensions_required().filter(|ext| !SUPPORTED_REQUIRED.contains(ext)).collect();
    missing.sort_unstable();
    missing.dedup();
    if missing.is_empty() {
        return Ok(());
    }
    let mut hints: Vec<&str> = missing
        .iter()
        .map(|&ext| match ext {
            "KHR_draco_mesh_compression" | "EXT_meshopt_compression" | "KHR_mesh_quantization" => {
                "re-export without geometry compression or quantization (Blender's glTF exporter: \
                 untick 'Compression'; gltf-transform: `gltf-transform copy IN OUT` after removing \
                 the extension, or export .glb from the original asset)"
            }
            "EXT_texture_webp" | "KHR_texture_basisu" | "MSFT_texture_dds" => {
                "convert the textures to PNG or JPEG, e.g. `gltf-transform png IN OUT` \
                 (lpnnd only needs their mean colour)"
            }
            _ => "re-export the scene without this extension (lpnnd reads core glTF 2.0, \
                  KHR_lights_punctual, KHR_materials_emissive_strength and KHR_texture_transform)",
        })
        .collect();
    hints.dedup();
    Err((missing.join(", "), hints.join("; ")))
}

/// The `gltf` crate's validator reads POSITION accessors by index before checking the index.
fn check_position_references(gltf: &gltf::Gltf) -> Result<(), String> {
    let root = gltf.document.as_json();
    for (m, mesh) in root.meshes.iter().enumerate() {
        for (p, primitive) in mesh.primitives.iter().enumerate() {
            for (semantic, accessor) in &primitive.attributes {
                if accessor.value() >= root.accessors.len() {
                    return Err(format!(
                        "invalid glTF: mesh {m} primitive {p} attribute {semantic:?} refers to accessor {}, but there are only {}",
                        accessor.value(),
                        root.accessors.len()
                    ));
                }
            }
        }
    }
    Ok(())
}

struct Loader<'a> {
    path: &'a Path,
    folder: PathBuf,
    doc: &'a gltf::Document,
    warnings: Vec<String>,
    /// For a kept load: the primitives of the previous one, and this one's.
    primitives: Option<(Primitives, Primitives)>,
}

/// A triangle in world space (scene units), before the local frame is known.
#[derive(Clone, Copy)]
struct WorldTriangle {
    v: [DVec3; 3],
    material: u32,
    closed: bool,
}

struct WorldLight {
    light: Light,
    world_position: DVec3,
}

impl Loader<'_> {
    fn load(&mut self, blob: Option<&[u8]>, unit_scale: f64, previous: Option<&Arc<Geometry>>, keep: bool) -> Result<(Scene, Option<Arc<Geometry>>), Problem> {
        let buffers = self.load_buffers(blob)?;
        self.check_views(&buffers)?;
        let materials = self.load_materials(&buffers)?;
        let key = (keep || previous.is_some()).then(|| self.geometry_key(&buffers, unit_scale));
        if let Some(kept) = previous.filter(|g| Some(g.key) == key) {
            return Ok((self.scene(materials, Geometry::clone(kept)), Some(kept.clone())));
        }
        if keep {
            self.primitives = Some((previous.map(|g| g.primitives.clone()).unwrap_or_default(), Primitives::new()));
        }
        let from = self.warnings.len();
        let mut geometry = self.load_geometry(&buffers, unit_scale, key.unwrap_or_default(), materials.len() as u32)?;
        geometry.warnings = self.warnings.split_off(from);
        Ok(match keep {
            true => {
                let geometry = Arc::new(geometry);
                (self.scene(materials, Geometry::clone(&geometry)), Some(geometry))
            }
            false => (self.scene(materials, geometry), None),
        })
    }

    /// The scene of `geometry` with `materials` (and the glTF default one where a primitive has
    /// none), the materials' warnings before the geometry's.
    fn scene(&mut self, mut materials: Vec<Material>, geometry: Geometry) -> Scene {
        if geometry.default_material {
            materials.push(Material::gltf_default());
        }
        let mut warnings = std::mem::take(&mut self.warnings);
        warnings.extend(geometry.warnings);
        Scene {
            source: self.path.to_path_buf(),
            source_hash: String::new(),
            frame: geometry.frame,
            triangles: geometry.triangles,
            closed: geometry.closed,
            materials,
            lights: geometry.lights,
            bounds: geometry.bounds,
            warnings,
        }
    }

    /// [`Geometry::key`] of this document.
    fn geometry_key(&self, buffers: &[Vec<u8>], unit_scale: f64) -> [u8; 32] {
        let mut root = self.doc.as_json().clone();
        let n_materials = root.materials.len() as u64;
        (root.materials, root.textures, root.images, root.samplers) = Default::default();
        let mut h = blake3::Hasher::new();
        h.update(&serde_json::to_vec(&root).expect("a glTF document serializes"));
        h.update(&n_materials.to_le_bytes());
        h.update(&unit_scale.to_le_bytes());
        for buffer in buffers {
            h.update(&(buffer.len() as u64).to_le_bytes());
            h.update(buffer);
        }
        *h.finalize().as_bytes()
    }

    /// The triangles and lights of the default scene; `default_material` is the index primitives
    /// without a material get.
    fn load_geometry(&mut self, buffers: &[Vec<u8>], unit_scale: f64, key: [u8; 32], default_material: u32) -> Result<Geometry, Problem> {
        let mut triangles = Vec::new();
        let mut lights = Vec::new();
        let mut n_skipped_primitives = 0usize;
        let scene = self.doc.default_scene().or_else(|| self.doc.scenes().next());
        match &scene {
            Some(scene) => {
                for node in scene.nodes() {
                    self.visit(node, DMat4::IDENTITY, 0, buffers, default_material, &mut triangles, &mut lights, &mut n_skipped_primitives)?;
                }
            }
            None => self.warnings.push("the file defines no scene; it is loaded as empty".into()),
        }
        if n_skipped_primitives > 0 {
            self.warnings.push(format!(
                "skipped {n_skipped_primitives} point/line primitive(s): only triangles take part in lighting"
            ));
        }
        let uses_default = triangles.iter().any(|t| t.material == default_material);

        let (mut min, mut max) = (DVec3::INFINITY, DVec3::NEG_INFINITY);
        for t in &triangles {
            for v in t.v {
                min = min.min(v);
                max = max.max(v);
            }
        }
        let frame = Frame::for_bounds(unit_scale, min, max);
        let mut bounds = super::Aabb::EMPTY;
        let closed = triangles.iter().map(|t| t.closed).collect();
        let triangles: Vec<Triangle> = triangles
            .into_iter()
            .map(|t| {
                let v = t.v.map(|p| frame.to_local(p));
                v.iter().for_each(|&p| bounds.grow(p));
                Triangle { v, material: t.material }
            })
            .collect();
        let lights = lights
            .into_iter()
            .map(|wl: WorldLight| Light {
                position: frame.to_local(wl.world_position),
                range: wl.light.range.map(|r| (r as f64 * unit_scale) as f32),
                ..wl.light
            })
            .collect();
        let primitives = self.primitives.take().map(|(_, made)| made).unwrap_or_default();
        Ok(Geometry { key, frame, triangles, closed, lights, bounds, default_material: uses_default, warnings: Vec::new(), primitives })
    }

    fn load_buffers(&self, blob: Option<&[u8]>) -> Result<Vec<Vec<u8>>, Problem> {
        let mut buffers = Vec::new();
        for buffer in self.doc.buffers() {
            let label = || match buffer.name() {
                Some(name) => format!("buffer {} '{name}'", buffer.index()),
                None => format!("buffer {}", buffer.index()),
            };
            let data = match buffer.source() {
                gltf::buffer::Source::Bin => blob
                    .ok_or_else(|| invalid(format!("{} refers to the GLB binary chunk, but the file has none", label())))?
                    .to_vec(),
                gltf::buffer::Source::Uri(uri) => self.read_uri(uri).map_err(|(kind, why)| (kind, format!("{}: {why}", label())))?,
            };
            if data.len() < buffer.length() {
                return Err(invalid(format!(
                    "{} holds {} bytes but declares byteLength {} (truncated file?)",
                    label(),
                    data.len(),
                    buffer.length()
                )));
            }
            buffers.push(data);
        }
        Ok(buffers)
    }

    /// Reads a buffer or image URI: a base64 data URI, or a relative path inside the scene folder.
    fn read_uri(&self, uri: &str) -> Result<Vec<u8>, Problem> {
        if let Some(rest) = uri.strip_prefix("data:") {
            let (_, payload) = rest
                .split_once(";base64,")
                .ok_or_else(|| invalid("data URI is not base64-encoded"))?;
            return base64::engine::general_purpose::STANDARD
                .decode(payload)
                .map_err(|e| invalid(format!("data URI is not valid base64: {e}")));
        }
        let relative = percent_decode(uri);
        let relative_path = Path::new(&relative);
        if uri.contains("://") || relative_path.is_absolute() || relative_path.components().any(|c| !matches!(c, Component::Normal(_) | Component::CurDir)) {
            return Err(invalid(format!(
                "URI '{uri}' points outside the scene's folder; only relative paths inside {} are allowed",
                self.folder.display()
            )));
        }
        let resolved = self.folder.join(relative_path);
        // A symlink inside the folder may still point elsewhere.
        if let (Ok(real), Ok(real_folder)) = (resolved.canonicalize(), self.folder.canonicalize()) {
            if !real.starts_with(&real_folder) {
                return Err(invalid(format!("URI '{uri}' resolves outside the scene's folder (symlink?)")));
            }
        }
        std::fs::read(&resolved).map_err(|e| (SceneErrorKind::Io, format!("cannot read '{}': {e}", resolved.display())))
    }

    fn check_views(&self, buffers: &[Vec<u8>]) -> Result<(), Problem> {
        for view in self.doc.views() {
            let end = view.offset().checked_add(view.length());
            let len = buffers[view.buffer().index()].len();
            if end.is_none_or(|end| end > len) {
                return Err(invalid(format!(
                    "bufferView {} spans bytes {}..{} of buffer {}, which has only {len}",
                    view.index(),
                    view.offset(),
                    view.offset().saturating_add(view.length()),
                    view.buffer().index()
                )));
            }
        }
        Ok(())
    }

    /// Checks that `accessor` is dense, of the expected element type, and lies inside its view.
    fn check_accessor(&self, accessor: &gltf::Accessor, what: &str, allowed: &[(gltf::accessor::DataType, gltf::accessor::Dimensions)]) -> Result<(), Problem> {
        let label = format!("accessor {} ({what})", accessor.index());
        if !allowed.contains(&(accessor.data_type(), accessor.dimensions())) {
            return Err(invalid(format!("{label} has type {:?} {:?}, expected one of {allowed:?}", accessor.data_type(), accessor.dimensions())));
        }
        if accessor.sparse().is_some() {
            return Err(invalid(format!("{label} is sparse, which lpnnd does not support for geometry")));
        }
        let view = accessor.view().ok_or_else(|| invalid(format!("{label} has no bufferView")))?;
        let count = accessor.count();
        if count == 0 {
            return Ok(());
        }
        let size = accessor.size();
        let stride = view.stride().unwrap_or(size);
        if stride < size {
            return Err(invalid(format!("{label}: byteStride {stride} is smaller than the element size {size}")));
        }
        let end = (count - 1)
            .checked_mul(stride)
            .and_then(|n| n.checked_add(accessor.offset()))
            .and_then(|n| n.checked_add(size));
        if end.is_none_or(|end| end > view.length()) {
            return Err(invalid(format!(
                "{label} reads {count} elements of {size} bytes past the end of bufferView {} ({} bytes)",
                view.index(),
                view.length()
            )));
        }
        Ok(())
    }

    #[allow(clippy::too_many_arguments)]
    fn visit(
        &mut self,
        node: gltf::Node,
        parent: DMat4,
        depth: usize,
        buffers: &[Vec<u8>],
        default_material: u32,
        triangles: &mut Vec<WorldTriangle>,
        lights: &mut Vec<WorldLight>,
        n_skipped: &mut usize,
    ) -> Result<(), Problem> {
        // glTF requires a tree; a deeper chain than any real level means a cycle.
        const MAX_DEPTH: usize = 1024;
        if depth > MAX_DEPTH {
            return Err(invalid(format!("node {} is nested more than {MAX_DEPTH} deep (cycle in the node hierarchy?)", node.index())));
        }
        let local = DMat4::from_cols_array_2d(&node.transform().matrix().map(|c| c.map(f64::from)));
        let world = parent * local;
        if !world.is_finite() {
            return Err(invalid(format!("node {} has a non-finite transform", node.index())));
        }
        if let Some(mesh) = node.mesh() {
            for primitive in mesh.primitives() {
                self.add_primitive(&mesh, &primitive, &world, buffers, default_material, triangles, n_skipped)?;
            }
        }
        if let Some(light) = node.light() {
            lights.push(self.light(&node, &light, &world)?);
        }
        for child in node.children() {
            self.visit(child, world, depth + 1, buffers, default_material, triangles, lights, n_skipped)?;
        }
        Ok(())
    }

    #[allow(clippy::too_many_arguments)]
    fn add_primitive(
        &mut self,
        mesh: &gltf::Mesh,
        primitive: &gltf::Primitive,
        world: &DMat4,
        buffers: &[Vec<u8>],
        default_material: u32,
        triangles: &mut Vec<WorldTriangle>,
        n_skipped: &mut usize,
    ) -> Result<(), Problem> {
        use gltf::accessor::{DataType as D, Dimensions as Dim};
        let mode = primitive.mode();
        if !matches!(mode, Mode::Triangles | Mode::TriangleStrip | Mode::TriangleFan) {
            *n_skipped += 1;
            return Ok(());
        }
        let what = match mesh.name() {
            Some(name) => format!("mesh {} '{name}' primitive {}", mesh.index(), primitive.index()),
            None => format!("mesh {} primitive {}", mesh.index(), primitive.index()),
        };
        let positions = primitive
            .get(&gltf::Semantic::Positions)
            .ok_or_else(|| invalid(format!("{what} has no POSITION attribute")))?;
        self.check_accessor(&positions, &format!("{what} POSITION"), &[(D::F32, Dim::Vec3)])?;
        if let Some(indices) = primitive.indices() {
            self.check_accessor(&indices, &format!("{what} indices"), &[(D::U8, Dim::Scalar), (D::U16, Dim::Scalar), (D::U32, Dim::Scalar)])?;
        }
        let reader = primitive.reader(|b| Some(&buffers[b.index()][..]));
        let positions: Vec<[f32; 3]> = reader.read_positions().into_iter().flatten().collect();
        let indices: Option<Vec<u32>> = reader.read_indices().map(|indices| indices.into_u32().collect());
        let material = primitive.material().index().map_or(default_material, |m| m as u32);
        let key = self.primitives.as_ref().map(|_| primitive_key(world, mode, material, &positions, indices.as_deref()));
        if let (Some((previous, made)), Some(key)) = (&mut self.primitives, key) {
            if let Some(kept) = previous.get(&key) {
                triangles.extend_from_slice(kept);
                made.insert(key, kept.clone());
                return Ok(());
            }
        }
        let mut vertices = Vec::with_capacity(positions.len());
        for (i, p) in positions.iter().enumerate() {
            if !p.iter().all(|c| c.is_finite()) {
                return Err(invalid(format!("{what}: vertex {i} has a non-finite position {p:?}")));
            }
            let w = *world * DVec4::new(p[0] as f64, p[1] as f64, p[2] as f64, 1.0);
            vertices.push(w.truncate());
        }
        let indices = indices.unwrap_or_else(|| (0..vertices.len() as u32).collect());
        if let Some((i, &bad)) = indices.iter().enumerate().find(|(_, &ix)| ix as usize >= vertices.len()) {
            return Err(invalid(format!("{what}: index {i} is {bad}, but there are only {} vertices", vertices.len())));
        }
        // A mirroring transform flips the winding; swap two corners to keep fronts in front.
        let mirrored = world.determinant() < 0.0;
        let first = triangles.len();
        let mut push = |a: u32, b: u32, c: u32| {
            let (b, c) = if mirrored { (c, b) } else { (b, c) };
            triangles.push(WorldTriangle { v: [a, b, c].map(|ix| vertices[ix as usize]), material, closed: false });
        };
        let n = indices.len();
        match mode {
            Mode::Triangles => indices.chunks_exact(3).for_each(|t| push(t[0], t[1], t[2])),
            // glTF 2.0 §3.7.2.1: strips alternate winding, fans pivot on the first vertex.
            Mode::TriangleStrip => (0..n.saturating_sub(2)).for_each(|i| {
                if i % 2 == 0 {
                    push(indices[i], indices[i + 1], indices[i + 2])
                } else {
                    push(indices[i], indices[i + 2], indices[i + 1])
                }
            }),
            Mode::TriangleFan => (1..n.saturating_sub(1)).for_each(|i| push(indices[0], indices[i], indices[i + 1])),
            _ => unreachable!("filtered above"),
        }
        let added = &mut triangles[first..];
        let closed = is_watertight(added);
        added.iter_mut().for_each(|t| t.closed = closed);
        if let (Some((_, made)), Some(key)) = (&mut self.primitives, key) {
            made.insert(key, added.into());
        }
        Ok(())
    }

    fn light(&self, node: &gltf::Node, light: &gltf::khr_lights_punctual::Light, world: &DMat4) -> Result<WorldLight, Problem> {
        use gltf::khr_lights_punctual::Kind;
        let kind = match light.kind() {
            Kind::Point => LightKind::Point,
            Kind::Directional => LightKind::Directional,
            Kind::Spot { inner_cone_angle, outer_cone_angle } => LightKind::Spot { inner_cone: inner_cone_angle, outer_cone: outer_cone_angle },
        };
        let name = light.name().map_or_else(|| format!("light {} (node {})", light.index(), node.index()), str::to_string);
        let direction = world.transform_vector3(DVec3::NEG_Z);
        if direction.length() <= 0.0 || !direction.is_finite() {
            return Err(invalid(format!("{name}: node {} transform collapses the light's direction", node.index())));
        }
        let color = Vec3::from(light.color());
        let intensity = light.intensity();
        if !color.is_finite() || color.min_element() < 0.0 || !intensity.is_finite() || intensity < 0.0 {
            return Err(invalid(format!("{name}: colour {color} and intensity {intensity} must be finite and non-negative")));
        }
        Ok(WorldLight {
            world_position: world.transform_point3(DVec3::ZERO),
            light: Light {
                name,
                kind,
                position: Vec3::ZERO,
                direction: direction.normalize().as_vec3(),
                color,
                intensity,
                range: light.range(),
                source: LightSource::Gltf { node: node.index() },
            },
        })
    }

    fn load_materials(&mut self, buffers: &[Vec<u8>]) -> Result<Vec<Material>, Problem> {
        let mut texture_means: HashMap<usize, Option<Vec3>> = HashMap::new();
        let mut materials = Vec::new();
        for m in self.doc.materials() {
            let name = m.name().map_or_else(|| format!("material {}", m.index().unwrap_or(0)), str::to_string);
            let pbr = m.pbr_metallic_roughness();
            let base = Vec3::from_slice(&pbr.base_color_factor()[..3]);
            let base_texture = match pbr.base_color_texture() {
                Some(info) => self.texture_mean(&info.texture(), buffers, &mut texture_means),
                None => Vec3::ONE,
            };
            let emissive_texture = match m.emissive_texture() {
                Some(info) => self.texture_mean(&info.texture(), buffers, &mut texture_means),
                None => Vec3::ONE,
            };
            let emission = Vec3::from(m.emissive_factor()) * m.emissive_strength().unwrap_or(1.0) * emissive_texture;
            let albedo = (base * base_texture).clamp(Vec3::ZERO, Vec3::ONE);
            if !albedo.is_finite() || !emission.is_finite() || emission.min_element() < 0.0 {
                return Err(invalid(format!("{name}: colour factors must be finite and non-negative")));
            }
            materials.push(Material {
                name,
                albedo,
                emission,
                double_sided: m.double_sided(),
                alpha_mode: match m.alpha_mode() {
                    gltf::material::AlphaMode::Opaque => AlphaMode::Opaque,
                    gltf::material::AlphaMode::Mask => AlphaMode::Mask,
                    gltf::material::AlphaMode::Blend => AlphaMode::Blend,
                },
            });
        }
        Ok(materials)
    }

    /// Mean linear colour of a texture's image, decoded once per image. An image that cannot be
    /// read counts as white, with a warning: the factor alone still gives a usable albedo.
    fn texture_mean(&mut self, texture: &gltf::Texture, buffers: &[Vec<u8>], cache: &mut HashMap<usize, Option<Vec3>>) -> Vec3 {
        let image = texture.source();
        let index = image.index();
        if let std::collections::hash_map::Entry::Vacant(slot) = cache.entry(index) {
            let mean = match self.decode_mean(&image, buffers) {
                Ok(mean) => Some(mean),
                Err(why) => {
                    self.warnings.push(format!("image {index}: {why}; using white for its mean colour"));
                    None
                }
            };
            slot.insert(mean);
        }
        cache[&index].unwrap_or(Vec3::ONE)
    }

    fn decode_mean(&self, image: &gltf::Image, buffers: &[Vec<u8>]) -> Result<Vec3, String> {
        let bytes = match image.source() {
            gltf::image::Source::View { view, .. } => buffers[view.buffer().index()][view.offset()..view.offset() + view.length()].to_vec(),
            gltf::image::Source::Uri { uri, .. } => self.read_uri(uri).map_err(|(_, why)| why)?,
        };
        let mut reader = image::ImageReader::new(std::io::Cursor::new(bytes))
            .with_guessed_format()
            .map_err(|e| format!("cannot read: {e}"))?;
        let mut limits = image::Limits::default();
        limits.max_image_width = Some(16384);
        limits.max_image_height = Some(16384);
        limits.max_alloc = Some(1 << 30);
        reader.limits(limits);
        let decoded = reader.decode().map_err(|e| format!("cannot decode (lpnnd reads PNG and JPEG): {e}"))?.into_rgb8();
        Ok(mean_linear_rgb(decoded.as_raw()))
    }
}

/// What a triangle primitive's world triangles are made of: the world transform, the mode,
/// the material index, the positions and the indices, if any.
fn primitive_key(world: &DMat4, mode: Mode, material: u32, positions: &[[f32; 3]], indices: Option<&[u32]>) -> [u8; 32] {
    let mut h = blake3::Hasher::new();
    world.to_cols_array().iter().for_each(|c| {
        h.update(&c.to_le_bytes());
    });
    h.update(&mode.as_gl_enum().to_le_bytes());
    h.update(&material.to_le_bytes());
    let bytes: Vec<u8> = positions.iter().flatten().flat_map(|c| c.to_le_bytes()).collect();
    h.update(&(bytes.len() as u64).to_le_bytes());
    h.update(&bytes);
    h.update(&[u8::from(indices.is_some())]);
    if let Some(indices) = indices {
        let bytes: Vec<u8> = indices.iter().flat_map(|i| i.to_le_bytes()).collect();
        h.update(&bytes);
    }
    *h.finalize().as_bytes()
}

/// Whether every edge of `triangles` is shared by an even number of them (matching vertices by
/// exact position, since exporters split vertices at UV and normal seams). Degenerate edges are
/// ignored.
fn is_watertight(triangles: &[WorldTriangle]) -> bool {
    if triangles.is_empty() {
        return false;
    }
    // Hundreds of thousands of edges in a large level: each distinct corner numbered once (a
    // fast hash, not a DoS-resistant one), then the edges as pairs of numbers, sorted.
    let mut corners: rustc_hash::FxHashMap<[u64; 3], u32> = rustc_hash::FxHashMap::default();
    corners.reserve(triangles.len());
    let mut edges: Vec<u64> = Vec::with_capacity(3 * triangles.len());
    for t in triangles {
        let ids = t.v.map(|p| {
            let next = corners.len() as u32;
            *corners.entry(p.to_array().map(f64::to_bits)).or_insert(next)
        });
        for k in 0..3 {
            let (a, b) = (ids[k], ids[(k + 1) % 3]);
            if a != b {
                edges.push(u64::from(a.min(b)) << 32 | u64::from(a.max(b)));
            }
        }
    }
    edges.sort_unstable();
    edges.chunk_by(|a, b| a == b).all(|run| run.len() % 2 == 0)
}

/// Mean of sRGB-encoded RGB8 pixels, in linear light.
fn mean_linear_rgb(rgb8: &[u8]) -> Vec3 {
    let table: [f64; 256] = std::array::from_fn(|i| srgb_to_linear(i as f64 / 255.0));
    let mut sum = [0.0f64; 3];
    for px in rgb8.chunks_exact(3) {
        for c in 0..3 {
            sum[c] += table[px[c] as usize];
        }
    }
    let n = (rgb8.len() / 3).max(1) as f64;
    Vec3::new((sum[0] / n) as f32, (sum[1] / n) as f32, (sum[2] / n) as f32)
}

/// The sRGB electro-optical transfer function (IEC 61966-2-1).
pub fn srgb_to_linear(c: f64) -> f64 {
    if c <= 0.04045 { c / 12.92 } else { ((c + 0.055) / 1.055).powf(2.4) }
}

/// Decodes `%XX` escapes in a URI path (glTF URIs are RFC 3986 references; the live view's
/// request paths too).
pub fn percent_decode(uri: &str) -> String {
    let bytes = uri.as_bytes();
    let mut out = Vec::with_capacity(bytes.len());
    let mut i = 0;
    while i < bytes.len() {
        let hex = |b: u8| (b as char).to_digit(16);
        if let (b'%', Some(Some(hi)), Some(Some(lo))) = (bytes[i], bytes.get(i + 1).map(|&b| hex(b)), bytes.get(i + 2).map(|&b| hex(b))) {
            out.push((hi * 16 + lo) as u8);
            i += 3;
        } else {
            out.push(bytes[i]);
            i += 1;
        }
    }
    String::from_utf8_lossy(&out).into_owned()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A load given the last one's geometry takes it where only materials changed (a doctored
    /// geometry with the same key shows it was taken), and then gives a fresh load's scene;
    /// after a node moved, a primitive's material or the material count changed, or at another
    /// unit scale, it loads the geometry afresh.
    #[test]
    fn a_load_reuses_the_last_geometry_only_where_it_is_the_same() {
        use crate::scene::export::{GltfBuilder, MaterialDesc};
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("level.gltf");
        let mut b = GltfBuilder::new();
        let grey = b.material(&MaterialDesc::diffuse("grey", [0.5; 3]));
        let red = b.material(&MaterialDesc::diffuse("red", [0.8, 0.1, 0.1]));
        b.add_box("floor", [0.0, -0.1, 0.0], [4.0, 0.0, 4.0], Some(grey));
        b.add_box("crate", [1.0, 0.0, 1.0], [1.5, 0.5, 1.5], Some(red));
        b.add_box("plain", [2.0, 0.0, 2.0], [2.5, 0.5, 2.5], None);
        b.write_gltf_with_bin(&path).unwrap();
        let (_, geometry) = load_reusing(&path, 1.0, None).unwrap();
        assert!(geometry.default_material);
        let doctored = Arc::new(Geometry { triangles: Vec::new(), closed: Vec::new(), ..Geometry::clone(&geometry) });
        let edit = |change: &dyn Fn(&mut serde_json::Value)| {
            let mut doc: serde_json::Value = serde_json::from_slice(&std::fs::read(&path).unwrap()).unwrap();
            change(&mut doc);
            std::fs::write(&path, serde_json::to_vec(&doc).unwrap()).unwrap();
        };
        let fresh = || format!("{:?}", load(&path, 1.0).unwrap());

        edit(&|doc| doc["materials"][1]["pbrMetallicRoughness"]["baseColorFactor"] = serde_json::json!([0.1, 0.3, 0.9, 1.0]));
        assert!(load_reusing(&path, 1.0, Some(&doctored)).unwrap().0.triangles.is_empty(), "a recolour keeps the geometry");
        let (_, geometry) = load_reusing(&path, 1.0, None).unwrap();
        assert_eq!(format!("{:?}", load_reusing(&path, 1.0, Some(&geometry)).unwrap().0), fresh());
        assert!(!load_reusing(&path, 2.0, Some(&doctored)).unwrap().0.triangles.is_empty(), "another unit scale");

        let geometry_edits: [&dyn Fn(&mut serde_json::Value); 3] = [
            &|doc| doc["nodes"][1]["translation"] = serde_json::json!([0.3, 0.0, 0.0]),
            &|doc| doc["meshes"][1]["primitives"][0]["material"] = serde_json::json!(0),
            &|doc| doc["materials"].as_array_mut().unwrap().push(serde_json::json!({ "name": "unused" })),
        ];
        for change in geometry_edits {
            let (_, before) = load_reusing(&path, 1.0, None).unwrap();
            let doctored = Arc::new(Geometry { triangles: Vec::new(), closed: Vec::new(), ..Geometry::clone(&before) });
            edit(change);
            let (scene, _) = load_reusing(&path, 1.0, Some(&doctored)).unwrap();
            assert_eq!(format!("{scene:?}"), fresh());
        }
    }

    /// After one node moved, a kept load takes the other primitives' triangles as they were
    /// (doctored here to read as open: they show where they came from) and reads the moved
    /// one's again.
    #[test]
    fn a_load_reads_again_only_the_primitives_that_changed() {
        use crate::scene::export::GltfBuilder;
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("level.gltf");
        let mut b = GltfBuilder::new();
        for (name, x) in [("floor", 0.0), ("crate", 1.0), ("plain", 2.0)] {
            b.add_box(name, [x, 0.0, 0.0], [x + 0.5, 0.5, 0.5], None);
        }
        b.write_gltf_with_bin(&path).unwrap();
        let (scene, before) = load_reusing(&path, 1.0, None).unwrap();
        assert_eq!((scene.closed.len(), before.primitives.len()), (36, 3));
        assert!(scene.closed.iter().all(|&c| c), "boxes are closed");
        let open = before.primitives.iter().map(|(k, t)| (*k, t.iter().map(|t| WorldTriangle { closed: false, ..*t }).collect())).collect();
        let doctored = Arc::new(Geometry { primitives: open, ..Geometry::clone(&before) });
        let mut doc: serde_json::Value = serde_json::from_slice(&std::fs::read(&path).unwrap()).unwrap();
        doc["nodes"][1]["translation"] = serde_json::json!([0.0, 0.3, 0.0]);
        std::fs::write(&path, serde_json::to_vec(&doc).unwrap()).unwrap();
        let (scene, after) = load_reusing(&path, 1.0, Some(&doctored)).unwrap();
        let expected: Vec<bool> = (0..36).map(|i| (12..24).contains(&i)).collect();
        assert_eq!(scene.closed, expected, "only the moved crate was read again");
        assert_eq!(after.primitives.len(), 3, "the next load can take all three");
    }

    #[test]
    fn srgb_mean_is_linear() {
        assert_eq!(mean_linear_rgb(&[255, 255, 255, 0, 0, 0]), Vec3::splat(0.5));
        assert!((srgb_to_linear(0.5) - 0.21404).abs() < 1e-5);
    }

    #[test]
    fn percent_escapes_decode() {
        assert_eq!(percent_decode("my%20scene.bin"), "my scene.bin");
        assert_eq!(percent_decode("100%"), "100%");
        assert_eq!(percent_decode("a%2"), "a%2");
    }
}
