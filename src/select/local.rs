//! Removal in rounds with a local cost and no evaluation points: the structure of the learned
//! selection's rounds (removal costs against the currently kept set, the cheapest fraction
//! removed per round, never two lattice neighbours in one round) with a hand-made cost in place
//! of a network, to measure how far a cost that reads only the lattice and the kept set can go
//! (`lpnnd report models --local`).
//!
//! An ELP's cost is how badly its kept neighbours predict it: the luminance irradiance toward
//! ±x, ±y, ±z from the nearest kept ELPs around it (at least [`NEIGHBOURS`] of them, from the
//! closest lattice shells out, weighted by inverse squared distance), against its own, as the
//! mean SMAPE over the six directions. Hull anchors are never removed. Deterministic: costs are
//! pure functions of the kept set, ties go to the lower grid index.

use crate::grid::Grid;
use crate::sh::luminance;
use crate::transport::ElpLight;
use glam::{IVec3, Vec3};
use rayon::prelude::*;

/// Kept ELPs a prediction needs before it stops widening its search.
const NEIGHBOURS: usize = 8;
/// The widest lattice shell searched, in cells.
const MAX_SHELL: i32 = 8;

/// The ELPs (grid indices) kept from `candidates` down to `budget`, removing the cheapest
/// `fraction` of the removable ones per round.
pub fn select(grid: &Grid, light: &[ElpLight], candidates: &[usize], anchors: &[usize], budget: usize, fraction: f64) -> Vec<usize> {
    let axes = [Vec3::X, Vec3::NEG_X, Vec3::Y, Vec3::NEG_Y, Vec3::Z, Vec3::NEG_Z];
    let irradiance: Vec<[f32; 6]> = light.iter().map(|l| axes.map(|d| luminance(l.sh.irradiance(d)))).collect();
    let mut kept = vec![false; grid.elps.len()];
    candidates.iter().for_each(|&i| kept[i] = true);
    let mut anchor = vec![false; grid.elps.len()];
    anchors.iter().for_each(|&i| anchor[i] = true);
    let mut count = candidates.len();
    while count > budget {
        let removable: Vec<usize> = candidates.iter().copied().filter(|&i| kept[i] && !anchor[i]).collect();
        if removable.is_empty() {
            break;
        }
        let mut costs: Vec<(f32, usize)> = removable.par_iter().map(|&i| (cost(grid, &kept, &irradiance, i), i)).collect();
        costs.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        let quota = ((removable.len() as f64 * fraction).ceil() as usize).clamp(1, count - budget);
        let mut taken = vec![false; grid.elps.len()];
        let mut removed = 0;
        for &(_, i) in &costs {
            if removed == quota {
                break;
            }
            let id = grid.elps[i].id;
            if neighbourhood(1).any(|o| grid.index(id + o).is_some_and(|j| taken[j])) {
                continue;
            }
            taken[i] = true;
            kept[i] = false;
            removed += 1;
        }
        count -= removed;
    }
    candidates.iter().copied().filter(|&i| kept[i]).collect()
}

/// How badly the kept ELPs around ELP `i` (other than itself) predict its irradiance.
fn cost(grid: &Grid, kept: &[bool], irradiance: &[[f32; 6]], i: usize) -> f32 {
    let id = grid.elps[i].id;
    let (mut sum, mut weights, mut found) = ([0.0f64; 6], 0.0f64, 0);
    for r in 1..=MAX_SHELL {
        for o in shell(r) {
            let Some(j) = grid.index(id + o).filter(|&j| kept[j]) else { continue };
            let w = 1.0 / o.length_squared() as f64;
            irradiance[j].iter().zip(&mut sum).for_each(|(&v, s)| *s += w * v as f64);
            weights += w;
            found += 1;
        }
        if found >= NEIGHBOURS {
            break;
        }
    }
    if found == 0 {
        return f32::INFINITY;
    }
    let smape = |(&a, &p): (&f32, &f64)| {
        let (a, p) = (a as f64, p / weights);
        let d = a.abs() + p.abs();
        if d > 0.0 { (a - p).abs() / d } else { 0.0 }
    };
    (irradiance[i].iter().zip(&sum).map(smape).sum::<f64>() / 6.0) as f32
}

/// The lattice offsets within `r` cells (Chebyshev) of the origin, the origin left out.
fn neighbourhood(r: i32) -> impl Iterator<Item = IVec3> {
    (-r..=r).flat_map(move |x| (-r..=r).flat_map(move |y| (-r..=r).map(move |z| IVec3::new(x, y, z)))).filter(|o| *o != IVec3::ZERO)
}

/// The lattice offsets exactly `r` cells (Chebyshev) from the origin.
fn shell(r: i32) -> impl Iterator<Item = IVec3> {
    neighbourhood(r).filter(move |o| o.abs().max_element() == r)
}
