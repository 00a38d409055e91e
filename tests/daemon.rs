//! The daemon as an editor sees it: the real `lpnnd --watch` binary as a child process, scenes
//! saved in the ways editors save them, and its probe files checked against a fresh one-shot
//! `lpnnd place` of the same files (byte-identical outside `run`). Also: one daemon per folder,
//! clean stops, and `kill -9` at arbitrary moments leaving files the next run uses correctly.

use lpnn::scene::export::{GltfBuilder, MaterialDesc};
use serde_json::Value;
use std::collections::BTreeSet;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc::{Receiver, RecvTimeoutError};
use std::time::{Duration, Instant};

const LPNND: &str = env!("CARGO_BIN_EXE_lpnnd");

/// How long to wait for an event before the test fails (a deadline, not a measurement).
const PATIENCE: Duration = Duration::from_secs(120);

/// A small lit room; `shift` moves the loose box, so scenes differ only there.
fn room(shift: f32) -> GltfBuilder {
    room_with_crate(shift, [0.8, 0.2, 0.1])
}

/// The same with the loose box in `colour`.
fn room_with_crate(shift: f32, colour: [f32; 3]) -> GltfBuilder {
    let mut b = GltfBuilder::new();
    let grey = b.material(&MaterialDesc::diffuse("grey", [0.6, 0.6, 0.6]));
    let red = b.material(&MaterialDesc::diffuse("red", colour));
    b.add_box("floor", [0.0, -0.2, 0.0], [6.0, 0.0, 4.0], Some(grey));
    b.add_box("back wall", [0.0, 0.0, -0.2], [6.0, 2.5, 0.0], Some(grey));
    b.add_box("pillar", [2.8, 0.0, 1.8], [3.2, 2.5, 2.2], Some(grey));
    b.add_box("crate", [0.5 + shift, 0.0, 0.5], [1.1 + shift, 0.6, 1.1], Some(red));
    b
}

const SETTINGS: &str = "[volume]\nmin = [0.5, 0.5, 0.5]\nmax = [5.5, 2.0, 3.5]\n[trace]\nrays = 8\nbounces = 1\n[validity]\nrays = 16\n\
[features]\nsamples = 4\n[cache]\ncell_elps = 2\n[sky]\ncolor = [0.5, 0.6, 0.9]\nintensity = 1.0\n\
[[lights]]\ntype = \"directional\"\ndirection = [-0.3, -1.0, -0.5]\nintensity = 4.0\n";

/// Writes as editors that save atomically do: a hidden temp file, then a rename over the target.
fn save_atomic(path: &Path, bytes: &[u8]) {
    let temp = path.with_file_name(format!(".{}.saving", path.file_name().unwrap().to_string_lossy()));
    std::fs::write(&temp, bytes).unwrap();
    std::fs::rename(&temp, path).unwrap();
}

/// A running daemon and the events it has printed.
struct Daemon {
    child: Child,
    events: Receiver<Value>,
    seen: Vec<Value>,
}

impl Daemon {
    fn start(dir: &Path) -> Daemon {
        Daemon::start_with_debounce(dir, 50)
    }

    fn start_with_debounce(dir: &Path, debounce_ms: u64) -> Daemon {
        let mut child = Command::new(LPNND)
            .args(["--watch", dir.to_str().unwrap(), "--events", "json", "--debounce-ms", &debounce_ms.to_string(), "--threads", "2"])
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        let stdout = child.stdout.take().unwrap();
        let (tx, events) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines().map_while(Result::ok) {
                let event: Value = serde_json::from_str(&line).unwrap_or_else(|e| panic!("not a JSON event line: {line:?}: {e}"));
                if tx.send(event).is_err() {
                    break;
                }
            }
        });
        Daemon { child, events, seen: Vec::new() }
    }

    /// Waits for the first event (from now on) that `want` accepts.
    fn wait(&mut self, what: &str, want: impl Fn(&Value) -> bool) -> Value {
        let deadline = Instant::now() + PATIENCE;
        loop {
            match self.events.recv_timeout(deadline.saturating_duration_since(Instant::now())) {
                Ok(event) => {
                    self.seen.push(event.clone());
                    if want(&event) {
                        return event;
                    }
                }
                Err(RecvTimeoutError::Timeout | RecvTimeoutError::Disconnected) => panic!("no {what} event; saw {:#?}", self.seen),
            }
        }
    }

    /// Waits until `a` and `b` have each accepted an event (from now on), in either order.
    fn wait_for_both(&mut self, what: &str, a: impl Fn(&Value) -> bool, b: impl Fn(&Value) -> bool) {
        let (seen_a, seen_b) = (std::cell::Cell::new(false), std::cell::Cell::new(false));
        self.wait(what, |e| {
            seen_a.set(seen_a.get() || a(e));
            seen_b.set(seen_b.get() || b(e));
            seen_a.get() && seen_b.get()
        });
    }

    fn placed(&mut self, scene: &Path) -> Value {
        let name = scene.file_name().unwrap().to_string_lossy().into_owned();
        self.wait(&format!("placed {name}"), |e| e["event"] == "placed" && e["scene"].as_str().is_some_and(|s| s.ends_with(&name)))
    }

    /// SIGINT, then the exit status.
    fn interrupt(self) -> std::process::ExitStatus {
        self.interrupt_and_keep_events().0
    }

    /// SIGINT, then the exit status and every event seen.
    fn interrupt_and_keep_events(mut self) -> (std::process::ExitStatus, Vec<Value>) {
        let status = Command::new("kill").args(["-INT", &self.child.id().to_string()]).status().unwrap();
        assert!(status.success());
        self.wait("stopped", |e| e["event"] == "stopped");
        (self.child.wait().unwrap(), std::mem::take(&mut self.seen))
    }
}

impl Drop for Daemon {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// The probe file's bytes before its `run` section (the last key).
fn without_run(bytes: &[u8]) -> Vec<u8> {
    let text = std::str::from_utf8(bytes).expect("probe files are UTF-8");
    let cut = text.rfind(",\n  \"run\":").expect("a run section");
    text.as_bytes()[..cut].to_vec()
}

/// What a one-shot `lpnnd place` of `scene` (no cache) writes, without `run`.
fn fresh(scene: &Path) -> Vec<u8> {
    let out = scene.with_file_name("fresh.json.out");
    let status = Command::new(LPNND).args(["place", scene.to_str().unwrap(), "-o", out.to_str().unwrap()]).stderr(Stdio::null()).status().unwrap();
    assert!(status.success(), "lpnnd place {} failed", scene.display());
    let bytes = std::fs::read(&out).unwrap();
    std::fs::remove_file(&out).unwrap();
    without_run(&bytes)
}

fn assert_matches_fresh(scene: &Path) {
    let daemon = without_run(&std::fs::read(lpnn::output::default_path(scene)).unwrap());
    assert!(daemon == fresh(scene), "{}: the daemon's probe file differs from a fresh placement", scene.display());
}

/// Waits for `placed` events of `scene` until its probe file is a fresh placement's: where other
/// changes (a new link, say) may place it again first, the last save's placement is one of the
/// next few.
fn placed_as_fresh(daemon: &mut Daemon, scene: &Path) {
    let expected = fresh(scene);
    for _ in 0..4 {
        daemon.placed(scene);
        if without_run(&std::fs::read(lpnn::output::default_path(scene)).unwrap()) == expected {
            return;
        }
    }
    panic!("{}: no placement after the last save matched a fresh one", scene.display());
}

fn setup() -> (tempfile::TempDir, PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("lpnn.toml"), SETTINGS).unwrap();
    let scene = dir.path().join("room.glb");
    std::fs::write(&scene, room(0.0).to_glb()).unwrap();
    (dir, scene)
}

/// [`setup`], its scene placed by a daemon that was then stopped: the folder a restart finds.
fn placed_once() -> (tempfile::TempDir, PathBuf) {
    let (dir, scene) = setup();
    let mut daemon = Daemon::start(dir.path());
    daemon.placed(&scene);
    assert!(daemon.interrupt().success());
    (dir, scene)
}

#[test]
fn the_daemon_follows_every_kind_of_save_and_matches_fresh_placements() {
    let (dir, scene) = setup();
    let mut daemon = Daemon::start(dir.path());
    let first = daemon.placed(&scene);
    assert_eq!(first["cells_retraced"], first["cells"], "an empty cache traces everything");
    assert_matches_fresh(&scene);

    // Atomic save of a moved box (in this small open room every cell sees it: tests/cache.rs
    // checks that cells which cannot see an edit are reused).
    save_atomic(&scene, &room(1.5).to_glb());
    daemon.placed(&scene);
    assert_matches_fresh(&scene);

    // A scene saved into a brand-new folder right after it was made, as .gltf + .bin.
    let sub = dir.path().join("new level");
    std::fs::create_dir(&sub).unwrap();
    std::fs::write(sub.join("lpnn.toml"), SETTINGS).unwrap();
    let split = sub.join("split.gltf");
    room(0.3).write_gltf_with_bin(&split).unwrap();
    daemon.placed(&split);
    assert_matches_fresh(&split);

    // Only the buffer changes (same layout, moved box): the .gltf's daemon run follows it.
    let elsewhere = tempfile::tempdir().unwrap();
    room(2.0).write_gltf_with_bin(&elsewhere.path().join("split.gltf")).unwrap();
    std::fs::copy(elsewhere.path().join("split.bin"), sub.join("split.bin")).unwrap();
    daemon.placed(&split);
    assert_matches_fresh(&split);

    // A per-scene side-car changes the sky.
    std::fs::write(dir.path().join("room.lpnn.toml"), "[sky]\ncolor = [0.9, 0.5, 0.2]\nintensity = 2.0\n").unwrap();
    daemon.placed(&scene);
    assert_matches_fresh(&scene);

    // Half a file, then the whole: the end state wins.
    let bytes = room(0.7).to_glb();
    std::fs::write(&scene, &bytes[..bytes.len() / 2]).unwrap();
    std::thread::sleep(Duration::from_millis(20));
    std::fs::write(&scene, &bytes).unwrap();
    daemon.wait("placed after the half-written save", |e| e["event"] == "placed" && e["scene"].as_str().is_some_and(|s| s.ends_with("room.glb")));
    // The last placed event may have been for the half file's retry; wait until the file is current.
    let deadline = Instant::now() + PATIENCE;
    while without_run(&std::fs::read(lpnn::output::default_path(&scene)).unwrap()) != fresh(&scene) {
        assert!(Instant::now() < deadline, "the probe file never caught up with the last save");
        daemon.placed(&scene);
    }

    // Garbage: reported by name, and the last good probe file stays.
    let good = std::fs::read(lpnn::output::default_path(&scene)).unwrap();
    std::fs::write(&scene, b"{ this is not glTF").unwrap();
    let error = daemon.wait("error", |e| e["event"] == "error");
    assert!(error["scene"].as_str().unwrap().ends_with("room.glb") && error["error"].as_str().unwrap().contains("room.glb"), "{error}");
    assert_eq!(std::fs::read(lpnn::output::default_path(&scene)).unwrap(), good);

    // Its own outputs never trigger work: nothing is queued while the folder is quiet.
    let quiet_until = Instant::now() + Duration::from_millis(600);
    while let Ok(event) = daemon.events.recv_timeout(quiet_until.saturating_duration_since(Instant::now())) {
        assert_ne!(event["event"], "queued", "work without a save: {event}");
    }

    // A one-shot placement pointed at the held cache goes on without it, and says so (and then
    // meets the broken scene saved above, which it names).
    let cache = dir.path().join(".lpnn").join("cache.redb");
    let place = Command::new(LPNND).args(["place", scene.to_str().unwrap(), "--cache", cache.to_str().unwrap(), "-o", "/dev/null"]).output().unwrap();
    let said = String::from_utf8_lossy(&place.stderr);
    assert!(said.contains("placing without the cache") && said.contains("room.glb: not a valid glTF"), "{said}");

    assert!(daemon.interrupt().success(), "SIGINT stops it cleanly");
}

/// A save's run starts as soon as the watcher reports it, but its probe file is written only
/// once the scene has been quiet for the debounce; a save meanwhile cancels it, and what is
/// written is the last save's.
#[test]
fn a_run_starts_at_the_save_but_writes_only_after_the_debounce() {
    let (dir, scene) = setup();
    let debounce = Duration::from_millis(3000);
    let mut daemon = Daemon::start_with_debounce(dir.path(), debounce.as_millis() as u64);
    daemon.placed(&scene);

    let saved = Instant::now();
    save_atomic(&scene, &room(1.0).to_glb());
    daemon.wait("started", |e| e["event"] == "started");
    let started = saved.elapsed();
    let placed = daemon.placed(&scene);
    let written = saved.elapsed();
    // The watcher reports a path after 10 ms of quiet.
    assert!(started < debounce, "the run waited for the debounce to start: {started:?}");
    assert!(written >= debounce, "the probe file was written {written:?} after the save, before the debounce passed");
    assert!(placed["timings_ms"]["quiet_wait"].as_f64().unwrap() > 0.0, "{placed}");
    assert_matches_fresh(&scene);

    // A second save while the run of the first waits for quiet.
    save_atomic(&scene, &room(2.0).to_glb());
    daemon.wait("started", |e| e["event"] == "started");
    save_atomic(&scene, &room(0.5).to_glb());
    daemon.wait("cancelled", |e| e["event"] == "cancelled");
    daemon.placed(&scene);
    assert_matches_fresh(&scene);
    assert_eq!(daemon.seen.iter().filter(|e| e["event"] == "placed").count(), 3, "the cancelled run wrote nothing: {:#?}", daemon.seen);
}

#[test]
fn a_restart_skips_up_to_date_scenes_and_re_traces_nothing() {
    let (dir, scene) = placed_once();

    // Up to date: nothing is queued at start.
    let mut daemon = Daemon::start(dir.path());
    let watching = daemon.wait("watching", |e| e["event"] == "watching");
    assert_eq!(watching["cache_rebuilt"], Value::Null);
    let seen = {
        let status = daemon.interrupt_and_keep_events();
        assert!(status.0.success());
        status.1
    };
    assert!(seen.iter().all(|e| e["event"] != "queued"), "the up-to-date scene was queued: {seen:?}");

    // Without its probe file, the scene is placed again from the cache alone.
    std::fs::remove_file(lpnn::output::default_path(&scene)).unwrap();
    let mut daemon = Daemon::start(dir.path());
    let queued = daemon.wait("queued", |e| e["event"] == "queued");
    assert_eq!(queued["reason"], "no probe file");
    let again = daemon.placed(&scene);
    assert_eq!(again["cells_retraced"], 0, "{again}");
    assert_matches_fresh(&scene);
    assert!(daemon.interrupt().success());

    // Settings changed while no daemon ran: the probe file is stale, and every cell re-traced.
    std::fs::write(dir.path().join("room.lpnn.toml"), "[trace]\nrays = 12\n").unwrap();
    let mut daemon = Daemon::start(dir.path());
    let queued = daemon.wait("queued", |e| e["event"] == "queued");
    assert_eq!(queued["reason"], "stale probe file");
    let changed = daemon.placed(&scene);
    assert_eq!(changed["cells_retraced"], changed["cells"], "{changed}");
    assert_matches_fresh(&scene);
}

/// A daemon started on up-to-date probe files makes each level's shading records from the cache
/// while idle, writing nothing, so that the first edit re-shades from them as later edits do
/// instead of replaying the level.
#[test]
fn a_restart_warms_up_so_the_first_edit_re_shades_from_records() {
    let (dir, scene) = placed_once();
    let probe_file = lpnn::output::default_path(&scene);
    let written = std::fs::read(&probe_file).unwrap();

    let mut daemon = Daemon::start(dir.path());
    daemon.wait("warmed", |e| e["event"] == "warmed");
    assert_eq!(std::fs::read(&probe_file).unwrap(), written, "a warm-up wrote the probe file");
    save_atomic(&scene, &room_with_crate(0.0, [0.1, 0.3, 0.8]).to_glb());
    let placed = daemon.placed(&scene);
    assert_eq!(placed["rays_traced"], 0, "{placed}");
    assert!(placed["elps_reshaded"].as_u64().unwrap() > 0, "{placed}");
    assert_eq!(placed["elps_replayed"], 0, "the first edit after the restart replayed ELPs: {placed}");
    assert_matches_fresh(&scene);
    let (status, seen) = daemon.interrupt_and_keep_events();
    assert!(status.success());
    assert!(seen.iter().filter(|e| e["event"] == "queued").count() == 1, "only the edit is queued: {seen:?}");
}

/// A warm-up traces nothing, so it needs no BVH; the daemon builds one once it is done, so the
/// first edit that traces (the sun turned: shadow rays over the same triangles) builds none.
#[test]
fn the_first_edit_that_traces_after_a_warm_up_finds_the_bvh_built() {
    let (dir, scene) = placed_once();

    let mut daemon = Daemon::start(dir.path());
    daemon.wait("warmed", |e| e["event"] == "warmed");
    std::fs::write(dir.path().join("lpnn.toml"), SETTINGS.replace("direction = [-0.3, -1.0, -0.5]", "direction = [0.4, -1.0, -0.2]")).unwrap();
    let placed = daemon.placed(&scene);
    assert!(placed["rays_traced"].as_u64().unwrap() > 0, "{placed}");
    assert_eq!(placed["elps_replayed"], 0, "{placed}");
    assert!(placed["timings_ms"].get("bvh").is_none(), "the edit built a BVH: {placed}");
    assert_matches_fresh(&scene);
}

#[test]
fn kill_9_at_any_moment_leaves_files_the_next_run_uses_correctly() {
    let (dir, scene) = setup();
    // Enough ELPs that a placement takes a while, so kills land in tracing, the store's commit
    // and the probe file's write as well as in idle time.
    std::fs::write(dir.path().join("room.lpnn.toml"), "[grid]\nspacing = 0.25\n[trace]\nrays = 32\n").unwrap();
    const DELAYS_MS: [u64; 8] = [30, 150, 300, 450, 600, 800, 1100, 1500];
    let mut probe_files_read = 0;
    for (round, delay_ms) in DELAYS_MS.into_iter().enumerate() {
        let mut daemon = Daemon::start(dir.path());
        // The store exists once the daemon says it is watching; from then on no kill may spoil it.
        let watching = daemon.wait("watching", |e| e["event"] == "watching");
        assert_eq!(watching["cache_rebuilt"], Value::Null, "round {round}: the store did not survive the last kill");
        std::thread::sleep(Duration::from_millis(delay_ms / 2));
        save_atomic(&scene, &room(0.25 * round as f32).to_glb());
        std::thread::sleep(Duration::from_millis(delay_ms / 2));
        drop(daemon);
        let probe = lpnn::output::default_path(&scene);
        if let Ok(bytes) = std::fs::read(&probe) {
            serde_json::from_slice::<Value>(&bytes).unwrap_or_else(|e| panic!("round {round}: a torn probe file: {e}"));
            probe_files_read += 1;
        }
    }
    // The store after the last kill opens as it is, and what it holds gives the fresh result.
    let store = lpnn::cache::Store::open(&dir.path().join(".lpnn/cache.redb")).unwrap();
    assert_eq!(store.rebuilt, None);
    drop(store);
    let cached = scene.with_file_name("cached.json.out");
    let cache = dir.path().join(".lpnn/cache.redb");
    let status = Command::new(LPNND)
        .args(["place", scene.to_str().unwrap(), "-o", cached.to_str().unwrap(), "--cache", cache.to_str().unwrap()])
        .stderr(Stdio::null())
        .status()
        .unwrap();
    assert!(status.success());
    assert!(without_run(&std::fs::read(&cached).unwrap()) == fresh(&scene), "the store after the kills gives another result");
    println!("kill -9: {} kills, {probe_files_read} probe files read after them, 0 torn, 0 stores rebuilt, the last store gives the fresh result", DELAYS_MS.len());
}

#[test]
fn a_long_bake_does_not_hold_up_a_small_scene_and_a_newer_save_cancels_it() {
    let (dir, big) = setup();
    // A fine lattice makes this scene's placement long; the small one is saved while it runs.
    std::fs::write(dir.path().join("room.lpnn.toml"), "[grid]\nspacing = 0.1\n[trace]\nrays = 32\n").unwrap();
    let mut daemon = Daemon::start(dir.path());
    daemon.wait("started room.glb", |e| e["event"] == "started");
    let small = dir.path().join("small.glb");
    save_atomic(&small, &room(1.0).to_glb());
    let placed = daemon.wait("placed", |e| e["event"] == "placed");
    assert!(placed["scene"].as_str().unwrap().ends_with("small.glb"), "the small scene waited for the long one: {placed}");
    assert_matches_fresh(&small);

    daemon.placed(&big);

    // Saving the long one again just after a run of it started gives that run up; the next one
    // sees the newest save.
    save_atomic(&big, &room(0.1).to_glb());
    daemon.wait("started room.glb", |e| e["event"] == "started" && e["scene"].as_str().is_some_and(|s| s.ends_with("room.glb")));
    save_atomic(&big, &room(0.2).to_glb());
    let next = daemon.wait("cancelled or placed", |e| e["event"] == "cancelled" || e["event"] == "placed");
    assert_eq!(next["event"], "cancelled", "the out-of-date run went on to the end: {next}");
    daemon.placed(&big);
    assert_matches_fresh(&big);
}

/// A daemon started while a one-shot placement holds the cache waits for it, then uses it.
#[test]
fn a_daemon_waits_for_a_cache_a_placement_holds() {
    let (dir, scene) = setup();
    let cache = dir.path().join(".lpnn").join("cache.redb");
    let held = lpnn::cache::Store::open(&cache).unwrap();
    let mut daemon = Daemon::start(dir.path());
    std::thread::sleep(Duration::from_millis(1000));
    drop(held);
    let watching = daemon.wait("watching", |e| e["event"] == "watching");
    assert_eq!(watching["cache_error"], Value::Null, "{watching}");
    daemon.placed(&scene);
    assert!(daemon.interrupt().success());
}

/// One daemon per folder: a second one on the same folder, even with a cache of its own, or on
/// a folder inside it, is refused at once, naming the first; the first goes on.
#[test]
fn a_second_daemon_on_a_watched_folder_is_refused_whatever_its_cache() {
    let (dir, scene) = setup();
    let inner = dir.path().join("inner");
    std::fs::create_dir(&inner).unwrap();
    let mut first = Daemon::start(dir.path());
    first.wait("watching", |e| e["event"] == "watching");
    let own_cache = dir.path().join("own.redb");
    for (folder, extra) in [(dir.path(), vec!["--cache", own_cache.to_str().unwrap()]), (inner.as_path(), vec![])] {
        let mut second = Command::new(LPNND).arg("--watch").arg(folder).args(&extra).stdout(Stdio::null()).stderr(Stdio::piped()).spawn().unwrap();
        let deadline = Instant::now() + Duration::from_secs(10);
        let status = loop {
            if let Some(status) = second.try_wait().unwrap() {
                break status;
            }
            if Instant::now() > deadline {
                second.kill().unwrap();
                panic!("a second daemon on {} was not refused", folder.display());
            }
            std::thread::sleep(Duration::from_millis(50));
        };
        let mut stderr = String::new();
        std::io::Read::read_to_string(&mut second.stderr.take().unwrap(), &mut stderr).unwrap();
        assert_eq!(status.code(), Some(2), "{stderr}");
        assert!(stderr.contains(&format!("another lpnnd daemon (pid {}) watches", first.child.id())), "{stderr}");
    }
    assert!(!own_cache.exists(), "the refused daemon made no cache");
    save_atomic(&scene, &room(0.5).to_glb());
    first.placed(&scene);
    assert!(first.interrupt().success());
}

/// What file systems do to a watched folder: a symlink loop (each scene is found once and saves
/// are still noticed), two scenes that would write one probe file (reported, neither written), a
/// probe file deleted or overwritten by someone else (put back), a scene deleted while it is
/// placed (the run is cancelled, no probe file written for it).
#[test]
fn the_daemon_survives_links_conflicts_and_files_taken_away() {
    let (dir, scene) = setup();
    std::os::unix::fs::symlink(".", dir.path().join("loop")).unwrap();
    std::os::unix::fs::symlink(".", dir.path().join("another loop")).unwrap();
    // A scene that is a link to a file outside the folder: the target's edits count.
    let outside = tempfile::tempdir().unwrap();
    let target = outside.path().join("real.glb");
    std::fs::write(&target, room(0.3).to_glb()).unwrap();
    let linked = dir.path().join("linked.glb");
    std::os::unix::fs::symlink(&target, &linked).unwrap();
    let mut daemon = Daemon::start(dir.path());
    let watching = daemon.wait("watching", |e| e["event"] == "watching");
    assert_eq!(watching["scenes"], 2, "{watching}");
    assert!(Path::new(watching["cache"].as_str().unwrap()).is_absolute(), "{watching}");
    let mut first_placements = BTreeSet::from(["room.glb".to_string(), "linked.glb".to_string()]);
    while !first_placements.is_empty() {
        let placed = daemon.wait("the first placements", |e| e["event"] == "placed");
        first_placements.remove(Path::new(placed["scene"].as_str().unwrap()).file_name().unwrap().to_str().unwrap());
    }
    // A loop made while it runs is walked once too (it may place the scenes again, under their
    // own names), and saves are still noticed.
    std::os::unix::fs::symlink(".", dir.path().join("a loop made later")).unwrap();
    save_atomic(&scene, &room(1.0).to_glb());
    placed_as_fresh(&mut daemon, &scene);
    save_atomic(&target, &room(0.6).to_glb());
    placed_as_fresh(&mut daemon, &linked);
    assert!(!outside.path().join("real.probes.json").exists(), "the probe file goes next to the link");

    // Deleted or overwritten by someone else: the daemon puts back what it wrote.
    let probes = lpnn::output::default_path(&scene);
    let written = std::fs::read(&probes).unwrap();
    std::fs::remove_file(&probes).unwrap();
    daemon.placed(&scene);
    assert_eq!(without_run(&std::fs::read(&probes).unwrap()), without_run(&written));
    std::fs::write(&probes, b"{}").unwrap();
    daemon.placed(&scene);
    assert_eq!(without_run(&std::fs::read(&probes).unwrap()), without_run(&written));

    // `twin.glb` and `twin.gltf` would both write `twin.probes.json`.
    let twin = dir.path().join("twin.glb");
    std::fs::write(&twin, room(0.5).to_glb()).unwrap();
    daemon.placed(&twin);
    room(0.2).write_gltf_with_bin(&dir.path().join("twin.gltf")).unwrap();
    let conflict = daemon.wait("the conflict", |e| e["event"] == "error" && e["error"].as_str().is_some_and(|m| m.contains("would both write")));
    assert!(conflict["error"].as_str().unwrap().contains("twin.probes.json"), "{conflict}");
    let twin_probes = std::fs::read(lpnn::output::default_path(&twin)).unwrap();
    assert!(serde_json::from_slice::<Value>(&twin_probes).is_ok(), "the last probe file stays whole");

    // A probe file that cannot be written (here a folder in its place; a full disk alike) is
    // reported and tried again until it can be.
    std::fs::remove_file(&probes).unwrap();
    std::fs::create_dir(&probes).unwrap();
    std::fs::write(probes.join("in the way"), b"").unwrap();
    save_atomic(&scene, &room(0.8).to_glb());
    let failed = daemon.wait("the failed write", |e| e["event"] == "error" && e["error"].as_str().is_some_and(|m| m.contains("trying again")));
    assert!(failed["scene"].as_str().unwrap().ends_with("room.glb"), "{failed}");
    std::fs::remove_dir_all(&probes).unwrap();
    daemon.placed(&scene);
    assert_matches_fresh(&scene);

    // A scene deleted while it is placed: cancelled, and no probe file appears for it.
    let big = dir.path().join("big.glb");
    std::fs::write(dir.path().join("big.lpnn.toml"), "[trace]\nrays = 512\n[grid]\nspacing = 0.25\n").unwrap();
    std::fs::write(&big, room(0.0).to_glb()).unwrap();
    daemon.wait("big started", |e| e["event"] == "started" && e["scene"].as_str().is_some_and(|s| s.ends_with("big.glb")));
    // Loaded by then; its bake takes seconds.
    std::thread::sleep(Duration::from_millis(300));
    std::fs::remove_file(&big).unwrap();
    daemon.wait("big cancelled", |e| e["event"] == "cancelled" && e["scene"].as_str().is_some_and(|s| s.ends_with("big.glb")));
    assert!(!lpnn::output::default_path(&big).exists(), "a probe file for a deleted scene");
    assert!(daemon.interrupt().success());
}

/// A small tmpfs mounted on a fresh folder, for the faults a real file system gives (a full
/// disk, a read-only one); unmounted when dropped. `None`, with a visible message, where this
/// machine does not let the tests mount one (not root, or no mount capability).
struct Tmpfs {
    dir: tempfile::TempDir,
}

impl Tmpfs {
    fn mount(test: &str, size: &str) -> Option<Tmpfs> {
        let dir = tempfile::tempdir().unwrap();
        let why = match Command::new("mount").args(["-t", "tmpfs", "-o", &format!("size={size}"), "tmpfs"]).arg(dir.path()).output() {
            Ok(out) if out.status.success() => return Some(Tmpfs { dir }),
            Ok(out) => String::from_utf8_lossy(&out.stderr).trim().to_string(),
            Err(e) => format!("cannot run mount: {e}"),
        };
        // Straight to stderr: the harness captures the macros' output of a passing test.
        use std::io::Write;
        let _ = writeln!(std::io::stderr(), "SKIP {test}: cannot mount a tmpfs here ({why})");
        None
    }

    fn path(&self) -> &Path {
        self.dir.path()
    }

    fn remount(&self, mode: &str) {
        let status = Command::new("mount").args(["-o", &format!("remount,{mode}")]).arg(self.path()).status().unwrap();
        assert!(status.success(), "remount {mode}");
    }

    /// Fills the file system to the last byte with `filler`.
    fn fill(&self) -> PathBuf {
        let filler = self.path().join("filler");
        let mut file = std::fs::File::create(&filler).unwrap();
        let chunk = vec![0u8; 4096];
        while std::io::Write::write_all(&mut file, &chunk).is_ok() {}
        let _ = std::io::Write::write_all(&mut file, &[0]);
        filler
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg("-l").arg(self.dir.path()).status();
    }
}

/// The level and its settings in `dir`.
fn level_in(dir: &Path) -> PathBuf {
    std::fs::write(dir.join("lpnn.toml"), SETTINGS).unwrap();
    let scene = dir.join("room.glb");
    std::fs::write(&scene, room(0.0).to_glb()).unwrap();
    scene
}

/// Files lpnnd left in `dir` that it should not have: temporary probe files.
fn temp_files(dir: &Path) -> Vec<String> {
    std::fs::read_dir(dir).unwrap().filter_map(|e| e.ok()).map(|e| e.file_name().to_string_lossy().into_owned()).filter(|n| n.contains(".tmp.")).collect()
}

/// A full disk: a placement that cannot write its probe file says so, naming it, and leaves the
/// last good one as it was and no temp file; a store that cannot be made is done without. A
/// daemon started on a full disk runs without its cache and writes the probe file as soon as
/// there is room again, with no further save.
#[test]
fn a_full_disk_loses_no_probe_file_and_the_daemon_writes_once_there_is_room() {
    let Some(fs) = Tmpfs::mount("a_full_disk_loses_no_probe_file_and_the_daemon_writes_once_there_is_room", "2m") else { return };
    let scene = level_in(fs.path());
    let probes = lpnn::output::default_path(&scene);
    let place = |extra: &[&str]| Command::new(LPNND).arg("place").arg(&scene).args(extra).stderr(Stdio::piped()).output().unwrap();
    assert!(place(&[]).status.success());
    let good = std::fs::read(&probes).unwrap();

    let filler = fs.fill();
    std::fs::write(&scene, room(0.4).to_glb()).unwrap_or_else(|_| panic!("the scene is rewritten in place, in the blocks it had"));
    let cache = fs.path().join(".lpnn").join("cache.redb");
    let mut tries = 0;
    for extra in [&[][..], &["--cache", cache.to_str().unwrap()]] {
        tries += 1;
        let out = place(extra);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{stderr}");
        assert!(stderr.contains("room.probes.json"), "the error names the probe file: {stderr}");
        assert_eq!(std::fs::read(&probes).unwrap(), good, "the last good probe file is kept");
        assert!(temp_files(fs.path()).is_empty(), "{:?}", temp_files(fs.path()));
    }

    // A running daemon whose cache meets the full disk: said in a `cache_error` event, the
    // placement unaffected, its probe file written once there is room.
    std::fs::remove_file(&filler).unwrap();
    let mut daemon = Daemon::start(fs.path());
    daemon.placed(&scene);
    let filler = fs.fill();
    // A finer lattice: megabytes of new records, where not a byte is left.
    std::fs::write(fs.path().join("lpnn.toml"), format!("{SETTINGS}[grid]\nspacing = 0.2\n")).unwrap();
    let cache_error = daemon.wait("cache_error", |e| e["event"] == "cache_error");
    assert!(cache_error["error"].as_str().unwrap().contains("cannot write the cache"), "{cache_error}");
    daemon.wait("the failed write", |e| e["event"] == "error" && e["error"].as_str().is_some_and(|m| m.contains("trying again")));
    std::fs::remove_file(&filler).unwrap();
    daemon.placed(&scene);
    assert_matches_fresh(&scene);
    drop(daemon);
    tries += 1;

    // A daemon started on the full disk.
    std::fs::write(fs.path().join("lpnn.toml"), SETTINGS).unwrap();
    std::fs::remove_file(&probes).unwrap();
    std::fs::remove_dir_all(fs.path().join(".lpnn")).unwrap();
    let filler = fs.fill();
    let mut daemon = Daemon::start(fs.path());
    let watching = daemon.wait("watching", |e| e["event"] == "watching");
    assert!(watching["cache_error"].is_string(), "a cache on a full disk is done without: {watching}");
    daemon.wait("the failed write", |e| e["event"] == "error" && e["error"].as_str().is_some_and(|m| m.contains("trying again")));
    std::fs::remove_file(&filler).unwrap();
    daemon.placed(&scene);
    assert_matches_fresh(&scene);
    // The cache is opened once there is room, without a restart: a second edit reuses answers.
    for shift in [0.5, 0.6] {
        save_atomic(&scene, &room(shift).to_glb());
        let placed = daemon.placed(&scene);
        if shift == 0.6 {
            assert!(placed["rays_traced"].as_u64() < placed["rays"].as_u64(), "the cache is still unused: {placed}");
        }
    }
    tries += 1;
    println!("full disk: {tries} tries, 0 probe files lost, 0 temp files left");
}

/// A read-only folder: the store in it is used as far as it can be read or done without,
/// never replaced; the probe file that cannot be written is reported and the old one kept.
#[test]
fn a_read_only_folder_keeps_its_store_and_probe_file() {
    let Some(fs) = Tmpfs::mount("a_read_only_folder_keeps_its_store_and_probe_file", "16m") else { return };
    let scene = level_in(fs.path());
    let probes = lpnn::output::default_path(&scene);
    let cache = fs.path().join(".lpnn").join("cache.redb");
    std::fs::create_dir_all(cache.parent().unwrap()).unwrap();
    let place = || Command::new(LPNND).arg("place").arg(&scene).arg("--cache").arg(&cache).stderr(Stdio::piped()).output().unwrap();
    assert!(place().status.success());
    let (good, store) = (std::fs::read(&probes).unwrap(), std::fs::read(&cache).unwrap());
    std::fs::write(&scene, room(0.4).to_glb()).unwrap();
    fs.remount("ro");
    let out = place();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("room.probes.json"), "{stderr}");
    assert_eq!(std::fs::read(&probes).unwrap(), good);

    let mut daemon = Daemon::start(fs.path());
    let watching = daemon.wait("watching", |e| e["event"] == "watching");
    daemon.wait("the failed write", |e| e["event"] == "error" && e["scene"].as_str().is_some_and(|s| s.ends_with("room.glb")));
    drop(daemon);
    assert_eq!(std::fs::read(&probes).unwrap(), good);
    fs.remount("rw");
    assert_eq!(std::fs::read(&cache).unwrap(), store, "the store was not replaced ({watching})");
    println!("read-only folder: 2 tries (place --cache, daemon), 0 stores replaced, 0 probe files lost");
}

/// A scene renamed while it is placed: that run is given up, and the scene is placed under its
/// new name; no probe file appears for the old one.
#[test]
fn a_scene_renamed_mid_placement_is_placed_under_its_new_name() {
    let (dir, _scene) = setup();
    let big = dir.path().join("big.glb");
    std::fs::write(dir.path().join("big.lpnn.toml"), "[trace]\nrays = 512\n[grid]\nspacing = 0.25\n").unwrap();
    std::fs::write(dir.path().join("moved.lpnn.toml"), "[trace]\nrays = 512\n[grid]\nspacing = 0.25\n").unwrap();
    std::fs::write(&big, room(0.0).to_glb()).unwrap();
    let mut daemon = Daemon::start(dir.path());
    daemon.wait("big started", |e| e["event"] == "started" && e["scene"].as_str().is_some_and(|s| s.ends_with("big.glb")));
    std::thread::sleep(Duration::from_millis(300));
    let moved = dir.path().join("moved.glb");
    std::fs::rename(&big, &moved).unwrap();
    // The old name's run notices between stages, which may be after the new name's is placed.
    daemon.wait_for_both(
        "big cancelled and moved placed",
        |e| e["event"] == "cancelled" && e["scene"].as_str().is_some_and(|s| s.ends_with("big.glb")),
        |e| e["event"] == "placed" && e["scene"].as_str().is_some_and(|s| s.ends_with("moved.glb")),
    );
    assert!(!lpnn::output::default_path(&big).exists(), "a probe file for the old name");
    assert_matches_fresh(&moved);
    assert!(daemon.interrupt().success());
}
