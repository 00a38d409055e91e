//! What shading reads of an ELP's paths, recorded as transport traces them, and the shading
//! that reads it back.
//!
//! Transport runs in two steps: tracing decides where each path goes and what each shading
//! point sees of each light (geometry and light *placement*: triangles, shadow-ray answers,
//! attenuation and cosine), and shading weighs that by the materials, the lights' colours and
//! intensities and the sky. [`Paths`] is what passes between them. A bake shades each record as
//! soon as it is made; the daemon keeps the records (`cache::KeptPaths`), so an edit that
//! changes only what shading weighs by re-shades an ELP from its record, without its tape or a
//! ray, in the same code and order: the same bits. A moved light re-lights it
//! ([`Transport::relight`]).

use super::lights::{incident, LightTests};
use super::{shadow_ray, ElpLight, Occlusion, Oracle, Radiance, Transport, Work, SURFACE_OFFSET};
use crate::grid::Elp;
use crate::sampling::probe_rotation;
use crate::scene::{Light, LightKind, Scene, Triangle};
use crate::sh::{ShAccumulator, Sh9Rgb};
use crate::trace::Ray;
use glam::{DVec3, Vec3};

/// One ELP's paths as shading reads them.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Paths {
    /// Per path, in ray order: its vertex count times four, plus [`NEAR`] if its first hit was
    /// near (the occlusion feature), plus [`ESCAPED`] if it left the level.
    ends: Vec<u8>,
    /// Per vertex, in path order: the hit triangle's index, [`BACK`] for a back face, [`LIT`]
    /// where its lights were evaluated (the path did not stop there).
    vertices: Vec<u32>,
    /// Per vertex: the hit point (the shading point is lifted off it, [`shading_point`]).
    points: Vec<Vec3>,
    /// Per vertex: where its shadow queries end in `terms`.
    term_ends: Vec<u32>,
    /// Every shadow query of a vertex, in the order transport asked them.
    terms: Vec<Term>,
    /// The shadow queries from the ELP itself (direct light at the probe), with the direction
    /// toward the light.
    at_elp: Vec<(Term, Vec3)>,
    /// Spot-cone tests per scene light (the work counter is their sum).
    cone_tests: Vec<u64>,
    /// Vertices of the paths ended so far.
    ended: u32,
}

/// One shadow query toward a light: the light ([`BLOCKED`] set if the ray was), its attenuation
/// at the point (irradiance per unit of the light's colour times intensity) and the cosine at
/// the surface (1 at the ELP, which takes the light as a delta).
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) struct Term {
    light: u32,
    /// Where the ray reached the light, the cosine's bits; where it was blocked (and shading
    /// reads no cosine), the triangle found in its way ([`Occlusion::Blocked`]) or
    /// [`NO_BLOCKER`]: a record's terms are most of its bytes, so the two share a field.
    seen: u32,
    attenuation: f64,
}

const NO_BLOCKER: u32 = u32::MAX;

const BACK: u32 = 1 << 31;
const LIT: u32 = 1 << 30;
const TRIANGLE: u32 = LIT - 1;
const BLOCKED: u32 = 1 << 31;
const ESCAPED: u8 = 1;
const NEAR: u8 = 2;

impl Term {
    fn light(&self) -> usize {
        (self.light & !BLOCKED) as usize
    }

    fn visible(&self) -> bool {
        self.light & BLOCKED == 0
    }

    fn new(light: usize, occlusion: Occlusion, cos: f32, attenuation: f64) -> Term {
        let (blocked, seen) = match occlusion {
            Occlusion::Clear => (0, cos.to_bits()),
            Occlusion::Blocked(by) => (BLOCKED, by.unwrap_or(NO_BLOCKER)),
        };
        Term { light: light as u32 | blocked, seen, attenuation }
    }

    fn cos(&self) -> f32 {
        debug_assert!(self.visible(), "a blocked ray's term has no cosine");
        f32::from_bits(self.seen)
    }

    /// The triangle found in the way of a blocked ray, if known.
    fn blocker(&self) -> Option<u32> {
        (!self.visible() && self.seen != NO_BLOCKER).then_some(self.seen)
    }

    fn occlusion(&self) -> Occlusion {
        if self.visible() {
            Occlusion::Clear
        } else {
            Occlusion::Blocked(self.blocker())
        }
    }

    /// The same query for light `light`, as numbered now.
    fn renamed(&self, light: usize) -> Term {
        Term { light: light as u32 | (self.light & BLOCKED), ..*self }
    }
}

/// The point a surface hit's shadow and bounce rays leave from, lifted off the surface toward
/// the side that was hit, and that side's normal.
pub(super) fn shading_point(triangle: &Triangle, front: bool, point: Vec3) -> (Vec3, Vec3) {
    let geometric = triangle.normal_raw().normalize_or_zero();
    let normal = if front { geometric } else { -geometric };
    (point + normal * SURFACE_OFFSET, normal)
}

impl Paths {
    pub fn clear(&mut self, n_lights: usize) {
        self.ends.clear();
        self.vertices.clear();
        self.points.clear();
        self.term_ends.clear();
        self.terms.clear();
        self.at_elp.clear();
        self.cone_tests.clear();
        self.cone_tests.resize(n_lights, 0);
        self.ended = 0;
    }

    /// A vertex of the path being recorded.
    pub(super) fn vertex(&mut self, triangle: u32, front: bool, point: Vec3) {
        debug_assert!(triangle <= TRIANGLE, "triangle indices fit in 30 bits");
        self.vertices.push(triangle | if front { 0 } else { BACK });
        self.points.push(point);
        self.term_ends.push(self.terms.len() as u32);
    }

    /// The last vertex's lights are evaluated (at its shading point).
    pub(super) fn lit(&mut self) {
        *self.vertices.last_mut().expect("a vertex is lit") |= LIT;
    }

    /// A shadow query from the last vertex.
    pub(super) fn query_at_vertex(&mut self, term: Term) {
        self.terms.push(term);
        *self.term_ends.last_mut().expect("a light is seen from a vertex") = self.terms.len() as u32;
    }

    /// A shadow query from the ELP, toward `to_light`.
    pub(super) fn query_at_elp(&mut self, term: Term, to_light: Vec3) {
        self.at_elp.push((term, to_light));
    }

    pub(super) fn cone_tests(&mut self, light: usize, n: u64) {
        self.cone_tests[light] += n;
    }

    /// The shadow queries of vertex `k` (counted over all paths).
    fn terms_of(&self, k: usize) -> &[Term] {
        &self.terms[self.term_range(k..k + 1)]
    }

    /// Where the shadow queries of vertex `k` start in `terms` (where those before it end).
    pub(crate) fn term_start(&self, k: usize) -> usize {
        if k == 0 { 0 } else { self.term_ends[k - 1] as usize }
    }

    /// The shadow queries of vertices `vertices`, as a range of `terms`.
    pub(crate) fn term_range(&self, vertices: std::ops::Range<usize>) -> std::ops::Range<usize> {
        self.term_start(vertices.start)..self.term_start(vertices.end)
    }

    /// Ends the path being recorded: its vertices are those since the last end.
    pub(super) fn end_path(&mut self, escaped: bool, near: bool) {
        let n = self.vertices.len() - self.ended as usize;
        self.ended = self.vertices.len() as u32;
        self.ends.push(u8::try_from(n << 2).expect("paths have at most 9 vertices") | if near { NEAR } else { 0 } | if escaped { ESCAPED } else { 0 });
    }

    /// Appends paths `paths` of `record`, whose vertices are `vertices`, as they were recorded.
    pub(super) fn copy_paths(&mut self, record: &Paths, paths: std::ops::Range<usize>, vertices: std::ops::Range<usize>) {
        let terms = record.term_range(vertices.clone());
        // A copied term lands at `base` plus its place past `from` in the record.
        let (base, from) = (self.terms.len() as u32, terms.start as u32);
        self.vertices.extend_from_slice(&record.vertices[vertices.clone()]);
        self.points.extend_from_slice(&record.points[vertices.clone()]);
        self.term_ends.extend(record.term_ends[vertices].iter().map(|&e| base + (e - from)));
        self.terms.extend_from_slice(&record.terms[terms]);
        self.ended = self.vertices.len() as u32;
        self.ends.extend_from_slice(&record.ends[paths]);
    }

    /// Per path, in ray order, how many vertices it has: its hits (a miss ends a path without a
    /// vertex).
    pub fn path_lengths(&self) -> impl Iterator<Item = usize> + '_ {
        (0..self.ends.len()).map(|i| self.path_length(i))
    }

    /// How many paths there are (one per primary ray).
    pub fn path_count(&self) -> usize {
        self.ends.len()
    }

    /// How many vertices path `i` has.
    pub fn path_length(&self, i: usize) -> usize {
        usize::from(self.ends[i] >> 2)
    }

    /// Whether path `i` left the level (its last query missed).
    pub fn escaped(&self, i: usize) -> bool {
        self.ends[i] & ESCAPED != 0
    }

    fn near(&self, i: usize) -> bool {
        self.ends[i] & NEAR != 0
    }

    /// The hit triangle of vertex `k` (counted over all paths) and its hit point.
    pub fn hit(&self, k: usize) -> (u32, Vec3) {
        (self.vertices[k] & TRIANGLE, self.points[k])
    }

    /// The shadow queries `terms` (a [`Paths::term_range`] of vertices, counted over all
    /// paths): each light's index and whether its ray was blocked, in the order transport asked
    /// them.
    pub fn shadows_in(&self, terms: std::ops::Range<usize>) -> impl Iterator<Item = (usize, bool)> + '_ {
        self.terms[terms].iter().map(|t| (t.light(), !t.visible()))
    }

    /// The same for the shadow queries from the ELP.
    pub fn elp_shadows(&self) -> impl Iterator<Item = (usize, bool)> + '_ {
        self.at_elp.iter().map(|(t, _)| (t.light(), !t.visible()))
    }

    /// Where each path's vertices start (for [`Paths::shadow_answer`]).
    pub fn path_starts(&self) -> Vec<u32> {
        self.path_lengths().scan(0u32, |start, n| Some(std::mem::replace(start, *start + n as u32))).collect()
    }

    /// Whether the shadow ray toward light `light` (numbered as when the record was made) from
    /// vertex `depth` of path `path`, which starts at vertex `start`, was blocked, if it was
    /// cast.
    pub fn shadow_answer(&self, path: usize, start: u32, depth: u32, light: u32) -> Option<Occlusion> {
        (depth < u32::from(*self.ends.get(path)? >> 2)).then_some(())?;
        self.terms_of((start + depth) as usize).iter().find(|t| t.light() == light as usize).map(Term::occlusion)
    }

    /// The same from the ELP.
    pub fn elp_shadow_answer(&self, light: u32) -> Option<Occlusion> {
        self.at_elp.iter().find(|(t, _)| t.light() == light as usize).map(|(t, _)| t.occlusion())
    }

    /// Shadow rays per scene light and spot-cone tests: the light work of the record.
    pub fn light_work(&self) -> (Vec<u64>, u64) {
        let mut shadow_rays = vec![0u64; self.cone_tests.len()];
        for t in self.terms.iter().chain(self.at_elp.iter().map(|(t, _)| t)) {
            shadow_rays[t.light()] += 1;
        }
        (shadow_rays, self.cone_tests.iter().sum())
    }

    /// The paths (ascending) for which `clear` fails on a segment, taken from the ELP or the
    /// hit point it leaves (its shading point lies within [`SURFACE_OFFSET`] of that) to the
    /// next hit point, or `clear_from` on a hit point whose lights were evaluated (its shadow
    /// rays leave from within `SURFACE_OFFSET` of it). Empty: every path stands.
    pub fn touched_paths(&self, elp: Vec3, mut clear: impl FnMut(Vec3, Vec3) -> bool, mut clear_from: impl FnMut(Vec3) -> bool) -> Vec<u32> {
        let mut touched = Vec::new();
        let mut k = 0;
        for (i, n) in self.path_lengths().enumerate() {
            let mut from = elp;
            for v in k..k + n {
                let (point, lit) = (self.points[v], self.vertices[v] & LIT != 0);
                if !clear(from, point) || (lit && !clear_from(point)) {
                    touched.push(i as u32);
                    break;
                }
                if !lit {
                    break;
                }
                from = point;
            }
            k += n;
        }
        touched
    }

    fn shading_point_of(&self, scene: &Scene, k: usize) -> (Vec3, Vec3) {
        let v = self.vertices[k];
        shading_point(&scene.triangles[(v & TRIANGLE) as usize], v & BACK == 0, self.points[k])
    }

    /// Renumbers the hit triangles (after an edit that left them but moved their indices).
    pub fn renumber(&mut self, current: impl Fn(u32) -> u32) {
        for v in &mut self.vertices {
            *v = current(*v & TRIANGLE) | (*v & !TRIANGLE);
        }
        // A blocker is only a hint (any triangle of the scene that meets a ray blocks it), but
        // one that kept its place should keep answering.
        for t in self.terms.iter_mut().chain(self.at_elp.iter_mut().map(|(t, _)| t)) {
            if let Some(b) = t.blocker() {
                t.seen = current(b);
            }
        }
    }

    /// Bytes held, for the daemon's accounting.
    pub fn heap_bytes(&self) -> usize {
        self.ends.capacity()
            + 4 * (self.vertices.capacity() + self.term_ends.capacity())
            + 12 * self.points.capacity()
            + std::mem::size_of::<Term>() * self.terms.capacity()
            + std::mem::size_of::<(Term, Vec3)>() * self.at_elp.capacity()
            + 8 * self.cone_tests.capacity()
    }
}

impl Transport<'_> {
    /// Evaluates the lights again at every shading point of `paths` and at the ELP, after
    /// lights moved, were added, removed or renumbered: the same arithmetic and order as
    /// tracing, so `paths` ends as tracing would leave it. `previous[i]` is the index that a
    /// light placed exactly as scene light `i` had when `paths` was made, if one was: its
    /// queries are those that light's (a shadow ray depends on the light's placement alone).
    /// Any other light is evaluated afresh; where `same_rays[i]` names a light whose shadow rays
    /// went where this one's go (the same position, or a directional light's direction: only
    /// its range or cone changed) and that one cast the same ray, its answer stands; the other
    /// shadow rays are asked of `occluded`.
    pub fn relight(&self, elp: &Elp, paths: &mut Paths, previous: &[Option<u32>], same_rays: &[Option<u32>], occluded: &mut dyn FnMut(&Ray, &[u32]) -> Occlusion) {
        // As many terms again, give or take the moved lights': one allocation, not a doubling run.
        let n = paths.terms.len();
        let old_terms = std::mem::replace(&mut paths.terms, Vec::with_capacity(n + n / 4));
        let old_cones = std::mem::replace(&mut paths.cone_tests, vec![0; self.scene.lights.len()]);
        for (li, &j) in previous.iter().enumerate() {
            if let Some(j) = j.filter(|_| self.lights.contains(&li)) {
                paths.cone_tests[li] = old_cones.get(j as usize).copied().unwrap_or(0);
            }
        }
        // A light that kept its placement has the queries of the one placed so then, renamed.
        let kept = |li: usize| previous.get(li).copied().flatten().map(|j| j as usize);
        // What blocked a ray cast from the same point before, or the last ray toward the same
        // light from this ELP, likely blocks this one: `occluded` tests those first.
        let mut last_blocker: Vec<Option<u32>> = vec![None; self.scene.lights.len()];
        let mut hints = Vec::new();
        // The shadow ray `ray` toward light `li`, from `old` where it was cast.
        let mut occlusion = |li: usize, old: &[Term], ray: &Ray| {
            if let Some(t) = same_rays.get(li).copied().flatten().and_then(|j| old.iter().find(|t| t.light() == j as usize)) {
                return t.occlusion();
            }
            hints.clear();
            for b in old.iter().filter_map(Term::blocker).chain(last_blocker[li]) {
                if !hints.contains(&b) {
                    hints.push(b);
                }
            }
            let answer = occluded(ray, &hints);
            if let Occlusion::Blocked(Some(b)) = answer {
                last_blocker[li] = Some(b);
            }
            answer
        };
        // Most vertices lie out of reach of every light that moved: where the lights kept their
        // numbers, their terms are the old ones less those of lights no longer placed so.
        let fresh: Vec<&Light> = self.lights.iter().filter(|&&li| kept(li).is_none()).map(|&li| &self.scene.lights[li]).collect();
        let same_numbers = self.lights.iter().all(|&li| kept(li).is_none_or(|j| j == li));
        let mut old_kept = vec![false; previous.iter().flatten().map(|&j| j as usize + 1).max().unwrap_or(0)];
        self.lights.iter().filter_map(|&li| kept(li)).for_each(|j| old_kept[j] = true);
        let mut start = 0;
        for k in 0..paths.vertices.len() {
            let end = paths.term_ends[k] as usize;
            if paths.vertices[k] & LIT != 0 {
                let old = &old_terms[start..end];
                if same_numbers && fresh.iter().all(|light| !may_cast(light, paths.points[k], SURFACE_OFFSET)) {
                    paths.terms.extend(old.iter().filter(|t| old_kept.get(t.light()).copied().unwrap_or(false)));
                    start = end;
                    paths.term_ends[k] = paths.terms.len() as u32;
                    continue;
                }
                let mut shading_point = None;
                for &li in &self.lights {
                    let term = match kept(li) {
                        Some(j) => old.iter().find(|t| t.light() == j).map(|t| t.renamed(li)),
                        // The shading point is within SURFACE_OFFSET of the hit: a light whose
                        // range ends short of that casts nothing there, and needs no more.
                        None if !may_cast(&self.scene.lights[li], paths.points[k], SURFACE_OFFSET) => None,
                        None => {
                            let (origin, normal) = *shading_point.get_or_insert_with(|| paths.shading_point_of(self.scene, k));
                            self.light_query(li, origin, Some(normal), &mut paths.cone_tests[li], |ray| occlusion(li, old, ray)).map(|(t, _)| t)
                        }
                    };
                    paths.terms.extend(term);
                }
            }
            start = end;
            paths.term_ends[k] = paths.terms.len() as u32;
        }
        let old_at_elp = std::mem::take(&mut paths.at_elp);
        if self.plan.probe_direct_light.enabled {
            let old: Vec<Term> = old_at_elp.iter().map(|(t, _)| *t).collect();
            for &li in &self.lights {
                let query = match kept(li) {
                    Some(j) => old_at_elp.iter().find(|(t, _)| t.light() == j).map(|(t, to_light)| (t.renamed(li), *to_light)),
                    None => self.light_query(li, elp.position, None, &mut paths.cone_tests[li], |ray| occlusion(li, &old, ray)),
                };
                paths.at_elp.extend(query);
            }
        }
    }

    /// [`Transport::elp`] for a valid ELP whose `record`, made with the lights as they are,
    /// still holds but for the paths `touched` names (ascending): the ELP's own queries
    /// (validity, direct light, normal variance) stand, so `stored` keeps those results and
    /// `validity_rays` its count; the paths that stand are copied from the record (and handed to
    /// [`Oracle::copied`]), the touched ones traced again with `oracle`. Where a path goes and
    /// what it finds depends on its own queries alone, so `paths`, the result and the work are
    /// those [`Transport::elp`] gives. Not for a plan with spot lights (a record does not say
    /// which path made which cone test).
    #[allow(clippy::too_many_arguments)]
    pub fn elp_retouched<O: Oracle>(&self, elp: &Elp, stored: &ElpLight, validity_rays: u64, record: &Paths, touched: &[u32], oracle: &mut O, paths: &mut Paths) -> (ElpLight, Work) {
        debug_assert!(!self.has_spot_lights(), "cone tests are not recorded per path");
        paths.clear(self.scene.lights.len());
        let mut work = Work { validity_rays, shadow_rays: vec![0; self.scene.lights.len()], ..Work::default() };
        let rotation = probe_rotation(elp.id, self.seed);
        let mut touched = touched.iter().copied().peekable();
        let (mut start, mut n_near) = (0, 0u32);
        // The untouched paths since the last touched one, and where their vertices start: copied
        // in one go before the next touched path is traced.
        let (mut run, mut run_start) = (0, 0);
        let copy = |paths: &mut Paths, oracle: &mut O, work: &mut Work, run: std::ops::Range<usize>, vertices: std::ops::Range<usize>| {
            let mut k = vertices.start;
            oracle.copied(record, run.clone(), vertices.clone());
            paths.copy_paths(record, run.clone(), vertices);
            for i in run.clone() {
                let n = record.path_length(i);
                self.count_path(record, i, k..k + n, work);
                k += n;
            }
            run.filter(|&i| record.near(i)).count() as u32
        };
        for (i, n) in record.path_lengths().enumerate() {
            if touched.next_if_eq(&(i as u32)).is_some() {
                n_near += copy(paths, oracle, &mut work, run..i, run_start..start);
                n_near += u32::from(self.trace_path_of(elp, &rotation, i, &mut work, oracle, paths));
                (run, run_start) = (i + 1, start + n);
            }
            start += n;
        }
        n_near += copy(paths, oracle, &mut work, run..record.ends.len(), run_start..start);
        paths.at_elp.clone_from(&record.at_elp);
        (work.shadow_rays, work.spot_cone_tests) = paths.light_work();
        let sh = self.shade(elp, paths);
        (ElpLight { sh, valid: true, occlusion: self.occlusion(n_near), normal_variance: stored.normal_variance }, work)
    }

    /// Whether the plan evaluates a spot light.
    pub fn has_spot_lights(&self) -> bool {
        self.lights.iter().any(|&li| matches!(self.scene.lights[li].kind, LightKind::Spot { .. }))
    }

    /// What [`Transport::trace_path`] counts for path `i` of `paths`, whose vertices are
    /// `vertices`: a query per vertex and one more if it escaped, the emission and sky terms.
    fn count_path(&self, paths: &Paths, i: usize, vertices: std::ops::Range<usize>, work: &mut Work) {
        work.primary_rays += 1;
        if !self.plan.shading.enabled {
            return;
        }
        let escaped = paths.escaped(i);
        work.bounce_rays += (vertices.len() + usize::from(escaped) - 1) as u64;
        work.sky_terms += u64::from(escaped && self.plan.sky.enabled);
        for k in vertices {
            let v = paths.vertices[k];
            if v & BACK != 0 && !self.scene.materials[self.triangle_materials[(v & TRIANGLE) as usize] as usize].double_sided {
                break;
            }
            work.emission_terms += u64::from(self.plan.emission.enabled);
        }
    }

    /// The shadow query toward light `li` from `origin`, on a surface facing `normal` or at the
    /// ELP (`None`: no cosine, the light is a delta there), with the direction toward the light;
    /// `None` where the light sends nothing there (beyond its range, outside its cone, behind
    /// the surface). `occluded` answers its shadow ray; spot-cone tests go to `cone_tests`. The
    /// one evaluation tracing and re-lighting share.
    #[inline]
    pub(super) fn light_query(&self, li: usize, origin: Vec3, normal: Option<Vec3>, cone_tests: &mut u64, mut occluded: impl FnMut(&Ray) -> Occlusion) -> Option<(Term, Vec3)> {
        let light = &self.scene.lights[li];
        let mut tests = LightTests::default();
        let incoming = incident(light, origin, &mut tests);
        *cone_tests += tests.spot_cone_tests;
        let inc = incoming?;
        let cos = match normal {
            Some(normal) => Some(normal.dot(inc.to_light)).filter(|&cos| cos > 0.0)?,
            None => 1.0,
        };
        let occlusion = occluded(&shadow_ray(origin, light.kind, light.position, inc.to_light));
        Some((Term::new(li, occlusion, cos, inc.attenuation), inc.to_light))
    }

    /// The radiance `paths` carry to `elp`, with the scene's materials, lights and sky as they
    /// are now.
    pub fn shade(&self, elp: &Elp, paths: &Paths) -> Sh9Rgb {
        match self.plan.channels {
            super::plan::Channels::Luminance => self.shade_as::<f64>(elp, paths),
            super::plan::Channels::Rgb => self.shade_as::<DVec3>(elp, paths),
        }
    }

    fn shade_as<L: Radiance>(&self, elp: &Elp, paths: &Paths) -> Sh9Rgb {
        let rotation = probe_rotation(elp.id, self.seed);
        let mut sh = ShAccumulator::new();
        let mut first = 0;
        for (i, &end) in paths.ends.iter().enumerate() {
            let n = usize::from(end >> 2);
            let radiance = self.shade_path::<L>(paths, first..first + n, end & ESCAPED != 0);
            first += n;
            sh.add_sample(self.primary_direction(&rotation, i), radiance.to_rgb(), 1.0);
        }
        for (term, to_light) in paths.at_elp.iter().filter(|(t, _)| t.visible()) {
            sh.add_delta(*to_light, self.radiant[term.light()] * term.attenuation);
        }
        sh.finish()
    }

    /// One path's radiance: [`Transport::trace_path`]'s shading, term by term in its order.
    #[inline]
    fn shade_path<L: Radiance>(&self, paths: &Paths, vertices: std::ops::Range<usize>, escaped: bool) -> L {
        let mut radiance = L::default();
        let mut throughput = L::from_rgb(DVec3::ONE);
        for k in vertices {
            let v = paths.vertices[k];
            let material = &self.scene.materials[self.triangle_materials[(v & TRIANGLE) as usize] as usize];
            if v & BACK != 0 && !material.double_sided {
                return radiance;
            }
            if self.plan.emission.enabled {
                radiance += throughput * L::from_rgb(material.emission.as_dvec3());
            }
            if material.albedo.max_element() <= 0.0 {
                return radiance;
            }
            throughput = throughput * L::from_rgb(material.albedo.as_dvec3());
            let mut direct = L::default();
            for term in paths.terms_of(k).iter().filter(|t| t.visible()) {
                direct += L::from_rgb(self.radiant[term.light()] * term.attenuation * term.cos() as f64);
            }
            radiance += throughput * direct * std::f64::consts::FRAC_1_PI;
        }
        if escaped && self.plan.sky.enabled {
            radiance += throughput * L::from_rgb(self.sky);
        }
        radiance
    }
}

/// Whether `light` can reach a point within `slack` metres of `point`: a bounded light whose
/// range ends short of that (with a margin for rounding) sends nothing and casts no shadow ray
/// there. Conservative: it admits every point [`incident`] does.
pub fn may_cast(light: &Light, point: Vec3, slack: f32) -> bool {
    within_reach(light.position, cast_reach(range_of(light), slack), point)
}

/// A light's range, where it has one that bounds where it casts (not a directional light's).
pub fn range_of(light: &Light) -> Option<f32> {
    light.range.filter(|_| light.kind != LightKind::Directional)
}

/// How far from a light of range `range` [`may_cast`] admits a point (`None`: everywhere).
pub fn cast_reach(range: Option<f32>, slack: f32) -> Option<f32> {
    range.map(|range| range * (1.0 + 1e-3) + slack + 1e-4)
}

/// Whether `point` lies within `reach` of `position` (always, with no reach).
pub fn within_reach(position: Vec3, reach: Option<f32>, point: Vec3) -> bool {
    reach.is_none_or(|reach| (position - point).length_squared() <= reach * reach)
}
