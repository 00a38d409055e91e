//! What the effects plan saves: for each effect it can skip, a scene lacking that effect (the
//! cases of `tests/effects_plan.rs`), traced as planned and with every effect forced on.
//! Prints a table; asserts nothing (the test proves the skips exact). `cargo bench --bench effects`.
//!
//! Times are of the light transport alone (`transport::bake`: validity, paths, projection) on
//! 17³ ELPs at 0.25 m with 128 rays each, [`THREADS`] threads, best of [`REPEATS`], the planned
//! and forced runs interleaved; CPU time spread over the threads, which other processes on a
//! shared machine do not inflate (wall-clock time in parentheses).

#[path = "../tests/effects/scenes.rs"]
mod scenes;
#[path = "util/cpu.rs"]
mod cpu;

use cpu::cpu_seconds;
use lpnn::config::Config;
use lpnn::grid::Grid;
use lpnn::scene;
use lpnn::trace::Tracer;
use lpnn::transport::{self, plan::EffectsPlan, Bake};
use std::path::Path;
use std::time::Instant;

const REPEATS: usize = 5;
const THREADS: usize = 2;

/// One run's setup: everything the transport reads.
struct Setup {
    scene: scene::Scene,
    tracer: Tracer,
    grid: Grid,
    plan: EffectsPlan,
    config: Config,
}

impl Setup {
    fn new(path: &Path, config: &Config) -> Setup {
        let scene = scene::load(path, config).unwrap();
        let tracer = Tracer::build(&scene.triangles);
        let grid = Grid::for_scene(&scene, config).unwrap();
        let plan = EffectsPlan::new(&scene, config, transport::reach(&scene, &grid));
        Setup { scene, tracer, grid, plan, config: config.clone() }
    }

    /// One bake and its (CPU, wall) milliseconds.
    fn bake(&self) -> (Bake, f64, f64) {
        let (start, cpu0) = (Instant::now(), cpu_seconds());
        let bake = transport::bake(&self.scene, &self.tracer, &self.grid, &self.config, &self.plan, &|| ());
        let cpu_ms = (cpu_seconds() - cpu0) * 1e3 / THREADS as f64;
        (bake, cpu_ms, start.elapsed().as_secs_f64() * 1e3)
    }
}

/// Largest coefficient difference, relative to the largest coefficient of `reference`.
fn max_difference(a: &Bake, reference: &Bake) -> f64 {
    let coefficients = |b: &Bake| b.elps.iter().flat_map(|e| e.sh.to_array()).collect::<Vec<f32>>();
    let (a, b) = (coefficients(a), coefficients(reference));
    let peak = b.iter().fold(0.0f32, |m, c| m.max(c.abs()));
    let diff = a.iter().zip(&b).fold(0.0f32, |m, (x, y)| m.max((x - y).abs()));
    if peak > 0.0 { f64::from(diff / peak) } else { f64::from(diff) }
}

fn main() {
    let dir = tempfile::tempdir().unwrap();
    let pool = rayon::ThreadPoolBuilder::new().num_threads(THREADS).build().unwrap();
    println!("host: {}", cpu::host());
    println!("light transport of 4913 ELPs × 128 rays; ms of CPU time / {THREADS} threads (wall ms), best of {REPEATS}");
    println!("{:<30} {:>18} {:>18} {:>8} {:>15}", "effect skipped", "planned ms", "forced ms", "saved", "max difference");
    pool.install(|| {
        for case in scenes::cases(dir.path(), 0.25, 128) {
            let runs = [Setup::new(&case.scene, &case.planned), Setup::new(&case.scene, &case.forced)];
            let mut best = [(f64::INFINITY, f64::INFINITY); 2];
            let mut bakes = [None, None];
            for _ in 0..REPEATS {
                for (k, run) in runs.iter().enumerate() {
                    let (bake, cpu_ms, wall_ms) = run.bake();
                    best[k] = (best[k].0.min(cpu_ms), best[k].1.min(wall_ms));
                    bakes[k] = Some(bake);
                }
            }
            let [(planned_cpu, planned_wall), (forced_cpu, forced_wall)] = best;
            let [Some(planned), Some(forced)] = bakes else { unreachable!("REPEATS > 0") };
            println!(
                "{:<30} {planned_cpu:>9.1} ({planned_wall:>6.1}) {forced_cpu:>9.1} ({forced_wall:>6.1}) {:>7.1}% {:>15.1e}",
                case.effect,
                100.0 * (1.0 - planned_cpu / forced_cpu),
                max_difference(&planned, &forced)
            );
        }
    });
}
