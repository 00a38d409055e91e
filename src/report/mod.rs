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
        let eval = pipeline::objective_set(&dense.scene, &tracer, config, &dense.plan).ok_or_else(no_volume)?;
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
