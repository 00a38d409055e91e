//! Exact geometric predicates and the symbolic perturbation that breaks
//! in-sphere ties.
//!
//! Construction asks for signs only, in stages that are each exact when they
//! answer (the layered design of CGAL's filtered kernels):
//! 1. floating point with a static error bound (Shewchuk's stage-A bound,
//!    with the permanent bounded through the largest coordinate difference);
//! 2. if the coordinates are integers on a common power-of-two grid of at
//!    most [`GRID_BITS`] bits (always, for `f32` probes within a range of
//!    2^16 of their spacing), integer arithmetic in 128 and 256 bits (a
//!    tetrahedralization finds the grid of all its points once, [`Gridded`],
//!    and where they lie within [`EXACT_SPAN`] steps of each other, as a
//!    probe's lattice neighbours do, floating point is exact and answers
//!    alone);
//! 3. otherwise Shewchuk's adaptive predicates from the `robust` crate.
//!
//! Lattices make stage 1 fail often (their points are cospherical and
//! coplanar in exact arithmetic); stage 2 then costs far less than
//! `robust`'s exact stages. Queries, which need magnitudes too, call
//! `robust` directly.
//!
//! The inputs are `f32` values within `MAX_COORDINATE`, so no stage
//! overflows, and differences (at least 2^−149) are too large for the
//! bounds of stage 1 to underflow.
//!
//! Sign conventions are Shewchuk's throughout the module:
//! `orient(a, b, c, d) = det[a − d; b − d; c − d]` is positive when `d` lies on
//! the side of plane `abc` opposite to the normal `(b − a) × (c − a)`, and
//! `insphere(a, b, c, d, e)` is positive when `e` lies strictly inside the
//! sphere through a positively oriented `abcd`.

use std::cmp::Ordering;

use glam::DVec3;
use robust::Coord3D;

/// Largest span, in bits, of coordinates on the integer grid of stage 2.
/// Differences then have 41 bits, orientations fit in `i128` and in-sphere
/// determinants in 256 bits.
const GRID_BITS: i32 = 40;

/// Shewchuk's unit roundoff.
const EPS: f64 = f64::EPSILON / 2.0;

#[inline]
fn coord(p: DVec3) -> Coord3D<f64> {
    Coord3D {
        x: p.x,
        y: p.y,
        z: p.z,
    }
}

/// `det[a − d; b − d; c − d]`: exact sign, approximate magnitude.
#[inline]
pub(crate) fn orient(a: DVec3, b: DVec3, c: DVec3, d: DVec3) -> f64 {
    robust::orient3d(coord(a), coord(b), coord(c), coord(d))
}

/// The in-sphere determinant of `e` against `abcd`: exact sign, approximate magnitude.
#[inline]
pub(crate) fn insphere(a: DVec3, b: DVec3, c: DVec3, d: DVec3, e: DVec3) -> f64 {
    robust::insphere(coord(a), coord(b), coord(c), coord(d), coord(e))
}

/// The exact sign of `orient(p[0], p[1], p[2], p[3])`.
pub(crate) fn orient_sign(p: [DVec3; 4]) -> Ordering {
    orient_sign_with(p, || on_grid(&p))
}

/// [`orient_sign`], `grid` giving the points on an integer grid if they have one.
#[inline]
fn orient_sign_with(p: [DVec3; 4], grid: impl FnOnce() -> Option<[[i64; 3]; 4]>) -> Ordering {
    if let Some(det) = orient_filtered(&p) {
        return det.total_cmp(&0.0);
    }
    match grid() {
        Some([a, b, c, d]) => orient_int(a, b, c, d),
        None => orient(p[0], p[1], p[2], p[3]).total_cmp(&0.0),
    }
}

/// Is `e` strictly inside the circumsphere of the positively oriented
/// tetrahedron `abcd`, after the symbolic perturbation?
///
/// `p = [a, b, c, d, e]` and `rank` holds their perturbation ranks (distinct).
/// Point `i` is lifted to `|p_i|² + ε^(N − rank_i)`, so the higher the rank, the
/// larger the lift and the more "outside" the point is. When the exact
/// determinant is zero, its first non-vanishing ε-coefficient decides: the
/// coefficient of point `i`'s lift is the cofactor `(−1)^(i+1) · orient` of the
/// other four points (with `i = 4`, `e`, it is `−orient(abcd) < 0`), taken
/// in decreasing rank order. At most two cofactors can vanish, and `e`'s
/// never does, so the answer is always decided.
pub(crate) fn in_sphere_perturbed(p: [DVec3; 5], rank: [u32; 5]) -> bool {
    in_sphere_perturbed_with(p, rank, || on_grid(&p))
}

/// [`in_sphere_perturbed`], `grid` giving the points on an integer grid if they have one.
#[inline]
fn in_sphere_perturbed_with(p: [DVec3; 5], rank: [u32; 5], grid: impl FnOnce() -> Option<[[i64; 3]; 5]>) -> bool {
    if let Some(det) = insphere_filtered(&p) {
        return det > 0.0;
    }
    let (det, grid) = match grid() {
        Some(q) => (insphere_int(&q), Some(q)),
        None => (insphere(p[0], p[1], p[2], p[3], p[4]).total_cmp(&0.0), None),
    };
    if det != Ordering::Equal {
        return det == Ordering::Greater;
    }
    tie_break(
        |[i, j, k, l]| match &grid {
            Some(q) => orient_int(q[i], q[j], q[k], q[l]),
            None => orient(p[i], p[j], p[k], p[l]).total_cmp(&0.0),
        },
        rank,
    )
}

/// The perturbed sign of a zero in-sphere determinant, from the orientation
/// signs `o([i, j, k, l])` of four of the five points.
fn tie_break(o: impl Fn([usize; 4]) -> Ordering, rank: [u32; 5]) -> bool {
    let mut by_rank = [0usize, 1, 2, 3, 4];
    by_rank.sort_unstable_by_key(|&i| std::cmp::Reverse(rank[i]));
    let cofactor = |i: usize| match i {
        0 => o([1, 2, 3, 4]).reverse(),
        1 => o([0, 2, 3, 4]),
        2 => o([0, 1, 3, 4]).reverse(),
        3 => o([0, 1, 2, 4]),
        _ => o([0, 1, 2, 3]).reverse(),
    };
    by_rank
        .into_iter()
        .map(cofactor)
        .find(|&s| s != Ordering::Equal)
        == Some(Ordering::Greater)
}

/// The orientation determinant, if floating point certifies its sign. The
/// bound is `O3DERRBOUND_A · permanent` with the permanent bounded by `6 m³`
/// for the largest difference `m` (six products of three), with slack.
#[inline]
fn orient_filtered(p: &[DVec3; 4]) -> Option<f64> {
    const BOUND: f64 = (7.0 + 56.0 * EPS) * EPS * 6.0 * 1.01;
    let (det, m) = orient_float(p);
    (det.abs() > BOUND * m * m * m).then_some(det)
}

/// The orientation determinant in floating point, and the largest coordinate difference.
#[inline]
fn orient_float(p: &[DVec3; 4]) -> (f64, f64) {
    let d = p[3];
    let (a, b, c) = (p[0] - d, p[1] - d, p[2] - d);
    let m = a.abs().max(b.abs()).max(c.abs()).max_element();
    let det = a.x * (b.y * c.z - b.z * c.y)
        + b.x * (c.y * a.z - c.z * a.y)
        + c.x * (a.y * b.z - a.z * b.y);
    (det, m)
}

/// The in-sphere determinant, if floating point certifies its sign. The
/// bound is `ISPERRBOUND_A · permanent` with the permanent bounded by
/// `72 m⁵` (4 lifts ≤ 3m², times 3×3 permanents ≤ 6m³), with slack.
#[inline]
fn insphere_filtered(p: &[DVec3; 5]) -> Option<f64> {
    const BOUND: f64 = (16.0 + 224.0 * EPS) * EPS * 72.0 * 1.01;
    let (det, m) = insphere_float(p);
    let m2 = m * m;
    (det.abs() > BOUND * m2 * m2 * m).then_some(det)
}

/// The in-sphere determinant in floating point, and the largest coordinate difference.
#[inline]
fn insphere_float(p: &[DVec3; 5]) -> (f64, f64) {
    let e = p[4];
    let [a, b, c, d] = [p[0] - e, p[1] - e, p[2] - e, p[3] - e];
    let m = a.abs().max(b.abs()).max(c.abs()).max(d.abs()).max_element();
    let ab = a.x * b.y - b.x * a.y;
    let bc = b.x * c.y - c.x * b.y;
    let cd = c.x * d.y - d.x * c.y;
    let da = d.x * a.y - a.x * d.y;
    let ac = a.x * c.y - c.x * a.y;
    let bd = b.x * d.y - d.x * b.y;
    let abc = a.z * bc - b.z * ac + c.z * ab;
    let bcd = b.z * cd - c.z * bd + d.z * bc;
    let cda = c.z * da + d.z * ac + a.z * cd;
    let dab = d.z * ab + a.z * bd + b.z * da;
    let det = (d.length_squared() * abc - c.length_squared() * dab)
        + (b.length_squared() * cda - a.length_squared() * bcd);
    (det, m)
}

/// The coordinates of `p` as integers on their finest common power-of-two
/// grid (`x = k · 2^lo`), if they span at most [`GRID_BITS`] bits.
fn on_grid<const N: usize>(p: &[DVec3; N]) -> Option<[[i64; 3]; N]> {
    let scale = grid_scale(p)?;
    Some(p.map(|q| scaled(q, scale)))
}

/// `q`'s coordinates times `scale`, a power of two that makes them integers.
#[inline]
fn scaled(q: DVec3, scale: f64) -> [i64; 3] {
    q.to_array().map(|x| (x * scale) as i64)
}

/// Points and how their predicates are decided exactly ([`Stage`]), worked out once for a
/// tetrahedralization: lattices reach the exact stages often, and then skip looking for a grid
/// of their own. The signs are the same whichever stage decides them.
pub(crate) struct Gridded<'a> {
    points: &'a [DVec3],
    stage: Stage,
}

/// What decides the predicates of a [`Gridded`]'s points where the filter cannot.
enum Stage {
    /// The points lie within [`EXACT_SPAN`] steps of each other on their common grid, so that
    /// floating point computes both determinants without a rounding: their signs, zero
    /// included, are exact without a filter or integers (a probe's lattice neighbours).
    Floats,
    /// The points' coordinates on their common grid ([`on_grid`] for all of them at once).
    Grid(Vec<[i64; 3]>),
    /// Each predicate's own points, on their own grid if they have one.
    Own,
}

/// The most grid steps between points for which floating point is exact: an in-sphere
/// determinant's terms and partial sums stay below 72 · 512⁵ = 2^51.2 steps⁵ (and an
/// orientation's below 6 · 512³), within `f64`'s 53 bits.
const EXACT_SPAN: f64 = 512.0;

impl<'a> Gridded<'a> {
    pub(crate) fn new(points: &'a [DVec3]) -> Gridded<'a> {
        let stage = match grid_scale(points) {
            None => Stage::Own,
            Some(scale) => {
                let (lo, hi) = points.iter().fold((DVec3::INFINITY, DVec3::NEG_INFINITY), |(lo, hi), &q| (lo.min(q), hi.max(q)));
                // On the grid, so the span in steps is exact.
                if ((hi - lo) * scale).max_element() <= EXACT_SPAN {
                    Stage::Floats
                } else {
                    Stage::Grid(points.iter().map(|&q| scaled(q, scale)).collect())
                }
            }
        };
        Gridded { points, stage }
    }

    #[inline]
    pub(crate) fn point(&self, v: u32) -> DVec3 {
        self.points[v as usize]
    }

    /// [`orient_sign`] of the points `v`.
    #[inline]
    pub(crate) fn orient_sign(&self, v: [u32; 4]) -> Ordering {
        // Indexed, not `array::map`, which does not inline here.
        let p = [self.point(v[0]), self.point(v[1]), self.point(v[2]), self.point(v[3])];
        if let Stage::Floats = self.stage {
            return sign(orient_float(&p).0);
        }
        orient_sign_with(p, || self.integers(v, &p))
    }

    /// [`in_sphere_perturbed`] of the points `v`.
    #[inline]
    pub(crate) fn in_sphere_perturbed(&self, v: [u32; 5], rank: [u32; 5]) -> bool {
        let p = [self.point(v[0]), self.point(v[1]), self.point(v[2]), self.point(v[3]), self.point(v[4])];
        if let Stage::Floats = self.stage {
            let det = insphere_float(&p).0;
            if det != 0.0 {
                return det > 0.0;
            }
            return tie_break(|[i, j, k, l]| sign(orient_float(&[p[i], p[j], p[k], p[l]]).0), rank);
        }
        in_sphere_perturbed_with(p, rank, || self.integers(v, &p))
    }

    /// The points `v` (at `p`) on the common grid, else on their own ([`on_grid`]).
    #[inline]
    fn integers<const N: usize>(&self, v: [u32; N], p: &[DVec3; N]) -> Option<[[i64; 3]; N]> {
        match &self.stage {
            Stage::Grid(grid) => Some(v.map(|i| grid[i as usize])),
            Stage::Floats | Stage::Own => on_grid(p),
        }
    }
}

/// The sign of an exact determinant (−0.0 is zero).
#[inline]
fn sign(det: f64) -> Ordering {
    det.partial_cmp(&0.0).unwrap_or(Ordering::Equal)
}

/// The power of two that puts the coordinates of `p` on their finest common integer grid, if
/// they span at most [`GRID_BITS`] bits there.
fn grid_scale(p: &[DVec3]) -> Option<f64> {
    let (mut lo, mut hi) = (i32::MAX, i32::MIN);
    for q in p {
        for x in [q.x, q.y, q.z] {
            if x == 0.0 {
                continue;
            }
            let bits = x.to_bits();
            let exponent = ((bits >> 52) & 0x7ff) as i32;
            if exponent == 0 {
                return None; // Subnormal: leave it to `robust`.
            }
            let mantissa = (bits & ((1 << 52) - 1)) | (1 << 52);
            lo = lo.min(exponent - 1075 + mantissa.trailing_zeros() as i32);
            hi = hi.max(exponent - 1023);
        }
    }
    // |x| < 2^(hi + 1), so |k| < 2^(hi + 1 − lo) ≤ 2^GRID_BITS. The bounds on
    // `lo` keep the scale 2^−lo a normal number, built from its exponent bits.
    if hi - lo >= GRID_BITS || !(-1000..=1000).contains(&lo) {
        return None;
    }
    Some(f64::from_bits(((1023 - lo) as u64) << 52))
}

/// Exact `orient` of integer points (differences < 2^41, so the
/// determinant's terms stay below 2^126).
fn orient_int(a: [i64; 3], b: [i64; 3], c: [i64; 3], d: [i64; 3]) -> Ordering {
    let r = |p: [i64; 3]| [0, 1, 2].map(|k| (p[k] - d[k]) as i128);
    let (a, b, c) = (r(a), r(b), r(c));
    let det = a[0] * (b[1] * c[2] - b[2] * c[1])
        + b[0] * (c[1] * a[2] - c[2] * a[1])
        + c[0] * (a[1] * b[2] - a[2] * b[1]);
    det.cmp(&0)
}

/// Exact in-sphere sign of integer points, by the same expansion as
/// [`insphere_filtered`]: 2×2 minors < 2^83, 3×3 minors < 2^126 and lifts
/// < 2^84 in `i128`, their products summed in 256 bits.
fn insphere_int(p: &[[i64; 3]; 5]) -> Ordering {
    let e = p[4];
    let r = |q: [i64; 3]| [0, 1, 2].map(|k| (q[k] - e[k]) as i128);
    let [a, b, c, d] = [r(p[0]), r(p[1]), r(p[2]), r(p[3])];
    let ab = a[0] * b[1] - b[0] * a[1];
    let bc = b[0] * c[1] - c[0] * b[1];
    let cd = c[0] * d[1] - d[0] * c[1];
    let da = d[0] * a[1] - a[0] * d[1];
    let ac = a[0] * c[1] - c[0] * a[1];
    let bd = b[0] * d[1] - d[0] * b[1];
    let abc = a[2] * bc - b[2] * ac + c[2] * ab;
    let bcd = b[2] * cd - c[2] * bd + d[2] * bc;
    let cda = c[2] * da + d[2] * ac + a[2] * cd;
    let dab = d[2] * ab + a[2] * bd + b[2] * da;
    let lift = |v: [i128; 3]| v[0] * v[0] + v[1] * v[1] + v[2] * v[2];
    let det = Wide::product(lift(d), abc)
        .add(Wide::product(lift(c), dab).neg())
        .add(Wide::product(lift(b), cda))
        .add(Wide::product(lift(a), bcd).neg());
    det.sign()
}

/// A 256-bit two's-complement integer, `hi · 2^128 + lo`: just enough for
/// sums of a few products of `i128`s below 2^126.
#[derive(Clone, Copy)]
struct Wide {
    hi: i128,
    lo: u128,
}

impl Wide {
    fn product(x: i128, y: i128) -> Wide {
        const LOW: u128 = u64::MAX as u128;
        let (a, b) = (x.unsigned_abs(), y.unsigned_abs());
        let (a1, a0, b1, b0) = (a >> 64, a & LOW, b >> 64, b & LOW);
        let (p00, p01, p10, p11) = (a0 * b0, a0 * b1, a1 * b0, a1 * b1);
        let mid = (p00 >> 64) + (p01 & LOW) + (p10 & LOW);
        let magnitude = Wide {
            hi: (p11 + (p01 >> 64) + (p10 >> 64) + (mid >> 64)) as i128,
            lo: (p00 & LOW) | (mid << 64),
        };
        if (x < 0) != (y < 0) {
            magnitude.neg()
        } else {
            magnitude
        }
    }

    fn neg(self) -> Wide {
        Wide {
            hi: (!self.hi).wrapping_add((self.lo == 0) as i128),
            lo: self.lo.wrapping_neg(),
        }
    }

    fn add(self, other: Wide) -> Wide {
        let (lo, carry) = self.lo.overflowing_add(other.lo);
        Wide {
            hi: self.hi.wrapping_add(other.hi).wrapping_add(carry as i128),
            lo,
        }
    }

    fn sign(self) -> Ordering {
        match self.hi.cmp(&0) {
            Ordering::Equal => self.lo.cmp(&0),
            sign => sign,
        }
    }
}

/// Are `a`, `b`, `c` on one line (exactly)?
pub(crate) fn colinear(a: DVec3, b: DVec3, c: DVec3) -> bool {
    // Three points are colinear iff all three axis projections are.
    let o2 = |u: fn(DVec3) -> (f64, f64)| {
        let (p, q, r) = (u(a), u(b), u(c));
        robust::orient2d(
            robust::Coord { x: p.0, y: p.1 },
            robust::Coord { x: q.0, y: q.1 },
            robust::Coord { x: r.0, y: r.1 },
        )
    };
    o2(|p| (p.x, p.y)) == 0.0 && o2(|p| (p.y, p.z)) == 0.0 && o2(|p| (p.z, p.x)) == 0.0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn orient_sign_convention() {
        let o = DVec3::ZERO;
        // d on the side opposite to (b − a) × (c − a) = +z  →  positive.
        assert!(orient(o, DVec3::X, DVec3::Y, -DVec3::Z) > 0.0);
        assert!(orient(o, DVec3::X, DVec3::Y, DVec3::Z) < 0.0);
        assert_eq!(
            orient(o, DVec3::X, DVec3::Y, DVec3::new(3.0, 5.0, 0.0)),
            0.0
        );
    }

    /// The 8 corners of a box are cospherical. A perturbation that is a real
    /// lifting makes both tetrahedra on either side of a face agree on
    /// whether that face is locally Delaunay; an inconsistent one would not.
    #[test]
    fn perturbation_is_symmetric_across_faces() {
        let corner = |i: u32| {
            DVec3::new(
                (i & 1) as f64,
                ((i >> 1) & 1) as f64 * 2.0,
                (i >> 2) as f64 * 3.0,
            )
        };
        // A rank order unrelated to the corner numbering.
        let rank = |i: u32| (i * 5 + 3) % 8;
        let mut n_pairs = 0;
        for code in 0u32..8 * 8 * 8 * 8 {
            let v = [code & 7, (code >> 3) & 7, (code >> 6) & 7, (code >> 9) & 7];
            let p = v.map(corner);
            if orient(p[0], p[1], p[2], p[3]) <= 0.0 {
                continue;
            }
            for k in 0..4 {
                for e in (0..8).filter(|e| !v.contains(e)) {
                    let mut w = v;
                    w[k] = e;
                    if orient(corner(w[0]), corner(w[1]), corner(w[2]), corner(w[3])) >= 0.0 {
                        continue; // e is not across face k
                    }
                    let (i, j) = ((k + 1) % 4, (k + 2) % 4);
                    w.swap(i, j);
                    let here = in_sphere_perturbed(
                        [p[0], p[1], p[2], p[3], corner(e)],
                        [v[0], v[1], v[2], v[3], e].map(rank),
                    );
                    let there = in_sphere_perturbed(
                        [
                            corner(w[0]),
                            corner(w[1]),
                            corner(w[2]),
                            corner(w[3]),
                            corner(v[k]),
                        ],
                        [w[0], w[1], w[2], w[3], v[k]].map(rank),
                    );
                    assert_eq!(here, there, "tet {v:?} face {k} vs point {e}");
                    n_pairs += 1;
                }
            }
        }
        assert!(n_pairs > 100);
    }

    #[test]
    fn top_ranked_point_is_outside() {
        let corner = |i: u32| DVec3::new((i & 1) as f64, ((i >> 1) & 1) as f64, (i >> 2) as f64);
        let p = [0, 1, 2, 4].map(corner);
        let (a, b, c, d) = if orient(p[0], p[1], p[2], p[3]) > 0.0 {
            (p[0], p[1], p[2], p[3])
        } else {
            (p[1], p[0], p[2], p[3])
        };
        assert!(!in_sphere_perturbed(
            [a, b, c, d, corner(7)],
            [0, 1, 2, 3, 4]
        ));
    }

    /// Plain `robust` plus the tie-break: the reference for the staged tests.
    fn reference_in_sphere(p: [DVec3; 5], rank: [u32; 5]) -> bool {
        let det = insphere(p[0], p[1], p[2], p[3], p[4]);
        if det != 0.0 {
            return det > 0.0;
        }
        tie_break(
            |[i, j, k, l]| orient(p[i], p[j], p[k], p[l]).total_cmp(&0.0),
            rank,
        )
    }

    struct Lcg(u64);

    impl Lcg {
        fn below(&mut self, n: usize) -> usize {
            self.0 = self
                .0
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((self.0 >> 33) % n as u64) as usize
        }
    }

    /// Staged predicates agree with `robust` on product grids with uneven
    /// f32 spacing (boxes and rectangles are exactly cospherical; the rest
    /// nearly), and on slightly jittered copies.
    #[test]
    fn staged_predicates_agree_with_robust_on_lattices() {
        let axis = [0.0f32, 0.3, 0.6, 0.9, 1.7].map(|x| (x + 12.1) as f64);
        let mut rng = Lcg(1);
        let (mut n_checked, mut n_cospherical, mut n_coplanar) = (0, 0, 0);
        for round in 0..300_000 {
            let mut p = [DVec3::ZERO; 5];
            for q in &mut p {
                *q = if round % 2 == 0 {
                    DVec3::new(
                        axis[rng.below(2)],
                        axis[2 * rng.below(2)],
                        axis[1 + rng.below(3)],
                    )
                } else {
                    DVec3::new(
                        axis[rng.below(3)],
                        axis[rng.below(3) + rng.below(3)],
                        axis[rng.below(5)],
                    )
                };
                if round % 8 == 1 {
                    *q += DVec3::splat(1e-12 * rng.below(3) as f64);
                }
            }
            let sign = orient_sign([p[0], p[1], p[2], p[3]]);
            assert_eq!(
                sign,
                orient(p[0], p[1], p[2], p[3]).total_cmp(&0.0),
                "{p:?}"
            );
            n_coplanar += (sign == Ordering::Equal) as usize;
            let distinct = (0..5).all(|i| (0..i).all(|j| p[i] != p[j]));
            if !distinct || sign != Ordering::Greater {
                continue;
            }
            let mut rank = [0, 1, 2, 3, 4];
            rank.rotate_left(rng.below(5));
            assert_eq!(
                in_sphere_perturbed(p, rank),
                reference_in_sphere(p, rank),
                "{p:?} {rank:?}"
            );
            n_checked += 1;
            n_cospherical += (insphere(p[0], p[1], p[2], p[3], p[4]) == 0.0) as usize;
        }
        assert!(n_checked > 10_000 && n_cospherical > 1_000 && n_coplanar > 10_000);
    }

    /// The predicates of points on their common grid give the signs of the points' own: on a
    /// lattice (one grid for all), on one a few grid steps across (where floating point is
    /// exact), and on points too far apart in magnitude for one grid.
    #[test]
    fn a_common_grid_gives_the_same_signs() {
        let lattice_of = |axis: [f64; 5]| -> Vec<DVec3> { (0..125).map(|i| DVec3::new(axis[i % 5], axis[i / 5 % 5], axis[i / 25])).collect() };
        let lattice = lattice_of([0.0f32, 0.3, 0.6, 0.9, 1.7].map(|x| (x + 12.1) as f64));
        let steps = lattice_of([0.0, 0.5, 1.0, 1.5, 2.5].map(|x| x + 12.0));
        let mut scattered = lattice.clone();
        scattered[7] = DVec3::new(1e-9, 3.0e4, 12.1);
        let mut rng = Lcg(7);
        for (points, common, exact) in [(&lattice, true, false), (&steps, true, true), (&scattered, false, false)] {
            let gridded = Gridded::new(points);
            assert_eq!((!matches!(gridded.stage, Stage::Own), matches!(gridded.stage, Stage::Floats)), (common, exact));
            let (mut n_zero, mut n_cospherical) = (0, 0);
            for _ in 0..50_000 {
                let v: [u32; 5] = std::array::from_fn(|_| rng.below(points.len()) as u32);
                let p = v.map(|i| points[i as usize]);
                let [a, b, c, d, _] = v;
                let sign = gridded.orient_sign([a, b, c, d]);
                assert_eq!(sign, orient_sign([p[0], p[1], p[2], p[3]]), "{p:?}");
                n_zero += (sign == Ordering::Equal) as usize;
                let distinct = (0..5).all(|i| (0..i).all(|j| p[i] != p[j]));
                if distinct && sign == Ordering::Greater {
                    let rank = [0, 1, 2, 3, 4];
                    assert_eq!(gridded.in_sphere_perturbed(v, rank), in_sphere_perturbed(p, rank), "{p:?}");
                    n_cospherical += (insphere(p[0], p[1], p[2], p[3], p[4]) == 0.0) as usize;
                }
            }
            assert!(n_zero > 1_000 && n_cospherical > 100, "{n_zero} {n_cospherical}");
        }
    }

    /// The integer stage agrees with `robust` on random f32 points of mixed
    /// magnitudes, where it applies, and declines where it cannot be exact.
    #[test]
    fn integer_stage_agrees_with_robust() {
        let mut rng = Lcg(2);
        let coordinate = |rng: &mut Lcg, octaves: usize| {
            let mantissa = rng.below(1 << 24) as f32 / (1 << 24) as f32;
            let exponent = rng.below(octaves) as i32 - 4;
            let sign = if rng.below(2) == 0 { 1.0 } else { -1.0 };
            (sign * mantissa * 2f32.powi(exponent)) as f64
        };
        let (mut n_integer, mut n_declined) = (0, 0);
        for round in 0..50_000 {
            // Mostly a narrow range of magnitudes, sometimes one too wide for the grid.
            let octaves = if round % 4 == 0 { 30 } else { 8 };
            let mut p = [DVec3::ZERO; 5];
            for q in &mut p {
                *q = DVec3::new(
                    coordinate(&mut rng, octaves),
                    coordinate(&mut rng, octaves),
                    coordinate(&mut rng, octaves),
                );
            }
            let Some(g) = on_grid(&p) else {
                n_declined += 1;
                continue;
            };
            n_integer += 1;
            assert_eq!(
                orient_int(g[0], g[1], g[2], g[3]),
                orient(p[0], p[1], p[2], p[3]).total_cmp(&0.0)
            );
            // Both evaluate the same determinant, whatever the orientation.
            let det = insphere(p[0], p[1], p[2], p[3], p[4]).total_cmp(&0.0);
            assert_eq!(insphere_int(&g), det, "{p:?}");
        }
        assert!(
            n_integer > 10_000 && n_declined > 1_000,
            "{n_integer} on grid, {n_declined} declined"
        );
    }

    /// Exactly cospherical integer points of large magnitude: the 256-bit
    /// sum must cancel to zero, and a unit move must be seen.
    #[test]
    fn integer_stage_is_exact_near_its_limits() {
        // Points on the sphere of radius 5·2^k around c: permutations of (3, 4, 0)·2^k.
        let k = 36;
        let s = (1u64 << k) as f64;
        let c = DVec3::new(3.0, -1.0, 2.0) * s;
        let on_sphere = [
            DVec3::new(3.0, 4.0, 0.0),
            DVec3::new(-4.0, 0.0, 3.0),
            DVec3::new(0.0, -3.0, -4.0),
            DVec3::new(4.0, -3.0, 0.0),
            DVec3::new(0.0, 4.0, -3.0),
        ]
        .map(|v| c + v * s);
        let g = on_grid(&on_sphere).expect("on the grid");
        assert_eq!(insphere_int(&g), Ordering::Equal);
        let mut nudged = on_sphere;
        nudged[4] += DVec3::new(1.0, 0.0, 0.0);
        let g = on_grid(&nudged).expect("on the grid");
        let reference =
            insphere(nudged[0], nudged[1], nudged[2], nudged[3], nudged[4]).total_cmp(&0.0);
        assert_ne!(reference, Ordering::Equal);
        assert_eq!(insphere_int(&g), reference);
    }

    #[test]
    fn wide_products_and_sums() {
        let big = (1i128 << 125) + 12345;
        let x = Wide::product(big, 1 << 84).add(Wide::product(-big, 1 << 84));
        assert_eq!(x.sign(), Ordering::Equal);
        assert_eq!(
            Wide::product(-3, 5).add(Wide::product(3, 5)).sign(),
            Ordering::Equal
        );
        assert_eq!(Wide::product(-3, 5).sign(), Ordering::Less);
        assert_eq!(
            Wide::product(big, 1 << 84)
                .add(Wide::product(-big, (1 << 84) - 1))
                .sign(),
            Ordering::Greater
        );
        let small = Wide::product(-7, 9);
        assert_eq!((small.hi, small.lo as i128), (-1, -63));
    }

    #[test]
    fn colinear_is_exact() {
        let a = DVec3::new(0.1, 0.2, 0.3);
        assert!(colinear(a, a * 2.0, a * 4.0));
        assert!(!colinear(a, a * 2.0, a * 4.0 + DVec3::new(0.0, 0.0, 1e-12)));
    }
}
