//! What the error-driven methods minimise: a loss per evaluation point (EP) between the light
//! interpolated from the probes and a reference, summed over the EPs.
//!
//! Both metrics reduce a probe's SH to a short *signature* that is linear in the SH (irradiance
//! values in fixed directions), and compare signatures. Interpolating signatures therefore equals
//! taking the signature of the interpolated SH, so scoring a candidate configuration at an EP is a
//! blend of four precomputed signatures and one loss, not an SH blend and a dozen SH evaluations.

use crate::eval::metric::{self, EpError, Errors, NORMALS};
use crate::sh::{rgb_to_ycocg, Sh9Rgb};
use crate::tetra::Weights;
use glam::Vec3;
use serde::Serialize;

/// How an EP's interpolated light is compared with its reference.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Metric {
    /// lpnn's luminance SMAPE ([`crate::eval::metric`]): YCoCg luminance of the irradiance in the
    /// 14 [`NORMALS`], `2|a − b| / (|a| + |b|)` averaged over EPs × normals. Its error is the
    /// `lum_smape` that `lpnnd eval` reports.
    LumSmape,
    /// LumiProbes' defaults (Vardis et al. 2021, "Chrominance" metric, "FixedHigh" directions,
    /// "Average Directions" on): irradiance averaged over 26 fixed directions, converted to
    /// YCoCg, per channel `|a − b| / (|a| + |b|)` (channels where both are 0 skipped), averaged
    /// over the channels; the error is `100 · mean over EPs / 3` (its double normalisation kept).
    LumiProbes,
}

impl Metric {
    fn width(self) -> usize {
        match self {
            Metric::LumSmape => NORMALS.len(),
            Metric::LumiProbes => 3,
        }
    }

    fn signature(self, sh: &Sh9Rgb, out: &mut [f64]) {
        match self {
            Metric::LumSmape => {
                for (o, n) in out.iter_mut().zip(NORMALS) {
                    *o = f64::from(rgb_to_ycocg(sh.irradiance(n)).x);
                }
            }
            Metric::LumiProbes => {
                let directions = lumiprobes_directions();
                let mean = directions.iter().map(|&d| sh.irradiance(d).as_dvec3()).sum::<glam::DVec3>() / directions.len() as f64;
                out.copy_from_slice(&rgb_to_ycocg(mean.as_vec3()).as_dvec3().to_array());
            }
        }
    }

    fn loss(self, estimate: &[f64], reference: &[f64]) -> f64 {
        match self {
            Metric::LumSmape => estimate.iter().zip(reference).map(|(&a, &b)| metric::smape(a, b)).sum(),
            Metric::LumiProbes => {
                let ratios: Vec<f64> = estimate.iter().zip(reference).filter(|(a, b)| a.abs() + b.abs() > 0.0).map(|(&a, &b)| 0.5 * metric::smape(a, b)).collect();
                if ratios.is_empty() { 0.0 } else { ratios.iter().sum::<f64>() / ratios.len() as f64 }
            }
        }
    }

    /// The error of a configuration whose per-EP losses sum to `loss_sum` over `n_eps` EPs.
    pub fn error(self, loss_sum: f64, n_eps: usize) -> f64 {
        match self {
            Metric::LumSmape => Errors::from_sum(&EpError { lum_smape: loss_sum, ..EpError::default() }, n_eps).lum_smape,
            Metric::LumiProbes => 100.0 * loss_sum / n_eps.max(1) as f64 / 3.0,
        }
    }
}

/// LumiProbes' "FixedHigh" set: the 6 axes, the 8 cube diagonals and the 12 edge directions.
fn lumiprobes_directions() -> Vec<Vec3> {
    let edges = [(0.0, 1.0, 1.0), (0.0, 1.0, -1.0), (0.0, -1.0, 1.0), (0.0, -1.0, -1.0)];
    let edge_directions = edges.iter().flat_map(|&(a, b, c)| [Vec3::new(a, b, c), Vec3::new(b, a, c), Vec3::new(b, c, a)]).map(Vec3::normalize);
    NORMALS.into_iter().chain(edge_directions).collect()
}

/// A metric, the probes' signatures and the EPs with their reference signatures.
pub struct Objective {
    metric: Metric,
    width: usize,
    /// `width` values per probe.
    probe_signatures: Vec<f64>,
    points: Vec<Vec3>,
    /// `width` values per EP.
    reference_signatures: Vec<f64>,
}

impl Objective {
    /// Probes carrying `probe_sh`, judged at `points` against `reference` (one SH per point).
    pub fn new(metric: Metric, probe_sh: &[Sh9Rgb], points: &[Vec3], reference: &[Sh9Rgb]) -> Objective {
        assert_eq!(points.len(), reference.len(), "one reference per evaluation point");
        let width = metric.width();
        let signatures = |sh: &[Sh9Rgb]| {
            let mut out = vec![0.0; sh.len() * width];
            out.chunks_mut(width).zip(sh).for_each(|(o, s)| metric.signature(s, o));
            out
        };
        Objective { metric, width, probe_signatures: signatures(probe_sh), points: points.to_vec(), reference_signatures: signatures(reference) }
    }

    pub fn metric(&self) -> Metric {
        self.metric
    }

    /// The evaluation points, local frame.
    pub fn points(&self) -> &[Vec3] {
        &self.points
    }

    /// The loss at EP `ep` of the light blended with `w` (indices into the probes).
    pub fn loss(&self, ep: usize, w: &Weights) -> f64 {
        self.blended_loss(ep, w, None)
    }

    /// [`loss`](Self::loss) with probe `absent`'s signature replaced by `stand_in`.
    pub fn loss_replacing(&self, ep: usize, w: &Weights, absent: u32, stand_in: &[f64]) -> f64 {
        self.blended_loss(ep, w, Some((absent, stand_in)))
    }

    fn blended_loss(&self, ep: usize, w: &Weights, replaced: Option<(u32, &[f64])>) -> f64 {
        let mut estimate = [0.0; NORMALS.len()];
        let estimate = &mut estimate[..self.width];
        for (&probe, &weight) in w.indices.iter().zip(&w.weights) {
            if weight != 0.0 {
                let signature = match replaced {
                    Some((absent, stand_in)) if absent == probe => stand_in,
                    _ => self.signature(probe as usize),
                };
                estimate.iter_mut().zip(signature).for_each(|(e, s)| *e += f64::from(weight) * s);
            }
        }
        self.metric.loss(estimate, &self.reference_signatures[ep * self.width..][..self.width])
    }

    /// Probe `probe`'s signature.
    pub fn signature(&self, probe: usize) -> &[f64] {
        &self.probe_signatures[probe * self.width..][..self.width]
    }

    /// The error of a configuration whose per-EP losses sum to `loss_sum`.
    pub fn error(&self, loss_sum: f64) -> f64 {
        self.metric.error(loss_sum, self.points.len())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn uniform(rgb: Vec3) -> Sh9Rgb {
        let mut sh = Sh9Rgb::ZERO;
        sh.coeffs[0] = rgb * 3.544_907_7;
        sh
    }

    fn only(probe: u32) -> Weights {
        Weights { indices: [probe, 0, 0, 0], weights: [1.0, 0.0, 0.0, 0.0], inside: true }
    }

    #[test]
    fn lum_smape_matches_the_measuring_stick() {
        let probes = [uniform(Vec3::new(1.0, 0.4, 0.1)), uniform(Vec3::ONE)];
        let reference = [uniform(Vec3::new(0.3, 0.9, 1.2)), uniform(Vec3::splat(0.5))];
        let objective = Objective::new(Metric::LumSmape, &probes, &[Vec3::ZERO, Vec3::ONE], &reference);
        let sum = objective.loss(0, &only(0)) + objective.loss(1, &only(1));
        let expected = Errors::between(&probes, &reference).lum_smape;
        assert!((objective.error(sum) - expected).abs() < 1e-6 * expected, "{} vs {expected}", objective.error(sum));
    }

    #[test]
    fn lumiprobes_metric_is_its_published_ratio() {
        // 10 % brighter everywhere: every YCoCg channel scales by 1.1, so each ratio is 0.1 / 2.1.
        let colour = Vec3::new(1.0, 0.5, 0.0);
        let objective = Objective::new(Metric::LumiProbes, &[uniform(colour * 1.1)], &[Vec3::ZERO], &[uniform(colour)]);
        let loss = objective.loss(0, &only(0));
        assert!((loss - 0.1 / 2.1).abs() < 1e-6, "{loss}");
        assert!((objective.error(loss) - 100.0 * 0.1 / 2.1 / 3.0).abs() < 1e-4);
        assert_eq!(lumiprobes_directions().len(), 26);
    }
}
