//! Deterministic direction sets and hash-based random numbers for probe integration.
//!
//! Each probe integrates incoming radiance over one shared spherical Fibonacci
//! set ([`fibonacci_sphere`]) turned by its own rotation ([`probe_rotation`]):
//! the rotation decorrelates the quadrature error between neighbouring probes,
//! yet is a pure function of the probe's lattice id and the run seed, so a rerun
//! reproduces every direction exactly. [`HashRng`] gives other samplers the same
//! property, and [`uniform_sphere_direction`] / [`cosine_hemisphere_direction`]
//! turn its uniforms into directions.
//!
//! # Bit-identical results everywhere
//! Everything here is built only from IEEE-754 operations that are correctly
//! rounded (`+ - * /`, `sqrt`, `round`, `fract`, casts), evaluated in a fixed
//! order. Angles go through a private polynomial sine/cosine rather than the
//! platform's `libm`, whose last bits differ between operating systems. The same
//! arguments therefore give bit-identical results on every platform, whatever
//! the thread count or the order in which probes are processed.

use glam::{IVec3, Mat3, Vec3};

/// The [`HashRng`] stream that [`probe_rotation`] draws from; other samplers
/// keyed by the same probe and seed should use any other stream number.
pub const PROBE_ROTATION_STREAM: u64 = u64::MAX;

/// SplitMix64's increment: 2^64 / φ, an odd constant whose multiples are well spread.
const GOLDEN_GAMMA: u64 = 0x9e37_79b9_7f4a_7c15;

/// 1/φ = φ − 1. Stepping the azimuth by this many turns gives the spherical
/// Fibonacci spiral, whose successive points never line up.
const INVERSE_GOLDEN_RATIO: f64 = 0.618_033_988_749_894_9;

/// Taylor coefficients of sin(x)/x and cos(x) in powers of x², through x¹⁵ and
/// x¹⁶: for |x| ≤ π/4 the truncation error is below 5e-17.
const SIN_TAYLOR: [f64; 8] = [
    1.0,
    -1.0 / 6.0,
    1.0 / 120.0,
    -1.0 / 5040.0,
    1.0 / 362_880.0,
    -1.0 / 39_916_800.0,
    1.0 / 6_227_020_800.0,
    -1.0 / 1_307_674_368_000.0,
];
/// See [`SIN_TAYLOR`].
const COS_TAYLOR: [f64; 9] = [
    1.0,
    -1.0 / 2.0,
    1.0 / 24.0,
    -1.0 / 720.0,
    1.0 / 40_320.0,
    -1.0 / 3_628_800.0,
    1.0 / 479_001_600.0,
    -1.0 / 87_178_291_200.0,
    1.0 / 20_922_789_888_000.0,
];

/// SplitMix64's output function (Steele, Lea & Flood 2014, with Stafford's
/// "Mix13" constants): a bijective, thoroughly avalanching mix of a 64-bit word.
fn mix64(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// A small, fast, counter-based generator (SplitMix64) whose starting state is a
/// hash of a probe's lattice id, a run seed and a stream number.
///
/// Distinct `(id, seed, stream)` triples give unrelated sequences, so every
/// probe and every sampler within a probe can draw independently without any
/// shared state. Not for cryptography.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct HashRng {
    state: u64,
}

impl HashRng {
    /// A generator for the probe at lattice position `id`, run seed `seed`, and
    /// sampler `stream` (see [`PROBE_ROTATION_STREAM`] for the one reserved value).
    pub fn new(id: IVec3, seed: u64, stream: u64) -> Self {
        // Pre-mixing each word keeps small, highly regular inputs (neighbouring
        // lattice ids, stream 0, 1, 2…) from producing related states.
        let words = [id.x, id.y, id.z]
            .map(|coordinate| u64::from(coordinate.cast_unsigned()))
            .into_iter()
            .chain([stream]);
        let state = words.fold(mix64(seed), |hash, word| {
            mix64(hash ^ mix64(word.wrapping_add(GOLDEN_GAMMA)))
        });
        Self { state }
    }

    /// The next 64 uniformly distributed bits.
    pub fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(GOLDEN_GAMMA);
        mix64(self.state)
    }

    /// The next 32 uniformly distributed bits.
    pub fn next_u32(&mut self) -> u32 {
        // The high half of the mixer's output is its best-mixed part.
        (self.next_u64() >> 32) as u32
    }

    /// A uniform sample of [0, 1) on the grid of multiples of 2⁻²⁴, so every
    /// value is exactly representable and 1.0 is never returned.
    pub fn next_f32(&mut self) -> f32 {
        (self.next_u32() >> 8) as f32 * (1.0 / (1u32 << 24) as f32)
    }

    /// A uniform sample of [0, 1) on the grid of multiples of 2⁻⁵³.
    pub fn next_f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }
}

/// `count` directions of the spherical Fibonacci spiral: unit vectors, each the
/// centre of one of `count` equal-area bands in z, with the azimuth advancing by
/// 1/φ turns per point. The set is deterministic and close to uniform in area,
/// which makes it a low-discrepancy quadrature rule on the sphere (each point
/// weighs 4π / `count`).
pub fn fibonacci_sphere(count: usize) -> Vec<Vec3> {
    let n = count as f64;
    (0..count)
        .map(|index| {
            let i = index as f64;
            let one_minus_z = (2.0 * i + 1.0) / n;
            let z = 1.0 - one_minus_z;
            // (1 − z)(1 + z) rather than 1 − z² keeps precision near the poles.
            let radius = (one_minus_z * (1.0 + z)).sqrt();
            let (sin, cos) = sin_cos_turns((i * INVERSE_GOLDEN_RATIO).fract());
            Vec3::new((radius * cos) as f32, (radius * sin) as f32, z as f32)
        })
        .collect()
}

/// A uniformly distributed (Haar) random rotation for the probe at lattice
/// position `id` in the run seeded by `seed`. Equal arguments give bit-identical
/// matrices; neighbouring ids give unrelated ones.
pub fn probe_rotation(id: IVec3, seed: u64) -> Mat3 {
    let mut rng = HashRng::new(id, seed, PROBE_ROTATION_STREAM);
    // A point uniform in the 4-ball, normalised, is a uniform unit quaternion,
    // which is a uniform rotation. Rejection sampling needs no sin/cos (see the
    // module docs); about 3.2 tries on average. Points very near the centre are
    // refused too, so normalising them loses no precision; the refused ball is
    // symmetric, so the directions stay uniform.
    loop {
        let q = [(); 4].map(|()| 2.0 * rng.next_f64() - 1.0);
        let norm_squared = q.iter().map(|c| c * c).sum::<f64>();
        if (1e-6..=1.0).contains(&norm_squared) {
            let inverse_norm = 1.0 / norm_squared.sqrt();
            return rotation_from_unit_quaternion(q.map(|c| c * inverse_norm));
        }
    }
}

/// The rotation matrix of the unit quaternion `[w, x, y, z]`, built in f64 so the
/// f32 result is orthonormal to within its rounding.
fn rotation_from_unit_quaternion([w, x, y, z]: [f64; 4]) -> Mat3 {
    let column = |a: f64, b: f64, c: f64| Vec3::new(a as f32, b as f32, c as f32);
    Mat3::from_cols(
        column(
            1.0 - 2.0 * (y * y + z * z),
            2.0 * (x * y + w * z),
            2.0 * (x * z - w * y),
        ),
        column(
            2.0 * (x * y - w * z),
            1.0 - 2.0 * (x * x + z * z),
            2.0 * (y * z + w * x),
        ),
        column(
            2.0 * (x * z + w * y),
            2.0 * (y * z - w * x),
            1.0 - 2.0 * (x * x + y * y),
        ),
    )
}

/// A direction uniformly distributed over the unit sphere (pdf 1 / 4π) from two
/// independent uniforms in [0, 1): `u_z` picks the height, `u_azimuth` the angle.
pub fn uniform_sphere_direction(u_z: f32, u_azimuth: f32) -> Vec3 {
    let u_z = f64::from(u_z);
    let z = 1.0 - 2.0 * u_z;
    // √(1 − z²) written as 2√(u(1 − u)), which stays accurate near both poles.
    let radius = 2.0 * (u_z * (1.0 - u_z)).sqrt();
    let (sin, cos) = sin_cos_turns(f64::from(u_azimuth));
    Vec3::new((radius * cos) as f32, (radius * sin) as f32, z as f32)
}

/// A direction in the hemisphere around the unit vector `normal`, distributed
/// with pdf cos θ / π (see [`cosine_hemisphere_pdf`]), from two independent
/// uniforms in [0, 1) — the natural choice for diffuse bounces, where the
/// cosine in the estimator then cancels.
pub fn cosine_hemisphere_direction(normal: Vec3, u_radius: f32, u_azimuth: f32) -> Vec3 {
    // Malley's method: uniform on the unit disk, lifted onto the hemisphere.
    let radius = u_radius.sqrt();
    let cos_theta = (1.0 - u_radius).max(0.0).sqrt();
    let (sin, cos) = sin_cos_turns(f64::from(u_azimuth));
    let (tangent, bitangent) = orthonormal_basis(normal);
    tangent * (radius * cos as f32) + bitangent * (radius * sin as f32) + normal * cos_theta
}

/// The density, per steradian, of [`cosine_hemisphere_direction`] at a direction
/// making angle θ with the normal.
pub fn cosine_hemisphere_pdf(cos_theta: f32) -> f32 {
    cos_theta.max(0.0) * std::f32::consts::FRAC_1_PI
}

/// Two unit vectors `(tangent, bitangent)` that make `(tangent, bitangent, n)` a
/// right-handed orthonormal basis around the unit vector `n`.
///
/// Duff et al. 2017, "Building an Orthonormal Basis, Revisited" (JCGT 6(1)):
/// branchless, and continuous everywhere except across the plane z = 0.
pub fn orthonormal_basis(n: Vec3) -> (Vec3, Vec3) {
    let sign = 1.0_f32.copysign(n.z);
    let a = -1.0 / (sign + n.z);
    let b = n.x * n.y * a;
    (
        Vec3::new(1.0 + sign * n.x * n.x * a, sign * b, -sign * n.x),
        Vec3::new(b, sign + n.y * n.y * a, -n.y),
    )
}

/// `(sin 2πt, cos 2πt)`, accurate to about 1e-16, using only basic arithmetic so
/// the result is the same on every platform (unlike the platform `libm`).
fn sin_cos_turns(turns: f64) -> (f64, f64) {
    // Reduce to a quarter turn k and a remainder x in [−π/4, π/4]; 4t − round(4t)
    // is exact, so the reduction adds no error for the |t| ≲ 1 used here.
    let quarter_turns = 4.0 * turns;
    let nearest_quarter = quarter_turns.round();
    let x = (quarter_turns - nearest_quarter) * std::f64::consts::FRAC_PI_2;
    let x2 = x * x;
    let sin = x * horner(x2, &SIN_TAYLOR);
    let cos = horner(x2, &COS_TAYLOR);
    match (nearest_quarter as i64).rem_euclid(4) {
        0 => (sin, cos),
        1 => (cos, -sin),
        2 => (-sin, -cos),
        _ => (-cos, sin),
    }
}

/// `Σ coefficients[k] · x^k`, evaluated by Horner's rule.
fn horner(x: f64, coefficients: &[f64]) -> f64 {
    coefficients.iter().rev().fold(0.0, |acc, &c| acc * x + c)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mixer_reproduces_published_splitmix64_sequence() {
        // Reference outputs of SplitMix64 seeded with 0 (Vigna, splitmix64.c).
        let mut rng = HashRng { state: 0 };
        assert_eq!(rng.next_u64(), 0xe220_a839_7b1d_cdaf);
        assert_eq!(rng.next_u64(), 0x6e78_9e6a_a1b9_65f4);
        assert_eq!(rng.next_u64(), 0x06c4_5d18_8009_454f);
    }

    #[test]
    fn hash_rng_is_reproducible_keyed_and_in_range() {
        let draw = |id, seed, stream| {
            let mut rng = HashRng::new(id, seed, stream);
            (0..4).map(|_| rng.next_u32()).collect::<Vec<_>>()
        };
        let id = IVec3::new(3, -1, 7);
        assert_eq!(draw(id, 9, 0), draw(id, 9, 0));
        assert_ne!(draw(id, 9, 0), draw(id, 9, 1));
        assert_ne!(draw(id, 9, 0), draw(id, 10, 0));
        assert_ne!(draw(id, 9, 0), draw(IVec3::new(3, -1, 8), 9, 0));
        // Swapped coordinates are different probes.
        assert_ne!(
            draw(IVec3::new(1, 2, 3), 0, 0),
            draw(IVec3::new(2, 1, 3), 0, 0)
        );

        let mut rng = HashRng::new(id, 9, 0);
        let n = 100_000;
        let (mut sum32, mut sum64) = (0.0_f64, 0.0_f64);
        for _ in 0..n {
            let (u32_sample, u64_sample) = (rng.next_f32(), rng.next_f64());
            assert!((0.0..1.0).contains(&u32_sample) && (0.0..1.0).contains(&u64_sample));
            sum32 += f64::from(u32_sample);
            sum64 += u64_sample;
        }
        // Mean of U[0,1) has σ = √(1/12n) ≈ 9e-4; allow 5σ.
        for sum in [sum32, sum64] {
            assert!(
                (sum / n as f64 - 0.5).abs() < 5e-3,
                "mean {}",
                sum / n as f64
            );
        }
    }

    #[test]
    fn sin_cos_turns_matches_std_to_double_precision() {
        let mut rng = HashRng::new(IVec3::ZERO, 0, 0);
        let quarter_boundaries = (0..=8).map(|k| f64::from(k) / 8.0);
        for t in quarter_boundaries.chain((0..10_000).map(|_| rng.next_f64())) {
            let (sin, cos) = sin_cos_turns(t);
            let angle = std::f64::consts::TAU * t;
            assert!((sin - angle.sin()).abs() < 1e-15, "sin at {t}");
            assert!((cos - angle.cos()).abs() < 1e-15, "cos at {t}");
        }
    }

    #[test]
    fn fibonacci_points_are_unit_distinct_and_uniform() {
        let n = 4096;
        let points = fibonacci_sphere(n);
        assert_eq!(points.len(), n);
        assert!(points.iter().all(|p| (p.length() - 1.0).abs() < 1e-6));

        // Equal-area points sit about √(4π/n) apart; none may be much closer.
        let spacing = (4.0 * std::f32::consts::PI / n as f32).sqrt();
        let closest = points
            .iter()
            .enumerate()
            .flat_map(|(i, p)| points[i + 1..].iter().map(move |q| p.distance(*q)))
            .fold(f32::INFINITY, f32::min);
        assert!(
            closest > 0.5 * spacing,
            "closest pair {closest}, spacing {spacing}"
        );

        let mean = points.iter().map(|p| p.as_dvec3()).sum::<glam::DVec3>() / n as f64;
        assert!(mean.length() < 1e-3, "mean direction {mean}");

        let mut octant_counts = [0usize; 8];
        for p in &points {
            let octant =
                usize::from(p.x > 0.0) | usize::from(p.y > 0.0) << 1 | usize::from(p.z > 0.0) << 2;
            octant_counts[octant] += 1;
        }
        for count in octant_counts {
            assert!(
                count.abs_diff(n / 8) <= n / 100,
                "octant counts {octant_counts:?}"
            );
        }

        assert_eq!(fibonacci_sphere(n), points, "the set is deterministic");
    }

    #[test]
    fn probe_rotations_are_proper_orthonormal() {
        for x in -3..3 {
            for seed in [0, 1, u64::MAX] {
                let rotation = probe_rotation(IVec3::new(x, 2 * x, -x), seed);
                let gram = rotation.transpose() * rotation;
                assert!(gram.abs_diff_eq(Mat3::IDENTITY, 1e-6), "RᵀR = {gram}");
                assert!((rotation.determinant() - 1.0).abs() < 1e-6);
            }
        }
    }

    #[test]
    fn probe_rotations_repeat_exactly_and_differ_between_probes() {
        let id = IVec3::new(5, -2, 11);
        let rotation = probe_rotation(id, 42);
        assert_eq!(
            probe_rotation(id, 42).to_cols_array().map(f32::to_bits),
            rotation.to_cols_array().map(f32::to_bits)
        );
        for other in [
            probe_rotation(id + IVec3::X, 42),
            probe_rotation(id + IVec3::Z, 42),
            probe_rotation(id, 43),
        ] {
            assert!(!other.abs_diff_eq(rotation, 1e-3));
        }
    }

    #[test]
    fn probe_rotation_bits_are_pinned() {
        // Pins the exact output, so a change in hashing, sampling or arithmetic
        // order (or a platform that rounds differently) is caught.
        let bits = probe_rotation(IVec3::new(1, 2, 3), 42)
            .to_cols_array()
            .map(f32::to_bits);
        assert_eq!(bits, PINNED_ROTATION_BITS);
    }

    const PINNED_ROTATION_BITS: [u32; 9] = [
        3202746299, 1061149111, 3203989862, 3205161594, 3207155539, 3204749341, 3207968204,
        1023354368, 1060382279,
    ];

    #[test]
    fn probe_rotations_are_uniformly_distributed() {
        // Under the Haar measure every entry of R has mean 0 and mean square 1/3.
        let n = 20_000;
        let mut mean = [0.0_f64; 9];
        let mut mean_square = [0.0_f64; 9];
        for i in 0..n {
            let entries = probe_rotation(IVec3::new(i, -i, 0), 7).to_cols_array();
            for (k, &entry) in entries.iter().enumerate() {
                mean[k] += f64::from(entry) / f64::from(n);
                mean_square[k] += f64::from(entry * entry) / f64::from(n);
            }
        }
        // 5σ: σ(mean) = √(1/3n) ≈ 0.004; σ(mean square) ≤ √(4/45n) ≈ 0.0021.
        for k in 0..9 {
            assert!(mean[k].abs() < 0.02, "entry {k} mean {}", mean[k]);
            assert!(
                (mean_square[k] - 1.0 / 3.0).abs() < 0.011,
                "entry {k} mean square {}",
                mean_square[k]
            );
        }
    }

    #[test]
    fn uniform_sphere_samples_are_unit_and_uniform() {
        let mut rng = HashRng::new(IVec3::ONE, 3, 0);
        let n = 100_000;
        let mut mean = glam::DVec3::ZERO;
        let mut upper = 0;
        for _ in 0..n {
            let d = uniform_sphere_direction(rng.next_f32(), rng.next_f32());
            assert!((d.length() - 1.0).abs() < 1e-6);
            mean += d.as_dvec3() / f64::from(n);
            upper += usize::from(d.z > 0.5);
        }
        // Each component has variance 1/3, so σ(mean) ≈ 0.0018; the cap z > 0.5
        // holds a quarter of the sphere's area.
        assert!(mean.length() < 0.01, "mean {mean}");
        assert!((upper as f64 / f64::from(n) - 0.25).abs() < 0.007);
        assert_eq!(uniform_sphere_direction(0.0, 0.0), Vec3::Z);
    }

    #[test]
    fn orthonormal_basis_is_right_handed_everywhere() {
        let mut normals = fibonacci_sphere(500);
        normals.extend([
            Vec3::Z,
            -Vec3::Z,
            Vec3::X,
            -Vec3::Y,
            Vec3::new(0.0, -1e-4, -1.0).normalize(),
        ]);
        for n in normals {
            let (t, b) = orthonormal_basis(n);
            assert!(
                (t.length() - 1.0).abs() < 1e-5 && (b.length() - 1.0).abs() < 1e-5,
                "n = {n}"
            );
            assert!(
                t.dot(n).abs() < 1e-5 && b.dot(n).abs() < 1e-5 && t.dot(b).abs() < 1e-5,
                "n = {n}"
            );
            assert!(t.cross(b).distance(n) < 1e-5, "left-handed at n = {n}");
        }
    }

    #[test]
    fn cosine_hemisphere_samples_follow_their_pdf() {
        // With pdf cos θ / π: E[cos θ] = 2/3 and E[cos² θ] = 1/2.
        let n = 50_000;
        for normal in [Vec3::Z, -Vec3::Z, Vec3::new(1.0, -2.0, 0.5).normalize()] {
            let mut rng = HashRng::new(IVec3::ZERO, 11, 1);
            let (mut mean_cos, mut mean_cos_squared) = (0.0_f64, 0.0_f64);
            for _ in 0..n {
                let d = cosine_hemisphere_direction(normal, rng.next_f32(), rng.next_f32());
                assert!((d.length() - 1.0).abs() < 1e-5);
                let cos = f64::from(d.dot(normal));
                assert!(cos >= -1e-6, "sample below the surface");
                mean_cos += cos / f64::from(n);
                mean_cos_squared += cos * cos / f64::from(n);
            }
            // σ(cos θ) = √(1/18) ≈ 0.24, so σ(mean) ≈ 0.0011; allow 5σ.
            assert!(
                (mean_cos - 2.0 / 3.0).abs() < 0.0055,
                "normal {normal}: {mean_cos}"
            );
            assert!(
                (mean_cos_squared - 0.5).abs() < 0.0055,
                "normal {normal}: {mean_cos_squared}"
            );
        }
        // The pdf integrates to one over the hemisphere: ∫ cos θ/π · 2π sin θ dθ.
        let steps = 10_000;
        let integral: f64 = (0..steps)
            .map(|i| {
                let theta = (f64::from(i) + 0.5) / f64::from(steps) * std::f64::consts::FRAC_PI_2;
                f64::from(cosine_hemisphere_pdf(theta.cos() as f32))
                    * std::f64::consts::TAU
                    * theta.sin()
            })
            .sum::<f64>()
            * std::f64::consts::FRAC_PI_2
            / f64::from(steps);
        assert!((integral - 1.0).abs() < 1e-4);
    }
}
