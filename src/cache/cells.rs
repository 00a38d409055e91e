//! Spatial cells: the world-anchored cubes the cache hashes geometry in, and the footprint of
//! what an ELP's rays passed through.
//!
//! The space spans the geometry and the ELPs, so rays are followed until they leave it (beyond,
//! nothing can be hit) and every point where lights are evaluated lies in one of its cells.
//!
//! Cell `c` covers world metres `[c, c + 1) × size` on each axis, `size = cache.cell_elps ×
//! grid.spacing`, so ELP cell `c` (the ELPs with `id.div_euclid(cell_elps) == c`) lies inside
//! spatial cell `c`. A triangle belongs to every cell its bounding box touches, widened by a
//! margin larger than f32 rounding, and a cell's hash covers its triangles (vertices, whether
//! closed, material index) in scene order; what a material is (albedo, emission, sidedness)
//! matters only where a ray hit it, so footprints list the materials hit instead. A
//! ray's answer is a function of the triangles its reported segment touches, and the footprint
//! marks every cell that segment's widened boxes touch: a superset. So if no footprint cell's
//! hash changed, every answer is the same, ties included (two triangles tie only where both
//! contain the hit point, so both are in that point's cell, in the order hashed).

use crate::scene::{Aabb, Scene};
use crate::trace::Ray;
use crate::transport::Recorder;
use glam::{DVec3, IVec3, Vec3};
use rayon::prelude::*;

/// More cells than this in a scene's bounds: the cache is not used (its footprints would be
/// larger than the results they guard).
pub const MAX_CELLS: u64 = 1 << 20;

/// Hash of a cell no triangle touches.
pub const EMPTY_CELL: [u8; 32] = [0; 32];

/// The cells over a scene's geometry.
#[derive(Clone, Debug)]
pub struct CellSpace {
    /// Edge of a cell, metres.
    pub size_m: f64,
    origin_m: DVec3,
    /// Inclusive range of the cells that hold geometry (`lo > hi` on some axis when none does).
    pub lo: IVec3,
    pub hi: IVec3,
    /// Margin by which boxes are widened before they are mapped to cells, metres.
    margin_m: f64,
}

#[derive(Debug, thiserror::Error)]
#[error("the scene's bounds span {count} cache cells of {size_m} m, more than {MAX_CELLS}; raise `cache.cell_elps`")]
pub struct TooManyCells {
    pub count: u64,
    pub size_m: f64,
}

impl CellSpace {
    /// The cells over the scene's geometry and `also` (the ELPs' box, so every point where
    /// lights are evaluated lies in the space).
    pub fn new(scene: &Scene, also: Aabb, size_m: f64) -> Result<CellSpace, TooManyCells> {
        let mut bounds = also;
        for t in scene.triangles.iter().filter(|t| is_traceable(&t.v)) {
            t.v.iter().for_each(|&p| bounds.grow(p));
        }
        let largest = bounds.min.abs().max(bounds.max.abs()).max_element() as f64;
        // f32 positions near `largest` are off by ~6e-8 of it; a millimetre covers the rest.
        let margin_m = 1e-3 + 1e-6 * if largest.is_finite() { largest } else { 0.0 };
        let mut space = CellSpace { size_m, origin_m: scene.frame.origin_m, lo: IVec3::ONE, hi: IVec3::ZERO, margin_m };
        if bounds.is_empty() {
            return Ok(space);
        }
        let (lo, hi) = space.unclamped_range(bounds.min.as_dvec3(), bounds.max.as_dvec3());
        let count = (hi - lo + IVec3::ONE).as_i64vec3();
        let count = (count.x * count.y * count.z) as u64;
        if count > MAX_CELLS {
            return Err(TooManyCells { count, size_m });
        }
        (space.lo, space.hi) = (lo, hi);
        Ok(space)
    }

    pub fn dims(&self) -> IVec3 {
        (self.hi - self.lo + IVec3::ONE).max(IVec3::ZERO)
    }

    pub fn len(&self) -> usize {
        let d = self.dims();
        (d.x * d.y * d.z) as usize
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The coordinates of the cell with index `i`.
    pub fn coords(&self, i: u32) -> IVec3 {
        let d = self.dims();
        let i = i as i32;
        self.lo + IVec3::new(i % d.x, i / d.x % d.y, i / (d.x * d.y))
    }

    fn index(&self, c: IVec3) -> u32 {
        let d = self.dims();
        let r = c - self.lo;
        ((r.z * d.y + r.y) * d.x + r.x) as u32
    }

    /// The origin of the local frame, metres: the cells are anchored to the world through it.
    pub fn origin_m(&self) -> DVec3 {
        self.origin_m
    }

    /// Cells touched by the local-frame box `min..=max` widened by the margin, not clamped.
    fn unclamped_range(&self, min: DVec3, max: DVec3) -> (IVec3, IVec3) {
        let cell = |p: DVec3| {
            let c = (p + self.origin_m) / self.size_m;
            IVec3::new(floor(c.x), floor(c.y), floor(c.z))
        };
        (cell(min - self.margin_m), cell(max + self.margin_m))
    }

    /// Indices of the cells the widened box `min..=max` touches, in the space.
    fn for_each_in_box(&self, min: DVec3, max: DVec3, mut f: impl FnMut(u32)) {
        let (lo, hi) = self.unclamped_range(min, max);
        let (lo, hi) = (lo.max(self.lo), hi.min(self.hi));
        for z in lo.z..=hi.z {
            for y in lo.y..=hi.y {
                for x in lo.x..=hi.x {
                    f(self.index(IVec3::new(x, y, z)));
                }
            }
        }
    }

    /// Cell `c` as a local-frame box, widened by the margin.
    pub fn cell_box(&self, c: IVec3) -> (DVec3, DVec3) {
        let corner = |c: IVec3| c.as_dvec3() * self.size_m - self.origin_m;
        (corner(c) - self.margin_m, corner(c + IVec3::ONE) + self.margin_m)
    }

    /// The space as a local-frame box, widened by the margin.
    fn local_box(&self) -> (DVec3, DVec3) {
        (self.cell_box(self.lo).0, self.cell_box(self.hi).1)
    }
}

/// `x.floor()` as an i32 (saturating), without the libm call `f64::floor` compiles to on
/// baseline x86-64: this runs for every piece of every recorded ray.
fn floor(x: f64) -> i32 {
    let t = x as i32;
    t - i32::from((t as f64) > x)
}

/// The tracer leaves out triangles with a non-finite vertex: no ray can hit them.
fn is_traceable(v: &[Vec3; 3]) -> bool {
    v.iter().all(|p| p.is_finite())
}

/// The hash of every cell of `space` (indexed as the space indexes cells; [`EMPTY_CELL`] where no
/// triangle is): each covers, in scene order, its triangles' vertices, whether they are closed,
/// and their material index.
pub fn hash_cells(scene: &Scene, space: &CellSpace) -> Vec<[u8; 32]> {
    let mut pairs: Vec<(u32, u32)> = (0..scene.triangles.len() as u32)
        .into_par_iter()
        .filter(|&i| is_traceable(&scene.triangles[i as usize].v))
        .flat_map_iter(|i| {
            let t = &scene.triangles[i as usize];
            let (min, max) = t.v.iter().fold((DVec3::INFINITY, DVec3::NEG_INFINITY), |(lo, hi), p| (lo.min(p.as_dvec3()), hi.max(p.as_dvec3())));
            let mut cells = Vec::new();
            space.for_each_in_box(min, max, |c| cells.push((c, i)));
            cells
        })
        .collect();
    pairs.par_sort_unstable();
    let mut runs = Vec::new();
    let mut start = 0;
    for k in 1..=pairs.len() {
        if k == pairs.len() || pairs[k].0 != pairs[start].0 {
            runs.push(start..k);
            start = k;
        }
    }
    let hashed: Vec<(u32, [u8; 32])> = runs
        .into_par_iter()
        .map(|run| {
            let mut h = blake3::Hasher::new();
            for &(_, i) in &pairs[run.clone()] {
                h.update(&triangle_bytes(scene, i as usize));
            }
            (pairs[run.start].0, *h.finalize().as_bytes())
        })
        .collect();
    let mut hashes = vec![EMPTY_CELL; space.len()];
    for (cell, hash) in hashed {
        hashes[cell as usize] = hash;
    }
    hashes
}

/// What transport reads of triangle `i`: its vertices, whether it is closed, its material index.
fn triangle_bytes(scene: &Scene, i: usize) -> Vec<u8> {
    let t = &scene.triangles[i];
    let mut bytes: Vec<u8> = t.v.iter().flat_map(|v| v.to_array()).flat_map(f32::to_le_bytes).collect();
    bytes.push(u8::from(scene.closed[i]));
    bytes.extend(t.material.to_le_bytes());
    bytes
}

/// What transport reads of a material: albedo, emission, sidedness.
pub fn material_bytes(m: &crate::scene::Material) -> Vec<u8> {
    let mut bytes: Vec<u8> = [m.albedo, m.emission].iter().flat_map(|v| v.to_array()).flat_map(f32::to_le_bytes).collect();
    bytes.push(u8::from(m.double_sided));
    bytes
}

/// A set of indices below a known bound (cells of a [`CellSpace`], materials), as a bitset.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct IndexSet(pub Vec<u64>);

impl IndexSet {
    pub fn with_len(n: usize) -> IndexSet {
        IndexSet(vec![0; n.div_ceil(64)])
    }

    fn insert(&mut self, i: u32) {
        self.0[i as usize / 64] |= 1 << (i % 64);
    }

    pub fn union_with(&mut self, other: &IndexSet) {
        self.0.iter_mut().zip(&other.0).for_each(|(a, b)| *a |= b);
    }

    /// The indices in the set, ascending.
    pub fn iter(&self) -> impl Iterator<Item = u32> + '_ {
        self.0.iter().enumerate().flat_map(|(w, &word)| (0..64).filter(move |b| word >> b & 1 == 1).map(move |b| (w * 64 + b) as u32))
    }

    pub fn len(&self) -> usize {
        self.0.iter().map(|w| w.count_ones() as usize).sum()
    }

    /// The set holding `indices` (a bitset just long enough).
    pub fn from_indices(indices: &[u32]) -> IndexSet {
        let mut set = IndexSet(vec![0; indices.iter().max().map_or(0, |&m| m as usize / 64 + 1)]);
        indices.iter().for_each(|&i| set.insert(i));
        set
    }
}

/// What one ELP's (or one cell's) result depended on, recorded while tracing.
#[derive(Clone, Debug)]
pub struct Footprint<'a> {
    space: &'a CellSpace,
    /// The cells the rays' segments touched.
    pub rays: IndexSet,
    /// The materials of the triangles hit.
    pub materials: IndexSet,
    /// The cells holding a point where punctual lights were evaluated.
    pub lit: IndexSet,
    /// Lights were evaluated at a point outside the space (cannot happen for surface points or
    /// ELPs, which the space covers; kept so the rule stays conservative if it ever does).
    pub lit_outside: bool,
    /// A path left the level (saw the sky).
    pub escaped: bool,
}

impl<'a> Footprint<'a> {
    pub fn new(space: &'a CellSpace, n_materials: usize) -> Footprint<'a> {
        let cells = || IndexSet::with_len(space.len());
        Footprint { space, rays: cells(), materials: IndexSet::with_len(n_materials), lit: cells(), lit_outside: false, escaped: false }
    }

    /// Adds `other`'s dependencies to these.
    pub fn absorb(&mut self, other: &Footprint) {
        self.rays.union_with(&other.rays);
        self.materials.union_with(&other.materials);
        self.lit.union_with(&other.lit);
        self.lit_outside |= other.lit_outside;
        self.escaped |= other.escaped;
    }
}

impl Recorder for Footprint<'_> {
    const RECORDS: bool = true;

    fn segment(&mut self, ray: &Ray, t_end: f32) {
        let space = self.space;
        if space.is_empty() {
            return;
        }
        let (origin, dir) = (ray.origin.as_dvec3(), ray.dir.as_dvec3());
        let (box_min, box_max) = space.local_box();
        // Clip [0, t_end] to the space: nothing outside it can be hit.
        let (mut t0, mut t1) = (0.0f64, t_end as f64);
        for axis in 0..3 {
            if dir[axis] == 0.0 {
                if origin[axis] < box_min[axis] || origin[axis] > box_max[axis] {
                    return;
                }
                continue;
            }
            let (ta, tb) = ((box_min[axis] - origin[axis]) / dir[axis], (box_max[axis] - origin[axis]) / dir[axis]);
            t0 = t0.max(ta.min(tb));
            t1 = t1.min(ta.max(tb));
        }
        if t0 > t1 {
            return;
        }
        // Pieces shorter than a cell less its margins touch at most two cells per axis.
        let piece = space.size_m - 3.0 * space.margin_m;
        let n = ((t1 - t0) / piece).ceil().max(1.0) as usize;
        let at = |k: usize| origin + dir * (t0 + (t1 - t0) * k as f64 / n as f64);
        let mut a = at(0);
        for k in 1..=n {
            let b = at(k);
            space.for_each_in_box(a.min(b), a.max(b), |c| self.rays.insert(c));
            a = b;
        }
    }

    fn material(&mut self, index: u32) {
        self.materials.insert(index);
    }

    fn shading_point(&mut self, point: Vec3) {
        let p = point.as_dvec3();
        let (lo, hi) = self.space.unclamped_range(p, p);
        self.lit_outside |= lo.cmplt(self.space.lo).any() || hi.cmpgt(self.space.hi).any();
        self.space.for_each_in_box(p, p, |c| self.lit.insert(c));
    }

    fn escaped(&mut self) {
        self.escaped = true;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::export::GltfBuilder;

    fn scene_with_box(min: [f32; 3], max: [f32; 3]) -> Scene {
        let mut b = GltfBuilder::new();
        b.add_box("box", min, max, None);
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("box.glb");
        std::fs::write(&path, b.to_glb()).unwrap();
        crate::scene::gltf::load(&path, 1.0).unwrap()
    }

    #[test]
    fn a_box_touches_the_cells_its_bounds_cover_plus_the_margin() {
        let scene = scene_with_box([0.5, 0.5, 0.5], [3.5, 1.5, 4.0]);
        let space = CellSpace::new(&scene, Aabb::EMPTY, 1.0).unwrap();
        // 4.0 is on a cell boundary: the margin takes in the next cell too.
        assert_eq!((space.lo, space.hi), (IVec3::ZERO, IVec3::new(3, 1, 4)));
        let hashes = hash_cells(&scene, &space);
        assert!(hashes.iter().all(|h| *h != EMPTY_CELL), "every cell of the box's bounds holds a face's box");
    }

    #[test]
    fn a_segment_marks_the_cells_it_crosses_and_stops_at_its_end() {
        let scene = scene_with_box([0.0; 3], [8.0, 1.0, 1.0]);
        let space = CellSpace::new(&scene, Aabb::EMPTY, 1.0).unwrap();
        let mut f = Footprint::new(&space, 1);
        f.segment(&Ray::new(Vec3::new(0.5, 0.5, 0.5), Vec3::X), 2.0);
        // The margin takes in the cells at -1, just outside the box's faces at 0.
        assert_eq!(space.lo, IVec3::splat(-1));
        let x = |i: &u32| *i as i32 % space.dims().x + space.lo.x;
        assert_eq!(f.rays.iter().map(|i| x(&i)).collect::<Vec<_>>(), [0, 1, 2]);
        let mut escaping = Footprint::new(&space, 1);
        escaping.segment(&Ray::new(Vec3::new(-5.0, 0.5, 0.5), Vec3::X), f32::INFINITY);
        assert_eq!(escaping.rays.iter().map(|i| x(&i)).collect::<Vec<_>>(), (-1..=8).collect::<Vec<_>>(), "clipped to the space");
        let mut outside = Footprint::new(&space, 1);
        outside.segment(&Ray::new(Vec3::new(0.5, 5.0, 0.5), Vec3::X), f32::INFINITY);
        assert_eq!(outside.rays.len(), 0);
        outside.shading_point(Vec3::new(0.5, 0.5, 0.5));
        assert_eq!((outside.lit.len(), outside.lit_outside), (1, false));
        outside.shading_point(Vec3::new(0.5, 9.0, 0.5));
        assert!(outside.lit_outside);
    }

    #[test]
    fn moving_a_box_changes_only_the_cells_it_left_and_entered() {
        let mut a = GltfBuilder::new();
        a.add_box("wall", [0.0; 3], [10.0, 1.0, 1.0], None);
        a.add_box("small", [2.2, 0.2, 0.2], [2.4, 0.4, 0.4], None);
        let mut b = GltfBuilder::new();
        b.add_box("wall", [0.0; 3], [10.0, 1.0, 1.0], None);
        b.add_box("small", [6.2, 0.2, 0.2], [6.4, 0.4, 0.4], None);
        let dir = tempfile::tempdir().unwrap();
        let load = |name: &str, g: &GltfBuilder| {
            let path = dir.path().join(name);
            std::fs::write(&path, g.to_glb()).unwrap();
            crate::scene::gltf::load(&path, 1.0).unwrap()
        };
        let (sa, sb) = (load("a.glb", &a), load("b.glb", &b));
        let space = CellSpace::new(&sa, Aabb::EMPTY, 1.0).unwrap();
        let (ha, hb) = (hash_cells(&sa, &space), hash_cells(&sb, &space));
        let changed: Vec<usize> = (0..ha.len()).filter(|&i| ha[i] != hb[i]).collect();
        let xs: Vec<i32> = changed.iter().map(|&i| i as i32 % space.dims().x + space.lo.x).collect();
        assert!(xs.iter().all(|&x| x == 2 || x == 6), "{xs:?}");
        assert!(xs.contains(&2) && xs.contains(&6));
    }
}
