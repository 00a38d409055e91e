//! Learned models against the baselines at equal probe count, on scenes they never saw: the table
//! in `models/README.md` (`lpnnd report models`).
//!
//! Per scene: one [`Bench`]; the count is a fraction of the valid ELPs; uniform, greedy (against
//! the bench's decimation set), greedy in rounds (the same set), the model's selection rule fed
//! greedy's own ranks, and each model choose that many; optionally greedy from a larger pool that
//! the built-in model or uniform chose; every selection is measured on the held-out set. Times
//! are the placement stage alone (for a model: inference and selection, not loading it), on the
//! same bake, the fastest of three runs.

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
    /// The held-out reference against a second one with other rays: the floor of the floor.
    pub reference_noise: Errors,
    /// Uniform, greedy, rounds at each round fraction, rounds at the first of them against the
    /// dense set's light, fast with each of its factors, greedy's ranks through the model's rule, the contenders in order, then
    /// greedy from each pool (the model's, uniform's).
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

/// The column of `--method rounds` at `fraction`.
pub fn rounds_name(fraction: f64) -> String {
    format!("rounds {fraction}")
}

/// The column of `--method fast` with greedy from `exact_from` × the probes.
pub fn fast_name(exact_from: f64) -> String {
    format!("fast, greedy from {exact_from}×")
}

/// Timed runs per method; the fastest counts.
const TIMED_RUNS: usize = 3;

/// Measures every method at each of `fractions` of the valid ELPs of `scene_path` (one bake), with
/// `--method rounds` at each of `round_fractions` and `--method fast` (at `select.round_fraction`)
/// with greedy from each of `fast_from` × the probes: one row per fraction. With each of `pools`, greedy from a pool of that many times the probes, chosen by the built-in
/// model and by uniform.
pub fn compare(scene_path: &Path, config: &Config, fractions: &[f64], round_fractions: &[f64], fast_from: &[f64], contenders: &[Contender], pools: &[f64]) -> Result<Vec<Row>, CompareError> {
    let bench = Bench::new(scene_path, config)?;
    let p = &bench.dense;
    let candidates = &p.selection.candidates;
    let select_error = |source| CompareError::Select { scene: scene_path.display().to_string(), source };
    let select_against = |method: Method, objective: &crate::eval::EvalSet, scores: Option<&[f32]>| -> Result<(Selection, f64), CompareError> {
        let t = Instant::now();
        let selection = select::select(&p.grid, &p.bake.elps, method, Some(objective), scores, &Silent).map_err(select_error)?;
        Ok((selection, t.elapsed().as_secs_f64() * 1e3))
    };
    let select_timed = |method: Method, scores: Option<&[f32]>| select_against(method, &bench.eval, scores);
    let entry = |name: &str, (selection, milliseconds): (Selection, f64)| Entry { method: name.to_string(), errors: bench.error(&selection.kept), milliseconds };
    let baseline = |method: Method| super::fastest(TIMED_RUNS, || select_timed(method, None));
    let features: Vec<_> = candidates.iter().map(|&i| p.features()[i]).collect();
    // A model's scores of the candidates and the inference's time; opened afresh each run, so
    // each pays a one-shot placement's first inference.
    let infer = |path: Option<&Path>| -> Result<(Vec<f32>, f64), CompareError> {
        let mut model = Model::open(path)?;
        let t = Instant::now();
        let scores = model.score(&features)?;
        Ok((scores, t.elapsed().as_secs_f64() * 1e3))
    };
    let positions: Vec<_> = candidates.iter().map(|&i| p.grid.elps[i].position).collect();
    let sh: Vec<_> = candidates.iter().map(|&i| p.bake.elps[i].sh).collect();
    let dense_objective = crate::eval::EvalSet::interpolated(bench.eval.points.clone(), &positions, &sh).map_err(|e| select_error(e.into()))?;
    let mut rows = Vec::new();
    for &fraction in fractions {
        let probes = crate::dataset::budget(fraction, candidates.len());
        let greedy = baseline(Method::Greedy { stop: Stop::at_budget(probes) })?;
        let method = Method::Model { rule: ModelRule::Budget(probes), spread: config.select.spread() };
        // What the model's selection rule makes of a perfect scorer's order: the teacher's own
        // ranks as the scores. Its gap to greedy is the rule's; the model's gap to it, the scores'.
        let teacher = select_timed(method, Some(&greedy.0.decimation.as_ref().expect("greedy records its decimation").rank))?;
        let mut entries = vec![entry("uniform", baseline(Method::Uniform { budget: probes })?), entry("greedy", greedy)];
        for &round_fraction in round_fractions {
            entries.push(entry(&rounds_name(round_fraction), baseline(Method::Rounds { stop: Stop::at_budget(probes), round_fraction })?));
        }
        if let Some(&round_fraction) = round_fractions.first() {
            // The same against the dense set's light at the same points: an objective that would
            // cost no reference rays (it keeps what the dense set gets wrong, such as an ELP on a
            // point light).
            let method = Method::Rounds { stop: Stop::at_budget(probes), round_fraction };
            entries.push(entry(&format!("{}, dense objective", rounds_name(round_fraction)), super::fastest(TIMED_RUNS, || select_against(method, &dense_objective, None))?));
        }
        for &exact_from in fast_from {
            let method = Method::Fast { stop: Stop::at_budget(probes), round_fraction: config.select.round_fraction, exact_from };
            entries.push(entry(&fast_name(exact_from), baseline(method)?));
        }
        entries.push(entry(TEACHER_RANKS, teacher));
        for contender in contenders {
            let timed = super::fastest(TIMED_RUNS, || {
                let (scores, inference_ms) = infer(contender.path.as_deref())?;
                let (selection, selection_ms) = select_timed(method, Some(&scores))?;
                Ok::<_, CompareError>((selection, inference_ms + selection_ms))
            })?;
            entries.push(entry(&contender.name, timed));
        }
        // The insurance: a pool of `factor` × the probes from a fast method, then greedy
        // down to the count (the pool's time counted with greedy's).
        for &factor in pools {
            let pool = ((probes as f64 * factor).round() as usize).clamp(probes, candidates.len());
            let greedy_on = |kept: &[usize]| {
                let mut elps = p.bake.elps.clone();
                let mut in_pool = vec![false; elps.len()];
                kept.iter().for_each(|&i| in_pool[i] = true);
                elps.iter_mut().zip(&in_pool).filter(|(_, &inside)| !inside).for_each(|(e, _)| e.valid = false);
                let t = Instant::now();
                let selection = select::select(&p.grid, &elps, Method::Greedy { stop: Stop::at_budget(probes) }, Some(&bench.eval), None, &Silent).map_err(select_error)?;
                Ok::<_, CompareError>((selection, t.elapsed().as_secs_f64() * 1e3))
            };
            let from_model = super::fastest(TIMED_RUNS, || {
                let (scores, inference_ms) = infer(None)?;
                let (pooled, pool_ms) = select_timed(Method::Model { rule: ModelRule::Budget(pool), spread: config.select.spread() }, Some(&scores))?;
                let (selection, greedy_ms) = greedy_on(&pooled.kept)?;
                Ok::<_, CompareError>((selection, inference_ms + pool_ms + greedy_ms))
            })?;
            entries.push(entry(&format!("model pool ×{factor}, greedy"), from_model));
            let from_uniform = super::fastest(TIMED_RUNS, || {
                let (pooled, pool_ms) = select_timed(Method::Uniform { budget: pool }, None)?;
                let (selection, greedy_ms) = greedy_on(&pooled.kept)?;
                Ok::<_, CompareError>((selection, pool_ms + greedy_ms))
            })?;
            entries.push(entry(&format!("uniform pool ×{factor}, greedy"), from_uniform));
        }
        let reference_noise = bench.held_out.reference_noise;
        rows.push(Row { scene: scene_path.display().to_string(), elps: p.grid.elps.len(), valid: candidates.len(), probes, dense: bench.error(candidates), reference_noise, entries });
    }
    Ok(rows)
}

/// Markdown tables of `rows`: luminance SMAPE, then luminance relative RMSE, each method's value
/// with its ratio to greedy (and, past greedy, to uniform); then the times; then, per method, its
/// ratios to greedy and uniform over the rows (mean and worst).
pub fn to_markdown(rows: &[Row]) -> String {
    let Some(first) = rows.first() else { return String::new() };
    let methods: Vec<&str> = first.entries.iter().map(|e| e.method.as_str()).collect();
    let name = |row: &Row| Path::new(&row.scene).file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let table = |header: Vec<String>, lines: Vec<Vec<String>>| {
        let mut out = format!("| {} |\n|{}\n", header.join(" | "), "---|".repeat(header.len()));
        lines.iter().for_each(|cells| out += &format!("| {} |\n", cells.join(" | ")));
        out
    };
    let errors = |metric: &str, of: fn(&Errors) -> f64| {
        let mut header = vec!["scene".to_string(), "ELPs (valid)".into(), "probes".into(), format!("dense {metric}"), "reference noise".into()];
        header.extend(methods.iter().map(|m| m.to_string()));
        let lines = rows
            .iter()
            .map(|row| {
                let (uniform, greedy) = (of(&row.entries[0].errors), of(&row.entries[1].errors));
                let mut cells = vec![name(row), format!("{} ({})", row.elps, row.valid), row.probes.to_string(), format!("{:.4}", of(&row.dense)), format!("{:.4}", of(&row.reference_noise))];
                cells.extend(row.entries.iter().enumerate().map(|(k, e)| match k {
                    0 => format!("{:.4} ({:.2}× g)", of(&e.errors), of(&e.errors) / greedy),
                    1 => format!("{:.4}", of(&e.errors)),
                    _ => format!("{:.4} ({:.2}× g, {:.2}× u)", of(&e.errors), of(&e.errors) / greedy, of(&e.errors) / uniform),
                }));
                cells
            })
            .collect();
        table(header, lines)
    };
    let mut times_header = vec!["scene".to_string(), "probes".into()];
    times_header.extend(methods.iter().map(|m| format!("{m} ms")));
    let times = rows.iter().map(|row| [name(row), row.probes.to_string()].into_iter().chain(row.entries.iter().map(|e| format!("{:.1}", e.milliseconds))).collect()).collect();
    let summary_lines = (2..methods.len())
        .map(|k| {
            let ratios = |of: fn(&Errors) -> f64, base: usize| -> Vec<f64> { rows.iter().map(|r| of(&r.entries[k].errors) / of(&r.entries[base].errors)).collect() };
            let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
            let worst = |v: &[f64]| v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            let mut cells = vec![methods[k].to_string()];
            for of in [(|e: &Errors| e.lum_smape) as fn(&Errors) -> f64, |e: &Errors| e.lum_rel_rmse] {
                let (g, u) = (ratios(of, 1), ratios(of, 0));
                cells.extend([format!("{:.3}×", mean(&g)), format!("{:.3}×", worst(&g)), format!("{:.3}×", worst(&u))]);
            }
            cells
        })
        .collect();
    let summary_header = ["method", "SMAPE / greedy, mean", "worst", "SMAPE / uniform, worst", "rel. RMSE / greedy, mean", "worst", "rel. RMSE / uniform, worst"].map(String::from).to_vec();
    format!(
        "Luminance SMAPE (× g: to greedy, × u: to uniform):\n\n{}\nLuminance relative RMSE:\n\n{}\nPlacement time (inference and selection), ms:\n\n{}\nOver these rows:\n\n{}",
        errors("SMAPE", |e| e.lum_smape),
        errors("rel. RMSE", |e| e.lum_rel_rmse),
        table(times_header, times),
        table(summary_header, summary_lines)
    )
}
