//! Features 30–41 of layout `lpnn-42`: how an ELP's light differs from its lattice neighbours'.
//!
//! The paper's 30 features describe an ELP alone, so a per-point network cannot tell whether
//! interpolating its neighbours would reproduce it, which is what decides whether the probe is
//! needed. These twelve say it, from the neighbours' `lpnn-30` features (so the same numbers come
//! out wherever the first 30 do) and the lattice, and are scale-free (exposure invariant):
//!
//! | index | feature |
//! |---|---|
//! | 30 | fraction of the 26 lattice neighbours that are valid ELPs |
//! | 31–33 | interpolation miss at 1, 2 and 4 cells: over the three axes, the largest mean SMAPE (over the six directions of features 0–23, luminance) between the ELP and the midpoint of its two neighbours at that distance (the one neighbour where only one is valid); 1 where no axis has one |
//! | 34–36 | the same miss for chromaticity (RGB summed over the six directions, divided by its sum): largest absolute component difference |
//! | 37–39 | largest luminance SMAPE to a single axis neighbour at 1, 2 and 4 cells (a gradient; 1 where none is valid) |
//! | 40 | distance along the axes to the nearest cell that is not a valid ELP, in cells, capped at 8, divided by 8 |
//! | 41 | distance to the nearest face of the valid ELPs' lattice bounding box, in cells, capped at 8, divided by 8 |
//!
//! SMAPE here is `|a − b| / (|a| + |b|)`, 0 when both are 0.

use super::PAPER_COUNT;
use crate::grid::Grid;
use glam::IVec3;
use rayon::prelude::*;

pub const COUNT: usize = 12;

pub const NAMES: [&str; COUNT] = [
    "valid_neighbours", "miss_lum_1", "miss_lum_2", "miss_lum_4", "miss_chroma_1", "miss_chroma_2", "miss_chroma_4", "step_lum_1", "step_lum_2",
    "step_lum_4", "free_distance", "box_distance",
];

const SCALES: [i32; 3] = [1, 2, 4];
const CAP_CELLS: i32 = 8;
const AXES: [IVec3; 3] = [IVec3::X, IVec3::Y, IVec3::Z];
/// Columns of the luminance irradiance toward ±x, ±y, ±z in the `lpnn-30` layout.
const LUMINANCE: [usize; 6] = [3, 7, 11, 15, 19, 23];

/// The context features of every ELP (zero for invalid ones), from the `lpnn-30` part of `base`.
pub fn extract(grid: &Grid, valid: &[bool], base: &[[f32; PAPER_COUNT]]) -> Vec<[f32; COUNT]> {
    let valid_at = |id: IVec3| grid.index(id).filter(|&j| valid[j]);
    let ids = grid.elps.iter().zip(valid).filter(|(_, &v)| v).map(|(e, _)| e.id);
    let (lo, hi) = ids.fold((IVec3::MAX, IVec3::MIN), |(lo, hi), id| (lo.min(id), hi.max(id)));
    (0..grid.elps.len())
        .into_par_iter()
        .map(|i| {
            if !valid[i] {
                return [0.0; COUNT];
            }
            let id = grid.elps[i].id;
            let mut f = [0.0f32; COUNT];
            let neighbours = (-1..=1).flat_map(|x| (-1..=1).flat_map(move |y| (-1..=1).map(move |z| IVec3::new(x, y, z))));
            f[0] = neighbours.filter(|&o| o != IVec3::ZERO && valid_at(id + o).is_some()).count() as f32 / 26.0;
            for (k, s) in SCALES.into_iter().enumerate() {
                let mut miss_lum: Option<f32> = None;
                let mut miss_chroma: Option<f32> = None;
                let mut step: Option<f32> = None;
                for axis in AXES {
                    let (a, b) = (valid_at(id + s * axis), valid_at(id - s * axis));
                    let (lum_pred, chroma_pred) = match (a, b) {
                        (Some(a), Some(b)) => (
                            std::array::from_fn(|d| 0.5 * (luminance(&base[a])[d] + luminance(&base[b])[d])),
                            (chromaticity(&base[a]) + chromaticity(&base[b])) * 0.5,
                        ),
                        (Some(j), None) | (None, Some(j)) => (luminance(&base[j]), chromaticity(&base[j])),
                        (None, None) => continue,
                    };
                    let own = luminance(&base[i]);
                    miss_lum = max(miss_lum, mean_smape(&own, &lum_pred));
                    miss_chroma = max(miss_chroma, (chromaticity(&base[i]) - chroma_pred).abs().max_element());
                    for j in [a, b].into_iter().flatten() {
                        step = max(step, mean_smape(&own, &luminance(&base[j])));
                    }
                }
                f[1 + k] = miss_lum.unwrap_or(1.0);
                f[4 + k] = miss_chroma.unwrap_or(1.0);
                f[7 + k] = step.unwrap_or(1.0);
            }
            let free = AXES
                .iter()
                .flat_map(|&a| [a, -a])
                .map(|dir| (1..=CAP_CELLS).find(|&t| valid_at(id + t * dir).is_none()).unwrap_or(CAP_CELLS))
                .min()
                .unwrap_or(CAP_CELLS);
            f[10] = free as f32 / CAP_CELLS as f32;
            f[11] = (id - lo).min(hi - id).min_element().min(CAP_CELLS) as f32 / CAP_CELLS as f32;
            f
        })
        .collect()
}

fn luminance(f: &[f32; PAPER_COUNT]) -> [f32; 6] {
    LUMINANCE.map(|c| f[c])
}

/// RGB irradiance summed over the six directions, divided by its sum (zero for black).
fn chromaticity(f: &[f32; PAPER_COUNT]) -> glam::Vec3 {
    let rgb: glam::Vec3 = (0..6).map(|d| glam::Vec3::from_slice(&f[4 * d..4 * d + 3])).sum();
    let total = rgb.element_sum();
    if total > 0.0 { rgb / total } else { glam::Vec3::ZERO }
}

fn mean_smape(a: &[f32; 6], b: &[f32; 6]) -> f32 {
    a.iter().zip(b).map(|(&x, &y)| smape(x, y)).sum::<f32>() / 6.0
}

fn smape(a: f32, b: f32) -> f32 {
    let denominator = a.abs() + b.abs();
    if denominator > 0.0 { (a - b).abs() / denominator } else { 0.0 }
}

fn max(best: Option<f32>, value: f32) -> Option<f32> {
    Some(best.map_or(value, |b| b.max(value)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::DVec3;

    fn line_grid(n: i32) -> Grid {
        Grid::new(1.0, DVec3::ZERO, DVec3::new(n as f64 - 1.0, 0.0, 0.0), |id| id.as_vec3()).unwrap()
    }

    fn lit(lum: f32) -> [f32; PAPER_COUNT] {
        let mut f = [0.0; 30];
        for d in 0..6 {
            f[4 * d..4 * d + 4].copy_from_slice(&[lum, lum, lum, lum]);
        }
        f
    }

    #[test]
    fn a_linear_ramp_is_predicted_and_a_spike_is_not() {
        let grid = line_grid(9);
        let valid = vec![true; 9];
        let ramp: Vec<[f32; PAPER_COUNT]> = (0..9).map(|i| lit(1.0 + i as f32)).collect();
        let f = extract(&grid, &valid, &ramp);
        assert_eq!(f[4][1], 0.0, "the midpoint of a linear ramp is its neighbours' mean");
        assert!(f[4][7] > 0.0, "but it differs from each neighbour");
        let mut spike = ramp.clone();
        spike[4] = lit(100.0);
        let g = extract(&grid, &valid, &spike);
        assert!(g[4][1] > 0.9, "{}", g[4][1]);
        assert_eq!(g[4][4], 0.0, "grey stays grey: no chromaticity miss");
    }

    #[test]
    fn isolated_and_boundary_elps_are_marked() {
        let grid = line_grid(9);
        let mut valid = vec![true; 9];
        valid[1] = false;
        let field: Vec<[f32; PAPER_COUNT]> = (0..9).map(|_| lit(1.0)).collect();
        let f = extract(&grid, &valid, &field);
        assert_eq!(f[0][1], 1.0, "ELP 0 has no valid neighbour on any axis at distance 1");
        assert_eq!(f[0][0], 0.0);
        assert_eq!(f[1], [0.0; COUNT], "invalid ELPs have no features");
        assert_eq!(f[4][0], 2.0 / 26.0, "on a line only the two axis neighbours can exist");
        assert_eq!(f[8][11], 0.0, "the last ELP is on the box face");
        assert_eq!(f[2][10], 1.0 / 8.0, "the invalid ELP 1 is one cell away");
        assert!(f.iter().flatten().all(|v| v.is_finite()));
    }

    #[test]
    fn black_scenes_have_finite_context() {
        let grid = line_grid(4);
        let f = extract(&grid, &[true; 4], &[[0.0; 30]; 4]);
        assert!(f.iter().flatten().all(|v| v.is_finite()));
        assert_eq!(f[1][1], 0.0);
    }
}
