//! The daemon's targets on zdm2 (`../shared/scenes/godot_zdm2`) with a sun, a sky and three point
//! lights at 1 m spacing: per edit (moving a small object, recolouring it and the ground, moving
//! and recolouring a point light, recolouring the sky, turning the sun) the rays traced and
//! their share of the bake's, the ELPs re-shaded, the bytes written and the time against a full
//! bake; a light moved and back three times and a crate move saved through the running daemon,
//! with the stage split and the light moves' median, and a burst of 200 saves; store bytes per
//! valid ELP and peak RSS at about 10k and 100k ELPs. A full bake's time, the denominator of
//! every share, is the median of three plain bakes; cold cached bakes alternate with them, each
//! against its round's plain bake (recording only the tapes, and as the daemon's first placement); the crate and light moves are made, undone and made
//! again, and their medians printed (one run varies by ±15 % on a shared machine), also against
//! plain bakes made just before and just after the three (the host's speed drifts by up to 2×
//! over the minutes between them and the first bakes), and each other edit against the plain
//! bakes just before and after it (those its "results differ" compares). The placements keep what the daemon keeps in memory between them (BVH, shading
//! records, tetrahedralization) from the cold bake on, as a daemon that placed the level itself
//! would. Prints numbers; asserts nothing but the burst's final output.
//!
//! `cargo bench --bench daemon`. Bounces are fixed at 2 (zdm2 has no materials, so `auto` would
//! give 8 on its white default) so the bench runs in minutes on a small machine. "Results differ"
//! counts the cells holding an ELP whose traced result changed between fresh bakes before and
//! after the edit (what any exact rule must re-trace at this cell size), those ELPs' share of the
//! valid ELPs (the floor with one ELP per cell), and the share whose irradiance moved by > 1 %.

use lpnn::cache::{CacheStats, Store};
use lpnn::config::{self, Config};
use lpnn::pipeline::{place_cached, place_reusing, Kept, Silent};
use lpnn::scene::export::{mode, GltfBuilder, MaterialDesc};
use lpnn::select::Method;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// zdm2's triangles in world space, split into upward-facing ground and the rest.
struct Level {
    ground: Vec<[f32; 3]>,
    walls: Vec<[f32; 3]>,
}

/// The edits the bench makes, applied to a written scene and side-car.
#[derive(Clone)]
struct Rig {
    volume: ([f64; 3], [f64; 3]),
    crate_x: f32,
    crate_colour: [f32; 3],
    ground_colour: [f32; 3],
    /// Three point lights, world metres, and the first one's colour.
    lamps: [[f64; 3]; 3],
    lamp_colour: [f32; 3],
    sky_colour: [f32; 3],
    sun_direction: [f64; 3],
}

impl Rig {
    /// The rig before any edit: the ~10k-ELP volume, lamps where the bench first asks for them.
    fn base() -> Rig {
        Rig {
            volume: ([-10.0, -2.0, -10.0], [15.0, 12.0, 15.0]),
            crate_x: 2.0,
            crate_colour: [0.8, 0.2, 0.1],
            ground_colour: [0.5, 0.5, 0.5],
            lamps: [[0.0, 3.0, 0.0], [8.0, 3.0, 8.0], [-6.0, 3.0, 6.0]],
            lamp_colour: [1.0, 1.0, 1.0],
            sky_colour: [0.5, 0.6, 0.9],
            sun_direction: [-0.4, -1.0, -0.3],
        }
    }

    fn write(&self, level: &Level, dir: &Path) -> PathBuf {
        let mut b = GltfBuilder::new();
        let ground = b.material(&MaterialDesc::diffuse("ground", self.ground_colour));
        let walls = b.material(&MaterialDesc::diffuse("walls", [0.7, 0.7, 0.7]));
        let crate_material = b.material(&MaterialDesc::diffuse("crate", self.crate_colour));
        for (name, positions, material) in [("ground", &level.ground, ground), ("walls", &level.walls, walls)] {
            let mesh = b.mesh(name, positions, None, mode::TRIANGLES, Some(material));
            b.node(name, lpnn::scene::export::Transform::Identity, Some(mesh), None, &[]);
        }
        b.add_box("crate", [self.crate_x, 1.0, 2.0], [self.crate_x + 0.5, 1.5, 2.5], Some(crate_material));
        let scene = dir.join("zdm2_rig.glb");
        let temp = dir.join(".zdm2_rig.glb.saving");
        std::fs::write(&temp, b.to_glb()).unwrap();
        std::fs::rename(&temp, &scene).unwrap();
        let (min, max) = self.volume;
        let sidecar = format!(
            "[volume]\nmin = {min:?}\nmax = {max:?}\n[trace]\nrays = 256\nbounces = 2\n\
             [sky]\ncolor = {:?}\nintensity = 1.0\n\
             [[lights]]\ntype = \"directional\"\nname = \"sun\"\ndirection = {:?}\nintensity = 10.0\n\
             [[lights]]\ntype = \"point\"\nposition = {:?}\ncolor = {:?}\nintensity = 200.0\nrange = 8.0\n\
             [[lights]]\ntype = \"point\"\nposition = {:?}\nintensity = 200.0\nrange = 8.0\n\
             [[lights]]\ntype = \"point\"\nposition = {:?}\nintensity = 200.0\nrange = 8.0\n",
            self.sky_colour, self.sun_direction, self.lamps[0], self.lamp_colour, self.lamps[1], self.lamps[2]
        );
        std::fs::write(dir.join("zdm2_rig.lpnn.toml"), sidecar).unwrap();
        scene
    }
}

fn settings(scene: &Path) -> Config {
    config::for_scene(scene, None, None).unwrap().0
}

/// One pipeline run: seconds to the placement and what the cache did; with `kept`, keeping what
/// the daemon keeps in memory between placements (BVH, shading records).
fn place(scene: &Path, store: Option<&Store>, kept: Option<&Kept>) -> (f64, Option<CacheStats>, lpnn::output::ProbeFile) {
    let placed = place_then_write(scene, store, kept);
    (placed.seconds + placed.write_seconds, placed.stats, placed.file)
}

/// A placement as the daemon makes one: with `kept` (made by [`Kept::deferring_store_writes`]),
/// the store is written once the placement is there, and timed apart.
struct Placed {
    seconds: f64,
    write_seconds: f64,
    stats: Option<CacheStats>,
    file: lpnn::output::ProbeFile,
}

fn place_then_write(scene: &Path, store: Option<&Store>, kept: Option<&Kept>) -> Placed {
    let t = Instant::now();
    let placement = place_reusing(scene, &settings(scene), Method::All, &Silent, store, kept).unwrap();
    let seconds = t.elapsed().as_secs_f64();
    let t = Instant::now();
    if let (Some(store), Some(kept)) = (store, kept) {
        assert!(kept.paths.flush(store, scene).is_empty(), "the store write failed");
    }
    Placed { seconds, write_seconds: t.elapsed().as_secs_f64(), stats: placement.cache, file: placement.file }
}

/// Every ELP's traced result, by lattice id (a fresh bake), and the bake's seconds: a plain
/// bake beside an edit's, for its share of a full bake made when the edit was.
fn bake(scene: &Path) -> (std::collections::HashMap<glam::IVec3, lpnn::transport::ElpLight>, f64) {
    let t = Instant::now();
    let placement = place_cached(scene, &settings(scene), Method::All, &Silent, None).unwrap();
    let seconds = t.elapsed().as_secs_f64();
    (placement.grid.elps.iter().map(|e| e.id).zip(placement.bake.elps).collect(), seconds)
}

/// How much an edit changed the traced results, percent: of the 4³-ELP cells, those holding an ELP
/// whose result differs between two bakes (what any exact rule at that cell size must re-trace);
/// of the valid ELPs (valid in either bake; invalid ones cast only validity rays), those whose
/// result differs (the floor with one ELP per cell), and those whose luminance irradiance toward
/// ±x, ±y or ±z moved by more than 1 % (what a reuse within 1 % would have to re-trace).
fn changed(before: &std::collections::HashMap<glam::IVec3, lpnn::transport::ElpLight>, after: &std::collections::HashMap<glam::IVec3, lpnn::transport::ElpLight>) -> [f64; 3] {
    let cell = |id: &glam::IVec3| id.div_euclid(glam::IVec3::splat(4)).to_array();
    let all: std::collections::HashSet<[i32; 3]> = after.keys().map(cell).collect();
    let differ: Vec<&glam::IVec3> = after.iter().filter(|(id, light)| before.get(id) != Some(light)).map(|(id, _)| id).collect();
    let cells: std::collections::HashSet<[i32; 3]> = differ.iter().map(|id| cell(id)).collect();
    let valid = |id: &glam::IVec3| after[id].valid || before.get(id).is_some_and(|b| b.valid);
    let n_valid = after.keys().filter(|id| valid(id)).count() as f64;
    let valid_differ = differ.iter().filter(|id| valid(id)).count();
    let moved = |id: &glam::IVec3| {
        let (a, b) = (&after[id], &before[id]);
        let axes = [glam::Vec3::X, glam::Vec3::NEG_X, glam::Vec3::Y, glam::Vec3::NEG_Y, glam::Vec3::Z, glam::Vec3::NEG_Z];
        a.valid != b.valid
            || axes.iter().any(|&d| {
                let (ea, eb) = (lpnn::sh::luminance(a.sh.irradiance(d)), lpnn::sh::luminance(b.sh.irradiance(d)));
                (ea - eb).abs() > 0.01 * ea.abs().max(eb.abs())
            })
    };
    let above_1pct = differ.iter().filter(|id| valid(id) && before.contains_key(**id) && moved(id)).count();
    [100.0 * cells.len() as f64 / all.len() as f64, 100.0 * valid_differ as f64 / n_valid, 100.0 * above_1pct as f64 / n_valid]
}

/// Stage timings of a probe file, for seeing where a run's time went.
fn stages(file: &lpnn::output::ProbeFile) -> String {
    file.run.timings_ms.iter().map(|(k, v)| format!("{k} {v:.0}")).collect::<Vec<_>>().join(", ")
}

fn peak_rss_mb() -> f64 {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    let kb = status.lines().find_map(|l| l.strip_prefix("VmHWM:")).and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<f64>().ok());
    kb.map_or(f64::NAN, |kb| kb / 1024.0)
}

/// One edit's line; `beside`, the plain bakes made just before and just after it (seconds).
fn report_edit(what: &str, full: f64, placed: &Placed, truly_changed: Option<[f64; 3]>, beside: Option<[f64; 2]>) {
    let Placed { seconds, write_seconds, stats, file } = placed;
    let s = stats.as_ref().expect("the cache was used");
    let truly = truly_changed.map(|[cells, elps, moved]| format!("\n      results differ in {cells:.1} % of cells, {elps:.1} % of valid ELPs; by > 1 % in {moved:.1} %")).unwrap_or_default();
    let beside = beside.map(|b| format!("\n      against the plain bakes just before and after it ({}): {:.1} %", listed(&b, " s"), 200.0 * seconds / (b[0] + b[1]))).unwrap_or_default();
    println!(
        "  {what:<26} traced {:>8} of {:>8} rays ({:>5.2} %: {} re-traced, {} after a changed vertex, {} shadow; {} tested; {} shadow rays answered by a triangle that blocked one near them), re-shaded {} ELPs ({} run again, {} of them only their touched paths, the rest from their records; {} records walked, {} clear) in {} of {} cells, wrote {:.1} MB; placed in {:>5.2} s = {:>5.1} % of a full bake, the store written after it in {:.0} ms ({:.1} % with it){truly}{beside}\n      [ms: {}]",
        s.rays_traced,
        s.rays,
        100.0 * s.rays_traced as f64 / s.rays.max(1) as f64,
        s.segments_retraced,
        s.segments_extended,
        s.shadow_rays_traced,
        s.segments_tested,
        s.shadow_rays_hinted,
        s.elps_reshaded,
        s.elps_replayed,
        s.elps_retouched,
        s.elps_walked,
        s.elps_walked_clear,
        s.cells_replayed,
        s.cells,
        s.bytes_written as f64 / 1e6,
        seconds,
        100.0 * seconds / full,
        write_seconds * 1e3,
        100.0 * (seconds + write_seconds) / full,
        stages(file)
    );
}

fn median(values: &[f64]) -> f64 {
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// "a, b, c" with `unit` after the last.
fn listed(values: &[f64], unit: &str) -> String {
    format!("{}{unit}", values.iter().map(|v| format!("{v:.2}")).collect::<Vec<_>>().join(", "))
}

fn without_run(text: &str) -> &str {
    &text[..text.rfind(",\n  \"run\":").expect("a run section")]
}

fn main() {
    // `cargo bench --bench daemon -- indoor`: only the generated level (quick, needs no shared scenes).
    if std::env::args().skip(1).any(|a| a == "indoor") {
        indoor();
        return;
    }
    // `-- reshade`: only re-shades from a warm cache (for a profiler); `-- relight` moves a light,
    // `-- crate` the crate; `-- large` bakes 100k ELPs alone.
    if std::env::args().skip(1).any(|a| a == "reshade") {
        reshade();
        return;
    }
    if std::env::args().skip(1).any(|a| a == "relight") {
        relight();
        return;
    }
    if std::env::args().skip(1).any(|a| a == "crate") {
        move_crate();
        return;
    }
    let zdm2 = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/scenes/godot_zdm2/zdm2.glb");
    let Some(level) = zdm2_level(&zdm2) else { return };
    if std::env::args().skip(1).any(|a| a == "large") {
        let work = tempfile::tempdir().unwrap();
        large(&level, lit_rig(&level, work.path()).0);
        return;
    }
    // `-- cold`: only the plain and cold cached bakes.
    if std::env::args().skip(1).any(|a| a == "cold") {
        let work = tempfile::tempdir().unwrap();
        let scene = lit_rig(&level, work.path()).0.write(&level, work.path());
        plain_and_cold(&scene, &work.path().join(".lpnn/cache.redb"));
        return;
    }
    // `-- daemon`: only the running daemon's edits, from a store one cached bake made.
    if std::env::args().skip(1).any(|a| a == "daemon") {
        let work = tempfile::tempdir().unwrap();
        let rig = lit_rig(&level, work.path()).0;
        let scene = rig.write(&level, work.path());
        let (full, _, _) = place(&scene, None, None);
        place(&scene, Some(&Store::open(&work.path().join(".lpnn/cache.redb")).unwrap()), None);
        std::fs::remove_file(lpnn::output::default_path(&scene)).ok();
        daemon_burst(&level, work.path(), &rig, full);
        return;
    }
    println!("daemon bench on zdm2 ({} triangles), sun + sky + 3 point lights, 1 m spacing, 256 rays, 2 bounces, {} threads", (level.ground.len() + level.walls.len()) / 3, rayon::current_num_threads());

    let work = tempfile::tempdir().unwrap();
    println!("~10k ELPs:");
    let (base, moved_lamp) = lit_rig(&level, work.path());
    let scene = base.write(&level, work.path());
    let store_path = work.path().join(".lpnn/cache.redb");
    let (full, file, store, kept) = plain_and_cold(&scene, &store_path);
    let valid = file.elps.valid as f64;
    drop(store);
    let store = Store::open(&store_path).unwrap();
    report_edit("warm restart, no change", full, &place_then_write(&scene, Some(&store), None), None, None);
    let (mut before, mut before_seconds) = bake(&scene);
    // An edit, with how much it changed the bake; its share of a full bake's time, to the
    // placement and with the store write.
    let mut edit = |what: &str, rig: &Rig| {
        rig.write(&level, work.path());
        let result = place_then_write(&scene, Some(&store), Some(&kept));
        let (after, after_seconds) = bake(&scene);
        report_edit(what, full, &result, Some(changed(&before, &after)), Some([before_seconds, after_seconds]));
        (before, before_seconds) = (after, after_seconds);
        (result.seconds, result.write_seconds)
    };
    // An edit undone and made again (the bake's changes as the first's), and the three's median;
    // also against plain bakes of the level just before the three and just after them (`plain`,
    // the one before), since the host's speed drifts over the minutes between them and `full`.
    let plain_bake = || place(&scene, None, None).0;
    let again = |what: &str, undone: &Rig, done: &Rig, first: (f64, f64), plain: f64| {
        let mut times = vec![first];
        for (how, rig) in [("undone", undone), ("again", done)] {
            rig.write(&level, work.path());
            let result = place_then_write(&scene, Some(&store), Some(&kept));
            report_edit(&format!("{what} ({how})"), full, &result, None, None);
            times.push((result.seconds, result.write_seconds));
        }
        let around = [plain, plain_bake()];
        let percent = |of: f64, f: fn(&(f64, f64)) -> f64| times.iter().map(|t| 100.0 * f(t) / of).collect::<Vec<f64>>();
        let (placed, written) = (percent(full, |t| t.0), percent(full, |t| t.0 + t.1));
        println!("  {what}, 3 times: placed in a median {:.1} % of a full bake ({}), {:.1} % with the store write", median(&placed), listed(&placed, " %"), median(&written));
        let adjacent = percent(0.5 * (around[0] + around[1]), |t| t.0);
        println!("    against the plain bakes just before and after the three ({}): a median {:.1} % ({})", listed(&around, " s"), median(&adjacent), listed(&adjacent, " %"));
    };
    let moved = Rig { crate_x: 3.0, ..base.clone() };
    let plain = plain_bake();
    let first = edit("move the crate by 1 m", &moved);
    again("move the crate", &base, &moved, first, plain);
    let recoloured = Rig { crate_colour: [0.1, 0.3, 0.8], ..moved.clone() };
    edit("recolour the crate", &recoloured);
    let ground = Rig { ground_colour: [0.45, 0.4, 0.35], ..recoloured.clone() };
    edit("recolour the ground", &ground);
    let lamp = Rig { lamps: [moved_lamp, ground.lamps[1], ground.lamps[2]], ..ground.clone() };
    let plain = plain_bake();
    let first = edit("move a point light by ~1 m", &lamp);
    again("move a point light", &ground, &lamp, first, plain);
    let lamp_colour = Rig { lamp_colour: [1.0, 0.6, 0.3], ..lamp.clone() };
    edit("recolour a point light", &lamp_colour);
    let sky = Rig { sky_colour: [0.7, 0.6, 0.5], ..lamp_colour.clone() };
    edit("recolour the sky", &sky);
    let sun = Rig { sun_direction: [-0.5, -1.0, -0.1], ..sky.clone() };
    edit("turn the sun", &sun);
    println!("  peak RSS {:.0} MB; shading records kept {:.0} MB = {:.1} KB per valid ELP", peak_rss_mb(), kept.paths.heap_bytes() as f64 / 1e6, kept.paths.heap_bytes() as f64 / 1e3 / valid);
    drop(store);

    daemon_burst(&level, work.path(), &sun, full);
    indoor();

    // In a process of its own, so that its peak RSS is a daemon's on that level alone (this one
    // still holds the ~10k level's records).
    let large = Command::new(std::env::current_exe().unwrap()).args(["--bench", "large"]).output().unwrap();
    print!("{}", String::from_utf8_lossy(&large.stdout));
}

/// Plain and cold cached bakes of `scene`, alternating, three rounds, printed: one bake varies
/// by ±15 % on a shared machine, so a full bake's time (the shares' denominator) is the plain
/// bakes' median, and a cold bake's cost the median of its ratios to its round's plain bake.
/// Two cold bakes a round: recording the tapes into the store alone (a one-shot `place
/// --cache`), and as the daemon's first placement, which also keeps the shading records in
/// memory. The full bake's time and probe file, and the last daemon-like bake's store (at
/// `store_path`) and records.
fn plain_and_cold(scene: &Path, store_path: &Path) -> (f64, lpnn::output::ProbeFile, Store, Kept) {
    let (mut plain, mut tape_ratios, mut ratios, mut last) = (Vec::new(), Vec::new(), Vec::new(), None);
    for _ in 0..3 {
        let (seconds, _, file) = place(scene, None, None);
        // The last run's store and records go first: the peak RSS is the daemon's.
        drop(last.take());
        std::fs::remove_file(store_path).ok();
        let (tapes_only, _, _) = place(scene, Some(&Store::open(store_path).unwrap()), None);
        tape_ratios.push(tapes_only / seconds);
        std::fs::remove_file(store_path).ok();
        let store = Store::open(store_path).unwrap();
        // What the daemon keeps in memory from its own first placement of the level on.
        let kept = Kept::deferring_store_writes();
        let cold = place_then_write(scene, Some(&store), Some(&kept));
        plain.push(seconds);
        ratios.push((cold.seconds + cold.write_seconds) / seconds);
        last = Some((file, cold, store, kept));
    }
    let (full, ratio) = (median(&plain), median(&ratios));
    let (file, cold, store, kept) = last.unwrap();
    println!("  full bake, no cache            {full:>6.2} s, the median of {} ({} ELPs) [ms: {}]", listed(&plain, " s"), file.elps.total, stages(&file));
    println!("  cold cache, tapes only          {:.2}× the plain bake of its round, the median of {} (a one-shot place --cache, its store write included)", median(&tape_ratios), listed(&tape_ratios, "×"));
    let stats = cold.stats.as_ref().unwrap();
    let valid = file.elps.valid as f64;
    println!(
        "  cold cache, as the daemon       {ratio:.2}× the plain bake of its round, the median of {} (tapes and shading records; the last placed in {:.2} s, its cells written to the store as they were done, the last commit and compaction {:.2} s after its last cell, then {:.2} s after it); wrote {:.1} MB = {:.0} B per valid ELP ({} valid), file {:.0} B per valid ELP",
        listed(&ratios, "×"),
        cold.seconds,
        stats.write_ms / 1e3,
        cold.write_seconds,
        stats.bytes_written as f64 / 1e6,
        stats.bytes_written as f64 / valid,
        file.elps.valid,
        store.file_bytes() as f64 / valid
    );
    (full, file, store, kept)
}

/// The base rig with its lights where a first bake in `dir` found free space (valid ELPs; 1 m
/// spacing, origin 0), and a free place about 1 m from the first light, to move it to.
fn lit_rig(level: &Level, dir: &Path) -> (Rig, [f64; 3]) {
    let mut rig = Rig::base();
    let scene = rig.write(level, dir);
    let valid: std::collections::HashSet<glam::IVec3> = bake(&scene).0.into_iter().filter(|(_, l)| l.valid).map(|(id, _)| id).collect();
    let free = |want: [f64; 3], not: Option<[f64; 3]>| {
        let candidates = valid.iter().map(|id| id.as_dvec3()).filter(|p| Some(p.to_array()) != not);
        let distance = |p: &glam::DVec3| (p.distance(glam::DVec3::from(want)) * 1e3) as i64;
        candidates.min_by_key(|p| (distance(p), p.x as i64, p.y as i64, p.z as i64)).expect("free space").to_array()
    };
    rig.lamps = rig.lamps.map(|p| free(p, None));
    let moved_lamp = free([rig.lamps[0][0] + 1.0, rig.lamps[0][1], rig.lamps[0][2]], Some(rig.lamps[0]));
    (rig, moved_lamp)
}

/// The cold cached bake of ~100k ELPs (`-- large` alone: its peak RSS is then its own).
fn large(level: &Level, base: Rig) {
    println!("~100k ELPs:");
    let big = Rig { volume: ([-30.0, -10.0, -28.0], [40.0, 14.0, 30.0]), ..base };
    let big_dir = tempfile::tempdir().unwrap();
    let scene = big.write(level, big_dir.path());
    let store = Store::open(&big_dir.path().join(".lpnn/cache.redb")).unwrap();
    let kept = Kept::default();
    let (seconds, stats, file) = place(&scene, Some(&store), Some(&kept));
    let stats = stats.unwrap();
    println!(
        "  cold cache {seconds:.1} s, {} ELPs ({} valid): wrote {:.0} B per valid ELP, file {:.0} B per valid ELP; shading records kept {:.0} MB; peak RSS {:.0} MB (a process with this level alone)",
        file.elps.total,
        file.elps.valid,
        stats.bytes_written as f64 / file.elps.valid as f64,
        stats.store_bytes as f64 / file.elps.valid as f64,
        kept.paths.heap_bytes() as f64 / 1e6,
        peak_rss_mb()
    );
}

/// zdm2's triangles, split into ground and walls; `None` (saying so) without the shared scenes.
fn zdm2_level(zdm2: &Path) -> Option<Level> {
    if !zdm2.is_file() {
        println!("SKIP daemon bench: {} is absent", zdm2.display());
        return None;
    }
    let scene = lpnn::scene::gltf::load(zdm2, 1.0).unwrap();
    let mut level = Level { ground: Vec::new(), walls: Vec::new() };
    for t in &scene.triangles {
        let up = t.normal_raw().normalize_or_zero().y > 0.7;
        let out = if up { &mut level.ground } else { &mut level.walls };
        out.extend(t.v.map(|p| scene.frame.to_world(p).as_vec3().to_array()));
    }
    Some(level)
}

/// The real daemon on the warm folder: one save's latency, then 200 saves in 2 s. It places
/// with `--method all`, as [`place`] does, so its final file can be compared with a fresh one.
fn daemon_burst(level: &Level, dir: &Path, rig: &Rig, full: f64) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_lpnnd"))
        .args(["--watch", dir.to_str().unwrap(), "--events", "json", "--method", "all"])
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let (tx, events) = std::sync::mpsc::channel::<serde_json::Value>();
    let stdout = child.stdout.take().unwrap();
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines().map_while(Result::ok) {
            let _ = tx.send(serde_json::from_str(&line).unwrap());
        }
    });
    let placed = |timeout: Duration| loop {
        match events.recv_timeout(timeout) {
            Ok(e) if e["event"] == "placed" => return Some(e),
            Ok(e) if e["event"] == "error" => panic!("daemon error: {e}"),
            Ok(_) => {}
            Err(_) => return None,
        }
    };
    // The folder has no probe file yet: the daemon places it from the warm cache.
    placed(Duration::from_secs(600)).expect("the first placement");
    // As a level open in an editor: the daemon builds the level's BVH once a placement is out
    // (0.1–0.2 s), and an edit saved meanwhile waits for it.
    std::thread::sleep(Duration::from_secs(1));
    let mut lamp_moved = rig.lamps;
    lamp_moved[0][0] += 1.0;
    // The light moved and back three times (one save is one noisy sample), then the crate.
    let light_moves = (0..3).flat_map(|_| [("light move", Rig { lamps: lamp_moved, ..rig.clone() }), ("light moved back", rig.clone())]);
    let saves: Vec<(&str, Rig)> = light_moves.chain([("crate move", Rig { crate_x: 4.0, ..rig.clone() })]).collect();
    let mut light_move_seconds = Vec::new();
    let probe_file = lpnn::output::default_path(&dir.join("zdm2_rig.glb"));
    let modified = || std::fs::metadata(&probe_file).and_then(|m| m.modified()).ok();
    for (what, edited) in saves {
        let before = modified();
        let t = Instant::now();
        edited.write(level, dir);
        // The probe file is renamed into place before the store is written: watch for it.
        while modified() == before {
            std::thread::sleep(Duration::from_millis(1));
        }
        let to_file = t.elapsed().as_secs_f64();
        let event = placed(Duration::from_secs(600)).expect("a placement after the save");
        if what.starts_with("light") {
            light_move_seconds.push((to_file, t.elapsed().as_secs_f64()));
        }
        let split = event["timings_ms"].as_object().unwrap().iter().map(|(k, v)| format!("{k} {:.0}", v.as_f64().unwrap())).collect::<Vec<_>>().join(", ");
        println!(
            "  daemon, {what}: save → probe file {to_file:.2} s (debounce 150 ms included) = {:.1} % of a full bake, → placed event {:.2} s; traced {} of {} rays, re-shaded {} ELPs ({} run again) [ms: {split}]",
            100.0 * to_file / full,
            t.elapsed().as_secs_f64(),
            event["rays_traced"],
            event["rays"],
            event["elps_reshaded"],
            event["elps_replayed"]
        );
    }
    light_move_seconds.sort_by(|a, b| a.0.total_cmp(&b.0));
    let (n, median) = (light_move_seconds.len(), light_move_seconds[light_move_seconds.len() / 2]);
    println!(
        "  daemon, {n} light moves: save → probe file median {:.2} s ({:.2}–{:.2}), → placed event median {:.2} s",
        median.0,
        light_move_seconds[0].0,
        light_move_seconds[n - 1].0,
        median.1
    );
    let start = Instant::now();
    for i in 0..200 {
        Rig { crate_x: 2.0 + 0.01 * i as f32, ..rig.clone() }.write(level, dir);
        std::thread::sleep((start + Duration::from_millis(10 * (i + 1))).saturating_duration_since(Instant::now()));
    }
    let burst = start.elapsed().as_secs_f64();
    // Rebuilds until the probe file is of the last save (a rebuild may take longer than the burst).
    let scene = dir.join("zdm2_rig.glb");
    let last_save = blake3::hash(&std::fs::read(&scene).unwrap()).to_hex().to_string();
    let of_last_save = || {
        let file: serde_json::Value = serde_json::from_slice(&std::fs::read(lpnn::output::default_path(&scene)).unwrap()).unwrap();
        file["scene"]["blake3"] == last_save.as_str()
    };
    let mut rebuilds = 0;
    while !of_last_save() {
        placed(Duration::from_secs(600)).expect("a rebuild after the burst");
        rebuilds += 1;
    }
    // Anything still queued would show within a debounce and a rebuild's start.
    while placed(Duration::from_secs(3)).is_some() {
        rebuilds += 1;
    }
    let _ = child.kill();
    let _ = child.wait();
    let daemon_file = std::fs::read_to_string(lpnn::output::default_path(&scene)).unwrap();
    let (_, _, fresh) = place(&scene, None, None);
    let fresh = String::from_utf8(fresh.to_json()).unwrap();
    let same = without_run(&daemon_file) == without_run(&fresh);
    println!("  burst: 200 saves in {burst:.2} s → {rebuilds} rebuild(s); final probe file equals a fresh placement of the last save: {same}");
    assert!(same, "the daemon's final output differs from a fresh placement of the final file");

    // A restart with every probe file up to date places nothing.
    let t = Instant::now();
    let mut child = Command::new(env!("CARGO_BIN_EXE_lpnnd")).args(["--watch", dir.to_str().unwrap(), "--events", "json", "--method", "all"]).stdout(Stdio::piped()).stderr(Stdio::null()).spawn().unwrap();
    let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
    let first: serde_json::Value = serde_json::from_str(&lines.next().unwrap().unwrap()).unwrap();
    let up = t.elapsed().as_secs_f64();
    let _ = child.kill();
    let rest: Vec<String> = lines.map_while(Result::ok).collect();
    let _ = child.wait();
    println!(
        "  daemon restart, probe files up to date: {} in {up:.2} s = {:.1} % of a full bake, {} scene(s) queued",
        first["event"],
        100.0 * up / full,
        rest.iter().filter(|l| l.contains("\"queued\"")).count()
    );
}

/// The same edits on a generated indoor level (rooms, doorways, closed rooms, its own lights),
/// for comparison with the open town: there walls bound what an edit can reach.
fn indoor() {
    let (index, level) = (0..64).map(|i| (i, lpnn::gen::level(11, i))).find(|(_, l)| l.rooms >= 6 && l.lights >= 3).expect("a level with rooms and lights");
    let dir = tempfile::tempdir().unwrap();
    let scene = dir.path().join("indoor.glb");
    std::fs::write(&scene, &level.glb).unwrap();
    std::fs::write(dir.path().join("indoor.lpnn.toml"), format!("{}\n[trace]\nrays = 256\nbounces = 2\n", level.sidecar)).unwrap();
    let (full, _, file) = place(&scene, None, None);
    println!("generated indoor level (seed 11, level {index}: {} rooms, {} lights), 0.5 m spacing, {} ELPs:", level.rooms, level.lights, file.elps.total);
    println!("  full bake, no cache            {full:>6.2} s [ms: {}]", stages(&file));
    let store = Store::open(&dir.path().join(".lpnn/cache.redb")).unwrap();
    let kept = Kept::deferring_store_writes();
    place(&scene, Some(&store), Some(&kept));
    let (json, bin) = split_glb(&level.glb);
    let (mut before, mut before_seconds) = bake(&scene);
    // Each edit on top of the ones before, as an artist makes them.
    let mut doc: serde_json::Value = serde_json::from_slice(&json).unwrap();
    let mut edit = |what: &str, change: &dyn Fn(&mut serde_json::Value)| {
        change(&mut doc);
        std::fs::write(&scene, lpnn::scene::export::glb(&doc, &bin)).unwrap();
        let result = place_then_write(&scene, Some(&store), Some(&kept));
        let (after, after_seconds) = bake(&scene);
        report_edit(what, full, &result, Some(changed(&before, &after)), Some([before_seconds, after_seconds]));
        (before, before_seconds) = (after, after_seconds);
    };
    edit("move the last box 0.3 m", &|doc| {
        let node = doc["nodes"].as_array_mut().unwrap().iter_mut().rfind(|n| n["name"].as_str().is_some_and(|n| n.starts_with("box"))).unwrap();
        node["translation"] = serde_json::json!([0.3, 0.0, 0.0]);
    });
    edit("recolour a material", &|doc| doc["materials"][0]["pbrMetallicRoughness"]["baseColorFactor"] = serde_json::json!([0.3, 0.6, 0.4, 1.0]));
    edit("move a light 0.5 m", &|doc| {
        let node = doc["nodes"].as_array_mut().unwrap().iter_mut().find(|n| n["extensions"]["KHR_lights_punctual"].is_object()).unwrap();
        let t = node["translation"].as_array().unwrap().iter().map(|c| c.as_f64().unwrap()).collect::<Vec<_>>();
        node["translation"] = serde_json::json!([t[0] + 0.5, t[1], t[2]]);
    });
}

/// Moves a point light of the zdm2 rig back and forth from a warm cache with the daemon's kept
/// records: the cost of re-lighting (for a profiler).
fn relight() {
    repeat_edit(&|k, rig| {
        let mut lamps = rig.lamps;
        lamps[0][0] += if k % 2 == 0 { 1.0 } else { 0.0 };
        (Rig { lamps, ..rig.clone() }, "move a point light", true)
    });
}

/// Moves the zdm2 rig's crate back and forth from a warm cache with the daemon's kept records:
/// the cost of a mesh edit (for a profiler).
fn move_crate() {
    repeat_edit(&|k, rig| (Rig { crate_x: rig.crate_x + if k % 2 == 0 { 1.0 } else { 0.0 }, ..rig.clone() }, "move the crate", true));
}

/// Recolours the ground of the zdm2 rig again and again from a warm cache: the cost of
/// shading from the kept records (the daemon's), then from the tapes alone (a one-shot
/// `place --cache`), no rays (for a profiler).
fn reshade() {
    repeat_edit(&|k, rig| {
        let edited = Rig { ground_colour: [0.5, 0.4, 0.1 * k as f32], ..rig.clone() };
        (edited, if k < 3 { "recolour the ground (kept)" } else { "recolour the ground (tapes)" }, k < 3)
    });
}

/// Six edits of the zdm2 rig from a warm cache, each `edit(k, base)`: the rig, what it is, and
/// whether the placement keeps what the daemon keeps in memory.
fn repeat_edit(edit: &dyn Fn(usize, &Rig) -> (Rig, &'static str, bool)) {
    let zdm2 = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/scenes/godot_zdm2/zdm2.glb");
    let Some(level) = zdm2_level(&zdm2) else { return };
    let work = tempfile::tempdir().unwrap();
    // Lit as the main bench's rig is.
    let rig = lit_rig(&level, work.path()).0;
    let scene = rig.write(&level, work.path());
    let store = Store::open(&work.path().join(".lpnn/cache.redb")).unwrap();
    let kept = Kept::deferring_store_writes();
    let (full, _, _) = place(&scene, Some(&store), Some(&kept));
    for k in 0..std::env::var("EDITS").map_or(6, |v| v.parse().unwrap()) {
        let (edited, what, keep) = edit(k, &rig);
        edited.write(&level, work.path());
        report_edit(what, full, &place_then_write(&scene, Some(&store), keep.then_some(&kept)), None, None);
    }
}

/// A GLB's JSON chunk and binary chunk.
fn split_glb(glb: &[u8]) -> (Vec<u8>, Vec<u8>) {
    let u32_at = |i: usize| u32::from_le_bytes(glb[i..i + 4].try_into().unwrap()) as usize;
    let json_len = u32_at(12);
    let json = glb[20..20 + json_len].to_vec();
    let bin_at = 20 + json_len;
    let bin = if glb.len() > bin_at { glb[bin_at + 8..bin_at + 8 + u32_at(bin_at)].to_vec() } else { Vec::new() };
    (json, bin)
}

