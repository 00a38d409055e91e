//! The per-ELP feature vector the network reads: the paper's 30 features, computed from this
//! project's own light field instead of a prior engine bake, then twelve about the ELP's lattice
//! neighbourhood ([`context`]).
//!
//! Layout `lpnn-42` is `lpnn-30` followed by the context features 30–41. Layout `lpnn-30`
//! (index → meaning) is in the paper's order so its published model can read it; a model that
//! reads `lpnn-30` gets the first 30 columns:
//!
//! | index | feature |
//! |---|---|
//! | 0–23 | irradiance from the ELP's SH toward +x, −x, +y, −y, +z, −z; for each direction R, G, B and Rec. 709 luminance (the paper's constant alpha) |
//! | 24 | luminance variance over `features.samples` points on a sphere of radius `features.radius_spacings` around the ELP |
//! | 25 | normal variance of the surfaces hit by rays cast from those points back through the ELP: `1 − ‖Σn‖/k` over the k hits (0 = all alike) |
//! | 26 | occlusion: fraction of the ELP's rays hitting geometry within `features.occlusion_distance` |
//! | 27–29 | R, G and B variance over the same sphere points |
//!
//! The light field between ELPs is the trilinear interpolation of the neighbouring valid ELPs'
//! SH; each sphere point is evaluated as irradiance facing outward from the ELP. Irradiance is in
//! the scene's light units (lux-like); every feature is finite for every ELP, black scenes included.

use crate::config::Config;
use crate::grid::Grid;
use crate::sampling::fibonacci_sphere;
use crate::scene::Scene;
use crate::sh::{luminance, Sh9Rgb};
use crate::transport::Bake;
use glam::{DVec3, Vec3};
use rayon::prelude::*;

pub mod context;

/// The name a model declares to say it reads the full layout, and its width.
pub const FEATURE_LAYOUT: &str = "lpnn-42";
pub const FEATURE_COUNT: usize = PAPER_COUNT + context::COUNT;
/// The paper's layout, the first `PAPER_COUNT` columns of the full one.
pub const PAPER_LAYOUT: &str = "lpnn-30";
pub const PAPER_COUNT: usize = 30;

/// The layouts a model may declare, with their widths: each is a prefix of the full layout.
pub const LAYOUTS: [(&str, usize); 2] = [(PAPER_LAYOUT, PAPER_COUNT), (FEATURE_LAYOUT, FEATURE_COUNT)];

/// Names of the paper's features, by index (the context features are [`context::NAMES`]).
pub const PAPER_NAMES: [&str; PAPER_COUNT] = [
    "irr_+x_r", "irr_+x_g", "irr_+x_b", "irr_+x_lum", "irr_-x_r", "irr_-x_g", "irr_-x_b", "irr_-x_lum",
    "irr_+y_r", "irr_+y_g", "irr_+y_b", "irr_+y_lum", "irr_-y_r", "irr_-y_g", "irr_-y_b", "irr_-y_lum",
    "irr_+z_r", "irr_+z_g", "irr_+z_b", "irr_+z_lum", "irr_-z_r", "irr_-z_g", "irr_-z_b", "irr_-z_lum",
    "luminance_variance", "normal_variance", "occlusion", "r_variance", "g_variance", "b_variance",
];

const AXES: [Vec3; 6] = [Vec3::X, Vec3::NEG_X, Vec3::Y, Vec3::NEG_Y, Vec3::Z, Vec3::NEG_Z];

pub type FeatureVector = [f32; FEATURE_COUNT];

/// Features of every ELP, in grid order (all zero for ELPs inside geometry).
pub fn extract(scene: &Scene, grid: &Grid, bake: &Bake, config: &Config) -> Vec<FeatureVector> {
    let paper = extract_paper(scene, grid, bake, config);
    let valid: Vec<bool> = bake.elps.iter().map(|e| e.valid).collect();
    let context = context::extract(grid, &valid, &paper);
    paper
        .iter()
        .zip(context)
        .map(|(p, c)| {
            let mut f = [0.0; FEATURE_COUNT];
            f[..PAPER_COUNT].copy_from_slice(p);
            f[PAPER_COUNT..].copy_from_slice(&c);
            f
        })
        .collect()
}

/// The `lpnn-30` features of every ELP.
fn extract_paper(scene: &Scene, grid: &Grid, bake: &Bake, config: &Config) -> Vec<[f32; PAPER_COUNT]> {
    let radius = config.feature_sphere_radius_m();
    let sphere = fibonacci_sphere(config.features.samples as usize);
    grid.elps
        .par_iter()
        .zip(&bake.elps)
        .map(|(elp, light)| {
            if !light.valid {
                return [0.0; PAPER_COUNT];
            }
            let mut f = [0.0f32; PAPER_COUNT];
            for (axis, dir) in AXES.iter().enumerate() {
                let e = light.sh.irradiance(*dir);
                f[4 * axis..4 * axis + 4].copy_from_slice(&[e.x, e.y, e.z, luminance(e)]);
            }
            let samples: Vec<DVec3> = sphere
                .iter()
                .map(|&s| field_at(grid, bake, scene, elp.position + s * radius).map_or(light.sh.irradiance(s), |sh| sh.irradiance(s)).as_dvec3())
                .collect();
            let lum: Vec<f64> = samples.iter().map(|e| luminance(e.as_vec3()) as f64).collect();
            f[24] = variance(&lum) as f32;
            f[25] = light.normal_variance;
            f[26] = light.occlusion;
            for c in 0..3 {
                let channel: Vec<f64> = samples.iter().map(|e| e[c]).collect();
                f[27 + c] = variance(&channel) as f32;
            }
            f
        })
        .collect()
}

/// The light field at `point` (local frame): trilinear interpolation of the valid ELPs around it,
/// renormalised over those that are valid; `None` where none is.
pub fn field_at(grid: &Grid, bake: &Bake, scene: &Scene, point: Vec3) -> Option<Sh9Rgb> {
    let lattice = (point.as_dvec3() + scene.frame.origin_m) / grid.spacing_m;
    let base = lattice.floor();
    let t = (lattice - base).as_vec3();
    let base = base.as_ivec3();
    let mut terms: Vec<(&Sh9Rgb, f32)> = Vec::with_capacity(8);
    for corner in 0..8 {
        let offset = glam::IVec3::new(corner & 1, (corner >> 1) & 1, (corner >> 2) & 1);
        let w = Vec3::select(offset.cmpeq(glam::IVec3::ONE), t, Vec3::ONE - t);
        let weight = w.x * w.y * w.z;
        if weight <= 0.0 {
            continue;
        }
        if let Some(i) = grid.index(base + offset) {
            if bake.elps[i].valid {
                terms.push((&bake.elps[i].sh, weight));
            }
        }
    }
    let total: f32 = terms.iter().map(|(_, w)| w).sum();
    (total > 0.0).then(|| Sh9Rgb::weighted_sum(terms.into_iter().map(|(sh, w)| (sh, w / total))))
}

/// Population variance, in f64.
fn variance(values: &[f64]) -> f64 {
    if values.is_empty() {
        return 0.0;
    }
    let n = values.len() as f64;
    let mean = values.iter().sum::<f64>() / n;
    values.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / n
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_cover_the_layout() {
        assert_eq!(PAPER_NAMES.len() + context::NAMES.len(), FEATURE_COUNT);
        assert_eq!(PAPER_NAMES[24], "luminance_variance");
        assert_eq!(PAPER_NAMES[26], "occlusion");
    }

    #[test]
    fn variance_is_the_population_variance() {
        assert_eq!(variance(&[1.0, 3.0]), 1.0);
        assert_eq!(variance(&[]), 0.0);
        assert_eq!(variance(&[5.0; 7]), 0.0);
    }
}
