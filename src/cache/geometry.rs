//! Triangle identity across edits, and the triangles an edit changed.
//!
//! A triangle is its content (vertices, material index, closedness): the cache remembers a
//! scene's triangles as a [`Table`] in scene order, and matches an old table to the current
//! scene by content. A triangle that moved is a different triangle (the old one left, a new one
//! came), so a re-export that reorders nodes, or an insertion elsewhere in the file, keeps every
//! other triangle's identity.
//!
//! The tracer breaks an exact tie by the triangles' [`tie_key`] (a hash of their vertices),
//! and only between equal keys (copies of one triangle) by index, so the order of triangles in
//! the file matters only among those: of the matched triangles whose key the scene holds more
//! than once, those outside a longest run whose order is kept (a longest increasing
//! subsequence of their new indices) count as changed. A re-export that reorders nodes keeps
//! every other triangle.

use crate::scene::Scene;
use crate::trace::{tie_key, Ray};
use glam::{DVec3, Vec3, Vec4};
use rustc_hash::{FxHashMap, FxHashSet};

/// Marks a triangle of an old table that has no counterpart in the current scene.
pub const GONE: u32 = u32::MAX;

/// What the cache knows a triangle by: its vertices, its material index and whether it is
/// closed (what transport reads of it besides the material's content). A triangle whose
/// material is reassigned is a changed triangle, so a tape's hit triangles name their
/// materials through the table it was proven valid for.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Entry {
    pub v: [Vec3; 3],
    pub material: u32,
    pub closed: bool,
}

impl Entry {
    fn bits(&self) -> [u32; 11] {
        let mut out = [0; 11];
        for (k, c) in self.v.iter().flat_map(|p| p.to_array()).enumerate() {
            out[k] = c.to_bits();
        }
        out[9] = self.material;
        out[10] = u32::from(self.closed);
        out
    }

    /// A hash of [`Entry::bits`]: the vertices' tie key with the material and closedness mixed
    /// in. Equal entries have equal keys (unequal ones may too).
    fn key(&self) -> u64 {
        tie_key(&self.v) ^ (u64::from(self.material) << 1 | u64::from(self.closed)).wrapping_mul(0x9e37_79b9_7f4a_7c15)
    }
}

/// A scene's triangles as the cache remembers them, in scene order.
#[derive(Clone, Debug, PartialEq)]
pub struct Table {
    /// blake3 of the encoded entries (first 16 bytes): names the table in the store.
    pub id: [u8; 16],
    pub entries: Vec<Entry>,
}

impl Table {
    pub fn of(scene: &Scene) -> Table {
        Table::new(scene.triangles.iter().zip(&scene.closed).map(|(t, &closed)| Entry { v: t.v, material: t.material, closed }).collect())
    }

    pub fn new(entries: Vec<Entry>) -> Table {
        let bytes = encode(&entries);
        Table { id: super::store::checksum(&bytes), entries }
    }

    /// Per entry: nine little-endian f32, the u32 material index, a u8 closed flag.
    pub fn encode(&self) -> Vec<u8> {
        encode(&self.entries)
    }

    /// `None` unless `bytes` is a whole table whose hash is `id`.
    pub fn decode(id: [u8; 16], bytes: &[u8]) -> Option<Table> {
        if !bytes.len().is_multiple_of(ENTRY_BYTES) || super::store::checksum(bytes) != id {
            return None;
        }
        let f = |c: &[u8]| f32::from_le_bytes(c.try_into().expect("4 bytes"));
        let entries = bytes
            .chunks_exact(ENTRY_BYTES)
            .map(|t| {
                let p = |k: usize| Vec3::new(f(&t[12 * k..12 * k + 4]), f(&t[12 * k + 4..12 * k + 8]), f(&t[12 * k + 8..12 * k + 12]));
                Entry { v: [p(0), p(1), p(2)], material: u32::from_le_bytes(t[36..40].try_into().expect("4 bytes")), closed: t[40] != 0 }
            })
            .collect();
        Some(Table { id, entries })
    }
}

const ENTRY_BYTES: usize = 41;

fn encode(entries: &[Entry]) -> Vec<u8> {
    let mut out = Vec::with_capacity(entries.len() * ENTRY_BYTES);
    for e in entries {
        e.v.iter().flat_map(|p| p.to_array()).for_each(|c| out.extend(c.to_le_bytes()));
        out.extend(e.material.to_le_bytes());
        out.push(u8::from(e.closed));
    }
    out
}

/// How an old table's triangles map to the current scene's, and where the changed ones are.
pub struct Change {
    /// Old index → current index, or [`GONE`].
    pub remap: Vec<u32>,
    /// Every triangle that stayed kept its index (a node moved in place, say): the remap changes
    /// only what names a triangle that left.
    pub kept_places: bool,
    /// The boxes of every triangle that left (old position) or came (new position).
    pub dirty: Dirty,
}

impl Change {
    /// Nothing changed: every triangle is itself.
    pub fn none(table: &Table) -> Change {
        Change { remap: (0..table.entries.len() as u32).collect(), kept_places: true, dirty: Dirty::default() }
    }
}

/// Matches `old` against `new` (see the module doc). `margin` widens the changed triangles'
/// boxes (metres, more than f32 rounding at the scene's scale).
pub fn change(old: &Table, new: &Table, margin: f32) -> Change {
    // Most edits leave a long run of entries in place at the start, which the rule pairs with
    // themselves (each is then the first unpaired equal entry): compared, not hashed.
    let same = old.entries.iter().zip(&new.entries).take_while(|(a, b)| a.bits() == b.bits()).count();
    change_after(old, new, same, margin)
}

/// [`change`], given that the first `same` entries of `old` and `new` are equal.
fn change_after(old: &Table, new: &Table, same: usize, margin: f32) -> Change {
    let (mut remap, mut in_new) = pair_equal(old, new, same, Entry::key);
    // The paired entries whose tie key two or more of `new`'s triangles share (few, mostly
    // none) keep their order; those of the leading run keep theirs whatever the rest does (every
    // later entry pairs past them), so only the others are looked at.
    let mut matched: Vec<usize> = (same..remap.len()).filter(|&i| remap[i] != GONE).collect();
    if !matched.is_empty() {
        let mut seen = FxHashSet::with_capacity_and_hasher(new.entries.len(), Default::default());
        let twice: FxHashSet<u64> = new.entries.iter().map(|e| tie_key(&e.v)).filter(|&k| !seen.insert(k)).collect();
        matched.retain(|&i| !twice.is_empty() && twice.contains(&tie_key(&old.entries[i].v)));
    }
    let keep = longest_increasing(&matched.iter().map(|&i| remap[i]).collect::<Vec<_>>());
    let mut kept = vec![false; matched.len()];
    keep.iter().for_each(|&k| kept[k] = true);
    for (k, &i) in matched.iter().enumerate() {
        if !kept[k] {
            in_new[remap[i] as usize] = false;
            remap[i] = GONE;
        }
    }
    let left = (0..old.entries.len()).filter(|&i| remap[i] == GONE).map(|i| &old.entries[i].v);
    let came = (0..new.entries.len()).filter(|&j| !in_new[j]).map(|j| &new.entries[j].v);
    let dirty = Dirty::new(left.chain(came), margin);
    let kept_places = remap.iter().enumerate().all(|(i, &j)| j == GONE || j == i as u32);
    Change { remap, kept_places, dirty }
}

/// Pairs equal entries in scene order: the first of `new` for the first of `old`, ... Old index
/// → new index or [`GONE`], and which of `new` were paired; the first `same` entries of both are
/// equal, so they pair with themselves. `key` must give equal entries equal keys; entries of one
/// key that are not equal are told apart along its chain.
fn pair_equal(old: &Table, new: &Table, same: usize, key: impl Fn(&Entry) -> u64) -> (Vec<u32>, Vec<bool>) {
    // Per key, `first` holds the first unpaired entry of `new`, and `next` chains the others of
    // that key in order.
    let mut first: FxHashMap<u64, u32> = FxHashMap::with_capacity_and_hasher(new.entries.len() - same, Default::default());
    let mut next = vec![GONE; new.entries.len()];
    for (i, e) in new.entries.iter().enumerate().skip(same).rev() {
        if let Some(previous) = first.insert(key(e), i as u32) {
            next[i] = previous;
        }
    }
    let mut paired = vec![false; new.entries.len()];
    paired[..same].fill(true);
    let rest = old.entries[same..].iter().map(|e| {
        let Some(head) = first.get_mut(&key(e)) else { return GONE };
        let bits = e.bits();
        let mut j = *head;
        while j != GONE && (paired[j as usize] || new.entries[j as usize].bits() != bits) {
            j = next[j as usize];
        }
        if j != GONE {
            paired[j as usize] = true;
            while *head != GONE && paired[*head as usize] {
                *head = next[*head as usize];
            }
        }
        j
    });
    let remap = (0..same as u32).chain(rest).collect();
    (remap, paired)
}

/// Positions (into `seq`) of a longest strictly increasing subsequence (patience sorting).
fn longest_increasing(seq: &[u32]) -> Vec<usize> {
    let mut tails: Vec<usize> = Vec::new();
    let mut parent = vec![usize::MAX; seq.len()];
    for (i, &x) in seq.iter().enumerate() {
        let at = tails.partition_point(|&t| seq[t] < x);
        if at > 0 {
            parent[i] = tails[at - 1];
        }
        if at == tails.len() {
            tails.push(i);
        } else {
            tails[at] = i;
        }
    }
    let mut out = Vec::with_capacity(tails.len());
    let mut i = tails.last().copied().unwrap_or(usize::MAX);
    while i != usize::MAX {
        out.push(i);
        i = parent[i];
    }
    out.reverse();
    out
}

/// The widened boxes of changed triangles, grouped by place so a ray tests a few groups first.
#[derive(Debug, Default)]
pub struct Dirty {
    groups: Vec<Group>,
    /// The box of every group in f32, widened past the rounding of a segment's end point
    /// ([`Dirty::touches`]' first test; empty with no group).
    bounds: (Vec3, Vec3),
}

#[derive(Debug)]
struct Group {
    bounds: (DVec3, DVec3),
    boxes: Vec<(DVec3, DVec3)>,
}

/// Edge of the cubes changed triangles are grouped by, metres.
const GROUP_M: f64 = 4.0;

impl Dirty {
    /// Boxes of `triangles` (those with a non-finite vertex can never be hit and are left out).
    pub fn new<'t>(triangles: impl Iterator<Item = &'t [Vec3; 3]>, margin: f32) -> Dirty {
        let margin = DVec3::splat(margin as f64);
        let mut boxes: Vec<([i64; 3], (DVec3, DVec3))> = triangles
            .filter(|v| v.iter().all(|p| p.is_finite()))
            .map(|v| {
                let (lo, hi) = v.iter().fold((DVec3::INFINITY, DVec3::NEG_INFINITY), |(lo, hi), p| (lo.min(p.as_dvec3()), hi.max(p.as_dvec3())));
                let c = ((lo + hi) * 0.5 / GROUP_M).floor();
                ([c.x as i64, c.y as i64, c.z as i64], (lo - margin, hi + margin))
            })
            .collect();
        boxes.sort_by_key(|b| b.0);
        let mut groups: Vec<Group> = Vec::new();
        let mut last = None;
        for (key, b) in boxes {
            match groups.last_mut() {
                Some(g) if last == Some(key) => {
                    g.bounds = (g.bounds.0.min(b.0), g.bounds.1.max(b.1));
                    g.boxes.push(b);
                }
                _ => groups.push(Group { bounds: b, boxes: vec![b] }),
            }
            last = Some(key);
        }
        Dirty::of_groups(groups)
    }

    fn of_groups(groups: Vec<Group>) -> Dirty {
        let (lo, hi) = groups.iter().fold((DVec3::INFINITY, DVec3::NEG_INFINITY), |(lo, hi), g| (lo.min(g.bounds.0), hi.max(g.bounds.1)));
        // A segment's end computed in f32 is off by a few ulps of its coordinates; this is far more.
        let slack = 1e-3 + 1e-5 * lo.abs().max(hi.abs()).max_element();
        let bounds = if groups.is_empty() { (Vec3::INFINITY, Vec3::NEG_INFINITY) } else { ((lo - slack).as_vec3(), (hi + slack).as_vec3()) };
        Dirty { groups, bounds }
    }

    /// Every box grown by `by` metres: a segment within `by` of one that touches none of
    /// these touches none of the boxes of `self`.
    pub fn widened(&self, by: f32) -> Dirty {
        let by = DVec3::splat(by as f64);
        let grow = |(lo, hi): (DVec3, DVec3)| (lo - by, hi + by);
        Dirty::of_groups(self.groups.iter().map(|g| Group { bounds: grow(g.bounds), boxes: g.boxes.iter().copied().map(grow).collect() }).collect())
    }

    /// Whether a closed ball overlaps the box of every changed triangle's widened box (a
    /// cheap test that rules out every segment inside the ball).
    pub fn near_ball(&self, centre: Vec3, radius: f32) -> bool {
        !self.groups.is_empty() && centre.clamp(self.bounds.0, self.bounds.1).distance(centre) <= radius * (1.0 + 1e-5) + 1e-5
    }

    pub fn is_empty(&self) -> bool {
        self.groups.is_empty()
    }

    /// Whether the box `lo..=hi` overlaps a changed triangle's widened box.
    pub fn meets(&self, (lo, hi): (Vec3, Vec3)) -> bool {
        let b = (lo.as_dvec3(), hi.as_dvec3());
        self.groups.iter().any(|g| overlap(g.bounds, b) && g.boxes.iter().any(|&c| overlap(c, b)))
    }

    /// [`Dirty::touches`] for the segment from `a` to `b`, most of which lie away from every
    /// change as the box of `a` and `b` shows (the end `a + (b − a)` computed is within a few ulps
    /// of `b`, far less than the bounds' slack).
    pub fn touches_segment(&self, a: Vec3, b: Vec3) -> bool {
        if !(a.min(b).cmple(self.bounds.1).all() && self.bounds.0.cmple(a.max(b)).all()) {
            return false;
        }
        self.touches(&Ray::from_surface(a, b - a), 1.0)
    }

    /// Whether the segment `ray.origin + t·ray.dir`, `t ∈ [0, t_end]`, touches a changed
    /// triangle's widened box: if not, no changed triangle can decide a query along it.
    pub fn touches(&self, ray: &Ray, t_end: f32) -> bool {
        if self.groups.is_empty() {
            return false;
        }
        // Most segments lie away from every change, which the box of their ends shows in f32;
        // an unbounded ray (toward the sun) whose direction leads away from the box, by signs.
        let end = ray.origin + ray.dir * t_end;
        let away = match end.is_finite() {
            true => !(ray.origin.min(end).cmple(self.bounds.1).all() && self.bounds.0.cmple(ray.origin.max(end)).all()),
            false => (0..3).any(|a| (ray.dir[a] >= 0.0 && ray.origin[a] > self.bounds.1[a]) || (ray.dir[a] <= 0.0 && ray.origin[a] < self.bounds.0[a])),
        };
        !away && slab_f32(ray.origin, ray.dir, ray.dir.recip(), t_end, self.bounds) && self.meets_exactly(ray, t_end)
    }

    /// [`Dirty::touches`] past its f32 filters: the segment against each changed box in f64.
    fn meets_exactly(&self, ray: &Ray, t_end: f32) -> bool {
        let (o, d, t_end) = (ray.origin.as_dvec3(), ray.dir.as_dvec3(), t_end as f64);
        // A bounded segment lies in the box of its ends: most miss a changed box by that alone,
        // without the slab test's divisions.
        let end = o + d * t_end;
        let ends = if end.is_finite() { (o.min(end), o.max(end)) } else { (DVec3::NEG_INFINITY, DVec3::INFINITY) };
        let meets = |b: &(DVec3, DVec3)| overlap(ends, *b) && slab(o, d, t_end, *b);
        self.groups.iter().any(|g| meets(&g.bounds) && g.boxes.iter().any(meets))
    }
}

/// [`Dirty::touches`] for the shadow rays toward one light from the many points of a walk: what
/// does not depend on the point is worked out once, and the points whose ray leads away from
/// every change (most) are told apart inline by a box.
pub struct ShadowTest<'d> {
    dirty: &'d Dirty,
    toward: Toward,
    /// The points the first test of [`Dirty::touches`] lets through (toward the sun: on an axis
    /// the ray climbs, those not above the changes' bounds, on one it descends those not below;
    /// toward a point light: those whose segment's box can overlap the bounds).
    points: (Vec3, Vec3),
}

enum Toward {
    /// Unbounded rays in this direction, and its reciprocal.
    Sun(Vec3, Vec3),
    /// Segments to this point.
    Point(Vec3),
}

impl Dirty {
    /// The test of rays from a point in direction `dir`, without end.
    pub fn rays_toward_sun(&self, dir: Vec3) -> ShadowTest<'_> {
        let (lo, hi) = self.bounds;
        let points = (Vec3::select(dir.cmple(Vec3::ZERO), lo, Vec3::NEG_INFINITY), Vec3::select(dir.cmpge(Vec3::ZERO), hi, Vec3::INFINITY));
        ShadowTest { dirty: self, toward: Toward::Sun(dir, dir.recip()), points }
    }

    /// The test of segments from a point to `light`, for the points within `reach` of it if
    /// that is given (farther ones cast no ray toward it).
    pub fn segments_to(&self, light: Vec3, reach: Option<f32>) -> ShadowTest<'_> {
        let (lo, hi) = self.bounds;
        let (mut from, mut to) = (Vec3::select(light.cmpge(lo), Vec3::NEG_INFINITY, lo), Vec3::select(light.cmple(hi), Vec3::INFINITY, hi));
        if let Some(reach) = reach {
            // Past this on an axis, the point's squared distance in f32 exceeds reach² whatever
            // its rounding, and the box's own rounding is within the absolute term.
            let r = reach as f64 * (1.0 + 1e-4) + 1e-4 + 1e-6 * light.abs().max_element() as f64;
            (from, to) = (from.max((light.as_dvec3() - r).as_vec3()), to.min((light.as_dvec3() + r).as_vec3()));
        }
        ShadowTest { dirty: self, toward: Toward::Point(light), points: (from, to) }
    }
}

impl ShadowTest<'_> {
    /// Whether the ray from `point`, a point inside `self.points`, touches a changed box: the
    /// same answer as [`Dirty::touches`] on it, or [`Dirty::touches_segment`].
    fn touches_past_box(&self, point: Vec3) -> bool {
        // The box is the first filter of each (the sign test, or the box of the segment's ends).
        match self.toward {
            Toward::Sun(dir, inv) => slab_f32(point, dir, inv, f32::INFINITY, self.dirty.bounds) && self.dirty.meets_exactly(&Ray::from_surface(point, dir), f32::INFINITY),
            Toward::Point(light) => self.dirty.touches(&Ray::from_surface(point, light - point), 1.0),
        }
    }
}

/// The shadow tests of a walk's lights, their point boxes four to a vector: a point outside
/// every box (most) is told apart with a few compares.
pub struct ShadowTests<'d> {
    tests: Vec<ShadowTest<'d>>,
    /// Per four tests: the boxes' low x, y, z and high x, y, z (lanes past the end hold empty boxes).
    lanes: Vec<[Vec4; 6]>,
}

impl<'d> ShadowTests<'d> {
    pub fn new(tests: Vec<ShadowTest<'d>>) -> ShadowTests<'d> {
        let lanes = tests
            .chunks(4)
            .map(|four| {
                let lane = |f: &dyn Fn(&ShadowTest) -> f32, empty: f32| Vec4::from_array(std::array::from_fn(|i| four.get(i).map_or(empty, f)));
                [
                    lane(&|t| t.points.0.x, f32::INFINITY),
                    lane(&|t| t.points.0.y, f32::INFINITY),
                    lane(&|t| t.points.0.z, f32::INFINITY),
                    lane(&|t| t.points.1.x, f32::NEG_INFINITY),
                    lane(&|t| t.points.1.y, f32::NEG_INFINITY),
                    lane(&|t| t.points.1.z, f32::NEG_INFINITY),
                ]
            })
            .collect();
        ShadowTests { tests, lanes }
    }

    /// Whether the ray from `point` of some test `i` that `admits(i)` touches a changed box:
    /// the answer of [`Dirty::touches`] on it, or of [`Dirty::touches_segment`].
    #[inline]
    pub fn any_touches(&self, point: Vec3, admits: impl Fn(usize) -> bool) -> bool {
        let (x, y, z) = (Vec4::splat(point.x), Vec4::splat(point.y), Vec4::splat(point.z));
        self.lanes.iter().enumerate().any(|(c, l)| {
            let inside = x.cmpge(l[0]) & y.cmpge(l[1]) & z.cmpge(l[2]) & x.cmple(l[3]) & y.cmple(l[4]) & z.cmple(l[5]);
            let mut mask = inside.bitmask();
            while mask != 0 {
                let i = 4 * c + mask.trailing_zeros() as usize;
                mask &= mask - 1;
                if admits(i) && self.tests[i].touches_past_box(point) {
                    return true;
                }
            }
            false
        })
    }
}

/// [`slab`] in f32 against the bounds of every change, which most segments whose ends' box
/// overlaps them still miss (long segments across the level). Conservative: each distance along
/// the segment is off by a few ulps of itself, a point at it by far less than the bounds' slack,
/// and the far distances are stretched past that besides.
#[inline]
fn slab_f32(o: Vec3, d: Vec3, inv: Vec3, t_end: f32, (lo, hi): (Vec3, Vec3)) -> bool {
    const STRETCH: f32 = 1.0 + 1e-5;
    let (mut t0, mut t1) = (0.0f32, t_end * STRETCH);
    for a in 0..3 {
        if d[a] == 0.0 {
            if o[a] < lo[a] || o[a] > hi[a] {
                return false;
            }
            continue;
        }
        let (ta, tb) = ((lo[a] - o[a]) * inv[a], (hi[a] - o[a]) * inv[a]);
        t0 = t0.max(ta.min(tb));
        t1 = t1.min(ta.max(tb) * STRETCH);
        if t0 > t1 {
            return false;
        }
    }
    true
}

/// Whether two closed boxes share a point.
fn overlap(a: (DVec3, DVec3), b: (DVec3, DVec3)) -> bool {
    a.0.cmple(b.1).all() && b.0.cmple(a.1).all()
}

/// Whether the segment meets the closed box `lo..=hi`. Conservative under rounding: the boxes
/// are widened far beyond it.
fn slab(o: DVec3, d: DVec3, t_end: f64, (lo, hi): (DVec3, DVec3)) -> bool {
    let (mut t0, mut t1) = (0.0f64, t_end);
    for a in 0..3 {
        if d[a] == 0.0 {
            if o[a] < lo[a] || o[a] > hi[a] {
                return false;
            }
            continue;
        }
        let (ta, tb) = ((lo[a] - o[a]) / d[a], (hi[a] - o[a]) / d[a]);
        t0 = t0.max(ta.min(tb));
        t1 = t1.min(ta.max(tb));
        if t0 > t1 {
            return false;
        }
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        /// The f32 tests in front of the exact one only ever drop segments that miss every box
        /// (segments toward and grazing a small changed box at up to a kilometre, and rays
        /// without an end), and the walk's shadow tests, four lights at a time, answer as the
        /// tests they stand for.
        #[test]
        fn a_segment_that_meets_a_changed_box_is_never_dropped_and_the_walk_s_tests_agree(
            centre in prop::array::uniform3(-1000.0f32..1000.0), size in 0.01f32..2.0,
            from in prop::array::uniform3(-1.0f32..1.0), reach in 0.0f32..50.0,
            towards in prop::array::uniform3(0.0f32..1.0), face in 0usize..6,
            past in prop_oneof![Just(1.0f32), 0.999f32..1.001, 0.5f32..1.5], unbounded: bool,
        ) {
            let c = Vec3::from(centre);
            let v = [c, c + Vec3::new(size, 0.0, 0.0), c + Vec3::new(0.0, size, size)];
            let dirty = Dirty::new(std::iter::once(&v), 0.0);
            let a = c + Vec3::from(from).normalize_or(Vec3::X) * reach * size * 20.0;
            // Toward a point on a face of the triangle's box, stopping at it, just short of it
            // or past it.
            let mut on = Vec3::from(towards);
            on[face % 3] = (face / 3) as f32;
            let target = c + on * size;
            let b = a + (target - a) * past;
            let ray = Ray::from_surface(a, b - a);
            let t_end = if unbounded { f32::INFINITY } else { 1.0 };
            let (o, d) = (ray.origin.as_dvec3(), ray.dir.as_dvec3());
            let end = o + d * t_end as f64;
            let ends = if end.is_finite() { (o.min(end), o.max(end)) } else { (DVec3::NEG_INFINITY, DVec3::INFINITY) };
            let exact = dirty.groups.iter().flat_map(|g| &g.boxes).any(|b| overlap(ends, *b) && slab(o, d, t_end as f64, *b));
            prop_assert!(!exact || dirty.touches(&ray, t_end));
            if !unbounded {
                prop_assert!(!exact || dirty.touches_segment(a, b));
            }
            // The walk's shadow tests answer as those they stand for, a light before and past
            // the box, the sun in the segment's direction.
            let sun = (b - a).normalize_or(Vec3::Y);
            let tests = ShadowTests::new(vec![dirty.segments_to(b, None), dirty.segments_to(a, None), dirty.rays_toward_sun(sun), dirty.segments_to(b, None), dirty.rays_toward_sun(-sun)]);
            let answers: Vec<bool> = (0..5).map(|k| tests.any_touches(a, |i| i == k)).collect();
            let direct = [dirty.touches_segment(a, b), dirty.touches_segment(a, a), dirty.touches(&Ray::from_surface(a, sun), f32::INFINITY), dirty.touches_segment(a, b), dirty.touches(&Ray::from_surface(a, -sun), f32::INFINITY)];
            prop_assert_eq!(answers, direct.to_vec());
        }
    }

    proptest! {
        /// A bounded light's test keeps every point within its reach as `may_cast` measures it
        /// (the squared distance in f32), at up to a kilometre from the origin.
        #[test]
        fn a_bounded_light_s_test_keeps_every_point_in_reach(
            light in prop::array::uniform3(-1000.0f32..1000.0), reach in 0.01f32..50.0,
            towards in prop::array::uniform3(-1.0f32..1.0), axis in 0usize..9, past in prop_oneof![Just(1.0f32), 0.9999f32..1.0001, 0.0f32..1.0],
        ) {
            let light = Vec3::from(light);
            // Changes around the light, so that only the reach bounds its points.
            let v = [light - 1.0, light + 1.0, light + Vec3::new(1.0, -1.0, 0.5)];
            let dirty = Dirty::new(std::iter::once(&v), 0.0);
            let test = dirty.segments_to(light, Some(reach));
            // Along an axis (where the box is tight) or anywhere.
            let dir = match axis {
                0..6 => Vec3::AXES[axis % 3] * if axis < 3 { 1.0 } else { -1.0 },
                _ => Vec3::from(towards).normalize_or(Vec3::X),
            };
            let p = light + dir * reach * past;
            if (light - p).length_squared() <= reach * reach {
                prop_assert!(p.cmpge(test.points.0).all() && p.cmple(test.points.1).all(), "{p} left out of {:?}", test.points);
            }
        }
    }

    fn tri(x: f32) -> Entry {
        Entry { v: [Vec3::new(x, 0.0, 0.0), Vec3::new(x + 1.0, 0.0, 0.0), Vec3::new(x, 1.0, 0.0)], material: 0, closed: false }
    }

    #[test]
    fn an_insertion_keeps_every_other_triangle_and_a_move_changes_only_the_moved_one() {
        let old = Table::new(vec![tri(0.0), tri(2.0), tri(4.0)]);
        let inserted = Table::new(vec![tri(0.0), tri(9.0), tri(2.0), tri(4.0)]);
        let c = change(&old, &inserted, 1e-3);
        assert_eq!(c.remap, [0, 2, 3]);
        assert!(c.dirty.touches(&Ray::new(Vec3::new(9.2, 0.2, 5.0), -Vec3::Z), f32::INFINITY), "the new triangle is dirty");
        assert!(!c.dirty.touches(&Ray::new(Vec3::new(0.2, 0.2, 5.0), -Vec3::Z), f32::INFINITY));
        let moved = Table::new(vec![tri(0.0), tri(2.5), tri(4.0)]);
        let c = change(&old, &moved, 1e-3);
        assert_eq!(c.remap, [0, GONE, 2]);
        for (x, dirty) in [(2.2, true), (3.3, true), (0.2, false), (4.2, false)] {
            assert_eq!(c.dirty.touches(&Ray::new(Vec3::new(x, 0.2, 5.0), -Vec3::Z), f32::INFINITY), dirty, "x = {x}");
        }
        assert!(!c.dirty.touches(&Ray::new(Vec3::new(2.2, 0.2, 5.0), -Vec3::Z), 4.0), "the segment ends before the triangle");
        assert!(c.dirty.meets((Vec3::new(3.0, 0.5, -0.5), Vec3::new(3.2, 0.6, 0.5))));
        assert!(!c.dirty.meets((Vec3::new(5.0, 0.5, -0.5), Vec3::new(6.0, 0.6, 0.5))));
        let reassigned = Table::new(vec![tri(0.0), Entry { material: 1, ..tri(2.0) }, tri(4.0)]);
        assert_eq!(change(&old, &reassigned, 1e-3).remap, [0, GONE, 2], "another material is another triangle");
    }

    #[test]
    fn a_reorder_keeps_distinct_triangles_and_copies_pair_in_order() {
        let old = Table::new(vec![tri(0.0), tri(2.0), tri(4.0), tri(6.0)]);
        let swapped = Table::new(vec![tri(6.0), tri(0.0), tri(2.0), tri(4.0)]);
        assert_eq!(change(&old, &swapped, 1e-3).remap, [1, 2, 3, 0], "distinct triangles tie by key, not order");
        let copies = Table::new(vec![tri(0.0), tri(1.0), tri(0.0), tri(2.0), tri(0.0)]);
        let moved = Table::new(vec![tri(0.0), tri(0.0), tri(2.0), tri(1.0), tri(0.0)]);
        assert_eq!(change(&copies, &moved, 1e-3).remap, [0, 3, 1, 2, 4]);
        // A copy in another material ties with the original by index: their order is kept.
        let dark = Table::new(vec![tri(0.0), Entry { material: 1, ..tri(0.0) }]);
        let flipped = Table::new(vec![Entry { material: 1, ..tri(0.0) }, tri(0.0)]);
        let c = change(&dark, &flipped, 1e-3);
        assert_eq!(c.remap.iter().filter(|&&j| j == GONE).count(), 1, "{:?}", c.remap);
        assert!(change(&old, &old, 1e-3).dirty.is_empty());
    }

    proptest! {
        /// Equal entries pair in scene order, whether every key is shared (each chain searched)
        /// or not: against pairing each old entry with the first unpaired equal new one.
        #[test]
        fn equal_entries_pair_in_order_whatever_the_keys_share(old in prop::collection::vec(0u8..4, 0..12), new in prop::collection::vec(0u8..4, 0..12)) {
            let table = |ids: &[u8]| Table::new(ids.iter().map(|&i| tri(f32::from(i))).collect());
            let (old_table, new_table) = (table(&old), table(&new));
            let mut taken = vec![false; new.len()];
            let expected: Vec<u32> = old.iter().map(|a| match (0..new.len()).find(|&j| !taken[j] && new[j] == *a) {
                Some(j) => { taken[j] = true; j as u32 }
                None => GONE,
            }).collect();
            let same = old.iter().zip(&new).take_while(|(a, b)| a == b).count();
            for same in [0, same] {
                prop_assert_eq!(pair_equal(&old_table, &new_table, same, Entry::key), (expected.clone(), taken.clone()));
                prop_assert_eq!(pair_equal(&old_table, &new_table, same, |_| 0), (expected.clone(), taken.clone()));
            }
        }

        /// The leading run of equal entries changes nothing in the match, copies in another
        /// material (one tie key) among them or not.
        #[test]
        fn a_match_is_the_same_whether_its_leading_run_is_compared_or_hashed(old in prop::collection::vec((0u8..4, 0u32..2), 0..12), new in prop::collection::vec((0u8..4, 0u32..2), 0..12)) {
            let table = |ids: &[(u8, u32)]| Table::new(ids.iter().map(|&(i, material)| Entry { material, ..tri(f32::from(i)) }).collect());
            let (old_table, new_table) = (table(&old), table(&new));
            let fast = change(&old_table, &new_table, 1e-3);
            let hashed = change_after(&old_table, &new_table, 0, 1e-3);
            prop_assert_eq!((&fast.remap, fast.kept_places, fast.dirty.bounds), (&hashed.remap, hashed.kept_places, hashed.dirty.bounds));
        }
    }

    #[test]
    fn longest_increasing_subsequences() {
        assert_eq!(longest_increasing(&[3, 1, 2, 0, 4]), [1, 2, 4]);
        assert_eq!(longest_increasing(&[]), Vec::<usize>::new());
        assert_eq!(longest_increasing(&[5, 4, 3]).len(), 1);
    }

    #[test]
    fn tables_round_trip_and_refuse_other_bytes() {
        let t = Table::new(vec![tri(0.0), Entry { closed: true, material: 7, ..tri(-3.5) }]);
        assert_eq!(Table::decode(t.id, &t.encode()), Some(t.clone()));
        let mut bytes = t.encode();
        bytes[5] ^= 1;
        assert_eq!(Table::decode(t.id, &bytes), None);
        assert_eq!(Table::decode(t.id, &bytes[..40]), None);
    }
}
