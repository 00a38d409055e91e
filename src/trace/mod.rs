//! Ray casting against the scene's triangles: closest hit and occlusion, one ray or a batch.
//!
//! [`Tracer::build`] puts the triangles of a [`Scene`](crate::scene::Scene) into a BVH once; the
//! queries then borrow it immutably, so any number of threads can trace at the same time.
//! Only [`bvh`] knows the BVH library (obvhs); this file owns the public types and the batching.
//!
//! Results are deterministic by construction: a ray's answer is a function of that ray and the
//! triangle list only. It does not depend on the BVH's shape, on the order in which leaves are
//! visited, on the batch it came in or on the thread count, because the closest hit is the
//! smallest `(t, tie key, triangle index)` over all triangles the ray hits in `[tmin, tmax]`,
//! and the BVH only ever skips boxes that cannot hold a smaller one. The tie key is a hash of
//! the triangle's vertices ([`tie_key`]), so an exact tie between two different triangles
//! (surfaces that touch, coincident faces) goes the same way whatever their order in the file;
//! only copies of one triangle fall back to the lower index. The AVX2 and portable kernels
//! give the same bits.
//!
//! The triangle test is watertight: a ray through an edge or vertex shared by two triangles hits
//! one of them, so closed meshes have no cracks for rays to leak through. A hit's distance is
//! blended from its triangle's vertices, so it lies within the box the BVH holds the triangle in
//! (up to the box test's slack), which is what lets a closest hit not depend on the BVH's shape
//! (`tests/trace.rs` checks every obvhs build preset against the shipped one).
//!
//! What the tracer does not do: it has no notion of materials, back-face culling or alpha; a hit
//! reports which side was hit ([`Hit::front`]) and the caller decides what that means.

mod bvh;

use crate::scene::Triangle;
use glam::Vec3;
use rayon::prelude::*;

/// The `tmin` (metres) of a ray that starts in free space ([`Ray::new`]). A ray that leaves a
/// surface starts from a point lifted off it and at `t = 0` ([`Ray::from_surface`]): a `tmin`
/// there would step over whatever is that close to the origin, such as the wall at a concave
/// corner, and let light through it. Both box-test kernels enter at the ray's own `tmin`, so any
/// `tmin ≥ 0` gives the same answers whatever the BVH's shape.
pub const MIN_T: f32 = 1e-4;

/// What decides an exact tie between two triangles hit at the same `t`, before their index: a
/// hash of the vertices' bits (FNV-1a over the nine floats, then a final mix), the same on
/// every platform, and the same for a triangle wherever the file lists it.
pub fn tie_key(v: &[Vec3; 3]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for c in v.iter().flat_map(|p| p.to_array()) {
        h = (h ^ u64::from(c.to_bits())).wrapping_mul(0x0000_0100_0000_01b3);
    }
    // splitmix64's finaliser: nearby vertices give unrelated keys.
    h = (h ^ (h >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    h = (h ^ (h >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    h ^ (h >> 31)
}

/// A ray segment `origin + t·dir` for `t` in `[tmin, tmax]` (both ends included).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Ray {
    pub origin: Vec3,
    /// Unit length; `t` is measured in units of its length.
    pub dir: Vec3,
    pub tmin: f32,
    /// `f32::INFINITY` for an unbounded ray.
    pub tmax: f32,
}

impl Ray {
    /// An unbounded ray starting at [`MIN_T`].
    pub fn new(origin: Vec3, dir: Vec3) -> Ray {
        Ray { origin, dir, tmin: MIN_T, tmax: f32::INFINITY }
    }

    /// An unbounded ray from `origin`, a point already lifted off the surface it leaves (on the
    /// side `dir` goes to), reporting hits from `t = 0`.
    pub fn from_surface(origin: Vec3, dir: Vec3) -> Ray {
        Ray { tmin: 0.0, ..Ray::new(origin, dir) }
    }

    /// The ray from `from` towards `to`, stopping `rel_eps · distance` short of it at both
    /// ends, for shadow and visibility tests. Returns `None` if the points coincide.
    pub fn segment(from: Vec3, to: Vec3, rel_eps: f32) -> Option<Ray> {
        let d = to - from;
        let len = d.length();
        (len > 0.0).then(|| Ray {
            origin: from,
            dir: d / len,
            tmin: len * rel_eps,
            tmax: len * (1.0 - rel_eps),
        })
    }

    pub fn at(&self, t: f32) -> Vec3 {
        self.origin + t * self.dir
    }
}

/// The closest intersection of a ray.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Hit {
    /// Distance along the ray.
    pub t: f32,
    /// Index into the slice given to [`Tracer::build`].
    pub triangle: u32,
    /// Barycentric weights of `v[1]` and `v[2]`: the hit point is
    /// `(1 − u − v)·v[0] + u·v[1] + v·v[2]`, with `u, v ≥ 0` and `u + v ≤ 1` (up to rounding).
    pub u: f32,
    pub v: f32,
    /// The ray hit the side that [`Triangle::normal_raw`] points to (`normal_raw · dir < 0`).
    pub front: bool,
}

/// How the BVH is built: obvhs' presets, from the fastest build to the fastest traversal, and
/// the one every tracer is built with.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum BuildPreset {
    Fastest,
    VeryFast,
    Fast,
    Medium,
    Slow,
    VerySlow,
    /// obvhs' `Fast` with 2.5× its reinsertion (a twentieth of `VerySlow`'s) and, as `Fast`, no
    /// spatial pre-splits: about half the build time of the preset before (pre-splits and a
    /// quarter of `VerySlow`'s reinsertion), which traced no faster (module doc of `trace/bvh.rs`).
    #[default]
    Tuned,
}

impl BuildPreset {
    pub const ALL: [BuildPreset; 7] = [BuildPreset::Fastest, BuildPreset::VeryFast, BuildPreset::Fast, BuildPreset::Medium, BuildPreset::Slow, BuildPreset::VerySlow, BuildPreset::Tuned];
}

/// An immutable BVH over a triangle list.
pub struct Tracer {
    bvh: bvh::Bvh,
    /// Triangles an edit added or changed since `bvh` was built, in a BVH of their own
    /// ([`Tracer::edited`]).
    added: Option<bvh::Bvh>,
    /// The vertices of the triangles it was made for, by index: what an edit is matched against.
    vertices: Vec<[Vec3; 3]>,
}

/// An edit adds at most this share of the triangles (plus [`ADDED_MIN`]) to a kept BVH, and
/// leaves at most this share of its leaf slots empty, before the BVH is built afresh.
const ADDED_SHARE: usize = 16;
const ADDED_MIN: usize = 64;

impl Tracer {
    /// Builds the BVH. Degenerate triangles (zero area up to rounding, or a non-finite vertex)
    /// are left out, so they can never be hit; the others keep their index in `triangles`.
    /// An empty list gives a tracer that every ray misses.
    pub fn build(triangles: &[Triangle]) -> Tracer {
        Tracer::build_as(triangles, BuildPreset::default())
    }

    /// [`Tracer::build`] with another of obvhs' build presets: the same answers for every ray
    /// (they do not depend on the BVH's shape), at another build time and trace speed.
    /// `benches/trace.rs -- presets` compares them.
    pub fn build_as(triangles: &[Triangle], preset: BuildPreset) -> Tracer {
        let start = std::time::Instant::now();
        let kept: Vec<u32> =
            (0..triangles.len() as u32).filter(|&i| !is_degenerate(&triangles[i as usize])).collect();
        let bvh = bvh::Bvh::build_as(triangles, &kept, preset);
        tracing::debug!(
            triangles = triangles.len(),
            degenerate = triangles.len() - kept.len(),
            ms = start.elapsed().as_secs_f64() * 1e3,
            "built BVH"
        );
        Tracer { bvh, added: None, vertices: triangles.iter().map(|t| t.v).collect() }
    }

    /// A tracer for `triangles` made from this one, where an edit changed few of them (a moved
    /// object): its BVH renumbered, the triangles that left masked out, and the new ones in a
    /// small BVH of their own beside it. Triangles are matched by their vertices' bits, so a
    /// triangle that kept its place in space keeps its leaf whatever its index now. Answers are
    /// those of [`Tracer::build`] on `triangles`: the closest hit is the smallest
    /// `(t, tie key, index)` over the same set of triangles, whichever BVH holds each. `None`
    /// where the edit changed too much for that to pay (build afresh).
    pub fn edited(&self, triangles: &[Triangle]) -> Option<Tracer> {
        let current = match_triangles(&self.vertices, triangles);
        let mut covered = vec![false; triangles.len()];
        for i in self.bvh.indices().filter_map(|i| current[i as usize]) {
            covered[i as usize] = true;
        }
        let added: Vec<u32> = (0..triangles.len() as u32).filter(|&i| !covered[i as usize] && !is_degenerate(&triangles[i as usize])).collect();
        let (slots, empty) = self.bvh.slots();
        let removed = current.iter().filter(|c| c.is_none()).count();
        if added.len() > triangles.len() / ADDED_SHARE + ADDED_MIN || empty + removed > slots / ADDED_SHARE + ADDED_MIN {
            return None;
        }
        Some(Tracer {
            bvh: self.bvh.renumbered(&current, covered.iter().filter(|&&c| c).count()),
            added: (!added.is_empty()).then(|| bvh::Bvh::build(triangles, &added)),
            vertices: triangles.iter().map(|t| t.v).collect(),
        })
    }

    /// Whether it was made for exactly `triangles` (every vertex's bits, in order).
    pub fn traces(&self, triangles: &[Triangle]) -> bool {
        self.vertices.len() == triangles.len() && self.vertices.iter().zip(triangles).all(|(v, t)| bits(v) == bits(&t.v))
    }

    pub fn closest_hit(&self, ray: &Ray) -> Option<Hit> {
        self.bvh.closest_hit_with(self.added.as_ref(), ray)
    }

    /// Whether anything is hit in `[tmin, tmax]`; stops at the first hit found.
    /// Always equals `closest_hit(ray).is_some()`.
    pub fn occluded(&self, ray: &Ray) -> bool {
        self.blocker(ray).is_some()
    }

    /// Some triangle hit in `[tmin, tmax]`, the first the traversal finds (not necessarily the
    /// closest), if there is one: what answers [`occluded`](Self::occluded). Which one it is
    /// depends on the BVH; that there is one does not.
    pub fn blocker(&self, ray: &Ray) -> Option<u32> {
        self.bvh.blocker_with(self.added.as_ref(), ray).map(|(_, triangle)| triangle)
    }

    /// [`closest_hit`](Self::closest_hit) for every ray, in parallel; `out[i]` is the answer for
    /// `rays[i]`.
    ///
    /// Rays are traced in the order given. Neighbours that share an origin (a probe's rays)
    /// trace 15–25 % faster than scattered rays because they touch the same nodes, 25–40 % with
    /// their directions sorted too (`benches/trace.rs`). Sorting an arbitrary batch here would
    /// cost more than it gains: gathering and scattering 2M rays misses the cache about as often
    /// as the tracing then saves.
    pub fn closest_hits(&self, rays: &[Ray]) -> Vec<Option<Hit>> {
        rays.par_iter().with_min_len(BATCH_MIN).map(|r| self.closest_hit(r)).collect()
    }

    /// [`occluded`](Self::occluded) for every ray, in parallel.
    pub fn occluded_batch(&self, rays: &[Ray]) -> Vec<bool> {
        rays.par_iter().with_min_len(BATCH_MIN).map(|r| self.occluded(r)).collect()
    }

    /// Number of triangles in the BVH (degenerate ones left out).
    pub fn triangle_count(&self) -> usize {
        self.bvh.triangle_count() + self.added.as_ref().map_or(0, bvh::Bvh::triangle_count)
    }
}

/// A triangle's vertices as bits: what "the same triangle" means to a kept tracer.
fn bits(v: &[Vec3; 3]) -> [[u32; 3]; 3] {
    v.map(|p| p.to_array().map(f32::to_bits))
}

/// For each of the triangles `old`, the index in `new` of one with the same vertices (bit for
/// bit), each used once: first those at the same index, then any.
fn match_triangles(old: &[[Vec3; 3]], new: &[Triangle]) -> Vec<Option<u32>> {
    let mut current: Vec<Option<u32>> = (0..old.len()).map(|i| new.get(i).filter(|t| bits(&t.v) == bits(&old[i])).map(|_| i as u32)).collect();
    let mut free: std::collections::HashMap<[[u32; 3]; 3], Vec<u32>> = std::collections::HashMap::new();
    // Highest first, so that `pop` takes the lowest.
    for j in (0..old.len()).rev().filter(|&j| current[j].is_none()) {
        free.entry(bits(&old[j])).or_default().push(j as u32);
    }
    if free.is_empty() {
        return current;
    }
    for (i, t) in new.iter().enumerate() {
        if current.get(i).is_some_and(|c| *c == Some(i as u32)) {
            continue;
        }
        if let Some(j) = free.get_mut(&bits(&t.v)).and_then(Vec::pop) {
            current[j as usize] = Some(i as u32);
        }
    }
    current
}

/// The hit of `ray` on `triangles[index]` alone, bit for bit what [`Tracer::closest_hit`]
/// reports when that triangle is the closest hit (the cache rebuilds stored hits with it
/// instead of storing their distances and barycentrics). No BVH needed.
pub fn hit_on(triangles: &[Triangle], index: u32, ray: &Ray) -> Option<Hit> {
    bvh::hit_on(triangles.get(index as usize)?, index, ray)
}

/// Whether `ray` meets `triangles[index]` in `[tmin, tmax]`, by the test the tracer runs on each
/// triangle it visits: where it does, [`Tracer::occluded`] is true for `ray` over `triangles`
/// (the tracer holds every triangle but the degenerate ones, which this refuses too). No BVH
/// needed, so a triangle that blocked a ray cast nearby answers a new one at the cost of one
/// test. Any index is accepted (one out of range blocks nothing).
pub fn blocks(triangles: &[Triangle], index: u32, ray: &Ray) -> bool {
    // The cheap test first: most hints miss.
    triangles.get(index as usize).is_some_and(|t| bvh::meets(t, ray) && !is_degenerate(t))
}

/// A [`Tracer`] built on first use: a placement whose every cell comes from the cache traces
/// nothing, and the BVH build is half of such a run. It may start with a tracer kept from an
/// earlier placement of the same triangles, or be made from one kept of other triangles
/// ([`Tracers`], [`Tracer::edited`]).
pub struct LazyTracer<'a> {
    triangles: &'a [Triangle],
    kept: Option<std::sync::Arc<Tracer>>,
    /// A tracer kept of other triangles (an earlier version of the level), to edit.
    edit_of: Option<std::sync::Arc<Tracer>>,
    /// The tracer and how long its build took, milliseconds.
    built: std::sync::OnceLock<(std::sync::Arc<Tracer>, f64)>,
}

impl<'a> LazyTracer<'a> {
    pub fn new(triangles: &'a [Triangle]) -> LazyTracer<'a> {
        LazyTracer { triangles, kept: None, edit_of: None, built: std::sync::OnceLock::new() }
    }

    /// The tracer, built now if this is the first call (threads that ask meanwhile wait).
    pub fn get(&self) -> &Tracer {
        match &self.kept {
            Some(kept) => kept,
            None => &self.built().0,
        }
    }

    fn built(&self) -> &(std::sync::Arc<Tracer>, f64) {
        self.built.get_or_init(|| {
            let start = std::time::Instant::now();
            let tracer = self.edit_of.as_ref().and_then(|t| t.edited(self.triangles)).unwrap_or_else(|| Tracer::build(self.triangles));
            (std::sync::Arc::new(tracer), start.elapsed().as_secs_f64() * 1e3)
        })
    }

    /// How long the build (or edit) took, milliseconds, if it happened.
    pub fn build_ms(&self) -> Option<f64> {
        self.built.get().map(|b| b.1)
    }
}

/// BVHs kept between placements (the daemon's): a level whose triangles are those of its last
/// placement reuses that BVH instead of building it again (a light or material edit that traces
/// shadow rays); one where an edit changed a few triangles edits it ([`Tracer::edited`]). Exact
/// whichever is used: answers depend on the triangles only, never on the BVH.
#[derive(Default)]
pub struct Tracers {
    kept: std::sync::Mutex<std::collections::HashMap<std::path::PathBuf, std::sync::Arc<Tracer>>>,
    /// Per scene, held while [`Tracers::build`] makes its tracer: a placement of the scene
    /// waits for that rather than building another.
    building: std::sync::Mutex<std::collections::HashMap<std::path::PathBuf, std::sync::Arc<std::sync::Mutex<()>>>>,
}

impl Tracers {
    /// A lazy tracer for `scene`'s `triangles`, starting with the kept one if they are the same,
    /// else made from it if it needs only an edit. Waits for a [`Tracers::build`] of the scene
    /// under way.
    pub fn lazy<'a>(&self, scene: &std::path::Path, triangles: &'a [Triangle]) -> LazyTracer<'a> {
        let building = self.building.lock().unwrap_or_else(|p| p.into_inner()).get(scene).cloned();
        if let Some(building) = building {
            drop(building.lock().unwrap_or_else(|p| p.into_inner()));
        }
        self.lazy_now(scene, triangles)
    }

    /// Builds and keeps the tracer of `scene`'s `triangles` unless it is kept (an idle daemon's
    /// work, so that the scene's next placement finds it).
    pub fn build(&self, scene: &std::path::Path, triangles: &[Triangle]) {
        let building = self.building.lock().unwrap_or_else(|p| p.into_inner()).entry(scene.to_path_buf()).or_default().clone();
        let _held = building.lock().unwrap_or_else(|p| p.into_inner());
        let tracer = self.lazy_now(scene, triangles);
        tracer.get();
        self.keep(scene, &tracer);
    }

    fn lazy_now<'a>(&self, scene: &std::path::Path, triangles: &'a [Triangle]) -> LazyTracer<'a> {
        let kept = self.kept.lock().unwrap_or_else(|p| p.into_inner()).get(scene).cloned();
        let (kept, edit_of) = match kept {
            Some(t) if t.traces(triangles) => (Some(t), None),
            other => (None, other),
        };
        LazyTracer { triangles, kept, edit_of, built: std::sync::OnceLock::new() }
    }

    /// Keeps the tracer `lazy` built for `scene`, if it built one.
    pub fn keep(&self, scene: &std::path::Path, lazy: &LazyTracer) {
        if let Some((tracer, _)) = lazy.built.get() {
            self.kept.lock().unwrap_or_else(|p| p.into_inner()).insert(scene.to_path_buf(), tracer.clone());
        }
    }

    /// Forgets `scene`'s tracer (the scene is gone).
    pub fn forget(&self, scene: &std::path::Path) {
        self.kept.lock().unwrap_or_else(|p| p.into_inner()).remove(scene);
        self.building.lock().unwrap_or_else(|p| p.into_inner()).remove(scene);
    }
}

/// Rays per rayon task: a ray costs 0.1–0.3 µs, so smaller tasks are mostly overhead.
const BATCH_MIN: usize = 256;

/// Zero area relative to the longest edge, allowing for the rounding of collinear vertices.
/// Such a triangle is a line: it has no front side, and a ray "hitting" it would only hit
/// rounding noise, so it never enters the BVH.
fn is_degenerate(tri: &Triangle) -> bool {
    if !tri.v.iter().all(|p| p.is_finite()) {
        return true;
    }
    let longest_sq = (tri.v[1] - tri.v[0])
        .length_squared()
        .max((tri.v[2] - tri.v[1]).length_squared())
        .max((tri.v[0] - tri.v[2]).length_squared());
    tri.normal_raw().length() <= 1e-6 * longest_sq
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::vec3;

    fn tri(a: Vec3, b: Vec3, c: Vec3) -> Triangle {
        Triangle { v: [a, b, c], material: 0 }
    }

    /// A unit square in the z = `z` plane, front side facing +z (two triangles).
    fn square(z: f32) -> [Triangle; 2] {
        let (a, b, c, d) = (vec3(0., 0., z), vec3(1., 0., z), vec3(1., 1., z), vec3(0., 1., z));
        [tri(a, b, c), tri(a, c, d)]
    }

    fn down(x: f32, y: f32) -> Ray {
        Ray::new(vec3(x, y, 5.0), vec3(0.0, 0.0, -1.0))
    }

    #[test]
    fn hit_point_matches_barycentrics_and_side() {
        let tris = square(1.0);
        let tracer = Tracer::build(&tris);
        for (x, y) in [(0.7, 0.2), (0.2, 0.7), (0.5, 0.5), (0.9, 0.05)] {
            let ray = down(x, y);
            let hit = tracer.closest_hit(&ray).expect("ray through the square");
            assert_eq!(hit.t, 4.0);
            assert!(hit.front, "coming from +z onto a +z-facing square");
            let v = tris[hit.triangle as usize].v;
            let p = (1.0 - hit.u - hit.v) * v[0] + hit.u * v[1] + hit.v * v[2];
            assert!(p.distance(ray.at(hit.t)) < 1e-6, "{p} vs {}", ray.at(hit.t));
            let up = Ray::new(vec3(x, y, -5.0), vec3(0.0, 0.0, 1.0));
            assert!(!tracer.closest_hit(&up).unwrap().front);
        }
    }

    #[test]
    fn closer_square_wins_and_occlusion_agrees() {
        let mut tris = square(1.0).to_vec();
        tris.extend(square(2.0));
        let tracer = Tracer::build(&tris);
        let hit = tracer.closest_hit(&down(0.3, 0.6)).unwrap();
        assert_eq!((hit.t, hit.triangle), (3.0, 3));
        assert!(tracer.occluded(&down(0.3, 0.6)));
        assert!(!tracer.occluded(&down(1.5, 0.5)));
    }

    #[test]
    fn tmin_and_tmax_are_inclusive_down_to_zero() {
        let tracer = Tracer::build(&square(1.0));
        let ray = |tmin, tmax| Ray { tmin, tmax, ..down(0.3, 0.6) };
        for (tmin, tmax, expect) in [
            (0.0, 4.0, true),
            (4.0, 10.0, true),
            (0.0, 3.999, false),
            (4.001, 10.0, false),
            (5.0, 4.0, false),
        ] {
            let r = ray(tmin, tmax);
            assert_eq!(tracer.closest_hit(&r).is_some(), expect, "[{tmin}, {tmax}]");
            assert_eq!(tracer.occluded(&r), expect, "[{tmin}, {tmax}]");
        }
        // A surface closer than MIN_T is hit from t = 0, and stepped over by a free-space ray.
        let touching = Ray::from_surface(vec3(0.3, 0.6, 1.0 + MIN_T / 2.0), -Vec3::Z);
        assert!(tracer.closest_hit(&touching).is_some_and(|h| h.t > 0.0 && h.t < MIN_T));
        assert!(tracer.occluded(&touching));
        let free = Ray::new(touching.origin, touching.dir);
        assert_eq!(tracer.closest_hit(&free), None);
        assert!(!tracer.occluded(&free));
    }

    #[test]
    fn coincident_copies_go_to_the_lower_index_and_other_ties_to_the_lower_key() {
        // Same plane, same t everywhere they overlap: copies of one triangle tie by index.
        let [a, b] = square(1.0);
        let tris = [b, a, a, b, a];
        let tracer = Tracer::build(&tris);
        assert_eq!(tracer.closest_hit(&down(0.7, 0.2)).unwrap().triangle, 1, "inside `a`");
        assert_eq!(tracer.closest_hit(&down(0.2, 0.7)).unwrap().triangle, 0, "inside `b`");
        // Two different triangles over the same point: the same one wins in either order.
        let wide = tri(Vec3::new(-1.0, -1.0, 1.0), Vec3::new(3.0, -1.0, 1.0), Vec3::new(-1.0, 3.0, 1.0));
        let winner = |tris: &[Triangle]| tris[tracer_hit(tris, down(0.7, 0.2)) as usize].v;
        assert_eq!(winner(&[a, wide]), winner(&[wide, a]));
        assert_eq!(winner(&[a, wide]), if tie_key(&a.v) < tie_key(&wide.v) { a.v } else { wide.v });
    }

    #[test]
    fn a_hit_rebuilt_on_its_triangle_alone_has_the_same_bits() {
        let mut tris = square(1.0).to_vec();
        tris.extend(square(2.0));
        tris.push(tri(Vec3::new(-5.0, -5.0, 0.3), Vec3::new(5.0, -5.0, 0.4), Vec3::new(0.0, 5.0, 0.2)));
        let tracer = Tracer::build(&tris);
        let mut checked = 0;
        for i in 0..400 {
            let (x, y) = ((i % 20) as f32 * 0.061 - 0.1, (i / 20) as f32 * 0.057 - 0.1);
            let ray = Ray::new(Vec3::new(x, y, 3.0), Vec3::new(0.05 * x - 0.02, 0.03, -1.0).normalize());
            if let Some(hit) = tracer.closest_hit(&ray) {
                let again = hit_on(&tris, hit.triangle, &ray).unwrap();
                assert_eq!((again.t.to_bits(), again.u.to_bits(), again.v.to_bits(), again.front), (hit.t.to_bits(), hit.u.to_bits(), hit.v.to_bits(), hit.front));
                checked += 1;
            }
        }
        assert!(checked > 300, "{checked}");
        assert!(hit_on(&tris, 99, &down(0.5, 0.5)).is_none());
    }

    /// A triangle that `blocks` a ray proves the tracer occluded (shadow rays of a re-light
    /// lean on it), the tracer's own blocker is one, and a degenerate triangle never is.
    #[test]
    fn a_blocking_triangle_proves_occlusion() {
        let mut tris = square(1.0).to_vec();
        tris.extend(square(2.0));
        tris.push(tri(Vec3::new(-5.0, -5.0, 0.3), Vec3::new(5.0, -5.0, 0.4), Vec3::new(0.0, 5.0, 0.2)));
        let flat = tris.len() as u32;
        tris.push(tri(vec3(0., 0., 1.5), vec3(1., 1., 1.5), vec3(0.5, 0.5, 1.5)));
        let tracer = Tracer::build(&tris);
        let (mut blocked, mut refused) = (0, 0);
        for i in 0..400 {
            let (x, y) = ((i % 20) as f32 * 0.061 - 0.1, (i / 20) as f32 * 0.057 - 0.1);
            let dir = Vec3::new(0.05 * x - 0.02, 0.03, -1.0).normalize();
            // Segments of several lengths: some stop short of every surface.
            let ray = Ray { tmax: 0.5 + (i % 7) as f32 * 0.6, ..Ray::new(Vec3::new(x, y, 3.0), dir) };
            for index in 0..tris.len() as u32 + 1 {
                if blocks(&tris, index, &ray) {
                    assert!(tracer.occluded(&ray), "{ray:?} blocked by {index}");
                    assert_ne!(index, flat, "a degenerate triangle blocks nothing");
                    blocked += 1;
                } else if tracer.occluded(&ray) {
                    refused += 1;
                }
            }
            if let Some(b) = tracer.blocker(&ray) {
                assert!(blocks(&tris, b, &ray), "{ray:?}: the tracer's blocker {b}");
            }
        }
        assert!(blocked > 300 && refused > 300, "{blocked} {refused}");
    }

    #[test]
    fn a_kept_bvh_serves_the_same_triangles_only() {
        let tracers = Tracers::default();
        let scene = std::path::Path::new("level.glb");
        let tris = square(1.0);
        let first = tracers.lazy(scene, &tris);
        let built: *const Tracer = first.get();
        assert!(first.build_ms().is_some());
        tracers.keep(scene, &first);
        let again = tracers.lazy(scene, &tris);
        assert!(std::ptr::eq(again.get(), built) && again.build_ms().is_none(), "the same triangles reuse the BVH");
        let moved = square(2.0);
        let other = tracers.lazy(scene, &moved);
        assert!(!std::ptr::eq(other.get(), built), "other triangles get their own");
        assert_eq!(other.get().closest_hit(&down(0.5, 0.5)).unwrap().t, 3.0, "and trace them");
        tracers.forget(scene);
        let fresh = tracers.lazy(scene, &tris);
        assert!(!std::ptr::eq(fresh.get(), built) && fresh.build_ms().is_some(), "a forgotten scene builds again");
        // Built ahead of a placement: the placement's lazy tracer is the kept one.
        tracers.build(scene, &moved);
        let after = tracers.lazy(scene, &moved);
        assert!(after.build_ms().is_none() && after.get().closest_hit(&down(0.5, 0.5)).unwrap().t == 3.0);
    }

    fn tracer_hit(tris: &[Triangle], ray: Ray) -> u32 {
        Tracer::build(tris).closest_hit(&ray).unwrap().triangle
    }

    #[test]
    fn empty_tracer_misses_everything() {
        let tracer = Tracer::build(&[]);
        assert_eq!(tracer.triangle_count(), 0);
        assert_eq!(tracer.closest_hit(&down(0.5, 0.5)), None);
        assert!(!tracer.occluded(&down(0.5, 0.5)));
        assert_eq!(tracer.closest_hits(&[down(0.0, 0.0); 3]), vec![None; 3]);
        assert!(tracer.occluded_batch(&[]).is_empty());
    }

    #[test]
    fn degenerate_triangles_are_never_hit() {
        let p = vec3(0.25, 0.5, 1.0);
        let degenerate = [
            tri(p, p, p),
            tri(vec3(0., 0., 1.), vec3(1., 1., 1.), vec3(0.1, 0.1, 1.)),
            tri(vec3(0.1, 0.2, 0.3), vec3(0.3, 0.6, 0.9), vec3(0.7, 1.4, 2.1)),
            tri(vec3(0., 0., 1.), vec3(1., 0., 1.), vec3(f32::NAN, 1., 1.)),
            tri(vec3(0., 0., 1.), vec3(f32::INFINITY, 0., 1.), vec3(0., 1., 1.)),
        ];
        let mut tris = degenerate.to_vec();
        tris.extend(square(0.0));
        let tracer = Tracer::build(&tris);
        assert_eq!(tracer.triangle_count(), 2);
        // Aim straight at the degenerate ones (along their line, and across it).
        let rays = [
            Ray::new(vec3(0.25, 0.5, 3.0), vec3(0., 0., -1.)),
            Ray::new(vec3(-1., -1., 1.), vec3(1., 1., 0.).normalize()),
            Ray::new(vec3(0.5, 0.5, 3.0), vec3(0., 0., -1.)),
            Ray::new(vec3(0., 0., 0.5), vec3(1., 2., 3.).normalize()),
            Ray::new(vec3(0.5, 0.0, 5.0), vec3(0., 0., -1.)),
        ];
        for ray in rays {
            if let Some(hit) = tracer.closest_hit(&ray) {
                assert!(hit.triangle >= degenerate.len() as u32, "{ray:?} hit {hit:?}");
                assert!(hit.t.is_finite() && hit.u.is_finite() && hit.v.is_finite());
            }
        }
    }

    #[test]
    fn grazing_and_edge_rays_give_no_nan() {
        let [a, b] = square(0.0);
        let tracer = Tracer::build(&[a, b]);
        let mut rays = vec![
            // In the plane of the square, along an edge, along the shared diagonal.
            Ray::new(vec3(-1., 0., 0.), vec3(1., 0., 0.)),
            Ray::new(vec3(-1., -1., 0.), vec3(1., 1., 0.).normalize()),
            Ray::new(vec3(0.5, -1., 0.), vec3(0., 1., 0.)),
        ];
        // Straight down onto vertices, edges and the diagonal.
        for (x, y) in [(0., 0.), (1., 1.), (0.5, 0.5), (0.5, 0.), (1., 0.5), (0.25, 0.25)] {
            rays.push(Ray::new(vec3(x, y, 1.), vec3(0., 0., -1.)));
            rays.push(Ray::new(vec3(x, y, 1.), vec3(1e-7, -1e-7, -1.).normalize()));
        }
        for ray in &rays {
            if let Some(hit) = tracer.closest_hit(ray) {
                assert!(hit.t.is_finite() && hit.u.is_finite() && hit.v.is_finite(), "{hit:?}");
                assert!(hit.u >= 0.0 && hit.v >= 0.0 && hit.u + hit.v <= 1.0, "{hit:?}");
            }
            assert_eq!(tracer.occluded(ray), tracer.closest_hit(ray).is_some(), "{ray:?}");
        }
        // The vertical rays onto interior points of the closed square must all hit it.
        for ray in rays.iter().skip(3).step_by(2) {
            if ray.origin.x > 0.0 && ray.origin.x < 1.0 && ray.origin.y > 0.0 && ray.origin.y < 1.0 {
                assert!(tracer.closest_hit(ray).is_some(), "{ray:?}");
            }
        }
    }

    #[test]
    fn segment_stops_short_of_both_ends() {
        let r = Ray::segment(vec3(0., 0., 0.), vec3(0., 0., 10.), 1e-3).unwrap();
        assert_eq!(r.dir, vec3(0., 0., 1.));
        assert!((r.tmin - 0.01).abs() < 1e-6 && (r.tmax - 9.99).abs() < 1e-6, "{r:?}");
        assert_eq!(Ray::segment(Vec3::ONE, Vec3::ONE, 1e-3), None);
    }
}
