//! Learned models against the baselines at equal probe count, on scenes they never saw: the table
//! in `models/README.md` (`lpnnd report models`).
//!
//! Per scene: one [`Bench`]; the count is a fraction of the valid ELPs; uniform, greedy (against
//! the bench's decimation set), the model's selection rule fed greedy's own ranks, and each model
//! choose that many; every selection is measured on the held-out set. Times are the placement stage alone (for a model: inference and selection, not
//! loading it), on the same bake, the fastest of three runs.

use super::Bench;
use crate::config::Config;
use crate::eval::metric::Errors;
use crate::model::{Model, ModelError};
use crate::pipeline::{PlaceError, Silent};
use crate::select::{self, Method, ModelRule, Selection, Stop};
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// A model to compare, by the name its column gets.
pub struct Contender {
    pub name: String,
    /// `None`: the built-in model.
    pub path: Option<PathBuf>,
}

/// One method's result on one scene.
#[derive(Clone, Debug, Serialize)]
pub struct Entry {
    pub method: String,
    pub errors: Errors,
    pub milliseconds: f64,
}

#[derive(Clone, Debug, Serialize)]
pub struct Row {
    pub scene: String,
    pub elps: usize,
    pub valid: usize,
    pub probes: usize,
    /// Every valid ELP kept: the floor.
    pub dense: Errors,
    /// Uniform, greedy, then the contenders in order.
    pub entries: Vec<Entry>,
}

#[derive(Debug, thiserror::Error)]
pub enum CompareError {
    #[error(transparent)]
    Place(#[from] PlaceError),
    #[error(transparent)]
    Model(#[from] ModelError),
    #[error("{scene}: {source}")]
    Select { scene: String, source: select::SelectError },
}

/// The column of the teacher's ranks through the model's selection rule.
pub const TEACHER_RANKS: &str = "greedy ranks as scores";

/// Timed runs per method; the fastest counts.
const TIMED_RUNS: usize = 3;

/// Measures every method at `fraction` of the valid ELPs of `scene_path`.
pub fn compare(scene_path: &Path, config: &Config, fraction: f64, contenders: &[Contender]) -> Result<Row, CompareError> {
    let bench = Bench::new(scene_path, config)?;
    let p = &bench.dense;
    let candidates = &p.selection.candidates;
    let probes = crate::dataset::budget(fraction, candidates.len());
    let select_error = |source| CompareError::Select { scene: scene_path.display().to_string(), source };
    let select_timed = |method: Method, scores: Option<&[f32]>| -> Result<(Selection, f64), CompareError> {
        let t = Instant::now();
        let selection = select::select(&p.grid, &p.bake.elps, method, Some(&bench.eval), scores, &Silent).map_err(select_error)?;
        Ok((selection, t.elapsed().as_secs_f64() * 1e3))
    };
    let entry = |name: &str, (selection, milliseconds): (Selection, f64)| Entry { method: name.to_string(), errors: bench.error(&selection.kept), milliseconds };
    let baseline = |method: Method| super::fastest(TIMED_RUNS, || select_timed(method, None));
    let greedy = baseline(Method::Greedy { stop: Stop::at_budget(probes) })?;
    let method = Method::Model { rule: ModelRule::Budget(probes), spread: config.select.spread() };
    // What the model's selection rule makes of a perfect scorer's order: the teacher's own
    // ranks as the scores. Its gap to greedy is the rule's; the model's gap to it, the scores'.
    let teacher = select_timed(method, Some(&greedy.0.decimation.as_ref().expect("greedy records its decimation").rank))?;
    let mut entries = vec![entry("uniform", baseline(Method::Uniform { budget: probes })?), entry("greedy", greedy), entry(TEACHER_RANKS, teacher)];
    let features: Vec<_> = candidates.iter().map(|&i| p.features[i]).collect();
    for contender in contenders {
        // Opened afresh each run, so each pays a one-shot placement's first inference.
        let timed = super::fastest(TIMED_RUNS, || {
            let mut model = Model::open(contender.path.as_deref())?;
            let t = Instant::now();
            let scores = model.score(&features)?;
            let inference_ms = t.elapsed().as_secs_f64() * 1e3;
            let (selection, selection_ms) = select_timed(method, Some(&scores))?;
            Ok::<_, CompareError>((selection, inference_ms + selection_ms))
        })?;
        entries.push(entry(&contender.name, timed));
    }
    Ok(Row { scene: scene_path.display().to_string(), elps: p.grid.elps.len(), valid: candidates.len(), probes, dense: bench.error(candidates), entries })
}

/// A Markdown table of `rows`: luminance SMAPE per method, each contender's ratio to uniform and
/// greedy, and times.
pub fn to_markdown(rows: &[Row]) -> String {
    let Some(first) = rows.first() else { return String::new() };
    let methods: Vec<&str> = first.entries.iter().map(|e| e.method.as_str()).collect();
    let contenders = &methods[2..];
    let mut header = vec!["scene".to_string(), "ELPs (valid)".into(), "probes".into(), "dense".into()];
    header.extend(methods.iter().map(|m| m.to_string()));
    for c in contenders {
        header.push(format!("{c} / uniform"));
        header.push(format!("{c} / greedy"));
    }
    header.extend(methods.iter().map(|m| format!("{m} ms")));
    let mut out = format!("| {} |\n|{}\n", header.join(" | "), "---|".repeat(header.len()));
    for row in rows {
        let name = Path::new(&row.scene).file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        let mut cells = vec![name, format!("{} ({})", row.elps, row.valid), row.probes.to_string(), format!("{:.4}", row.dense.lum_smape)];
        cells.extend(row.entries.iter().map(|e| format!("{:.4}", e.errors.lum_smape)));
        let (uniform, greedy) = (row.entries[0].errors.lum_smape, row.entries[1].errors.lum_smape);
        for e in &row.entries[2..] {
            cells.push(format!("{:.2}×", e.errors.lum_smape / uniform));
            cells.push(format!("{:.2}×", e.errors.lum_smape / greedy));
        }
        cells.extend(row.entries.iter().map(|e| format!("{:.1}", e.milliseconds)));
        out += &format!("| {} |\n", cells.join(" | "));
    }
    out
}
