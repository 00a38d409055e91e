//! Training data for the importance network: for each scene, the features of every valid ELP and
//! the greedy teacher's labels.
//!
//! Format (read by `training/train.py` with `numpy.load`, no custom parsing):
//!
//! ```text
//! DIR/index.json                 {"layout": "lpnn-42", "budgets": [0.05, 0.1, 0.2], "scenes": [{"name", "source", "split", "elps"}]}
//! DIR/<name>/features.npy        float32 [N, 42]   the lpnn-42 features of the N valid ELPs, grid order
//! DIR/<name>/ids.npy             int32   [N, 3]    their lattice coordinates
//! DIR/<name>/rank.npy            float32 [N]       greedy importance: normalised position in the removal order (0 = removed first, 1 = kept longest)
//! DIR/<name>/kept.npy            uint8   [N, B]    1 where the ELP survives greedy decimation to budget b (a fraction of N)
//! ```

use crate::config::Config;
use crate::features::{FEATURE_COUNT, FEATURE_LAYOUT};
use crate::pipeline::{self, PlaceError};
use crate::select::{Method, Stop};
use serde::Serialize;
use std::io::Write;
use std::path::Path;

/// The budgets, as fractions of the valid ELPs, of the binary labels.
pub const BUDGETS: [f64; 3] = [0.05, 0.1, 0.2];

/// One scene's samples.
pub struct SceneSamples {
    pub features: Vec<[f32; FEATURE_COUNT]>,
    pub ids: Vec<[i32; 3]>,
    pub rank: Vec<f32>,
    /// `kept[i][b]`: ELP i survives decimation to `BUDGETS[b]`.
    pub kept: Vec<[bool; BUDGETS.len()]>,
}

#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    #[error(transparent)]
    Place(#[from] PlaceError),
    #[error("{path}: {source}")]
    Io { path: String, source: std::io::Error },
}

/// Bakes `scene`, measures it, and runs the greedy teacher to the end to label every valid ELP.
pub fn samples(scene_path: &Path, config: &Config) -> Result<SceneSamples, DatasetError> {
    // Budget 0: decimate until only the hull anchors are left, recording the whole order.
    let teacher = Method::Greedy { stop: Stop::at_budget(0) };
    let placement = pipeline::place(scene_path, config, teacher)?;
    let features = placement.features().to_vec();
    let selection = placement.selection;
    let decimation = selection.decimation.expect("greedy records its decimation");
    let n = selection.candidates.len();
    let kept = decimation
        .rank
        .iter()
        .map(|&r| {
            // Rank r·(n − 1) is the position in the removal order; the last b positions survive budget b.
            let position = (r * (n.max(2) - 1) as f32).round() as usize;
            BUDGETS.map(|fraction| position + budget(fraction, n) >= n)
        })
        .collect();
    Ok(SceneSamples {
        features: selection.candidates.iter().map(|&i| features[i]).collect(),
        ids: selection.candidates.iter().map(|&i| placement.grid.elps[i].id.to_array()).collect(),
        rank: decimation.rank,
        kept,
    })
}

/// The probe count of a budget fraction: at least 4 (a tetrahedron).
pub fn budget(fraction: f64, n: usize) -> usize {
    ((fraction * n as f64).round() as usize).clamp(4.min(n), n)
}

#[derive(Serialize)]
struct Index<'a> {
    layout: &'static str,
    budgets: &'a [f64],
    scenes: &'a [IndexEntry],
}

/// The scenes already listed in `dir/index.json` (none if there is no index yet).
pub fn read_index(dir: &Path) -> Result<Vec<IndexEntry>, DatasetError> {
    #[derive(serde::Deserialize)]
    struct Existing {
        scenes: Vec<IndexEntry>,
    }
    let path = dir.join("index.json");
    if !path.is_file() {
        return Ok(Vec::new());
    }
    let io = |source| DatasetError::Io { path: path.display().to_string(), source };
    let bytes = std::fs::read(&path).map_err(io)?;
    let existing: Existing = serde_json::from_slice(&bytes).map_err(|e| io(std::io::Error::new(std::io::ErrorKind::InvalidData, e)))?;
    Ok(existing.scenes)
}

#[derive(Serialize, serde::Deserialize, Clone, Debug)]
pub struct IndexEntry {
    pub name: String,
    pub source: String,
    pub split: String,
    pub elps: usize,
}

/// Writes one scene's arrays into `dir/<name>/`.
pub fn write_scene(dir: &Path, name: &str, samples: &SceneSamples) -> Result<(), DatasetError> {
    let folder = dir.join(name);
    let io = |path: &Path| {
        let path = path.display().to_string();
        move |source| DatasetError::Io { path: path.clone(), source }
    };
    std::fs::create_dir_all(&folder).map_err(io(&folder))?;
    let n = samples.rank.len();
    let arrays: [(&str, &str, Vec<usize>, Vec<u8>); 4] = [
        ("features.npy", "<f4", vec![n, FEATURE_COUNT], samples.features.iter().flatten().flat_map(|v| v.to_le_bytes()).collect()),
        ("ids.npy", "<i4", vec![n, 3], samples.ids.iter().flatten().flat_map(|v| v.to_le_bytes()).collect()),
        ("rank.npy", "<f4", vec![n], samples.rank.iter().flat_map(|v| v.to_le_bytes()).collect()),
        ("kept.npy", "|u1", vec![n, BUDGETS.len()], samples.kept.iter().flatten().map(|&k| u8::from(k)).collect()),
    ];
    for (file, dtype, shape, data) in arrays {
        let path = folder.join(file);
        crate::output::write_atomic(&path, &npy(dtype, &shape, &data)).map_err(io(&path))?;
    }
    Ok(())
}

/// Writes `index.json` for the scenes written with [`write_scene`].
pub fn write_index(dir: &Path, scenes: &[IndexEntry]) -> Result<(), DatasetError> {
    let index = Index { layout: FEATURE_LAYOUT, budgets: &BUDGETS, scenes };
    let path = dir.join("index.json");
    let mut bytes = serde_json::to_vec_pretty(&index).expect("the index serializes");
    bytes.write_all(b"\n").expect("writing to a Vec cannot fail");
    crate::output::write_atomic(&path, &bytes).map_err(|source| DatasetError::Io { path: path.display().to_string(), source })
}

/// An `.npy` file (format version 1.0): magic, a Python-literal header padded to 64 bytes, data.
fn npy(dtype: &str, shape: &[usize], data: &[u8]) -> Vec<u8> {
    let dims: Vec<String> = shape.iter().map(usize::to_string).collect();
    let shape = if dims.len() == 1 { format!("({},)", dims[0]) } else { format!("({})", dims.join(", ")) };
    let mut header = format!("{{'descr': '{dtype}', 'fortran_order': False, 'shape': {shape}, }}");
    while (10 + header.len() + 1) % 64 != 0 {
        header.push(' ');
    }
    header.push('\n');
    let mut out = Vec::with_capacity(10 + header.len() + data.len());
    out.extend_from_slice(b"\x93NUMPY\x01\x00");
    out.extend_from_slice(&(header.len() as u16).to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    out.extend_from_slice(data);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn npy_headers_are_aligned_and_describe_the_data() {
        let bytes = npy("<f4", &[2, 3], &[0u8; 24]);
        assert_eq!(&bytes[..8], b"\x93NUMPY\x01\x00");
        let header_len = u16::from_le_bytes([bytes[8], bytes[9]]) as usize;
        assert_eq!((10 + header_len) % 64, 0);
        let header = std::str::from_utf8(&bytes[10..10 + header_len]).unwrap();
        assert!(header.contains("'shape': (2, 3)") && header.ends_with('\n'), "{header}");
        assert_eq!(bytes.len(), 10 + header_len + 24);
        assert!(std::str::from_utf8(&npy("|u1", &[5], &[0; 5])[10..]).unwrap().contains("(5,)"));
    }

    #[test]
    fn budgets_are_at_least_a_tetrahedron() {
        assert_eq!(budget(0.1, 1000), 100);
        assert_eq!(budget(0.05, 20), 4);
        assert_eq!(budget(0.5, 3), 3, "never more than there are");
    }
}
