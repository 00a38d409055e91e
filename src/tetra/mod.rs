//! Delaunay tetrahedralization of a probe set and tetrahedral interpolation
//! between probes, as in Unity's light probe groups (Cupisz, "Light probe
//! interpolation using tetrahedral tessellations", GDC 2012).
//!
//! # Construction
//! [`Tetrahedralization::new`] sorts the points lexicographically, merges
//! exact duplicates, and inserts the distinct points with incremental
//! Bowyer–Watson (`delaunay.rs`): locate the new point by a visibility walk
//! from the last created tetrahedron, collect by breadth-first search every
//! tetrahedron whose circumsphere contains it (the cavity), and join the
//! cavity's boundary to the point. A *ghost* vertex at infinity closes the
//! convex hull, so points outside the current hull need no special case.
//! Points are inserted in a BRIO order sorted along a Hilbert curve
//! (`order.rs`), which keeps walks and cavities short.
//!
//! Every decision is an exact predicate on the `f64` images of the `f32`
//! input (which are exact): a floating-point filter, then integer
//! arithmetic for coordinates on a common binary grid, then Shewchuk's
//! adaptive `orient3d`/`insphere` from the `robust` crate
//! (`predicates.rs`). Coordinates are limited to [`MAX_COORDINATE`] so that
//! no stage overflows.
//!
//! # Perturbation rule
//! Probe sets are often subsets of a regular lattice, where the 8 corners of
//! every cell are exactly cospherical and the Delaunay tetrahedralization is
//! not unique. Ties are broken by Simulation of Simplicity on the parabolic
//! lifting: the distinct point of lexicographic rank `i` (by x, then y, then
//! z) is lifted to `|p|² + ε^(N − i)` for an infinitesimal `ε > 0`. When the
//! exact in-sphere determinant is zero, the sign of its leading ε-term
//! decides, i.e. the orientation of the other four points as the
//! highest-ranked point is dropped (`predicates.rs`). Because this is a real
//! lifting, the result is the unique regular triangulation of the lifted
//! points. Consequences:
//! - no tetrahedron has zero volume: every tetrahedron is positively
//!   oriented in exact arithmetic, even on a full lattice (6 per cell);
//! - the tetrahedralization depends only on the *set* of points: not on the
//!   input order, nor on the insertion order. Permuting the input permutes
//!   indices but yields the same tetrahedra, in the same order, as
//!   coordinates;
//! - it is Delaunay in exact arithmetic: no point lies strictly inside any
//!   circumsphere. A cospherical point sits on it and is "outside" by the
//!   rule above.
//!
//! # Invariants of a [`Tetrahedralization`]
//! - Indices are into the caller's point list. Of exact duplicates only the
//!   first (lowest index) appears; [`Tetrahedralization::merged_into`] maps
//!   every input index to the index kept for it.
//! - Each tetrahedron `[a, b, c, d]` satisfies `orient3d(a, b, c, d) > 0`
//!   (Shewchuk's sign: `d` lies opposite to the normal `(b − a) × (c − a)`).
//!   Tetrahedra are listed in a canonical order: each rotated (by an even
//!   permutation) to start with its lexicographically smallest point, then
//!   sorted by the lexicographic ranks of their points. Hull faces likewise.
//! - [`Tetrahedralization::neighbors`]`(t)[i]` is the tetrahedron across the
//!   face opposite vertex `i` of `t`, or `None` on the hull. Adjacency is
//!   symmetric.
//! - Hull faces `[a, b, c]` are oriented outward: `(b − a) × (c − a)` points
//!   away from the hull. They form a closed, convex surface.
//!
//! # Queries
//! [`Tetrahedralization::locate`] walks from the tetrahedron remembered in a
//! [`LocateHint`] (Cupisz's per-object cache; `locate.rs`), or from a coarse
//! grid of seed tetrahedra when that is nearer, crossing faces with the
//! query point strictly beyond them, and returns barycentric weights. A point outside the hull is projected onto the nearest point of
//! the hull and gets that hull triangle's barycentrics (fourth weight 0).
//! The mesh is immutable after construction, so queries on one mesh may run
//! in parallel, one hint per thread or per object.

mod delaunay;
mod locate;
mod order;
mod predicates;
#[cfg(test)]
mod tests;
mod validate;

use std::fmt;

use glam::{DVec3, Vec3};

pub(crate) use predicates::orient_sign;
use locate::SeedGrid;
pub use locate::{LocateHint, Weights};
pub use validate::Violation;

/// The largest accepted input: with about 6.5 tetrahedra per point, the
/// tetrahedra stay within the construction's index space.
pub const MAX_POINTS: usize = 1 << 26;

/// The largest accepted coordinate magnitude (about 2^100), far beyond any
/// scene, so that the fifth-degree in-sphere determinant cannot overflow.
pub const MAX_COORDINATE: f32 = 1e30;

/// Flags an `adjacency` entry as "hull face `entry & !HULL`" instead of a
/// neighbouring tetrahedron.
const HULL: u32 = 1 << 31;

/// Why a point set cannot be tetrahedralized.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TetraError {
    /// A coordinate of this input point is NaN or infinite.
    NonFinite { index: usize },
    /// A coordinate of this input point exceeds [`MAX_COORDINATE`] in magnitude.
    OutOfRange { index: usize },
    /// More than [`MAX_POINTS`] input points.
    TooManyPoints { count: usize },
    /// Fewer than 4 distinct points.
    TooFewPoints { distinct: usize },
    /// All points lie on one line.
    Colinear,
    /// All points lie in one plane.
    Coplanar,
    /// The tetrahedralization would exceed about 5 · 10⁸ tetrahedra, which
    /// only pathological inputs (say, points on two skew lines) approach.
    TooManyTetrahedra,
}

impl fmt::Display for TetraError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            TetraError::NonFinite { index } => {
                write!(f, "probe {index} has a non-finite coordinate")
            }
            TetraError::OutOfRange { index } => {
                write!(
                    f,
                    "probe {index} has a coordinate beyond ±{MAX_COORDINATE:e}"
                )
            }
            TetraError::TooManyPoints { count } => {
                write!(f, "{count} probes exceed the limit of {MAX_POINTS}")
            }
            TetraError::TooFewPoints { distinct } => {
                write!(
                    f,
                    "tetrahedralization needs at least 4 distinct probes, got {distinct}"
                )
            }
            TetraError::Colinear => write!(
                f,
                "all probes lie on one line; tetrahedralization needs a 3D set"
            ),
            TetraError::Coplanar => write!(
                f,
                "all probes lie in one plane; tetrahedralization needs a 3D set"
            ),
            TetraError::TooManyTetrahedra => {
                write!(f, "the probe set would need too many tetrahedra")
            }
        }
    }
}

impl std::error::Error for TetraError {}

/// A Delaunay tetrahedralization of a probe set, with point location.
#[derive(Clone)]
pub struct Tetrahedralization {
    /// The input points, as exact `f64`, indexed like the input.
    points: Vec<DVec3>,
    merged_into: Vec<u32>,
    tets: Vec<[u32; 4]>,
    /// Across the face opposite each vertex: a tetrahedron, or `HULL | f`.
    adjacency: Vec<[u32; 4]>,
    hull_faces: Vec<[u32; 3]>,
    /// The tetrahedron behind each hull face.
    hull_tets: Vec<u32>,
    /// Hull faces around each input point: `hull_ring[hull_ring_start[i]..hull_ring_start[i + 1]]`.
    hull_ring_start: Vec<u32>,
    hull_ring: Vec<u32>,
    seeds: SeedGrid,
}

impl fmt::Debug for Tetrahedralization {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Tetrahedralization")
            .field("points", &self.points.len())
            .field("tetrahedra", &self.tets.len())
            .field("hull_faces", &self.hull_faces.len())
            .finish()
    }
}

impl Tetrahedralization {
    /// Tetrahedralize `points`. Exact duplicates are merged; see
    /// [`merged_into`](Self::merged_into).
    pub fn new(points: &[Vec3]) -> Result<Self, TetraError> {
        if points.len() > MAX_POINTS {
            return Err(TetraError::TooManyPoints {
                count: points.len(),
            });
        }
        if let Some(index) = points.iter().position(|p| !p.is_finite()) {
            return Err(TetraError::NonFinite { index });
        }
        if let Some(index) = points
            .iter()
            .position(|p| p.abs().max_element() > MAX_COORDINATE)
        {
            return Err(TetraError::OutOfRange { index });
        }
        // Adding +0.0 turns −0.0 into +0.0, so `total_cmp` sees equal values as equal.
        let points: Vec<DVec3> = points.iter().map(|p| p.as_dvec3() + DVec3::ZERO).collect();

        // Rank = position in lexicographic order; equal points get one rank,
        // represented by their lowest input index.
        let mut merged_into = vec![0; points.len()];
        let mut rank_to_input: Vec<u32> = Vec::new();
        for i in lex_order(&points) {
            match rank_to_input.last() {
                Some(&kept) if points[kept as usize] == points[i as usize] => {
                    merged_into[i as usize] = kept
                }
                _ => {
                    rank_to_input.push(i);
                    merged_into[i as usize] = i;
                }
            }
        }
        if rank_to_input.len() < 4 {
            return Err(TetraError::TooFewPoints {
                distinct: rank_to_input.len(),
            });
        }

        let ranked: Vec<DVec3> = rank_to_input.iter().map(|&i| points[i as usize]).collect();
        // `order[k]` is the rank of the k-th point to insert.
        let order = order::brio_order(&ranked);
        let in_order: Vec<DVec3> = order.iter().map(|&r| ranked[r as usize]).collect();
        let built = delaunay::tetrahedralize(&in_order, &order).map_err(|e| match e {
            delaunay::BuildError::Colinear => TetraError::Colinear,
            delaunay::BuildError::Coplanar => TetraError::Coplanar,
            delaunay::BuildError::TooManyTetrahedra => TetraError::TooManyTetrahedra,
        })?;

        // Hull faces, canonical like the tetrahedra: rotated to start with the
        // lowest rank, then sorted.
        let mut hull: Vec<([u32; 3], u32, usize)> = Vec::new();
        for (t, (tet, nbrs)) in built.tets.iter().zip(&built.neighbors).enumerate() {
            for (i, &n) in nbrs.iter().enumerate() {
                if n == delaunay::NO_TET {
                    let mut face = delaunay::FACES[i].map(|k| tet[k]);
                    let lowest = (0..3).min_by_key(|&k| face[k]).unwrap_or(0);
                    face.rotate_left(lowest);
                    hull.push((face, t as u32, i));
                }
            }
        }
        hull.sort_unstable();

        let mut adjacency = built.neighbors;
        for (f, &(_, t, i)) in hull.iter().enumerate() {
            adjacency[t as usize][i] = HULL | f as u32;
        }
        let to_input = |v: u32| rank_to_input[v as usize];
        let tets: Vec<[u32; 4]> = built.tets.iter().map(|t| t.map(to_input)).collect();
        let hull_faces: Vec<[u32; 3]> = hull.iter().map(|(f, _, _)| f.map(to_input)).collect();
        let hull_tets = hull.iter().map(|&(_, t, _)| t).collect();
        let (hull_ring_start, hull_ring) = vertex_rings(points.len(), &hull_faces);
        let mut mesh = Tetrahedralization {
            points,
            merged_into,
            tets,
            adjacency,
            hull_faces,
            hull_tets,
            hull_ring_start,
            hull_ring,
            seeds: SeedGrid::one_cell(),
        };
        mesh.seeds = SeedGrid::build(&mesh, rank_to_input.len());
        Ok(mesh)
    }

    /// The tetrahedra, as indices into the input points, positively oriented.
    pub fn tetrahedra(&self) -> &[[u32; 4]] {
        &self.tets
    }

    /// The tetrahedra across the faces opposite each vertex of tetrahedron
    /// `t`; `None` for a hull face. Panics if `t` is out of range.
    pub fn neighbors(&self, t: u32) -> [Option<u32>; 4] {
        self.adjacency[t as usize].map(|n| (n & HULL == 0).then_some(n))
    }

    /// The convex hull's triangles, oriented outward.
    pub fn hull_faces(&self) -> &[[u32; 3]] {
        &self.hull_faces
    }

    /// For each input point, the index of the point it was merged into: its
    /// own index, or that of the first earlier point with equal coordinates.
    pub fn merged_into(&self) -> &[u32] {
        &self.merged_into
    }

    fn point(&self, i: u32) -> DVec3 {
        self.points[i as usize]
    }

    /// Hull faces incident to input point `i` (empty unless `i` is on the hull).
    fn hull_ring(&self, i: u32) -> &[u32] {
        let (s, e) = (
            self.hull_ring_start[i as usize],
            self.hull_ring_start[i as usize + 1],
        );
        &self.hull_ring[s as usize..e as usize]
    }
}

/// Whether [`Tetrahedralization::new`] accepts `points` (finite and within [`MAX_COORDINATE`]):
/// at least four distinct points, not all in one plane. Exact, and far cheaper than building.
pub fn spans_volume(points: &[Vec3]) -> bool {
    let point = |i: usize| points[i].as_dvec3();
    let n = points.len();
    let Some(b) = (1..n).find(|&i| point(i) != point(0)) else { return false };
    let Some(c) = (b + 1..n).find(|&i| !predicates::colinear(point(0), point(b), point(i))) else { return false };
    (c + 1..n).any(|d| predicates::orient_sign([0, b, c, d].map(point)) != std::cmp::Ordering::Equal)
}

/// Indices of `points` sorted by x, then y, then z, then index.
fn lex_order(points: &[DVec3]) -> Vec<u32> {
    let mut order: Vec<u32> = (0..points.len() as u32).collect();
    order.sort_unstable_by(|&i, &j| {
        let (p, q) = (points[i as usize], points[j as usize]);
        p.x.total_cmp(&q.x)
            .then(p.y.total_cmp(&q.y))
            .then(p.z.total_cmp(&q.z))
            .then(i.cmp(&j))
    });
    order
}

/// Compressed lists of the faces around each of `n` vertices.
fn vertex_rings(n: usize, faces: &[[u32; 3]]) -> (Vec<u32>, Vec<u32>) {
    let mut start = vec![0u32; n + 1];
    for &v in faces.iter().flatten() {
        start[v as usize + 1] += 1;
    }
    for i in 0..n {
        start[i + 1] += start[i];
    }
    let mut fill = start.clone();
    let mut ring = vec![0; 3 * faces.len()];
    for (f, face) in faces.iter().enumerate() {
        for &v in face {
            ring[fill[v as usize] as usize] = f as u32;
            fill[v as usize] += 1;
        }
    }
    (start, ring)
}
