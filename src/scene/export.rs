//! Writing glTF: a small builder for the levels lpnnd generates itself (the shipped examples, the
//! training scenes, test fixtures). It writes plain JSON through `serde_json`, so a test can also
//! take the document and break it on purpose.

use base64::Engine as _;
use serde_json::{json, Value};
use std::path::Path;

/// glTF primitive modes (glTF 2.0 §5.24.4).
pub mod mode {
    pub const POINTS: u32 = 0;
    pub const LINES: u32 = 1;
    pub const TRIANGLES: u32 = 4;
    pub const TRIANGLE_STRIP: u32 = 5;
    pub const TRIANGLE_FAN: u32 = 6;
}

/// A node's local transform.
#[derive(Clone, Debug)]
pub enum Transform {
    Identity,
    Trs { translation: [f32; 3], rotation: [f32; 4], scale: [f32; 3] },
    /// Column-major 4×4.
    Matrix([f32; 16]),
}

impl Transform {
    pub fn translation(t: [f32; 3]) -> Transform {
        Transform::Trs { translation: t, rotation: [0.0, 0.0, 0.0, 1.0], scale: [1.0; 3] }
    }
}

#[derive(Clone, Debug)]
pub struct MaterialDesc {
    pub name: String,
    /// Linear RGBA.
    pub base_color: [f32; 4],
    pub emissive: [f32; 3],
    /// `KHR_materials_emissive_strength`; `None` leaves the extension out.
    pub emissive_strength: Option<f32>,
    pub double_sided: bool,
}

impl MaterialDesc {
    pub fn diffuse(name: &str, rgb: [f32; 3]) -> MaterialDesc {
        MaterialDesc { name: name.into(), base_color: [rgb[0], rgb[1], rgb[2], 1.0], emissive: [0.0; 3], emissive_strength: None, double_sided: false }
    }
}

/// The light types of `KHR_lights_punctual`.
#[derive(Clone, Debug)]
pub enum LightDesc {
    Point { color: [f32; 3], intensity: f32, range: Option<f32> },
    Spot { color: [f32; 3], intensity: f32, range: Option<f32>, inner_cone: f32, outer_cone: f32 },
    Directional { color: [f32; 3], intensity: f32 },
}

#[derive(Default)]
pub struct GltfBuilder {
    bin: Vec<u8>,
    views: Vec<Value>,
    accessors: Vec<Value>,
    meshes: Vec<Value>,
    materials: Vec<Value>,
    lights: Vec<Value>,
    nodes: Vec<Value>,
    roots: Vec<usize>,
}

impl GltfBuilder {
    pub fn new() -> GltfBuilder {
        GltfBuilder::default()
    }

    pub fn material(&mut self, m: &MaterialDesc) -> usize {
        let mut value = json!({
            "name": m.name,
            "pbrMetallicRoughness": { "baseColorFactor": m.base_color, "metallicFactor": 0.0, "roughnessFactor": 1.0 },
            "emissiveFactor": m.emissive,
            "doubleSided": m.double_sided,
        });
        if let Some(strength) = m.emissive_strength {
            value["extensions"] = json!({ "KHR_materials_emissive_strength": { "emissiveStrength": strength } });
        }
        self.materials.push(value);
        self.materials.len() - 1
    }

    /// A mesh of one primitive: `positions` (f32 × 3) with optional u32 `indices`.
    pub fn mesh(&mut self, name: &str, positions: &[[f32; 3]], indices: Option<&[u32]>, primitive_mode: u32, material: Option<usize>) -> usize {
        let (min, max) = positions.iter().fold(([f32::INFINITY; 3], [f32::NEG_INFINITY; 3]), |(mut lo, mut hi), p| {
            for i in 0..3 {
                lo[i] = lo[i].min(p[i]);
                hi[i] = hi[i].max(p[i]);
            }
            (lo, hi)
        });
        let position_bytes: Vec<u8> = positions.iter().flatten().flat_map(|c| c.to_le_bytes()).collect();
        let view = self.view(&position_bytes, Some(34962));
        let mut position_accessor = json!({ "bufferView": view, "componentType": 5126, "count": positions.len(), "type": "VEC3" });
        if !positions.is_empty() {
            position_accessor["min"] = json!(min);
            position_accessor["max"] = json!(max);
        }
        self.accessors.push(position_accessor);
        let mut primitive = json!({ "attributes": { "POSITION": self.accessors.len() - 1 }, "mode": primitive_mode });
        if let Some(indices) = indices {
            let bytes: Vec<u8> = indices.iter().flat_map(|i| i.to_le_bytes()).collect();
            let view = self.view(&bytes, Some(34963));
            self.accessors.push(json!({ "bufferView": view, "componentType": 5125, "count": indices.len(), "type": "SCALAR" }));
            primitive["indices"] = json!(self.accessors.len() - 1);
        }
        if let Some(material) = material {
            primitive["material"] = json!(material);
        }
        self.meshes.push(json!({ "name": name, "primitives": [primitive] }));
        self.meshes.len() - 1
    }

    fn view(&mut self, bytes: &[u8], target: Option<u32>) -> usize {
        while !self.bin.len().is_multiple_of(4) {
            self.bin.push(0);
        }
        let mut view = json!({ "buffer": 0, "byteOffset": self.bin.len(), "byteLength": bytes.len() });
        if let Some(target) = target {
            view["target"] = json!(target);
        }
        self.bin.extend_from_slice(bytes);
        self.views.push(view);
        self.views.len() - 1
    }

    pub fn light(&mut self, name: &str, light: &LightDesc) -> usize {
        let mut value = match light {
            LightDesc::Point { color, intensity, range } => json!({ "type": "point", "color": color, "intensity": intensity, "range": range }),
            LightDesc::Spot { color, intensity, range, inner_cone, outer_cone } => json!({
                "type": "spot", "color": color, "intensity": intensity, "range": range,
                "spot": { "innerConeAngle": inner_cone, "outerConeAngle": outer_cone }
            }),
            LightDesc::Directional { color, intensity } => json!({ "type": "directional", "color": color, "intensity": intensity }),
        };
        value["name"] = json!(name);
        if value["range"].is_null() {
            value.as_object_mut().expect("light is an object").remove("range");
        }
        self.lights.push(value);
        self.lights.len() - 1
    }

    /// An axis-aligned box (12 outward-facing triangles) as its own mesh and root node.
    pub fn add_box(&mut self, name: &str, min: [f32; 3], max: [f32; 3], material: Option<usize>) -> usize {
        let (positions, indices) = box_mesh(min, max);
        let mesh = self.mesh(name, &positions, Some(&indices), mode::TRIANGLES, material);
        self.node(name, Transform::Identity, Some(mesh), None, &[])
    }

    /// Adds a node; it is a scene root unless it is later given as another node's child.
    pub fn node(&mut self, name: &str, transform: Transform, mesh: Option<usize>, light: Option<usize>, children: &[usize]) -> usize {
        let mut node = json!({ "name": name });
        match transform {
            Transform::Identity => {}
            Transform::Trs { translation, rotation, scale } => {
                node["translation"] = json!(translation);
                node["rotation"] = json!(rotation);
                node["scale"] = json!(scale);
            }
            Transform::Matrix(m) => node["matrix"] = json!(m),
        }
        if let Some(mesh) = mesh {
            node["mesh"] = json!(mesh);
        }
        if let Some(light) = light {
            node["extensions"] = json!({ "KHR_lights_punctual": { "light": light } });
        }
        if !children.is_empty() {
            node["children"] = json!(children);
            self.roots.retain(|r| !children.contains(r));
        }
        self.nodes.push(node);
        self.roots.push(self.nodes.len() - 1);
        self.nodes.len() - 1
    }

    /// The JSON document; `buffer_uri` is the buffer's URI (`None` for a GLB's binary chunk).
    pub fn document(&self, buffer_uri: Option<String>) -> Value {
        let mut extensions_used = Vec::new();
        if !self.lights.is_empty() {
            extensions_used.push("KHR_lights_punctual");
        }
        if self.materials.iter().any(|m| m.get("extensions").is_some()) {
            extensions_used.push("KHR_materials_emissive_strength");
        }
        let mut buffer = json!({ "byteLength": self.bin.len() });
        if let Some(uri) = buffer_uri {
            buffer["uri"] = json!(uri);
        }
        let mut doc = json!({
            "asset": { "version": "2.0", "generator": concat!("lpnnd ", env!("CARGO_PKG_VERSION")) },
            "scene": 0,
            "scenes": [{ "nodes": self.roots }],
            "nodes": self.nodes,
            "meshes": self.meshes,
            "materials": self.materials,
            "accessors": self.accessors,
            "bufferViews": self.views,
            "buffers": if self.bin.is_empty() { json!([]) } else { json!([buffer]) },
        });
        if !extensions_used.is_empty() {
            doc["extensionsUsed"] = json!(extensions_used);
        }
        if !self.lights.is_empty() {
            doc["extensions"] = json!({ "KHR_lights_punctual": { "lights": self.lights } });
        }
        doc
    }

    /// A self-contained `.gltf` with the buffer as a base64 data URI.
    pub fn to_embedded_gltf(&self) -> Vec<u8> {
        let uri = format!("data:application/octet-stream;base64,{}", base64::engine::general_purpose::STANDARD.encode(&self.bin));
        serde_json::to_vec_pretty(&self.document(Some(uri))).expect("JSON values serialize")
    }

    /// A `.gltf` plus an external buffer file `<stem>.bin` beside it.
    pub fn write_gltf_with_bin(&self, path: &Path) -> std::io::Result<()> {
        let bin_name = format!("{}.bin", path.file_stem().unwrap_or_default().to_string_lossy());
        std::fs::write(path.with_file_name(&bin_name), &self.bin)?;
        std::fs::write(path, serde_json::to_vec_pretty(&self.document(Some(bin_name))).expect("JSON values serialize"))
    }

    /// A binary `.glb` (glTF 2.0 §4.4).
    pub fn to_glb(&self) -> Vec<u8> {
        glb(&self.document(None), &self.bin)
    }

    /// [`to_glb`](Self::to_glb), written to `path`.
    pub fn write_glb(&self, path: &Path) -> std::io::Result<()> {
        std::fs::write(path, self.to_glb())
    }
}

/// The 8 corners and 36 indices of an axis-aligned box, counter-clockwise seen from outside.
pub fn box_mesh(min: [f32; 3], max: [f32; 3]) -> (Vec<[f32; 3]>, Vec<u32>) {
    let corner = |i: usize| [if i & 1 == 0 { min[0] } else { max[0] }, if i & 2 == 0 { min[1] } else { max[1] }, if i & 4 == 0 { min[2] } else { max[2] }];
    // Corner i has bit 0 = x, bit 1 = y, bit 2 = z; two triangles per face.
    const FACES: [[u32; 4]; 6] = [[0, 4, 6, 2], [1, 3, 7, 5], [0, 1, 5, 4], [2, 6, 7, 3], [0, 2, 3, 1], [4, 5, 7, 6]];
    let indices = FACES.iter().flat_map(|f| [f[0], f[1], f[2], f[0], f[2], f[3]]).collect();
    ((0..8).map(corner).collect(), indices)
}

/// Packs a JSON document and a binary chunk as GLB.
pub fn glb(document: &Value, bin: &[u8]) -> Vec<u8> {
    let mut json_chunk = serde_json::to_vec(document).expect("JSON values serialize");
    while !json_chunk.len().is_multiple_of(4) {
        json_chunk.push(b' ');
    }
    let mut bin_chunk = bin.to_vec();
    while !bin_chunk.len().is_multiple_of(4) {
        bin_chunk.push(0);
    }
    let total = 12 + 8 + json_chunk.len() + if bin.is_empty() { 0 } else { 8 + bin_chunk.len() };
    let mut out = Vec::with_capacity(total);
    out.extend_from_slice(b"glTF");
    out.extend_from_slice(&2u32.to_le_bytes());
    out.extend_from_slice(&(total as u32).to_le_bytes());
    out.extend_from_slice(&(json_chunk.len() as u32).to_le_bytes());
    out.extend_from_slice(b"JSON");
    out.extend_from_slice(&json_chunk);
    if !bin.is_empty() {
        out.extend_from_slice(&(bin_chunk.len() as u32).to_le_bytes());
        out.extend_from_slice(b"BIN\0");
        out.extend_from_slice(&bin_chunk);
    }
    out
}
