//! Light transport: the radiance reaching every ELP, as L2 spherical harmonics.
//!
//! For each valid ELP, `trace.rays` directions (a spherical Fibonacci set turned by a rotation
//! hashed from the ELP's lattice id and `trace.seed`) each carry one path:
//!
//! ```text
//! L(x → ELP) = Le(x) + ρ/π · Σ_lights E_light(x) · V + ρ · L(x' → x)     (cosine-sampled x')
//! ```
//!
//! truncated after the planned number of bounces; a ray that leaves the level sees the sky. Direct
//! light from punctual lights at the ELP itself is added analytically (a delta per light). Only the
//! effects in the [`EffectsPlan`] run, and every unit of work is counted in [`Work`].
//!
//! **Determinism:** an ELP's result depends only on the scene, the settings and its lattice id:
//! its random numbers are hashed from (id, seed, ray index), its samples are summed in ray order,
//! and ELPs are independent, so any thread count and any ELP order give bit-identical output.

pub mod lights;
pub mod paths;
pub mod plan;
pub mod validity;

use crate::config::Config;
use crate::grid::{Elp, Grid};
use crate::sampling::{cosine_hemisphere_direction, fibonacci_sphere, probe_rotation, HashRng};
use crate::scene::{Aabb, LightKind, Scene};
use crate::sh::Sh9Rgb;
use crate::trace::{Ray, Tracer, MIN_T};
use glam::{DVec3, Vec3};
pub use paths::Paths;
use plan::{Channels, EffectsPlan};
use rayon::prelude::*;
use serde::Serialize;
use std::ops::{Add, AddAssign, Mul};

/// Secondary rays start this far (metres) off the surface, along its normal, and at `t = 0`
/// ([`Ray::from_surface`]), so they do not hit the surface they leave but do hit one that meets
/// it.
pub const SURFACE_OFFSET: f32 = 2.0 * MIN_T;

/// What the transport found at one ELP.
#[derive(Clone, Debug, PartialEq)]
pub struct ElpLight {
    /// Incoming radiance (zero for an ELP inside geometry).
    pub sh: Sh9Rgb,
    /// Outside geometry (see [`validity`]).
    pub valid: bool,
    /// Fraction of the ELP's rays that hit geometry within `features.occlusion_distance`.
    pub occlusion: f32,
    /// How much the normals of the surfaces around the ELP differ (feature 25; see
    /// [`normal_variance`]). Measured here, with the ELP's other rays, so that features never
    /// trace and a placement whose results all come from the cache needs no BVH (evaluation
    /// points measure it too: `features.samples` rays beside their hundreds).
    pub normal_variance: f32,
}

impl ElpLight {
    /// What transport finds at an ELP inside geometry: no light, fully occluded.
    pub const INSIDE_GEOMETRY: ElpLight = ElpLight { sh: Sh9Rgb::ZERO, valid: false, occlusion: 1.0, normal_variance: 0.0 };
}

/// Work done, per effect. Pure function of scene + settings (it is part of the output).
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize)]
pub struct Work {
    pub validity_rays: u64,
    pub primary_rays: u64,
    pub bounce_rays: u64,
    /// Shadow rays, per scene light (same order as the scene's lights).
    pub shadow_rays: Vec<u64>,
    pub spot_cone_tests: u64,
    /// Surface hits whose emission was added.
    pub emission_terms: u64,
    /// Escaping rays whose sky radiance was added.
    pub sky_terms: u64,
    /// Colour channels carried per path (1 for a grey scene).
    pub channels: u32,
}

impl Work {
    /// Every ray cast: validity, primary, bounce and shadow.
    pub fn rays(&self) -> u64 {
        self.validity_rays + self.primary_rays + self.bounce_rays + self.shadow_rays.iter().sum::<u64>()
    }

    /// No work yet, for a bake of `scene` under `plan`.
    pub fn none(scene: &Scene, plan: &EffectsPlan) -> Work {
        Work { channels: plan_channels(plan), shadow_rays: vec![0; scene.lights.len()], ..Work::default() }
    }

    pub fn add(&mut self, other: &Work) {
        self.validity_rays += other.validity_rays;
        self.primary_rays += other.primary_rays;
        self.bounce_rays += other.bounce_rays;
        self.spot_cone_tests += other.spot_cone_tests;
        self.emission_terms += other.emission_terms;
        self.sky_terms += other.sky_terms;
        if self.shadow_rays.len() < other.shadow_rays.len() {
            self.shadow_rays.resize(other.shadow_rays.len(), 0);
        }
        for (sum, n) in self.shadow_rays.iter_mut().zip(&other.shadow_rays) {
            *sum += n;
        }
    }
}

/// The light field over the grid.
#[derive(Clone, Debug)]
pub struct Bake {
    /// One per ELP, in grid order.
    pub elps: Vec<ElpLight>,
    pub work: Work,
}

/// Traces every ELP of `grid`, calling `elp_done` after each.
pub fn bake(scene: &Scene, tracer: &Tracer, grid: &Grid, config: &Config, plan: &EffectsPlan, elp_done: &(dyn Fn() + Sync)) -> Bake {
    bake_points(scene, tracer, &grid.elps, config, plan, elp_done)
}

/// Traces arbitrary points, each seeded by its `id` (evaluation points use ids of their own).
pub fn bake_points(scene: &Scene, tracer: &Tracer, points: &[Elp], config: &Config, plan: &EffectsPlan, elp_done: &(dyn Fn() + Sync)) -> Bake {
    let transport = Transport::new(scene, config, plan);
    let results: Vec<(ElpLight, Work)> = points
        .par_iter()
        .map_init(Paths::default, |paths, elp| {
            let result = transport.elp(elp, &mut Traced::new(tracer, config), paths);
            elp_done();
            result
        })
        .collect();
    let mut work = Work::none(scene, plan);
    let elps = results
        .into_iter()
        .map(|(light, elp_work)| {
            work.add(&elp_work);
            light
        })
        .collect();
    Bake { elps, work }
}

/// Which of an ELP's ray queries this is. Transport asks them in a fixed order (validity rays,
/// then each path vertex by vertex with its shadow rays, the direct light at the ELP, the
/// normal-variance rays), and every query's ray is a function of the ELP, the settings and the
/// answers to the queries before it on the same path: the cache's memo is indexed by it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Query {
    /// The `k`-th validity ray.
    Validity(u32),
    /// The ray leaving vertex `depth` (0: the ELP) of path `ray`.
    Path { ray: u32, depth: u32 },
    /// The `k`-th normal-variance ray.
    Normal(u32),
}

/// Where a shadow ray starts.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ShadowFrom {
    /// The surface point the last [`Query::Path`] found.
    Vertex,
    /// The ELP (direct light at the probe).
    Elp,
}

/// A shadow ray's answer: the light is in sight, or something is in the way, with the triangle
/// found there where the answer came from the tracer (a stored answer keeps only the bit). The
/// triangle is a hint, not part of the answer: a ray cast later from near there tests it
/// first ([`crate::trace::blocks`]), and which triangle the tracer finds depends on its BVH.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Occlusion {
    Clear,
    Blocked(Option<u32>),
}

impl Occlusion {
    /// The tracer's answer for `ray`.
    pub fn traced(tracer: &Tracer, ray: &Ray) -> Occlusion {
        match tracer.blocker(ray) {
            Some(triangle) => Occlusion::Blocked(Some(triangle)),
            None => Occlusion::Clear,
        }
    }

    pub fn of(blocked: bool) -> Occlusion {
        if blocked {
            Occlusion::Blocked(None)
        } else {
            Occlusion::Clear
        }
    }

    pub fn blocked(self) -> bool {
        self != Occlusion::Clear
    }
}

/// A surface a query's ray hit: what transport reads of a [`Hit`](crate::trace::Hit).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SurfaceHit {
    /// Index into the scene's triangles.
    pub triangle: u32,
    /// Barycentrics, as the tracer computed them: the point is rebuilt from them bit for bit.
    pub u: f32,
    pub v: f32,
    pub front: bool,
    /// Closer than `features.occlusion_distance` (the occlusion feature reads it of primaries).
    pub near: bool,
}

/// Answers transport's ray queries: the tracer itself ([`Traced`]), or the cache's memo of
/// earlier answers, which must give exactly what the tracer would.
pub trait Oracle {
    fn closest(&mut self, ray: &Ray, query: Query) -> Option<SurfaceHit>;
    /// Whether `ray`, toward scene light `light`, is blocked.
    fn occluded(&mut self, ray: &Ray, from: ShadowFrom, light: usize) -> Occlusion;
    /// Paths `paths`, whose vertices are `vertices`, of `record` were copied from the record
    /// instead of asked ([`Transport::elp_retouched`]).
    fn copied(&mut self, _record: &Paths, _paths: std::ops::Range<usize>, _vertices: std::ops::Range<usize>) {}
}

/// Every query goes to the tracer.
pub struct Traced<'a> {
    tracer: &'a Tracer,
    near: f32,
}

impl<'a> Traced<'a> {
    pub fn new(tracer: &'a Tracer, config: &Config) -> Traced<'a> {
        Traced::new_with_near(tracer, config.features.occlusion_distance as f32)
    }

    /// Hits closer than `near` metres are [`SurfaceHit::near`].
    pub fn new_with_near(tracer: &'a Tracer, near: f32) -> Traced<'a> {
        Traced { tracer, near }
    }

}

impl SurfaceHit {
    /// The tracer's `hit` as transport reads it; hits closer than `near` metres are near.
    pub fn new(hit: &crate::trace::Hit, near: f32) -> SurfaceHit {
        SurfaceHit { triangle: hit.triangle, u: hit.u, v: hit.v, front: hit.front, near: hit.t < near }
    }
}

impl Oracle for Traced<'_> {
    fn closest(&mut self, ray: &Ray, _: Query) -> Option<SurfaceHit> {
        self.tracer.closest_hit(ray).map(|h| SurfaceHit::new(&h, self.near))
    }

    fn occluded(&mut self, ray: &Ray, _: ShadowFrom, _: usize) -> Occlusion {
        Occlusion::traced(self.tracer, ray)
    }
}

/// The region lights must reach to matter: the geometry and the probe volume.
pub fn reach(scene: &Scene, grid: &Grid) -> Aabb {
    let mut reach = scene.bounds;
    let g = grid.bounds();
    if !g.is_empty() {
        reach.grow(g.min);
        reach.grow(g.max);
    }
    reach
}

fn plan_channels(plan: &EffectsPlan) -> u32 {
    match plan.channels {
        Channels::Luminance => 1,
        Channels::Rgb => 3,
    }
}

/// One bake's settings and scene, shared by its ELPs.
pub struct Transport<'a> {
    scene: &'a Scene,
    plan: &'a EffectsPlan,
    /// Indices of the lights the plan enabled.
    lights: Vec<usize>,
    /// Each triangle's material, apart from the triangles: shading a record looks up one per
    /// vertex, and this list stays in cache where the triangles do not.
    triangle_materials: Vec<u32>,
    /// Per scene light, its colour times intensity (what its attenuation weighs), as
    /// [`lights::incident`] computes it.
    radiant: Vec<DVec3>,
    sky: DVec3,
    directions: Vec<Vec3>,
    validity_directions: Vec<Vec3>,
    seed: u64,
    backface_limit: f64,
    /// Where the normal-variance rays start, around the ELP: `features.samples` directions
    /// and `features.radius_spacings` grid spacings.
    normal_sphere: Vec<Vec3>,
    normal_radius: f32,
}

impl<'a> Transport<'a> {
    pub fn new(scene: &'a Scene, config: &Config, plan: &'a EffectsPlan) -> Transport<'a> {
        let sky = match (&config.sky, plan.sky.enabled) {
            (Some(sky), true) => Vec3::from(sky.color).as_dvec3() * sky.intensity as f64,
            _ => DVec3::ZERO,
        };
        Transport {
            scene,
            plan,
            lights: plan.lights.iter().enumerate().filter(|(_, l)| l.enabled).map(|(i, _)| i).collect(),
            triangle_materials: scene.triangles.iter().map(|t| t.material).collect(),
            radiant: scene.lights.iter().map(|l| l.color.as_dvec3() * l.intensity as f64).collect(),
            sky,
            directions: fibonacci_sphere(config.trace.rays as usize),
            validity_directions: validity::directions(config.validity.rays),
            seed: config.trace.seed,
            backface_limit: config.validity.backface_fraction,
            normal_sphere: fibonacci_sphere(config.features.samples as usize),
            normal_radius: config.feature_sphere_radius_m(),
        }
    }

    /// What reaches one ELP, each ray query answered by `oracle`; `paths` is left holding
    /// the record it was shaded from.
    pub fn elp<O: Oracle>(&self, elp: &Elp, oracle: &mut O, paths: &mut Paths) -> (ElpLight, Work) {
        paths.clear(self.scene.lights.len());
        let mut work = Work { shadow_rays: vec![0; self.scene.lights.len()], ..Work::default() };
        let (valid, n_cast) = validity::is_free_space_with(self.scene, elp.position, &self.validity_directions, self.backface_limit, oracle);
        work.validity_rays += n_cast;
        if !valid {
            return (ElpLight::INSIDE_GEOMETRY, work);
        }
        let occlusion = self.trace_paths(elp, &mut work, oracle, paths);
        (work.shadow_rays, work.spot_cone_tests) = paths.light_work();
        let sh = self.shade(elp, paths);
        let normal_variance = normal_variance(self.scene, elp.position, &self.normal_sphere, self.normal_radius, oracle);
        (ElpLight { sh, valid, occlusion, normal_variance }, work)
    }

    /// Traces one path per direction from `elp` and the direct light at it into `paths`;
    /// returns the occlusion feature.
    fn trace_paths<O: Oracle>(&self, elp: &Elp, work: &mut Work, oracle: &mut O, paths: &mut Paths) -> f32 {
        let rotation = probe_rotation(elp.id, self.seed);
        let mut n_near = 0u32;
        for i in 0..self.directions.len() {
            n_near += u32::from(self.trace_path_of(elp, &rotation, i, work, oracle, paths));
        }
        if self.plan.probe_direct_light.enabled {
            for &li in &self.lights {
                self.light_at_elp(li, elp.position, oracle, paths);
            }
        }
        self.occlusion(n_near)
    }

    /// The occlusion feature of an ELP `n_near` of whose paths hit geometry near it first.
    fn occlusion(&self, n_near: u32) -> f32 {
        n_near as f32 / self.directions.len().max(1) as f32
    }

    /// Path `i` of `elp`, whose directions are turned by `rotation`: its primary ray and random
    /// numbers are functions of the ELP, the seed and `i` alone.
    fn trace_path_of<O: Oracle>(&self, elp: &Elp, rotation: &glam::Mat3, i: usize, work: &mut Work, oracle: &mut O, paths: &mut Paths) -> bool {
        let mut rng = HashRng::new(elp.id, self.seed, i as u64);
        self.trace_path(i as u32, Ray::new(elp.position, self.primary_direction(rotation, i)), &mut rng, work, oracle, paths)
    }

    /// The direction of path `i` from an ELP whose directions are turned by `rotation`.
    fn primary_direction(&self, rotation: &glam::Mat3, i: usize) -> Vec3 {
        (*rotation * self.directions[i]).normalize()
    }

    /// Path `index` from an ELP, into `paths`; returns whether its first hit is near.
    ///
    /// Where a path goes is a function of geometry alone (directions from the RNG and the
    /// geometric normal); materials and lights only weigh what it finds ([`Transport::shade`]),
    /// so the cache can keep the path and re-weigh it. A path ends where the estimator has
    /// nothing more to add: at the planned depth, an escape, the back of a single-sided
    /// surface, a black surface.
    fn trace_path<O: Oracle>(&self, index: u32, mut ray: Ray, rng: &mut HashRng, work: &mut Work, oracle: &mut O, paths: &mut Paths) -> bool {
        if !self.plan.shading.enabled {
            work.primary_rays += 1;
            // Nothing emits: the radiance is zero, but occlusion still needs the first hit. It is
            // recorded as the path's one vertex, unlit, so that the cache's walk after a mesh
            // edit tests its segment too (shading it adds exactly zero).
            let hit = oracle.closest(&ray, Query::Path { ray: index, depth: 0 });
            if let Some(hit) = hit {
                paths.vertex(hit.triangle, hit.front, self.scene.triangles[hit.triangle as usize].point(hit.u, hit.v));
            }
            let near = hit.is_some_and(|h| h.near);
            paths.end_path(hit.is_none(), near);
            return near;
        }
        let mut near = false;
        let mut escaped = false;
        for depth in 0..=self.plan.bounces.count {
            if depth == 0 { work.primary_rays += 1 } else { work.bounce_rays += 1 }
            let Some(hit) = oracle.closest(&ray, Query::Path { ray: index, depth }) else {
                work.sky_terms += u64::from(self.plan.sky.enabled);
                escaped = true;
                break;
            };
            if depth == 0 {
                near = hit.near;
            }
            let triangle = &self.scene.triangles[hit.triangle as usize];
            let material = &self.scene.materials[triangle.material as usize];
            let point = triangle.point(hit.u, hit.v);
            paths.vertex(hit.triangle, hit.front, point);
            // The back of a single-sided surface is the inside of a solid: opaque and black.
            if !hit.front && !material.double_sided {
                break;
            }
            work.emission_terms += u64::from(self.plan.emission.enabled);
            if material.albedo.max_element() <= 0.0 {
                break;
            }
            let (origin, normal) = paths::shading_point(triangle, hit.front, point);
            paths.lit();
            self.lights_at_vertex(origin, normal, oracle, paths);
            if depth == self.plan.bounces.count {
                break;
            }
            let dir = cosine_hemisphere_direction(normal, rng.next_f32(), rng.next_f32());
            ray = Ray::from_surface(origin, dir);
        }
        paths.end_path(escaped, near);
        near
    }

    /// Every enabled light's shadow query from a surface point, into `paths`.
    fn lights_at_vertex<O: Oracle>(&self, origin: Vec3, normal: Vec3, oracle: &mut O, paths: &mut Paths) {
        for &li in &self.lights {
            let mut cone_tests = 0;
            let query = self.light_query(li, origin, Some(normal), &mut cone_tests, |ray| oracle.occluded(ray, ShadowFrom::Vertex, li));
            paths.cone_tests(li, cone_tests);
            if let Some((term, _)) = query {
                paths.query_at_vertex(term);
            }
        }
    }

    /// Light `li`'s shadow query from the ELP `point`, into `paths`.
    fn light_at_elp<O: Oracle>(&self, li: usize, point: Vec3, oracle: &mut O, paths: &mut Paths) {
        let mut cone_tests = 0;
        let query = self.light_query(li, point, None, &mut cone_tests, |ray| oracle.occluded(ray, ShadowFrom::Elp, li));
        paths.cone_tests(li, cone_tests);
        if let Some((term, to_light)) = query {
            paths.query_at_elp(term, to_light);
        }
    }
}

/// `1 − ‖Σn‖/k` over the k surfaces hit by rays from the points `centre + radius · s` back
/// through `centre`, normals facing the ray: the mean of `1 − n·n̄` for the mean direction n̄,
/// 0 with no hit. Geometry, not light, so these rays are not counted in [`Work`].
fn normal_variance<O: Oracle>(scene: &Scene, centre: Vec3, sphere: &[Vec3], radius: f32, oracle: &mut O) -> f32 {
    let mut sum = Vec3::ZERO;
    let mut n_hits = 0u32;
    for (k, &s) in sphere.iter().enumerate() {
        let ray = Ray { tmax: 2.0 * radius, ..Ray::new(centre + s * radius, -s) };
        if let Some(hit) = oracle.closest(&ray, Query::Normal(k as u32)) {
            let n = scene.triangles[hit.triangle as usize].normal_raw().normalize_or_zero();
            sum += if n.dot(ray.dir) > 0.0 { -n } else { n };
            n_hits += 1;
        }
    }
    if n_hits == 0 { 0.0 } else { (1.0 - sum.length() / n_hits as f32).max(0.0) }
}

/// The shadow ray from `origin` toward a light: a function of the origin and the light's
/// position (or, for a directional light, its direction) alone. It counts hits from `t = 0`: the
/// origin is an ELP in free space or a shading point lifted off its surface, and a wall that close
/// to it (at a concave corner) must block the light.
pub fn shadow_ray(origin: Vec3, kind: LightKind, light_position: Vec3, to_light: Vec3) -> Ray {
    match kind {
        LightKind::Directional => Ray::from_surface(origin, to_light),
        // Stop just short of the light: a light inside a lamp shade is not hidden by its bulb.
        _ => Ray { tmax: (light_position - origin).length() * (1.0 - 1e-5), ..Ray::from_surface(origin, to_light) },
    }
}

/// Radiance carried along a path: RGB, or one channel when the whole scene is grey. Both run
/// the same arithmetic per channel, so a grey scene gives identical numbers either way.
trait Radiance: Copy + Default + Add<Output = Self> + AddAssign + Mul<Output = Self> + Mul<f64, Output = Self> {
    /// From RGB whose channels are equal when `Self` has one channel.
    fn from_rgb(rgb: DVec3) -> Self;
    fn to_rgb(self) -> DVec3;
}

impl Radiance for f64 {
    fn from_rgb(rgb: DVec3) -> f64 {
        rgb.x
    }
    fn to_rgb(self) -> DVec3 {
        DVec3::splat(self)
    }
}

impl Radiance for DVec3 {
    fn from_rgb(rgb: DVec3) -> DVec3 {
        rgb
    }
    fn to_rgb(self) -> DVec3 {
        self
    }
}
