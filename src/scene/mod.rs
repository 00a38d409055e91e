//! The engine-neutral scene: what every later stage sees of a level.
//!
//! A [`Scene`] is a flat list of triangles in a *local* frame (metres, f32, origin near the level),
//! the materials as light transport needs them, and the lights. Only [`gltf`] knows the
//! file format; nothing downstream sees glTF types.
//!
//! Coordinates: the file's world space is in *scene units*; `unit_scale` (metres per scene unit)
//! turns them into metres. [`Frame`] holds the f64 translation between world metres and the local
//! frame, so a level a million metres from the world origin still traces at full f32 precision.

pub mod export;
pub mod gltf;
mod frame;

pub use frame::Frame;

use glam::Vec3;
use std::path::PathBuf;

/// One triangle in the local frame (metres). Winding is counter-clockwise seen from the front,
/// already corrected for mirroring node transforms.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Triangle {
    pub v: [Vec3; 3],
    /// Index into [`Scene::materials`].
    pub material: u32,
}

impl Triangle {
    /// Unnormalised geometric normal `(v1 - v0) × (v2 - v0)`: points to the front side.
    pub fn normal_raw(&self) -> Vec3 {
        (self.v[1] - self.v[0]).cross(self.v[2] - self.v[0])
    }

    /// The point with barycentric weights `u` for `v[1]` and `w` for `v[2]`, as the tracer's
    /// hits give them: one expression wherever a hit point is rebuilt, so it is the same bits.
    pub fn point(&self, u: f32, w: f32) -> Vec3 {
        let [a, b, c] = self.v;
        a + (b - a) * u + (c - a) * w
    }

    pub fn area(&self) -> f32 {
        0.5 * self.normal_raw().length()
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum AlphaMode {
    Opaque,
    Mask,
    Blend,
}

/// A surface as the light transport needs it: diffuse albedo and emitted radiance.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct Material {
    pub name: String,
    /// Diffuse reflectance, linear RGB in [0, 1]: `baseColorFactor` × mean linear texture colour.
    pub albedo: Vec3,
    /// Emitted radiance, linear RGB (glTF emissive × strength × mean emissive texture colour).
    pub emission: Vec3,
    pub double_sided: bool,
    pub alpha_mode: AlphaMode,
}

impl Material {
    /// glTF's default material: white, not emissive, single-sided, opaque.
    pub fn gltf_default() -> Material {
        Material {
            name: "(default)".to_string(),
            albedo: Vec3::ONE,
            emission: Vec3::ZERO,
            double_sided: false,
            alpha_mode: AlphaMode::Opaque,
        }
    }

    pub fn is_emissive(&self) -> bool {
        self.emission.max_element() > 0.0
    }
}

#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
#[serde(tag = "type", rename_all = "lowercase")]
pub enum LightKind {
    /// Intensity in candela.
    Point,
    /// Intensity in candela; cone angles in radians from the axis.
    Spot { inner_cone: f32, outer_cone: f32 },
    /// Illuminance in lux; no position.
    Directional,
}

/// Where a light came from, so messages can name it.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum LightSource {
    /// `KHR_lights_punctual`, attached to this node index.
    Gltf { node: usize },
    /// `[[lights]]` entry of the merged side-car configuration.
    Config { index: usize },
}

/// A punctual light, in `KHR_lights_punctual` units.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct Light {
    pub name: String,
    pub kind: LightKind,
    /// Local frame, metres (unused for directional lights).
    pub position: Vec3,
    /// Unit vector: the direction the light travels (a node's local −Z).
    pub direction: Vec3,
    /// Linear RGB.
    pub color: Vec3,
    /// Candela (point, spot) or lux (directional).
    pub intensity: f32,
    /// Metres; `None` = infinite.
    pub range: Option<f32>,
    pub source: LightSource,
}

/// Axis-aligned box in the local frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Aabb {
    pub min: Vec3,
    pub max: Vec3,
}

impl Aabb {
    pub const EMPTY: Aabb = Aabb { min: Vec3::INFINITY, max: Vec3::NEG_INFINITY };

    pub fn grow(&mut self, p: Vec3) {
        self.min = self.min.min(p);
        self.max = self.max.max(p);
    }

    pub fn is_empty(&self) -> bool {
        self.min.cmpgt(self.max).any()
    }

    pub fn size(&self) -> Vec3 {
        if self.is_empty() { Vec3::ZERO } else { self.max - self.min }
    }
}

/// A loaded level, ready for tracing.
#[derive(Clone, Debug)]
pub struct Scene {
    pub source: PathBuf,
    /// blake3 of the scene file's bytes, hex.
    pub source_hash: String,
    pub frame: Frame,
    pub triangles: Vec<Triangle>,
    /// Per triangle: it belongs to a watertight primitive (every edge shared by an even number of
    /// its triangles), so its back side is the inside of a solid whatever `doubleSided` says.
    pub closed: Vec<bool>,
    pub materials: Vec<Material>,
    pub lights: Vec<Light>,
    /// Bounds of the triangles, local frame.
    pub bounds: Aabb,
    /// Things the loader skipped or repaired; shown by `lpnnd info` and logged.
    pub warnings: Vec<String>,
}

/// Loads `path` and adds the side-car lights of `config`: the scene every later stage sees.
pub fn load(path: &std::path::Path, config: &crate::config::Config) -> Result<Scene, gltf::SceneError> {
    let mut scene = gltf::load(path, config.unit_scale)?;
    scene.add_config_lights(&config.lights);
    Ok(scene)
}

impl Scene {
    /// Appends `[[lights]]` from the configuration (positions in scene units, range in metres).
    pub fn add_config_lights(&mut self, lights: &[crate::config::LightConfig]) {
        use crate::config::LightType;
        for (index, l) in lights.iter().enumerate() {
            let kind = match l.kind {
                LightType::Point => LightKind::Point,
                LightType::Spot => LightKind::Spot { inner_cone: l.inner_cone, outer_cone: l.outer_cone },
                LightType::Directional => LightKind::Directional,
            };
            // Validated config: positioned lights have a position, aimed lights a non-zero direction.
            let position = l.position.map_or(Vec3::ZERO, |p| self.frame.to_local(glam::DVec3::from(p)));
            let direction = l.direction.map_or(Vec3::NEG_Y, |d| glam::DVec3::from(d).normalize().as_vec3());
            self.lights.push(Light {
                name: l.name.clone().unwrap_or_else(|| format!("lights[{index}]")),
                kind,
                position,
                direction,
                color: Vec3::from(l.color),
                intensity: l.intensity,
                range: l.range,
                source: LightSource::Config { index },
            });
        }
    }
}
