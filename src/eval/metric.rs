//! The error metric: how far a probe set's interpolated light is from the traced reference.
//!
//! At every evaluation point (EP), irradiance is reconstructed for [`NORMALS`] (the 6 axes and the
//! 8 cube diagonals) from the estimate and from the reference SH, and converted to YCoCg
//! (Y = R/4 + G/2 + B/4). Luminance and chroma are reported apart, each as:
//!
//! - **SMAPE**, symmetric mean absolute percentage error as a fraction in [0, 2]:
//!   mean of `2|a − b| / (|a| + |b|)` over EPs × normals (a pair that is black in both counts 0).
//!   For chroma the numerator is the (Co, Cg) distance and the denominator the luminance sum,
//!   because chroma alone is near zero under neutral light and would make the ratio noise;
//! - **relative RMSE**: `sqrt(Σ (a − b)²) / sqrt(Σ b²)` over EPs × normals, chroma again relative
//!   to the reference luminance.
//!
//! The per-EP sums ([`EpError`]) are additive, so a search that changes a few EPs at a time can
//! update the totals without recomputing the rest.

use crate::sh::{rgb_to_ycocg, Sh9Rgb};
use glam::Vec3;
use serde::Serialize;

const D: f32 = 0.577_350_26;

/// The directions in which irradiance is compared.
pub const NORMALS: [Vec3; 14] = [
    Vec3::X,
    Vec3::NEG_X,
    Vec3::Y,
    Vec3::NEG_Y,
    Vec3::Z,
    Vec3::NEG_Z,
    Vec3::new(D, D, D),
    Vec3::new(D, D, -D),
    Vec3::new(D, -D, D),
    Vec3::new(D, -D, -D),
    Vec3::new(-D, D, D),
    Vec3::new(-D, D, -D),
    Vec3::new(-D, -D, D),
    Vec3::new(-D, -D, -D),
];

/// One EP's contribution to the error, summed over the normals.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct EpError {
    pub lum_smape: f64,
    pub lum_sq_err: f64,
    pub lum_sq_ref: f64,
    pub chroma_smape: f64,
    pub chroma_sq_err: f64,
}

impl EpError {
    pub fn between(estimate: &Sh9Rgb, reference: &Sh9Rgb) -> EpError {
        let mut e = EpError::default();
        for n in NORMALS {
            let a = rgb_to_ycocg(estimate.irradiance(n)).as_dvec3();
            let b = rgb_to_ycocg(reference.irradiance(n)).as_dvec3();
            let lum_diff = (a.x - b.x).abs();
            let lum_sum = a.x.abs() + b.x.abs();
            let chroma_diff = ((a.y - b.y).powi(2) + (a.z - b.z).powi(2)).sqrt();
            e.lum_smape += smape(a.x, b.x);
            if lum_sum > 0.0 {
                e.chroma_smape += 2.0 * chroma_diff / lum_sum;
            }
            e.lum_sq_err += lum_diff * lum_diff;
            e.lum_sq_ref += b.x * b.x;
            e.chroma_sq_err += chroma_diff * chroma_diff;
        }
        e
    }

    /// Its luminance SMAPE, the mean over the [`NORMALS`].
    pub fn mean_lum_smape(&self) -> f64 {
        self.lum_smape / NORMALS.len() as f64
    }

    pub fn add(&mut self, other: &EpError) {
        self.lum_smape += other.lum_smape;
        self.lum_sq_err += other.lum_sq_err;
        self.lum_sq_ref += other.lum_sq_ref;
        self.chroma_smape += other.chroma_smape;
        self.chroma_sq_err += other.chroma_sq_err;
    }

    pub fn sub(&mut self, other: &EpError) {
        self.lum_smape -= other.lum_smape;
        self.lum_sq_err -= other.lum_sq_err;
        self.lum_sq_ref -= other.lum_sq_ref;
        self.chroma_smape -= other.chroma_smape;
        self.chroma_sq_err -= other.chroma_sq_err;
    }
}

/// One SMAPE term, `2|a − b| / (|a| + |b|)`, in [0, 2]; 0 when both are 0.
pub fn smape(a: f64, b: f64) -> f64 {
    let sum = a.abs() + b.abs();
    if sum > 0.0 { 2.0 * (a - b).abs() / sum } else { 0.0 }
}

/// The aggregate error over a set of EPs.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Errors {
    pub lum_smape: f64,
    pub lum_rel_rmse: f64,
    pub chroma_smape: f64,
    pub chroma_rel_rmse: f64,
}

impl Errors {
    /// From the sum of `n_eps` per-EP errors. A black reference gives relative errors of 0 when the
    /// estimate is black too, and infinity otherwise (never NaN).
    pub fn from_sum(sum: &EpError, n_eps: usize) -> Errors {
        let samples = (n_eps * NORMALS.len()).max(1) as f64;
        let relative = |err: f64| match (err > 0.0, sum.lum_sq_ref > 0.0) {
            (false, _) => 0.0,
            (true, true) => (err / sum.lum_sq_ref).sqrt(),
            (true, false) => f64::INFINITY,
        };
        Errors {
            lum_smape: sum.lum_smape / samples,
            lum_rel_rmse: relative(sum.lum_sq_err),
            chroma_smape: sum.chroma_smape / samples,
            chroma_rel_rmse: relative(sum.chroma_sq_err),
        }
    }

    /// Compares two equally long lists of SH, EP by EP.
    pub fn between(estimate: &[Sh9Rgb], reference: &[Sh9Rgb]) -> Errors {
        assert_eq!(estimate.len(), reference.len(), "one estimate per reference");
        Errors::of(estimate.iter().zip(reference).map(|(a, b)| EpError::between(a, b)))
    }

    /// The errors of these EPs together, summed in the order given.
    pub fn of(eps: impl IntoIterator<Item = impl std::borrow::Borrow<EpError>>) -> Errors {
        let (mut sum, mut n) = (EpError::default(), 0);
        for e in eps {
            sum.add(e.borrow());
            n += 1;
        }
        Errors::from_sum(&sum, n)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn uniform(rgb: Vec3) -> Sh9Rgb {
        // A constant radiance L has c0 = 2√π·L.
        let mut sh = Sh9Rgb::ZERO;
        sh.coeffs[0] = rgb * 3.544_907_7;
        sh
    }

    #[test]
    fn identical_light_has_zero_error() {
        let a = [uniform(Vec3::new(1.0, 0.5, 0.2)), uniform(Vec3::ONE)];
        assert_eq!(Errors::between(&a, &a), Errors::default());
    }

    #[test]
    fn a_uniform_luminance_offset_gives_the_textbook_numbers() {
        // 10 % brighter grey everywhere: SMAPE = 2·0.1/2.1, relative RMSE = 0.1.
        let e = Errors::between(&[uniform(Vec3::splat(1.1))], &[uniform(Vec3::ONE)]);
        assert!((e.lum_smape - 0.2 / 2.1).abs() < 1e-6, "{e:?}");
        assert!((e.lum_rel_rmse - 0.1).abs() < 1e-6, "{e:?}");
        assert!(e.chroma_smape.abs() < 1e-6 && e.chroma_rel_rmse.abs() < 1e-6, "grey stays grey: {e:?}");
    }

    #[test]
    fn a_hue_shift_shows_in_chroma_not_luminance() {
        // Same Y (R/4 + G/2 + B/4), different colour.
        let e = Errors::between(&[uniform(Vec3::new(2.0, 0.5, 0.0))], &[uniform(Vec3::new(0.0, 0.5, 2.0))]);
        assert!(e.lum_smape < 1e-6, "{e:?}");
        assert!(e.chroma_smape > 1.0, "{e:?}");
    }

    #[test]
    fn black_is_handled_without_nan() {
        let black = [Sh9Rgb::ZERO];
        assert_eq!(Errors::between(&black, &black), Errors::default());
        let e = Errors::between(&[uniform(Vec3::ONE)], &black);
        assert_eq!(e.lum_smape, 2.0);
        assert!(e.lum_rel_rmse.is_infinite());
    }

    #[test]
    fn per_ep_sums_are_additive() {
        let (a, b) = (uniform(Vec3::new(1.0, 0.4, 0.1)), uniform(Vec3::new(0.3, 0.9, 1.2)));
        let mut sum = EpError::between(&a, &b);
        sum.add(&EpError::between(&b, &b));
        assert_eq!(Errors::from_sum(&sum, 2), Errors::between(&[a, b], &[b, b]));
        sum.sub(&EpError::between(&b, &b));
        assert_eq!(Errors::from_sum(&sum, 1), Errors::between(&[a], &[b]));
    }
}
