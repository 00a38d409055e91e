//! Real L2 spherical harmonics (SH) of the incoming radiance at a probe.
//!
//! # Basis
//! Nine real, orthonormal functions of a unit direction ω = (x, y, z):
//! ∫ Y_i(ω) Y_j(ω) dω = δ_ij over the whole sphere. All constants are positive
//! (no Condon–Shortley phase), and coefficients are stored in this order:
//!
//! | index | l | m  | Y(x, y, z)                       |
//! |------:|--:|---:|----------------------------------|
//! | 0     | 0 |  0 | 1/(2√π)       ≈ 0.282095         |
//! | 1     | 1 | −1 | √(3/4π)       ≈ 0.488603 · y     |
//! | 2     | 1 |  0 | √(3/4π)       ≈ 0.488603 · z     |
//! | 3     | 1 |  1 | √(3/4π)       ≈ 0.488603 · x     |
//! | 4     | 2 | −2 | √(15/4π)      ≈ 1.092548 · xy    |
//! | 5     | 2 | −1 | √(15/4π)      ≈ 1.092548 · yz    |
//! | 6     | 2 |  0 | √(5/16π)      ≈ 0.315392 · (3z² − 1) |
//! | 7     | 2 |  1 | √(15/4π)      ≈ 1.092548 · xz    |
//! | 8     | 2 |  2 | √(15/16π)     ≈ 0.546274 · (x² − y²) |
//!
//! Code uses the closed forms to full f64 precision.
//!
//! # What the coefficients mean
//! A probe's coefficients are c_i = ∫ L(ω) Y_i(ω) dω, where L(ω) is the
//! **radiance** arriving at the probe from direction ω (ω points from the probe
//! towards where the light comes from), in the scene's world axes. They are not
//! irradiance and not pre-convolved with a cosine lobe: [`Sh9Rgb::irradiance`]
//! applies that convolution on evaluation, and [`Sh9Rgb::radiance`] reconstructs
//! L itself. Deringing ([`Sh9Rgb::windowed`]) keeps this meaning: the result is
//! the radiance of a smoothed environment.
//!
//! # Storage and layout
//! Coefficients are stored as f32 RGB triples; [`Sh9Rgb::to_array`] flattens them
//! coefficient-major, `[c0.r, c0.g, c0.b, c1.r, c1.g, c1.b, …, c8.b]`, so float
//! `3 * i + channel` is channel `channel` of coefficient `i`. All sums
//! (projection, evaluation, interpolation) run in f64 in a fixed order, so equal
//! inputs in equal order give bit-identical coefficients.

use std::array;
use std::f64::consts::PI;
use std::ops::{Add, Mul, Sub};

use glam::{DVec3, Vec3};

/// Number of coefficients per colour channel in L2 SH.
pub const SH_COEFFICIENT_COUNT: usize = 9;

/// Identifies this basis in output files: the coefficient order (by the
/// polynomial each basis function is proportional to), the normalisation, the
/// sign convention, what is stored, and the flattened layout of [`Sh9Rgb::to_array`].
pub const SH_BASIS_DESCRIPTION: &str = "real_orthonormal_l2;order=1,y,z,x,xy,yz,3z2-1,xz,x2-y2;\
     no_condon_shortley;quantity=radiance;layout=coefficient_major_rgb";

/// The name of each coefficient, `l{band}m{order}`, in storage order.
pub const SH_COEFFICIENT_NAMES: [&str; SH_COEFFICIENT_COUNT] = [
    "l0m0", "l1m-1", "l1m0", "l1m1", "l2m-2", "l2m-1", "l2m0", "l2m1", "l2m2",
];

/// Ramamoorthi & Hanrahan's (2001) SH coefficients of the clamped cosine lobe,
/// per band l = 0, 1, 2: Â_l = π, 2π/3, π/4. Scaling band l of a radiance by Â_l
/// convolves it with max(0, n·ω), which turns radiance into irradiance E(n).
pub const IRRADIANCE_BAND_FACTORS: [f64; 3] = [PI, 2.0 * PI / 3.0, PI / 4.0];

/// The safety margin of [`Sh9Rgb::dering_irradiance`]: the window it picks keeps
/// irradiance at least this fraction of the mean irradiance on every direction,
/// so rounding the windowed coefficients to f32 cannot push the minimum below 0.
pub const DERING_IRRADIANCE_FLOOR: f64 = 1e-4;

/// 1/(2√π).
const Y00: f64 = 0.282_094_791_773_878_14;
/// √(3/4π).
const Y1: f64 = 0.488_602_511_902_919_9;
/// √(15/4π), for xy, yz and xz.
const Y2_PRODUCT: f64 = 1.092_548_430_592_079_2;
/// √(5/16π), for 3z² − 1.
const Y2_ZONAL: f64 = 0.315_391_565_252_520_05;
/// √(15/16π), for x² − y².
const Y2_SECTORAL: f64 = 0.546_274_215_296_039_6;

/// The band l of each coefficient, in storage order.
const BAND_OF_COEFFICIENT: [usize; SH_COEFFICIENT_COUNT] = [0, 1, 1, 1, 2, 2, 2, 2, 2];

/// The nine basis functions at the unit direction `dir`, in storage order.
pub fn basis(dir: Vec3) -> [f32; SH_COEFFICIENT_COUNT] {
    basis_f64(dir.as_dvec3()).map(|y| y as f32)
}

/// [`basis`] in f64, for accumulation. `dir` must be unit length; it is not
/// renormalised (the 3z² − 1 form assumes x² + y² + z² = 1).
pub fn basis_f64(dir: DVec3) -> [f64; SH_COEFFICIENT_COUNT] {
    let DVec3 { x, y, z } = dir;
    [
        Y00,
        Y1 * y,
        Y1 * z,
        Y1 * x,
        Y2_PRODUCT * x * y,
        Y2_PRODUCT * y * z,
        Y2_ZONAL * (3.0 * z * z - 1.0),
        Y2_PRODUCT * x * z,
        Y2_SECTORAL * (x * x - y * y),
    ]
}

/// Rec. 709 / sRGB luminance of a linear RGB colour.
pub fn luminance(rgb: Vec3) -> f32 {
    rgb.dot(Vec3::new(0.2126, 0.7152, 0.0722))
}

/// Linear RGB to YCoCg: Y = R/4 + G/2 + B/4, Co = R/2 − B/2,
/// Cg = −R/4 + G/2 − B/4, returned as (Y, Co, Cg). Being linear, it may also be
/// applied to each SH coefficient of a colour.
pub fn rgb_to_ycocg(rgb: Vec3) -> Vec3 {
    Vec3::new(
        0.25 * rgb.x + 0.5 * rgb.y + 0.25 * rgb.z,
        0.5 * rgb.x - 0.5 * rgb.z,
        -0.25 * rgb.x + 0.5 * rgb.y - 0.25 * rgb.z,
    )
}

/// The inverse of [`rgb_to_ycocg`]: R = Y + Co − Cg, G = Y + Cg, B = Y − Co − Cg.
pub fn ycocg_to_rgb(ycocg: Vec3) -> Vec3 {
    let Vec3 { x: y, y: co, z: cg } = ycocg;
    Vec3::new(y + co - cg, y + cg, y - co - cg)
}

/// L2 SH coefficients of RGB radiance: the per-probe payload.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Sh9Rgb {
    /// Coefficient `i` of each channel, in the module's storage order.
    pub coeffs: [Vec3; SH_COEFFICIENT_COUNT],
}

impl Sh9Rgb {
    /// All coefficients zero: no incoming light.
    pub const ZERO: Self = Self {
        coeffs: [Vec3::ZERO; SH_COEFFICIENT_COUNT],
    };

    /// The exact projection of a delta (directional or punctual) light arriving
    /// from the unit direction `dir` with irradiance `irradiance` on a surface
    /// facing it: radiance E·δ(ω − dir) projects to E·Y_i(dir).
    pub fn from_delta(dir: Vec3, irradiance: Vec3) -> Self {
        let mut accumulator = ShAccumulator::new();
        accumulator.add_delta(dir, irradiance.as_dvec3());
        accumulator.finish()
    }

    /// The coefficients flattened coefficient-major: `[c0.r, c0.g, c0.b, c1.r, …]`.
    pub fn to_array(&self) -> [f32; 3 * SH_COEFFICIENT_COUNT] {
        array::from_fn(|k| self.coeffs[k / 3][k % 3])
    }

    /// The inverse of [`to_array`](Self::to_array).
    pub fn from_array(values: [f32; 3 * SH_COEFFICIENT_COUNT]) -> Self {
        Self {
            coeffs: array::from_fn(|i| Vec3::from_slice(&values[3 * i..3 * i + 3])),
        }
    }

    /// The reconstructed radiance arriving from the unit direction `dir`.
    pub fn radiance(&self, dir: Vec3) -> Vec3 {
        self.evaluate(dir, [1.0; 3]).as_vec3()
    }

    /// The irradiance on a surface with unit normal `normal`, ∫ L(ω) max(0, n·ω) dω,
    /// by Ramamoorthi–Hanrahan convolution ([`IRRADIANCE_BAND_FACTORS`]). It can
    /// dip below zero behind strong, concentrated light; see
    /// [`dering_irradiance`](Self::dering_irradiance).
    pub fn irradiance(&self, normal: Vec3) -> Vec3 {
        self.evaluate(normal, IRRADIANCE_BAND_FACTORS).as_vec3()
    }

    /// Σ_i band_factors[l(i)] · c_i · Y_i(dir), in f64.
    fn evaluate(&self, dir: Vec3, band_factors: [f64; 3]) -> DVec3 {
        let basis = basis_f64(dir.as_dvec3());
        (0..SH_COEFFICIENT_COUNT).fold(DVec3::ZERO, |sum, i| {
            sum + self.coeffs[i].as_dvec3() * (basis[i] * band_factors[BAND_OF_COEFFICIENT[i]])
        })
    }

    /// The coefficients with band l scaled by the spherical heat-kernel
    /// (Gaussian) window h_l = exp(−t·l(l+1)), i.e. h = (1, e^(−2t), e^(−6t)).
    ///
    /// The Laplacian scales band l by −l(l+1), so this is the radiance diffused
    /// over the sphere for time t: the standard isotropic Gaussian smoothing of
    /// SH data (e.g. Chung et al. 2007, "Weighted Fourier Series Representation
    /// and Its Application to Quantifying the Amount of Gray Matter", IEEE TMI).
    /// `strength` t ≥ 0; t = 0 leaves the coefficients unchanged, and larger t
    /// trades contrast for less ringing. The mean (band 0) never changes.
    ///
    /// Why this window: the heat kernel is positive, so irradiance that is
    /// non-negative at some t stays so for every larger t, and by the maximum
    /// principle its peak never rises. It also gives up the least peak
    /// irradiance of the windows compared when deringing a directional light:
    /// 20.6%, against 45% for Sloan's 1/(1 + λl²(l+1)²), 53% for Hann and 66%
    /// for Lanczos.
    pub fn windowed(&self, strength: f64) -> Self {
        debug_assert!(strength >= 0.0, "window strength must be non-negative");
        let window = heat_kernel_window(strength);
        Self {
            coeffs: array::from_fn(|i| {
                (self.coeffs[i].as_dvec3() * window[BAND_OF_COEFFICIENT[i]]).as_vec3()
            }),
        }
    }

    /// The weakest [`windowed`](Self::windowed) version of these coefficients
    /// whose irradiance is non-negative — at least [`DERING_IRRADIANCE_FLOOR`] ×
    /// the mean irradiance, per channel — at every unit normal in `normals`
    /// (e.g. `fibonacci_sphere(4096)`).
    ///
    /// The search is exact over `normals`, with no assumption that irradiance
    /// rises monotonically with the strength (it need not): writing s = e^(−2t),
    /// irradiance at one normal is the cubic mean + band₁·s + band₂·s³, whose
    /// negative set in s is found from its roots, and the answer is the largest
    /// s ≤ 1 outside every normal's negative set. Between the normals the
    /// windowed irradiance could still dip below zero (by ~1e-3 of its peak
    /// for a few lights and 1024 normals), so the exact minimum of each
    /// channel over the whole sphere ([`Sh9Rgb::darkest_normals`]) joins the
    /// normals, and the search repeats, until no channel is below half the
    /// floor anywhere. Returns `None` when no strength works: when a channel's
    /// mean radiance is negative, or zero while its higher bands are not.
    ///
    /// For a single directional light the minimal strength is t ≈ 0.0931
    /// (h = 1, 0.830, 0.572), costing 20.6% of the peak irradiance (see
    /// [`Deringing::peak_irradiance_loss`]). Cost is linear in `normals.len()`:
    /// about 0.3 ms for 1024 normals, which already pin t to 1e-4.
    pub fn dering_irradiance(&self, normals: &[Vec3]) -> Option<Deringing> {
        let mut negative_intervals = Vec::new();
        self.add_negative_intervals(normals, &mut negative_intervals);
        let mean = self.coeffs[0].as_dvec3() * (Y00 * IRRADIANCE_BAND_FACTORS[0]);
        let mut strength;
        let mut sh;
        let mut refinements = 0;
        loop {
            let band1_factor = largest_outside(negative_intervals.clone())?;
            // t = −ln(s)/2, written so that s = 1 gives +0.
            strength = 0.5 * (1.0 / band1_factor).ln();
            sh = self.windowed(strength);
            let below: Vec<Vec3> = (0..3)
                .zip(sh.darkest_normals())
                .filter(|&(channel, n)| f64::from(sh.irradiance(n)[channel]) < 0.5 * DERING_IRRADIANCE_FLOOR * mean[channel].max(0.0))
                .map(|(_, n)| n)
                .collect();
            // Each round adds the worst points, so the strength only grows.
            if below.is_empty() || refinements == MAX_DERING_REFINEMENTS {
                break;
            }
            self.add_negative_intervals(&below, &mut negative_intervals);
            refinements += 1;
        }
        let peak_luminance = |sh: &Self| {
            normals
                .iter()
                .map(|&n| luminance(sh.irradiance(n)))
                .fold(f32::NEG_INFINITY, f32::max)
        };
        let (peak_before, peak_after) = (peak_luminance(self), peak_luminance(&sh));
        let peak_irradiance_loss = if peak_before > 0.0 {
            1.0 - f64::from(peak_after) / f64::from(peak_before)
        } else {
            0.0
        };
        Some(Deringing {
            strength,
            sh,
            peak_irradiance_loss,
        })
    }

    /// For each of [`dering_irradiance`](Self::dering_irradiance)'s normals, the
    /// intervals of s where its irradiance (less the floor) would be negative.
    fn add_negative_intervals(&self, normals: &[Vec3], intervals: &mut Vec<(f64, f64)>) {
        for &normal in normals {
            let basis = basis_f64(normal.as_dvec3());
            let mut band_irradiance = [DVec3::ZERO; 3];
            for i in 0..SH_COEFFICIENT_COUNT {
                let band = BAND_OF_COEFFICIENT[i];
                band_irradiance[band] +=
                    self.coeffs[i].as_dvec3() * (basis[i] * IRRADIANCE_BAND_FACTORS[band]);
            }
            for channel in 0..3 {
                let [mean, band1, band2] = band_irradiance.map(|e| e[channel]);
                let slack = mean - DERING_IRRADIANCE_FLOOR * mean.max(0.0);
                intervals.extend(negative_intervals_of_window_cubic(slack, band1, band2));
            }
        }
    }

    /// Where each channel's irradiance is smallest over the whole sphere.
    ///
    /// L2 irradiance is a quadratic in the normal: E(n) = e₀ + g·n + nᵀQn on
    /// |n| = 1, with Q symmetric and traceless (band 2; its 3z² − 1 is
    /// 2z² − x² − y² on the sphere). Its minimum is a trust-region problem with
    /// an exact solution: in Q's eigenbasis (eigenvalues μ₁ ≤ μ₂ ≤ μ₃, g
    /// becoming a), n_i = −a_i / (2(μ_i − λ)) for the λ ≤ μ₁ that makes |n| = 1.
    pub fn darkest_normals(&self) -> [Vec3; 3] {
        array::from_fn(|channel| {
            let c: [f64; SH_COEFFICIENT_COUNT] = array::from_fn(|i| f64::from(self.coeffs[i][channel]));
            let [_, a1, a2] = IRRADIANCE_BAND_FACTORS;
            // (x, y, z) order; the coefficients are stored y, z, x for band 1.
            let g = DVec3::new(c[3], c[1], c[2]) * (a1 * Y1);
            let (product, zonal, sectoral) = (0.5 * a2 * Y2_PRODUCT, a2 * Y2_ZONAL, a2 * Y2_SECTORAL);
            let q = [
                [-zonal * c[6] + sectoral * c[8], product * c[4], product * c[7]],
                [product * c[4], -zonal * c[6] - sectoral * c[8], product * c[5]],
                [product * c[7], product * c[5], 2.0 * zonal * c[6]],
            ];
            sphere_minimum(g, q).as_vec3()
        })
    }

    /// `self` at `t = 0`, `other` at `t = 1`, linear in between.
    pub fn lerp(&self, other: &Self, t: f32) -> Self {
        Self::weighted_sum([(self, 1.0 - t), (other, t)])
    }

    /// Σ weight · sh, summed in f64 in iteration order: barycentric
    /// (tetrahedral) or trilinear interpolation when the weights sum to one.
    pub fn weighted_sum<'a>(terms: impl IntoIterator<Item = (&'a Sh9Rgb, f32)>) -> Self {
        let mut sums = [DVec3::ZERO; SH_COEFFICIENT_COUNT];
        for (sh, weight) in terms {
            for (sum, coeff) in sums.iter_mut().zip(&sh.coeffs) {
                *sum += coeff.as_dvec3() * f64::from(weight);
            }
        }
        Self {
            coeffs: sums.map(DVec3::as_vec3),
        }
    }
}

impl Add for Sh9Rgb {
    type Output = Self;

    fn add(self, rhs: Self) -> Self {
        Self {
            coeffs: array::from_fn(|i| self.coeffs[i] + rhs.coeffs[i]),
        }
    }
}

impl Sub for Sh9Rgb {
    type Output = Self;

    fn sub(self, rhs: Self) -> Self {
        Self {
            coeffs: array::from_fn(|i| self.coeffs[i] - rhs.coeffs[i]),
        }
    }
}

impl Mul<f32> for Sh9Rgb {
    type Output = Self;

    fn mul(self, scale: f32) -> Self {
        Self {
            coeffs: self.coeffs.map(|c| c * scale),
        }
    }
}

/// The result of [`Sh9Rgb::dering_irradiance`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Deringing {
    /// The window strength t of [`Sh9Rgb::windowed`] that was applied; 0 when
    /// the irradiance was already non-negative.
    pub strength: f64,
    /// The windowed coefficients (still radiance).
    pub sh: Sh9Rgb,
    /// The contrast given up: 1 − peak_after / peak_before, where the peaks are
    /// the largest irradiance luminance over the normals before and after
    /// windowing. In [0, 1); 0 when nothing changed or nothing was lit.
    pub peak_irradiance_loss: f64,
}

/// How many times [`Sh9Rgb::dering_irradiance`] adds the sphere's darkest
/// normals and searches again (one round settles it in practice).
const MAX_DERING_REFINEMENTS: usize = 16;

/// The unit n minimising g·n + nᵀQn (Q symmetric), as [`Sh9Rgb::darkest_normals`] describes.
fn sphere_minimum(g: DVec3, q: [[f64; 3]; 3]) -> DVec3 {
    let (mu, v) = symmetric_eigen(q);
    let a = [v[0].dot(g), v[1].dot(g), v[2].dot(g)];
    let n_of = |lambda: f64| -> [f64; 3] { array::from_fn(|i| if mu[i] > lambda { -a[i] / (2.0 * (mu[i] - lambda)) } else { 0.0 }) };
    let norm2 = |n: [f64; 3]| n.iter().map(|x| x * x).sum::<f64>();
    // |n(λ)| grows from 0 (λ → −∞) to ∞ (λ → μ₁, unless a₁ = 0): bisect for 1.
    let (mut lo, mut hi) = (mu[0] - g.length() - 1.0, mu[0]);
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if mid <= lo || mid >= hi {
            break;
        }
        if norm2(n_of(mid)) < 1.0 { lo = mid } else { hi = mid }
    }
    let mut n = n_of(lo);
    // The "hard case": with a₁ = 0 the length stays below 1 up to μ₁; the rest lies along v₁.
    n[0] += (1.0 - norm2(n)).max(0.0).sqrt().copysign(-a[0]);
    (v[0] * n[0] + v[1] * n[1] + v[2] * n[2]).normalize_or(v[0])
}

/// Eigenvalues (ascending) and unit eigenvectors of a symmetric 3×3 matrix, by cyclic Jacobi
/// rotations.
fn symmetric_eigen(mut m: [[f64; 3]; 3]) -> ([f64; 3], [DVec3; 3]) {
    let mut v = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    for _ in 0..64 {
        let off = m[0][1].abs() + m[0][2].abs() + m[1][2].abs();
        if off <= 1e-300 || off <= f64::EPSILON * 1e-3 * (m[0][0].abs() + m[1][1].abs() + m[2][2].abs()) {
            break;
        }
        for (p, r) in [(0, 1), (0, 2), (1, 2)] {
            if m[p][r] == 0.0 {
                continue;
            }
            // The rotation in the (p, r) plane that zeroes m[p][r] (the smaller angle).
            let theta = 0.5 * (m[r][r] - m[p][p]) / m[p][r];
            let sign = if theta >= 0.0 { 1.0 } else { -1.0 };
            let t = sign / (theta.abs() + (theta * theta + 1.0).sqrt());
            let (c, s) = (1.0 / (t * t + 1.0).sqrt(), t / (t * t + 1.0).sqrt());
            // m ← Jᵀ·m·J and v ← v·J, J the rotation.
            let rotate_columns = |a: &mut [[f64; 3]; 3]| {
                for row in a.iter_mut() {
                    let (x, y) = (row[p], row[r]);
                    row[p] = c * x - s * y;
                    row[r] = s * x + c * y;
                }
            };
            rotate_columns(&mut m);
            rotate_columns(&mut v);
            let (row_p, row_r) = (m[p], m[r]);
            m[p] = array::from_fn(|k| c * row_p[k] - s * row_r[k]);
            m[r] = array::from_fn(|k| s * row_p[k] + c * row_r[k]);
        }
    }
    let mut order = [0, 1, 2];
    order.sort_by(|&i, &j| m[i][i].total_cmp(&m[j][j]));
    (order.map(|i| m[i][i]), order.map(|i| DVec3::new(v[0][i], v[1][i], v[2][i])))
}

/// The window factors of [`Sh9Rgb::windowed`] for bands 0, 1, 2.
fn heat_kernel_window(strength: f64) -> [f64; 3] {
    array::from_fn(|band| (-strength * (band * (band + 1)) as f64).exp())
}

/// The open intervals of s ∈ (0, 1] on which p(s) = c0 + c1·s + c3·s³ < 0 (at
/// most two). An interval that includes s = 1 ends at +∞, so that 1 itself
/// counts as inside it.
fn negative_intervals_of_window_cubic(
    c0: f64,
    c1: f64,
    c3: f64,
) -> impl Iterator<Item = (f64, f64)> {
    let p = move |s: f64| c0 + s * (c1 + s * s * c3);
    let dp = move |s: f64| c1 + 3.0 * c3 * s * s;
    // p′(s) = c1 + 3·c3·s² vanishes at most once for s > 0, so p is monotone on
    // either side of that point and changes sign at most once on each.
    let critical = (-c1 / (3.0 * c3)).sqrt(); // NaN or ∞ when there is none
    let split = if critical > 0.0 && critical < 1.0 {
        critical
    } else {
        1.0
    };
    let mut sign_breaks = [0.0, 1.0, 1.0, 1.0];
    let mut root_count = 0;
    for (lo, hi) in [(0.0, split), (split, 1.0)] {
        if (p(lo) < 0.0) != (p(hi) < 0.0) {
            root_count += 1;
            sign_breaks[root_count] = find_sign_change(p, dp, lo, hi);
        }
    }
    let negative_at_one = p(1.0) < 0.0;
    // Between consecutive sign breaks the sign is constant, so the midpoint tells it.
    (0..=root_count)
        .map(move |k| (sign_breaks[k], sign_breaks[k + 1]))
        .filter(move |&(lo, hi)| p(0.5 * (lo + hi)) < 0.0)
        .map(move |(lo, hi)| {
            (
                lo,
                if hi == 1.0 && negative_at_one {
                    f64::INFINITY
                } else {
                    hi
                },
            )
        })
}

/// Where `p` changes sign in [lo, hi], given that it does so exactly once:
/// Newton steps on `p` with derivative `dp`, falling back to bisection whenever
/// a step would leave the shrinking bracket, so it always converges.
fn find_sign_change(
    p: impl Fn(f64) -> f64,
    dp: impl Fn(f64) -> f64,
    mut lo: f64,
    mut hi: f64,
) -> f64 {
    let negative_at_lo = p(lo) < 0.0;
    let mut s = 0.5 * (lo + hi);
    for _ in 0..100 {
        let value = p(s);
        if (value < 0.0) == negative_at_lo {
            lo = s;
        } else {
            hi = s;
        }
        let newton = s - value / dp(s);
        let next = if newton > lo && newton < hi {
            newton
        } else {
            0.5 * (lo + hi)
        };
        if (next - s).abs() <= 1e-15 {
            return next;
        }
        s = next;
    }
    s
}

/// The largest s ∈ (0, 1] in none of the open `intervals`, or `None` if every
/// such s is covered.
fn largest_outside(mut intervals: Vec<(f64, f64)>) -> Option<f64> {
    intervals.sort_unstable_by(|x, y| y.1.total_cmp(&x.1));
    let mut candidate = 1.0_f64;
    for (lo, hi) in intervals {
        if hi <= candidate {
            // Sorted by upper end, so no later interval reaches up over the candidate.
            break;
        }
        candidate = candidate.min(lo);
    }
    (candidate > 0.0).then_some(candidate)
}

/// Projects sampled radiance onto the basis, in f64.
///
/// Monte-Carlo samples ([`add_sample`](Self::add_sample)) and delta lights
/// ([`add_delta`](Self::add_delta)) may be mixed. Sums run in call order, so
/// the same calls in the same order give bit-identical results; to parallelise,
/// accumulate fixed chunks separately and [`merge`](Self::merge) them in a fixed order.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ShAccumulator {
    /// Σ w·L(ω)·Y_i(ω) over the Monte-Carlo samples.
    weighted_sums: [DVec3; SH_COEFFICIENT_COUNT],
    /// Σ w over the Monte-Carlo samples.
    weight_sum: f64,
    /// Σ E·Y_i(ω) over the delta lights: already exact coefficients.
    delta_coeffs: [DVec3; SH_COEFFICIENT_COUNT],
}

impl ShAccumulator {
    /// An accumulator with nothing in it.
    pub fn new() -> Self {
        Self::default()
    }

    /// Records radiance `radiance` arriving from the unit direction `dir`, with
    /// relative weight `weight` ≥ 0: 1 for uniformly distributed directions
    /// (e.g. a rotated [`fibonacci_sphere`](crate::sampling::fibonacci_sphere)),
    /// or anything proportional to 1/pdf for other distributions.
    pub fn add_sample(&mut self, dir: Vec3, radiance: DVec3, weight: f64) {
        let basis = basis_f64(dir.as_dvec3());
        let weighted_radiance = radiance * weight;
        for (sum, y) in self.weighted_sums.iter_mut().zip(basis) {
            *sum += weighted_radiance * y;
        }
        self.weight_sum += weight;
    }

    /// Records a delta light arriving from the unit direction `dir` whose
    /// irradiance on a surface facing it is `irradiance`; it contributes its
    /// exact coefficients E·Y_i(dir), independent of the samples.
    pub fn add_delta(&mut self, dir: Vec3, irradiance: DVec3) {
        let basis = basis_f64(dir.as_dvec3());
        for (coeff, y) in self.delta_coeffs.iter_mut().zip(basis) {
            *coeff += irradiance * y;
        }
    }

    /// Adds everything `other` recorded: up to rounding, as if its calls had
    /// followed ours.
    pub fn merge(&mut self, other: &Self) {
        for i in 0..SH_COEFFICIENT_COUNT {
            self.weighted_sums[i] += other.weighted_sums[i];
            self.delta_coeffs[i] += other.delta_coeffs[i];
        }
        self.weight_sum += other.weight_sum;
    }

    /// The projected coefficients: the self-normalised Monte-Carlo estimate
    /// 4π · Σ w·L·Y / Σ w (which is 4π/N · Σ L·Y for N unit-weight samples) plus
    /// the delta lights. With no sample weight recorded, only the delta lights.
    pub fn finish(&self) -> Sh9Rgb {
        let sample_scale = if self.weight_sum > 0.0 {
            4.0 * PI / self.weight_sum
        } else {
            0.0
        };
        Sh9Rgb {
            coeffs: array::from_fn(|i| {
                (self.weighted_sums[i] * sample_scale + self.delta_coeffs[i]).as_vec3()
            }),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sampling::{fibonacci_sphere, probe_rotation, uniform_sphere_direction, HashRng};
    use glam::IVec3;

    /// 4π/N Σ f(ω) over a Fibonacci set: the quadrature used for exact-ish integrals.
    fn fibonacci_integral(count: usize, mut f: impl FnMut(Vec3) -> f64) -> f64 {
        let sum: f64 = fibonacci_sphere(count).into_iter().map(&mut f).sum();
        4.0 * PI * sum / count as f64
    }

    /// Monte-Carlo projection of `radiance` from `count` uniformly random directions.
    fn monte_carlo_projection(count: usize, radiance: impl Fn(Vec3) -> DVec3) -> Sh9Rgb {
        let mut rng = HashRng::new(IVec3::new(4, 5, 6), 1, 0);
        let mut accumulator = ShAccumulator::new();
        for _ in 0..count {
            let dir = uniform_sphere_direction(rng.next_f32(), rng.next_f32());
            accumulator.add_sample(dir, radiance(dir), 1.0);
        }
        accumulator.finish()
    }

    /// A bound of five standard deviations on each Monte-Carlo coefficient for
    /// |L| ≤ `max_radiance`: σ² ≤ (4π)² E[L²Y²]/N ≤ 4π·max²/N, as E[Y²] = 1/4π.
    fn monte_carlo_bound(count: usize, max_radiance: f64) -> f64 {
        5.0 * max_radiance * (4.0 * PI / count as f64).sqrt()
    }

    /// Legendre polynomials P_0, P_1, P_2.
    fn legendre(x: f64) -> [f64; 3] {
        [1.0, x, 0.5 * (3.0 * x * x - 1.0)]
    }

    /// The L2 approximation of max(0, cos θ) by its Legendre series,
    /// Σ_l Â_l (2l+1)/4π P_l(cos θ): what L2 irradiance of a unit delta light is.
    fn l2_clamped_cosine(cos_theta: f64) -> f64 {
        let p = legendre(cos_theta);
        (0..3)
            .map(|l| IRRADIANCE_BAND_FACTORS[l] * (2 * l + 1) as f64 / (4.0 * PI) * p[l])
            .sum()
    }

    /// A spread of unit normals: the axes plus a rotated Fibonacci set.
    fn test_normals() -> Vec<Vec3> {
        let mut normals = vec![Vec3::X, -Vec3::Y, Vec3::Z, -Vec3::Z];
        normals.extend(
            fibonacci_sphere(12)
                .into_iter()
                .map(|d| probe_rotation(IVec3::ONE, 5) * d),
        );
        normals
    }

    #[test]
    fn basis_matches_documented_constants_and_order() {
        let documented = [0.282095, 0.488603, 1.092548, 0.315392, 0.546274];
        let closed_forms = [
            1.0 / (2.0 * PI.sqrt()),
            (3.0 / (4.0 * PI)).sqrt(),
            (15.0 / (4.0 * PI)).sqrt(),
            (5.0 / (16.0 * PI)).sqrt(),
            (15.0 / (16.0 * PI)).sqrt(),
        ];
        for ((constant, closed_form), rounded) in [Y00, Y1, Y2_PRODUCT, Y2_ZONAL, Y2_SECTORAL]
            .into_iter()
            .zip(closed_forms)
            .zip(documented)
        {
            assert!((constant - closed_form).abs() < 1e-15);
            assert!((constant - rounded).abs() < 5e-7);
        }
        // Each function at a direction that isolates its polynomial.
        let s = std::f64::consts::FRAC_1_SQRT_2;
        let [x, y, z] = [DVec3::X, DVec3::Y, DVec3::Z].map(basis_f64);
        assert_eq!((y[1], z[2], x[3]), (Y1, Y1, Y1));
        assert_eq!((x[1], x[2], y[3]), (0.0, 0.0, 0.0));
        assert!((basis_f64(DVec3::new(s, s, 0.0))[4] - Y2_PRODUCT * 0.5).abs() < 1e-15);
        assert!((basis_f64(DVec3::new(0.0, s, s))[5] - Y2_PRODUCT * 0.5).abs() < 1e-15);
        assert_eq!((z[6], x[6]), (2.0 * Y2_ZONAL, -Y2_ZONAL));
        assert!((basis_f64(DVec3::new(s, 0.0, s))[7] - Y2_PRODUCT * 0.5).abs() < 1e-15);
        assert_eq!((x[8], y[8]), (Y2_SECTORAL, -Y2_SECTORAL));
        assert_eq!(basis(Vec3::Z), basis_f64(DVec3::Z).map(|v| v as f32));
    }

    #[test]
    fn basis_is_orthonormal_under_fibonacci_quadrature() {
        let points: Vec<[f64; 9]> = fibonacci_sphere(20_000)
            .into_iter()
            .map(|d| basis_f64(d.as_dvec3()))
            .collect();
        for i in 0..SH_COEFFICIENT_COUNT {
            for j in 0..SH_COEFFICIENT_COUNT {
                let gram = 4.0 * PI * points.iter().map(|y| y[i] * y[j]).sum::<f64>()
                    / points.len() as f64;
                let expected = if i == j { 1.0 } else { 0.0 };
                assert!((gram - expected).abs() < 1e-3, "⟨Y{i}, Y{j}⟩ = {gram}");
            }
        }
    }

    #[test]
    fn constant_radiance_projects_to_dc_only() {
        let sky = DVec3::new(0.5, 1.0, 2.0);
        let count = 1 << 16;
        let sh = monte_carlo_projection(count, |_| sky);
        // c0 = L·∫Y0 = L·2√π exactly, because Y0 is constant.
        let expected_dc = sky * (2.0 * PI.sqrt());
        assert!(sh.coeffs[0]
            .as_dvec3()
            .abs_diff_eq(expected_dc, 1e-5 * expected_dc.length()));
        assert!((expected_dc.x - 0.5 / Y00).abs() < 1e-12);
        let bound = monte_carlo_bound(count, sky.max_element()) as f32;
        for (i, coeff) in sh.coeffs.iter().enumerate().skip(1) {
            assert!(
                coeff.abs().max_element() < bound,
                "c{i} = {coeff}, bound {bound}"
            );
        }
    }

    #[test]
    fn uniform_sky_gives_pi_times_radiance_irradiance_for_every_normal() {
        let sky = Vec3::new(0.25, 1.0, 3.0);
        let mut accumulator = ShAccumulator::new();
        for dir in fibonacci_sphere(4096) {
            accumulator.add_sample(dir, sky.as_dvec3(), 1.0);
        }
        let sh = accumulator.finish();
        for normal in test_normals() {
            let irradiance = sh.irradiance(normal);
            assert!(
                irradiance.abs_diff_eq(sky * std::f32::consts::PI, 1e-3),
                "E({normal}) = {irradiance}"
            );
            assert!(sh.radiance(normal).abs_diff_eq(sky, 1e-3));
        }
    }

    #[test]
    fn clamped_cosine_lobe_projects_to_known_zonal_coefficients() {
        let axis = Vec3::new(1.0, 2.0, -3.0).normalize();
        let count = 1 << 18;
        let sh =
            monte_carlo_projection(count, |dir| DVec3::splat(f64::from(axis.dot(dir).max(0.0))));
        // Zonal coefficients about the axis, rotated onto it by the addition
        // theorem: c_lm = √(4π/(2l+1)) · z_l · Y_lm(axis).
        let zonal = [PI.sqrt() / 2.0, (PI / 3.0).sqrt(), (5.0 * PI).sqrt() / 8.0];
        let axis_basis = basis_f64(axis.as_dvec3());
        let bound = monte_carlo_bound(count, 1.0);
        for i in 0..SH_COEFFICIENT_COUNT {
            let l = BAND_OF_COEFFICIENT[i];
            let expected = (4.0 * PI / (2 * l + 1) as f64).sqrt() * zonal[l] * axis_basis[i];
            let error = (sh.coeffs[i].as_dvec3() - DVec3::splat(expected))
                .abs()
                .max_element();
            assert!(
                error < bound,
                "c{i}: {} vs {expected}, bound {bound}",
                sh.coeffs[i]
            );
        }
    }

    #[test]
    fn delta_light_irradiance_is_l2_clamped_cosine() {
        let light_dir = Vec3::new(-0.3, 0.8, 0.2).normalize();
        let irradiance_at_normal_incidence = Vec3::new(2.0, 1.0, 0.5);
        let sh = Sh9Rgb::from_delta(light_dir, irradiance_at_normal_incidence);
        for normal in test_normals().into_iter().chain([light_dir, -light_dir]) {
            let expected = irradiance_at_normal_incidence
                * l2_clamped_cosine(f64::from(normal.dot(light_dir))) as f32;
            let actual = sh.irradiance(normal);
            assert!(
                actual.abs_diff_eq(expected, 1e-5),
                "E({normal}) = {actual}, expected {expected}"
            );
        }
        // Facing the light, L2 overshoots the true value 1 by 1/16.
        assert!((l2_clamped_cosine(1.0) - 17.0 / 16.0).abs() < 1e-12);
    }

    #[test]
    fn irradiance_matches_numerical_convolution_of_radiance() {
        let mut rng = HashRng::new(IVec3::ZERO, 2, 0);
        let mut sh = Sh9Rgb::ZERO;
        for coeff in &mut sh.coeffs {
            *coeff = Vec3::new(rng.next_f32(), rng.next_f32(), rng.next_f32()) * 2.0 - Vec3::ONE;
        }
        for normal in test_normals() {
            let actual = sh.irradiance(normal).as_dvec3();
            let numerical = DVec3::from_array(array::from_fn(|channel| {
                fibonacci_integral(100_000, |dir| {
                    f64::from(sh.radiance(dir)[channel] * normal.dot(dir).max(0.0))
                })
            }));
            assert!(
                actual.abs_diff_eq(numerical, 1e-3),
                "E({normal}) = {actual}, numerically {numerical}"
            );
        }
    }

    #[test]
    fn unwindowed_directional_light_irradiance_rings_negative_behind() {
        let light_dir = Vec3::new(0.2, -0.5, 0.8).normalize();
        let sh = Sh9Rgb::from_delta(light_dir, Vec3::ONE);
        let (darkest_normal, darkest) = fibonacci_sphere(4096)
            .into_iter()
            .map(|n| (n, sh.irradiance(n).x))
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .unwrap();
        // Analytically the minimum is −19/480 ≈ −0.0396 at cos θ = −8/15.
        assert!(
            (darkest + 19.0 / 480.0).abs() < 1e-3,
            "minimum irradiance {darkest}"
        );
        assert!(
            darkest_normal.dot(light_dir) < -0.4,
            "minimum at cos θ = {}",
            darkest_normal.dot(light_dir)
        );
    }

    #[test]
    fn deringing_makes_directional_light_irradiance_non_negative() {
        let normals = fibonacci_sphere(4096);
        let light_dir = Vec3::new(0.2, -0.5, 0.8).normalize();
        let sh = Sh9Rgb::from_delta(light_dir, Vec3::new(3.0, 2.0, 1.0));
        let result = sh
            .dering_irradiance(&normals)
            .expect("a delta light can be deringed");

        // The continuous optimum, found independently by bisection on cos θ:
        // t = 0.0931, peak 1.0625 → 0.8438, a 20.6% loss.
        assert!(
            (result.strength - 0.0931).abs() < 1e-3,
            "strength {}",
            result.strength
        );
        assert!(
            (result.peak_irradiance_loss - 0.206).abs() < 2e-3,
            "loss {}",
            result.peak_irradiance_loss
        );
        assert_eq!(result.sh, sh.windowed(result.strength));
        for &n in &normals {
            assert!(
                result.sh.irradiance(n).min_element() >= 0.0,
                "E({n}) = {}",
                result.sh.irradiance(n)
            );
        }
        // The mean (π·c0·Y0 = E/4) is untouched.
        assert_eq!(result.sh.coeffs[0], sh.coeffs[0]);
        // It is the weakest such window: slightly less still rings.
        let weaker = sh.windowed(0.98 * result.strength);
        assert!(normals
            .iter()
            .any(|&n| weaker.irradiance(n).min_element() < 0.0));
        // On a denser set, at worst a trace of ringing remains between the normals.
        for n in fibonacci_sphere(50_000) {
            assert!(result.sh.irradiance(n).min_element() > -1e-3);
        }
    }

    /// Lights from random directions with random colours: a non-zonal field, whose ringing has
    /// isolated minima that a fixed set of normals can miss.
    fn random_lights(rng: &mut HashRng, count: usize) -> Sh9Rgb {
        (0..count).fold(Sh9Rgb::ZERO, |sh, _| {
            let dir = uniform_sphere_direction(rng.next_f32(), rng.next_f32());
            let e = 0.1 + 10.0 * rng.next_f32();
            sh + Sh9Rgb::from_delta(dir, Vec3::new(e, e * rng.next_f32(), e * rng.next_f32()))
        })
    }

    #[test]
    fn darkest_normals_are_the_minimum_over_the_sphere() {
        let dense = fibonacci_sphere(100_000);
        let mut rng = HashRng::new(IVec3::new(1, 2, 3), 4, 5);
        for case in 0..40 {
            let mut sh = random_lights(&mut rng, 1 + case % 4);
            // Also arbitrary coefficients, not only sums of deltas.
            if case % 2 == 1 {
                sh.coeffs.iter_mut().for_each(|c| *c += Vec3::new(rng.next_f32(), rng.next_f32(), rng.next_f32()) - 0.5);
            }
            for (channel, n) in sh.darkest_normals().into_iter().enumerate() {
                assert!((n.length() - 1.0).abs() < 1e-6, "{n}");
                let found = sh.irradiance(n)[channel];
                let brute = dense.iter().map(|&d| sh.irradiance(d)[channel]).fold(f32::INFINITY, f32::min);
                let scale = dense.iter().map(|&d| sh.irradiance(d)[channel].abs()).fold(0.0, f32::max);
                // At or below the best of 100 000 normals (spaced ~0.011 rad) up to rounding.
                assert!(found <= brute + 1e-6 * scale, "case {case} channel {channel}: {found} at {n}, brute force {brute}");
            }
        }
    }

    #[test]
    fn deringing_several_lights_leaves_no_negative_irradiance_between_the_normals() {
        // Before the sphere's darkest normals were added, 1024 normals left dips of -1.5e-3 of
        // the peak between them for 2 to 4 lights.
        let (normals, dense) = (fibonacci_sphere(1024), fibonacci_sphere(50_000));
        let mut rng = HashRng::new(IVec3::new(-4, 0, 2), 7, 0);
        for case in 0..24 {
            let sh = random_lights(&mut rng, 2 + case % 3);
            let deringed = sh.dering_irradiance(&normals).expect("positive lights can be deringed").sh;
            let darkest = dense.iter().map(|&n| deringed.irradiance(n).min_element()).fold(f32::INFINITY, f32::min);
            assert!(darkest >= 0.0, "case {case}: irradiance {darkest}");
        }
    }

    #[test]
    fn deringing_leaves_non_negative_irradiance_alone_and_rejects_negative_mean() {
        let normals = fibonacci_sphere(1024);
        let mut soft = Sh9Rgb::from_delta(Vec3::Z, Vec3::ONE);
        soft.coeffs[0] += Vec3::splat(1.0);
        let result = soft.dering_irradiance(&normals).unwrap();
        assert_eq!((result.strength, result.peak_irradiance_loss), (0.0, 0.0));
        assert_eq!(result.sh, soft);

        let mut negative_mean = Sh9Rgb::ZERO;
        negative_mean.coeffs[0] = Vec3::new(1.0, -0.1, 1.0);
        assert_eq!(negative_mean.dering_irradiance(&normals), None);
        // Black channels (here green and blue of a red light) need no window
        // and do not prevent one for the others.
        let red = Sh9Rgb::from_delta(Vec3::X, Vec3::X);
        let deringed = red.dering_irradiance(&normals).unwrap();
        assert!(deringed.strength > 0.0);
        assert!(deringed.sh.coeffs.iter().all(|c| c.y == 0.0 && c.z == 0.0));
    }

    #[test]
    fn window_scales_bands_by_heat_kernel_factors() {
        let sh = Sh9Rgb {
            coeffs: [Vec3::ONE; SH_COEFFICIENT_COUNT],
        };
        let windowed = sh.windowed(0.5);
        let expected = [1.0, (-1.0_f32).exp(), (-3.0_f32).exp()];
        for i in 0..SH_COEFFICIENT_COUNT {
            assert!(
                windowed.coeffs[i].abs_diff_eq(Vec3::splat(expected[BAND_OF_COEFFICIENT[i]]), 1e-7)
            );
        }
        assert_eq!(sh.windowed(0.0), sh);
    }

    #[test]
    fn negative_interval_search_handles_every_root_pattern() {
        let intervals = |c0, c1, c3| {
            negative_intervals_of_window_cubic(c0, c1, c3)
                .map(|(lo, hi): (f64, f64)| ((lo * 1e9).round() / 1e9, (hi * 1e9).round() / 1e9))
                .collect::<Vec<_>>()
        };
        // p(s) = (s − 0.5)·(…) sign patterns on (0, 1].
        assert_eq!(intervals(0.5, -1.0, 0.0), vec![(0.5, f64::INFINITY)]);
        assert_eq!(intervals(-0.5, 1.0, 0.0), vec![(0.0, 0.5)]);
        assert_eq!(intervals(1.0, 1.0, 1.0), vec![]);
        assert_eq!(intervals(-1.0, 0.0, 0.0), vec![(0.0, f64::INFINITY)]);
        assert_eq!(intervals(0.0, 0.0, 0.0), vec![]);
        // 1 − 3s + 2.5s³ dips below zero between its two roots in (0, 1) only.
        let two_roots = intervals(1.0, -3.0, 2.5);
        assert_eq!(two_roots.len(), 1);
        let (lo, hi) = two_roots[0];
        for root in [lo, hi] {
            assert!((1.0 - 3.0 * root + 2.5 * root.powi(3)).abs() < 1e-8);
        }
        assert!(0.0 < lo && lo < hi && hi < 1.0);

        assert_eq!(
            largest_outside(vec![(0.5, f64::INFINITY), (0.2, 0.6), (0.05, 0.1)]),
            Some(0.2)
        );
        assert_eq!(largest_outside(vec![(0.2, 0.4)]), Some(1.0));
        assert_eq!(
            largest_outside(vec![(0.3, f64::INFINITY), (0.0, 0.3)]),
            Some(0.3)
        );
        assert_eq!(
            largest_outside(vec![(0.3, f64::INFINITY), (0.0, 0.31)]),
            None
        );
    }

    #[test]
    fn accumulation_matches_kahan_reference_over_a_million_samples() {
        let count = 1_000_000;
        let mut rng = HashRng::new(IVec3::new(-7, 0, 9), 3, 0);
        let samples: Vec<(Vec3, DVec3, f64)> = (0..count)
            .map(|_| {
                let dir = uniform_sphere_direction(rng.next_f32(), rng.next_f32());
                let radiance = DVec3::new(
                    1.0 + 0.5 * f64::from(dir.x),
                    2.0 + f64::from(dir.z).powi(2),
                    0.3,
                );
                (dir, radiance, 0.5 + f64::from(rng.next_f32()))
            })
            .collect();

        let mut accumulator = ShAccumulator::new();
        for &(dir, radiance, weight) in &samples {
            accumulator.add_sample(dir, radiance, weight);
        }
        let estimate = accumulator.finish().to_array();

        // Independent reference: Kahan-compensated sums of the same terms.
        let mut reference_sums = [(0.0_f64, 0.0_f64); 27];
        let mut magnitude_sums = [0.0_f64; 27];
        let mut weight_sum = (0.0_f64, 0.0_f64);
        let kahan_add = |(sum, compensation): &mut (f64, f64), term: f64| {
            let corrected = term - *compensation;
            let next = *sum + corrected;
            *compensation = (next - *sum) - corrected;
            *sum = next;
        };
        for &(dir, radiance, weight) in &samples {
            let y = basis_f64(dir.as_dvec3());
            for k in 0..27 {
                let term = weight * radiance[k % 3] * y[k / 3];
                kahan_add(&mut reference_sums[k], term);
                magnitude_sums[k] += term.abs();
            }
            kahan_add(&mut weight_sum, weight);
        }
        let mut naive_f32_error = 0.0_f64;
        for k in 0..27 {
            let scale = 4.0 * PI / weight_sum.0;
            let reference = reference_sums[k].0 * scale;
            // f64 sequential summation is within ~√N·ε·Σ|term| in practice; the
            // result is then rounded to f32.
            let tolerance = 1e-12 * magnitude_sums[k] * scale + 1e-7 * reference.abs();
            let error = (f64::from(estimate[k]) - reference).abs();
            assert!(
                error <= tolerance,
                "float {k}: {} vs {reference}",
                estimate[k]
            );

            // The tolerance is tight enough to catch f32 accumulation.
            let f32_sum = samples
                .iter()
                .fold(0.0_f32, |sum, &(dir, radiance, weight)| {
                    sum + (weight * radiance[k % 3]) as f32 * basis(dir)[k / 3]
                });
            naive_f32_error =
                naive_f32_error.max((f64::from(f32_sum) * scale - reference).abs() / tolerance);
        }
        assert!(
            naive_f32_error > 1.0,
            "f32 accumulation would pass too ({naive_f32_error})"
        );
    }

    #[test]
    fn accumulation_is_deterministic_and_mergeable() {
        let accumulate = |range: std::ops::Range<i32>| {
            let mut accumulator = ShAccumulator::new();
            for i in range {
                let mut rng = HashRng::new(IVec3::new(i, 0, 0), 8, 0);
                let dir = uniform_sphere_direction(rng.next_f32(), rng.next_f32());
                accumulator.add_sample(dir, DVec3::new(1.0, f64::from(dir.y), 0.1), 1.0);
                if i % 1000 == 0 {
                    accumulator.add_delta(dir, DVec3::splat(0.5));
                }
            }
            accumulator
        };
        let bits = |sh: Sh9Rgb| sh.to_array().map(f32::to_bits);
        let whole = accumulate(0..50_000);
        assert_eq!(bits(whole.finish()), bits(accumulate(0..50_000).finish()));

        let merged_in_order = || {
            let mut merged = accumulate(0..20_000);
            merged.merge(&accumulate(20_000..50_000));
            merged.finish()
        };
        assert_eq!(bits(merged_in_order()), bits(merged_in_order()));
        let merged = merged_in_order().to_array();
        for (m, w) in merged.iter().zip(whole.finish().to_array()) {
            assert!((m - w).abs() <= 1e-6 * w.abs().max(1.0));
        }
    }

    #[test]
    fn finish_is_four_pi_over_n_times_the_sum_for_unit_weights() {
        let dirs = [Vec3::X, Vec3::new(0.6, 0.0, -0.8), -Vec3::Y];
        let radiance = |dir: Vec3| DVec3::new(1.0, 2.0 + f64::from(dir.x), 3.0);
        let mut accumulator = ShAccumulator::new();
        for dir in dirs {
            accumulator.add_sample(dir, radiance(dir), 1.0);
        }
        let mut rescaled = ShAccumulator::new();
        for dir in dirs {
            rescaled.add_sample(dir, radiance(dir), 2.5);
        }
        let sh = accumulator.finish();
        assert_eq!(rescaled.finish(), sh, "only relative weights matter");
        for i in 0..SH_COEFFICIENT_COUNT {
            let sum: DVec3 = dirs
                .iter()
                .map(|&d| radiance(d) * basis_f64(d.as_dvec3())[i])
                .sum();
            assert!(sh.coeffs[i]
                .as_dvec3()
                .abs_diff_eq(sum * (4.0 * PI / 3.0), 1e-6));
        }
        assert_eq!(ShAccumulator::new().finish(), Sh9Rgb::ZERO);
        let mut delta_only = ShAccumulator::new();
        delta_only.add_delta(Vec3::Z, DVec3::ONE);
        assert_eq!(delta_only.finish(), Sh9Rgb::from_delta(Vec3::Z, Vec3::ONE));
    }

    #[test]
    fn array_layout_is_coefficient_major_and_round_trips() {
        let values: [f32; 27] = array::from_fn(|k| k as f32);
        let sh = Sh9Rgb::from_array(values);
        assert_eq!(sh.coeffs[0], Vec3::new(0.0, 1.0, 2.0));
        assert_eq!(sh.coeffs[8], Vec3::new(24.0, 25.0, 26.0));
        assert_eq!(sh.to_array(), values);
    }

    #[test]
    fn linear_operations_interpolate_coefficients() {
        let a = Sh9Rgb::from_delta(Vec3::X, Vec3::new(1.0, 2.0, 3.0));
        let b = Sh9Rgb::from_delta(-Vec3::Z, Vec3::splat(4.0));
        assert_eq!(a.lerp(&b, 0.0), a);
        assert_eq!(a.lerp(&b, 1.0), b);
        let midpoint = a.lerp(&b, 0.5);
        for (m, (x, y)) in midpoint
            .to_array()
            .iter()
            .zip(a.to_array().iter().zip(b.to_array()))
        {
            assert!((m - 0.5 * (x + y)).abs() < 1e-6);
        }
        for (d, (x, y)) in (a - b)
            .to_array()
            .iter()
            .zip(a.to_array().iter().zip(b.to_array()))
        {
            assert_eq!(*d, x - y);
        }

        // Barycentric weights reproduce a field that is linear in position.
        let corners = [a, b, a * 2.0, b * -1.0];
        let weights = [0.1, 0.2, 0.3, 0.4];
        let blended = Sh9Rgb::weighted_sum(corners.iter().zip(weights));
        let expected = a * (0.1 + 0.6) + b * (0.2 - 0.4);
        for (x, y) in blended.to_array().iter().zip(expected.to_array()) {
            assert!((x - y).abs() < 1e-6);
        }
        // Evaluation is linear too.
        let n = Vec3::new(0.0, 0.6, 0.8);
        assert!(midpoint
            .irradiance(n)
            .abs_diff_eq((a.irradiance(n) + b.irradiance(n)) * 0.5, 1e-6));
    }

    #[test]
    fn luminance_and_ycocg_follow_their_definitions() {
        assert!((luminance(Vec3::ONE) - 1.0).abs() < 1e-6);
        assert_eq!(luminance(Vec3::Y), 0.7152);
        assert_eq!(rgb_to_ycocg(Vec3::X), Vec3::new(0.25, 0.5, -0.25));
        assert_eq!(rgb_to_ycocg(Vec3::Y), Vec3::new(0.5, 0.0, 0.5));
        assert_eq!(rgb_to_ycocg(Vec3::Z), Vec3::new(0.25, -0.5, -0.25));
        let colour = Vec3::new(0.3, 1.7, 0.05);
        assert!(ycocg_to_rgb(rgb_to_ycocg(colour)).abs_diff_eq(colour, 1e-6));
    }
}
