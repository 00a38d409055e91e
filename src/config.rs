//! Settings: built-in defaults → `lpnn.toml` in the scene's folder → `<stem>.lpnn.toml` next to
//! the scene → an explicit `--config` file → command-line flags.
//!
//! Every layer is a TOML table merged key by key onto the layers before it (tables merge
//! recursively; any other value, arrays such as `[[lights]]` included, replaces the earlier one).
//! Each layer is validated as soon as it is merged, so an unknown key or a bad value is reported
//! with the file that introduced it. The defaults live in `config/default.toml`, which documents
//! every key and is compiled into the binary.

use serde::{Deserialize, Serialize};
use std::fmt;
use std::path::{Path, PathBuf};

/// The built-in defaults, with every key documented.
pub const DEFAULT_TOML: &str = include_str!("../config/default.toml");

/// The fully merged, validated settings for one scene. (Unknown keys are caught by
/// `serde_ignored` in [`parse`], which knows their full path, rather than `deny_unknown_fields`.)
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Config {
    /// Metres per scene unit.
    pub unit_scale: f64,
    /// Probe volume in scene units; `None` = the scene's bounding box.
    pub volume: Option<VolumeConfig>,
    pub grid: GridConfig,
    pub trace: TraceConfig,
    pub validity: ValidityConfig,
    pub features: FeaturesConfig,
    pub output: OutputConfig,
    pub eval: EvalConfig,
    // Sections added after probe files began recording their settings default to the built-in
    // values, so older files still read (user settings always arrive merged onto the defaults).
    #[serde(default = "built_in_cache")]
    pub cache: CacheConfig,
    #[serde(default = "built_in_select")]
    pub select: SelectConfig,
    /// `None` = no sky: rays that escape see black.
    pub sky: Option<SkyConfig>,
    /// Lights added to the scene's own `KHR_lights_punctual` lights.
    #[serde(default)]
    pub lights: Vec<LightConfig>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct VolumeConfig {
    pub min: [f64; 3],
    pub max: [f64; 3],
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GridConfig {
    /// Distance between neighbouring candidate probes, metres.
    pub spacing: f64,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TraceConfig {
    /// Rays per probe.
    pub rays: u32,
    pub bounces: Bounces,
    pub seed: u64,
    /// Whether punctual lights' direct light at the probe itself is part of its SH.
    pub probe_light: ProbeLight,
    /// Run every effect, even those the effects plan would skip (to check the plan).
    pub force_effects: bool,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ProbeLight {
    /// Direct + indirect, as Unity's baked probes store it.
    All,
    /// Only light that reached the probe via a surface (or the sky).
    Indirect,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ValidityConfig {
    /// Fixed directions cast from each ELP to tell free space from the inside of geometry.
    pub rays: u32,
    /// An ELP whose rays hit back faces more often than this is inside geometry.
    pub backface_fraction: f64,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EvalConfig {
    /// Evaluation points (where dynamic objects may be) in the probe volume's free space.
    pub points: u32,
    /// The objective the error-driven methods decimate against has at least this many evaluation
    /// points per valid ELP (`points` is the floor): fewer than the probes kept, and it overfits.
    pub points_per_elp: f64,
    /// Rays traced for each evaluation point's reference SH.
    pub reference_rays: u32,
    /// Evaluation points keep at least this distance (metres) from every surface.
    pub clearance: f64,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CacheConfig {
    /// Edge of a cache cell, in ELPs: the unit the cache stores and re-traces.
    pub cell_elps: u32,
    /// Most memory, MiB, the daemon's shading records of one level may take.
    pub kept_records_mb: u32,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SelectConfig {
    /// The importance model's file; empty = the built-in one.
    pub model: String,
    /// Keep the top `(1 − threshold)` fraction (by score, or by greedy's order).
    pub threshold: f64,
    /// `--method rounds` and `fast`: the fraction of the removable probes each round removes.
    #[serde(default = "built_in_round_fraction")]
    pub round_fraction: f64,
    /// `--method fast`: greedy itself makes the removals from this multiple of the budget down.
    #[serde(default = "built_in_exact_from")]
    pub exact_from: f64,
    /// See [`crate::select::Spread`].
    pub min_distance: f64,
    pub exempt_score: f64,
}

impl SelectConfig {
    pub fn model_path(&self) -> Option<&Path> {
        (!self.model.is_empty()).then(|| Path::new(&self.model))
    }

    pub fn spread(&self) -> crate::select::Spread {
        crate::select::Spread { min_distance: self.min_distance, exempt_score: self.exempt_score }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct OutputConfig {
    /// Window each written probe's SH just enough that its irradiance is never negative.
    pub dering: bool,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FeaturesConfig {
    /// Radius of the sphere the variance features sample, in grid spacings.
    pub radius_spacings: f64,
    /// Sample points on that sphere.
    pub samples: u32,
    /// A primary ray hitting closer than this (metres) counts as occluded.
    pub occlusion_distance: f64,
}

impl Config {
    /// Radius of the features' sample sphere around each ELP, metres (the variance features read
    /// the light field on it; transport casts the normal-variance rays from it).
    pub fn feature_sphere_radius_m(&self) -> f32 {
        (self.features.radius_spacings * self.grid.spacing) as f32
    }
}

/// Number of indirect bounces: fixed, or chosen from the scene's albedos.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Bounces {
    Auto,
    Fixed(u32),
}

impl Serialize for Bounces {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match self {
            Bounces::Auto => s.serialize_str("auto"),
            Bounces::Fixed(n) => s.serialize_u32(*n),
        }
    }
}

impl<'de> Deserialize<'de> for Bounces {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        #[derive(Deserialize)]
        #[serde(untagged)]
        enum Repr {
            Count(u32),
            Word(String),
        }
        match Repr::deserialize(d).map_err(|_| serde::de::Error::custom("expected \"auto\" or a non-negative integer"))? {
            Repr::Count(n) => Ok(Bounces::Fixed(n)),
            Repr::Word(w) if w == "auto" => Ok(Bounces::Auto),
            Repr::Word(w) => Err(serde::de::Error::custom(format!("expected \"auto\" or a non-negative integer, found \"{w}\""))),
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SkyConfig {
    /// Radiance, linear RGB.
    pub color: [f32; 3],
    pub intensity: f32,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LightType {
    Point,
    Spot,
    Directional,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LightConfig {
    #[serde(rename = "type")]
    pub kind: LightType,
    #[serde(default)]
    pub name: Option<String>,
    /// Scene units (point, spot).
    #[serde(default)]
    pub position: Option<[f64; 3]>,
    /// The direction the light travels (spot, directional).
    #[serde(default)]
    pub direction: Option<[f64; 3]>,
    #[serde(default = "white")]
    pub color: [f32; 3],
    /// Candela (point, spot) or lux (directional).
    pub intensity: f32,
    /// Metres; absent = infinite.
    #[serde(default)]
    pub range: Option<f32>,
    /// Radians (spot); KHR_lights_punctual's defaults.
    #[serde(default)]
    pub inner_cone: f32,
    #[serde(default = "quarter_pi")]
    pub outer_cone: f32,
}

fn white() -> [f32; 3] {
    [1.0; 3]
}

fn quarter_pi() -> f32 {
    std::f32::consts::FRAC_PI_4
}

/// A bad setting, attributed to the layer that introduced it.
#[derive(Debug, Clone, PartialEq)]
pub struct ConfigError {
    /// The file (or "command line") the offending value came from.
    pub origin: String,
    pub message: String,
}

impl fmt::Display for ConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}: {}", self.origin, self.message)
    }
}

impl std::error::Error for ConfigError {}

/// One source of settings, in merge order.
#[derive(Clone, Debug)]
pub struct Layer {
    pub origin: String,
    pub table: toml::Table,
}

impl Layer {
    pub fn from_file(path: &Path) -> Result<Layer, ConfigError> {
        let origin = path.display().to_string();
        let text = std::fs::read_to_string(path)
            .map_err(|e| ConfigError { origin: origin.clone(), message: format!("cannot read: {e}") })?;
        Layer::parse(origin, &text)
    }

    /// A layer from TOML text; `origin` names it in errors.
    pub fn parse(origin: impl Into<String>, text: &str) -> Result<Layer, ConfigError> {
        let origin = origin.into();
        let table = text.parse::<toml::Table>().map_err(|e| ConfigError { origin: origin.clone(), message: e.to_string() })?;
        Ok(Layer { origin, table })
    }
}

/// The side-car files that apply to `scene`, in merge order, whether or not they exist.
pub fn sidecar_paths(scene: &Path) -> [PathBuf; 2] {
    let folder = scene.parent().unwrap_or(Path::new("."));
    let stem = scene.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    [folder.join("lpnn.toml"), folder.join(format!("{stem}.lpnn.toml"))]
}

/// Settings for `scene`: defaults, its side-cars, then `extra` (`--config`) and `overrides` (flags).
pub fn for_scene(scene: &Path, extra: Option<&Path>, overrides: Option<Layer>) -> Result<(Config, Vec<String>), ConfigError> {
    let mut layers = Vec::new();
    for path in sidecar_paths(scene).iter().filter(|p| p.is_file()) {
        layers.push(Layer::from_file(path)?);
    }
    if let Some(extra) = extra {
        layers.push(Layer::from_file(extra)?);
    }
    layers.extend(overrides);
    let origins = layers.iter().map(|l| l.origin.clone()).collect();
    Ok((merge(layers)?, origins))
}

/// Merges `layers` onto the built-in defaults, validating after each one.
fn built_in() -> Config {
    merge([]).expect("the built-in defaults are valid (tested)")
}

fn built_in_cache() -> CacheConfig {
    built_in().cache
}


fn built_in_select() -> SelectConfig {
    built_in().select
}

fn built_in_round_fraction() -> f64 {
    built_in().select.round_fraction
}

fn built_in_exact_from() -> f64 {
    built_in().select.exact_from
}

pub fn merge(layers: impl IntoIterator<Item = Layer>) -> Result<Config, ConfigError> {
    let defaults = Layer { origin: "config/default.toml (built in)".into(), table: DEFAULT_TOML.parse().expect("built-in defaults are valid TOML") };
    let mut merged = toml::Table::new();
    let mut config = None;
    for layer in std::iter::once(defaults).chain(layers) {
        merge_tables(&mut merged, layer.table);
        config = Some(parse(&merged).map_err(|message| ConfigError { origin: layer.origin.clone(), message })?);
    }
    Ok(config.expect("the defaults layer is always present"))
}

fn merge_tables(into: &mut toml::Table, from: toml::Table) {
    for (key, value) in from {
        match (into.get_mut(&key), value) {
            (Some(toml::Value::Table(existing)), toml::Value::Table(incoming)) => merge_tables(existing, incoming),
            (_, value) => {
                into.insert(key, value);
            }
        }
    }
}

fn parse(table: &toml::Table) -> Result<Config, String> {
    let mut unknown = Vec::new();
    let value = toml::Value::Table(table.clone());
    let mut record_unknown = |path: serde_ignored::Path| unknown.push(path.to_string());
    let deserializer = serde_ignored::Deserializer::new(value, &mut record_unknown);
    let config: Config = serde_path_to_error::deserialize(deserializer).map_err(|e| {
        let path = e.path().to_string();
        if path == "." { e.inner().to_string() } else { format!("key `{path}`: {}", e.inner()) }
    })?;
    if let Some(key) = unknown.first() {
        return Err(format!("unknown key `{key}` (every key is documented in config/default.toml)"));
    }
    config.validate()?;
    Ok(config)
}

impl Default for Config {
    fn default() -> Config {
        merge([]).expect("built-in defaults are valid")
    }
}

impl Config {
    fn validate(&self) -> Result<(), String> {
        let positive = |key: &str, v: f64| if v.is_finite() && v > 0.0 { Ok(()) } else { Err(format!("`{key}` must be a positive number, found {v}")) };
        positive("unit_scale", self.unit_scale)?;
        positive("grid.spacing", self.grid.spacing)?;
        if self.trace.rays == 0 || self.trace.rays > 1 << 20 {
            return Err(format!("`trace.rays` must be between 1 and {}, found {}", 1 << 20, self.trace.rays));
        }
        if let Bounces::Fixed(n) = self.trace.bounces {
            if n > 64 {
                return Err(format!("`trace.bounces` must be \"auto\" or at most 64, found {n}"));
            }
        }
        if self.validity.rays == 0 || self.validity.rays > 1 << 16 || !(0.0..=1.0).contains(&self.validity.backface_fraction) {
            return Err("`validity.rays` must be 1..=65536 and `validity.backface_fraction` within 0..=1".into());
        }
        positive("features.radius_spacings", self.features.radius_spacings)?;
        positive("eval.clearance", self.eval.clearance)?;
        if self.eval.points < 4 || self.eval.points > 1 << 22 || self.eval.reference_rays == 0 || self.eval.reference_rays > 1 << 20 {
            return Err("`eval.points` must be 4..=4194304 and `eval.reference_rays` 1..=1048576".into());
        }
        if !(0.0..=4.0).contains(&self.eval.points_per_elp) {
            return Err(format!("`eval.points_per_elp` must be within 0..=4, found {}", self.eval.points_per_elp));
        }
        positive("features.occlusion_distance", self.features.occlusion_distance)?;
        let fraction = |key: &str, v: f64| if (0.0..=1.0).contains(&v) { Ok(()) } else { Err(format!("`{key}` must be within 0..=1, found {v}")) };
        fraction("select.threshold", self.select.threshold)?;
        if self.select.exact_from.is_nan() || self.select.exact_from < 1.0 {
            return Err(format!("`select.exact_from` must be at least 1 (a multiple of the probe budget), found {}", self.select.exact_from));
        }
        if !(self.select.round_fraction > 0.0 && self.select.round_fraction <= 1.0) {
            return Err(format!("`select.round_fraction` must be within (0, 1], found {}", self.select.round_fraction));
        }
        fraction("select.exempt_score", self.select.exempt_score)?;
        if !(self.select.min_distance.is_finite() && self.select.min_distance >= 0.0) {
            return Err(format!("`select.min_distance` must be a non-negative number, found {}", self.select.min_distance));
        }
        if self.features.samples == 0 || self.features.samples > 1 << 12 {
            return Err(format!("`features.samples` must be between 1 and 4096, found {}", self.features.samples));
        }
        if !(1..=64).contains(&self.cache.cell_elps) {
            return Err(format!("`cache.cell_elps` must be between 1 and 64, found {}", self.cache.cell_elps));
        }
        if let Some(v) = &self.volume {
            if !(0..3).all(|i| v.min[i].is_finite() && v.max[i].is_finite() && v.min[i] <= v.max[i]) {
                return Err(format!("`volume.min` {:?} must be finite and not above `volume.max` {:?} on every axis", v.min, v.max));
            }
        }
        if let Some(sky) = &self.sky {
            if !sky.color.iter().chain([&sky.intensity]).all(|c| c.is_finite() && *c >= 0.0) {
                return Err("`sky.color` and `sky.intensity` must be finite and non-negative".into());
            }
        }
        for (i, light) in self.lights.iter().enumerate() {
            light.validate().map_err(|why| format!("`lights[{i}]`: {why}"))?;
        }
        Ok(())
    }
}

impl LightConfig {
    fn validate(&self) -> Result<(), String> {
        let finite3 = |v: [f64; 3]| v.iter().all(|c| c.is_finite());
        match (self.kind, self.position) {
            (LightType::Point | LightType::Spot, None) => return Err("a point or spot light needs `position`".into()),
            (_, Some(p)) if !finite3(p) => return Err(format!("`position` {p:?} is not finite")),
            _ => {}
        }
        match (self.kind, self.direction) {
            (LightType::Spot | LightType::Directional, None) => return Err("a spot or directional light needs `direction`".into()),
            (_, Some(d)) if !finite3(d) || d.iter().all(|&c| c == 0.0) => return Err(format!("`direction` {d:?} must be finite and non-zero")),
            _ => {}
        }
        if !self.color.iter().chain([&self.intensity]).all(|c| c.is_finite() && *c >= 0.0) {
            return Err("`color` and `intensity` must be finite and non-negative".into());
        }
        if let Some(range) = self.range {
            if !(range.is_finite() && range > 0.0) {
                return Err(format!("`range` must be a positive number of metres, found {range}"));
            }
        }
        if self.kind == LightType::Spot && !(0.0 <= self.inner_cone && self.inner_cone < self.outer_cone && self.outer_cone <= std::f32::consts::FRAC_PI_2) {
            return Err(format!(
                "spot cones must satisfy 0 ≤ inner_cone < outer_cone ≤ π/2, found {} and {}",
                self.inner_cone, self.outer_cone
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn layer(origin: &str, text: &str) -> Layer {
        Layer { origin: origin.into(), table: text.parse().unwrap() }
    }

    #[test]
    fn defaults_match_the_documented_values() {
        let c = Config::default();
        assert_eq!(c.unit_scale, 1.0);
        assert_eq!(c.grid.spacing, 1.0);
        assert_eq!(c.trace.rays, 256);
        assert_eq!(c.trace.bounces, Bounces::Auto);
        assert_eq!((c.sky, c.volume, c.lights.len()), (None, None, 0));
    }

    #[test]
    fn every_default_key_is_documented() {
        // Each `key = value` line and each table header in default.toml has a comment above or beside it.
        let lines: Vec<&str> = DEFAULT_TOML.lines().collect();
        for (i, line) in lines.iter().enumerate() {
            let t = line.trim();
            if t.is_empty() || t.starts_with('#') {
                continue;
            }
            let commented = t.contains('#') || lines[..i].last().is_some_and(|prev| prev.trim_start().starts_with('#'));
            assert!(commented, "config/default.toml line {}: `{t}` has no comment", i + 1);
        }
    }

    #[test]
    fn later_layers_override_and_tables_merge() {
        let c = merge([
            layer("a.toml", "unit_scale = 0.01\n[trace]\nrays = 64"),
            layer("b.toml", "[trace]\nseed = 7\n[sky]\ncolor = [1.0, 1.0, 1.0]\nintensity = 2.0"),
        ])
        .unwrap();
        assert_eq!((c.unit_scale, c.trace.rays, c.trace.seed), (0.01, 64, 7));
        assert_eq!(c.sky.unwrap().intensity, 2.0);
    }

    #[test]
    fn light_arrays_replace_rather_than_append() {
        let light = |x: f64| format!("[[lights]]\ntype = \"point\"\nposition = [{x}, 1.0, 0.0]\nintensity = 10.0\n");
        let c = merge([layer("a.toml", &light(1.0)), layer("b.toml", &light(2.0))]).unwrap();
        assert_eq!(c.lights.len(), 1);
        assert_eq!(c.lights[0].position, Some([2.0, 1.0, 0.0]));
    }

    #[test]
    fn unknown_keys_name_the_key_and_the_file() {
        let err = merge([layer("ok.toml", "[grid]\nspacing = 2.0"), layer("scene.lpnn.toml", "[grid]\nspaceing = 2.0")]).unwrap_err();
        assert_eq!(err.origin, "scene.lpnn.toml");
        assert!(err.message.contains("unknown key `grid.spaceing`"), "{err}");
        let err = merge([layer("x.toml", "[[lights]]\ntype = \"point\"\nposition = [0.0, 0.0, 0.0]\nintensity = 1.0\ncolour = [1.0, 0.0, 0.0]")]).unwrap_err();
        assert!(err.message.contains("lights") && err.message.contains("colour"), "{err}");
    }

    #[test]
    fn bad_values_are_explained() {
        let cases = [
            ("[grid]\nspacing = -1.0", "grid.spacing"),
            ("[trace]\nbounces = \"many\"", "auto"),
            ("[trace]\nrays = 0", "trace.rays"),
            ("[volume]\nmin = [0.0, 0.0, 0.0]\nmax = [1.0, -0.5, 1.0]", "volume.min"),
            ("[[lights]]\ntype = \"spot\"\nposition = [0.0, 0.0, 0.0]\nintensity = 1.0", "direction"),
            ("[[lights]]\ntype = \"spot\"\nposition = [0.0, 0.0, 0.0]\ndirection = [0.0, -1.0, 0.0]\nintensity = 1.0\ninner_cone = 0.9\nouter_cone = 0.5", "cones"),
            ("[[lights]]\ntype = \"laser\"\nintensity = 1.0", "laser"),
            ("[eval]\npoints_per_elp = -0.5", "eval.points_per_elp"),
            ("[select]\nexact_from = 0.5", "select.exact_from"),
        ];
        for (text, needle) in cases {
            let err = merge([layer("bad.toml", text)]).unwrap_err();
            assert_eq!(err.origin, "bad.toml");
            assert!(err.message.contains(needle), "{text:?} → {err}");
        }
    }

    #[test]
    fn bounces_accept_auto_and_counts() {
        let c = merge([layer("a.toml", "[trace]\nbounces = 3")]).unwrap();
        assert_eq!(c.trace.bounces, Bounces::Fixed(3));
    }
}
