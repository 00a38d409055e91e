//! Importance-model benchmark: inference and selection time against ELP count, with the built-in
//! model. Prints numbers; asserts nothing. `cargo bench --bench model`.
//!
//! Targets (issue "learned model"): inference ≤ 10 ms for 1k ELPs and ≤ 1 s for 100k on 2 cores.
//!
//! The features are real (a bake of `examples/two_rooms.glb`), repeated to reach each count: the
//! network's cost does not depend on the values. Selection runs on a lattice of the same count.
//!
//! The second table is the placement stage against ELP count at 10 %: greedy, rounds, fast and
//! the model (inference and selection) on one synthetic lit lattice per count
//! (`util/lit_lattice.rs`) with `eval.points` EPs, the decimations' errors beside their time
//! (`-- --quick`: 10k only; the model's scores come from the repeated features, so its error
//! there would mean nothing).

#[path = "util/lit_lattice.rs"]
mod lit_lattice;

use glam::DVec3;
use lpnn::config::{self, Layer};
use lpnn::grid::Grid;
use lpnn::model::Model;
use lpnn::pipeline::{place, Silent};
use lpnn::select::{self, Method, ModelRule, Stop};
use lpnn::sh::Sh9Rgb;
use lpnn::transport::ElpLight;
use std::path::PathBuf;
use std::time::Instant;

const COUNTS: [usize; 4] = [1_000, 10_000, 100_000, 200_000];
/// Lattices of about 10k, 35k and 100k ELPs.
const PLACEMENT_DIMS: [[i32; 3]; 3] = [[25, 20, 20], [40, 30, 29], [50, 45, 45]];
const REPEATS: usize = 5;

fn best_of<T>(repeats: usize, mut f: impl FnMut() -> T) -> (f64, T) {
    let mut best = f64::INFINITY;
    let mut out = None;
    for _ in 0..repeats {
        let t = Instant::now();
        out = Some(f());
        best = best.min(t.elapsed().as_secs_f64() * 1e3);
    }
    (best, out.expect("at least one repeat"))
}

fn main() {
    let scene = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("examples/two_rooms.glb");
    let fast = Layer { origin: "bench".into(), table: "[trace]\nrays = 64\nbounces = 1".parse().expect("valid TOML") };
    let (config, _) = config::for_scene(&scene, None, Some(fast)).expect("example settings");
    let baked = place(&scene, &config, Method::All).expect("the example bakes");
    let features: Vec<_> = baked.selection.kept.iter().map(|&i| baked.features()[i]).collect();
    let (load_ms, mut model) = best_of(1, || Model::open(None).expect("the built-in model loads"));
    println!("model: {} ({} features), loaded in {load_ms:.1} ms; {} threads", model.layout, lpnn::features::FEATURE_COUNT, rayon::current_num_threads());
    println!("| ELPs | inference ms (best of {REPEATS}) | µs per ELP | selection at 10 % ms | of which hull anchors ms |");
    println!("|---:|---:|---:|---:|---:|");
    for n in COUNTS {
        let input: Vec<_> = features.iter().cycle().take(n).copied().collect();
        let (infer_ms, scores) = best_of(REPEATS, || model.score(&input).expect("inference runs"));
        let side = (n as f64).cbrt().ceil() as i32;
        let grid = Grid::new(1.0, DVec3::ZERO, DVec3::splat(side as f64 - 1.0), |id| id.as_vec3()).expect("a lattice");
        let light: Vec<ElpLight> = (0..grid.elps.len()).map(|i| ElpLight { sh: Sh9Rgb::ZERO, valid: i < n, occlusion: 0.0, normal_variance: 0.0 }).collect();
        let method = Method::Model { rule: ModelRule::Threshold(0.9), spread: config.select.spread() };
        let (select_ms, selection) = best_of(3, || select::select(&grid, &light, method, None, Some(&scores), &Silent).expect("selection runs"));
        let candidates = select::candidates(&light);
        let (anchors_ms, _) = best_of(3, || select::hull_anchors(&grid, &candidates));
        println!("| {n} | {infer_ms:.1} | {:.2} | {select_ms:.1} ({} kept) | {anchors_ms:.1} |", infer_ms * 1e3 / n as f64, selection.kept.len());
    }

    println!("\n| ELPs | EPs | probes | greedy s | rounds {f} s | fast s | model ms | greedy / rounds | greedy / fast | greedy / model | greedy err | rounds err | fast err |", f = config.select.round_fraction);
    println!("|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|");
    let quick = std::env::args().any(|a| a == "--quick");
    for dims in PLACEMENT_DIMS.iter().take(if quick { 1 } else { 3 }) {
        let case = lit_lattice::case(glam::IVec3::from_array(*dims), config.eval.points as usize);
        let n = case.grid.elps.len();
        let probes = select::learned::count_for_threshold(config.select.threshold, n);
        let (greedy_s, greedy_err, _) = lit_lattice::run(&case, Method::Greedy { stop: Stop::at_budget(probes) }, None);
        let (rounds_s, rounds_err, _) = lit_lattice::run(&case, Method::Rounds { stop: Stop::at_budget(probes), round_fraction: config.select.round_fraction }, None);
        let fast = Method::Fast { stop: Stop::at_budget(probes), round_fraction: config.select.round_fraction, exact_from: config.select.exact_from };
        let (fast_s, fast_err, _) = lit_lattice::run(&case, fast, None);
        let input: Vec<_> = features.iter().cycle().take(n).copied().collect();
        let t = Instant::now();
        let scores = model.score(&input).expect("inference runs");
        let infer_s = t.elapsed().as_secs_f64();
        let (select_s, _, _) = lit_lattice::run(&case, Method::Model { rule: ModelRule::Budget(probes), spread: config.select.spread() }, Some(&scores));
        let model_s = infer_s + select_s;
        println!(
            "| {n} | {} | {probes} | {greedy_s:.2} | {rounds_s:.2} | {fast_s:.2} | {:.1} | {:.1}× | {:.1}× | {:.0}× | {greedy_err:.4} | {rounds_err:.4} | {fast_err:.4} |",
            case.eval.points.len(),
            model_s * 1e3,
            greedy_s / rounds_s,
            greedy_s / fast_s,
            greedy_s / model_s
        );
    }
}
