//! Decimation benchmark: greedy at scale, and greedy against LumiProbes on the same inputs.
//! Prints numbers; asserts nothing. `cargo bench --bench greedy` (`-- --large` adds 480 ELPs,
//! where LumiProbes alone takes about a quarter of an hour on 2 cores).
//!
//! Target (issue "measuring stick"): 10k ELPs with 20k EPs decimated to 500 probes in ≤ 60 s on
//! 2 cores; greedy ≥ 100× faster than LumiProbes at 240 ELPs, the gap growing with size.
//!
//! The inputs are synthetic (no bake, `util/lit_lattice.rs`); every method sees the same ones.

#[path = "util/lit_lattice.rs"]
mod lit_lattice;

use glam::IVec3;
use lit_lattice::case;
use lpnn::select::{Method, Stop};

fn run(case: &lit_lattice::Case, method: Method) -> (f64, f64) {
    let (seconds, error, _) = lit_lattice::run(case, method, None);
    (seconds, error)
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
