//! `lpnnd --watch DIR`: keeps every scene's probe file up to date while an editor saves.
//!
//! Three stages joined by crossbeam channels:
//!
//! ```text
//! watcher (notify, debounced)  ─paths→  scheduler  ─jobs→  workers (each a pipeline, rayon inside)
//!                                          ↑──────── outcomes ─────────┘
//! ```
//!
//! The scheduler maps each changed path to the scenes it concerns (the scene itself, a buffer or
//! image it references, a side-car `lpnn.toml` / `<stem>.lpnn.toml`), ignores the daemon's own
//! outputs and hidden or temporary files, and keeps one pending flag per scene: any number of saves
//! while a scene waits or runs coalesce into one more run, so the last run always sees the last
//! save. That run starts as soon as the watcher reports the save, but writes nothing before the
//! scene has been quiet for the debounce: a newer save meanwhile cancels it, so what it writes is
//! what a run started after the debounce would have made (a pure function of the same files),
//! only sooner, the debounce spent placing instead of waiting. Among ready scenes it starts the
//! smallest file first, then the most recently changed. A save to a scene being placed cancels
//! that run at its next cell (the cells done so far stay in the cache). With several workers,
//! each with a thread pool of its own, a long bake shares the cores with a small edit elsewhere
//! instead of holding it up. A scene that does not load is retried after the debounce (a
//! half-written save), and reported after [`MAX_ATTEMPTS`] failures with no newer save between
//! them; its last good probe file stays. The daemon owns the probe files: one deleted or
//! overwritten by someone else is put back, and two scenes that would write one are reported.
//!
//! The daemon is the only module that knows about time, threads and the file system's events.

mod events;
mod watch;
mod worker;

pub use events::{Event, Events};

use crate::cache::Store;
use crate::config::Config;
use crate::select::Method;
use crossbeam_channel::{select, Receiver, Sender};
use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::path::{Component, Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};
use worker::Outcome;

/// Loads of a scene that fail in a row before the failure is reported rather than retried.
pub const MAX_ATTEMPTS: u32 = 3;

/// The longest wait between two tries of a probe file that could not be written.
const MAX_WRITE_BACKOFF: Duration = Duration::from_secs(60);

/// How long a stop waits for running jobs before abandoning them (the store stays consistent).
pub const STOP_GRACE: Duration = Duration::from_secs(5);

/// Which method places a scene with the given settings (an error says why none can).
pub type MethodFor = Box<dyn Fn(&Config) -> Result<Method, String> + Send + Sync>;

/// What the daemon needs to know.
pub struct Options {
    pub dir: PathBuf,
    /// Default `DIR/.lpnn/cache.redb`.
    pub cache: PathBuf,
    /// An extra settings file, merged after each scene's side-cars (`--config`).
    pub extra_config: Option<PathBuf>,
    /// The placement method for a scene with the given settings.
    pub method: MethodFor,
    /// Quiet time after a change before a scene is placed.
    pub debounce: Duration,
    /// Scenes placed at the same time.
    pub workers: usize,
    pub events: Events,
}

#[derive(Debug, thiserror::Error)]
pub enum DaemonError {
    #[error(transparent)]
    Store(#[from] crate::cache::StoreError),
    #[error("{0}")]
    Watch(String),
    #[error("{dir}: {why}")]
    Dir { dir: String, why: String },
    #[error("{dir}: another lpnnd daemon{pid} watches {watched}; one daemon per folder, since both would write the same probe files")]
    Watched { dir: String, watched: String, pid: String },
}

/// A scene to place or warm up, with the flag that cancels it.
type Job = (PathBuf, Arc<AtomicBool>, Run);

/// What a job does.
#[derive(Clone, Copy)]
enum Run {
    /// Place the scene; write its probe file once the scene has been quiet for the debounce,
    /// at `quiet_at` (see the module doc).
    Place { quiet_at: Instant },
    /// Make what the daemon keeps of an up-to-date scene.
    Warm,
}

/// What reaches the scheduler.
pub enum Msg {
    /// Paths written, each with when it last was.
    Changed(Vec<(PathBuf, Instant)>),
    WatchError(String),
    /// A worker's result (boxed: a placement's event is large beside a list of paths).
    Done { scene: PathBuf, resources: Vec<PathBuf>, outcome: Box<Outcome> },
}

/// Runs until a message arrives on `stop` (or it is closed).
pub fn run(mut options: Options, stop: Receiver<()>) -> Result<(), DaemonError> {
    options.dir = options.dir.canonicalize().map_err(|e| DaemonError::Dir { dir: options.dir.display().to_string(), why: e.to_string() })?;
    if !options.dir.is_dir() {
        return Err(DaemonError::Dir { dir: options.dir.display().to_string(), why: "not a folder".into() });
    }
    let _folder_lock = lock_folder(&options.dir)?;
    // A cache another lpnnd holds is an error (one daemon per cache); one that cannot be opened
    // for another reason (permissions, a read-only or full disk) is run without, said in the
    // `watching` event: the cache only saves time.
    // Said in events as the folder is: absolute.
    options.cache = std::path::absolute(&options.cache).unwrap_or(options.cache);
    let (store, cache_error) = match open_waiting(&options.cache) {
        Ok(store) => (Some(store), None),
        Err(e @ crate::cache::StoreError::Locked { .. }) => return Err(e.into()),
        Err(e) => {
            tracing::warn!("{e}; running without the cache");
            (None, Some(e.to_string()))
        }
    };
    let cache_rebuilt = store.as_ref().and_then(|s| s.rebuilt.clone());
    let store = Arc::new(CacheSlot { path: options.cache.clone(), store: std::sync::RwLock::new(store.map(Arc::new)) });
    let options = Arc::new(options);
    let (msg_tx, msg_rx) = crossbeam_channel::unbounded();
    // Started before the first scan, so a save during the scan is not missed.
    let watcher = watch::start(&options.dir, options.debounce, msg_tx.clone()).map_err(DaemonError::Watch)?;

    let mut scheduler = Scheduler::new(options.clone(), watcher);
    let stale = scheduler.scan();
    options.events.emit(Event::Watching {
        dir: options.dir.display().to_string(),
        cache: options.cache.display().to_string(),
        scenes: scheduler.scenes.len(),
        cache_rebuilt,
        cache_error,
    });
    // The others are up to date: warmed up when nothing waits, so that their first edit
    // re-shades from records instead of replaying the level.
    if store.get().is_some() {
        scheduler.scenes.values_mut().for_each(|s| s.warm = true);
    }
    for (scene, reason) in stale {
        scheduler.mark(&scene, reason, Instant::now());
    }

    let (job_tx, job_rx) = crossbeam_channel::unbounded::<Job>();
    let kept = scheduler.kept.clone();
    let workers: Vec<_> = (0..options.workers.max(1))
        .map(|_| {
            let (jobs, done, options, store, kept) = (job_rx.clone(), msg_tx.clone(), options.clone(), store.clone(), kept.clone());
            std::thread::spawn(move || {
                // A pool of its own (as many threads as the global one), so a small scene's run
                // shares the cores with a long bake instead of queueing behind its tasks.
                let pool = rayon::ThreadPoolBuilder::new().num_threads(rayon::current_num_threads()).build();
                for (scene, cancel, run) in jobs {
                    let place = || match run {
                        Run::Warm => worker::warm(&scene, &options, store.get().as_deref(), &kept, &cancel),
                        Run::Place { quiet_at } => worker::place(&scene, &options, store.get().as_deref(), &kept, &cancel, quiet_at),
                    };
                    let outcome = match &pool {
                        Ok(pool) => pool.install(place),
                        Err(_) => place(),
                    };
                    let resources = crate::scene::gltf::referenced_files(&scene).iter().map(|p| normalise(p, &options.dir)).collect();
                    let succeeded = matches!(outcome, worker::Outcome::Placed(..) | worker::Outcome::Warmed(..));
                    if done.send(Msg::Done { scene: scene.clone(), resources, outcome: Box::new(outcome) }).is_err() {
                        break;
                    }
                    // While it waits for the next save, not before its event is out.
                    if succeeded {
                        let keep = || worker::keep_tracer(&scene, &options, &kept);
                        match &pool {
                            Ok(pool) => pool.install(keep),
                            Err(_) => keep(),
                        }
                    }
                }
            })
        })
        .collect();
    drop(msg_tx);

    loop {
        scheduler.dispatch(&job_tx);
        let wait = scheduler.next_deadline().map_or(Duration::from_secs(3600), |d| d.saturating_duration_since(Instant::now()));
        select! {
            recv(msg_rx) -> msg => match msg {
                Ok(msg) => scheduler.handle(msg),
                Err(_) => break,
            },
            recv(stop) -> _ => break,
            default(wait) => {}
        }
    }

    // Stop: no new jobs; the running ones give up at their next cell (or are abandoned after
    // the grace period).
    scheduler.watcher.stop();
    drop(job_tx);
    scheduler.running.values().for_each(|cancel| cancel.store(true, Ordering::Relaxed));
    let deadline = Instant::now() + STOP_GRACE;
    while !scheduler.running.is_empty() {
        match msg_rx.recv_deadline(deadline) {
            Ok(msg @ Msg::Done { .. }) => scheduler.handle(msg),
            Ok(_) => {}
            Err(_) => break,
        }
    }
    let abandoned = !scheduler.running.is_empty();
    if !abandoned {
        workers.into_iter().for_each(|w| {
            let _ = w.join();
        });
    }
    options.events.emit(Event::Stopped);
    Ok(())
}

/// The lock a daemon holds on its folder, `DIR/.lpnn/daemon.lock`, for as long as it runs: the
/// cache's own lock cannot tell a second daemon that has a cache of its own (`--cache`), and
/// both would write the same probe files. A daemon watching `dir` or a folder above it is
/// refused; where the lock file cannot be made (a read-only folder) the daemon runs without one.
fn lock_folder(dir: &Path) -> Result<Option<std::fs::File>, DaemonError> {
    use std::io::{Read, Seek, Write};
    // " (pid N)" as the holder of the lock on `file` wrote it, or nothing.
    let holder = |file: &mut std::fs::File| {
        let mut pid = String::new();
        let _ = file.read_to_string(&mut pid);
        pid.trim().parse::<u32>().map_or(String::new(), |pid| format!(" (pid {pid})"))
    };
    let held_by = |folder: &Path| -> Option<String> {
        let mut file = std::fs::File::open(folder.join(".lpnn").join(DAEMON_LOCK)).ok()?;
        matches!(file.try_lock(), Err(std::fs::TryLockError::WouldBlock)).then(|| holder(&mut file))
    };
    for folder in dir.ancestors().skip(1) {
        if let Some(pid) = held_by(folder) {
            return Err(DaemonError::Watched { dir: dir.display().to_string(), watched: folder.display().to_string(), pid });
        }
    }
    let path = dir.join(".lpnn").join(DAEMON_LOCK);
    let opened = std::fs::create_dir_all(dir.join(".lpnn")).and_then(|()| std::fs::OpenOptions::new().create(true).truncate(false).read(true).write(true).open(&path));
    let mut file = match opened {
        Ok(file) => file,
        Err(e) => {
            tracing::warn!("{}: {e}; another daemon on this folder would go unnoticed", path.display());
            return Ok(None);
        }
    };
    match file.try_lock() {
        Ok(()) => {
            let _ = file.set_len(0).and_then(|()| file.rewind()).and_then(|()| write!(file, "{}", std::process::id()));
            Ok(Some(file))
        }
        Err(std::fs::TryLockError::WouldBlock) => Err(DaemonError::Watched { dir: dir.display().to_string(), watched: dir.display().to_string(), pid: holder(&mut file) }),
        Err(std::fs::TryLockError::Error(e)) => {
            tracing::warn!("{}: cannot be locked ({e}); another daemon on this folder would go unnoticed", path.display());
            Ok(None)
        }
    }
}

const DAEMON_LOCK: &str = "daemon.lock";

/// The daemon's store, shared by its workers. Where it could not be opened (a full disk, a
/// read-only folder), each placement tries again, so the cache comes back once the disk has room,
/// without a restart.
struct CacheSlot {
    path: PathBuf,
    store: std::sync::RwLock<Option<Arc<Store>>>,
}

impl CacheSlot {
    fn get(&self) -> Option<Arc<Store>> {
        if let Some(store) = self.store.read().unwrap_or_else(|p| p.into_inner()).as_ref() {
            return Some(store.clone());
        }
        let mut slot = self.store.write().unwrap_or_else(|p| p.into_inner());
        if slot.is_none() {
            // Quietly: `watching` said why there is none, and most tries fail the same way.
            *slot = Store::open(&self.path).ok().map(Arc::new);
            if slot.is_some() {
                tracing::info!("{}: the cache could be opened now; using it", self.path.display());
            }
        }
        slot.clone()
    }
}

/// How long a daemon waits for a cache another lpnnd holds: a one-shot `lpnnd place --cache`
/// lets go when it is done; a daemon does not, and this one then exits.
const LOCK_WAIT: Duration = Duration::from_secs(5);

/// [`Store::open`], waiting up to [`LOCK_WAIT`] while another lpnnd holds the cache.
fn open_waiting(path: &Path) -> Result<Store, crate::cache::StoreError> {
    let deadline = Instant::now() + LOCK_WAIT;
    let mut told = false;
    loop {
        match Store::open(path) {
            Err(crate::cache::StoreError::Locked { .. }) if Instant::now() < deadline => {
                if !std::mem::replace(&mut told, true) {
                    tracing::info!("{}: in use by another lpnnd; waiting up to {} s for it", path.display(), LOCK_WAIT.as_secs());
                }
                std::thread::sleep(Duration::from_millis(200));
            }
            other => return other,
        }
    }
}

/// One scene's place in the queue.
#[derive(Debug, Default)]
struct SceneState {
    /// Changed since its last run started: run again once `ready_at` has passed.
    pending: bool,
    ready_at: Option<Instant>,
    /// When it will have been quiet for the debounce: its run writes nothing before.
    quiet_at: Option<Instant>,
    last_change: Option<Instant>,
    /// Failed loads in a row.
    attempts: u32,
    /// Failed probe-file writes in a row (each waits twice as long before the next try).
    write_failures: u32,
    /// Bytes of the scene file, for the smallest-first order.
    size: u64,
    /// Up to date at start, and nothing of it in memory yet: warm it up when workers are idle.
    warm: bool,
}

struct Scheduler {
    options: Arc<Options>,
    scenes: BTreeMap<PathBuf, SceneState>,
    /// Referenced file → the scenes that reference it.
    users: HashMap<PathBuf, BTreeSet<PathBuf>>,
    /// Scenes being placed, with the flag that cancels each.
    running: BTreeMap<PathBuf, Arc<AtomicBool>>,
    /// Those of them only warming up.
    warming: BTreeSet<PathBuf>,
    /// The blake3 of the probe file last written for each scene: the daemon owns those files,
    /// and puts back one that is deleted or overwritten.
    written: HashMap<PathBuf, [u8; 32]>,
    /// What is kept of each scene's last placement in memory (its glTF, BVH, shading records, mesh).
    kept: Arc<crate::pipeline::Kept>,
    /// The file watcher, told of every folder outside ours that a scene's files live in.
    watcher: watch::Watcher,
}

impl Scheduler {
    fn new(options: Arc<Options>, watcher: watch::Watcher) -> Scheduler {
        Scheduler { options, scenes: BTreeMap::new(), users: HashMap::new(), running: BTreeMap::new(), warming: BTreeSet::new(), written: HashMap::new(), kept: Arc::new(crate::pipeline::Kept::deferring_store_writes()), watcher }
    }

    /// Finds every scene under the folder and removes temporary files a killed run left behind.
    /// Returns the scenes whose probe file is missing or stale, and why.
    fn scan(&mut self) -> Vec<(PathBuf, &'static str)> {
        let mut files = Vec::new();
        watch::files_under(&self.options.dir, &mut files);
        let mut stale = Vec::new();
        let files: Vec<PathBuf> = files.iter().map(|p| normalise(p, &self.options.dir)).collect();
        for path in files.iter().filter(|p| is_scene(p)) {
            let resources: Vec<PathBuf> = crate::scene::gltf::referenced_files(path).iter().map(|p| normalise(p, &self.options.dir)).collect();
            self.set_resources(path, resources.clone());
            self.scenes.entry(path.clone()).or_default();
            stale.extend(staleness(path, &resources, &self.options).map(|reason| (path.clone(), reason)));
        }
        for dir in files.iter().filter_map(|p| p.parent()).collect::<BTreeSet<_>>().into_iter().chain([self.options.dir.as_path()]) {
            remove_stale_temp_files(dir);
        }
        stale
    }

    fn handle(&mut self, msg: Msg) {
        match msg {
            Msg::Changed(paths) => {
                // Each scene touched, with when its last file was written.
                let mut touched = BTreeMap::new();
                let mut outputs = BTreeMap::new();
                let latest = |scenes: &mut BTreeMap<PathBuf, Instant>, scene: PathBuf, at: Instant| {
                    let last = scenes.entry(scene).or_insert(at);
                    *last = (*last).max(at);
                };
                for (path, at) in paths {
                    let path = normalise(&path, &self.options.dir);
                    if let Some(scene) = self.scene_of_output(&path) {
                        latest(&mut outputs, scene, at);
                    }
                    for scene in self.scenes_for(&path) {
                        latest(&mut touched, scene, at);
                    }
                }
                for (scene, at) in touched {
                    if scene.exists() {
                        self.mark(&scene, "changed", at);
                    } else if self.scenes.remove(&scene).is_some() {
                        // A run of it would write a probe file for a scene that is gone.
                        if let Some(cancel) = self.running.get(&scene) {
                            cancel.store(true, Ordering::Relaxed);
                        }
                        self.written.remove(&scene);
                        self.kept.forget(&scene);
                        tracing::info!("{}: removed; its probe file is left as it is", scene.display());
                    }
                }
                for (scene, at) in outputs {
                    self.mark(&scene, "probe file deleted or overwritten", at);
                }
            }
            Msg::WatchError(error) => self.options.events.emit(Event::Error { scene: None, error: format!("file watcher: {error}") }),
            Msg::Done { scene, resources, outcome } => {
                let outcome = *outcome;
                self.running.remove(&scene);
                if self.warming.remove(&scene) {
                    // Given up (a save, a stop, a worker wanted) or not possible: quietly.
                    if let Outcome::Warmed(event) = outcome {
                        self.options.events.emit(event);
                    }
                    return;
                }
                let debounce = self.options.debounce;
                if !self.scenes.contains_key(&scene) {
                    // Removed while it was placed: the worker gave up before writing.
                    self.options.events.emit(Event::Cancelled { scene: scene.display().to_string() });
                    return;
                }
                self.set_resources(&scene, resources);
                let state = self.scenes.get_mut(&scene).expect("known, checked above");
                match outcome {
                    Outcome::Placed(event, written) => {
                        (state.attempts, state.write_failures) = (0, 0);
                        self.written.insert(scene.clone(), written);
                        self.options.events.emit(event);
                    }
                    Outcome::Cancelled => self.options.events.emit(Event::Cancelled { scene: scene.display().to_string() }),
                    Outcome::Retry(error) if state.attempts + 1 < MAX_ATTEMPTS => {
                        state.attempts += 1;
                        self.options.events.emit(Event::Retry { scene: scene.display().to_string(), attempt: state.attempts, error });
                        // A newer save is already pending; otherwise look again after the debounce.
                        if !state.pending {
                            state.pending = true;
                            state.ready_at = Some(Instant::now() + debounce);
                            state.quiet_at = state.ready_at;
                        }
                    }
                    Outcome::WriteFailed(error) => {
                        // 1, 2, 4 … 60 s: space may come back, a folder may become writable.
                        state.write_failures += 1;
                        let wait = Duration::from_secs(1 << (state.write_failures - 1).min(6)).min(MAX_WRITE_BACKOFF);
                        self.options.events.emit(Event::Error { scene: Some(scene.display().to_string()), error: format!("{error}; trying again in {} s", wait.as_secs()) });
                        if !state.pending {
                            state.pending = true;
                            state.ready_at = Some(Instant::now() + wait);
                            state.quiet_at = state.ready_at;
                        }
                    }
                    Outcome::Warmed(_) => unreachable!("only warm-ups warm"),
                    Outcome::Retry(error) | Outcome::Failed(error) => {
                        state.attempts = 0;
                        self.options.events.emit(Event::Error { scene: Some(scene.display().to_string()), error });
                    }
                }
            }
        }
    }

    /// Marks `scene`, last written at `changed_at`, as needing a run, started now and written
    /// once the scene has been quiet for the debounce (the watcher's own quiet wait counts toward
    /// it); a run of it in progress is cancelled, its result would be out of date.
    fn mark(&mut self, scene: &Path, reason: &str, changed_at: Instant) {
        if let Some(cancel) = self.running.get(scene) {
            cancel.store(true, Ordering::Relaxed);
        }
        let now = Instant::now();
        let state = self.scenes.entry(scene.to_path_buf()).or_default();
        // Its run makes what a warm-up would.
        state.warm = false;
        // A newer save: earlier failed loads were of a file that is no longer there.
        if reason == "changed" {
            state.attempts = 0;
        }
        state.size = std::fs::metadata(scene).map_or(0, |m| m.len());
        state.last_change = Some(changed_at.min(now));
        state.ready_at = Some(now);
        state.quiet_at = Some((changed_at + self.options.debounce).max(now));
        if !state.pending {
            state.pending = true;
            self.options.events.emit(Event::Queued { scene: scene.display().to_string(), reason: reason.into() });
        }
    }

    /// Starts the ready scenes, smallest first and then most recently changed, while workers are
    /// free; then warm-ups, smallest first. A warm-up gives its worker up to a ready scene (and
    /// starts again later).
    fn dispatch(&mut self, jobs: &Sender<Job>) {
        let now = Instant::now();
        let workers = self.options.workers.max(1);
        loop {
            let next = self
                .scenes
                .iter()
                .filter(|(path, s)| s.pending && s.ready_at.is_none_or(|t| t <= now) && !self.running.contains_key(*path))
                .min_by_key(|(_, s)| (s.size, std::cmp::Reverse(s.last_change)))
                .map(|(path, _)| path.clone());
            if self.running.len() >= workers {
                if next.is_some() {
                    for scene in &self.warming {
                        self.running[scene].store(true, Ordering::Relaxed);
                        self.scenes.get_mut(scene).into_iter().for_each(|s| s.warm = true);
                    }
                }
                return;
            }
            let Some(scene) = next else { return self.warm_up(jobs) };
            let state = self.scenes.get_mut(&scene).expect("picked from the map");
            state.pending = false;
            let quiet_at = state.quiet_at.unwrap_or(now);
            if let Some(other) = self.output_conflict(&scene) {
                let output = crate::output::default_path(&scene);
                let error = format!("{} and {} would both write {}; rename one of them (its last probe file is kept)", scene.display(), other.display(), output.display());
                self.options.events.emit(Event::Error { scene: Some(scene.display().to_string()), error });
                continue;
            }
            let cancel = Arc::new(AtomicBool::new(false));
            self.running.insert(scene.clone(), cancel.clone());
            self.options.events.emit(Event::Started { scene: scene.display().to_string() });
            if jobs.send((scene, cancel, Run::Place { quiet_at })).is_err() {
                return;
            }
        }
    }

    /// Starts warm-ups while workers are free, smallest scene first.
    fn warm_up(&mut self, jobs: &Sender<Job>) {
        while self.running.len() < self.options.workers.max(1) {
            let next = self.scenes.iter().filter(|(path, s)| s.warm && !s.pending && !self.running.contains_key(*path)).min_by_key(|(_, s)| s.size).map(|(path, _)| path.clone());
            let Some(scene) = next else { return };
            self.scenes.get_mut(&scene).expect("picked from the map").warm = false;
            tracing::info!("{}: probe file up to date; making its records for the next edit", scene.display());
            let cancel = Arc::new(AtomicBool::new(false));
            self.running.insert(scene.clone(), cancel.clone());
            self.warming.insert(scene.clone());
            if jobs.send((scene, cancel, Run::Warm)).is_err() {
                return;
            }
        }
    }

    /// Another known scene that writes the same probe file as `scene` (`level.glb` beside
    /// `level.gltf`): neither is placed while both exist.
    fn output_conflict(&self, scene: &Path) -> Option<PathBuf> {
        let output = crate::output::default_path(scene);
        self.scenes.keys().find(|other| other.as_path() != scene && crate::output::default_path(other) == output).cloned()
    }

    /// The scene whose probe file `path` is, if the file is no longer what the daemon wrote
    /// (deleted or overwritten by someone else).
    fn scene_of_output(&self, path: &Path) -> Option<PathBuf> {
        let name = path.file_name()?.to_string_lossy().into_owned();
        let stem = name.strip_suffix(".probes.json")?;
        let scene = ["glb", "gltf"].iter().map(|ext| path.with_file_name(format!("{stem}.{ext}"))).find(|s| self.written.contains_key(s) && !self.running.contains_key(s))?;
        let now = std::fs::read(path).ok().map(|b| *blake3::hash(&b).as_bytes());
        (now.as_ref() != self.written.get(&scene)).then_some(scene)
    }

    /// When the next waiting scene becomes ready.
    fn next_deadline(&self) -> Option<Instant> {
        self.scenes.iter().filter(|(path, s)| s.pending && !self.running.contains_key(*path)).filter_map(|(_, s)| s.ready_at).min()
    }

    /// Records what `scene` reads. A scene or a file of it that is a link to a file outside the
    /// folder is followed: its target counts as a resource, and the target's folder is watched.
    fn set_resources(&mut self, scene: &Path, resources: Vec<PathBuf>) {
        for users in self.users.values_mut() {
            users.remove(scene);
        }
        self.users.retain(|_, users| !users.is_empty());
        let linked_out: Vec<PathBuf> = resources.iter().map(PathBuf::as_path).chain([scene]).filter_map(|p| p.canonicalize().ok()).filter(|real| !real.starts_with(&self.options.dir)).collect();
        for target in &linked_out {
            self.watcher.follow(target);
        }
        for resource in resources.into_iter().chain(linked_out) {
            self.users.entry(resource).or_default().insert(scene.to_path_buf());
        }
    }

    /// The scenes a change to `path` concerns.
    fn scenes_for(&self, path: &Path) -> Vec<PathBuf> {
        let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        let ours = path.starts_with(self.options.dir.join(".lpnn")) || name.starts_with('.') || name.ends_with(".probes.json") || name.ends_with('~');
        if ours {
            return Vec::new();
        }
        if !path.starts_with(&self.options.dir) {
            // A followed link's target: only the scenes that link to it.
            return self.users.get(path).map(|users| users.iter().cloned().collect()).unwrap_or_default();
        }
        if is_scene(path) {
            return vec![path.to_path_buf()];
        }
        let folder = path.parent();
        let in_folder = |scene: &&PathBuf| scene.parent() == folder;
        if self.options.extra_config.as_deref().is_some_and(|c| normalise(c, &self.options.dir) == path) {
            return self.scenes.keys().cloned().collect();
        }
        if name == "lpnn.toml" {
            return self.scenes.keys().filter(in_folder).cloned().collect();
        }
        if let Some(stem) = name.strip_suffix(".lpnn.toml") {
            let stem = std::ffi::OsStr::new(stem);
            let mut scenes: Vec<PathBuf> = self.scenes.keys().filter(in_folder).filter(|s| s.file_stem() == Some(stem)).cloned().collect();
            // A side-car may arrive before its scene is known.
            scenes.extend(["gltf", "glb"].map(|ext| path.with_file_name(stem).with_extension(ext)).into_iter().filter(|p| p.is_file() && !self.scenes.contains_key(p)));
            return scenes;
        }
        self.users.get(path).map(|users| users.iter().cloned().collect()).unwrap_or_default()
    }
}

/// The scenes under `dir` as the daemon finds them (hidden files and folders such as `.lpnn` left
/// out, each folder once whatever links lead to it), in name order folder by folder.
pub fn scenes_under(dir: &Path) -> Vec<PathBuf> {
    let mut files = Vec::new();
    watch::files_under(dir, &mut files);
    files.retain(|p| is_scene(p));
    files
}

/// A `.gltf` or `.glb` file that is not hidden.
pub fn is_scene(path: &Path) -> bool {
    let hidden = path.file_name().is_some_and(|n| n.to_string_lossy().starts_with('.'));
    !hidden && path.extension().is_some_and(|e| e.eq_ignore_ascii_case("gltf") || e.eq_ignore_ascii_case("glb"))
}

/// One name per file, so referenced files and the watcher's paths compare equal: `a/./b` → `a/b`,
/// and a path through a link inside `root` (a link loop, an alias of a subfolder) → through the
/// real folder. The file itself is not resolved (a scene that is a link keeps its own name), nor a
/// folder outside `root`.
fn normalise(path: &Path, root: &Path) -> PathBuf {
    let plain: PathBuf = path.components().filter(|c| !matches!(c, Component::CurDir)).collect();
    let real_parent = plain.parent().and_then(|p| p.canonicalize().ok()).filter(|p| p.starts_with(root));
    match (real_parent, plain.file_name()) {
        (Some(parent), Some(name)) => parent.join(name),
        _ => plain,
    }
}

/// Why `scene`'s probe file must be made again, or `None` when it is up to date: it exists, is
/// of this lpnnd version, was made from the scene's current bytes, settings and method, and is
/// newer than every file the scene references and its side-cars.
fn staleness(scene: &Path, resources: &[PathBuf], options: &Options) -> Option<&'static str> {
    let probe_path = crate::output::default_path(scene);
    let Ok(bytes) = std::fs::read(&probe_path) else { return Some("no probe file") };
    let stale = Some("stale probe file");
    let Ok(file) = serde_json::from_slice::<serde_json::Value>(&bytes) else { return stale };
    let Ok((config, _)) = crate::config::for_scene(scene, options.extra_config.as_deref(), None) else { return stale };
    let Ok(method) = (options.method)(&config) else { return stale };
    let scene_hash = std::fs::read(scene).map(|b| blake3::hash(&b).to_hex().to_string()).ok();
    let same = file["format"] == crate::output::FORMAT
        && file["version"] == crate::output::VERSION
        && file["run"]["versions"]["lpnnd"] == env!("CARGO_PKG_VERSION")
        && scene_hash.is_some_and(|h| file["scene"]["blake3"] == h.as_str())
        && serde_json::from_value::<Config>(file["settings"].clone()).is_ok_and(|c| c == config)
        && serde_json::to_value(method).is_ok_and(|m| file["method"] == m);
    let modified = |p: &Path| std::fs::metadata(p).and_then(|m| m.modified()).ok();
    let made = modified(&probe_path);
    let newer_input = resources.iter().cloned().chain(crate::config::sidecar_paths(scene)).any(|p| modified(&p).is_some_and(|t| made.is_none_or(|made| t > made)));
    match same && !newer_input {
        true => None,
        false => stale,
    }
}

/// Removes `.<name>.probes.json.tmp.<pid>` files that a killed run left behind (a write takes
/// milliseconds, so one a minute old is nobody's).
fn remove_stale_temp_files(dir: &Path) {
    let Ok(entries) = std::fs::read_dir(dir) else { return };
    for entry in entries.flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        let ours = name.starts_with('.') && name.contains(".probes.json.tmp.");
        let old = entry.metadata().and_then(|m| m.modified()).ok().and_then(|t| t.elapsed().ok()).is_some_and(|age| age > Duration::from_secs(60));
        if ours && old {
            let _ = std::fs::remove_file(entry.path());
        }
    }
}
