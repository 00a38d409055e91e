//! What the daemon tells the world: one [`Event`] per happening, as a JSON line on stdout with
//! `--events json` (for editor plugins) and as a log line on stderr always.

use serde::Serialize;
use std::collections::BTreeMap;
use std::io::Write;

/// Serialized as `{"event": "<name>", ...fields}`.
#[derive(Clone, Debug, Serialize)]
#[serde(tag = "event", rename_all = "snake_case")]
pub enum Event {
    /// The daemon is up: the folder, its cache, the scenes found.
    /// `cache_error`: the cache could not be opened, and the daemon runs without it.
    Watching { dir: String, cache: String, scenes: usize, cache_rebuilt: Option<String>, cache_error: Option<String> },
    /// A scene will be placed: `reason` says why (missing, stale, changed, retry).
    Queued { scene: String, reason: String },
    /// A worker took the scene.
    Started { scene: String },
    /// A probe file was written.
    Placed {
        scene: String,
        output: String,
        probes: usize,
        elps: usize,
        cells: usize,
        cells_retraced: usize,
        cells_reused: usize,
        /// Ray queries of the bake, and those that were traced (the rest came from the cache).
        rays: u64,
        rays_traced: u64,
        elps_reshaded: usize,
        /// Of those, the ELPs run through transport again (the rest re-shaded from the records
        /// the daemon keeps in memory).
        elps_replayed: usize,
        /// Stored records that failed their integrity check: traced again, never used.
        records_damaged: usize,
        /// Per pipeline stage, and `total` from the worker taking the job to the file's rename.
        timings_ms: BTreeMap<String, f64>,
    },
    /// What the daemon keeps in memory of a scene whose probe file was up to date at start is
    /// made (its shading records, from the cache), so that its first edit costs what later ones
    /// do; no probe file is written.
    Warmed { scene: String, ms: f64 },
    /// A run was given up for a newer save (or a stop); the cells it traced are kept.
    Cancelled { scene: String },
    /// The scene could not be placed yet (a save in progress?); it is tried again after the debounce.
    Retry { scene: String, attempt: u32, error: String },
    /// A scene (or the watcher) failed; the last good probe file is kept.
    Error { scene: Option<String>, error: String },
    /// A cache operation failed during a scene's placement, and what was done about it (the
    /// store reopened, rebuilt, or done without); the placement is unaffected.
    CacheError { scene: String, error: String },
    /// Shut down cleanly.
    Stopped,
}

impl Event {
    /// The same, for people.
    fn describe(&self) -> String {
        match self {
            Event::Watching { dir, cache, scenes, cache_rebuilt, cache_error } => {
                let rebuilt = cache_rebuilt.as_ref().map(|why| format!(" (rebuilt: {why})")).unwrap_or_default();
                let rebuilt = match cache_error {
                    Some(why) => format!("{rebuilt} (not used: {why})"),
                    None => rebuilt,
                };
                format!("watching {dir}: {scenes} scene(s), cache {cache}{rebuilt}")
            }
            Event::Queued { scene, reason } => format!("{scene}: queued ({reason})"),
            Event::Started { scene } => format!("{scene}: placing"),
            Event::Warmed { scene, ms } => format!("{scene}: records made for its next edit in {ms:.0} ms"),
            Event::Cancelled { scene } => format!("{scene}: run given up (newer save or stop)"),
            Event::Placed { output, probes, rays, rays_traced, timings_ms, .. } => format!(
                "wrote {output}: {probes} probes; traced {rays_traced} of {rays} rays in {:.0} ms",
                timings_ms.get("total").copied().unwrap_or_default()
            ),
            Event::Retry { scene, attempt, error } => format!("{scene}: not readable yet (attempt {attempt}), retrying: {error}"),
            Event::Error { scene: Some(scene), error } => format!("{scene}: {error}; keeping the last good probe file"),
            Event::Error { scene: None, error } => error.clone(),
            Event::CacheError { scene, error } => format!("{scene}: {error}"),
            Event::Stopped => "stopped".into(),
        }
    }
}

/// Where events go.
#[derive(Clone, Debug, Default)]
pub struct Events {
    pub json: bool,
    /// Also sent here (the live view, `--serve`); a listener that went away is ignored.
    pub listener: Option<crossbeam_channel::Sender<Event>>,
}

impl Events {
    pub fn emit(&self, event: Event) {
        match &event {
            Event::Error { .. } => tracing::error!("{}", event.describe()),
            Event::Retry { .. } => tracing::warn!("{}", event.describe()),
            // The cache logged it as it happened.
            Event::CacheError { .. } => tracing::debug!("{}", event.describe()),
            _ => tracing::info!("{}", event.describe()),
        }
        if let Some(listener) = &self.listener {
            let _ = listener.send(event.clone());
        }
        if self.json {
            let mut line = serde_json::to_vec(&event).expect("events serialize");
            line.push(b'\n');
            let mut stdout = std::io::stdout().lock();
            // A closed stdout (the plugin went away) must not stop the daemon.
            let _ = stdout.write_all(&line).and_then(|()| stdout.flush());
        }
    }
}
