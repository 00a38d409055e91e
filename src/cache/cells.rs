//! Spatial cells: the world-anchored cubes the cache hashes geometry in, and the footprint of
//! what an ELP's rays passed through.
//!
//! The space spans the geometry and the ELPs, so rays are followed until they leave it (beyond,
//! nothing can be hit) and every point where lights are evaluated lies in one of its cells.
//!
//! Cell `c` covers world metres `[c, c + 1) × size` on each axis, `size = cache.cell_elps ×
//! grid.spacing / split` (`split` = `cache.footprint_split`, lowered if the space would have
//! more than [`MAX_CELLS`]), so ELP cell `e` (the ELPs with `id.div_euclid(cell_elps) == e`) lies
//! inside the spatial cells `e × split ..= e × split + split − 1`, and an edit makes only the
//! footprints through its finer cells stale. A triangle belongs to every cell its bounding box
//! touches, widened by a margin larger than f32 rounding, and a cell's hash covers its triangles
//! (vertices, whether closed, material index) in scene order; what a material is (albedo,
//! emission, sidedness) matters only where a ray hit it, so footprints list the materials hit
//! instead. A ray's answer is a function of the triangles its reported segment touches (up to f32
//! rounding, less than the margin), and the footprint marks every cell the segment passes
//! through: each such triangle is within the margin of a segment point, so its widened box
//! holds that point's cell, which is marked (up to f64 rounding, far less again). So if no
//! footprint cell's hash changed, every answer is the same, ties included (two triangles tie only
//! where both contain the hit point, so both are in that point's cell, in the order hashed).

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
    /// Cells per ELP cell edge: `cache.footprint_split`, or less where that would make more than
    /// [`MAX_CELLS`].
    pub split: u32,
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
    /// lights are evaluated lies in the space): `split` per edge of an ELP cell of `elp_cell_m`
    /// metres, or the finest split below that keeps the space within [`MAX_CELLS`].
    pub fn new(scene: &Scene, also: Aabb, elp_cell_m: f64, split: u32) -> Result<CellSpace, TooManyCells> {
        let mut bounds = also;
        for t in scene.triangles.iter().filter(|t| is_traceable(&t.v)) {
            t.v.iter().for_each(|&p| bounds.grow(p));
        }
        let largest = bounds.min.abs().max(bounds.max.abs()).max_element() as f64;
        // f32 positions near `largest` are off by ~6e-8 of it; a millimetre covers the rest.
        let margin_m = 1e-3 + 1e-6 * if largest.is_finite() { largest } else { 0.0 };
        let mut split = split.max(1);
        loop {
            let mut space = CellSpace { size_m: elp_cell_m / split as f64, split, origin_m: scene.frame.origin_m, lo: IVec3::ONE, hi: IVec3::ZERO, margin_m };
            if bounds.is_empty() {
                return Ok(space);
            }
            let (lo, hi) = space.unclamped_range(bounds.min.as_dvec3(), bounds.max.as_dvec3());
            let count = (hi - lo + IVec3::ONE).as_i64vec3();
            let count = (count.x * count.y * count.z) as u64;
            if count <= MAX_CELLS {
                (space.lo, space.hi) = (lo, hi);
                return Ok(space);
            }
            if split == 1 {
                return Err(TooManyCells { count, size_m: space.size_m });
            }
            split -= 1;
        }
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

    /// Calls `f` with the index of every cell of the space the segment `origin + t·dir`,
    /// `t ∈ [0, t_end]`, passes through, in order: a 3D DDA (Amanatides & Woo) in f64. Each
    /// crossing is computed from its boundary, not accumulated, so a point of the segment is off
    /// its marked cell by f64 rounding at most.
    fn for_each_crossed(&self, origin: DVec3, dir: DVec3, t_end: f64, mut f: impl FnMut(u32)) {
        if self.is_empty() {
            return;
        }
        // Cell coordinates relative to `lo`: the space is [0, dims) on each axis.
        let inv_size = 1.0 / self.size_m;
        let q = (origin + self.origin_m) * inv_size - self.lo.as_dvec3();
        let v = dir * inv_size;
        let dims = self.dims();
        // Clip [0, t_end] to the space: nothing outside it can be hit.
        let (mut t0, mut t1) = (0.0f64, t_end);
        for a in 0..3 {
            if v[a] == 0.0 {
                if !(0.0..=dims[a] as f64).contains(&q[a]) {
                    return;
                }
                continue;
            }
            let (ta, tb) = (-q[a] / v[a], (dims[a] as f64 - q[a]) / v[a]);
            t0 = t0.max(ta.min(tb));
            t1 = t1.min(ta.max(tb));
        }
        if !(t0 <= t1) {
            return;
        }
        let start = q + v * t0;
        let mut cell = IVec3::new(floor(start.x), floor(start.y), floor(start.z)).clamp(IVec3::ZERO, dims - IVec3::ONE);
        let stride = IVec3::new(1, dims.x, dims.x * dims.y);
        let mut index = cell.dot(stride);
        let step = IVec3::new(sign(v.x), sign(v.y), sign(v.z));
        // The t at which the segment crosses into the next cell along axis `a` (∞ if it never does).
        let crossing = |a: usize, cell: IVec3| match step[a] {
            0 => f64::INFINITY,
            s => ((cell[a] + i32::from(s > 0)) as f64 - q[a]) / v[a],
        };
        let mut next = DVec3::new(crossing(0, cell), crossing(1, cell), crossing(2, cell));
        loop {
            f(index as u32);
            let a = if next.x <= next.y && next.x <= next.z { 0 } else if next.y <= next.z { 1 } else { 2 };
            // An axis the segment does not move along is never next unless none moves (∞).
            if !(next[a] <= t1) || step[a] == 0 {
                return;
            }
            cell[a] += step[a];
            if cell[a] < 0 || cell[a] >= dims[a] {
                return;
            }
            index += step[a] * stride[a];
            next[a] = crossing(a, cell);
        }
    }

    /// The index of the cell holding `p`, if the space has one.
    fn cell_of(&self, p: DVec3) -> Option<u32> {
        let c = (p + self.origin_m) / self.size_m;
        let c = IVec3::new(floor(c.x), floor(c.y), floor(c.z));
        (c.cmpge(self.lo).all() && c.cmple(self.hi).all()).then(|| self.index(c))
    }
}

fn sign(x: f64) -> i32 {
    i32::from(x > 0.0) - i32::from(x < 0.0)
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

/// A set of indices below a known bound (cells of a [`CellSpace`], materials), as a bitset: what
/// recording inserts into.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct IndexSet(pub Vec<u64>);

impl IndexSet {
    pub fn with_len(n: usize) -> IndexSet {
        IndexSet(vec![0; n.div_ceil(64)])
    }

    fn insert(&mut self, i: u32) {
        self.0[i as usize / 64] |= 1 << (i % 64);
    }

    fn union_with(&mut self, other: &IndexSet) {
        self.0.iter_mut().zip(&other.0).for_each(|(a, b)| *a |= b);
    }

    /// The indices in the set, ascending.
    pub fn iter(&self) -> impl Iterator<Item = u32> + '_ {
        self.0.iter().enumerate().flat_map(|(w, &word)| (0..64).filter(move |b| word >> b & 1 == 1).map(move |b| (w * 64 + b) as u32))
    }

    /// The set holding `indices` (a bitset just long enough).
    pub fn from_indices(indices: &[u32]) -> IndexSet {
        let mut set = IndexSet(vec![0; indices.iter().max().map_or(0, |&m| m as usize / 64 + 1)]);
        indices.iter().for_each(|&i| set.insert(i));
        set
    }

    /// The set as runs, a word at a time.
    pub fn runs(&self) -> CellRuns {
        let mut runs: Vec<(u32, u32)> = Vec::new();
        for (w, &word) in self.0.iter().enumerate() {
            let mut rest = word;
            while rest != 0 {
                let start = rest.trailing_zeros();
                // The zeros shifted in above bit 63 − start end the run at the word's end.
                let len = (!(rest >> start)).trailing_zeros();
                let (a, b) = (w as u32 * 64 + start, w as u32 * 64 + start + len);
                match runs.last_mut() {
                    Some(last) if last.1 == a => last.1 = b,
                    _ => runs.push((a, b)),
                }
                rest = rest.checked_shr(start + len).map_or(0, |r| r << (start + len));
            }
        }
        CellRuns(runs)
    }
}

/// A set of cell indices as ascending, disjoint, non-touching runs `start..end`: the form records
/// keep (footprints are mostly blobs of space, a few runs per row of cells, where a bitset over
/// the whole space would cost one bit per cell of it).
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct CellRuns(pub Vec<(u32, u32)>);

impl CellRuns {
    /// The cells, ascending.
    pub fn iter(&self) -> impl Iterator<Item = u32> + '_ {
        self.0.iter().flat_map(|&(start, end)| start..end)
    }

    /// The set as a bitset just long enough.
    pub fn to_set(&self) -> IndexSet {
        let mut set = IndexSet::with_len(self.0.last().map_or(0, |r| r.1 as usize));
        self.iter().for_each(|i| set.insert(i));
        set
    }
}

impl CellSpace {
    /// The cells of `set` in the space as local-frame boxes widened by the margin, one per row
    /// of cells a run covers (a light reaches the box iff it reaches one of its cells' boxes).
    pub fn boxes(&self, set: &CellRuns) -> Vec<(DVec3, DVec3)> {
        let (row, n) = (self.dims().x.max(1) as u32, self.len() as u32);
        let mut boxes = Vec::new();
        for &(start, end) in &set.0 {
            let (mut a, end) = (start.min(n), end.min(n));
            while a < end {
                let b = end.min((a / row + 1) * row);
                boxes.push((self.cell_box(self.coords(a)).0, self.cell_box(self.coords(b - 1)).1));
                a = b;
            }
        }
        boxes
    }
}

/// What a batch of ELPs' results depended on, recorded while tracing.
#[derive(Clone, Debug)]
pub struct Footprint<'a> {
    space: &'a CellSpace,
    /// The cells the rays' segments passed through.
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
}

impl Recorder for Footprint<'_> {
    fn absorb(&mut self, other: &Self) {
        self.rays.union_with(&other.rays);
        self.materials.union_with(&other.materials);
        self.lit.union_with(&other.lit);
        self.lit_outside |= other.lit_outside;
        self.escaped |= other.escaped;
    }

    fn segment(&mut self, ray: &Ray, t_end: f32) {
        self.space.for_each_crossed(ray.origin.as_dvec3(), ray.dir.as_dvec3(), t_end as f64, |c| self.rays.insert(c));
    }

    fn material(&mut self, index: u32) {
        self.materials.insert(index);
    }

    fn shading_point(&mut self, point: Vec3) {
        // The point's own cell is enough: reach is tested against cells widened by the margin.
        match self.space.cell_of(point.as_dvec3()) {
            Some(c) => self.lit.insert(c),
            None => self.lit_outside = true,
        }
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
        let space = CellSpace::new(&scene, Aabb::EMPTY, 1.0, 1).unwrap();
        // 4.0 is on a cell boundary: the margin takes in the next cell too.
        assert_eq!((space.lo, space.hi), (IVec3::ZERO, IVec3::new(3, 1, 4)));
        let hashes = hash_cells(&scene, &space);
        assert!(hashes.iter().all(|h| *h != EMPTY_CELL), "every cell of the box's bounds holds a face's box");
    }

    #[test]
    fn a_segment_marks_the_cells_it_crosses_and_stops_at_its_end() {
        let scene = scene_with_box([0.0; 3], [8.0, 1.0, 1.0]);
        // Cache cells of 2 m cut in 2: geometry cells of 1 m.
        let space = CellSpace::new(&scene, Aabb::EMPTY, 2.0, 2).unwrap();
        assert_eq!((space.size_m, space.split), (1.0, 2));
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
        assert_eq!(outside.rays.iter().count(), 0);
        outside.shading_point(Vec3::new(0.5, 0.5, 0.5));
        assert_eq!((outside.lit.iter().count(), outside.lit_outside), (1, false));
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
        let space = CellSpace::new(&sa, Aabb::EMPTY, 1.0, 1).unwrap();
        let (ha, hb) = (hash_cells(&sa, &space), hash_cells(&sb, &space));
        let changed: Vec<usize> = (0..ha.len()).filter(|&i| ha[i] != hb[i]).collect();
        let xs: Vec<i32> = changed.iter().map(|&i| i as i32 % space.dims().x + space.lo.x).collect();
        assert!(xs.iter().all(|&x| x == 2 || x == 6), "{xs:?}");
        assert!(xs.contains(&2) && xs.contains(&6));
    }

    #[test]
    fn a_split_too_fine_for_a_large_level_is_lowered() {
        // 400 × 40 × 400 m: 0.25 M cells of 2 m, 2 M of 1.33 m, 6.4 M of 1 m.
        let scene = scene_with_box([0.0; 3], [400.0, 40.0, 400.0]);
        let space = CellSpace::new(&scene, Aabb::EMPTY, 4.0, 4).unwrap();
        assert_eq!(space.split, 2);
        assert!(space.len() as u64 <= MAX_CELLS);
        assert!(CellSpace::new(&scene, Aabb::EMPTY, 0.25, 1).is_err(), "no split to lower");
    }

    #[test]
    fn bitsets_become_runs() {
        let set = IndexSet::from_indices(&[0, 1, 2, 5, 63, 64, 65, 127, 128, 200]);
        let runs = set.runs();
        assert_eq!(runs.0, [(0, 3), (5, 6), (63, 66), (127, 129), (200, 201)]);
        assert_eq!(runs.iter().collect::<Vec<_>>(), set.iter().collect::<Vec<_>>());
        assert_eq!(runs.to_set().runs(), runs);
        assert_eq!(IndexSet(vec![u64::MAX; 2]).runs().0, [(0, 128)]);
    }

    /// What footprints used to mark: the boxes of pieces shorter than a cell, widened.
    fn piece_boxes(space: &CellSpace, origin: DVec3, dir: DVec3, t_end: f64) -> std::collections::BTreeSet<u32> {
        let mut cells = std::collections::BTreeSet::new();
        let n = (t_end / (space.size_m - 3.0 * space.margin_m)).ceil().max(1.0) as usize;
        let at = |k: usize| origin + dir * (t_end * k as f64 / n as f64);
        for k in 1..=n {
            let (a, b) = (at(k - 1), at(k));
            space.for_each_in_box(a.min(b), a.max(b), |c| {
                cells.insert(c);
            });
        }
        cells
    }

    proptest::proptest! {
        /// Every point of a segment (sampled every 0.2 mm) is in a cell it marks, and it marks no
        /// more than the widened pieces of a cell did.
        #[test]
        fn a_segment_marks_every_cell_it_passes_through_and_no_more_than_pieces_did(
            origin in proptest::array::uniform3(-3.0f32..9.0),
            dir in proptest::array::uniform3(-1.0f32..1.0),
            flat in proptest::array::uniform3(proptest::bool::weighted(0.2)),
            t_end in 0.0f32..12.0,
            split in 1u32..4,
        ) {
            let dir = Vec3::from(dir) * Vec3::from(flat.map(|f| if f { 0.0 } else { 1.0 }));
            proptest::prop_assume!(dir.length() > 1e-3);
            let (origin, dir) = (Vec3::from(origin), dir.normalize());
            let scene = scene_with_box([0.0; 3], [6.0, 3.0, 5.0]);
            let space = CellSpace::new(&scene, Aabb::EMPTY, 2.0, split).unwrap();
            let mut f = Footprint::new(&space, 1);
            f.segment(&Ray::new(origin, dir), t_end);
            let marked: std::collections::BTreeSet<u32> = f.rays.iter().collect();
            let (o, d) = (origin.as_dvec3(), dir.as_dvec3());
            let samples = (t_end / 2e-4) as usize;
            for k in 0..=samples {
                let p = o + d * (t_end as f64 * k as f64 / samples.max(1) as f64);
                if let Some(c) = space.cell_of(p) {
                    proptest::prop_assert!(marked.contains(&c), "{p} in cell {c} not marked");
                }
            }
            let pieces = piece_boxes(&space, o, d, t_end as f64);
            proptest::prop_assert!(marked.is_subset(&pieces), "{:?} not in {pieces:?}", marked.difference(&pieces).collect::<Vec<_>>());
        }
    }
}
