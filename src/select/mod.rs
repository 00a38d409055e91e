//! Choosing which candidate probes to keep.
//!
//! `all` keeps every valid ELP; `uniform` keeps an evenly spread subset of a given size (farthest
//! point sampling: each next probe is the valid ELP farthest from those already kept). Both are
//! the honest baselines the error-driven and learned methods are measured against. Ties are broken
//! by grid order, so selection is deterministic.
//!
//! The error-driven methods decimate the valid ELPs against an [`EvalSet`]: [`greedy`] (local,
//! scalable; its removal order is the importance ground truth for the learned model; `rounds`
//! is the same decimation in parallel rounds, `fast` rounds drawn by a cheap stand-in cost with
//! greedy's finish) and [`lumiprobes`] (the published algorithm, slow,
//! for comparison). All record a [`Decimation`].
//!
//! The learned method ([`learned`]) keeps the ELPs the importance model scores highest (scores
//! come from [`crate::model`]; this module only chooses), spread out so they do not clump.
//!
//! **Hull coverage.** Every method keeps the [`hull_anchors`]: the corners of the convex hull of
//! the valid ELPs. The hull of any selection that contains them is the dense set's hull, so no
//! evaluation point that the dense set covers is extrapolated from a shrunken mesh.

pub mod decimation;
#[cfg(test)]
mod error_driven_tests;
pub mod greedy;
pub mod learned;
pub mod lumiprobes;
pub mod objective;

use crate::eval::EvalSet;
use crate::grid::Grid;
use crate::pipeline::Progress;
use crate::sh::Sh9Rgb;
use crate::tetra::{TetraError, Tetrahedralization};
use crate::transport::ElpLight;
pub use decimation::{Decimation, Removal, Stop};
use glam::Vec3;
use objective::{Metric, Objective};
use serde::Serialize;

#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
#[serde(tag = "name", rename_all = "lowercase")]
pub enum Method {
    All,
    Uniform { budget: usize },
    /// Error-driven decimation ([`greedy`]), luminance SMAPE against the traced reference.
    Greedy {
        #[serde(flatten)]
        stop: Stop,
    },
    /// The same decimation in parallel rounds ([`greedy::Schedule::Rounds`]).
    Rounds {
        #[serde(flatten)]
        stop: Stop,
        round_fraction: f64,
    },
    /// The same decimation, in rounds drawn by a stand-in cost down to `exact_from` × the budget,
    /// greedy itself from there ([`greedy::Schedule::StandInRounds`]).
    Fast {
        #[serde(flatten)]
        stop: Stop,
        round_fraction: f64,
        exact_from: f64,
    },
    /// The published LumiProbes algorithm ([`lumiprobes`]).
    LumiProbes { budget: usize },
    /// The learned model's scores, cut by `rule` and spread ([`learned`]).
    Model {
        #[serde(flatten)]
        rule: ModelRule,
        #[serde(flatten)]
        spread: Spread,
    },
}

/// How many of the model's best-scored ELPs to keep.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ModelRule {
    /// Keep the top `(1 − T)` fraction of the valid ELPs (the paper's threshold).
    Threshold(f64),
    Budget(usize),
    /// The smallest count whose luminance SMAPE at the evaluation points is at most this.
    TargetError(f64),
}

/// The learned method's rule against clumps (see [`learned`]).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Spread {
    /// No two kept probes closer than this fraction of the spacing a uniform lattice with the same
    /// count would have…
    pub min_distance: f64,
    /// …unless the closer one's normalised score is at least this.
    pub exempt_score: f64,
}

impl Method {
    /// What `lpnnd place` does without `--method`: greedy, down to the threshold's fraction of the
    /// valid ELPs: the best method of `models/README.md`'s table (the learned model misses the
    /// selection bar, and rounds miss it in relative RMSE on one scene).
    pub fn default_for(config: &crate::config::Config) -> Method {
        Method::Greedy { stop: Stop::at_threshold(config.select.threshold) }
    }

    /// Whether the method measures candidates against evaluation points.
    pub fn needs_eval(&self) -> bool {
        matches!(self, Method::Greedy { .. } | Method::Rounds { .. } | Method::Fast { .. } | Method::LumiProbes { .. } | Method::Model { rule: ModelRule::TargetError(_), .. })
    }
}

/// The probes a method keeps, and what it knows about them.
#[derive(Clone, Debug)]
pub struct Selection {
    /// Indices into the grid's ELPs, in grid order.
    pub kept: Vec<usize>,
    /// Per kept probe, the method's score: for the error-driven methods, its importance rank.
    pub scores: Option<Vec<f32>>,
    /// The valid ELPs (indices into the grid's ELPs, in grid order): what was chosen from.
    pub candidates: Vec<usize>,
    /// The error-driven methods' record; its indices are into `candidates`.
    pub decimation: Option<Decimation>,
}

#[derive(Debug, thiserror::Error)]
pub enum SelectError {
    #[error("method {0:?} measures candidates at evaluation points, and none were given")]
    NoEvalSet(Method),
    #[error("the valid ELPs cannot be tetrahedralized: {0}")]
    Tetra(#[from] TetraError),
    #[error("method {0:?} keeps the best-scored ELPs, and no scores were given")]
    NoScores(Method),
    #[error("the importance model gave {0} scores for {1} valid ELPs")]
    ScoreCount(usize, usize),
    #[error("the importance model gave a non-finite score ({0}); it cannot rank the ELPs")]
    NonFiniteScore(f32),
}

/// The valid ELPs of `light` (one per grid ELP), as indices into the grid's ELPs: what every
/// method chooses from, and the ELPs the model scores.
pub fn candidates(light: &[ElpLight]) -> Vec<usize> {
    (0..light.len()).filter(|&i| light[i].valid).collect()
}

/// The probes `method` keeps among the valid ones of `light` (one per grid ELP). `scores`, one per
/// [`candidates`] entry, are the learned method's input.
pub fn select(grid: &Grid, light: &[ElpLight], method: Method, eval: Option<&EvalSet>, scores: Option<&[f32]>, progress: &dyn Progress) -> Result<Selection, SelectError> {
    let candidates = candidates(light);
    let geometric = |kept: Vec<usize>| Ok(Selection { kept, scores: None, candidates: candidates.clone(), decimation: None });
    let (metric, stop, schedule) = match method {
        Method::All => return geometric(candidates.clone()),
        Method::Uniform { budget } => return geometric(farthest_points(grid, &candidates, &hull_anchors(grid, &candidates), budget)),
        Method::Model { rule, spread } => {
            let raw = scores.ok_or(SelectError::NoScores(method))?;
            if raw.len() != candidates.len() {
                return Err(SelectError::ScoreCount(raw.len(), candidates.len()));
            }
            if let Some(&bad) = raw.iter().find(|s| !s.is_finite()) {
                return Err(SelectError::NonFiniteScore(bad));
            }
            let normalised = learned::normalise(raw);
            let anchors = hull_anchors(grid, &candidates);
            let choose = |count: usize| learned::choose(grid, &candidates, &normalised, &anchors, count, spread);
            let kept = match rule {
                ModelRule::Threshold(t) => choose(learned::count_for_threshold(t, candidates.len())),
                ModelRule::Budget(n) => choose(n),
                ModelRule::TargetError(target) => {
                    let eval = eval.ok_or(SelectError::NoEvalSet(method))?;
                    learned::smallest_within(target, anchors.len().max(4), candidates.len(), choose, |kept| {
                        let positions: Vec<Vec3> = kept.iter().map(|&i| grid.elps[i].position).collect();
                        let sh: Vec<Sh9Rgb> = kept.iter().map(|&i| light[i].sh).collect();
                        eval.error_of(&positions, &sh).map(|e| e.lum_smape).unwrap_or(f64::INFINITY)
                    })
                }
            };
            let kept_scores = kept.iter().map(|i| normalised[candidates.binary_search(i).expect("kept ELPs are candidates")]).collect();
            return Ok(Selection { kept, scores: Some(kept_scores), candidates, decimation: None });
        }
        Method::Greedy { stop } => (Metric::LumSmape, stop, greedy::Schedule::Sequential),
        Method::Rounds { stop, round_fraction } => (Metric::LumSmape, stop, greedy::Schedule::Rounds { fraction: round_fraction }),
        Method::Fast { stop, round_fraction, exact_from } => (Metric::LumSmape, stop, greedy::Schedule::StandInRounds { fraction: round_fraction, exact_from }),
        Method::LumiProbes { budget } => (Metric::LumiProbes, Stop::at_budget(budget), greedy::Schedule::Sequential),
    };
    let stop = stop.for_candidates(candidates.len());
    let eval = eval.ok_or(SelectError::NoEvalSet(method))?;
    let positions: Vec<Vec3> = candidates.iter().map(|&i| grid.elps[i].position).collect();
    let sh: Vec<Sh9Rgb> = candidates.iter().map(|&i| light[i].sh).collect();
    let anchors = hull_anchors(grid, &candidates);
    let is_anchor: Vec<bool> = candidates.iter().map(|c| anchors.binary_search(c).is_ok()).collect();
    let decimation = match metric {
        Metric::LumSmape => {
            let objective = Objective::new(metric, &sh, &eval.points, &eval.reference);
            match greedy::decimate(&positions, &objective, &is_anchor, stop, schedule, greedy::Evaluation::Local, progress) {
                Ok(decimation) => decimation,
                // A flat or tiny set has no tetrahedra to interpolate over, so no error to
                // decimate by (an engine could not blend it either): spread the count evenly.
                Err(e @ (TetraError::TooFewPoints { .. } | TetraError::Colinear | TetraError::Coplanar)) => {
                    tracing::warn!("the valid ELPs cannot be tetrahedralized ({e}); keeping an evenly spread set instead of decimating by error");
                    return geometric(farthest_points(grid, &candidates, &anchors, stop.budget.unwrap_or(candidates.len())));
                }
                Err(e) => return Err(e.into()),
            }
        }
        Metric::LumiProbes => {
            // As published, the reference is the dense set interpolated at the EPs.
            let dense = crate::eval::interpolate(&Tetrahedralization::new(&positions)?, &sh, &eval.points);
            let objective = Objective::new(metric, &sh, &eval.points, &dense);
            lumiprobes::decimate(&positions, &objective, &is_anchor, stop, progress)?
        }
    };
    Ok(Selection {
        kept: decimation.kept.iter().map(|&k| candidates[k]).collect(),
        scores: Some(decimation.kept.iter().map(|&k| decimation.rank[k]).collect()),
        candidates,
        decimation: Some(decimation),
    })
}

/// The extreme vertices of the convex hull of `candidates` (indices into the grid's ELPs), in grid
/// order: hull vertices where faces of at least three different planes meet. Points inside a
/// hull facet or on a hull edge are not needed to span the hull. Empty for a flat set.
pub fn hull_anchors(grid: &Grid, candidates: &[usize]) -> Vec<usize> {
    // Only the hull of the line ends is built: an ELP between two others on a lattice line is
    // inside their segment, so it cannot be a hull vertex (this takes 100k ELPs down to a few hundred).
    let ends = lattice_line_ends(grid, candidates);
    let positions: Vec<Vec3> = ends.iter().map(|&i| grid.elps[i].position).collect();
    let Ok(mesh) = crate::tetra::Tetrahedralization::new(&positions) else { return Vec::new() };
    let mut normals: Vec<Vec<Vec3>> = vec![Vec::new(); ends.len()];
    for face in mesh.hull_faces() {
        let [a, b, c] = face.map(|i| positions[i as usize]);
        let n = (b - a).cross(c - a).normalize_or_zero();
        face.iter().for_each(|&v| normals[v as usize].push(n));
    }
    let mut anchors: Vec<usize> = normals.iter().enumerate().filter(|(_, ns)| spans_space(ns)).map(|(i, _)| ends[i]).collect();
    anchors.sort_unstable();
    anchors
}

/// The candidates that are the first or last of the candidates on each of the three lattice lines
/// through them, in grid order.
fn lattice_line_ends(grid: &Grid, candidates: &[usize]) -> Vec<usize> {
    use std::collections::HashMap;
    let id = |i: usize| grid.elps[i].id;
    let mut extremes: [HashMap<(i32, i32), (i32, i32)>; 3] = Default::default();
    for &i in candidates {
        let v = id(i).to_array();
        for (axis, lines) in extremes.iter_mut().enumerate() {
            let key = (v[(axis + 1) % 3], v[(axis + 2) % 3]);
            let e = lines.entry(key).or_insert((v[axis], v[axis]));
            *e = (e.0.min(v[axis]), e.1.max(v[axis]));
        }
    }
    candidates
        .iter()
        .copied()
        .filter(|&i| {
            let v = id(i).to_array();
            extremes.iter().enumerate().all(|(axis, lines)| {
                let (lo, hi) = lines[&(v[(axis + 1) % 3], v[(axis + 2) % 3])];
                v[axis] == lo || v[axis] == hi
            })
        })
        .collect()
}

/// Whether the normals include three linearly independent ones.
fn spans_space(normals: &[Vec3]) -> bool {
    const EPS: f32 = 1e-4;
    let Some(&n0) = normals.first() else { return false };
    let Some(&n1) = normals.iter().find(|n| n.cross(n0).length() > EPS) else { return false };
    normals.iter().any(|n| n0.cross(n1).dot(*n).abs() > EPS)
}

/// Farthest-point sampling of `budget` candidates, starting from `seeds` (or, without seeds, from
/// the candidate nearest the centroid). A budget below the seed count spreads it over the seeds.
fn farthest_points(grid: &Grid, candidates: &[usize], seeds: &[usize], budget: usize) -> Vec<usize> {
    if budget >= candidates.len() {
        return candidates.to_vec();
    }
    if budget < seeds.len() {
        return farthest_points(grid, seeds, &[], budget);
    }
    let position = |i: usize| grid.elps[candidates[i]].position;
    let mut kept: Vec<usize> = seeds.iter().filter_map(|s| candidates.binary_search(s).ok()).collect();
    if kept.is_empty() && budget > 0 {
        let centroid = candidates.iter().map(|&c| grid.elps[c].position.as_dvec3()).sum::<glam::DVec3>() / candidates.len() as f64;
        kept.push(argmin(candidates.len(), |i| position(i).as_dvec3().distance_squared(centroid)));
    }
    let mut nearest = vec![f32::INFINITY; candidates.len()];
    for &k in &kept {
        update(&mut nearest, position(k), &position);
    }
    while kept.len() < budget {
        let next = argmin(candidates.len(), |i| -(nearest[i] as f64));
        kept.push(next);
        update(&mut nearest, position(next), &position);
    }
    let mut chosen: Vec<usize> = kept.into_iter().map(|i| candidates[i]).collect();
    chosen.sort_unstable();
    chosen
}

fn update(nearest: &mut [f32], p: Vec3, position: &impl Fn(usize) -> Vec3) {
    for (i, d) in nearest.iter_mut().enumerate() {
        *d = d.min(position(i).distance_squared(p));
    }
}

/// The index with the smallest key; the first one on ties.
fn argmin(n: usize, key: impl Fn(usize) -> f64) -> usize {
    (0..n).fold((0, f64::INFINITY), |(best, best_key), i| {
        let k = key(i);
        if k < best_key { (i, k) } else { (best, best_key) }
    })
    .0
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::DVec3;

    fn chosen(grid: &Grid, valid: &[bool], method: Method) -> Vec<usize> {
        let light: Vec<ElpLight> = valid.iter().map(|&valid| ElpLight { sh: Sh9Rgb::ZERO, valid, occlusion: 0.0, normal_variance: 0.0 }).collect();
        select(grid, &light, method, None, None, &crate::pipeline::Silent).unwrap().kept
    }

    fn grid(n: i32) -> Grid {
        Grid::new(1.0, DVec3::ZERO, DVec3::splat(n as f64 - 1.0), |id| id.as_vec3()).unwrap()
    }

    #[test]
    fn all_keeps_exactly_the_valid_elps() {
        let g = grid(3);
        let valid: Vec<bool> = (0..27).map(|i| i % 2 == 0).collect();
        assert_eq!(chosen(&g, &valid, Method::All), (0..27).step_by(2).collect::<Vec<_>>());
    }

    const CORNERS: [usize; 8] = [0, 4, 20, 24, 100, 104, 120, 124];

    #[test]
    fn uniform_spreads_its_budget_from_the_hull_corners() {
        let g = grid(5);
        let valid = vec![true; 125];
        let kept = chosen(&g, &valid, Method::Uniform { budget: 9 });
        assert_eq!(kept.len(), 9);
        for corner in CORNERS {
            assert!(kept.contains(&corner), "corner {corner} missing from {kept:?}");
        }
        assert!(kept.contains(&62), "then the centre, farthest from every corner: {kept:?}");
        assert_eq!(chosen(&g, &valid, Method::Uniform { budget: 500 }).len(), 125);
        let few = chosen(&g, &valid, Method::Uniform { budget: 3 });
        assert!(few.len() == 3 && few.iter().all(|c| CORNERS.contains(c)), "a budget below the anchors spreads over them: {few:?}");
        assert!(chosen(&g, &valid, Method::Uniform { budget: 0 }).is_empty());
    }

    #[test]
    fn hull_anchors_are_the_corners_of_the_valid_set() {
        let g = grid(5);
        let all: Vec<usize> = (0..125).collect();
        assert_eq!(hull_anchors(&g, &all), CORNERS);
        // Cut one corner off: the three neighbours of the missing corner become corners.
        let cut: Vec<usize> = (1..125).collect();
        let anchors = hull_anchors(&g, &cut);
        assert!(!anchors.contains(&0) && anchors.contains(&1) && anchors.contains(&5) && anchors.contains(&25), "{anchors:?}");
        // A flat set has no hull to keep.
        assert!(hull_anchors(&g, &(0..25).collect::<Vec<_>>()).is_empty());
    }
}
