//! What the effects plan saves: for each effect it can skip, a scene lacking that effect (the
//! cases of `tests/effects_plan.rs`), traced as planned and with every effect forced on.
//! Prints a table; asserts nothing (the test proves the skips exact). `cargo bench --bench effects`.
//!
//! Times are the `trace` stage of `lpnnd place` (validity, radiance, projection), best of
//! [`REPEATS`], on [`THREADS`] threads; 17³ ELPs at 0.25 m, 128 rays each.

#[path = "../tests/effects/scenes.rs"]
mod scenes;

use lpnn::pipeline::{place, Placement};
use lpnn::select::Method;

const REPEATS: usize = 3;
const THREADS: usize = 2;

/// The best trace time (ms) of `REPEATS` placements, and the last placement.
fn timed(case: &scenes::Case, config: &lpnn::config::Config) -> (f64, Placement) {
    let mut best = f64::INFINITY;
    let mut last = None;
    for _ in 0..REPEATS {
        let p = place(&case.scene, config, Method::All).unwrap();
        best = best.min(p.file.run.timings_ms["trace"]);
        last = Some(p);
    }
    (best, last.expect("REPEATS > 0"))
}

/// Largest coefficient difference, relative to the largest coefficient of `reference`.
fn max_difference(a: &Placement, reference: &Placement) -> f64 {
    let coefficients = |p: &Placement| p.bake.elps.iter().flat_map(|e| e.sh.to_array()).collect::<Vec<f32>>();
    let (a, b) = (coefficients(a), coefficients(reference));
    let peak = b.iter().fold(0.0f32, |m, c| m.max(c.abs()));
    let diff = a.iter().zip(&b).fold(0.0f32, |m, (x, y)| m.max((x - y).abs()));
    if peak > 0.0 { f64::from(diff / peak) } else { f64::from(diff) }
}

fn main() {
    let dir = tempfile::tempdir().unwrap();
    let pool = rayon::ThreadPoolBuilder::new().num_threads(THREADS).build().unwrap();
    println!("{THREADS} threads, best of {REPEATS}; trace stage of `place`, 4913 ELPs × 128 rays");
    println!("{:<30} {:>12} {:>11} {:>8} {:>16}", "effect skipped", "planned ms", "forced ms", "saved", "max difference");
    pool.install(|| {
        for case in scenes::cases(dir.path(), 0.25, 128) {
            let (planned_ms, planned) = timed(&case, &case.planned);
            let (forced_ms, forced) = timed(&case, &case.forced);
            let saved = 100.0 * (1.0 - planned_ms / forced_ms);
            println!("{:<30} {planned_ms:>12.1} {forced_ms:>11.1} {saved:>7.1}% {:>16.1e}", case.effect, max_difference(&planned, &forced));
        }
    });
}
