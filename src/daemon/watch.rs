//! The file watcher (the only notify user): debounced, recursive, and delivering plain lists of
//! changed paths to the scheduler.
//!
//! inotify can miss a file written right after its folder was created, so any path that is a
//! folder (created, or moved in) is rescanned and everything in it reported.

use super::Msg;
use crossbeam_channel::Sender;
use notify_debouncer_full::notify::{EventKind, RecursiveMode};
use notify_debouncer_full::{new_debouncer, DebounceEventResult, Debouncer, RecommendedCache};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// The watch on the folder, and on each folder outside it that a followed link points into.
pub struct Watcher {
    /// `None` once stopped.
    debouncer: Option<Debouncer<notify_debouncer_full::notify::RecommendedWatcher, RecommendedCache>>,
    root: PathBuf,
    outside: std::collections::HashSet<PathBuf>,
}

impl Watcher {
    /// Watches the folder of `target`, a file outside the watched folder that a link in it points
    /// to, so the target's edits are noticed (its folder alone, not what is below it).
    pub fn follow(&mut self, target: &Path) {
        let (Some(debouncer), Some(folder)) = (self.debouncer.as_mut(), target.parent()) else { return };
        if folder.starts_with(&self.root) || !self.outside.insert(folder.to_path_buf()) {
            return;
        }
        match debouncer.watch(folder, RecursiveMode::NonRecursive) {
            Ok(()) => tracing::info!("{}: a link's target; its folder {} is watched too", target.display(), folder.display()),
            Err(e) => tracing::warn!("{}: a link's target, whose folder cannot be watched ({e}); its edits will go unnoticed", target.display()),
        }
    }

    /// Stops every watch; no event is delivered after this.
    pub fn stop(&mut self) {
        self.debouncer = None;
    }
}

/// Starts watching `dir`; events arrive on `tx` until the returned watcher is dropped.
///
/// A path is reported once it has been quiet for 10 ms (or `debounce`, if shorter): enough to
/// fold one write's events into one report. The scheduler's own quiet window of a whole
/// `debounce` per scene does the coalescing that matters (a gltf and its bin written one after
/// the other; a report during a run cancels it), and a placement starts at the report, so any
/// wait here adds to every save's latency: a third of the 150 ms debounce here made a light move
/// on the daemon bench 40 ms slower.
pub fn start(dir: &Path, debounce: Duration, tx: Sender<Msg>) -> Result<Watcher, String> {
    let quiet = debounce.min(Duration::from_millis(10));
    let mut debouncer = new_debouncer(quiet, None, move |result: DebounceEventResult| {
        let msg = match result {
            Ok(events) => {
                // Each path with its latest write (folders: every file under them).
                let mut paths: Vec<(PathBuf, Instant)> = Vec::new();
                for event in events.iter().filter(|e| !matches!(e.kind, EventKind::Access(_))) {
                    for path in &event.paths {
                        let mut found = Vec::new();
                        match path.is_dir() {
                            true => files_under(path, &mut found),
                            false => found.push(path.clone()),
                        }
                        paths.extend(found.into_iter().map(|p| (p, event.time)));
                    }
                }
                if paths.is_empty() {
                    return;
                }
                Msg::Changed(paths)
            }
            Err(errors) => Msg::WatchError(errors.iter().map(|e| e.to_string()).collect::<Vec<_>>().join("; ")),
        };
        // The scheduler is gone only when the daemon is stopping.
        let _ = tx.send(msg);
    })
    .map_err(|e| format!("cannot start the file watcher: {e}"))?;
    debouncer.watch(dir, RecursiveMode::Recursive).map_err(|e| format!("cannot watch {}: {e}", dir.display()))?;
    Ok(Watcher { debouncer: Some(debouncer), root: dir.to_path_buf(), outside: Default::default() })
}

/// Every file under `dir`, recursively (skipping hidden folders such as `.lpnn`), each folder
/// once whatever links lead to it: a link back up the tree (`ln -s . loop`) is not followed
/// again, so the walk ends and each scene is found once.
pub fn files_under(dir: &Path, out: &mut Vec<PathBuf>) {
    let mut seen = std::collections::HashSet::new();
    walk(dir, out, &mut seen);
}

fn walk(dir: &Path, out: &mut Vec<PathBuf>, seen: &mut std::collections::HashSet<PathBuf>) {
    let Ok(real) = dir.canonicalize() else { return };
    if !seen.insert(real) {
        tracing::info!("{}: a folder already walked (a link loop?); skipped", dir.display());
        return;
    }
    let Ok(entries) = std::fs::read_dir(dir) else { return };
    let mut entries: Vec<PathBuf> = entries.filter_map(|e| e.ok().map(|e| e.path())).collect();
    entries.sort();
    for path in entries {
        let hidden = path.file_name().is_some_and(|n| n.to_string_lossy().starts_with('.'));
        match path.is_dir() {
            true if !hidden => walk(&path, out, seen),
            true => {}
            false => out.push(path),
        }
    }
}
