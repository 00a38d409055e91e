//! The traced light at points off the lattice (the objective's evaluation points, which greedy
//! and rounds decimate against), with each point's shading record kept in memory: after an
//! edit that leaves where their paths go as it was (no triangle, point or setting that decides
//! them changed: colours, intensities, emission, the sky's colour, lights moved or turned), the
//! points are shaded again from their records, re-lit first where lights moved (shadow rays
//! toward those only), instead of traced afresh. Shading is transport's own code and order, and
//! a re-light follows the same rule as the ELPs' ([`Transport::relight`]), so the light is the
//! same bits as a trace's.

use super::geometry::Table;
use super::memo::{relit_occlusion, Counts, LightKey};
use super::{lights_then, placements, shade_global};
use crate::config::Config;
use crate::grid::Elp;
use crate::scene::Scene;
use crate::sh::Sh9Rgb;
use crate::trace::Tracer;
use crate::transport::{plan::EffectsPlan, ElpLight, Paths, Traced, Transport};
use rayon::prelude::*;

/// The records of one set of points' last trace or re-shade.
pub struct PointRecords {
    /// What decided where their paths went ([`paths_key`]).
    key: [u8; 32],
    /// Each light's placement when the records were last lit (`None`: disabled), and where its
    /// shadow rays went.
    lights: Vec<Option<Vec<u8>>>,
    keys: Vec<LightKey>,
    /// Per point, its record; `None` inside geometry (its light is zero).
    paths: Vec<Option<Paths>>,
}

impl PointRecords {
    /// Bytes the records hold.
    pub fn heap_bytes(&self) -> usize {
        self.paths.iter().flatten().map(Paths::heap_bytes).sum()
    }
}

/// How the light at the points was made.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Made {
    Traced,
    /// From the kept records, lights evaluated again first (`shadow_rays` traced toward the
    /// lights that moved).
    Reshaded { shadow_rays: u64 },
}

/// What [`crate::transport::bake_points`] gives for `points` (their SH), traced, or shaded from
/// `kept` where its records still say where every path goes; with the records for next time.
pub fn light_at(scene: &Scene, tracer: &Tracer, points: &[Elp], config: &Config, plan: &EffectsPlan, kept: Option<PointRecords>) -> (Vec<Sh9Rgb>, PointRecords, Made) {
    let transport = Transport::new(scene, config, plan);
    let key = paths_key(scene, points, config, plan);
    let lights = placements(scene, plan);
    let keys: Vec<LightKey> = scene.lights.iter().map(LightKey::of).collect();
    if let Some(mut kept) = kept.filter(|k| k.key == key && k.paths.len() == points.len()) {
        let (previous, same_rays) = lights_then(&lights, &keys, &kept.lights, &kept.keys);
        let relight = kept.lights != lights;
        let shadow_rays = std::sync::atomic::AtomicU64::new(0);
        let sh = points
            .par_iter()
            .zip(&mut kept.paths)
            .map(|(point, record)| match record {
                None => ElpLight::INSIDE_GEOMETRY.sh,
                Some(paths) => {
                    if relight {
                        let mut counts = Counts::default();
                        transport.relight(point, paths, &previous, &same_rays, &mut |ray, hints| relit_occlusion(&scene.triangles, || tracer, ray, hints, &mut counts));
                        shadow_rays.fetch_add(counts.shadow_rays, std::sync::atomic::Ordering::Relaxed);
                    }
                    transport.shade(point, paths)
                }
            })
            .collect();
        let records = PointRecords { key, lights, keys, paths: kept.paths };
        return (sh, records, Made::Reshaded { shadow_rays: shadow_rays.into_inner() });
    }
    let (sh, paths): (Vec<Sh9Rgb>, Vec<Option<Paths>>) = points
        .par_iter()
        .map_init(Paths::default, |paths, point| {
            let (light, _) = transport.elp(point, &mut Traced::new(tracer, config), paths);
            // A clone holds no more than the record does.
            (light.sh, light.valid.then(|| paths.clone()))
        })
        .unzip();
    (sh, PointRecords { key, lights, keys, paths }, Made::Traced)
}

/// What decides where the paths of `points` go and where they stop, besides the lights: the
/// points, the triangles (and which are closed), the settings transport traces with and the
/// plan's scene-wide decisions ([`shade_global`]), each material's sidedness and blackness,
/// whether the sky is on. Colours and emission are left out: shading reads them.
fn paths_key(scene: &Scene, points: &[Elp], config: &Config, plan: &EffectsPlan) -> [u8; 32] {
    let mut h = blake3::Hasher::new();
    h.update(b"points");
    h.update(&shade_global(config, plan));
    h.update(&[u8::from(plan.sky.enabled)]);
    h.update(&Table::of(scene).id);
    for m in &scene.materials {
        h.update(&[u8::from(m.double_sided), u8::from(m.albedo.max_element() > 0.0)]);
    }
    for p in points {
        p.id.to_array().iter().for_each(|c| {
            h.update(&c.to_le_bytes());
        });
        p.position.to_array().iter().for_each(|c| {
            h.update(&c.to_le_bytes());
        });
    }
    *h.finalize().as_bytes()
}
