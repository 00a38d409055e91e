//! One job: place one scene through the cached pipeline and write its probe file atomically.

use super::events::Event;
use super::Options;
use crate::cache::Store;
use crate::config;
use crate::output;
use crate::pipeline::{self, PlaceError, Progress};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

/// How a job ended.
pub enum Outcome {
    /// Written, with the blake3 of the bytes (the daemon puts them back if the file is deleted or
    /// overwritten).
    Placed(Event, [u8; 32]),
    /// Given up for a newer save or a stop; the cells traced by then are in the cache.
    Cancelled,
    /// Possibly a save in progress (the scene or a side-car does not load): try again later.
    Retry(String),
    /// Placed, but the probe file could not be written (a full disk, a read-only folder): tried
    /// again with backoff, the last good file kept meanwhile.
    WriteFailed(String),
    /// The scene is readable but cannot be placed; retrying will not help until it changes.
    Failed(String),
    /// A warm-up ([`warm`]) made what the daemon keeps of the scene.
    Warmed(Event),
}

/// Asks the pipeline to give up once `cancel` is set.
struct Cancellable<'a>(&'a AtomicBool);

impl Progress for Cancellable<'_> {
    fn start(&self, _: &'static str, _: u64) {}
    fn advance(&self, _: u64) {}
    fn finish(&self) {}
    fn cancelled(&self) -> bool {
        self.0.load(Ordering::Relaxed)
    }
}

/// Places `scene` and writes `<stem>.probes.json` beside it once the scene has been quiet until
/// `quiet_at`, unless `cancel` is set first (a newer save). A run started before then that could
/// not load or place the scene (a save still being written?) tries again at `quiet_at`, as a run
/// started then would have.
pub fn place(scene: &Path, options: &Options, store: Option<&Store>, kept: &pipeline::Kept, cancel: &AtomicBool, quiet_at: Instant) -> Outcome {
    match place_once(scene, options, store, kept, cancel, quiet_at) {
        Outcome::Retry(_) | Outcome::Failed(_) if Instant::now() < quiet_at => match wait_until(quiet_at, cancel) {
            true => place_once(scene, options, store, kept, cancel, quiet_at),
            false => Outcome::Cancelled,
        },
        outcome => outcome,
    }
}

/// Sleeps until `at`; false if `cancel` is set first.
fn wait_until(at: Instant, cancel: &AtomicBool) -> bool {
    while let Some(left) = at.checked_duration_since(Instant::now()).filter(|d| !d.is_zero()) {
        if cancel.load(Ordering::Relaxed) {
            return false;
        }
        std::thread::sleep(left.min(std::time::Duration::from_millis(2)));
    }
    !cancel.load(Ordering::Relaxed)
}

fn place_once(scene: &Path, options: &Options, store: Option<&Store>, kept: &pipeline::Kept, cancel: &AtomicBool, quiet_at: Instant) -> Outcome {
    let t = Instant::now();
    let config = match config::for_scene(scene, options.extra_config.as_deref(), None) {
        Ok((config, _)) => config,
        Err(e) => return Outcome::Retry(e.to_string()),
    };
    let method = match (options.method)(&config) {
        Ok(method) => method,
        Err(e) => return Outcome::Failed(e),
    };
    let placement = match pipeline::place_reusing(scene, &config, method, &Cancellable(cancel), store, Some(kept)) {
        Ok(placement) => placement,
        Err(PlaceError::Cancelled { .. }) => return Outcome::Cancelled,
        Err(PlaceError::Scene(e)) => return Outcome::Retry(e.to_string()),
        Err(e) => return Outcome::Failed(e.to_string()),
    };
    for error in placement.cache.iter().flat_map(|stats| &stats.store_errors) {
        options.events.emit(Event::CacheError { scene: scene.display().to_string(), error: error.clone() });
    }
    let path: PathBuf = output::default_path(scene);
    let waiting = Instant::now();
    // Saved again before the debounce passed (or stopped): the placement is out of date. Deleted
    // while it was placed: its probe file is left as it is.
    if !wait_until(quiet_at, cancel) || !scene.exists() {
        return Outcome::Cancelled;
    }
    let waited = waiting.elapsed().as_secs_f64() * 1e3;
    let writing = Instant::now();
    let bytes = placement.file.to_json();
    if let Err(e) = output::write_atomic(&path, &bytes) {
        return Outcome::WriteFailed(format!("cannot write {}: {e}", path.display()));
    }
    let stats = placement.cache.clone().unwrap_or_default();
    let mut timings_ms: std::collections::BTreeMap<String, f64> = placement.file.run.timings_ms.iter().map(|(k, v)| (k.to_string(), *v)).collect();
    timings_ms.insert("write".into(), writing.elapsed().as_secs_f64() * 1e3);
    // Placed before the scene had been quiet for the debounce: how long the result waited.
    timings_ms.insert("quiet_wait".into(), waited);
    // The bake's store write waits for the probe file: the file is what a save waits for.
    if let Some(store) = store {
        let writing = Instant::now();
        for error in kept.paths.flush(store, scene) {
            options.events.emit(Event::CacheError { scene: scene.display().to_string(), error });
        }
        timings_ms.insert("cache_write".into(), writing.elapsed().as_secs_f64() * 1e3);
    }
    timings_ms.insert("total".into(), t.elapsed().as_secs_f64() * 1e3);
    let written = *blake3::hash(&bytes).as_bytes();
    Outcome::Placed(Event::Placed {
        scene: scene.display().to_string(),
        output: path.display().to_string(),
        probes: placement.file.probes.len(),
        elps: placement.file.elps.total,
        cells: stats.cells,
        cells_retraced: stats.cells_retraced,
        cells_reused: stats.cells_reused,
        rays: stats.rays,
        rays_traced: stats.rays_traced,
        elps_reshaded: stats.elps_reshaded,
        elps_replayed: stats.elps_replayed,
        records_damaged: stats.records_damaged,
        timings_ms,
    }, written)
}

/// After a placement or warm-up of `scene`: its BVH built and kept ([`pipeline::keep_tracer`]).
/// Nothing to report where that fails (the next save will, loading the scene itself).
pub fn keep_tracer(scene: &Path, options: &Options, kept: &pipeline::Kept) {
    if let Ok((config, _)) = config::for_scene(scene, options.extra_config.as_deref(), None) {
        if let Err(e) = pipeline::keep_tracer(scene, &config, kept) {
            tracing::debug!("{}: no BVH kept: {e}", scene.display());
        }
    }
}

/// Makes what the daemon keeps in memory of `scene` from the cache, writing nothing (its probe
/// file is up to date); `Cancelled` where it was cancelled, or there is no cache or nothing to
/// gain (a failure here is the next save's to report).
pub fn warm(scene: &Path, options: &Options, store: Option<&Store>, kept: &pipeline::Kept, cancel: &AtomicBool) -> Outcome {
    let t = Instant::now();
    let Some(store) = store else { return Outcome::Cancelled };
    let Ok((config, _)) = config::for_scene(scene, options.extra_config.as_deref(), None) else { return Outcome::Cancelled };
    match pipeline::warm(scene, &config, &Cancellable(cancel), store, kept) {
        Ok(()) => Outcome::Warmed(Event::Warmed { scene: scene.display().to_string(), ms: t.elapsed().as_secs_f64() * 1e3 }),
        Err(e) => {
            tracing::debug!("{}: no warm-up: {e}", scene.display());
            Outcome::Cancelled
        }
    }
}
