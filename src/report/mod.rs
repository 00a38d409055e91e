//! Reports beside the pipeline: measurements over several placements of one scene.

pub mod accuracy;
pub mod models;
pub mod pareto;
pub mod picture;

use crate::config::Config;
use crate::eval::{metric::Errors, EvalSet};
use crate::pipeline::{self, PlaceError, Placement};
use crate::select::Method;
use crate::trace::Tracer;
use std::path::Path;

/// Ticks for a log axis over `lo..hi`: 1, 2 and 5 times each power of ten (a reader finds every
/// point between two labels), and the other integer multiples as light grid lines.
pub(crate) fn log_ticks(lo: f64, hi: f64) -> (Vec<f64>, Vec<f64>) {
    let (mut labelled, mut light) = (Vec::new(), Vec::new());
    if !(lo > 0.0 && hi > lo && hi.is_finite()) {
        return (labelled, light);
    }
    for exponent in lo.log10().floor() as i32..=hi.log10().ceil() as i32 {
        let decade = 10f64.powi(exponent);
        for multiple in 1..10 {
            let tick = multiple as f64 * decade;
            if (lo..=hi).contains(&tick) {
                if matches!(multiple, 1 | 2 | 5) { labelled.push(tick) } else { light.push(tick) }
            }
        }
    }
    (labelled, light)
}

/// A tick's label: as many decimals as it needs (0.05, 0.2, 1, 20), none that rounding left.
pub(crate) fn tick_label(value: f64) -> String {
    let rounded = (value * 1e6).round() / 1e6;
    format!("{rounded}")
}

/// The fastest of `runs` calls of `once` (which returns a result and its milliseconds or seconds),
/// the first on ties: a shared machine adds time, never removes it.
pub(crate) fn fastest<T, E>(runs: usize, mut once: impl FnMut() -> Result<(T, f64), E>) -> Result<(T, f64), E> {
    let mut best = once()?;
    for _ in 1..runs {
        let next = once()?;
        if next.1 < best.1 {
            best = next;
        }
    }
    Ok(best)
}

/// One bake of a scene with two sets of evaluation points: `eval`, which error-driven methods may
/// decimate against, and `held_out` (other points, other reference rays), on which every
/// selection is measured, so a method that fits the first set's noise gains nothing from it.
pub struct Bench {
    /// Every valid ELP kept.
    pub dense: Placement,
    pub eval: EvalSet,
    pub held_out: EvalSet,
}

impl Bench {
    pub fn new(scene_path: &Path, config: &Config) -> Result<Bench, PlaceError> {
        let dense = pipeline::place(scene_path, config, Method::All)?;
        let tracer = Tracer::build(&dense.scene.triangles);
        let no_volume = || PlaceError::NoVolume { scene: scene_path.display().to_string() };
        let objective_config = crate::eval::for_objective(config, dense.selection.candidates.len());
        let eval = pipeline::objective_set(&dense.scene, &tracer, &objective_config, &dense.plan).ok_or_else(no_volume)?;
        let held_out = pipeline::eval_set(&dense.scene, &tracer, &crate::eval::held_out(config), &dense.plan).ok_or_else(no_volume)?;
        Ok(Bench { dense, eval, held_out })
    }

    /// The held-out error of keeping the grid ELPs `kept` (NaN luminance SMAPE if they span no volume).
    pub fn error(&self, kept: &[usize]) -> Errors {
        let positions: Vec<_> = kept.iter().map(|&i| self.dense.grid.elps[i].position).collect();
        let sh: Vec<_> = kept.iter().map(|&i| self.dense.bake.elps[i].sh).collect();
        self.held_out.error_of(&positions, &sh).unwrap_or(Errors { lum_smape: f64::NAN, ..Errors::default() })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn log_axes_are_labelled_at_one_two_five() {
        let (labelled, light) = log_ticks(0.25, 6.5);
        assert_eq!(labelled.iter().map(|&t| tick_label(t)).collect::<Vec<_>>(), ["0.5", "1", "2", "5"]);
        assert_eq!(light.iter().map(|&t| tick_label(t)).collect::<Vec<_>>(), ["0.3", "0.4", "0.6", "0.7", "0.8", "0.9", "3", "4", "6"]);
        assert_eq!(log_ticks(14.4, 1100.0).0, [20.0, 50.0, 100.0, 200.0, 500.0, 1000.0]);
        assert_eq!(log_ticks(0.0, 1.0), (vec![], vec![]));
    }
}
