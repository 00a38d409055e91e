//! Decimation benchmark: greedy at scale, and greedy against LumiProbes on the same inputs.
//! Prints numbers; asserts nothing. `cargo bench --bench greedy` (`-- --large` adds 480 ELPs,
//! where LumiProbes alone takes about a quarter of an hour on 2 cores).
//!
//! Target (issue "measuring stick"): 10k ELPs with 20k EPs decimated to 500 probes in ≤ 60 s on
//! 2 cores; greedy ≥ 100× faster than LumiProbes at 240 ELPs, the gap growing with size.
//!
//! The inputs are synthetic (no bake): a lattice of unit spacing lit by three coloured point
//! lights with inverse-square falloff, EPs uniform in its box; every method sees the same ones.

use glam::{DVec3, IVec3, Vec3};
use lpnn::eval::{metric::Errors, EvalSet};
use lpnn::grid::Grid;
use lpnn::pipeline::Silent;
use lpnn::sampling::HashRng;
use lpnn::select::{select, Method, Stop};
use lpnn::sh::Sh9Rgb;
use lpnn::transport::ElpLight;
use std::time::Instant;

const LIGHTS: [(Vec3, Vec3); 3] = [
    (Vec3::new(-0.5, 1.0, -0.5), Vec3::new(6.0, 4.0, 2.0)),
    (Vec3::new(20.0, 3.0, 12.0), Vec3::new(1.0, 3.0, 6.0)),
    (Vec3::new(8.0, 8.0, 4.0), Vec3::new(3.0, 3.0, 3.0)),
];

fn light_at(x: Vec3) -> Sh9Rgb {
    let mut sh = Sh9Rgb::ZERO;
    sh.coeffs[0] = Vec3::new(0.05, 0.06, 0.08);
    for (position, colour) in LIGHTS {
        let to = position - x;
        let delta = Sh9Rgb::from_delta(to.normalize(), colour / (1.0 + to.length_squared()));
        sh.coeffs.iter_mut().zip(delta.coeffs).for_each(|(a, b)| *a += b);
    }
    sh
}

struct Case {
    grid: Grid,
    light: Vec<ElpLight>,
    eval: EvalSet,
}

fn case(dims: IVec3, eval_points: usize) -> Case {
    let grid = Grid::new(1.0, DVec3::ZERO, (dims - 1).as_dvec3(), |id| id.as_vec3()).unwrap();
    let light = grid.elps.iter().map(|e| ElpLight { sh: light_at(e.position), valid: true, occlusion: 0.0, normal_variance: 0.0 }).collect();
    let mut rng = HashRng::new(IVec3::ZERO, 1, 0);
    let extent = (dims - 1).as_vec3();
    let points: Vec<Vec3> = (0..eval_points).map(|_| Vec3::new(rng.next_f32(), rng.next_f32(), rng.next_f32()) * extent).collect();
    let reference = points.iter().map(|&p| light_at(p)).collect();
    Case { grid, light, eval: EvalSet { points, reference, reference_noise: Errors::default() } }
}

/// Seconds taken and the luminance SMAPE (against the reference) of the probes `method` keeps.
fn run(case: &Case, method: Method) -> (f64, f64) {
    let t = Instant::now();
    let selection = select(&case.grid, &case.light, method, Some(&case.eval), None, &Silent).unwrap();
    let seconds = t.elapsed().as_secs_f64();
    let positions: Vec<Vec3> = selection.kept.iter().map(|&i| case.grid.elps[i].position).collect();
    let sh: Vec<Sh9Rgb> = selection.kept.iter().map(|&i| case.light[i].sh).collect();
    (seconds, case.eval.error_of(&positions, &sh).unwrap().lum_smape)
}

fn main() {
    let large = std::env::args().any(|a| a == "--large");
    println!("threads: {}", rayon::current_num_threads());

    let big = case(IVec3::new(25, 20, 20), 20_000);
    let (seconds, error) = run(&big, Method::Greedy { stop: Stop::at_budget(500) });
    println!("greedy 10000 ELPs, 20000 EPs -> 500 probes: {seconds:.1} s (lum. SMAPE {error:.4}; target <= 60 s)");

    println!("\n{:>6} {:>6} {:>8} {:>12} {:>14} {:>9} {:>12} {:>12}", "ELPs", "EPs", "probes", "greedy s", "lumiprobes s", "speed-up", "greedy err", "lumipr. err");
    let sizes: &[IVec3] = if large { &[IVec3::new(6, 5, 4), IVec3::new(8, 6, 5), IVec3::new(10, 8, 6)] } else { &[IVec3::new(6, 5, 4), IVec3::new(8, 6, 5)] };
    for &dims in sizes {
        let elps = (dims.x * dims.y * dims.z) as usize;
        let eps = 2 * elps;
        let c = case(dims, eps);
        let budget = elps / 4;
        let (greedy_s, greedy_err) = run(&c, Method::Greedy { stop: Stop::at_budget(budget) });
        let (lumi_s, lumi_err) = run(&c, Method::LumiProbes { budget });
        println!("{elps:>6} {eps:>6} {budget:>8} {greedy_s:>12.4} {lumi_s:>14.2} {:>8.0}x {greedy_err:>12.4} {lumi_err:>12.4}", lumi_s / greedy_s);
    }
}
