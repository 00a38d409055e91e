//! The incremental bake: memoised path tracing. Every ray query an ELP's bake asks is kept with
//! its answer (the *tape*, [`memo`]); an update re-runs transport with the tape as its oracle,
//! which answers whatever an edit cannot have changed and traces the rest, so an edit costs the
//! rays it touches and a re-shade of the cells it reaches. A cache makes a placement faster,
//! never different.
//!
//! Where a path goes is a function of geometry alone, so the tape separates what the geometry
//! decided (hits, the skeleton; shadow-ray answers, visibility) from what lights and materials
//! add (shading, redone from the tape without rays). Per cell (a world-anchored cube of
//! `cache.cell_elps`³ ELPs) the store keeps a [`Head`] (results, and what they were computed
//! from) and the cell's tapes.
//!
//! **Reuse without replay.** A cell's stored results are used as they are when
//! - its *tape digest* matches: the cache schema and lpnnd version, the settings that decide
//!   where rays go (`unit_scale`, `grid.spacing`, `cache.cell_elps`, `trace.rays`, `trace.seed`,
//!   `validity.rays`, `[features]`), the local frame's origin and the cell's lattice range;
//! - its tape was proven valid for the current triangles (`valid_table` is the current
//!   [`Table`]);
//! - its *shade digest* matches: every other setting transport reads (`[trace]`, `[validity]`,
//!   the plan's scene-wide decisions), the content (albedo, emission, sidedness, closedness) of
//!   every triangle its rays hit, every enabled light that can reach the box of its shading
//!   points (index and all parameters: a light out of reach there adds nothing and counts no
//!   work), and the sky if a path escaped.
//!
//! **Replay.** Otherwise the cell is re-run with its tape (if the tape digest matches): the
//! answers are exact where they stand (see [`memo`]: the segment test against the triangles
//! that changed since `valid_table`, [`geometry::change`]), traced where not, and shading is the
//! same code in the same order as a bake without a cache, so the result is the same bits. The
//! tape is rewritten only if an answer changed; the head records that it now holds for the
//! current table. Reuse never depends on the edit history: every check compares the stored
//! state with the current scene.
//!
//! **Kept records (the daemon's, in memory: [`KeptPaths`]).** Each ELP's
//! [`Paths`] record, made from the cell's current tape, lets a replayed
//! ELP skip transport: shaded again where only colours changed (its *path digest*, what decides
//! where its paths stop, matches), re-lit first where lights moved (shadow rays toward those
//! only), and, after a mesh edit, tested segment by segment against the changed triangles
//! (`all_clear` and [`memo::Reach`]) before it is replayed. A re-light leaves the stored tape as
//! it was (its shadows keyed to the lights where they were); a replay takes the answers its tape
//! lacks from the record, and a rewritten cell renumbers the tapes it keeps. ARCHITECTURE.md has
//! the exactness argument.

mod geometry;
mod memo;
pub mod points;
mod store;

pub use store::{schema_tag, SceneKey, Store, StoreError, SCHEMA};

use crate::config::Config;
use crate::grid::Grid;
use crate::scene::{Light, LightKind, Scene};
use crate::trace::{LazyTracer, Ray};
use crate::transport::{self, plan::EffectsPlan, Bake, ElpLight, Paths, Transport, Work};
use geometry::{Change, Dirty, Table, GONE};
use glam::{DVec3, IVec3, Vec3};
use memo::{Answer, Context, Counts, LightKey, Memo, Reach, Recorded, Tape};
use rayon::prelude::*;
use serde::Serialize;
use std::collections::HashMap;
use std::sync::{Arc, Mutex};
use store::{ElpTapes, Head, StoredElp, TapeWrite, Writes};

/// What the cache did for one bake.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct CacheStats {
    pub cells: usize,
    /// Cells whose stored results were used as they are.
    pub cells_reused: usize,
    /// Cells re-run from their tapes (re-shaded), and of those, the ones that traced a ray.
    pub cells_replayed: usize,
    pub cells_retraced: usize,
    /// ELPs re-shaded (in replayed cells), and of those, the ones run through transport again
    /// with their tapes (the rest were shaded from their kept [`Paths`]).
    pub elps_reshaded: usize,
    pub elps_replayed: usize,
    /// Of those replayed, the ELPs whose record stood but for some paths, which alone ran again
    /// (the rest copied from the record).
    pub elps_retouched: usize,
    /// ELPs whose kept record's segments were tested against the triangles an edit changed,
    /// and of those, the ones all of whose segments missed them (no query of theirs changed).
    pub elps_walked: usize,
    pub elps_walked_clear: usize,
    /// Ray queries of the whole bake (what a bake without a cache casts), and those traced.
    pub rays: u64,
    pub rays_traced: u64,
    /// Stored answers tested against the triangles an edit changed.
    pub segments_tested: u64,
    /// Closest-hit rays traced where a stored answer could have changed.
    pub segments_retraced: u64,
    /// Closest-hit rays traced with nothing stored (after a vertex that changed, a deeper
    /// path, a new ELP), and the paths that left their tape at a changed vertex.
    pub segments_extended: u64,
    pub suffixes: u64,
    pub shadow_rays_traced: u64,
    /// Shadow rays of re-lit records answered by a triangle that blocked a ray cast near them
    /// (one triangle test, not a traced ray: not in `rays_traced`).
    pub shadow_rays_hinted: u64,
    /// Stored records that failed their integrity check (or had no tape): traced again.
    pub records_damaged: usize,
    /// Bytes written to the store, and of the store file after the bake.
    pub bytes_written: u64,
    pub store_bytes: u64,
    /// Time spent reading and writing the store, milliseconds (inside the bake's time).
    pub read_ms: f64,
    pub write_ms: f64,
    /// Store operations that failed, each with what was done about it (reopened, rebuilt, or
    /// going on without): the placement itself is unaffected.
    pub store_errors: Vec<String>,
}

/// [`transport::bake`], reusing what `store` (and `kept`, if given) holds for `scene` and
/// storing what it computed (after the last cell, or where `kept` defers writes at its
/// `flush`; a level's first bake writes its cells as they are done, ARCHITECTURE.md); the BVH
/// is built only if some ray must be traced. Store failures are warnings: the bake is always
/// complete and exact. `None` when `cancelled` said so before every cell was done (the cells
/// done by then are stored).
#[allow(clippy::too_many_arguments)]
pub fn bake(
    store: &Store,
    kept: Option<&KeptPaths>,
    scene: &Scene,
    tracer: &LazyTracer,
    grid: &Grid,
    config: &Config,
    plan: &EffectsPlan,
    elp_done: &(dyn Fn() + Sync),
    cancelled: &(dyn Fn() -> bool + Sync),
) -> Option<(Bake, Option<CacheStats>)> {
    let started = std::time::Instant::now();
    let key = SceneKey::of(&scene.source);
    let store_errors = std::sync::Mutex::new(Vec::new());
    let store_error = |message: String| {
        tracing::warn!("{message}");
        store_errors.lock().unwrap_or_else(|p| p.into_inner()).push(message);
    };
    let warn_read = |e: StoreError| store_error(format!("cannot read the cache ({e}); tracing what it held"));
    // A write deferred by the last bake goes first: what this one reads must include it.
    if let Some(kept) = kept {
        kept.flush_key(store, key).into_iter().for_each(&store_error);
    }
    let stored_heads = store.heads(key).map_err(warn_read).unwrap_or_default();
    let n_stored = stored_heads.len();
    let heads: HashMap<IVec3, Head> = stored_heads.into_par_iter().filter_map(|(c, bytes)| Some((c, Head::decode(&bytes)?))).collect();
    // A record that fails its checksum is a miss, counted, never used.
    let mut damaged = n_stored - heads.len();
    let table = Arc::new(Table::of(scene));
    let margin = margin_m(scene);
    // How each table a head names maps to the current triangles (`None`: not stored, or damaged).
    // The daemon keeps the last bake's table (the one an edit's heads name) and those it matched
    // to it (the tables a head names change seldom).
    let (last_table, mut kept_changes) = match kept.and_then(|k| k.take_tables(key)) {
        Some((last, changes)) if last.id == table.id => (Some(last), changes),
        Some((last, _)) => (Some(last), TableChanges::new()),
        None => (None, TableChanges::new()),
    };
    let mut changes: HashMap<[u8; 16], Option<Arc<Change>>> = HashMap::new();
    for id in heads.values().flat_map(|h| [h.tape_table, h.valid_table]) {
        changes.entry(id).or_insert_with(|| match (id == table.id, kept_changes.remove(&id)) {
            (true, _) => Some(Arc::new(Change::none(&table))),
            (false, Some(change)) => Some(change),
            (false, None) => {
                let old = last_table.clone().filter(|t| t.id == id).or_else(|| store.table(key, id).map_err(warn_read).ok().flatten().map(Arc::new));
                old.map(|old| Arc::new(geometry::change(&old, &table, margin)))
            }
        });
    }
    if let Some(kept) = kept {
        kept.put_tables(key, table.clone(), changes.iter().filter(|(id, _)| **id != table.id).filter_map(|(&id, c)| Some((id, c.clone()?))).collect());
    }
    let context = Digests {
        scene,
        plan,
        config,
        tape_global: tape_global(config, scene),
        shade_global: shade_global(config, plan),
        placements: placements(scene, plan),
        keys: scene.lights.iter().map(LightKey::of).collect(),
        light_bytes: scene.lights.iter().map(light_bytes).collect(),
        material_bytes: scene.materials.iter().map(material_bytes).collect(),
    };
    // A newer save (the daemon starts a run as soon as a save is reported, and a save in two
    // files is reported twice): give up before deciding anything.
    if cancelled() {
        return None;
    }
    let kept_cells = kept.and_then(|k| k.take(key));
    // The first placement of a scene with records kept makes one for every ELP, so that the
    // edits after it find them (it costs a replay of the level).
    let records = match (kept, &kept_cells) {
        (None, _) => Records::Skip,
        (Some(_), None) => Records::Make,
        (Some(_), Some(_)) => Records::Keep,
    };
    let mut kept_cells = kept_cells.unwrap_or_default();
    let mut kept_budget = config.cache.kept_records_mb as usize * (1 << 20);

    let cells = elp_cells(grid, config.cache.cell_elps as i32);
    let decisions: Vec<Decision> = cells
        .par_iter()
        .map(|&(cell, lo, hi)| {
            let Some(head) = heads.get(&cell).filter(|h| (h.elps_lo, h.elps_hi) == (lo, hi) && h.tape_digest == context.tape_digest(lo, hi)) else {
                return Decision::Fresh;
            };
            let (Some(Some(tape_change)), Some(Some(valid_change))) = (changes.get(&head.tape_table), changes.get(&head.valid_table)) else {
                return Decision::Fresh;
            };
            let triangles: Option<Vec<u32>> = head.triangles.iter().map(|&t| if t == store::EMPTY_SLOT { Some(t) } else { tape_change.remap.get(t as usize).copied() }).collect();
            let Some(triangles) = triangles else { return Decision::Fresh };
            if head.valid_table == table.id && records != Records::Make && context.shade_digest(&triangles, head.shading_box, head.escaped) == head.shade_digest {
                return Decision::Reuse;
            }
            Decision::Replay { triangles, change: valid_change }
        })
        .collect();
    // Read before the parallel part, in one read transaction, except where the cell's kept
    // records may make its tape unneeded (no ELP runs again, or none whose record is missing):
    // those are read when an ELP turns out to need its tape.
    let records_stand = |cell: IVec3, head: &Head| kept_cells.get(&cell).is_some_and(|p| (p.tape_id, p.table) == (head.tape_id(), head.valid_table) && p.elps.iter().all(Option::is_some));
    let prefetched: Vec<IVec3> = cells
        .iter()
        .zip(&decisions)
        .filter(|((cell, ..), d)| matches!(d, Decision::Replay { .. } if !records_stand(*cell, &heads[cell])))
        .map(|(c, _)| c.0)
        .collect();
    let mut tape_bytes: HashMap<IVec3, ElpTapes> = match store.tapes(key, &prefetched) {
        Ok(tapes) => prefetched.iter().copied().zip(tapes).collect(),
        Err(e) => {
            warn_read(e);
            HashMap::new()
        }
    };
    let prefetched: std::collections::HashSet<IVec3> = prefetched.into_iter().collect();
    let read_tape = |cell: IVec3| match store.tapes(key, &[cell]) {
        Ok(mut tapes) => tapes.pop(),
        Err(e) => {
            warn_read(e);
            None
        }
    };
    let read_ms = started.elapsed().as_secs_f64() * 1e3;
    // A BVH is needed when a cell has nothing stored or geometry changed; it is built here,
    // with the whole pool, rather than inside a task the other threads would wait on (a light
    // edit that needs shadow rays builds it on first use).
    if decisions.iter().any(|d| matches!(d, Decision::Fresh) || matches!(d, Decision::Replay { change, .. } if !change.dirty.is_empty())) {
        tracer.get();
    }

    let transport = Transport::new(scene, config, plan);
    let table_id = table.id;
    let damaged_tapes = std::sync::atomic::AtomicUsize::new(0);
    // Each cell's kept records, moved into its task.
    let cell_paths: Vec<Option<CellPaths>> = cells.iter().map(|c| kept_cells.remove(&c.0)).collect();
    let cell_tapes: Vec<std::cell::OnceCell<Option<ElpTapes>>> = cells.iter().map(|c| if prefetched.contains(&c.0) { tape_bytes.remove(&c.0).into() } else { std::cell::OnceCell::new() }).collect();
    // A level's first bake (nothing stored for it) hands each cell's head and tapes to a writer
    // thread as the cell is done, which commits them in chunks: the store's work and its
    // flushes to disk overlap the tracing instead of following it.
    let streams = heads.is_empty();
    let (outcomes, streamed) = std::thread::scope(|threads| {
        let stream = streams.then(|| {
            let (cells, received) = std::sync::mpsc::channel();
            (cells, threads.spawn(|| stream_to_store(store, key, &table, received)))
        });
        // A cell left undone (the bake was cancelled) hands its records back: they still match
        // its stored tape, and the next bake would otherwise replay it whole.
        let outcomes: Vec<Result<Outcome, Option<CellPaths>>> = cells
            .par_iter()
            .zip(&decisions)
            .zip(cell_paths)
            .zip(cell_tapes)
            .map(|(((&(cell, lo, hi), decision), paths), tape_bytes)| {
                let head = heads.get(&cell);
                let fresh = || context.replay(&transport, tracer, grid, (lo, hi), None, &Dirty::default(), table_id, records, elp_done).expect("a fresh cell needs no tape");
                match decision {
                    Decision::Reuse => {
                        let head = head.expect("reused cells have a head");
                        head.elps.iter().for_each(|_| elp_done());
                        // Its records still hold: the same tape, the current table.
                        Ok(Outcome { paths, ..Outcome::from_head(head, Counts::default(), 0) })
                    }
                    _ if cancelled() => Err(paths),
                    Decision::Replay { triangles, change } => {
                        let head = head.expect("replayed cells have a head");
                        // Records made from this tape, their indices those of the table it was last proven for.
                        let paths = paths.filter(|p| (p.tape_id, p.table) == (head.tape_id(), head.valid_table) && p.elps.len() == head.elps.len());
                        let stored = Stored { head, tape_bytes, read_tape: &|| read_tape(cell), triangles, change, paths: std::cell::Cell::new(paths) };
                        let outcome = context.replay(&transport, tracer, grid, (lo, hi), Some(stored), &change.dirty, table_id, records, elp_done);
                        if outcome.is_none() {
                            damaged_tapes.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                        }
                        Ok(outcome.unwrap_or_else(fresh))
                    }
                    Decision::Fresh => {
                        let mut outcome = fresh();
                        if let Some((cells, _)) = &stream {
                            let head = outcome.head.take().expect("a fresh cell has a new head").0;
                            // The writer outlives every send; it reports a failed write itself.
                            let _ = cells.send((cell, head, outcome.tape.take().unwrap_or_default()));
                        }
                        Ok(outcome)
                    }
                }
            })
            .collect();
        let written_at = std::time::Instant::now();
        let streamed = stream.map(|(cells, writer)| {
            drop(cells);
            let written = writer.join().unwrap_or_else(|_| (0, Err("the cache's writer panicked".into())));
            (written, written_at.elapsed().as_secs_f64() * 1e3)
        });
        (outcomes, streamed)
    });
    damaged += damaged_tapes.into_inner();
    let complete = outcomes.iter().all(Result::is_ok);

    let mut elps = vec![ElpLight::INSIDE_GEOMETRY; grid.elps.len()];
    let mut work = Work::none(scene, plan);
    let mut stats = CacheStats { cells: cells.len(), records_damaged: damaged, ..CacheStats::default() };
    if damaged > 0 {
        tracing::warn!("{}: {damaged} damaged record(s) in the cache, traced again", store.path().display());
    }
    let mut counts = Counts::default();
    let mut writes = Writes::default();
    let mut kept_paths = HashMap::new();
    // Tables still named: the current one, and those of the heads a bake keeps.
    let mut keep = vec![table.id];
    for (&(cell, lo, hi), outcome) in cells.iter().zip(outcomes) {
        let (outcome, paths) = match outcome {
            Ok(mut outcome) => {
                let paths = outcome.paths.take();
                (Some(outcome), paths)
            }
            Err(paths) => (None, paths),
        };
        // Cells in canonical order, while the level's records fit `cache.kept_records_mb`.
        if let Some(paths) = paths {
            let bytes = paths.heap_bytes();
            if bytes <= kept_budget {
                kept_budget -= bytes;
                kept_paths.insert(cell, paths);
            }
        }
        let Some(outcome) = outcome else { continue };
        for (id, light) in store::lattice_ids(lo, hi).zip(outcome.elps) {
            elps[grid.index(id).expect("cell ranges lie in the grid")] = light;
        }
        work.add(&outcome.work);
        stats.rays += outcome.queries;
        if outcome.replayed {
            stats.cells_replayed += 1;
            stats.elps_reshaded += outcome.reshaded;
            stats.elps_replayed += outcome.replayed_elps;
            stats.elps_retouched += outcome.retouched_elps;
            stats.elps_walked += outcome.walks.0;
            stats.elps_walked_clear += outcome.walks.1;
            stats.cells_retraced += usize::from(outcome.counts.traced() > 0);
        } else {
            stats.cells_reused += 1;
        }
        counts.add(&outcome.counts);
        if let Some((head, tape_table)) = outcome.head {
            writes.heads.push((cell, head));
            keep.push(tape_table);
        }
        if let Some(tape) = outcome.tape {
            writes.tapes.push((cell, tape));
        }
    }
    stats.rays_traced = counts.traced();
    stats.segments_tested = counts.tested;
    stats.segments_retraced = counts.retraced;
    stats.segments_extended = counts.extended;
    stats.suffixes = counts.suffixes;
    stats.shadow_rays_traced = counts.shadow_rays;
    stats.shadow_rays_hinted = counts.shadow_hints;

    let current: std::collections::HashSet<IVec3> = cells.iter().map(|c| c.0).collect();
    if complete {
        writes.removes = heads.keys().filter(|c| !current.contains(c)).copied().collect();
    }
    let rewritten: std::collections::HashSet<IVec3> = writes.heads.iter().map(|(c, _)| *c).collect();
    for (cell, head) in &heads {
        if !rewritten.contains(cell) && (!complete || current.contains(cell)) {
            keep.extend([head.tape_table, head.valid_table]);
        }
    }
    keep.sort_unstable();
    keep.dedup();
    if let Some(kept) = kept {
        kept.put(key, kept_paths);
    }
    stats.read_ms = read_ms;
    let writing = std::time::Instant::now();
    stats.bytes_written = writes.bytes() as u64;
    if let Some(((bytes, written), ms)) = streamed {
        stats.bytes_written += bytes;
        stats.write_ms += ms;
        if let Err(e) = written {
            store_error(e);
        }
    }
    let write = PendingWrite { writes, table, keep };
    match kept.filter(|k| k.defer_writes) {
        Some(kept) => {
            kept.pending.lock().unwrap_or_else(|p| p.into_inner()).insert(key, write);
        }
        None => {
            if let Err(e) = write.write(store, key) {
                store_error(e);
            }
        }
    }
    stats.store_errors = store_errors.into_inner().unwrap_or_else(|p| p.into_inner());
    stats.write_ms += writing.elapsed().as_secs_f64() * 1e3;
    stats.store_bytes = store.file_bytes();
    complete.then_some((Bake { elps, work }, Some(stats)))
}

/// Bytes of heads and tapes a streamed write commits at a time: a few commits for a level, so
/// that all but the last overlap the tracing.
const STREAM_CHUNK_BYTES: usize = 4 << 20;

/// Writes the cells `received` (head, tapes) to `store` for `key`, with their triangle table,
/// in transactions of about [`STREAM_CHUNK_BYTES`], then compacts the store if it grew: the
/// bytes written, and whether every write went through (after a failure the rest are only
/// counted). Each commit holds whole cells, as a cancelled bake's store does.
fn stream_to_store(store: &Store, key: SceneKey, table: &Table, received: std::sync::mpsc::Receiver<(IVec3, Vec<u8>, TapeWrite)>) -> (u64, Result<(), String>) {
    let (mut total, mut failed) = (0, None);
    let mut chunk = (Writes::default(), 0);
    let mut commit = |(writes, bytes): &mut (Writes, usize)| {
        total += *bytes as u64;
        if failed.is_none() && !writes.is_empty() {
            failed = store.write(key, writes, table, &[table.id]).err();
        }
        *writes = Writes::default();
        *bytes = 0;
    };
    for (cell, head, tape) in received {
        chunk.1 += head.len() + tape.bytes();
        chunk.0.heads.push((cell, head));
        chunk.0.tapes.push((cell, tape));
        if chunk.1 >= STREAM_CHUNK_BYTES {
            commit(&mut chunk);
        }
    }
    commit(&mut chunk);
    match failed {
        None => {
            store.compact_if_grown();
            (total, Ok(()))
        }
        Some(e) => (total, Err(format!("cannot write the cache ({e}); the placement is unaffected"))),
    }
}

/// What to do with one cell.
enum Decision<'a> {
    /// Nothing usable is stored: trace it.
    Fresh,
    /// The stored results stand.
    Reuse,
    /// Re-run from its tape; `triangles` are the current indices of the head's hit triangles,
    /// `change` how the triangles changed since its tape was last proven valid.
    Replay { triangles: Vec<u32>, change: &'a Change },
}

/// What is stored for a replayed cell: its head, its tapes (hits as current indices), and the
/// records kept of it with how their triangles map to the current ones.
struct Stored<'a> {
    head: &'a Head,
    /// The cell's ELP tapes, each decoded only if its ELP needs it; read by `read_tape` when
    /// first needed if they were not read with the heads.
    tape_bytes: std::cell::OnceCell<Option<ElpTapes>>,
    read_tape: &'a dyn Fn() -> Option<ElpTapes>,
    triangles: &'a [u32],
    change: &'a Change,
    /// The records kept of the cell, if they were made from this tape (taken by the replay).
    paths: std::cell::Cell<Option<CellPaths>>,
}

impl Stored<'_> {
    fn tape_bytes(&self) -> Option<&[Option<Vec<u8>>]> {
        self.tape_bytes.get_or_init(self.read_tape).as_deref()
    }
}

/// The shading records of each level's last placement, kept in memory between placements (the
/// daemon's; they would cost 15–25 KB per valid ELP in the store). An ELP whose tape still
/// holds and whose *path* digest (what decides where its paths stop: the materials'
/// sidedness and blackness, the plan) matches is re-shaded from its record without its tape:
/// the same code and order as transport, so the same bits; if lights moved, their terms are
/// evaluated again first, tracing shadow rays toward the moved ones only.
#[derive(Default)]
pub struct KeptPaths {
    scenes: Mutex<HashMap<SceneKey, HashMap<IVec3, CellPaths>>>,
    /// With `defer_writes`, each scene's last bake's store write, made by [`KeptPaths::flush`]
    /// (the daemon's, once the probe file is written) or before the scene's next bake.
    pending: Mutex<HashMap<SceneKey, PendingWrite>>,
    defer_writes: bool,
    /// Per scene, the table it had last, and how the older tables its heads name map to it
    /// (reading a table of 60k triangles and matching it take milliseconds each).
    tables: Mutex<HashMap<SceneKey, (Arc<Table>, TableChanges)>>,
}

/// How older tables (by id) map to one table.
type TableChanges = HashMap<[u8; 16], Arc<Change>>;

impl KeptPaths {
    /// Records whose bakes leave their store writes for [`KeptPaths::flush`].
    pub fn deferring_writes() -> KeptPaths {
        KeptPaths { defer_writes: true, ..KeptPaths::default() }
    }

    /// The table kept of `scene`'s last bake, with the kept matches of older tables to it.
    fn take_tables(&self, scene: SceneKey) -> Option<(Arc<Table>, TableChanges)> {
        self.tables.lock().unwrap_or_else(|p| p.into_inner()).remove(&scene)
    }

    fn put_tables(&self, scene: SceneKey, table: Arc<Table>, changes: TableChanges) {
        self.tables.lock().unwrap_or_else(|p| p.into_inner()).insert(scene, (table, changes));
    }

    /// The records kept of `scene`: `None` if none of its placements kept any yet.
    fn take(&self, scene: SceneKey) -> Option<HashMap<IVec3, CellPaths>> {
        self.scenes.lock().unwrap_or_else(|p| p.into_inner()).remove(&scene)
    }

    fn put(&self, scene: SceneKey, cells: HashMap<IVec3, CellPaths>) {
        self.scenes.lock().unwrap_or_else(|p| p.into_inner()).insert(scene, cells);
    }

    /// Forgets the records of the scene at `path` (it is gone).
    pub fn forget(&self, path: &std::path::Path) {
        let key = SceneKey::of(path);
        self.take(key);
        self.tables.lock().unwrap_or_else(|p| p.into_inner()).remove(&key);
        self.pending.lock().unwrap_or_else(|p| p.into_inner()).remove(&key);
    }

    /// Makes the store write the last bake of the scene at `path` deferred, if one is pending:
    /// what went wrong, as warnings (the placement is unaffected).
    pub fn flush(&self, store: &Store, path: &std::path::Path) -> Vec<String> {
        self.flush_key(store, SceneKey::of(path))
    }

    fn flush_key(&self, store: &Store, key: SceneKey) -> Vec<String> {
        let pending = self.pending.lock().unwrap_or_else(|p| p.into_inner()).remove(&key);
        pending.and_then(|w| w.write(store, key).err()).into_iter().collect()
    }

    /// Bytes the records hold.
    pub fn heap_bytes(&self) -> usize {
        let scenes = self.scenes.lock().unwrap_or_else(|p| p.into_inner());
        scenes.values().flat_map(|cells| cells.values()).map(CellPaths::heap_bytes).sum()
    }

    /// Bytes the records of the scene at `path` hold.
    pub fn scene_bytes(&self, path: &std::path::Path) -> usize {
        let scenes = self.scenes.lock().unwrap_or_else(|p| p.into_inner());
        scenes.get(&SceneKey::of(path)).map_or(0, |cells| cells.values().map(CellPaths::heap_bytes).sum())
    }
}

/// A bake's store write: its cells' heads and tapes, its triangle table and the tables still named.
struct PendingWrite {
    writes: Writes,
    table: Arc<Table>,
    keep: Vec<[u8; 16]>,
}

impl PendingWrite {
    fn write(self, store: &Store, key: SceneKey) -> Result<(), String> {
        if self.writes.is_empty() {
            return Ok(());
        }
        match store.write(key, &self.writes, &self.table, &self.keep) {
            Ok(()) => {
                store.compact_if_grown();
                Ok(())
            }
            Err(e) => Err(format!("cannot write the cache ({e}); the placement is unaffected")),
        }
    }
}

/// What a bake does with the records kept between placements.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Records {
    /// None are kept (a one-shot placement).
    Skip,
    /// Use them, and keep those of the ELPs that ran or were re-shaded.
    Keep,
    /// Also make one for every ELP that has none (running it through transport).
    Make,
}

/// One cell's records, made with its tape `tape_id`, their triangle indices those of `table`,
/// the lights placed as `lights` says ([`Digests::placements`]); per ELP in canonical
/// order (`None`: not recorded).
struct CellPaths {
    tape_id: [u8; 16],
    table: [u8; 16],
    lights: Vec<Option<Vec<u8>>>,
    /// Where each light's shadow rays went.
    keys: Vec<LightKey>,
    elps: Vec<Option<ElpPaths>>,
}

impl CellPaths {
    fn heap_bytes(&self) -> usize {
        self.elps.iter().flatten().map(|e| e.paths.heap_bytes() + std::mem::size_of::<Answer>() * (e.validity.capacity() + e.normals.capacity())).sum()
    }
}

/// One ELP's record, with what its tape read (so the digests need no tape) and where its
/// queries looked.
struct ElpPaths {
    /// [`Digests::path_digest`] when it was made.
    path_digest: [u8; 16],
    materials: MaterialSet,
    queries: u64,
    reach: Reach,
    /// The answers of the ELP's own queries (validity, normal variance), as current triangles.
    validity: Vec<Answer>,
    normals: Vec<Answer>,
    paths: Paths,
}

/// One cell's results, and what to store for it.
struct Outcome {
    elps: Vec<ElpLight>,
    work: Work,
    queries: u64,
    counts: Counts,
    /// The new head's bytes and the table its tape refers to.
    head: Option<(Vec<u8>, [u8; 16])>,
    tape: Option<TapeWrite>,
    /// ELPs re-shaded (0 for a cell reused as stored), of those run through transport, and of
    /// those only in their touched paths.
    reshaded: usize,
    replayed_elps: usize,
    retouched_elps: usize,
    /// ELPs whose records were walked, and of those, cleared.
    walks: (usize, usize),
    replayed: bool,
    /// The records to keep of the cell (replayed, with records kept).
    paths: Option<CellPaths>,
}

impl Outcome {
    fn from_head(head: &Head, counts: Counts, reshaded: usize) -> Outcome {
        let mut work = Work::default();
        head.elps.iter().for_each(|e| work.add(&e.work));
        Outcome { elps: head.elps.iter().map(|e| e.light.clone()).collect(), work, queries: head.queries, counts, head: None, tape: None, reshaded, replayed_elps: 0, retouched_elps: 0, walks: (0, 0), replayed: false, paths: None }
    }
}

/// For each light (`placements` and `keys` as [`Digests`] has them), the index it had among the
/// lights a record was made with (`then`, `then_keys`) if one was placed as it is, and if one's
/// shadow rays went where its go (only a range or cone changed): what [`Transport::relight`]
/// keeps of the record.
fn lights_then(placements: &[Option<Vec<u8>>], keys: &[LightKey], then: &[Option<Vec<u8>>], then_keys: &[LightKey]) -> (Vec<Option<u32>>, Vec<Option<u32>>) {
    let previous = placements.iter().map(|p| p.as_ref().and_then(|p| then.iter().position(|k| k.as_ref() == Some(p)).map(|j| j as u32))).collect();
    let same_rays = placements
        .iter()
        .zip(keys)
        .map(|(placement, key)| {
            placement.as_ref()?;
            then_keys.iter().zip(then).position(|(k, then)| then.is_some() && k.same(key)).map(|j| j as u32)
        })
        .collect();
    (previous, same_rays)
}

/// What tracing reads of each light of `scene` (`None` where the plan disabled it).
fn placements(scene: &Scene, plan: &EffectsPlan) -> Vec<Option<Vec<u8>>> {
    scene.lights.iter().zip(&plan.lights).map(|(light, plan)| plan.enabled.then(|| light_placement_bytes(light))).collect()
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

/// How far (metres) a changed triangle's box is widened: f32 positions near the scene's
/// largest coordinate are off by ~6e-8 of it, and a millimetre covers the rest.
fn margin_m(scene: &Scene) -> f32 {
    let largest = scene.triangles.iter().flat_map(|t| t.v).filter(|p| p.is_finite()).fold(0.0f32, |m, p| m.max(p.abs().max_element()));
    1e-3 + 1e-6 * largest
}

/// Everything the digests of one bake share.
struct Digests<'a> {
    scene: &'a Scene,
    plan: &'a EffectsPlan,
    config: &'a Config,
    tape_global: [u8; 32],
    shade_global: [u8; 32],
    /// What tracing reads of each scene light ([`light_placement_bytes`]; `None` if the plan
    /// disabled it), and where its shadow rays go.
    placements: Vec<Option<Vec<u8>>>,
    keys: Vec<LightKey>,
    /// What each ELP's digest hashes of each light and material, made once.
    light_bytes: Vec<Vec<u8>>,
    material_bytes: Vec<Vec<u8>>,
}

impl Digests<'_> {
    fn tape_digest(&self, lo: IVec3, hi: IVec3) -> [u8; 32] {
        let mut h = blake3::Hasher::new();
        h.update(&self.tape_global);
        for c in lo.to_array().into_iter().chain(hi.to_array()) {
            h.update(&c.to_le_bytes());
        }
        *h.finalize().as_bytes()
    }

    /// What shading read, as it is now: `triangles` the current indices of the hit triangles.
    fn shade_digest(&self, triangles: &[u32], shading_box: (Vec3, Vec3), escaped: bool) -> [u8; 32] {
        let mut materials = MaterialSet::default();
        triangles.iter().filter(|&&t| t != store::EMPTY_SLOT).for_each(|&t| materials.insert_hit(self.scene, t, true));
        let mut h = blake3::Hasher::new();
        self.hash_inputs(&mut h, &materials, shading_box, escaped);
        *h.finalize().as_bytes()
    }

    /// The shading inputs every digest covers: the global ones, the content of the materials
    /// read (with whether their triangles were closed), the lights that reach the box of
    /// shading points, and the sky if a path escaped.
    fn hash_inputs(&self, h: &mut blake3::Hasher, materials: &MaterialSet, shading_box: (Vec3, Vec3), escaped: bool) {
        h.update(&self.shade_global);
        h.update(&[u8::from(materials.gone)]);
        for &(m, closed) in &materials.read {
            h.update(&m.to_le_bytes());
            h.update(&self.material_bytes[m as usize]);
            h.update(&[u8::from(closed)]);
        }
        self.hash_lights_and_sky(h, shading_box, escaped);
    }

    /// Every enabled light that can reach the box of shading points (index and parameters), and
    /// the sky if a path escaped.
    fn hash_lights_and_sky(&self, h: &mut blake3::Hasher, shading_box: (Vec3, Vec3), escaped: bool) {
        h.update(b"lights");
        for i in self.lights_reaching(shading_box) {
            h.update(&(i as u32).to_le_bytes());
            h.update(&self.light_bytes[i]);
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
    }

    /// The materials an ELP's tape read (its hits' current indices).
    fn materials_read(&self, tape: &Tape) -> MaterialSet {
        let mut materials = MaterialSet::default();
        tape.validity.iter().flatten().for_each(|&t| materials.insert_hit(self.scene, t, true));
        tape.vertices.iter().filter_map(|v| v.hit).for_each(|t| materials.insert_hit(self.scene, t, false));
        materials
    }

    /// The enabled lights that can reach the box of shading points `min..=max`.
    fn lights_reaching(&self, (min, max): (Vec3, Vec3)) -> impl Iterator<Item = usize> + '_ {
        // Shading points sit SURFACE_OFFSET off the hits the box was grown by.
        let pad = DVec3::splat(1e-3);
        let reach = (min.as_dvec3() - pad, max.as_dvec3() + pad);
        self.scene.lights.iter().zip(&self.plan.lights).enumerate().filter(move |(_, (light, plan))| plan.enabled && reaches(light, reach)).map(|(i, _)| i)
    }

    /// The digest of what an ELP's shading reads besides its tape, as it is now (see the module
    /// doc): the `materials` its tape read, the lights that reach the box of its shading points,
    /// the sky if a path escaped.
    fn elp_digest(&self, materials: &MaterialSet, shading_box: (Vec3, Vec3), escaped: bool) -> [u8; 16] {
        let mut h = blake3::Hasher::new();
        self.hash_inputs(&mut h, materials, shading_box, escaped);
        h.finalize().as_bytes()[..16].try_into().expect("16 of 32 bytes")
    }

    /// The digest of what decides an ELP's [`Paths`] besides its tape and the lights, as it is
    /// now: of the `materials` read, which are single-sided, black or closed (where a path
    /// stops, what validity counts); whether the sky is on if a path escaped; the plan.
    /// Colours and emission are left out: shading reads them.
    fn path_digest(&self, materials: &MaterialSet, escaped: bool) -> [u8; 16] {
        let mut h = blake3::Hasher::new();
        h.update(b"paths");
        h.update(&self.shade_global);
        h.update(&[u8::from(materials.gone), u8::from(self.plan.sky.enabled && escaped)]);
        for &(m, closed) in &materials.read {
            let material = &self.scene.materials[m as usize];
            h.update(&m.to_le_bytes());
            h.update(&[u8::from(material.double_sided), u8::from(material.albedo.max_element() > 0.0), u8::from(closed)]);
        }
        h.finalize().as_bytes()[..16].try_into().expect("16 of 32 bytes")
    }

    /// Per scene light, the farthest range it had while the tapes of a cell were written: its
    /// range now, or the one `stored` names for a light placed as it is, if farther (the tapes
    /// that stand keep the shadows cast from there).
    fn tape_ranges(&self, stored: Option<&Head>) -> Vec<Option<f32>> {
        self.scene
            .lights
            .iter()
            .zip(&self.keys)
            .map(|(light, key)| {
                let range = transport::paths::range_of(light);
                let before = stored.and_then(|h| h.lights.iter().position(|k| k.same(key)).map(|i| h.light_ranges[i]));
                before.map_or(range, |before| farther(before, range))
            })
            .collect()
    }

    /// What a walk must check shadow rays toward, each with how far from it they may leave
    /// (within `slack` of that reach), where such a ray could meet a box of `dirty` (a bounded
    /// light's rays lie in the ball of its reach): the lights the stored tapes aimed at, at the
    /// ranges they had (re-lights leave those shadows on the tapes), and the enabled lights as
    /// they are (the records' shadows) where those do not already cover them. Each with its
    /// test: the sun's worked out for its direction once.
    fn shadow_tests<'d>(&'d self, dirty: &'d Dirty, slack: f32, stored: &Head) -> (Vec<(Vec3, Option<f32>)>, geometry::ShadowTests<'d>) {
        let mut aims: Vec<(LightKey, Option<f32>)> = stored.lights.iter().copied().zip(stored.light_ranges.iter().copied()).collect();
        for (light, _) in self.scene.lights.iter().zip(&self.plan.lights).filter(|(_, plan)| plan.enabled) {
            let (key, range) = (LightKey::of(light), transport::paths::range_of(light));
            if !aims.iter().any(|(k, r)| k.same(&key) && farther(*r, range) == *r) {
                aims.push((key, range));
            }
        }
        let reaches = aims.into_iter().map(|(key, range)| (key, transport::paths::cast_reach(range, slack)));
        let reaches: Vec<(LightKey, Option<f32>)> = reaches.filter(|(key, reach)| reach.is_none_or(|r| dirty.near_ball(key.vector, r))).collect();
        let tests = reaches.iter().map(|(key, reach)| if key.directional { dirty.rays_toward_sun(-key.vector) } else { dirty.segments_to(key.vector, *reach) }).collect();
        (reaches.into_iter().map(|(key, reach)| (key.vector, reach)).collect(), geometry::ShadowTests::new(tests))
    }

    /// Runs the cell's ELPs and makes what to store: a new head always, a new tape only if an
    /// answer changed. Where no triangle changed (or only away from all of an ELP's segments),
    /// an ELP whose inputs are all as they were keeps its stored result, unshaded; one whose
    /// kept record's path digest matches is shaded from it (its lights evaluated again first if
    /// lights moved, tracing shadow rays toward those only); the rest run through transport with
    /// their tapes as the oracle. Unless `records` is `Skip`, the outcome carries the cell's
    /// records. `None` if a tape it needed turned out damaged (run the cell afresh).
    #[allow(clippy::too_many_arguments)]
    fn replay(
        &self,
        transport: &Transport,
        tracer: &LazyTracer,
        grid: &Grid,
        (lo, hi): (IVec3, IVec3),
        stored: Option<Stored>,
        dirty: &Dirty,
        table: [u8; 16],
        records: Records,
        elp_done: &(dyn Fn() + Sync),
    ) -> Option<Outcome> {
        let keep = records != Records::Skip;
        let stored_lights: &[LightKey] = stored.as_ref().map_or(&[], |s| &s.head.lights);
        let cx = Context { scene: self.scene, tracer, dirty, near: self.config.features.occlusion_distance as f32, stored_light: memo::match_lights(self.scene, stored_lights) };
        let current_keys = &self.keys;
        let placements = &self.placements;
        let points = store::elps_of(lo, hi, grid);
        // The stored tape, checked when first needed and each ELP's decoded when first needed
        // (`Some(None)`: damaged).
        let stored_tape: std::cell::OnceCell<Option<store::CellTape>> = std::cell::OnceCell::new();
        let cell_tape = || {
            stored_tape
                .get_or_init(|| {
                    let s = stored.as_ref()?;
                    Some(store::CellTape::new(s.tape_bytes()?, s.head))
                })
                .as_ref()
        };
        let decoded: Vec<std::cell::OnceCell<Option<Tape>>> = points.iter().map(|_| std::cell::OnceCell::new()).collect();
        let tape_of = |k: usize| {
            decoded[k]
                .get_or_init(|| {
                    let s = stored.as_ref()?;
                    cell_tape()?.decode(k, s.triangles, s.head.lights.len())
                })
                .as_ref()
        };
        let (kept_table, kept_lights, kept_keys, mut cell_records) = match stored.as_ref().and_then(|s| s.paths.take()) {
            Some(cell) => (cell.table, cell.lights, cell.keys, cell.elps),
            None => (table, Vec::new(), Vec::new(), Vec::new()),
        };
        let (previous, same_rays) = lights_then(placements, current_keys, &kept_lights, &kept_keys);
        let relight = kept_lights != *placements;
        let spots = transport.has_spot_lights();
        let remap = stored.as_ref().map(|s| &s.change).filter(|_| kept_table != table);
        // Where every triangle that stayed kept its index, only a record naming one that left
        // changes, and only a record that runs again can: the others are renumbered on use.
        let renumber = |r: &mut ElpPaths| {
            if let Some(change) = remap {
                r.paths.renumber(|t| change.remap[t as usize]);
                for a in r.validity.iter_mut().chain(&mut r.normals).flatten() {
                    *a = change.remap.get(*a as usize).copied().unwrap_or(GONE);
                }
            }
        };
        let renumber_on_use = remap.is_some_and(|c| c.kept_places);

        let mut results = Vec::with_capacity(points.len());
        let mut counts = Counts::default();
        // New tapes, where an ELP ran through transport, and whether each is the stored one.
        let mut new_tapes: Vec<Option<(Tape, bool)>> = Vec::with_capacity(points.len());
        let mut kept = Vec::with_capacity(if keep { points.len() } else { 0 });
        let mut unchanged = stored.is_some();
        let (mut reshaded, mut replayed, mut retouched) = (0, 0, 0);
        let mut walks = (0, 0);
        let (mut shading_box, mut escaped) = ((Vec3::INFINITY, Vec3::NEG_INFINITY), false);
        let mut paths = Paths::default();
        // Where triangles changed, only an ELP whose segments all lie away from them.
        let untouched = |r: &StoredElp| dirty.is_empty() || r.reach.is_some_and(|b| !dirty.meets(b));
        // Whether no changed box can lie on a shadow ray from within `slack` of `point` toward
        // one of the lights of a `shadow_tests` pair.
        let shadows_clear = |(aims, tests): &(Vec<(Vec3, Option<f32>)>, geometry::ShadowTests), point: Vec3| !tests.any_touches(point, |i| transport::paths::within_reach(aims[i].0, aims[i].1, point));
        // The walk tests segments from the hit points a record holds, against boxes widened by
        // the shading points' lift off them, so it needs no surface normal; shadow rays from
        // the ELP against the boxes themselves.
        let near_set: std::cell::OnceCell<Dirty> = std::cell::OnceCell::new();
        let walk_sets: std::cell::OnceCell<_> = std::cell::OnceCell::new();
        for (k, elp) in points.iter().enumerate() {
            let mut record = cell_records.get_mut(k).and_then(Option::take).map(|mut r| {
                if !renumber_on_use {
                    renumber(&mut r);
                }
                r
            });
            // Where the box of its segments meets a changed triangle, each segment of its record;
            // if only some paths meet one (the ELP's own queries do not), those paths.
            let mut touched = None;
            let mut walked = |r: &ElpPaths| {
                walks.0 += 1;
                let near = near_set.get_or_init(|| dirty.widened(transport::SURFACE_OFFSET));
                let head = stored.as_ref().expect("a walk compares a record with its stored tape").head;
                let (elp_lights, near_lights) = walk_sets.get_or_init(|| (self.shadow_tests(dirty, 0.0, head), self.shadow_tests(near, transport::SURFACE_OFFSET, head)));
                if !r.reach.misses(dirty) || !shadows_clear(elp_lights, elp.position) {
                    return false;
                }
                let paths = r.paths.touched_paths(elp.position, |a, b| !near.touches_segment(a, b), |p| shadows_clear(near_lights, p));
                let clear = paths.is_empty();
                walks.1 += usize::from(clear);
                touched = Some(paths).filter(|_| !clear);
                clear
            };
            let old = stored.as_ref().map(|s| &s.head.elps[k]).filter(|r| untouched(r) || record.as_ref().is_some_and(&mut walked));
            // What the ELP's tape read: from its record, or its tape.
            let materials = match (&record, old) {
                (Some(r), Some(_)) => Some((std::borrow::Cow::Borrowed(&r.materials), r.queries)),
                (None, Some(_)) => {
                    let tape = tape_of(k)?;
                    Some((std::borrow::Cow::Owned(self.materials_read(tape)), tape.queries()))
                }
                _ => None,
            };
            // Its digests, the path digest only where the other changed.
            let digests = old.zip(materials).map(|(result, (materials, queries))| {
                let digest = self.elp_digest(&materials, result.shading_box, result.escaped);
                (result, digest, (digest != result.digest).then(|| self.path_digest(&materials, result.escaped)), queries)
            });
            let standing = digests.and_then(|(result, digest, path_digest, queries)| {
                if digest == result.digest && (record.is_some() || records != Records::Make) {
                    // Nothing it reads changed.
                    return Some((result.clone(), queries));
                }
                let r = record.as_mut().filter(|r| Some(r.path_digest) == path_digest)?;
                // Only what shading weighs by changed, or where lights are.
                reshaded += 1;
                let mut result = StoredElp { digest, ..result.clone() };
                if !result.light.valid {
                    return Some((result, queries));
                }
                if relight {
                    let mut reach = result.reach;
                    let mut occluded = |ray: &Ray, hints: &[u32]| {
                        reach = memo::grown(reach, ray, ray.tmax);
                        memo::relit_occlusion(&self.scene.triangles, || tracer.get(), ray, hints, &mut counts)
                    };
                    // The stored tape keeps its answers, for the lights where they were: a
                    // replay of it traces those toward lights that moved since (see the module
                    // doc), and rewriting every relit tape would cost more than the rays.
                    transport.relight(elp, &mut r.paths, &previous, &same_rays, &mut occluded);
                    let (shadow_rays, spot_cone_tests) = r.paths.light_work();
                    result.work = Work { shadow_rays, spot_cone_tests, ..result.work };
                    result.reach = reach;
                }
                result.light.sh = transport.shade(elp, &r.paths);
                Some((result, queries))
            });
            let result = match standing {
                Some((result, queries)) => {
                    counts.queries += queries;
                    new_tapes.push(None);
                    result
                }
                None => {
                    if let Some(r) = record.as_mut().filter(|_| renumber_on_use) {
                        renumber(r);
                    }
                    // A record made with the lights as they are holds every answer its
                    // replay needs: the tape it stands for is made from it, not decoded. Its
                    // tape may hold more than that (shadows a re-light left), so a new tape
                    // is not taken for the stored one by comparing it with this.
                    let from_record = record.as_ref().filter(|_| stored.is_some() && !relight).map(|r| Tape::of_record(&r.validity, &r.normals, &r.paths, &cx.stored_light));
                    let old_tape = match (&from_record, &stored) {
                        (Some(tape), _) => Some(tape),
                        (None, Some(_)) => Some(tape_of(k)?),
                        (None, None) => None,
                    };
                    let mut memo = Memo::new(&cx, old_tape, record.as_ref().map(|r| Recorded::new(&r.paths, &previous)), elp.position);
                    // Only the touched paths run again where the rest of the record stands as
                    // it is: made with the lights as they are, its paths stopping where they
                    // did (its path digest), no spot light's cone tests to apportion between
                    // paths.
                    let retouch = match (&touched, &record, stored.as_ref().map(|s| &s.head.elps[k]), old_tape) {
                        (Some(touched), Some(r), Some(s), Some(tape)) if !relight && !spots && s.light.valid && r.path_digest == self.path_digest(&r.materials, s.escaped) => Some((touched, r, s, tape)),
                        _ => None,
                    };
                    let (light, work) = match retouch {
                        Some((touched, r, s, tape)) => {
                            memo.standing_queries(tape, &r.paths);
                            let result = transport.elp_retouched(elp, &s.light, s.work.validity_rays, &r.paths, touched, &mut memo, &mut paths);
                            // Its own queries and the copied paths looked where they did before.
                            memo.reach = memo.reach.zip(s.reach).map(|(a, b)| (a.0.min(b.0), a.1.max(b.1)));
                            memo.reach_apart.rays.extend_from_slice(&r.reach.rays);
                            memo.counts.queries = memo.new.queries();
                            retouched += 1;
                            result
                        }
                        None => transport.elp(elp, &mut memo, &mut paths),
                    };
                    reshaded += 1;
                    replayed += 1;
                    counts.add(&memo.counts);
                    let same = from_record.is_none() && old_tape.is_some_and(|t| memo.new.same_as(t, current_keys, stored_lights));
                    unchanged &= same;
                    let materials = self.materials_read(&memo.new);
                    let digest = self.elp_digest(&materials, memo.shading_box, memo.escaped);
                    let made = keep.then(|| ElpPaths { path_digest: self.path_digest(&materials, memo.escaped), materials, queries: memo.counts.queries, reach: memo.reach_apart, validity: memo.new.validity.clone(), normals: memo.new.normals.clone(), paths: paths.clone() });
                    // Its tape's id is known once the cell's tape is made.
                    let result = StoredElp { light, work, tape: [0; 16], digest, shading_box: memo.shading_box, escaped: memo.escaped, reach: memo.reach };
                    new_tapes.push(Some((memo.new, same)));
                    record = made;
                    result
                }
            };
            elp_done();
            shading_box = (shading_box.0.min(result.shading_box.0), shading_box.1.max(result.shading_box.1));
            escaped |= result.escaped;
            results.push(result);
            if keep {
                kept.push(record);
            }
        }
        let tape_digest = self.tape_digest(lo, hi);
        let (head, tape, current) = match stored.as_ref().filter(|_| unchanged) {
            Some(s) => {
                let old = s.head;
                results.iter_mut().zip(&old.elps).for_each(|(r, o)| r.tape = o.tape);
                let head = Head { tape_table: old.tape_table, valid_table: table, tape_digest, shade_digest: [0; 32], elps_lo: lo, elps_hi: hi, escaped, shading_box, queries: counts.queries, triangles: old.triangles.clone(), lights: old.lights.clone(), light_ranges: old.light_ranges.clone(), elps: results };
                (head, None, s.triangles.to_vec())
            }
            None => {
                let (slots, elps) = match stored.as_ref() {
                    Some(s) => self.rewritten_tape(s, &tape_of, new_tapes)?,
                    None => fresh_tape(new_tapes.into_iter().map(|t| t.expect("every ELP of a fresh cell ran").0).collect(), self.scene.triangles.len()),
                };
                // Only the tapes that differ from the stored ones are written.
                let mut write = TapeWrite { whole: stored.is_none(), elps: Vec::new() };
                for (k, (result, bytes)) in results.iter_mut().zip(elps).enumerate() {
                    let old = stored.as_ref().map(|s| s.head.elps[k].tape);
                    result.tape = match bytes {
                        Some(bytes) => {
                            let id = store::checksum(&bytes);
                            if old != Some(id) {
                                write.elps.push((k as u32, bytes));
                            }
                            id
                        }
                        None => old.expect("only a stored tape is kept"),
                    };
                }
                let head = Head { tape_table: table, valid_table: table, tape_digest, shade_digest: [0; 32], elps_lo: lo, elps_hi: hi, escaped, shading_box, queries: counts.queries, triangles: slots.clone(), lights: current_keys.clone(), light_ranges: self.tape_ranges(stored.as_ref().map(|s| s.head)), elps: results };
                (head, Some(write), slots)
            }
        };
        // The digest of what was just read, with the hit triangles' current indices.
        let head = Head { shade_digest: self.shade_digest(&current, shading_box, escaped), ..head };
        let outcome = Outcome::from_head(&head, counts, reshaded);
        let paths = keep.then(|| CellPaths { tape_id: head.tape_id(), table, lights: placements.clone(), keys: current_keys.clone(), elps: kept });
        Some(Outcome { head: Some((head.encode(), head.tape_table)), tape, replayed: true, replayed_elps: replayed, retouched_elps: retouched, walks, paths, ..outcome })
    }
}

impl Digests<'_> {
    /// A replayed cell's tape, rewritten: each ELP's encoded tape, `None` where the stored one
    /// stands (it did not run, or ran to the same tape). Where the stored tape names the lights
    /// as they are and few of its slots emptied, the slots keep their places (a triangle that
    /// left empties its slot, new ones are appended), so the stored tapes still name the right
    /// triangles; otherwise every ELP's is encoded afresh ([`fresh_tape`]). `None` if a stored
    /// tape turns out damaged.
    fn rewritten_tape<'t>(&self, s: &Stored, tape_of: &dyn Fn(usize) -> Option<&'t Tape>, new_tapes: Vec<Option<(Tape, bool)>>) -> Option<CellTapes> {
        let same_lights = s.head.lights.len() == self.keys.len() && s.head.lights.iter().zip(&self.keys).all(|(a, b)| a.same(b));
        let empty = s.triangles.iter().filter(|&&t| t == GONE || t == store::EMPTY_SLOT).count();
        if !same_lights || empty * 4 > s.triangles.len() {
            // The head names the current lights: the stored tapes kept are renumbered.
            let mut tapes = Vec::with_capacity(new_tapes.len());
            for (k, new) in new_tapes.into_iter().enumerate() {
                tapes.push(match new {
                    Some((tape, _)) => tape,
                    None => tape_of(k)?.renumbered(&s.head.lights, &self.keys),
                });
            }
            return Some(fresh_tape(tapes, self.scene.triangles.len()));
        }
        let mut slots: Vec<u32> = s.triangles.iter().map(|&t| if t == GONE { store::EMPTY_SLOT } else { t }).collect();
        // Each filled slot by triangle; slots appended, in the order the tapes name them.
        let mut slot_of: rustc_hash::FxHashMap<u32, u32> = slots.iter().enumerate().filter(|(_, &t)| t != store::EMPTY_SLOT).map(|(p, &t)| (t, p as u32)).collect();
        let mut elps = Vec::with_capacity(new_tapes.len());
        for new in &new_tapes {
            elps.push(match new {
                Some((tape, false)) => {
                    for t in tape_hits(tape) {
                        slot_of.entry(t).or_insert_with(|| {
                            slots.push(t);
                            slots.len() as u32 - 1
                        });
                    }
                    Some(store::encode_tape(tape, |t| slot_of[&t]))
                }
                _ => None,
            });
        }
        Some((slots, elps))
    }
}

/// The farther of two light ranges (`None`: unbounded).
fn farther(a: Option<f32>, b: Option<f32>) -> Option<f32> {
    a.zip(b).map(|(a, b)| a.max(b))
}

/// A cell's tape as written: its triangle slots and each ELP's encoded tape (`None`: the stored
/// one stands).
type CellTapes = (Vec<u32>, Vec<Option<Vec<u8>>>);

/// Every triangle a tape's answers name.
fn tape_hits(tape: &Tape) -> impl Iterator<Item = u32> + '_ {
    tape.validity.iter().chain(&tape.normals).chain(tape.vertices.iter().map(|v| &v.hit)).filter_map(|&a| a)
}

/// A cell's tape from all its ELPs' tapes: the triangles they name, ascending, as the slots.
/// `triangles` is the scene's count: a hit below it finds its slot in a per-thread table (a
/// cell's tapes name some 60k hits, and a binary search for each was half of encoding them).
fn fresh_tape(tapes: Vec<Tape>, triangles: usize) -> CellTapes {
    thread_local! {
        /// By triangle, its slot in the cell being encoded; `SlotTable::FREE` between cells.
        static SLOT_OF: std::cell::RefCell<Vec<u32>> = const { std::cell::RefCell::new(Vec::new()) };
    }
    SLOT_OF.with_borrow_mut(|slot_of| {
        if slot_of.len() < triangles {
            slot_of.resize(triangles, SlotTable::FREE);
        }
        let mut table = SlotTable { slot_of, slots: Vec::new() };
        for t in tapes.iter().flat_map(tape_hits) {
            table.mark(t);
        }
        table.number();
        let elps = tapes.iter().map(|t| Some(store::encode_tape(t, |t| table.slot(t)))).collect();
        (table.slots.clone(), elps)
    })
}

/// A cell's slots, ascending, and the per-thread table of them by triangle, which is left
/// free again when this is dropped (also by a panic: the next cell on the thread reads it).
struct SlotTable<'a> {
    slot_of: &'a mut [u32],
    slots: Vec<u32>,
}

impl SlotTable<'_> {
    const FREE: u32 = u32::MAX;

    /// Takes hit triangle `t` into the slots.
    fn mark(&mut self, t: u32) {
        match self.slot_of.get_mut(t as usize) {
            Some(slot) if *slot == Self::FREE => {
                *slot = 0;
                self.slots.push(t);
            }
            Some(_) => {}
            // Not a current index (the table covers those alone): sorted in with the rest.
            None => self.slots.push(t),
        }
    }

    /// Sorts the slots and numbers them.
    fn number(&mut self) {
        self.slots.sort_unstable();
        self.slots.dedup();
        for (p, &t) in self.slots.iter().enumerate() {
            if let Some(slot) = self.slot_of.get_mut(t as usize) {
                *slot = p as u32;
            }
        }
    }

    fn slot(&self, t: u32) -> u32 {
        match self.slot_of.get(t as usize) {
            Some(&p) => p,
            None => self.slots.binary_search(&t).expect("every hit has a slot") as u32,
        }
    }
}

impl Drop for SlotTable<'_> {
    fn drop(&mut self) {
        for &t in &self.slots {
            if let Some(slot) = self.slot_of.get_mut(t as usize) {
                *slot = Self::FREE;
            }
        }
    }
}

/// The materials a tape's hits read (index, and whether the triangle was closed, which only
/// validity reads), few per cell: a sorted list.
#[derive(Clone, Default)]
struct MaterialSet {
    read: Vec<(u32, bool)>,
    /// A hit triangle is no longer in the scene.
    gone: bool,
}

impl MaterialSet {
    /// Adds the material of hit triangle `t` (a current index, or [`GONE`]),
    /// with its closedness where the hit's reader (validity) reads that too.
    fn insert_hit(&mut self, scene: &Scene, t: u32, with_closed: bool) {
        let Some(triangle) = scene.triangles.get(t as usize) else {
            self.gone = true;
            return;
        };
        let key = (triangle.material, with_closed && scene.closed[t as usize]);
        if let Err(at) = self.read.binary_search(&key) {
            self.read.insert(at, key);
        }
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
    let mut bytes = light_placement_bytes(light);
    bytes.extend(light.color.to_array().into_iter().chain([light.intensity]).flat_map(f32::to_le_bytes));
    bytes
}

/// What tracing reads of a light (where it reaches and from where), not what it weighs by.
fn light_placement_bytes(light: &Light) -> Vec<u8> {
    let (tag, cones) = match light.kind {
        LightKind::Point => (0u8, [0.0; 2]),
        LightKind::Spot { inner_cone, outer_cone } => (1, [inner_cone, outer_cone]),
        LightKind::Directional => (2, [0.0; 2]),
    };
    let mut bytes = vec![tag, u8::from(light.range.is_some())];
    let floats = [light.position, light.direction].into_iter().flat_map(|v| v.to_array()).chain(cones).chain([light.range.unwrap_or(0.0)]);
    bytes.extend(floats.flat_map(f32::to_le_bytes));
    bytes
}

/// What transport reads of a material: albedo, emission, sidedness.
fn material_bytes(m: &crate::scene::Material) -> Vec<u8> {
    let mut bytes: Vec<u8> = [m.albedo, m.emission].iter().flat_map(|v| v.to_array()).flat_map(f32::to_le_bytes).collect();
    bytes.push(u8::from(m.double_sided));
    bytes
}

/// The inputs that decide where every ray of a bake goes (see the module doc).
fn tape_global(config: &Config, scene: &Scene) -> [u8; 32] {
    #[derive(Serialize)]
    struct TapeGlobal<'a> {
        schema: String,
        unit_scale: f64,
        spacing: f64,
        cell_elps: u32,
        rays: u32,
        seed: u64,
        validity_rays: u32,
        features: &'a crate::config::FeaturesConfig,
        origin_m: [f64; 3],
    }
    let global = TapeGlobal {
        schema: schema_tag(),
        unit_scale: config.unit_scale,
        spacing: config.grid.spacing,
        cell_elps: config.cache.cell_elps,
        rays: config.trace.rays,
        seed: config.trace.seed,
        validity_rays: config.validity.rays,
        features: &config.features,
        origin_m: scene.frame.origin_m.to_array(),
    };
    *blake3::hash(&serde_json::to_vec(&global).expect("plain data serializes")).as_bytes()
}

/// The rest of what shading reads for every cell (see the module doc).
fn shade_global(config: &Config, plan: &EffectsPlan) -> [u8; 32] {
    #[derive(Serialize)]
    struct ShadeGlobal<'a> {
        trace: &'a crate::config::TraceConfig,
        validity: &'a crate::config::ValidityConfig,
        bounces: u32,
        channels: transport::plan::Channels,
        shading: bool,
        emission: bool,
        probe_direct_light: bool,
    }
    let global = ShadeGlobal {
        trace: &config.trace,
        validity: &config.validity,
        bounces: plan.bounces.count,
        channels: plan.channels,
        shading: plan.shading.enabled,
        emission: plan.emission.enabled,
        probe_direct_light: plan.probe_direct_light.enabled,
    };
    *blake3::hash(&serde_json::to_vec(&global).expect("plain data serializes")).as_bytes()
}
