//! Bake benchmark: time and ray throughput of the whole light transport on real levels.
//! Prints numbers; asserts nothing. `cargo bench --bench bake` (needs ../shared/scenes).
//!
//! Target (issue "light transport"): zdm2 at 1 m spacing, 128 rays, 1 bounce in ≤ 15 s on 2 cores.

use lpnn::config::{self, Layer};
use lpnn::pipeline::place;
use lpnn::select::Method;
use std::path::PathBuf;

const SUN_AND_SKY: &str = "
[sky]
color = [0.5, 0.65, 0.9]
intensity = 1.0
[[lights]]
type = \"directional\"
name = \"sun\"
direction = [-0.4, -0.8, -0.3]
intensity = 20.0
";

fn main() {
    let scenes = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/scenes");
    if !scenes.is_dir() {
        eprintln!("SKIP bake bench: {} is absent", scenes.display());
        return;
    }
    let cases = [
        (
            "zdm2 @ 1 m, sun + sky + 3 points",
            "godot_zdm2/zdm2.glb",
            format!(
                "[grid]\nspacing = 1.0\n[trace]\nrays = 128\nbounces = 1\n{SUN_AND_SKY}\
                 [[lights]]\ntype = \"point\"\nposition = [0.0, 2.0, 0.0]\nintensity = 300.0\nrange = 25.0\n\
                 [[lights]]\ntype = \"point\"\nposition = [20.0, 4.0, 10.0]\nintensity = 300.0\nrange = 25.0\n\
                 [[lights]]\ntype = \"point\"\nposition = [-20.0, 4.0, -10.0]\nintensity = 300.0\nrange = 25.0\n"
            ),
        ),
        (
            "Littlest Tokyo (cm) @ 0.25 m, sun + sky",
            "littlest_tokyo/LittlestTokyo_untextured.glb",
            format!("unit_scale = 0.01\n[grid]\nspacing = 0.25\n[trace]\nrays = 128\nbounces = 1\n{SUN_AND_SKY}"),
        ),
    ];
    println!("{:<42} {:>8} {:>8} {:>9} {:>9} {:>10} {:>9} {:>9}", "scene", "ELPs", "valid", "trace s", "ELPs/s", "Mrays", "Mrays/s", "feat. s");
    for (name, file, rig) in cases {
        let config = config::merge([Layer { origin: "bench rig".into(), table: rig.parse().unwrap() }]).unwrap();
        let p = place(&scenes.join(file), &config, Method::All).unwrap();
        let w = &p.bake.work;
        let rays = w.rays();
        let trace_s = p.file.run.timings_ms["trace"] / 1e3;
        // Made on demand (only the model's selection needs them): timed here.
        let t = std::time::Instant::now();
        p.features();
        let features_s = t.elapsed().as_secs_f64();
        println!(
            "{name:<42} {:>8} {:>8} {:>9.2} {:>9.0} {:>10.1} {:>9.2} {:>9.2}",
            p.file.elps.total,
            p.file.elps.valid,
            trace_s,
            p.file.elps.total as f64 / trace_s,
            rays as f64 / 1e6,
            rays as f64 / 1e6 / trace_s,
            features_s
        );
        println!("    plan: {}", p.plan.summary().join(" | "));
    }
    println!("threads: {}", rayon::current_num_threads());
}
