//! Ray-tracing throughput on real scenes from `../shared/scenes`: BVH build time, and closest-hit
//! and occlusion rates on 2 threads for 2M rays of each generated kind (fixed seed), and the
//! bake's own (builds best of ten, batches best of three):
//! - random: origins uniform in the scene's bounding box, directions uniform on the sphere;
//! - probe: 2000 origins with 1000 random directions each, a probe's rays next to each other;
//! - probe, sorted: the same with each probe's directions sorted along a space-filling curve,
//!   as a bake can generate them;
//! - shadow: 16 lights with 125k rays each to surface points (hits of the random rays);
//! - bake: the bake's own queries, in the order it asks them, recorded from the light transport
//!   of up to 4000 ELPs spread over a lattice of about 60 spacings across the scene, with a sun
//!   and a sky, 128 rays and 1 bounce: its closest-hit queries (validity, primary and bounce rays)
//!   for the closest column, its shadow rays for the occlusion one.
//!
//! Prints a table; never asserts on time. Scenes that are absent are skipped with a message.
//! Positions are in scene units (`unit_scale` 1), as in the Embree reference measurements.
//! Rates are given by wall-clock time and, in parentheses, by CPU time spread over the threads:
//! on a shared machine the second is the steadier one.
//!
//! `cargo bench --bench trace [-- NAME...]` runs the named scenes only; `-- presets [NAME...]`
//! builds each with every obvhs preset instead and traces the same rays with each.
//! `--features embree-bench` adds Embree 3 (`rtcIntersect1`/`rtcOccluded1`) on the same rays,
//! each batch traced by both in turn, and a line of ratios; it needs `libembree-dev` (Debian)
//! and is never built by CI.

#[path = "util/cpu.rs"]
mod cpu;

#[path = "../tests/util/rng.rs"]
mod rng;

use cpu::cpu_seconds;
use glam::Vec3;
use lpnn::config::{self, Layer};
use lpnn::grid::Grid;
use lpnn::scene::Scene;
use lpnn::transport::plan::EffectsPlan;
use lpnn::transport::{self, Occlusion, Oracle, Paths, Query, ShadowFrom, SurfaceHit, Traced, Transport};
use lpnn::trace::{BuildPreset, Ray, Tracer};
use rayon::prelude::*;
use rng::Rng;
use std::path::Path;
use std::time::Instant;

const SCENES: [(&str, &str); 4] = [
    ("zdm2", "godot_zdm2/zdm2.glb"),
    ("pandora", "sauerbraten_pandora/pandora.glb"),
    ("tokyo", "littlest_tokyo/LittlestTokyo_untextured.glb"),
    ("room", "godot_room/room.glb"),
];
const N_RAYS: usize = 2_000_000;
const RAYS_PER_PROBE: usize = 1000;
const N_LIGHTS: usize = 16;
const THREADS: usize = 2;
const REPEATS: usize = 3;
const BUILD_REPEATS: usize = 10;
const COLUMNS: [&str; 5] = ["random", "probe", "probe, sorted", "shadow", "bake"];
const BAKE_ELPS: usize = 4000;

fn main() {
    let presets = std::env::args().any(|a| a == "presets");
    let filter: Vec<String> = std::env::args().skip(1).filter(|a| !a.starts_with('-') && a != "presets").collect();
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/scenes");
    let pool = rayon::ThreadPoolBuilder::new().num_threads(THREADS).build().unwrap();
    println!("host: {}", cpu::host());
    println!(
        "{THREADS} threads, {N_RAYS} rays per batch, best of {REPEATS} (builds of {BUILD_REPEATS}, taking turns with Embree's). Mrays/s closest / occlusion, \
         by wall-clock time (by CPU time / {THREADS})"
    );
    print!("{:<8} {:>8} {:>9}", "scene", "tris", "build ms");
    COLUMNS.iter().for_each(|c| print!(" {c:>27}"));
    println!();
    for (name, file) in SCENES {
        if !filter.is_empty() && !filter.iter().any(|f| name.contains(f.as_str())) {
            continue;
        }
        let path = root.join(file);
        if !path.exists() {
            eprintln!("SKIP: {} is absent", path.display());
            continue;
        }
        let scene = lpnn::scene::gltf::load(&path, 1.0).unwrap();
        pool.install(|| if presets { bench_presets(name, &scene) } else { bench_scene(name, &scene) });
    }
}

fn bench_scene(name: &str, scene: &Scene) {
    let tris = &scene.triangles;
    // Builds are short and the host noisy: more of them than of the batches, taking turns
    // with Embree's so that both see the host as it is then.
    let (mut build_s, mut tracer) = (f64::INFINITY, None);
    #[cfg(feature = "embree-bench")]
    let (mut embree_build_s, mut embree) = (f64::INFINITY, None);
    for _ in 0..BUILD_REPEATS {
        let (s, built) = timed(|| Tracer::build(tris));
        (build_s, tracer) = (build_s.min(s), Some(built));
        #[cfg(feature = "embree-bench")]
        {
            let (s, built) = timed(|| embree::Scene::new(tris));
            (embree_build_s, embree) = (embree_build_s.min(s), Some(built));
        }
    }
    let tracer = tracer.expect("built at least once");
    #[cfg(feature = "embree-bench")]
    let embree = embree.expect("built at least once");
    let batches = batches(&tracer, scene);
    // Each batch timed with both tracers in turn, so that both see the host as it is then.
    let mut ours = Vec::new();
    #[cfg(feature = "embree-bench")]
    let mut theirs = Vec::new();
    for batch in &batches {
        let (closest, occluded) = (&batch.closest, batch.occluded());
        ours.push([rate(closest, &|r| drop(tracer.closest_hits(r))), rate(occluded, &|r| drop(tracer.occluded_batch(r)))]);
        #[cfg(feature = "embree-bench")]
        theirs.push([rate(closest, &|r| drop(embree.closest_hits(r))), rate(occluded, &|r| drop(embree.occluded_batch(r)))]);
    }
    let line = |rates: &[[Rate; 2]]| rates.iter().map(|[c, o]| format!(" {c} / {o}")).collect::<String>();
    println!("{name:<8} {:>8} {:>9.1}{}", tris.len(), build_s * 1e3, line(&ours));

    #[cfg(feature = "embree-bench")]
    {
        println!("{:<8} {:>8} {:>9.1}{}", "  embree", "", embree_build_s * 1e3, line(&theirs));
        let ratio = |a: &Rate, b: &Rate| a.cpu / b.cpu;
        let ratios: String = ours.iter().zip(&theirs).map(|([c, o], [ec, eo])| format!(" {:>11.2} / {:<13.2}", ratio(c, ec), ratio(o, eo))).collect();
        println!("{:<8} {:>8} {:>8.1}×{ratios}", "  ratio", "", build_s / embree_build_s);
        let ours = tracer.closest_hits(&batches[0].closest);
        let theirs = embree.closest_hits(&batches[0].closest);
        let same = ours.iter().zip(&theirs).filter(|(a, b)| a.map(|h| h.triangle) == **b).count();
        println!("  (ratio: lpnnd / Embree by CPU-time rate, build time Embree's multiple; same triangle as ours on random rays: {:.3} %)", same as f64 / ours.len() as f64 * 100.0);
    }
}

/// Every obvhs build preset on the same rays: build time against trace speed (the shipped
/// tracer's preset last).
fn bench_presets(name: &str, scene: &Scene) {
    let tris = &scene.triangles;
    let batches = batches(&Tracer::build(tris), scene);
    for preset in BuildPreset::ALL {
        let (build_s, tracer) = best_of(|| Tracer::build_as(tris, preset));
        print!("{:<8} {:>8} {:>9.1}", format!("{name} {preset:?}"), tris.len(), build_s * 1e3);
        for batch in &batches {
            let closest = rate(&batch.closest, &|r| drop(tracer.closest_hits(r)));
            let occluded = rate(batch.occluded(), &|r| drop(tracer.occluded_batch(r)));
            print!(" {closest} / {occluded}");
        }
        println!();
    }
}

/// One column's rays: traced for closest hits, and for occlusion too unless it has rays of its
/// own for that.
struct Batch {
    closest: Vec<Ray>,
    occluded: Option<Vec<Ray>>,
}

impl Batch {
    fn occluded(&self) -> &[Ray] {
        self.occluded.as_deref().unwrap_or(&self.closest)
    }
}

/// The ray batches of [`COLUMNS`].
fn batches(tracer: &Tracer, scene: &Scene) -> [Batch; 5] {
    let tris = &scene.triangles;
    let (lo, hi) = tris
        .iter()
        .flat_map(|t| t.v)
        .fold((Vec3::INFINITY, Vec3::NEG_INFINITY), |(lo, hi), p| (lo.min(p), hi.max(p)));
    let mut rng = Rng(0x5eed_0000 ^ tris.len() as u64);
    let random: Vec<Ray> = (0..N_RAYS).map(|_| Ray::new(rng.in_box(lo, hi), rng.on_sphere())).collect();
    let probe: Vec<Ray> = (0..N_RAYS / RAYS_PER_PROBE)
        .flat_map(|_| {
            let o = rng.in_box(lo, hi);
            (0..RAYS_PER_PROBE).map(|_| Ray::new(o, rng.on_sphere())).collect::<Vec<_>>()
        })
        .collect();
    let mut sorted = probe.clone();
    sorted.par_chunks_mut(RAYS_PER_PROBE).for_each(|p| p.sort_by_key(|r| direction_key(r.dir)));
    let surface: Vec<Vec3> =
        random.iter().zip(tracer.closest_hits(&random)).filter_map(|(r, h)| h.map(|h| r.at(h.t))).collect();
    let shadow: Vec<Ray> = (0..N_LIGHTS)
        .flat_map(|_| {
            let light = rng.in_box(lo, hi);
            let surface = &surface;
            (0..N_RAYS / N_LIGHTS)
                .filter_map(move |i| Ray::segment(light, surface[(i * 7919) % surface.len()], 1e-4))
        })
        .collect();
    let [closest, occluded] = bake_rays(tracer, scene);
    let shared = |rays| Batch { closest: rays, occluded: None };
    [shared(random), shared(probe), shared(sorted), shared(shadow), Batch { closest, occluded: Some(occluded) }]
}

/// The bake's closest-hit and shadow queries, each in the order the light transport asks them
/// (see the module doc).
fn bake_rays(tracer: &Tracer, scene: &Scene) -> [Vec<Ray>; 2] {
    let size = scene.bounds.max - scene.bounds.min;
    let rig = format!(
        "[grid]\nspacing = {}\n[trace]\nrays = 128\nbounces = 1\n[sky]\ncolor = [0.5, 0.65, 0.9]\nintensity = 1.0\n\
         [[lights]]\ntype = \"directional\"\nname = \"sun\"\ndirection = [-0.4, -0.8, -0.3]\nintensity = 20.0\n",
        size.max_element() / 60.0
    );
    let config = config::merge([Layer { origin: "bench rig".into(), table: rig.parse().unwrap() }]).unwrap();
    let mut lit = scene.clone();
    lit.add_config_lights(&config.lights);
    let scene = &lit;
    let grid = Grid::for_scene(scene, &config).unwrap();
    let plan = EffectsPlan::new(scene, &config, transport::reach(scene, &grid));
    let transport = Transport::new(scene, &config, &plan);
    let step = grid.elps.len().div_ceil(BAKE_ELPS);
    let mut recorder = Recorder { traced: Traced::new(tracer, &config), closest: Vec::new(), occluded: Vec::new() };
    let mut paths = Paths::default();
    for elp in grid.elps.iter().step_by(step) {
        transport.elp(elp, &mut recorder, &mut paths);
    }
    [recorder.closest, recorder.occluded]
}

/// Answers the transport's queries with the tracer and keeps their rays.
struct Recorder<'a> {
    traced: Traced<'a>,
    closest: Vec<Ray>,
    occluded: Vec<Ray>,
}

impl Oracle for Recorder<'_> {
    fn closest(&mut self, ray: &Ray, query: Query) -> Option<SurfaceHit> {
        self.closest.push(*ray);
        self.traced.closest(ray, query)
    }

    fn occluded(&mut self, ray: &Ray, from: ShadowFrom, light: usize) -> Occlusion {
        self.occluded.push(*ray);
        self.traced.occluded(ray, from, light)
    }
}

/// Position along a Morton curve over the octahedral map of the sphere: nearby directions get
/// nearby keys.
fn direction_key(d: Vec3) -> u32 {
    let p = d / d.abs().element_sum();
    let (x, y) = if p.z >= 0.0 {
        (p.x, p.y)
    } else {
        ((1.0 - p.y.abs()) * p.x.signum(), (1.0 - p.x.abs()) * p.y.signum())
    };
    let q = |c: f32| ((c * 0.5 + 0.5) * 255.99) as u32;
    let (qx, qy) = (q(x), q(y));
    (0..8).fold(0, |m, b| m | ((qx >> b) & 1) << (2 * b + 1) | ((qy >> b) & 1) << (2 * b))
}

/// Mrays/s by wall-clock time and by CPU time over the threads, best of [`REPEATS`] each.
struct Rate {
    wall: f64,
    cpu: f64,
}

impl std::fmt::Display for Rate {
    fn fmt(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        write!(f, "{:5.2} ({:5.2})", self.wall, self.cpu)
    }
}

fn rate(rays: &[Ray], f: &dyn Fn(&[Ray])) -> Rate {
    let (mut wall, mut cpu) = (f64::INFINITY, f64::INFINITY);
    for _ in 0..REPEATS {
        let (start, cpu0) = (Instant::now(), cpu_seconds());
        f(rays);
        wall = wall.min(start.elapsed().as_secs_f64());
        cpu = cpu.min(cpu_seconds() - cpu0);
    }
    let m = rays.len() as f64 / 1e6;
    Rate { wall: m / wall, cpu: m / (cpu / THREADS as f64) }
}

fn best_of<T>(mut f: impl FnMut() -> T) -> (f64, T) {
    let mut best = f64::INFINITY;
    let mut out = None;
    for _ in 0..REPEATS {
        let (s, o) = timed(&mut f);
        best = best.min(s);
        out = Some(o);
    }
    (best, out.expect("REPEATS is not zero"))
}

fn timed<T>(f: impl FnOnce() -> T) -> (f64, T) {
    let start = Instant::now();
    let out = f();
    (start.elapsed().as_secs_f64(), out)
}

/// Embree 3 through a minimal FFI, the same queries as `Tracer`.
#[cfg(feature = "embree-bench")]
mod embree {
    use super::*;
    use lpnn::scene::Triangle;
    use std::ffi::c_void;

    #[repr(C, align(16))]
    struct RTCRay {
        org: [f32; 3],
        tnear: f32,
        dir: [f32; 3],
        time: f32,
        tfar: f32,
        mask: u32,
        id: u32,
        flags: u32,
    }

    #[repr(C, align(16))]
    struct RTCHit {
        ng: [f32; 3],
        u: f32,
        v: f32,
        prim_id: u32,
        geom_id: u32,
        inst_id: [u32; 1],
    }

    #[repr(C, align(16))]
    struct RTCRayHit {
        ray: RTCRay,
        hit: RTCHit,
    }

    /// `RTCIntersectContext` for RTC_MAX_INSTANCE_LEVEL_COUNT = 1, RTC_MIN_WIDTH = 0.
    #[repr(C)]
    struct Context {
        flags: u32,
        filter: *const c_void,
        inst_id: [u32; 1],
    }

    const INVALID_ID: u32 = u32::MAX;

    #[link(name = "embree3")]
    extern "C" {
        fn rtcNewDevice(config: *const u8) -> *mut c_void;
        fn rtcNewScene(device: *mut c_void) -> *mut c_void;
        fn rtcNewGeometry(device: *mut c_void, ty: u32) -> *mut c_void;
        fn rtcSetNewGeometryBuffer(
            geom: *mut c_void,
            ty: u32,
            slot: u32,
            format: u32,
            stride: usize,
            count: usize,
        ) -> *mut c_void;
        fn rtcCommitGeometry(geom: *mut c_void);
        fn rtcAttachGeometry(scene: *mut c_void, geom: *mut c_void) -> u32;
        fn rtcReleaseGeometry(geom: *mut c_void);
        fn rtcCommitScene(scene: *mut c_void);
        fn rtcReleaseScene(scene: *mut c_void);
        fn rtcIntersect1(scene: *mut c_void, ctx: *mut Context, rayhit: *mut RTCRayHit);
        fn rtcOccluded1(scene: *mut c_void, ctx: *mut Context, ray: *mut RTCRay);

        fn rtcReleaseDevice(device: *mut c_void);
    }

    pub struct Scene {
        device: *mut c_void,
        scene: *mut c_void,
    }
    // Embree scenes are safe to query from many threads once committed.
    unsafe impl Sync for Scene {}

    impl Scene {
        pub fn new(tris: &[Triangle]) -> Scene {
            unsafe {
                let device = rtcNewDevice(format!("threads={THREADS}\0").as_ptr());
                let scene = rtcNewScene(device);
                let geom = rtcNewGeometry(device, 0); // RTC_GEOMETRY_TYPE_TRIANGLE
                let n = tris.len();
                // RTC_BUFFER_TYPE_VERTEX, RTC_FORMAT_FLOAT3; RTC_BUFFER_TYPE_INDEX, RTC_FORMAT_UINT3
                let vb = rtcSetNewGeometryBuffer(geom, 1, 0, 0x9003, 12, 3 * n) as *mut [f32; 3];
                let ib = rtcSetNewGeometryBuffer(geom, 0, 0, 0x5003, 12, n) as *mut [u32; 3];
                for (i, t) in tris.iter().enumerate() {
                    for k in 0..3 {
                        *vb.add(3 * i + k) = t.v[k].to_array();
                    }
                    let i = i as u32 * 3;
                    *ib.add(i as usize / 3) = [i, i + 1, i + 2];
                }
                rtcCommitGeometry(geom);
                rtcAttachGeometry(scene, geom);
                rtcReleaseGeometry(geom);
                rtcCommitScene(scene);
                Scene { device, scene }
            }
        }

        fn ray(r: &Ray) -> RTCRay {
            RTCRay {
                org: r.origin.to_array(),
                tnear: r.tmin,
                dir: r.dir.to_array(),
                time: 0.0,
                tfar: r.tmax,
                mask: u32::MAX,
                id: 0,
                flags: 0,
            }
        }

        fn context() -> Context {
            Context { flags: 0, filter: std::ptr::null(), inst_id: [INVALID_ID] }
        }

        pub fn closest_hits(&self, rays: &[Ray]) -> Vec<Option<u32>> {
            rays.par_iter()
                .with_min_len(256)
                .map(|r| unsafe {
                    let mut rh = RTCRayHit {
                        ray: Self::ray(r),
                        hit: RTCHit {
                            ng: [0.0; 3],
                            u: 0.0,
                            v: 0.0,
                            prim_id: INVALID_ID,
                            geom_id: INVALID_ID,
                            inst_id: [INVALID_ID],
                        },
                    };
                    rtcIntersect1(self.scene, &mut Self::context(), &mut rh);
                    (rh.hit.geom_id != INVALID_ID).then_some(rh.hit.prim_id)
                })
                .collect()
        }

        pub fn occluded_batch(&self, rays: &[Ray]) -> Vec<bool> {
            rays.par_iter()
                .with_min_len(256)
                .map(|r| unsafe {
                    let mut ray = Self::ray(r);
                    rtcOccluded1(self.scene, &mut Self::context(), &mut ray);
                    ray.tfar == f32::NEG_INFINITY
                })
                .collect()
        }
    }

    impl Drop for Scene {
        fn drop(&mut self) {
            unsafe {
                rtcReleaseScene(self.scene);
                rtcReleaseDevice(self.device);
            }
        }
    }
}
