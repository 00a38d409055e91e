//! Point location and interpolation weights.
//!
//! Inside the hull: a visibility walk (cross any face that has the query
//! strictly beyond it, by exact `orient3d`) from the hinted tetrahedron, or
//! from the seed grid's tetrahedron when that is nearer. It terminates on
//! any Delaunay tetrahedralization (Edelsbrunner 1990), and the four
//! orientations of the final tetrahedron are its barycentric weights, never
//! negative because their signs are exact.
//!
//! Outside: the walk leaves through a hull face visible from the query. From
//! there a descent over visible hull faces finds the nearest hull point: on
//! a convex surface, a local minimum of the distance over the faces visible
//! from an outside point is the global one.

use glam::{DVec3, Vec3};

use super::predicates::orient;
use super::{Tetrahedralization, HULL};

/// The tetrahedron where the next walk starts: the one found by the previous
/// query. Keep one per moving object (or per thread); any value is valid for
/// any mesh, a good one only makes the walk shorter.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct LocateHint {
    tet: u32,
}

/// Interpolation weights of a query point.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Weights {
    /// Input indices of the probes to blend.
    pub indices: [u32; 4],
    /// Weights of the probes; they sum to 1. Inside the hull they are the
    /// barycentric coordinates (all in `[0, 1]`). Outside, the first three
    /// are the barycentrics of the nearest point on the hull, in the hull
    /// triangle `indices[..3]`, and `weights[3]` is 0 (`indices[3]` is the
    /// fourth probe of the tetrahedron behind that triangle). NaN for a
    /// non-finite query.
    pub weights: [f32; 4],
    /// Whether the query lies in the closed convex hull.
    pub inside: bool,
}

/// Where a walk ended.
enum Walk {
    /// In the closed tetrahedron, with the orientations of the query against
    /// each face (all `>= 0`).
    Inside { tet: u32, orient: [f64; 4] },
    /// Left tetrahedron `tet` through hull face `face`.
    Outside { tet: u32, face: u32 },
}

/// Jump-and-walk start points (Mücke, Saias and Zhu 1996): a coarse grid
/// over the bounding box, each cell holding the tetrahedron at its centre.
/// A query whose hint is farther away than its cell's tetrahedron starts
/// from the latter, so even incoherent queries walk only a few steps.
#[derive(Clone, Debug)]
pub(crate) struct SeedGrid {
    origin: DVec3,
    inv_cell: DVec3,
    dims: [u32; 3],
    tets: Vec<u32>,
}

/// Seed cells per distinct point: enough for walks of a few steps, few
/// enough that filling the grid costs little next to the construction.
const SEEDS_PER_POINT: f64 = 0.25;
/// Below this many distinct points a walk from anywhere takes a few steps, and seeding the grid
/// would cost more than it saves: greedy tetrahedralizes a probe's 15–30 neighbours for every
/// score and locates a few points in each.
const MIN_SEEDED: usize = 64;

impl SeedGrid {
    pub(crate) fn build(mesh: &Tetrahedralization, n_distinct: usize) -> SeedGrid {
        if n_distinct < MIN_SEEDED {
            return SeedGrid::one_cell();
        }
        let lo = mesh
            .points
            .iter()
            .copied()
            .fold(DVec3::INFINITY, DVec3::min);
        let hi = mesh
            .points
            .iter()
            .copied()
            .fold(DVec3::NEG_INFINITY, DVec3::max);
        let extent = (hi - lo).max(DVec3::splat(f64::MIN_POSITIVE));
        let side = cube_side(extent, (n_distinct as f64 * SEEDS_PER_POINT).max(1.0));
        let dims = (extent / side).ceil().max(DVec3::ONE).as_uvec3().to_array();
        let cell = extent / DVec3::from(dims.map(f64::from));
        let mut tets = Vec::with_capacity(dims.iter().product::<u32>() as usize);
        let mut tet = 0;
        // Raster order, so each walk starts next door.
        for z in 0..dims[2] {
            for y in 0..dims[1] {
                for x in 0..dims[0] {
                    let centre = lo + (DVec3::new(x as f64, y as f64, z as f64) + 0.5) * cell;
                    tet = match mesh.walk(centre, tet) {
                        Walk::Inside { tet, .. } | Walk::Outside { tet, .. } => tet,
                    };
                    tets.push(tet);
                }
            }
        }
        SeedGrid {
            origin: lo,
            inv_cell: 1.0 / cell,
            dims,
            tets,
        }
    }

    /// A grid of one cell, seeded with tetrahedron 0.
    pub(crate) fn one_cell() -> SeedGrid {
        SeedGrid {
            origin: DVec3::ZERO,
            inv_cell: DVec3::ZERO,
            dims: [1; 3],
            tets: vec![0],
        }
    }

    /// The seed of the cell containing `q` (clamped to the grid).
    fn seed(&self, q: DVec3) -> u32 {
        let c = ((q - self.origin) * self.inv_cell).floor();
        let [x, y, z] = [0, 1, 2].map(|k| c[k].clamp(0.0, (self.dims[k] - 1) as f64) as u32);
        self.tets[((z * self.dims[1] + y) * self.dims[0] + x) as usize]
    }
}

/// Side of cubic cells tiling a box of size `extent` in about `cells` cells;
/// an axis thinner than a cell gets one layer.
pub(crate) fn cube_side(extent: DVec3, cells: f64) -> f64 {
    let mut e = extent.to_array();
    e.sort_unstable_by(|a, b| b.total_cmp(a));
    let side3 = (e[0] * e[1] * e[2] / cells).cbrt();
    let side2 = (e[0] * e[1] / cells).sqrt();
    if side3 <= e[2] {
        side3
    } else if side2 <= e[1] {
        side2
    } else {
        e[0] / cells
    }
}

impl Tetrahedralization {
    /// Interpolation weights at `p`, walking from `hint` and updating it.
    pub fn locate(&self, p: Vec3, hint: &mut LocateHint) -> Weights {
        let q = p.as_dvec3();
        let hinted = if (hint.tet as usize) < self.tets.len() {
            hint.tet
        } else {
            0
        };
        if !q.is_finite() {
            return Weights {
                indices: self.tets[hinted as usize],
                weights: [f32::NAN; 4],
                inside: false,
            };
        }
        let seed = self.seeds.seed(q);
        let near = |t: u32| self.point(self.tets[t as usize][0]).distance_squared(q);
        let start = if near(seed) < near(hinted) {
            seed
        } else {
            hinted
        };
        match self.walk(q, start) {
            Walk::Inside { tet, orient } => {
                hint.tet = tet;
                let sum: f64 = orient.iter().sum();
                Weights {
                    indices: self.tets[tet as usize],
                    weights: orient.map(|o| (o / sum) as f32),
                    inside: true,
                }
            }
            Walk::Outside { face, .. } => self.project_on_hull(q, face, hint),
        }
    }

    /// [`locate`](Self::locate) for many points, in order, each walk starting
    /// where the previous ended (or at a grid seed, if nearer). Queries only
    /// read the mesh: to run them in parallel, give each chunk of points its
    /// own [`LocateHint`].
    pub fn locate_all(&self, points: &[Vec3]) -> Vec<Weights> {
        let mut hint = LocateHint::default();
        points.iter().map(|&p| self.locate(p, &mut hint)).collect()
    }

    /// Visibility walk from tetrahedron `t` towards `q`.
    fn walk(&self, q: DVec3, mut t: u32) -> Walk {
        let mut entry = 4; // The face we came through; `q` is known to be on its inner side.
        'walk: loop {
            let v = self.tets[t as usize].map(|i| self.point(i));
            let mut orient = [0.0; 4];
            for (i, o) in orient.iter_mut().enumerate() {
                if i == entry {
                    continue;
                }
                *o = face_orient(v, i, q);
                if *o < 0.0 {
                    let next = self.adjacency[t as usize][i];
                    if next & HULL != 0 {
                        return Walk::Outside {
                            tet: t,
                            face: next & !HULL,
                        };
                    }
                    entry = self.adjacency[next as usize]
                        .iter()
                        .position(|&n| n == t)
                        .unwrap_or(4);
                    t = next;
                    continue 'walk;
                }
            }
            if entry < 4 {
                orient[entry] = face_orient(v, entry, q);
            }
            return Walk::Inside { tet: t, orient };
        }
    }

    /// Weights at the point of the hull nearest to `q`, which lies strictly
    /// beyond hull face `start`; `hint` gets the tetrahedron behind the
    /// nearest face.
    ///
    /// Descends over visible faces: from the nearest point of the current
    /// face, look at the faces sharing its feature (the edge or vertex it
    /// lies on; none if it is interior) and move to the nearest visible one
    /// while that is strictly nearer.
    fn project_on_hull(&self, q: DVec3, start: u32, hint: &mut LocateHint) -> Weights {
        let (mut face, (mut bary, mut dist2)) = (start, self.closest_on_face(q, start));
        loop {
            // The vertices spanning the feature the nearest point lies on.
            let mut on = [0; 3];
            let mut n_on = 0;
            for (v, w) in self.hull_faces[face as usize].into_iter().zip(bary) {
                if w > 0.0 {
                    on[n_on] = v;
                    n_on += 1;
                }
            }
            let on = &on[..n_on];
            let mut nearer = None;
            if on.len() < 3 {
                for &g in self.hull_ring(on[0]) {
                    let shares_feature = on.iter().all(|v| self.hull_faces[g as usize].contains(v));
                    if g == face || !shares_feature || !self.sees(q, g) {
                        continue;
                    }
                    let (bg, d2) = self.closest_on_face(q, g);
                    if d2 < dist2 {
                        (bary, dist2, nearer) = (bg, d2, Some(g));
                    }
                }
            }
            match nearer {
                Some(g) => face = g,
                None => break,
            }
        }
        let [a, b, c] = self.hull_faces[face as usize];
        hint.tet = self.hull_tets[face as usize];
        let opposite = self.tets[hint.tet as usize]
            .into_iter()
            .find(|v| ![a, b, c].contains(v))
            .unwrap_or(a);
        Weights {
            indices: [a, b, c, opposite],
            weights: [bary[0] as f32, bary[1] as f32, bary[2] as f32, 0.0],
            inside: false,
        }
    }

    /// Is `q` strictly beyond the plane of hull face `f`?
    fn sees(&self, q: DVec3, f: u32) -> bool {
        let [a, b, c] = self.hull_faces[f as usize].map(|i| self.point(i));
        orient(a, b, c, q) < 0.0
    }

    fn closest_on_face(&self, q: DVec3, f: u32) -> ([f64; 3], f64) {
        let [a, b, c] = self.hull_faces[f as usize].map(|i| self.point(i));
        let bary = closest_on_triangle(q, a, b, c);
        let x = a * bary[0] + b * bary[1] + c * bary[2];
        (bary, x.distance_squared(q))
    }
}

/// `orient` of tetrahedron `v` with vertex `i` replaced by `q`: positive when
/// `q` is on the same side of face `i` as vertex `i`.
#[inline]
fn face_orient(v: [DVec3; 4], i: usize, q: DVec3) -> f64 {
    let mut r = v;
    r[i] = q;
    orient(r[0], r[1], r[2], r[3])
}

/// Barycentric coordinates of the point of triangle `abc` nearest to `p`
/// (Ericson, *Real-Time Collision Detection*, §5.1.5).
pub(crate) fn closest_on_triangle(p: DVec3, a: DVec3, b: DVec3, c: DVec3) -> [f64; 3] {
    let (ab, ac, ap) = (b - a, c - a, p - a);
    let (d1, d2) = (ab.dot(ap), ac.dot(ap));
    if d1 <= 0.0 && d2 <= 0.0 {
        return [1.0, 0.0, 0.0];
    }
    let bp = p - b;
    let (d3, d4) = (ab.dot(bp), ac.dot(bp));
    if d3 >= 0.0 && d4 <= d3 {
        return [0.0, 1.0, 0.0];
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        let v = d1 / (d1 - d3);
        return [1.0 - v, v, 0.0];
    }
    let cp = p - c;
    let (d5, d6) = (ab.dot(cp), ac.dot(cp));
    if d6 >= 0.0 && d5 <= d6 {
        return [0.0, 0.0, 1.0];
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        let w = d2 / (d2 - d6);
        return [1.0 - w, 0.0, w];
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && d4 - d3 >= 0.0 && d5 - d6 >= 0.0 {
        let w = (d4 - d3) / ((d4 - d3) + (d5 - d6));
        return [0.0, 1.0 - w, w];
    }
    // Interior. Clamp rounding noise so the weights stay non-negative.
    let [va, vb, vc] = [va, vb, vc].map(|x| x.max(0.0));
    let denom = 1.0 / (va + vb + vc);
    [va * denom, vb * denom, vc * denom]
}
