//! The memo: every ray query an ELP's bake asked, with its answer, and an [`Oracle`] that
//! answers from it whatever an edit cannot have changed and traces the rest.
//!
//! A stored answer is given again only when the query's ray is the one it answered and no
//! changed triangle can decide it:
//!
//! - a query's ray is a function of the ELP, the settings that the tape digest covers, and the
//!   answers before it on the same path (origins and normals from the hit triangle and its
//!   barycentrics, directions from the RNG), so a path follows its tape while every answer on
//!   it is the stored one, and leaves it (traces the rest) at the first that is not; a shadow
//!   ray is a function of its vertex and the light's position or direction ([`LightKey`]);
//! - a closest-hit answer is a function of the triangles on the segment up to the hit (the
//!   smallest `(t, index)`), an occlusion answer of those on the whole shadow ray: if the
//!   segment misses every changed triangle's widened box ([`Dirty`]), the answer stands, and the
//!   hit triangle keeps its identity (an unchanged triangle, matched by content, whose relative
//!   order the match kept, so ties break the same way).

use super::geometry::{Dirty, GONE};
use crate::scene::{Light, LightKind, Scene, Triangle};
use crate::trace::{self, LazyTracer, Ray, Tracer};
use crate::transport::{Occlusion, Oracle, Paths, Query, ShadowFrom, SurfaceHit};
use glam::Vec3;

/// One query's stored answer: the hit triangle (a current scene index, or [`GONE`]), or a miss.
/// Where on the triangle, and how far, follow from the ray and the triangle
/// ([`trace::hit_on`]), so they are not stored.
pub type Answer = Option<u32>;

/// A shadow ray's stored answer.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Shadow {
    /// Index into the record's light keys.
    pub light: u16,
    pub blocked: bool,
}

impl Shadow {
    /// A shadow query of a record ([`Paths::shadows_in`]): light, blocked.
    fn of((light, blocked): (usize, bool)) -> Shadow {
        Shadow { light: light as u16, blocked }
    }
}

/// A path vertex: the answer of the ray that found it, and where its shadow rays start in
/// [`Tape::shadows`] (they run to the next vertex's start).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Vertex {
    pub hit: Answer,
    pub shadows_start: u32,
}

/// One ELP's queries and answers, in the order transport asks them.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Tape {
    pub validity: Vec<Answer>,
    /// Per path (one per primary ray), where its vertices start in `vertices`.
    pub paths: Vec<u32>,
    pub vertices: Vec<Vertex>,
    pub shadows: Vec<Shadow>,
    /// Direct light at the ELP.
    pub direct: Vec<Shadow>,
    pub normals: Vec<Answer>,
}

impl Tape {
    /// The vertices of path `i`.
    pub fn path(&self, i: usize) -> std::ops::Range<usize> {
        let start = self.paths[i] as usize;
        start..self.paths.get(i + 1).map_or(self.vertices.len(), |&e| e as usize)
    }

    /// Every stored query: the rays a bake without a cache casts for this ELP.
    pub fn queries(&self) -> u64 {
        (self.validity.len() + self.vertices.len() + self.shadows.len() + self.direct.len() + self.normals.len()) as u64
    }

    /// The shadow rays of vertex `k`.
    pub fn vertex_shadows(&self, k: usize) -> &[Shadow] {
        let start = self.vertices[k].shadows_start as usize;
        let end = self.vertices.get(k + 1).map_or(self.shadows.len(), |v| v.shadows_start as usize);
        &self.shadows[start..end]
    }
}

/// What a shadow ray toward a light depends on: a point or spot light's position (its direction
/// only where the light sits on the point, and then the ray has no length), a directional
/// light's direction.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LightKey {
    pub directional: bool,
    pub vector: Vec3,
}

impl LightKey {
    pub fn of(light: &Light) -> LightKey {
        match light.kind {
            LightKind::Directional => LightKey { directional: true, vector: light.direction },
            _ => LightKey { directional: false, vector: light.position },
        }
    }

    pub fn same(&self, other: &LightKey) -> bool {
        self.directional == other.directional && self.vector.to_array().map(f32::to_bits) == other.vector.to_array().map(f32::to_bits)
    }
}

/// What every ELP of one replayed cell shares.
pub struct Context<'a> {
    pub scene: &'a Scene,
    pub tracer: &'a LazyTracer<'a>,
    /// The triangles that changed since the tape was proven valid.
    pub dirty: &'a Dirty,
    /// `features.occlusion_distance`.
    pub near: f32,
    /// Per current scene light, the index of the stored light key it matches, if any.
    pub stored_light: Vec<Option<u16>>,
}

/// Counters of one replay, summed into the cache's stats.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Counts {
    /// Queries asked (the rays a bake without a cache casts).
    pub queries: u64,
    /// Stored answers tested against the changed triangles.
    pub tested: u64,
    /// Closest-hit rays traced where a stored answer was there but could have changed.
    pub retraced: u64,
    /// Closest-hit rays traced with nothing stored (a path that left its tape, went further,
    /// or a new ELP).
    pub extended: u64,
    /// Paths that left their tape at a vertex whose answer changed.
    pub suffixes: u64,
    pub shadow_rays: u64,
    /// Shadow rays of a re-light answered by a triangle that blocked a ray cast near them
    /// ([`relit_occlusion`]): one triangle test each, not traced.
    pub shadow_hints: u64,
}

impl Counts {
    pub fn traced(&self) -> u64 {
        self.retraced + self.extended + self.shadow_rays
    }

    pub fn add(&mut self, o: &Counts) {
        self.queries += o.queries;
        self.tested += o.tested;
        self.retraced += o.retraced;
        self.extended += o.extended;
        self.suffixes += o.suffixes;
        self.shadow_rays += o.shadow_rays;
        self.shadow_hints += o.shadow_hints;
    }
}

/// A re-lit shadow ray's answer ([`crate::transport::Transport::relight`]): blocked by the first
/// of `hints` that meets it, which takes one triangle test and proves what the tracer would
/// answer (any triangle of the scene in its way blocks it), else traced.
pub fn relit_occlusion<'t>(triangles: &[Triangle], tracer: impl FnOnce() -> &'t Tracer, ray: &Ray, hints: &[u32], counts: &mut Counts) -> Occlusion {
    if let Some(&b) = hints.iter().find(|&&b| crate::trace::blocks(triangles, b, ray)) {
        counts.shadow_hints += 1;
        return Occlusion::Blocked(Some(b));
    }
    counts.shadow_rays += 1;
    Occlusion::traced(tracer(), ray)
}

/// The oracle of one ELP: answers from `old` where they stand, traces the rest, and writes
/// the new tape (every query asked this time, in order).
pub struct Memo<'a> {
    cx: &'a Context<'a>,
    old: Option<&'a Tape>,
    pub new: Tape,
    pub counts: Counts,
    /// The old vertices of the current path, while it follows them.
    following: Option<std::ops::Range<usize>>,
    /// The old vertex the current vertex equals, if it does.
    old_vertex: Option<usize>,
    /// Bounds of the ELP and the path vertices (where lights were evaluated), and whether a
    /// path escaped.
    pub shading_box: (Vec3, Vec3),
    pub escaped: bool,
    /// Bounds of every segment the queries looked along; `None` once one was unbounded.
    pub reach: Option<(Vec3, Vec3)>,
    /// Where the queries that a [`Paths`] record leaves out looked.
    pub reach_apart: Reach,
    /// The ELP's kept record, if it was made from `old`: the answers toward lights the tape
    /// has none for (a re-light leaves the tape as it was).
    record: Option<Recorded<'a>>,
    /// The path and depth of the last path query.
    at: (u32, u32),
}

/// A kept record beside the tape it was made from.
pub struct Recorded<'a> {
    pub paths: &'a Paths,
    /// Per current scene light, its number in the record if one was placed as it is.
    pub previous: &'a [Option<u32>],
    starts: Vec<u32>,
}

impl<'a> Recorded<'a> {
    pub fn new(paths: &'a Paths, previous: &'a [Option<u32>]) -> Recorded<'a> {
        Recorded { paths, previous, starts: paths.path_starts() }
    }
}

/// Where an ELP's queries looked, finer than one box, with its record: each validity and
/// normal-variance ray and each path's escape (origin, direction, how far). A path's segments
/// and its shadow rays run between points the record holds ([`Paths::touched_paths`]).
///
/// [`Paths::touched_paths`]: crate::transport::Paths::touched_paths
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Reach {
    pub rays: Vec<(Vec3, Vec3, f32)>,
}

impl Reach {
    /// Whether no changed triangle can lie on any of these rays.
    pub fn misses(&self, dirty: &Dirty) -> bool {
        self.rays.iter().all(|&(origin, dir, t_end)| !dirty.touches(&Ray::from_surface(origin, dir), t_end))
    }
}

impl<'a> Memo<'a> {
    pub fn new(cx: &'a Context<'a>, old: Option<&'a Tape>, record: Option<Recorded<'a>>, elp: Vec3) -> Memo<'a> {
        // Sized as the old tape: a replay mostly asks what it asked before.
        let new = old.map_or_else(Tape::default, |t| Tape {
            validity: Vec::with_capacity(t.validity.len()),
            paths: Vec::with_capacity(t.paths.len()),
            vertices: Vec::with_capacity(t.vertices.len()),
            shadows: Vec::with_capacity(t.shadows.len()),
            direct: Vec::with_capacity(t.direct.len()),
            normals: Vec::with_capacity(t.normals.len()),
        });
        Memo { cx, old, new, counts: Counts::default(), following: None, old_vertex: None, shading_box: (elp, elp), escaped: false, reach: Some((elp, elp)), reach_apart: Reach::default(), record: record.filter(|_| old.is_some()), at: (0, 0) }
    }

    /// The hit `stored` stands for on `ray` (`None` inside for a miss), and how far along the
    /// ray it decided the answer; `None` if it cannot be rebuilt (a triangle gone).
    fn rebuild(&self, ray: &Ray, stored: Answer) -> Option<(Option<SurfaceHit>, f32)> {
        match stored {
            None => Some((None, ray.tmax)),
            Some(GONE) => None,
            Some(t) => trace::hit_on(&self.cx.scene.triangles, t, ray).map(|h| (Some(SurfaceHit::new(&h, self.cx.near)), h.t)),
        }
    }

    /// Grows [`Memo::reach`] by the segment `ray` up to `t_end`.
    fn reached(&mut self, ray: &Ray, t_end: f32) {
        self.reach = grown(self.reach, ray, t_end);
    }

    fn trace(&self, ray: &Ray) -> (Option<SurfaceHit>, f32) {
        match self.cx.tracer.get().closest_hit(ray) {
            Some(h) => (Some(SurfaceHit::new(&h, self.cx.near)), h.t),
            None => (None, ray.tmax),
        }
    }
}

impl Oracle for Memo<'_> {
    fn closest(&mut self, ray: &Ray, query: Query) -> Option<SurfaceHit> {
        self.counts.queries += 1;
        let old = self.old;
        let stored = match query {
            Query::Validity(k) => old.and_then(|t| t.validity.get(k as usize)).copied(),
            Query::Normal(k) => old.and_then(|t| t.normals.get(k as usize)).copied(),
            Query::Path { ray: i, depth } => {
                self.at = (i, depth);
                if depth == 0 {
                    self.new.paths.push(self.new.vertices.len() as u32);
                    self.following = old.filter(|t| (i as usize) < t.paths.len()).map(|t| t.path(i as usize));
                }
                self.old_vertex = self.following.clone().map(|r| (r.start + depth as usize, r)).and_then(|(k, r)| r.contains(&k).then_some(k));
                self.old_vertex.map(|k| old.expect("following a stored path").vertices[k].hit)
            }
        };
        let is_path = matches!(query, Query::Path { .. });
        // The answer, and how far along the ray it was decided.
        let (answer, t_end) = match stored {
            Some(s) => match self.rebuild(ray, s) {
                // Unchanged if no changed triangle lies on the segment that decided it.
                Some((hit, t_end)) if self.cx.dirty.is_empty() || {
                    self.counts.tested += 1;
                    !self.cx.dirty.touches(ray, t_end)
                } => (hit, t_end),
                _ => {
                    self.counts.retraced += 1;
                    let traced = self.trace(ray);
                    if traced.0.map(|h| h.triangle) != s && is_path {
                        self.counts.suffixes += 1;
                        (self.following, self.old_vertex) = (None, None);
                    }
                    traced
                }
            },
            None => {
                self.counts.extended += 1;
                if is_path {
                    (self.following, self.old_vertex) = (None, None);
                }
                self.trace(ray)
            }
        };
        let triangle = answer.map(|h| h.triangle);
        self.reached(ray, t_end);
        if !matches!(query, Query::Path { .. }) || answer.is_none() {
            self.reach_apart.rays.push((ray.origin, ray.dir, t_end));
        }
        match query {
            Query::Validity(_) => self.new.validity.push(triangle),
            Query::Normal(_) => self.new.normals.push(triangle),
            Query::Path { .. } => {
                match &answer {
                    None => self.escaped = true,
                    Some(h) => {
                        let p = self.cx.scene.triangles[h.triangle as usize].point(h.u, h.v);
                        self.shading_box = (self.shading_box.0.min(p), self.shading_box.1.max(p));
                    }
                }
                self.new.vertices.push(Vertex { hit: triangle, shadows_start: self.new.shadows.len() as u32 });
            }
        }
        answer
    }

    /// The copied paths' queries go on the new tape as they were: their hits, and the shadows
    /// of each vertex as the record has them (with the current lights' numbers), a miss where
    /// one escaped.
    fn copied(&mut self, record: &Paths, paths: std::ops::Range<usize>, vertices: std::ops::Range<usize>) {
        let terms = record.term_range(vertices.clone());
        // A copied shadow lands at `base` plus its place past `from` in the record.
        let (base, from) = (self.new.shadows.len() as u32, terms.start as u32);
        self.new.shadows.extend(record.shadows_in(terms).map(Shadow::of));
        let mut k = vertices.start;
        for path in paths {
            self.new.paths.push(self.new.vertices.len() as u32);
            for _ in 0..record.path_length(path) {
                let (triangle, point) = record.hit(k);
                self.new.vertices.push(Vertex { hit: Some(triangle), shadows_start: base + (record.term_start(k) as u32 - from) });
                self.shading_box = (self.shading_box.0.min(point), self.shading_box.1.max(point));
                k += 1;
            }
            if record.escaped(path) {
                self.new.vertices.push(Vertex { hit: None, shadows_start: base + (record.term_start(k) as u32 - from) });
                self.escaped = true;
            }
        }
    }

    fn occluded(&mut self, ray: &Ray, from: ShadowFrom, light: usize) -> Occlusion {
        self.counts.queries += 1;
        let old = self.old;
        let key = self.cx.stored_light[light];
        let stored = key.and_then(|key| {
            let list = match from {
                ShadowFrom::Elp => old.map(|t| t.direct.as_slice()),
                ShadowFrom::Vertex => self.old_vertex.map(|k| old.expect("following a stored path").vertex_shadows(k)),
            };
            list?.iter().find(|s| s.light == key).map(|s| Occlusion::of(s.blocked))
        });
        // The record was made from the same tape: where the path still follows it, its vertex is
        // the record's, and so is the ray toward a light placed as one was then.
        let stored = stored.or_else(|| {
            let record = self.record.as_ref()?;
            let j = record.previous.get(light).copied().flatten()?;
            match from {
                ShadowFrom::Elp => record.paths.elp_shadow_answer(j),
                ShadowFrom::Vertex => {
                    self.old_vertex?;
                    let (i, depth) = self.at;
                    record.paths.shadow_answer(i as usize, *record.starts.get(i as usize)?, depth, j)
                }
            }
        });
        let tested = !self.cx.dirty.is_empty();
        let occlusion = match stored {
            Some(b) if !tested || !self.cx.dirty.touches(ray, ray.tmax) => {
                self.counts.tested += u64::from(tested);
                b
            }
            _ => {
                self.counts.tested += u64::from(stored.is_some() && tested);
                self.counts.shadow_rays += 1;
                Occlusion::traced(self.cx.tracer.get(), ray)
            }
        };
        // A blocked ray's answer rests on a blocker somewhere along it: all of it counts.
        self.reached(ray, ray.tmax);
        let shadow = Shadow { light: light as u16, blocked: occlusion.blocked() };
        match from {
            ShadowFrom::Elp => self.new.direct.push(shadow),
            ShadowFrom::Vertex => self.new.shadows.push(shadow),
        }
        occlusion
    }
}

impl Memo<'_> {
    /// The ELP's own queries (validity, normal variance, direct light) answered as before, for
    /// [`Transport::elp_retouched`](crate::transport::Transport::elp_retouched): their answers
    /// from the old tape and, for the direct light, from `record`, made with the current lights.
    pub fn standing_queries(&mut self, old: &Tape, record: &Paths) {
        self.new.validity.clone_from(&old.validity);
        self.new.normals.clone_from(&old.normals);
        self.new.direct = record.elp_shadows().map(Shadow::of).collect();
    }
}

/// `reach` (the bounds of segments, `None` once one was unbounded) grown by the segment `ray`
/// up to `t_end`.
pub fn grown(reach: Option<(Vec3, Vec3)>, ray: &Ray, t_end: f32) -> Option<(Vec3, Vec3)> {
    let end = ray.origin + ray.dir * t_end;
    reach.filter(|_| end.is_finite()).map(|(lo, hi)| (lo.min(ray.origin).min(end), hi.max(ray.origin).max(end)))
}

/// The stored light key each current light matches (the first equal one).
pub fn match_lights(scene: &Scene, stored: &[LightKey]) -> Vec<Option<u16>> {
    scene.lights.iter().map(|l| {
        let key = LightKey::of(l);
        stored.iter().position(|s| s.same(&key)).map(|i| i as u16)
    }).collect()
}

impl Tape {
    /// The tape a kept record stands for, made from the tape it was made from: the ELP's own
    /// answers (`validity`, `normals`) and each path's, its shadows numbered as `stored_light`
    /// numbers the current lights (a shadow toward one it does not number is left out, as a
    /// stored tape has none toward it). Current triangle indices throughout.
    pub fn of_record(validity: &[Answer], normals: &[Answer], record: &Paths, stored_light: &[Option<u16>]) -> Tape {
        let numbered = |(light, blocked): (usize, bool)| Some(Shadow { light: stored_light[light]?, blocked });
        let n = record.path_count();
        let mut tape = Tape { validity: validity.to_vec(), normals: normals.to_vec(), paths: Vec::with_capacity(n), vertices: Vec::with_capacity(2 * n), ..Tape::default() };
        tape.direct = record.elp_shadows().filter_map(numbered).collect();
        let mut k = 0;
        for (path, length) in record.path_lengths().enumerate() {
            tape.paths.push(tape.vertices.len() as u32);
            for _ in 0..length {
                tape.vertices.push(Vertex { hit: Some(record.hit(k).0), shadows_start: tape.shadows.len() as u32 });
                tape.shadows.extend(record.shadows_in(record.term_range(k..k + 1)).filter_map(numbered));
                k += 1;
            }
            if record.escaped(path) {
                tape.vertices.push(Vertex { hit: None, shadows_start: tape.shadows.len() as u32 });
            }
        }
        tape
    }

    /// This tape with its shadows' lights numbered by `current` instead of `stored` (the keys
    /// their numbers index): each as the first current light with its key; a shadow toward a
    /// key no current light has is left out (no query of the current scene can ask for it).
    pub fn renumbered(&self, stored: &[LightKey], current: &[LightKey]) -> Tape {
        let map: Vec<Option<u16>> = stored.iter().map(|k| current.iter().position(|c| c.same(k)).map(|i| i as u16)).collect();
        let renumber = |shadows: &[Shadow]| shadows.iter().filter_map(|s| Some(Shadow { light: map[s.light as usize]?, ..*s })).collect::<Vec<_>>();
        let mut tape = Tape { validity: self.validity.clone(), paths: self.paths.clone(), vertices: Vec::with_capacity(self.vertices.len()), shadows: Vec::with_capacity(self.shadows.len()), direct: renumber(&self.direct), normals: self.normals.clone() };
        for k in 0..self.vertices.len() {
            tape.vertices.push(Vertex { hit: self.vertices[k].hit, shadows_start: tape.shadows.len() as u32 });
            tape.shadows.extend(renumber(self.vertex_shadows(k)));
        }
        tape
    }

    /// Whether this tape, written by a replay of `old` with lights numbered as the scene's,
    /// holds exactly what `old` held (so the stored one can stay): shadows are compared by
    /// the keys of the lights they aimed at.
    pub fn same_as(&self, old: &Tape, light_of_new: &[LightKey], old_keys: &[LightKey]) -> bool {
        let shadows_same = |a: &[Shadow], b: &[Shadow]| a.len() == b.len() && a.iter().zip(b).all(|(x, y)| x.blocked == y.blocked && light_of_new[x.light as usize].same(&old_keys[y.light as usize]));
        self.validity == old.validity
            && self.normals == old.normals
            && self.paths == old.paths
            && self.vertices == old.vertices
            && shadows_same(&self.shadows, &old.shadows)
            && shadows_same(&self.direct, &old.direct)
    }
}

