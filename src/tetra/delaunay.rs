//! Incremental Bowyer–Watson construction with a ghost vertex.
//!
//! Vertices here are insertion indices: vertex `k` is the `k`-th point
//! inserted, so points that are close in the mesh are close in memory too.
//! Each vertex also has a perturbation rank (its lexicographic rank), used
//! by the in-sphere tie-break and for the canonical output. The convex hull is closed by ghost tetrahedra `[a, b, c, GHOST]`, one per hull
//! face, so every tetrahedron has four neighbours and insertion outside the
//! hull is the same cavity operation as insertion inside it.
//!
//! Invariants between insertions:
//! - every live finite tetrahedron is positively oriented (`orient > 0`);
//! - a ghost tetrahedron stores `GHOST` at position 3, and `orient(a, b, c, x)`
//!   is positive for points `x` strictly outside its hull face (the ghost
//!   behaves as a point beyond the face);
//! - `cells[t].adj[i]` is `4 · u + j`: face `i` of `t` (opposite vertex `i`)
//!   is face `j` of `u`, and `cells[u].adj[j]` points back;
//! - the mesh is the perturbed Delaunay tetrahedralization of the points
//!   inserted so far.

use std::cmp::Ordering;

use glam::DVec3;

use super::predicates::{colinear, Gridded};

/// The vertex at infinity.
pub(crate) const GHOST: u32 = u32::MAX;
/// `Built::neighbors` entry across a hull face.
pub(crate) const NO_TET: u32 = u32::MAX;
/// Marks a free slot in `cells`.
const DEAD: [u32; 4] = [GHOST; 4];

/// Slots for tetrahedra, ghosts included: packed face indices `4 · slot + j`
/// then stay below 2^31.
pub(crate) const MAX_CELLS: usize = 1 << 29;

/// Why construction failed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum BuildError {
    /// The points lie on one line.
    Colinear,
    /// The points lie in one plane.
    Coplanar,
    /// More than [`MAX_CELLS`] tetrahedra (only degenerate inputs, such as
    /// points on two skew lines, have quadratically many).
    TooManyTetrahedra,
}

/// The finished tetrahedralization, with vertices given by rank.
pub(crate) struct Built {
    /// Positively oriented, in canonical order (see [`canonicalize`]).
    pub tets: Vec<[u32; 4]>,
    /// `neighbors[t][i]`: the tetrahedron across the face opposite vertex
    /// `i`, or [`NO_TET`] on the hull.
    pub neighbors: Vec<[u32; 4]>,
}

/// Tetrahedralize distinct `points`, inserting them in the given order;
/// `rank` is a permutation giving each point's perturbation rank.
pub(crate) fn tetrahedralize(points: &[DVec3], rank: &[u32]) -> Result<Built, BuildError> {
    let mut builder = Builder::new(points, rank)?;
    for v in 0..points.len() as u32 {
        if !builder.initial.contains(&v) {
            builder.insert(v)?;
        }
    }
    Ok(builder.finish())
}

struct Builder<'a> {
    points: Gridded<'a>,
    rank: &'a [u32],
    /// The four vertices of the first tetrahedron.
    initial: [u32; 4],
    cells: Vec<Cell>,
    free: Vec<u32>,
    /// `2 · epoch` marks tetrahedra in the current cavity, `2 · epoch + 1`
    /// those tested and found outside it.
    mark: Vec<u32>,
    epoch: u32,
    /// A live finite tetrahedron near the last inserted point: the walk start.
    last: u32,
    // Scratch buffers, kept to avoid reallocating per insertion.
    stack: Vec<u32>,
    cavity: Vec<u32>,
    boundary: Vec<BoundaryFace>,
    edges: EdgeTable,
}

/// A tetrahedron and its adjacency, together: insertion reads both, and
/// one 32-byte record costs one cache miss instead of two.
#[derive(Clone, Copy)]
#[repr(C, align(32))]
struct Cell {
    verts: [u32; 4],
    adj: [u32; 4],
}

/// A face of the cavity boundary, and the tetrahedron that will replace it.
struct BoundaryFace {
    /// The cavity tetrahedron's vertices with the vertex opposite the face
    /// replaced by the new point: the new tetrahedron, already oriented.
    verts: [u32; 4],
    /// Position of the new point in `verts`.
    apex: usize,
    /// `adj` entry of the tetrahedron outside the cavity across this face.
    outer: u32,
}

impl<'a> Builder<'a> {
    /// Start from the first non-degenerate tetrahedron in insertion order.
    fn new(coordinates: &'a [DVec3], rank: &'a [u32]) -> Result<Self, BuildError> {
        let points = Gridded::new(coordinates);
        let p = |v: u32| points.point(v);
        let (a, b) = (0, 1);
        let n = coordinates.len() as u32;
        let c = (2..n)
            .find(|&c| !colinear(p(a), p(b), p(c)))
            .ok_or(BuildError::Colinear)?;
        let d = (2..n)
            .find(|&d| points.orient_sign([a, b, c, d]) != Ordering::Equal)
            .ok_or(BuildError::Coplanar)?;
        let first = if points.orient_sign([a, b, c, d]) == Ordering::Greater {
            [a, b, c, d]
        } else {
            [b, a, c, d]
        };

        // About 6.5 tetrahedra per point, plus the ghosts.
        let mut cells = Vec::with_capacity(7 * coordinates.len() + 64);
        cells.extend(
            initial_tets(first)
                .iter()
                .zip(initial_adjacency())
                .map(|(&verts, &adj)| Cell { verts, adj }),
        );
        Ok(Builder {
            points,
            rank,
            initial: [a, b, c, d],
            mark: vec![0; cells.len()],
            cells,
            free: Vec::new(),
            epoch: 0,
            last: 0,
            stack: Vec::new(),
            cavity: Vec::new(),
            boundary: Vec::new(),
            edges: EdgeTable::default(),
        })
    }

    /// Insert vertex `v`: find a tetrahedron in conflict, grow the cavity of all
    /// tetrahedra in conflict, and connect its boundary to `v`.
    fn insert(&mut self, v: u32) -> Result<(), BuildError> {
        let seed = self.locate(v);
        self.epoch += 1;
        let (inside, outside) = (2 * self.epoch, 2 * self.epoch + 1);

        self.cavity.clear();
        self.boundary.clear();
        self.stack.clear();
        self.mark[seed as usize] = inside;
        self.stack.push(seed);
        while let Some(t) = self.stack.pop() {
            self.cavity.push(t);
            for i in 0..4 {
                let outer = self.cells[t as usize].adj[i];
                let u = outer >> 2;
                let m = self.mark[u as usize];
                if m == inside {
                    continue;
                }
                if m != outside && self.in_conflict(u, v) {
                    self.mark[u as usize] = inside;
                    self.stack.push(u);
                } else {
                    self.mark[u as usize] = outside;
                    let mut verts = self.cells[t as usize].verts;
                    verts[i] = v;
                    self.boundary.push(BoundaryFace {
                        verts,
                        apex: i,
                        outer,
                    });
                }
            }
        }
        self.fill_cavity()
    }

    /// Replace the cavity by one tetrahedron per boundary face, reusing the
    /// cavity's slots first.
    fn fill_cavity(&mut self) -> Result<(), BuildError> {
        self.edges.reset(3 * self.boundary.len());
        let n_reused = self.cavity.len().min(self.boundary.len());
        for &t in &self.cavity[n_reused..] {
            self.cells[t as usize].verts = DEAD;
            self.free.push(t);
        }
        for k in 0..self.boundary.len() {
            let slot = if k < n_reused {
                self.cavity[k]
            } else if let Some(t) = self.free.pop() {
                t
            } else if self.cells.len() < MAX_CELLS {
                self.cells.push(Cell {
                    verts: DEAD,
                    adj: [0; 4],
                });
                self.mark.push(0);
                self.cells.len() as u32 - 1
            } else {
                return Err(BuildError::TooManyTetrahedra);
            };
            let BoundaryFace { verts, apex, outer } = self.boundary[k];
            self.cells[slot as usize].verts = verts;
            self.cells[slot as usize].adj[apex] = outer;
            self.cells[(outer >> 2) as usize].adj[(outer & 3) as usize] = 4 * slot + apex as u32;
            // The other three faces contain the new point and one edge of the
            // boundary face; the new tetrahedron on the other side shares that edge.
            for i in 0..4 {
                if i == apex {
                    continue;
                }
                let key = edge_key(verts, apex, i);
                if let Some(other) = self.edges.pair(key, 4 * slot + i as u32) {
                    self.cells[slot as usize].adj[i] = other;
                    self.cells[(other >> 2) as usize].adj[(other & 3) as usize] =
                        4 * slot + i as u32;
                }
            }
            if verts[3] != GHOST {
                self.last = slot;
            }
        }
        Ok(())
    }

    /// Is `v` inside the (perturbed) circumsphere of `t`?
    ///
    /// For a ghost, the "circumsphere" is the open half-space beyond its hull
    /// face; on the face's plane it degenerates to the face's circumcircle,
    /// tested as the circumsphere of the finite tetrahedron behind the face
    /// (the plane cuts that sphere in the same circle). Using the very same
    /// predicate on both sides keeps ghost and finite neighbour consistent,
    /// so a cavity never exposes a face coplanar with the new point.
    fn in_conflict(&self, t: u32, v: u32) -> bool {
        let tet = self.cells[t as usize].verts;
        let behind = if tet[3] == GHOST {
            match self.points.orient_sign([tet[0], tet[1], tet[2], v]) {
                Ordering::Greater => return true,
                Ordering::Less => return false,
                Ordering::Equal => {}
            }
            self.cells[(self.cells[t as usize].adj[3] >> 2) as usize].verts
        } else {
            tet
        };
        let [a, b, c, d] = behind;
        let rank = |x: u32| self.rank[x as usize];
        self.points.in_sphere_perturbed([a, b, c, d, v], [rank(a), rank(b), rank(c), rank(d), rank(v)])
    }

    /// Walk from `last` towards `v`, crossing any face that has `v` strictly
    /// beyond it. Returns the finite tetrahedron containing `v` or the ghost
    /// whose hull face the walk crossed; either is in conflict with `v`.
    /// The walk terminates because the in-front-of relation of a (perturbed)
    /// Delaunay tetrahedralization is acyclic (Edelsbrunner 1990).
    fn locate(&self, v: u32) -> u32 {
        let mut t = self.last;
        let mut entry = 4; // Face we entered `t` through; none yet.
        'walk: loop {
            let tet = self.cells[t as usize].verts;
            if tet[3] == GHOST {
                return t;
            }
            for i in 0..4 {
                if i == entry {
                    continue;
                }
                let mut r = tet;
                r[i] = v;
                if self.points.orient_sign(r) == Ordering::Less {
                    let next = self.cells[t as usize].adj[i];
                    t = next >> 2;
                    entry = (next & 3) as usize;
                    continue 'walk;
                }
            }
            return t;
        }
    }

    /// Drop the ghosts and free slots, and order the rest canonically, by rank.
    fn finish(self) -> Built {
        // (canonical vertices, neighbour slots, own slot) of each finite
        // tetrahedron; ghosts and free (DEAD) slots have GHOST at position 3.
        let mut rows: Vec<([u32; 4], [u32; 4], u32)> = (0..self.cells.len() as u32)
            .filter(|&t| self.cells[t as usize].verts[3] != GHOST)
            .map(|t| {
                let cell = self.cells[t as usize];
                let ranks = cell.verts.map(|v| self.rank[v as usize]);
                let (verts, slots) = canonicalize(ranks, cell.adj.map(|a| a >> 2));
                (verts, slots, t)
            })
            .collect();
        rows.sort_unstable_by_key(|row| row.0);
        let mut new_index = vec![NO_TET; self.cells.len()];
        for (k, row) in rows.iter().enumerate() {
            new_index[row.2 as usize] = k as u32;
        }
        // Ghost slots keep NO_TET: no neighbour across a hull face.
        let (tets, neighbors) = rows
            .into_iter()
            .map(|(verts, slots, _)| (verts, slots.map(|u| new_index[u as usize])))
            .unzip();
        Built { tets, neighbors }
    }
}

/// The faces of a positively oriented tetrahedron, opposite vertices 0..4,
/// each ordered so that its normal `(b − a) × (c − a)` points outward.
pub(crate) const FACES: [[usize; 3]; 4] = [[1, 3, 2], [0, 2, 3], [0, 3, 1], [0, 1, 2]];

/// Rotate a tetrahedron by an even permutation (keeping its orientation) so
/// that its smallest vertex comes first and the smallest of the other three
/// second. `data` holds per-vertex values that move with the vertices.
pub(crate) fn canonicalize(verts: [u32; 4], data: [u32; 4]) -> ([u32; 4], [u32; 4]) {
    let min = (0..4).min_by_key(|&i| verts[i]).unwrap_or(0);
    // Double transpositions (0 k)(i j) are even and bring position k to 0.
    let perm = match min {
        0 => [0, 1, 2, 3],
        1 => [1, 0, 3, 2],
        2 => [2, 3, 0, 1],
        _ => [3, 2, 1, 0],
    };
    let (v, d) = (perm.map(|i| verts[i]), perm.map(|i| data[i]));
    // A 3-cycle of the last three positions is even too.
    let rot = match (1..4).min_by_key(|&i| v[i]).unwrap_or(1) {
        1 => [0, 1, 2, 3],
        2 => [0, 2, 3, 1],
        _ => [0, 3, 1, 2],
    };
    (rot.map(|i| v[i]), rot.map(|i| d[i]))
}

/// The unordered edge of `verts` left after removing positions `apex` and `i`
/// (the new point sits at `apex`; the face opposite `i` contains the edge).
#[inline]
fn edge_key(verts: [u32; 4], apex: usize, i: usize) -> u64 {
    // The two positions other than j and k, for j ≠ k.
    const REST: [[(usize, usize); 4]; 4] = [
        [(0, 0), (2, 3), (1, 3), (1, 2)],
        [(2, 3), (0, 0), (0, 3), (0, 2)],
        [(1, 3), (0, 3), (0, 0), (0, 1)],
        [(1, 2), (0, 2), (0, 1), (0, 0)],
    ];
    let (j, k) = REST[apex][i];
    let (a, b) = (verts[j], verts[k]);
    let (lo, hi) = if a < b { (a, b) } else { (b, a) };
    ((lo as u64) << 32) | hi as u64
}

/// The adjacency of the first tetrahedron and its four ghosts, in [`Builder::new`]'s order. It
/// depends only on where each vertex sits, not on which vertices they are, so it is worked out
/// once: greedy builds a small tetrahedralization for every score, and searching cost it about
/// 7 % of each build's instructions.
fn initial_adjacency() -> &'static [[u32; 4]] {
    static ADJACENCY: std::sync::LazyLock<Vec<[u32; 4]>> =
        std::sync::LazyLock::new(|| link_by_search(&initial_tets([0, 1, 2, 3])));
    &ADJACENCY
}

/// The tetrahedron `first` and four ghosts, one beyond each of its faces.
fn initial_tets(first: [u32; 4]) -> [[u32; 4]; 5] {
    let ghost = |face: [usize; 3]| {
        let f = face.map(|i| first[i]);
        // Reversed, so that the ghost (beyond the face) is on the positive side.
        [f[0], f[2], f[1], GHOST]
    };
    [first, ghost(FACES[0]), ghost(FACES[1]), ghost(FACES[2]), ghost(FACES[3])]
}

/// Adjacency of a handful of tetrahedra by comparing vertex sets.
fn link_by_search(tets: &[[u32; 4]]) -> Vec<[u32; 4]> {
    let face = |t: usize, i: usize| {
        let v = tets[t];
        let mut f = [v[(i + 1) % 4], v[(i + 2) % 4], v[(i + 3) % 4]];
        f.sort_unstable();
        f
    };
    (0..tets.len())
        .map(|t| {
            [0, 1, 2, 3].map(|i| {
                let mut glued = (0..tets.len())
                    .filter(|&u| u != t)
                    .flat_map(|u| (0..4).map(move |j| (u, j)));
                glued
                    .find(|&(u, j)| face(u, j) == face(t, i))
                    .map_or(0, |(u, j)| 4 * u as u32 + j as u32)
            })
        })
        .collect()
}

/// Open-addressing map from an edge to the first new face seen on it; each
/// edge of the cavity boundary is met exactly twice.
#[derive(Default)]
struct EdgeTable {
    keys: Vec<u64>,
    vals: Vec<u32>,
    stamps: Vec<u32>,
    epoch: u32,
}

impl EdgeTable {
    /// Prepare for up to `n` insertions.
    fn reset(&mut self, n: usize) {
        let want = (2 * n).next_power_of_two().max(64);
        if self.keys.len() < want {
            self.keys = vec![0; want];
            self.vals = vec![0; want];
            self.stamps = vec![0; want];
            self.epoch = 0;
        }
        self.epoch += 1;
    }

    /// Return the face stored under `key` (removing nothing), or store `val`.
    #[inline]
    fn pair(&mut self, key: u64, val: u32) -> Option<u32> {
        let mask = self.keys.len() - 1;
        let mut i = (key.wrapping_mul(0x9E37_79B9_7F4A_7C15) >> 32) as usize & mask;
        loop {
            if self.stamps[i] != self.epoch {
                self.stamps[i] = self.epoch;
                self.keys[i] = key;
                self.vals[i] = val;
                return None;
            }
            if self.keys[i] == key {
                return Some(self.vals[i]);
            }
            i = (i + 1) & mask;
        }
    }
}
