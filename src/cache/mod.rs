//! The incremental bake: per-ELP transport results kept per cell in a [`Store`], re-traced only
//! where something they depend on changed. A cache makes a placement faster, never different.
//!
//! **The rule.** A cell (a world-anchored cube of `cache.cell_elps`³ ELPs) is reused when the
//! blake3 *digest* of everything its results depended on equals the digest stored with them:
//!
//! - the **global** inputs: the cache schema and lpnnd version; the settings transport reads
//!   (`unit_scale`, `grid.spacing`, `cache.cell_elps`, the footprint split, `[trace]`, `[validity]`,
//!   `[features]`: occlusion and normal variance are measured with the light); the local frame's
//!   origin and the range of cells holding geometry (rays that leave it can hit nothing); the
//!   plan's scene-wide decisions (bounce count, which depends on the scene-wide albedo, colour
//!   channels, shading, emission, direct light at probes);
//! - the lattice range of the cell's ELPs (a changed volume re-traces a cut cell);
//! - its **footprint**: the hash of every geometry cell (`cache.footprint_split` per cell edge)
//!   its validity, primary, bounce, shadow and normal-variance rays passed through, up to their
//!   hit (shadow rays up to the first blocker their search found: [`cells`]), with the cell's
//!   index; a cell's hash covers its triangles' vertices, closedness and material index;
//! - every **material** its rays hit (index, albedo, emission, sidedness): recolouring a material
//!   re-traces only the cells that saw it;
//! - every **light** in the plan that can reach one of the cells holding a point where the cell's
//!   paths evaluated lights (within its range, or unbounded), with its index and all its
//!   parameters: a light out of reach there adds nothing and counts no work, whatever it is, so
//!   moving, recolouring, adding or removing it cannot change the cell;
//! - the **sky** (on or off, colour, intensity), if one of the cell's paths escaped.
//!
//! The digest is recomputed from the current scene and the stored footprint, so reuse does not
//! depend on the edit history, and a cache written by any earlier state is used correctly.
//! Features, selection and output are recomputed from the (partly reused) bake every run.

mod cells;
mod store;

pub use cells::{CellSpace, TooManyCells, MAX_CELLS};
pub use store::{schema_tag, SceneKey, Store, StoreError, SCHEMA};

use crate::config::Config;
use crate::grid::Grid;
use crate::scene::{Light, LightKind, Scene};
use crate::trace::{LazyTracer, Tracer};
use crate::transport::{self, plan::EffectsPlan, Bake, Work};
use cells::{CellRuns, Footprint, IndexSet};
use glam::{DVec3, IVec3};
use rayon::prelude::*;
use serde::Serialize;
use std::collections::HashMap;
use store::Record;

/// What the cache did for one bake.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize)]
pub struct CacheStats {
    pub cells: usize,
    pub cells_retraced: usize,
    pub cells_reused: usize,
    pub elps_retraced: usize,
    /// Rays cast by the re-traced cells, and by all cells (reused ones as recorded): the share
    /// of tracing work an update redid, which cells alone do not tell (cells differ in cost).
    pub rays_retraced: u64,
    pub rays: u64,
    /// Bytes of the store file after the bake.
    pub store_bytes: u64,
}

/// [`transport::bake`], reusing what `store` holds for `scene` and storing what it traced; the
/// BVH is built only if some cell must be traced.
/// Store failures are warnings: the bake is always complete and exact. `None` when `cancelled`
/// said so before every cell was done (the cells traced by then are stored).
#[allow(clippy::too_many_arguments)]
pub fn bake(
    store: &Store,
    scene: &Scene,
    tracer: &LazyTracer,
    grid: &Grid,
    config: &Config,
    plan: &EffectsPlan,
    elp_done: &(dyn Fn() + Sync),
    cancelled: &(dyn Fn() -> bool + Sync),
) -> Option<(Bake, Option<CacheStats>)> {
    let n = config.cache.cell_elps as i32;
    let space = match CellSpace::new(scene, grid.bounds(), n as f64 * grid.spacing_m, config.cache.footprint_split) {
        Ok(space) => space,
        Err(e) => {
            tracing::warn!("{}: not using the cache: {e}", scene.source.display());
            return Some((transport::bake(scene, tracer.get(), grid, config, plan, elp_done), None));
        }
    };
    let context = Context { scene, space: &space, plan, config, cell_hashes: cells::hash_cells(scene, &space), global: global_hash(config, plan, &space) };
    let key = SceneKey::of(&scene.source);
    let stored: HashMap<IVec3, Vec<u8>> = match store.records(key) {
        Ok(records) => records.into_iter().collect(),
        Err(e) => {
            tracing::warn!("{}: cannot read the cache, re-tracing everything: {e}", store.path().display());
            HashMap::new()
        }
    };

    let cells = elp_cells(grid, n);
    // Decided before anything is traced, so the BVH is built only if a cell needs it, and then
    // once, with the whole thread pool (not inside a task the other threads would wait on).
    let reusable: Vec<Option<Record>> = cells
        .par_iter()
        .map(|&(cell, lo, hi)| {
            stored.get(&cell).and_then(|bytes| Record::decode(bytes)).filter(|r| {
                (r.elps_lo, r.elps_hi) == (lo, hi) && context.digest(lo, hi, &r.footprint, &r.materials, &r.lit, r.lit_outside, r.escaped) == r.digest
            })
        })
        .collect();
    if reusable.iter().any(Option::is_none) {
        tracer.get();
    }
    let outcomes: Vec<Option<(Record, bool)>> = cells
        .par_iter()
        .zip(reusable)
        .map(|(&(_, lo, hi), reusable)| match reusable {
            Some(record) => {
                record.elps.iter().for_each(|_| elp_done());
                Some((record, false))
            }
            None => (!cancelled()).then(|| (context.trace(tracer.get(), grid, lo, hi, elp_done), true)),
        })
        .collect();
    let complete = outcomes.iter().all(Option::is_some);

    let mut elps = vec![transport::ElpLight::INSIDE_GEOMETRY; grid.elps.len()];
    let mut work = Work::none(scene, plan);
    let mut stats = CacheStats { cells: cells.len(), ..CacheStats::default() };
    let mut puts = Vec::new();
    for (&(cell, lo, hi), (record, traced)) in cells.iter().zip(outcomes).filter_map(|(c, o)| Some((c, o?))) {
        for (id, light) in store::lattice_ids(lo, hi).zip(&record.elps) {
            elps[grid.index(id).expect("cell ranges lie in the grid")] = light.clone();
        }
        work.add(&record.work);
        stats.rays += record.work.rays();
        if traced {
            stats.cells_retraced += 1;
            stats.elps_retraced += record.elps.len();
            stats.rays_retraced += record.work.rays();
            puts.push((cell, record.encode()));
        } else {
            stats.cells_reused += 1;
        }
    }
    let current: std::collections::HashSet<IVec3> = cells.iter().map(|c| c.0).collect();
    let removes: Vec<IVec3> = match complete {
        true => stored.keys().filter(|c| !current.contains(c)).copied().collect(),
        false => Vec::new(),
    };
    if !puts.is_empty() || !removes.is_empty() {
        if let Err(e) = store.write(key, &puts, &removes) {
            tracing::warn!("{}: cannot write the cache (the placement is unaffected): {e}", store.path().display());
        }
    }
    stats.store_bytes = store.file_bytes();
    complete.then_some((Bake { elps, work }, Some(stats)))
}

/// The ELP cells of `grid` in canonical order: cell coordinates and the lattice range of its
/// ELPs inside the grid.
fn elp_cells(grid: &Grid, n: i32) -> Vec<(IVec3, IVec3, IVec3)> {
    let (lo, hi) = (grid.lo.div_euclid(IVec3::splat(n)), grid.hi.div_euclid(IVec3::splat(n)));
    store::lattice_ids(lo, hi)
        .map(|cell| {
            let first = cell * n;
            (cell, first.max(grid.lo), (first + IVec3::splat(n - 1)).min(grid.hi))
        })
        .collect()
}

/// Everything the digests of one bake share.
struct Context<'a> {
    scene: &'a Scene,
    space: &'a CellSpace,
    plan: &'a EffectsPlan,
    config: &'a Config,
    cell_hashes: Vec<[u8; 32]>,
    global: [u8; 32],
}

impl Context<'_> {
    /// The digest of a cell's dependencies as they are now (see the module doc).
    #[allow(clippy::too_many_arguments)]
    fn digest(&self, lo: IVec3, hi: IVec3, footprint: &CellRuns, materials: &IndexSet, lit: &CellRuns, lit_outside: bool, escaped: bool) -> [u8; 32] {
        let mut h = blake3::Hasher::new();
        h.update(&self.global);
        for c in lo.to_array().into_iter().chain(hi.to_array()) {
            h.update(&c.to_le_bytes());
        }
        // The footprint's cells that hold geometry, with their index: with the footprint fixed by
        // the record, this names every cell's state (the others are empty), in far fewer bytes
        // where rays crossed open air. A footprint from another cell space cannot match: the
        // space is in the global hash.
        let mut cells = Vec::new();
        for cell in footprint.iter().take_while(|&c| (c as usize) < self.cell_hashes.len()) {
            let hash = &self.cell_hashes[cell as usize];
            if *hash != cells::EMPTY_CELL {
                cells.extend(cell.to_le_bytes());
                cells.extend(hash);
            }
        }
        h.update(&cells);
        h.update(b"materials");
        for m in materials.iter() {
            h.update(&m.to_le_bytes());
            // A material index past the end cannot match: the triangles that used it changed.
            h.update(&self.scene.materials.get(m as usize).map_or_else(|| b"gone".to_vec(), cells::material_bytes));
        }
        h.update(b"lights");
        let lit_boxes = self.space.boxes(lit);
        for (i, (light, light_plan)) in self.scene.lights.iter().zip(&self.plan.lights).enumerate() {
            if light_plan.enabled && (lit_outside || lit_boxes.iter().any(|&b| reaches(light, b))) {
                h.update(&(i as u32).to_le_bytes());
                h.update(&light_bytes(light));
            }
        }
        if escaped {
            h.update(b"sky");
            h.update(&[u8::from(self.plan.sky.enabled)]);
            if let Some(sky) = &self.config.sky {
                for c in sky.color.iter().chain([&sky.intensity]) {
                    h.update(&c.to_le_bytes());
                }
            }
        }
        *h.finalize().as_bytes()
    }

    /// Traces the ELPs of `lo..=hi` and records what they depended on.
    fn trace(&self, tracer: &Tracer, grid: &Grid, lo: IVec3, hi: IVec3, elp_done: &(dyn Fn() + Sync)) -> Record {
        let points = store::elps_of(lo, hi, grid);
        let (traced, f) = transport::bake_recorded(self.scene, tracer, &points, self.config, self.plan, || Footprint::new(self.space, self.scene.materials.len()), elp_done);
        let mut work = Work::default();
        let mut elps = Vec::with_capacity(traced.len());
        for (light, elp_work) in traced {
            elps.push(light);
            work.add(&elp_work);
        }
        let (footprint, lit) = (f.rays.runs(), f.lit.runs());
        let digest = self.digest(lo, hi, &footprint, &f.materials, &lit, f.lit_outside, f.escaped);
        Record { digest, elps_lo: lo, elps_hi: hi, escaped: f.escaped, lit_outside: f.lit_outside, work, footprint, materials: f.materials, lit, elps }
    }
}

/// Whether `light` can send anything to a point of the local-frame box `min..=max`
/// (conservatively: a bounded light counts up to its range plus a margin for rounding).
fn reaches(light: &Light, (min, max): (DVec3, DVec3)) -> bool {
    match (light.kind, light.range) {
        (LightKind::Directional, _) | (_, None) => true,
        (_, Some(range)) => {
            let p = light.position.as_dvec3();
            p.distance(p.clamp(min, max)) < range as f64 * (1.0 + 1e-5) + 1e-4
        }
    }
}

/// Everything transport reads of a light.
fn light_bytes(light: &Light) -> Vec<u8> {
    let (tag, cones) = match light.kind {
        LightKind::Point => (0u8, [0.0; 2]),
        LightKind::Spot { inner_cone, outer_cone } => (1, [inner_cone, outer_cone]),
        LightKind::Directional => (2, [0.0; 2]),
    };
    let mut bytes = vec![tag, u8::from(light.range.is_some())];
    let floats = [light.position, light.direction, light.color].into_iter().flat_map(|v| v.to_array()).chain(cones).chain([light.intensity, light.range.unwrap_or(0.0)]);
    bytes.extend(floats.flat_map(f32::to_le_bytes));
    bytes
}

/// The inputs every cell of a bake depends on (see the module doc).
fn global_hash(config: &Config, plan: &EffectsPlan, space: &CellSpace) -> [u8; 32] {
    #[derive(Serialize)]
    struct Global<'a> {
        schema: String,
        unit_scale: f64,
        spacing: f64,
        cell_elps: u32,
        footprint_split: u32,
        trace: &'a crate::config::TraceConfig,
        validity: &'a crate::config::ValidityConfig,
        features: &'a crate::config::FeaturesConfig,
        origin_m: [f64; 3],
        cells: [[i32; 3]; 2],
        bounces: u32,
        channels: transport::plan::Channels,
        shading: bool,
        emission: bool,
        probe_direct_light: bool,
    }
    let global = Global {
        schema: schema_tag(),
        unit_scale: config.unit_scale,
        spacing: config.grid.spacing,
        cell_elps: config.cache.cell_elps,
        footprint_split: space.split,
        trace: &config.trace,
        validity: &config.validity,
        features: &config.features,
        origin_m: space.origin_m().to_array(),
        cells: [space.lo.to_array(), space.hi.to_array()],
        bounces: plan.bounces.count,
        channels: plan.channels,
        shading: plan.shading.enabled,
        emission: plan.emission.enabled,
        probe_direct_light: plan.probe_direct_light.enabled,
    };
    *blake3::hash(&serde_json::to_vec(&global).expect("plain data serializes")).as_bytes()
}
