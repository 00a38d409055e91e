//! The cache's promise: a placement that reuses cached cells is byte-identical (outside `run`)
//! to a fresh one of the same scene, after any sequence of edits, while re-tracing only what an
//! edit can reach. Small generated rooms and few rays keep this fast.

use lpnn::cache::{CacheStats, Store};
use lpnn::config::{self, Config, Layer};
use lpnn::output::Run;
use lpnn::pipeline::{place_cached, place_reusing, Kept, Silent};
use lpnn::sampling::HashRng;
use lpnn::scene::export::{GltfBuilder, MaterialDesc};
use lpnn::select::Method;
use proptest::prelude::*;
use std::fmt::Write as _;
use std::path::Path;

/// An 8 × 3 × 8 m room with a partition and a roof open over one end, boxes in it, lights.
#[derive(Clone, Debug)]
struct World {
    boxes: Vec<([f32; 3], [f32; 3], usize)>,
    /// Albedo, emission, double-sided.
    colours: Vec<([f32; 3], [f32; 3], bool)>,
    lights: Vec<Lamp>,
    /// The sun's direction, if it shines.
    sun: Option<[f32; 3]>,
    sky: Option<([f32; 3], f32)>,
    rays: u32,
    bounces: u32,
    /// The file lists the boxes from this one on, then the rest (a re-export that reorders nodes).
    rotate: usize,
    /// A spot light at this position, pointing down (random edits leave it alone).
    spot: Option<[f32; 3]>,
}

#[derive(Clone, Debug)]
struct Lamp {
    position: [f32; 3],
    colour: [f32; 3],
    intensity: f32,
    range: Option<f32>,
}

impl World {
    fn new() -> World {
        let shell = vec![
            ([0.0, -0.3, 0.0], [8.0, 0.0, 8.0], 0),
            ([-0.3, 0.0, 0.0], [0.0, 3.0, 8.0], 0),
            ([8.0, 0.0, 0.0], [8.3, 3.0, 8.0], 0),
            ([0.0, 0.0, -0.3], [8.0, 3.0, 0.0], 1),
            ([0.0, 0.0, 8.0], [8.0, 3.0, 8.3], 1),
            ([0.0, 3.0, 0.0], [8.0, 3.3, 5.0], 0),
            ([4.0, 0.0, 0.0], [4.2, 3.0, 4.5], 1),
            ([1.0, 0.0, 1.0], [1.6, 0.8, 1.6], 2),
            ([6.0, 0.0, 6.0], [6.5, 1.2, 6.8], 2),
        ];
        World {
            boxes: shell,
            colours: vec![([0.7, 0.7, 0.7], [0.0; 3], false), ([0.5, 0.5, 0.5], [0.0; 3], false), ([0.8, 0.2, 0.1], [0.0; 3], false)],
            lights: vec![Lamp { position: [2.0, 2.5, 2.0], colour: [1.0, 0.9, 0.8], intensity: 20.0, range: Some(3.0) }],
            sun: Some([-0.3, -1.0, -0.4]),
            sky: Some(([0.4, 0.5, 0.8], 1.0)),
            rays: 16,
            bounces: 2,
            rotate: 0,
            spot: None,
        }
    }

    fn write(&self, path: &Path) {
        let mut b = GltfBuilder::new();
        let materials: Vec<usize> = self
            .colours
            .iter()
            .enumerate()
            .map(|(i, &(albedo, emissive, double_sided))| b.material(&MaterialDesc { emissive, double_sided, ..MaterialDesc::diffuse(&format!("m{i}"), albedo) }))
            .collect();
        let n = self.boxes.len();
        for k in 0..n {
            let i = (k + self.rotate) % n;
            let (min, max, m) = &self.boxes[i];
            b.add_box(&format!("box {i}"), *min, *max, Some(materials[*m]));
        }
        std::fs::write(path, b.to_glb()).unwrap();
    }

    fn config(&self) -> Config {
        let mut t = format!(
            "[volume]\nmin = [0.5, 0.5, 0.5]\nmax = [7.5, 2.5, 7.5]\n[grid]\nspacing = 1.0\n[trace]\nrays = {}\nbounces = {}\n\
             [validity]\nrays = 16\n[features]\nsamples = 4\n[cache]\ncell_elps = 2\n",
            self.rays, self.bounces
        );
        if let Some((c, i)) = self.sky {
            writeln!(t, "[sky]\ncolor = {c:?}\nintensity = {i}").unwrap();
        }
        if let Some(d) = self.sun {
            writeln!(t, "[[lights]]\ntype = \"directional\"\ndirection = {d:?}\nintensity = 3.0").unwrap();
        }
        if let Some(p) = self.spot {
            writeln!(t, "[[lights]]\ntype = \"spot\"\nposition = {p:?}\ndirection = [0.0, -1.0, 0.0]\nintensity = 15.0\nouter_cone = 0.8").unwrap();
        }
        for l in &self.lights {
            writeln!(t, "[[lights]]\ntype = \"point\"\nposition = {:?}\ncolor = {:?}\nintensity = {}", l.position, l.colour, l.intensity).unwrap();
            if let Some(r) = l.range {
                writeln!(t, "range = {r}").unwrap();
            }
        }
        config::merge([Layer { origin: "test".into(), table: t.parse().unwrap() }]).unwrap()
    }

    /// One random edit of the kinds an artist makes: every edit in the cache's table (move,
    /// add, remove meshes; light moves, colours, intensities, ranges, additions, removals;
    /// albedo, emission, sidedness and which material a mesh has; sky and sun), a re-export that
    /// reorders nodes, and the
    /// settings that change how deep paths go or how many there are.
    fn edit(&mut self, rng: &mut HashRng) {
        let mut f = |lo: f32, hi: f32| lo + (hi - lo) * rng.next_f32();
        let kind = (f(0.0, 17.0) as u32).min(16);
        let n_fixed = 7;
        let pick = |f: &mut dyn FnMut(f32, f32) -> f32, n: usize| (f(0.0, n as f32) as usize).min(n - 1);
        match kind {
            0 if self.boxes.len() > n_fixed => {
                let i = n_fixed + pick(&mut f, self.boxes.len() - n_fixed);
                let d = [f(-1.0, 1.0), 0.0, f(-1.0, 1.0)];
                let (min, max, _) = &mut self.boxes[i];
                for a in [0, 2] {
                    let shift = d[a].clamp(0.1 - min[a], 7.9 - max[a]);
                    min[a] += shift;
                    max[a] += shift;
                }
            }
            1 | 0 => {
                let (x, z, s, h) = (f(0.3, 7.0), f(0.3, 7.0), f(0.2, 0.7), f(0.2, 2.0));
                let m = pick(&mut f, self.colours.len());
                self.boxes.push(([x, 0.0, z], [x + s, h, z + s], m));
            }
            2 if self.boxes.len() > n_fixed => {
                self.boxes.remove(n_fixed);
            }
            2 | 3 => {
                let m = pick(&mut f, self.colours.len());
                self.colours[m].0 = [f(0.0, 0.9), f(0.1, 0.9), f(0.1, 0.9)];
            }
            4 => {
                let range = if f(0.0, 1.0) < 0.7 { Some(f(1.0, 4.0)) } else { None };
                self.lights.push(Lamp { position: [f(0.5, 7.5), f(0.5, 2.8), f(0.5, 7.5)], colour: [1.0, f(0.5, 1.0), 0.7], intensity: f(5.0, 30.0), range });
            }
            5..=8 if !self.lights.is_empty() => {
                let i = pick(&mut f, self.lights.len());
                match kind {
                    5 => self.lights[i].position[0] = f(0.5, 7.5),
                    6 => self.lights[i].colour = [f(0.2, 1.0), f(0.2, 1.0), f(0.2, 1.0)],
                    7 => {
                        self.lights.remove(i);
                    }
                    _ => {
                        self.lights[i].intensity = f(0.0, 30.0);
                        self.lights[i].range = self.lights[i].range.map(|_| f(1.0, 4.0));
                    }
                }
            }
            5..=8 => self.sun = if self.sun.is_some() { None } else { Some([-0.3, -1.0, -0.4]) },
            9 => self.sky = if self.sky.is_some() && f(0.0, 1.0) < 0.4 { None } else { Some(([f(0.1, 1.0), f(0.1, 1.0), f(0.1, 1.0)], f(0.5, 2.0))) },
            10 => self.sun = Some([f(-0.6, 0.6), -1.0, f(-0.6, 0.6)]),
            11 => {
                let m = pick(&mut f, self.colours.len());
                self.colours[m].1 = if f(0.0, 1.0) < 0.5 { [0.0; 3] } else { [f(0.0, 2.0), f(0.0, 2.0), 0.5] };
            }
            12 => {
                let m = pick(&mut f, self.colours.len());
                self.colours[m].2 = !self.colours[m].2;
            }
            13 => self.rotate = pick(&mut f, self.boxes.len()),
            14 => self.bounces = if self.bounces == 2 { 1 } else { 2 },
            15 => {
                let (i, m) = (pick(&mut f, self.boxes.len()), pick(&mut f, self.colours.len()));
                self.boxes[i].2 = m;
            }
            _ => self.rays = if self.rays == 16 { 12 } else { 16 },
        }
    }
}

/// A folder for the room, and where its scene and the daemon's store go in it.
fn room_files() -> (tempfile::TempDir, std::path::PathBuf, std::path::PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let (scene, store) = (dir.path().join("room.glb"), dir.path().join(".lpnn/cache.redb"));
    (dir, scene, store)
}

/// The probe file of a placement, without its `run` section.
fn without_run(mut file: lpnn::output::ProbeFile) -> Vec<u8> {
    file.run = Run::default();
    file.to_json()
}

/// Whether the cached placement equals a fresh one (the file outside `run`, and the features,
/// which a `--method all` file leaves out), and what the cache did.
fn place_both(scene: &Path, config: &Config, store: &Store) -> (bool, CacheStats) {
    place_both_on(scene, config, store, None, rayon::current_num_threads())
}

/// [`place_both`], the cached placement on `threads` threads, with what the daemon keeps in
/// memory between placements if `kept` is given.
fn place_both_on(scene: &Path, config: &Config, store: &Store, kept: Option<&Kept>, threads: usize) -> (bool, CacheStats) {
    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
    let cached = pool.install(|| place_reusing(scene, config, Method::All, &Silent, Some(store), kept)).unwrap();
    let stats = cached.cache.clone().expect("the cache was used");
    let fresh = place_cached(scene, config, Method::All, &Silent, None).unwrap();
    (cached.features() == fresh.features() && without_run(cached.file) == without_run(fresh.file), stats)
}

/// Writes `world`, places it with the store reopened, checks the result against a fresh
/// placement, and says what the cache did.
fn place_checked(world: &World, scene: &Path, store_path: &Path, kept: Option<&Kept>) -> CacheStats {
    world.write(scene);
    let store = Store::open(store_path).unwrap();
    let (same, stats) = place_both_on(scene, &world.config(), &store, kept, rayon::current_num_threads());
    assert!(same, "the cached placement differs from a fresh one");
    stats
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 40, ..ProptestConfig::default() })]

    /// On 1, 2 and 3 threads in turn; with what the daemon keeps in memory between
    /// placements for even seeds (its shading records: colour edits re-shade from them), the
    /// daemon restarted now and then (the records lost, the store kept), as a one-shot
    /// `place --cache` for odd ones.
    #[test]
    fn after_any_edits_the_cached_placement_equals_a_fresh_one(seed in any::<u64>(), n_edits in 3usize..9) {
        let (_dir, scene, store_path) = room_files();
        let mut kept = (seed % 2 == 0).then(Kept::default);
        let mut world = World::new();
        let mut rng = HashRng::new(glam::IVec3::ZERO, seed, 0);
        for step in 0..=n_edits {
            if step > 0 {
                world.edit(&mut rng);
                if kept.is_some() && rng.next_f32() < 0.25 {
                    kept = Some(Kept::default());
                }
            }
            world.write(&scene);
            // Reopened every step: what one run stored, the next one reads.
            let store = Store::open(&store_path).unwrap();
            let (same, _) = place_both_on(&scene, &world.config(), &store, kept.as_ref(), 1 + step % 3);
            prop_assert!(same, "step {step} differs, world {world:?}");
        }
    }
}

#[test]
fn edits_re_trace_only_the_cells_they_can_reach() {
    let (_dir, scene, store_path) = room_files();
    let mut world = World::new();
    // Two rooms sealed from each other by a full partition at x = 4, lit only by a short-range
    // lamp in the first: whatever happens there cannot reach the second room's cells.
    world.boxes[6] = ([4.0, 0.0, 0.0], [4.2, 3.0, 8.0], 1);
    (world.sun, world.sky) = (None, None);
    world.lights = vec![Lamp { position: [1.5, 2.0, 2.0], colour: [1.0; 3], intensity: 20.0, range: Some(2.0) }];
    let run = |world: &World| place_checked(world, &scene, &store_path, None);

    let first = run(&world);
    assert_eq!(first.cells_retraced, first.cells, "an empty store re-traces everything");
    let again = run(&world);
    assert_eq!((again.cells_retraced, again.cells_reused), (0, again.cells), "nothing changed, nothing re-traced (after a reopen)");
    assert!(first.rays > 0 && first.rays_traced == first.rays);
    assert_eq!((again.rays_traced, again.rays), (0, first.rays), "reused cells count the rays they were traced with");

    // A light far from every surface the lamp lights, out of reach of everything: nothing.
    world.lights.push(Lamp { position: [1.0, 1.0, 7.0], colour: [1.0; 3], intensity: 0.0, range: Some(0.5) });
    assert_eq!(run(&world).cells_retraced, 0, "a black light changes nothing");

    // Moving the lamp re-traces the cells whose paths reach surfaces it lights, before or after.
    world.lights[0].position = [1.5, 2.0, 3.0];
    let moved = run(&world);
    assert!(moved.cells_retraced > 0 && moved.cells_retraced < moved.cells, "{moved:?}");

    // A box moved in the first room re-traces the cells that see it, not the second room's.
    world.boxes[7].0[0] += 0.5;
    world.boxes[7].1[0] += 0.5;
    let local = run(&world);
    assert!(local.cells_retraced > 0 && local.cells_retraced < local.cells, "{local:?}");

    // A setting every ray depends on re-traces everything.
    world.rays = 12;
    let all = run(&world);
    assert_eq!(all.cells_retraced, all.cells);
}

#[test]
fn a_placement_with_every_cell_reused_builds_no_bvh_and_has_the_same_features() {
    let dir = tempfile::tempdir().unwrap();
    let scene = dir.path().join("room.glb");
    let world = World::new();
    world.write(&scene);
    let store = Store::open(&dir.path().join(".lpnn/cache.redb")).unwrap();
    // The suite's four normal-variance rays per ELP all meet the same kind of surface here.
    let config = Config { features: lpnn::config::FeaturesConfig { samples: 32, ..world.config().features }, ..world.config() };
    let place = |store: Option<&Store>| place_cached(&scene, &config, Method::All, &Silent, store).unwrap();
    let (first, second, fresh) = (place(Some(&store)), place(Some(&store)), place(None));
    assert!(first.file.run.timings_ms.contains_key("bvh"), "the first placement traced");
    assert_eq!(second.cache.as_ref().unwrap().cells_retraced, 0);
    assert!(!second.file.run.timings_ms.contains_key("bvh"), "{:?}", second.file.run.timings_ms);
    // Features are not in a `--method all` file, so compare them directly (normal variance comes
    // from the store now).
    assert!(fresh.features().iter().any(|f| f[25] > 0.0), "the room has ELPs near differently facing surfaces");
    assert!(second.features() == fresh.features(), "features from reused cells differ");
    assert!(without_run(second.file) == without_run(fresh.file));
}

#[test]
fn a_corrupt_store_is_rebuilt_and_still_gives_the_fresh_result() {
    let dir = tempfile::tempdir().unwrap();
    let scene = dir.path().join("room.glb");
    let store_path = dir.path().join("cache.redb");
    let world = World::new();
    world.write(&scene);
    std::fs::write(&store_path, vec![0xA5; 8192]).unwrap();
    let store = Store::open(&store_path).unwrap();
    assert!(store.rebuilt.is_some(), "the garbage file was noticed");
    let (same, stats) = place_both(&scene, &world.config(), &store);
    assert!(same);
    assert_eq!(stats.cells_retraced, stats.cells);
}

/// What each kind of edit may trace (the cache's table): colours, intensities, removals and the
/// sky nothing; a light move or a turned sun shadow rays only; a moved box a few of the rays.
#[test]
fn edits_trace_only_what_they_can_change() {
    edits_cost(None);
}

/// [`edits_trace_only_what_they_can_change`] through what the daemon keeps in memory: an edit
/// of what shading only weighs by (an albedo, a light's colour or intensity, the sky's colour, a
/// removed light) re-shades from the kept records and runs no ELP through transport; a moved,
/// turned or added light re-lights them, tracing shadow rays toward it only; one that changes
/// where paths go or stop (switching emission on, which the effects plan skipped; a moved box)
/// runs them again. Every result equals a fresh placement.
#[test]
fn colour_edits_re_shade_from_the_kept_records() {
    edits_cost(Some(&Kept::default()));
}

fn edits_cost(kept: Option<&Kept>) {
    let (_dir, scene, store_path) = room_files();
    let mut world = World::new();
    world.lights.push(Lamp { position: [6.0, 2.0, 6.0], colour: [1.0; 3], intensity: 10.0, range: None });
    world.rays = 64;
    let run = |world: &World| place_checked(world, &scene, &store_path, kept);
    let first = run(&world);
    assert_eq!(first.rays_traced, first.rays);
    let no_rays = |what: &str, world: &World, from_records: bool| {
        let s = run(world);
        assert_eq!(s.rays_traced, 0, "{what}: {s:?}");
        assert!(s.elps_reshaded > 0, "{what} re-shades: {s:?}");
        match kept.is_some() && from_records {
            true => assert_eq!(s.elps_replayed, 0, "{what} re-shades from the kept records: {s:?}"),
            false => assert!(s.elps_replayed > 0, "{what} runs transport again: {s:?}"),
        }
    };
    world.colours[2].0 = [0.1, 0.9, 0.2];
    no_rays("an albedo", &world, true);
    world.colours[0].1 = [0.5, 0.5, 0.5];
    no_rays("an emission switched on", &world, false);
    world.colours[0].1 = [0.2, 0.5, 0.5];
    no_rays("an emission", &world, true);
    world.lights[0].colour = [0.2, 0.4, 1.0];
    world.lights[1].intensity = 3.0;
    no_rays("a light's colour and another's intensity", &world, true);
    world.sky = Some(([1.0, 0.5, 0.2], 2.0));
    no_rays("the sky", &world, true);
    world.lights.remove(0);
    // The records match the remaining lights by placement, whatever their new numbers.
    no_rays("a removed light", &world, true);

    // The records evaluate the lights again; shadow rays go toward the moved one only.
    let shadows_only = |what: &str, s: &CacheStats| {
        assert!(s.rays_traced > 0 && s.rays_traced == s.shadow_rays_traced, "{what} traces shadow rays only: {s:?}");
        if kept.is_some() {
            assert_eq!(s.elps_replayed, 0, "{what} re-lights the kept records: {s:?}");
        }
    };
    world.lights[0].position = [5.0, 2.0, 6.5];
    shadows_only("a light move", &run(&world));
    world.sun = Some([0.2, -1.0, -0.3]);
    shadows_only("a turned sun", &run(&world));
    world.lights.push(Lamp { position: [2.0, 1.0, 6.0], colour: [1.0; 3], intensity: 5.0, range: Some(2.5) });
    shadows_only("an added light", &run(&world));

    world.boxes[7].0[0] += 0.3;
    world.boxes[7].1[0] += 0.3;
    let moved = run(&world);
    assert!(moved.segments_retraced > 0 && moved.segments_tested > 0, "{moved:?}");
    assert!(moved.rays_traced * 10 < moved.rays, "a small box moved traces a small share of the rays: {moved:?}");
    if kept.is_some() {
        // Paths that pass near the box but whose every segment misses it stand: no replay; of
        // an ELP some of whose paths meet it, only those run again.
        assert!(moved.elps_walked_clear > 0 && moved.elps_walked_clear < moved.elps_walked, "{moved:?}");
        assert!(moved.elps_retouched > 0 && moved.elps_retouched <= moved.elps_replayed, "{moved:?}");
    }
    world.rotate = 3;
    let reordered = run(&world);
    assert!(reordered.rays_traced * 10 < reordered.rays, "a re-export that reorders nodes is not a new level: {reordered:?}");
}

/// A box added over the room's open end, above everything inside: only rays that leave the
/// room (escapes toward the sky, shadow rays toward the sun) can meet it, no segment between
/// two points a record holds. The kept records' walk must still find those rays: with the sun,
/// and without it (escapes only).
#[test]
fn a_box_only_rays_to_the_sky_and_sun_meet_is_seen_through_the_kept_records() {
    for sun in [true, false] {
        let (_dir, scene, store_path) = room_files();
        let kept = Kept::default();
        let mut world = World::new();
        world.rays = 64;
        if !sun {
            world.sun = None;
        }
        place_checked(&world, &scene, &store_path, Some(&kept));
        world.boxes.push(([0.0, 4.5, 5.5], [8.0, 4.8, 9.5], 1));
        let s = place_checked(&world, &scene, &store_path, Some(&kept));
        assert!(s.elps_walked > 0 && s.elps_replayed > 0, "sun {sun}: {s:?}");
    }
}

/// A walked ELP whose record stands but for the paths that meet a moved box runs those paths
/// only, copying the rest from its record: unless the same save also changed where the copied
/// paths stop (a material turned black, another double-sided), moved a light (the record's
/// shadows are toward where it was) or the plan has a spot light (cone tests are not recorded
/// per path); then the whole ELP runs again. Each placement equals a fresh one.
#[test]
fn a_moved_box_re_traces_only_the_paths_that_meet_it() {
    let (_dir, scene, store_path) = room_files();
    let kept = Kept::default();
    let mut world = World::new();
    world.rays = 64;
    place_checked(&world, &scene, &store_path, Some(&kept));
    let shift = |world: &mut World, d: f32| {
        world.boxes[7].0[0] += d;
        world.boxes[7].1[0] += d;
    };
    shift(&mut world, 0.3);
    let moved = place_checked(&world, &scene, &store_path, Some(&kept));
    assert!(moved.elps_retouched > 0, "{moved:?}");

    shift(&mut world, -0.3);
    world.colours[1].0 = [0.0; 3];
    world.colours[2].2 = !world.colours[2].2;
    let stops_moved = place_checked(&world, &scene, &store_path, Some(&kept));
    assert!(stops_moved.elps_replayed > 0, "{stops_moved:?}");

    shift(&mut world, 0.3);
    world.lights[0].position[0] += 0.5;
    let light_moved = place_checked(&world, &scene, &store_path, Some(&kept));
    assert!(light_moved.elps_replayed > 0 && light_moved.elps_retouched == 0, "{light_moved:?}");

    shift(&mut world, -0.3);
    let retouched = place_checked(&world, &scene, &store_path, Some(&kept));
    assert!(retouched.elps_retouched > 0, "{retouched:?}");

    world.spot = Some([3.0, 2.8, 3.0]);
    place_checked(&world, &scene, &store_path, Some(&kept));
    shift(&mut world, 0.3);
    let with_spot = place_checked(&world, &scene, &store_path, Some(&kept));
    assert!(with_spot.elps_replayed > 0 && with_spot.elps_retouched == 0, "{with_spot:?}");
}

/// The daemon's bakes leave their store write until it has written the probe file
/// (`KeptPaths::flush`); a bake that finds one still pending makes it first, so it reads what the
/// last one computed.
/// Cancelled after `asks` of its cells have started (a newer save in the daemon).
struct CancelledAfter(std::sync::atomic::AtomicUsize);

impl lpnn::pipeline::Progress for CancelledAfter {
    fn start(&self, _: &'static str, _: u64) {}
    fn advance(&self, _: u64) {}
    fn finish(&self) {}
    fn cancelled(&self) -> bool {
        self.0.fetch_update(std::sync::atomic::Ordering::Relaxed, std::sync::atomic::Ordering::Relaxed, |n| n.checked_sub(1)).is_err()
    }
}

/// A level's first bake writes its cells as they are done: cancelled after a few, the store
/// holds those cells whole, and the next bake reuses them and traces only the others.
#[test]
fn a_first_bake_cancelled_keeps_the_cells_it_wrote() {
    let (_dir, scene, store_path) = room_files();
    let world = World::new();
    world.write(&scene);
    let store = Store::open(&store_path).unwrap();
    // One ask before the cells, then one a cell: four cells run.
    assert!(place_reusing(&scene, &world.config(), Method::All, &CancelledAfter(5.into()), Some(&store), None).is_err(), "cancelled");
    let written = store.heads(lpnn::cache::SceneKey::of(&scene)).unwrap().len();
    drop(store);
    let after = place_checked(&world, &scene, &store_path, None);
    assert!((4..after.cells).contains(&written), "{written} of {} cells stored", after.cells);
    assert_eq!(after.cells_reused, written, "{after:?}");
}

/// A bake cancelled between cells hands back the records of the cells it left: the placement
/// after it still re-shades every ELP from its record instead of running transport again.
#[test]
fn a_cancelled_bake_keeps_the_records_of_the_cells_it_left() {
    let (_dir, scene, store_path) = room_files();
    let mut world = World::new();
    let kept = Kept::default();
    place_checked(&world, &scene, &store_path, Some(&kept));
    for asks in [0, 3] {
        world.lights[0].colour = [0.3, 0.5 + 0.1 * asks as f32, 0.9];
        world.write(&scene);
        let store = Store::open(&store_path).unwrap();
        let cancel = CancelledAfter(asks.into());
        assert!(place_reusing(&scene, &world.config(), Method::All, &cancel, Some(&store), Some(&kept)).is_err(), "cancelled");
        drop(store);
        let after = place_checked(&world, &scene, &store_path, Some(&kept));
        assert!(after.elps_reshaded > 0 && after.elps_replayed == 0, "after a bake cancelled at cell {asks}: {after:?}");
    }
}

/// A level's first bake writes its cells to the store as they are done; an edit's write waits
/// for `flush`, or for the next bake, which makes it before it reads.
#[test]
fn a_deferred_store_write_is_made_by_flush_or_by_the_next_bake() {
    let (_dir, scene, store_path) = room_files();
    let kept = Kept::deferring_store_writes();
    let world = World::new();
    let heads = || Store::open(&store_path).unwrap().heads(lpnn::cache::SceneKey::of(&scene)).unwrap();
    place_checked(&world, &scene, &store_path, Some(&kept));
    let first = heads();
    assert!(!first.is_empty(), "the first bake streamed its cells");

    let recolour = |blue: f32| {
        let mut recoloured = world.clone();
        recoloured.colours[2].0 = [0.2, 0.6, blue];
        recoloured
    };
    place_checked(&recolour(0.9), &scene, &store_path, Some(&kept));
    assert_eq!(heads(), first, "the edit's write waits");
    kept.paths.flush(&Store::open(&store_path).unwrap(), &scene);
    let flushed = heads();
    assert_eq!(flushed.len(), first.len());
    assert_ne!(flushed, first, "flush wrote the re-shaded heads");

    place_checked(&recolour(0.5), &scene, &store_path, Some(&kept));
    // Not flushed: the next bake writes it before it reads, and finds every cell as stored.
    let again = place_checked(&recolour(0.5), &scene, &store_path, Some(&kept));
    assert_eq!((again.cells_reused, again.rays_traced), (again.cells, 0), "{again:?}");
    assert_ne!(heads(), flushed);
}

/// Re-lights leave an ELP's stored tape as it was, its shadows numbered as the lights were
/// then; when a later edit rewrites its cell's tape (another ELP of it ran again), the kept
/// tapes are renumbered for the current lights. The sequence a random run found.
#[test]
fn tapes_kept_through_light_edits_are_renumbered_when_their_cell_is_rewritten() {
    let (_dir, scene, store_path) = room_files();
    let kept = Kept::default();
    let mut world = World::new();
    place_checked(&world, &scene, &store_path, Some(&kept));
    world.lights[0].position[0] = 4.46;
    place_checked(&world, &scene, &store_path, Some(&kept));
    world.lights.push(Lamp { position: [6.48, 1.65, 3.29], colour: [1.0; 3], intensity: 20.0, range: Some(3.0) });
    place_checked(&world, &scene, &store_path, Some(&kept));
    world.sky = None;
    place_checked(&world, &scene, &store_path, Some(&kept));
    world.lights.pop();
    place_checked(&world, &scene, &store_path, Some(&kept));
    world.colours[0].2 = true;
    let s = place_checked(&world, &scene, &store_path, Some(&kept));
    assert!(s.elps_replayed > 0, "{s:?}");
}

/// Places the sunless room with the daemon's records after each of `edits`, then, the records
/// gone (a restart), after `restore`: each checked against a fresh placement.
fn placed_then_restarted(edits: &[&dyn Fn(&mut World)], restore: &dyn Fn(&mut World)) {
    let (_dir, scene, store_path) = room_files();
    let kept = Kept::default();
    let mut world = World { sun: None, ..World::new() };
    place_checked(&world, &scene, &store_path, Some(&kept));
    for edit in edits {
        edit(&mut world);
        place_checked(&world, &scene, &store_path, Some(&kept));
    }
    restore(&mut world);
    place_checked(&world, &scene, &store_path, None);
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 16, ..ProptestConfig::default() })]

    /// A re-light (the light moved, its range perhaps shrunk), a box put anywhere, then a restart
    /// with the light as it was: whatever a re-light left on the tapes was checked by the box's
    /// walk or written again.
    #[test]
    fn a_restart_after_a_re_light_and_a_mesh_edit_equals_a_fresh_placement(
        x in 0.5f32..7.5, range in prop::option::of(0.5f32..2.5),
        corner in prop::array::uniform3(0.2f32..6.8), size in prop::array::uniform3(0.05f32..1.0),
    ) {
        let relight = move |w: &mut World| {
            w.lights[0].position[0] = x;
            w.lights[0].range = range.or(w.lights[0].range);
        };
        let max = [corner[0] + size[0], (corner[1] + size[1]).min(2.9), corner[2] + size[2]];
        let put_box = move |w: &mut World| w.boxes.push((corner, max, 1));
        let before = World::new().lights[0].clone();
        placed_then_restarted(&[&relight, &put_box], &|w| w.lights[0] = before.clone());
    }
}

/// A re-light leaves the stored tapes' shadows toward where the light was. A box then put in the
/// way of those rays, but of no path nor of any ray toward the lights as they are, must not
/// leave them standing: once the records are gone (a restart) and the light is back, a replay
/// would read them.
#[test]
fn a_tape_s_shadows_toward_a_light_that_moved_away_are_not_kept_past_a_change_in_their_way() {
    // A thin plate under where the light was: in the way of the floor's rays toward it.
    let plate = |w: &mut World| w.boxes.push(([1.5, 2.2, 1.5], [2.5, 2.25, 2.5], 1));
    placed_then_restarted(&[&|w| w.lights[0].position[0] = 6.5, &plate], &|w| w.lights[0].position[0] = 2.0);
}

/// The same for a light whose range shrank: its shadow rays from the points it no longer
/// reaches stay on the tapes, also where another edit rewrote their cell's tape (a box moved)
/// but kept theirs, and must not stand past a change in their way.
#[test]
fn a_tape_s_shadows_past_a_light_s_shrunken_range_are_not_kept_past_a_change_in_their_way() {
    let moved_box = |w: &mut World| {
        w.boxes[8].0[0] -= 0.3;
        w.boxes[8].1[0] -= 0.3;
    };
    // A plate between the light and the floor under it, out of the light's reach now.
    let plate = |w: &mut World| w.boxes.push(([1.5, 0.6, 1.5], [2.5, 0.65, 2.5], 1));
    placed_then_restarted(&[&|w| w.lights[0].range = Some(1.0), &moved_box, &plate], &|w| w.lights[0].range = Some(3.0));
}

/// A light's range or cone changed but not where it is: its shadow rays go where they went, so
/// a re-light traces only those toward the points it newly reaches, as a replay of the tapes
/// does (both in lockstep on the same edits).
#[test]
fn a_widened_range_traces_only_toward_the_points_it_newly_reaches() {
    let (with, without) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let kept = Kept::default();
    let mut world = World::new();
    let run = |world: &World| {
        let traced: Vec<CacheStats> = [(&with, Some(&kept)), (&without, None)]
            .into_iter()
            .map(|(dir, kept)| place_checked(world, &dir.path().join("room.glb"), &dir.path().join(".lpnn/cache.redb"), kept))
            .collect();
        (traced[0].clone(), traced[1].clone())
    };
    run(&world);
    world.lights[0].range = Some(4.5);
    let (relit, replayed) = run(&world);
    assert!(relit.shadow_rays_traced > 0 && relit.elps_replayed == 0, "{relit:?}");
    // The same rays are cast; a re-light answers some by the triangle that blocked one nearby.
    assert_eq!(relit.shadow_rays_traced + relit.shadow_rays_hinted, replayed.shadow_rays_traced, "{relit:?}\n{replayed:?}");
}

/// `cache.kept_records_mb` bounds the records a level keeps: with 0 the daemon keeps none, and a
/// recolour runs the ELPs it reaches through transport again, as a one-shot placement does.
#[test]
fn records_past_their_budget_are_not_kept() {
    let dir = tempfile::tempdir().unwrap();
    let scene = dir.path().join("room.glb");
    let store = Store::open(&dir.path().join(".lpnn/cache.redb")).unwrap();
    let kept = Kept::default();
    let mut world = World::new();
    let config = |world: &World| Config { cache: lpnn::config::CacheConfig { kept_records_mb: 0, ..world.config().cache }, ..world.config() };
    world.write(&scene);
    assert!(place_both_on(&scene, &config(&world), &store, Some(&kept), 2).0);
    assert_eq!(kept.paths.heap_bytes(), 0);
    world.colours[2].0 = [0.1, 0.9, 0.2];
    world.write(&scene);
    let (same, s) = place_both_on(&scene, &config(&world), &store, Some(&kept), 2);
    assert!(same && s.elps_reshaded > 0 && s.elps_replayed == s.elps_reshaded, "{s:?}");
}

/// Damage to the store never gives a wrong placement nor a panic: bytes flipped at offsets
/// across a real store (its header and its pages) and truncations; each damaged copy is opened
/// and placed with, and the result compared with a fresh placement.
#[test]
fn a_damaged_store_never_gives_a_wrong_placement() {
    let dir = tempfile::tempdir().unwrap();
    let scene = dir.path().join("room.glb");
    let world = World::new();
    world.write(&scene);
    let good = dir.path().join("good.redb");
    {
        let store = Store::open(&good).unwrap();
        place_cached(&scene, &world.config(), Method::All, &Silent, Some(&store)).unwrap();
    }
    let bytes = std::fs::read(&good).unwrap();
    let fresh = without_run(place_cached(&scene, &world.config(), Method::All, &Silent, None).unwrap().file);
    let header = (0..8192).step_by(512);
    let pages = (0..48).map(|k| 8192 + k * (bytes.len() - 8192) / 48);
    let mut damaged: Vec<(String, Vec<u8>)> = header.chain(pages).map(|at| {
        let mut b = bytes.clone();
        b[at] ^= 0x5a;
        (format!("byte {at} flipped"), b)
    }).collect();
    for cut in [0, 4096, bytes.len() / 2, bytes.len() - 1] {
        damaged.push((format!("cut at {cut}"), bytes[..cut].to_vec()));
    }
    let (mut tries, mut wrong, mut unopened) = (0, Vec::new(), 0);
    for (what, b) in &damaged {
        let path = dir.path().join("damaged.redb");
        std::fs::write(&path, b).unwrap();
        tries += 1;
        match Store::open(&path) {
            Ok(store) => {
                let placed = place_cached(&scene, &world.config(), Method::All, &Silent, Some(&store)).unwrap();
                if without_run(placed.file) != fresh {
                    wrong.push(what.clone());
                }
            }
            Err(_) => unopened += 1,
        }
        std::fs::remove_file(&path).ok();
    }
    println!("damaged stores: {tries} tries, {} wrong placements, {unopened} refused at open (placed without the cache)", wrong.len());
    assert!(wrong.is_empty(), "{wrong:?}");
    assert!(unopened < tries, "most damaged stores open (rebuilt or partly usable)");
}

/// The daemon keeps the objective greedy decimates against while the scene's files and every
/// setting it reads are the same: a new budget traces no evaluation point; another point count,
/// a light's colour or a moved box makes it again. Each placement equals a fresh one.
#[test]
fn a_new_budget_reuses_the_kept_objective() {
    let (_dir, scene, _) = room_files();
    let kept = Kept::default();
    let mut world = World::new();
    world.rays = 32;
    world.sky = Some(([0.3, 0.4, 0.6], 1.0));
    let settings = |world: &World, points: u32| {
        world.write(&scene);
        let mut config = world.config();
        config.eval.points = points;
        config.eval.reference_rays = 32;
        config
    };
    let greedy = |budget| Method::Greedy { stop: lpnn::select::Stop::at_budget(budget) };
    // How the placement came by its objective, after checking it against a fresh placement.
    #[derive(Debug, PartialEq)]
    enum Objective {
        Kept,
        Reshaded,
        Traced,
    }
    let made = |config: &Config, budget: usize| {
        let reshaded = kept.objectives_reshaded();
        let placement = place_reusing(&scene, config, greedy(budget), &Silent, None, Some(&kept)).unwrap();
        let fresh = place_reusing(&scene, config, greedy(budget), &Silent, None, None).unwrap();
        assert!(fresh.file.run.timings_ms.contains_key("eval_points"));
        let made = placement.file.run.timings_ms.contains_key("eval_points");
        assert!(without_run(placement.file) == without_run(fresh.file), "budget {budget}: the placement differs from a fresh one");
        match (made, kept.objectives_reshaded() > reshaded) {
            (false, _) => Objective::Kept,
            (true, true) => Objective::Reshaded,
            (true, false) => Objective::Traced,
        }
    };
    let config = settings(&world, 100);
    assert_eq!(made(&config, 20), Objective::Traced);
    assert_eq!(made(&config, 12), Objective::Kept, "a new budget");
    assert_eq!(made(&settings(&world, 90), 12), Objective::Traced, "another point count");
    world.lights[0].colour = [0.2, 0.9, 0.4];
    assert_eq!(made(&settings(&world, 90), 12), Objective::Reshaded, "a light's colour");
    assert_eq!(made(&settings(&world, 90), 30), Objective::Kept);
    world.lights[0].position[0] += 0.7;
    assert_eq!(made(&settings(&world, 90), 30), Objective::Reshaded, "a moved light");
    world.colours[1].0 = [0.2, 0.6, 0.3];
    world.sky = Some(([0.6, 0.4, 0.3], 2.0));
    assert_eq!(made(&settings(&world, 90), 30), Objective::Reshaded, "a recolour and the sky");
    world.colours[2].0 = [0.0; 3];
    assert_eq!(made(&settings(&world, 90), 30), Objective::Traced, "a material turned black (paths stop there)");
    world.boxes[7].0[0] += 0.3;
    world.boxes[7].1[0] += 0.3;
    assert_eq!(made(&settings(&world, 90), 30), Objective::Traced, "a moved box");
}
