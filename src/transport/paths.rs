//! What shading reads of an ELP's paths, recorded as transport traces them, and the shading
//! that reads it back.
//!
//! Transport runs in two steps: tracing decides where each path goes and which lights each
//! vertex sees (geometry and light *placement*: triangles, shadow-ray answers, attenuation and
//! cosine), and shading weighs that by the materials, the lights' colours and intensities and
//! the sky. [`Paths`] is what passes between them. A bake shades each record as soon as it is
//! made; the daemon keeps the records (`cache::KeptPaths`), so an edit that changes only what
//! shading weighs by re-shades an ELP from its record, without its tape or a ray, in the same
//! code and order: the same bits.

use super::lights::{incident, LightTests};
use super::{shadow_ray, Radiance, Transport};
use crate::trace::Ray;
use crate::grid::Elp;
use crate::sampling::probe_rotation;
use crate::scene::Light;
use crate::sh::{ShAccumulator, Sh9Rgb};
use glam::{DVec3, Vec3};

/// One ELP's paths as shading reads them.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Paths {
    /// Per path, in ray order: its vertex count times two, plus one if it escaped to the sky.
    ends: Vec<u8>,
    /// Per vertex, in path order: the hit triangle's index, the top bit set for a back face.
    vertices: Vec<u32>,
    /// Per vertex: where its direct-light terms end in `terms`.
    term_ends: Vec<u32>,
    /// Per vertex: the shading point its lights were evaluated at (`NAN` where the path
    /// stopped before evaluating them), for a re-light when a light moves.
    origins: Vec<Vec3>,
    /// The lights a vertex sees, in the order transport visited them.
    terms: Vec<Term>,
    /// The punctual lights the ELP itself sees (direct light at the probe): light, direction
    /// toward it, attenuation.
    at_elp: Vec<(u32, Vec3, f64)>,
    /// Vertices of the paths ended so far.
    ended: u32,
}

/// One light seen from a vertex: its attenuation there (irradiance per unit of the light's
/// colour times intensity) and the cosine at the surface.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Term {
    light: u32,
    cos: f32,
    attenuation: f64,
}

const BACK: u32 = 1 << 31;

impl Paths {
    pub fn clear(&mut self) {
        self.ends.clear();
        self.vertices.clear();
        self.term_ends.clear();
        self.origins.clear();
        self.terms.clear();
        self.at_elp.clear();
        self.ended = 0;
    }

    /// A vertex of the path being recorded.
    pub(super) fn vertex(&mut self, triangle: u32, front: bool) {
        debug_assert!(triangle < BACK, "triangle indices fit in 31 bits");
        self.vertices.push(triangle | if front { 0 } else { BACK });
        self.term_ends.push(self.terms.len() as u32);
        self.origins.push(Vec3::NAN);
    }

    /// The last vertex's lights are evaluated at `origin`.
    pub(super) fn lit_at(&mut self, origin: Vec3) {
        *self.origins.last_mut().expect("a vertex is lit") = origin;
    }

    /// Light `light` seen from the last vertex.
    pub(super) fn light_at_vertex(&mut self, light: usize, attenuation: f64, cos: f32) {
        self.terms.push(Term { light: light as u32, cos, attenuation });
        *self.term_ends.last_mut().expect("a light is seen from a vertex") = self.terms.len() as u32;
    }

    /// Light `light` seen from the ELP, toward `to_light`.
    pub(super) fn light_at_elp(&mut self, light: usize, to_light: Vec3, attenuation: f64) {
        self.at_elp.push((light as u32, to_light, attenuation));
    }

    /// Ends the path being recorded: its vertices are those since the last end.
    pub(super) fn end_path(&mut self, escaped: bool) {
        let n = self.vertices.len() - self.ended as usize;
        self.ended = self.vertices.len() as u32;
        self.ends.push(u8::try_from(n << 1).expect("paths have at most 9 vertices") | u8::from(escaped));
    }

    /// The points lights were evaluated at (shadow rays start there).
    pub fn shading_points(&self) -> impl Iterator<Item = Vec3> + '_ {
        self.origins.iter().copied().filter(|p| !p.is_nan())
    }

    /// Per path, in ray order, how many vertices it has: its first hits (a miss ends a path
    /// without a vertex).
    pub fn path_lengths(&self) -> impl Iterator<Item = usize> + '_ {
        self.ends.iter().map(|&e| usize::from(e >> 1))
    }

    /// Renumbers the hit triangles (after an edit that left them but moved their indices).
    pub fn renumber(&mut self, current: impl Fn(u32) -> u32) {
        for v in &mut self.vertices {
            *v = current(*v & !BACK) | (*v & BACK);
        }
    }

    /// Bytes held, for the daemon's accounting.
    pub fn heap_bytes(&self) -> usize {
        self.ends.capacity() + 4 * (self.vertices.capacity() + self.term_ends.capacity()) + 12 * self.origins.capacity() + std::mem::size_of::<Term>() * self.terms.capacity() + 24 * self.at_elp.capacity()
    }
}

/// The irradiance of light `light` from a point it reaches with `attenuation`: the same
/// arithmetic as [`super::lights::incident`]'s, so a recorded term gives its bits.
fn irradiance(light: &Light, attenuation: f64) -> DVec3 {
    light.color.as_dvec3() * light.intensity as f64 * attenuation
}

impl Transport<'_> {
    /// Evaluates the lights again at every shading point of `paths` and at the ELP, after
    /// lights moved, were added, removed or renumbered: the same arithmetic and order as
    /// tracing, so `paths` ends as tracing would leave it. `previous[i]` is the index that a
    /// light placed exactly as scene light `i` had when `paths` was made, if one was; its
    /// visibility is what `paths` held (a shadow ray depends on the light's placement alone).
    /// Any other light's is asked of `occluded` (a shadow ray). Every shadow query's answer goes
    /// to `answered` in tracing's order: the vertex (`None`: the ELP), the light, whether it was
    /// blocked. Returns the light work (shadow rays per light, spot-cone tests), which replaces
    /// the ELP's.
    pub fn relight(&self, elp: &Elp, paths: &mut Paths, previous: &[Option<u32>], occluded: &mut dyn FnMut(&Ray) -> bool, answered: &mut dyn FnMut(Option<usize>, usize, bool)) -> (Vec<u64>, u64) {
        let mut shadow_rays = vec![0u64; self.scene.lights.len()];
        let mut cone_tests = 0;
        let old_terms = std::mem::take(&mut paths.terms);
        // `seen(j)`: whether the light numbered `j` in `paths` was seen from there.
        let mut visible = |li: usize, origin: Vec3, to_light: Vec3, seen: &dyn Fn(u32) -> bool| {
            let light = &self.scene.lights[li];
            match previous.get(li).copied().flatten() {
                Some(j) => seen(j),
                None => !occluded(&shadow_ray(origin, light.kind, light.position, to_light)),
            }
        };
        let mut start = 0;
        for k in 0..paths.vertices.len() {
            let end = paths.term_ends[k] as usize;
            let origin = paths.origins[k];
            if !origin.is_nan() {
                let triangle = &self.scene.triangles[(paths.vertices[k] & !BACK) as usize];
                let geometric = triangle.normal_raw().normalize_or_zero();
                let normal = if paths.vertices[k] & BACK == 0 { geometric } else { -geometric };
                for &li in &self.lights {
                    let mut tests = LightTests::default();
                    let incoming = incident(&self.scene.lights[li], origin, &mut tests);
                    cone_tests += tests.spot_cone_tests;
                    let Some(inc) = incoming else { continue };
                    let cos = normal.dot(inc.to_light);
                    if cos <= 0.0 {
                        continue;
                    }
                    shadow_rays[li] += 1;
                    let seen = visible(li, origin, inc.to_light, &|j| old_terms[start..end].iter().any(|t| t.light == j));
                    answered(Some(k), li, !seen);
                    if seen {
                        paths.terms.push(Term { light: li as u32, cos, attenuation: inc.attenuation });
                    }
                }
            }
            start = end;
            paths.term_ends[k] = paths.terms.len() as u32;
        }
        let old_at_elp = std::mem::take(&mut paths.at_elp);
        if self.plan.probe_direct_light.enabled {
            for &li in &self.lights {
                let mut tests = LightTests::default();
                let incoming = incident(&self.scene.lights[li], elp.position, &mut tests);
                cone_tests += tests.spot_cone_tests;
                let Some(inc) = incoming else { continue };
                shadow_rays[li] += 1;
                let seen = visible(li, elp.position, inc.to_light, &|j| old_at_elp.iter().any(|t| t.0 == j));
                answered(None, li, !seen);
                if seen {
                    paths.at_elp.push((li as u32, inc.to_light, inc.attenuation));
                }
            }
        }
        (shadow_rays, cone_tests)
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
        for (&d, &end) in self.directions.iter().zip(&paths.ends) {
            let dir = (rotation * d).normalize();
            let n = usize::from(end >> 1);
            let radiance = self.shade_path::<L>(paths, first..first + n, end & 1 == 1);
            first += n;
            sh.add_sample(dir, radiance.to_rgb(), 1.0);
        }
        for &(light, to_light, attenuation) in &paths.at_elp {
            sh.add_delta(to_light, irradiance(&self.scene.lights[light as usize], attenuation));
        }
        sh.finish()
    }

    /// One path's radiance: [`Transport::path`]'s shading, term by term in its order.
    fn shade_path<L: Radiance>(&self, paths: &Paths, vertices: std::ops::Range<usize>, escaped: bool) -> L {
        let mut radiance = L::default();
        let mut throughput = L::from_rgb(DVec3::ONE);
        for k in vertices {
            let v = paths.vertices[k];
            let triangle = &self.scene.triangles[(v & !BACK) as usize];
            let material = &self.scene.materials[triangle.material as usize];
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
            let terms = if k == 0 { 0 } else { paths.term_ends[k - 1] as usize }..paths.term_ends[k] as usize;
            let mut direct = L::default();
            for term in &paths.terms[terms] {
                direct += L::from_rgb(irradiance(&self.scene.lights[term.light as usize], term.attenuation) * term.cos as f64);
            }
            radiance += throughput * direct * std::f64::consts::FRAC_1_PI;
        }
        if escaped && self.plan.sky.enabled {
            radiance += throughput * L::from_rgb(self.sky);
        }
        radiance
    }
}
