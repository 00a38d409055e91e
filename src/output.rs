//! The probe file (`<scene-stem>.probes.json`) and how it reaches the disk.
//!
//! Format `lpnn-probes`, version 1 (described for engine authors in the README). Everything
//! outside `run` is a pure function of the scene's bytes and the settings; `run` describes the run
//! (timings, threads, versions). Files are written atomically: a temporary file in the same
//! folder, fsynced, then renamed over the target, so an engine watching the file never reads a
//! partial one and a crash leaves the previous file intact.

use crate::config::Config;
use crate::sh::{SH_BASIS_DESCRIPTION, SH_COEFFICIENT_NAMES};
use crate::transport::plan::EffectsPlan;
use crate::transport::Work;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};

pub const FORMAT: &str = "lpnn-probes";
pub const VERSION: u32 = 1;

#[derive(Serialize)]
pub struct ProbeFile {
    pub format: &'static str,
    pub version: u32,
    pub scene: SceneId,
    pub units: Units,
    pub sh_basis: ShBasis,
    pub settings: Config,
    pub effects: Effects,
    pub elps: ElpCounts,
    pub method: crate::select::Method,
    /// The evaluation points an error-driven method decimated against (`eval.points`, or
    /// `eval.points_per_elp` per valid ELP if more).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub objective_points: Option<usize>,
    /// Present when `output.dering` is on.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub deringing: Option<DeringReport>,
    pub probes: Vec<Probe>,
    /// The probes' Delaunay tetrahedralization, so an engine interpolates exactly as `eval` does.
    pub tetrahedra: Option<Tetrahedra>,
    /// Why there is no tetrahedralization (fewer than 4 probes, all in a plane).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub tetrahedra_error: Option<String>,
    pub run: Run,
}

#[derive(Serialize, Deserialize, Debug, Clone, PartialEq)]
pub struct Tetrahedra {
    /// Index quadruples into `probes`, positively oriented.
    pub cells: Vec<[u32; 4]>,
    /// Outward-oriented hull triangles: a point outside the hull uses the nearest one (projected,
    /// barycentric weights of its three probes).
    pub hull_faces: Vec<[u32; 3]>,
}

/// What `lpnnd eval` reads back from a probe file.
#[derive(Deserialize, Debug)]
pub struct ProbeFileIn {
    pub format: String,
    pub version: u32,
    pub scene: SceneIdIn,
    pub settings: Config,
    pub probes: Vec<ProbeIn>,
}

#[derive(Deserialize, Debug)]
pub struct SceneIdIn {
    pub blake3: String,
}

#[derive(Deserialize, Debug)]
pub struct ProbeIn {
    pub position: [f64; 3],
    pub sh: [f32; 27],
    #[serde(default)]
    pub score: Option<f32>,
}

impl ProbeFileIn {
    /// Checks that the file at `path` was placed for `scene` (loaded from `scene_path`) as it is
    /// now: positions and SH of a file made for other bytes would be silently wrong.
    pub fn check_made_for(&self, path: &Path, scene_path: &Path, scene: &crate::scene::Scene) -> Result<(), String> {
        if scene.source_hash == self.scene.blake3 {
            return Ok(());
        }
        Err(format!(
            "{} was made for another version of {} (scene blake3 {} vs {}); run `lpnnd place` again",
            path.display(),
            scene_path.display(),
            &self.scene.blake3[..12.min(self.scene.blake3.len())],
            &scene.source_hash[..12.min(scene.source_hash.len())]
        ))
    }
}

/// Reads a probe file, checking that it is one and of a version this build understands.
pub fn read(path: &Path) -> Result<ProbeFileIn, String> {
    let bytes = std::fs::read(path).map_err(|e| format!("{}: cannot read: {e}", path.display()))?;
    let file: ProbeFileIn = serde_json::from_slice(&bytes).map_err(|e| format!("{}: not a valid lpnn probe file: {e}", path.display()))?;
    if file.format != FORMAT || file.version != VERSION {
        return Err(format!("{}: format {:?} version {}, expected {FORMAT:?} version {VERSION}", path.display(), file.format, file.version));
    }
    Ok(file)
}

#[derive(Serialize)]
pub struct SceneId {
    /// File name only, so the same level gives the same file wherever it lives.
    pub file: String,
    pub blake3: String,
}

#[derive(Serialize)]
pub struct Units {
    pub position: &'static str,
    pub metres_per_unit: f64,
    pub sh: &'static str,
}

impl Units {
    pub fn new(unit_scale: f64) -> Units {
        Units {
            position: "world space, scene units (as in the glTF)",
            metres_per_unit: unit_scale,
            sh: "incident radiance, linear RGB, in the units of the scene's lights (lux / cd·m⁻², KHR_lights_punctual)",
        }
    }
}

#[derive(Serialize)]
pub struct ShBasis {
    pub description: &'static str,
    pub coefficients: [&'static str; 9],
    /// How the 27 floats of `sh` are laid out.
    pub layout: &'static str,
}

impl Default for ShBasis {
    fn default() -> ShBasis {
        ShBasis { description: SH_BASIS_DESCRIPTION, coefficients: SH_COEFFICIENT_NAMES, layout: "coefficient-major: [c0.r, c0.g, c0.b, c1.r, …, c8.b]" }
    }
}

#[derive(Serialize)]
pub struct Effects {
    #[serde(flatten)]
    pub plan: EffectsPlan,
    pub work: Work,
}

#[derive(Serialize)]
pub struct ElpCounts {
    pub total: usize,
    pub valid: usize,
    pub inside_geometry: usize,
}

#[derive(Serialize, Debug, Clone, PartialEq)]
pub struct DeringReport {
    pub window: &'static str,
    /// Probes whose SH needed a window (the others were already non-negative).
    pub probes_windowed: usize,
    pub max_strength: f64,
    /// Worst contrast given up: 1 − peak irradiance after / before.
    pub max_peak_irradiance_loss: f64,
}

#[derive(Serialize)]
pub struct Probe {
    pub position: [f64; 3],
    pub sh: [f32; 27],
    #[serde(skip_serializing_if = "Option::is_none")]
    pub score: Option<f32>,
}

#[derive(Serialize, Default)]
pub struct Run {
    pub timings_ms: BTreeMap<&'static str, f64>,
    pub threads: usize,
    pub versions: BTreeMap<&'static str, &'static str>,
}

impl ProbeFile {
    pub fn to_json(&self) -> Vec<u8> {
        let mut bytes = Vec::new();
        let mut writer = serde_json::Serializer::with_formatter(&mut bytes, LineFormatter::default());
        self.serialize(&mut writer).expect("probe files serialize");
        bytes.push(b'\n');
        bytes
    }
}

/// Indented JSON, but an array of plain values on one line (a probe's position and SH, a
/// tetrahedron's corners): under half the bytes of fully indented JSON, which a hot reload
/// reads and a save writes, and still one probe or tetrahedron to a few lines in a diff.
#[derive(Default)]
struct LineFormatter {
    indent: usize,
    /// Per open array: whether an element is pending (`Some(first)`), and whether its elements
    /// went on lines of their own (it holds objects or arrays).
    arrays: Vec<(Option<bool>, bool)>,
    /// Whether the innermost open object has a member yet.
    members: Vec<bool>,
}

impl LineFormatter {
    fn newline<W: ?Sized + Write>(&self, w: &mut W) -> std::io::Result<()> {
        w.write_all(b"\n")?;
        (0..self.indent).try_for_each(|_| w.write_all(b"  "))
    }

    /// Before a value: an array element's separator, inline for a plain value, on a line of
    /// its own for an object or an array.
    fn value<W: ?Sized + Write>(&mut self, w: &mut W, container: bool) -> std::io::Result<()> {
        let Some((pending, lines)) = self.arrays.last_mut() else { return Ok(()) };
        let Some(first) = pending.take() else { return Ok(()) };
        if container {
            *lines = true;
            w.write_all(if first { b"" } else { b"," })?;
            self.newline(w)
        } else {
            w.write_all(if first { b"" } else { b", " })
        }
    }
}

macro_rules! plain_values {
    ($($name:ident: $ty:ty),*) => {$(
        fn $name<W: ?Sized + Write>(&mut self, w: &mut W, value: $ty) -> std::io::Result<()> {
            self.value(w, false)?;
            serde_json::ser::CompactFormatter.$name(w, value)
        }
    )*};
}

impl serde_json::ser::Formatter for LineFormatter {
    plain_values!(write_bool: bool, write_i8: i8, write_i16: i16, write_i32: i32, write_i64: i64, write_i128: i128, write_u8: u8, write_u16: u16, write_u32: u32, write_u64: u64, write_u128: u128, write_f32: f32, write_f64: f64, write_number_str: &str);

    fn write_null<W: ?Sized + Write>(&mut self, w: &mut W) -> std::io::Result<()> {
        self.value(w, false)?;
        w.write_all(b"null")
    }

    fn begin_string<W: ?Sized + Write>(&mut self, w: &mut W) -> std::io::Result<()> {
        self.value(w, false)?;
        w.write_all(b"\"")
    }

    fn begin_array<W: ?Sized + Write>(&mut self, w: &mut W) -> std::io::Result<()> {
        self.value(w, true)?;
        self.indent += 1;
        self.arrays.push((None, false));
        w.write_all(b"[")
    }

    fn begin_array_value<W: ?Sized + Write>(&mut self, _: &mut W, first: bool) -> std::io::Result<()> {
        if let Some((pending, _)) = self.arrays.last_mut() {
            *pending = Some(first);
        }
        Ok(())
    }

    fn end_array<W: ?Sized + Write>(&mut self, w: &mut W) -> std::io::Result<()> {
        self.indent -= 1;
        if self.arrays.pop().is_some_and(|(_, lines)| lines) {
            self.newline(w)?;
        }
        w.write_all(b"]")
    }

    fn begin_object<W: ?Sized + Write>(&mut self, w: &mut W) -> std::io::Result<()> {
        self.value(w, true)?;
        self.indent += 1;
        self.members.push(false);
        // An object's members are not array elements.
        self.arrays.push((None, true));
        w.write_all(b"{")
    }

    fn begin_object_key<W: ?Sized + Write>(&mut self, w: &mut W, first: bool) -> std::io::Result<()> {
        w.write_all(if first { b"" } else { b"," })?;
        self.newline(w)
    }

    fn begin_object_value<W: ?Sized + Write>(&mut self, w: &mut W) -> std::io::Result<()> {
        w.write_all(b": ")
    }

    fn end_object_value<W: ?Sized + Write>(&mut self, _: &mut W) -> std::io::Result<()> {
        if let Some(has) = self.members.last_mut() {
            *has = true;
        }
        Ok(())
    }

    fn end_object<W: ?Sized + Write>(&mut self, w: &mut W) -> std::io::Result<()> {
        self.indent -= 1;
        self.arrays.pop();
        if self.members.pop().unwrap_or(false) {
            self.newline(w)?;
        }
        w.write_all(b"}")
    }
}

/// Where `place` writes the probe file of `scene` by default.
pub fn default_path(scene: &Path) -> PathBuf {
    let stem = scene.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    scene.with_file_name(format!("{stem}.probes.json"))
}

/// Where `lpnnd eval` writes the evaluation points of the probe file `probes` with their errors:
/// `<stem>.eval.json` beside it (`<stem>.probes.json` → `<stem>.eval.json`).
pub fn eval_points_path(probes: &Path) -> PathBuf {
    let name = probes.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let stem = name.strip_suffix(".probes.json").or_else(|| name.strip_suffix(".json")).unwrap_or(&name);
    probes.with_file_name(format!("{stem}.eval.json"))
}

/// Writes `bytes` to `path` atomically (temp file in the same folder, fsync, rename).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let folder = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    // Unique per write, so two writers of one file (threads, processes) never share a temp file:
    // the last rename wins and every reader sees one whole file.
    static WRITES: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let n = WRITES.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let temp = folder.join(format!(".{name}.tmp.{}.{n}", std::process::id()));
    let result = (|| {
        let mut file = std::fs::OpenOptions::new().write(true).create_new(true).open(&temp)?;
        file.write_all(bytes)?;
        file.sync_all()?;
        std::fs::rename(&temp, path)?;
        // Make the rename itself durable.
        std::fs::File::open(folder)?.sync_all()
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&temp);
    }
    result
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn arrays_of_plain_values_go_on_one_line_and_the_json_is_the_same() {
        let value = serde_json::json!({
            "probes": [{"position": [1.5, -2.0, 3.0], "sh": [0.25, 1e-7], "score": null}, {"position": [], "empty": {}}],
            "cells": [[0, 1, 2, 3], [4, 5, 6, 7]],
            "names": ["a", "b\"c"],
            "nested": {"deep": {"flag": true, "n": -4}},
        });
        let mut bytes = Vec::new();
        value.serialize(&mut serde_json::Serializer::with_formatter(&mut bytes, LineFormatter::default())).unwrap();
        let text = String::from_utf8(bytes).unwrap();
        assert_eq!(serde_json::from_str::<serde_json::Value>(&text).unwrap(), value);
        for line in ["\"position\": [1.5, -2.0, 3.0]", "\"sh\": [0.25, 1e-7]", "[0, 1, 2, 3]", "\"names\": [\"a\", \"b\\\"c\"]", "\"position\": []", "\"empty\": {}"] {
            assert!(text.lines().any(|l| l.trim().trim_end_matches(',') == line), "{line} not on a line of its own in\n{text}");
        }
        assert!(text.lines().any(|l| l == "      \"flag\": true,"), "objects are indented two spaces a level:\n{text}");
    }

    #[test]
    fn atomic_writes_replace_the_file_and_leave_no_temp() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("level.probes.json");
        write_atomic(&path, b"first").unwrap();
        write_atomic(&path, b"second").unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"second");
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
    }

    #[test]
    fn a_failed_write_keeps_the_last_good_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("level.probes.json");
        write_atomic(&path, b"good").unwrap();
        // Renaming a file over a non-empty directory fails.
        let blocked = dir.path().join("blocked");
        std::fs::create_dir_all(blocked.join("inside")).unwrap();
        assert!(write_atomic(&blocked, b"new").is_err());
        assert_eq!(std::fs::read(&path).unwrap(), b"good");
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 2, "no temp file left behind");
    }

    #[test]
    fn concurrent_writers_of_one_file_never_tear_it() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("level.probes.json");
        write_atomic(&path, &[b'a'; 50_000]).unwrap();
        let stop = std::sync::atomic::AtomicBool::new(false);
        let (mut reads, mut torn) = (0, 0);
        std::thread::scope(|s| {
            for byte in [b'b', b'c'] {
                let (path, stop) = (&path, &stop);
                s.spawn(move || {
                    for _ in 0..200 {
                        write_atomic(path, &[byte; 50_000]).unwrap();
                    }
                    stop.store(true, std::sync::atomic::Ordering::Relaxed);
                });
            }
            while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                let b = std::fs::read(&path).unwrap();
                reads += 1;
                torn += usize::from(b.len() != 50_000 || b.iter().any(|&x| x != b[0]));
            }
        });
        assert_eq!(torn, 0, "{torn} of {reads} reads saw a torn file");
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1, "no temp file left behind");
    }

    #[test]
    fn default_path_sits_next_to_the_scene() {
        assert_eq!(default_path(Path::new("levels/a.b.glb")), PathBuf::from("levels/a.b.probes.json"));
    }
}
