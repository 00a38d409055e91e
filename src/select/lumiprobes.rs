//! LumiProbes (Vardis, Vasilakis, Papaioannou, EG 2021 poster), re-implemented as published, for
//! side-by-side speed and quality comparisons with [`super::greedy`].
//!
//! Every round tries removing each remaining probe: it tetrahedralizes all the others from
//! scratch, maps every EP, and computes the error against the reference; the probe whose removal
//! gives the lowest error goes (ties to the lower index). That is O(E·S²) per round and O(E·P³) to
//! halve P probes: meant to be slow, and the oracle greedy must agree with.
//!
//! Kept from the original: the loop, the metric (see [`super::objective::Metric::LumiProbes`]),
//! the reference (in [`super::select`], the dense set interpolated at the EPs), the floor of 4
//! probes. Changed, each a fix of a defect the original is known for: this crate's exact
//! tetrahedralization and point location (walk; nearest hull point outside the hull) instead of a
//! linear scan and a ray towards the centroid with its permuted weights; EPs are lpnn's
//! stratified free-space points; hull anchors are never removed; a zero-cost candidate may be
//! chosen; candidates of a round are scored in parallel (deterministically), as greedy's are.

use super::decimation::{Decimation, Removal, Stop};
use super::objective::Objective;
use crate::pipeline::Progress;
use crate::tetra::{TetraError, Tetrahedralization};
use glam::Vec3;
use rayon::prelude::*;

/// The fewest probes the original leaves.
const FLOOR: usize = 4;

/// Decimates `positions` the LumiProbes way, never removing those flagged in `anchors`; stops
/// early once `progress` is cancelled, as greedy's does.
pub fn decimate(positions: &[Vec3], objective: &Objective, anchors: &[bool], stop: Stop, progress: &dyn Progress) -> Result<Decimation, TetraError> {
    // Says why, if the candidates have no 3D hull.
    Tetrahedralization::new(positions)?;
    let mut alive = vec![true; positions.len()];
    let initial_error = error_without(positions, objective, &alive, None).expect("the candidates were just tetrahedralized");
    progress.start("lumiprobes", positions.len().saturating_sub(FLOOR) as u64);
    let mut removals = Vec::new();
    let mut count = positions.len();
    let mut errors = round(positions, objective, anchors, &alive);
    while count > FLOOR && !stop.reached(count) && !progress.cancelled() {
        let best = errors.iter().enumerate().filter_map(|(i, e)| e.map(|e| (i, e))).min_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)));
        let Some((index, error)) = best else { break };
        if stop.exceeded_by(error) {
            break;
        }
        alive[index] = false;
        count -= 1;
        removals.push(Removal { index, error });
        progress.advance(1);
        errors = round(positions, objective, anchors, &alive);
    }
    progress.finish();
    // The last round's errors rank the probes kept.
    Ok(Decimation::new(initial_error, removals, &errors, &alive))
}

/// The error after removing each removable probe (`None` for the others).
fn round(positions: &[Vec3], objective: &Objective, anchors: &[bool], alive: &[bool]) -> Vec<Option<f64>> {
    (0..positions.len()).into_par_iter().map(|i| (alive[i] && !anchors[i]).then(|| error_without(positions, objective, alive, Some(i))).flatten()).collect()
}

/// The error of the live probes except `removed`; `None` if they cannot be tetrahedralized.
fn error_without(positions: &[Vec3], objective: &Objective, alive: &[bool], removed: Option<usize>) -> Option<f64> {
    let kept: Vec<u32> = (0..positions.len()).filter(|&i| alive[i] && Some(i) != removed).map(|i| i as u32).collect();
    let points: Vec<Vec3> = kept.iter().map(|&i| positions[i as usize]).collect();
    let mesh = Tetrahedralization::new(&points).ok()?;
    let weights = mesh.locate_all(objective.points());
    let loss: f64 = weights
        .into_iter()
        .enumerate()
        .map(|(e, mut w)| {
            w.indices = w.indices.map(|i| kept[i as usize]);
            objective.loss(e, &w)
        })
        .sum();
    Some(objective.error(loss))
}
