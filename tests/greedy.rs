//! The error-driven methods end to end: `lpnnd place --method greedy|lumiprobes` on the demo level
//! and `lpnnd report pareto`.

use std::path::{Path, PathBuf};
use std::process::Command;

const FAST: &str = "[grid]\nspacing = 1.0\n[trace]\nrays = 32\nbounces = 1\n[eval]\npoints = 150\nreference_rays = 32\n";

/// The demo level and its side-car in a fresh folder, with fast settings in `fast.toml`.
fn demo_copy() -> (tempfile::TempDir, PathBuf) {
    let demo = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("examples/two_rooms.glb");
    let dir = tempfile::tempdir().unwrap();
    let scene = dir.path().join("two_rooms.glb");
    std::fs::copy(&demo, &scene).unwrap();
    std::fs::copy(demo.with_file_name("two_rooms.lpnn.toml"), dir.path().join("two_rooms.lpnn.toml")).unwrap();
    std::fs::write(dir.path().join("fast.toml"), FAST).unwrap();
    (dir, scene)
}

fn lpnnd(dir: &Path, args: &[&str], scene: &Path) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_lpnnd")).args(args).arg("--config").arg(dir.join("fast.toml")).arg(scene).output().unwrap()
}

#[test]
fn place_greedy_writes_its_budget_with_ranks_and_times_the_method_alone() {
    let (dir, scene) = demo_copy();
    for (method, budget) in [("greedy", "30"), ("lumiprobes", "30")] {
        let out = lpnnd(dir.path(), &["place", "--method", method, "--budget", budget], &scene);
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let file: serde_json::Value = serde_json::from_slice(&std::fs::read(dir.path().join("two_rooms.probes.json")).unwrap()).unwrap();
        let probes = file["probes"].as_array().unwrap();
        assert_eq!(probes.len(), 30, "{method}");
        assert!(probes.iter().all(|p| p["score"].as_f64().is_some_and(|s| (0.0..=1.0).contains(&s))), "{method}: every probe has its rank as score");
        assert_eq!(file["method"]["name"], method);
        assert_eq!(file["method"]["budget"], 30);
        let timings = &file["run"]["timings_ms"];
        assert!(timings["placement"].as_f64().is_some() && timings["eval_points"].as_f64().is_some(), "{timings}");
    }
    let out = lpnnd(dir.path(), &["place", "--method", "greedy", "--max-error", "0.9"], &scene);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let file: serde_json::Value = serde_json::from_slice(&std::fs::read(dir.path().join("two_rooms.probes.json")).unwrap()).unwrap();
    assert_eq!(file["method"]["max_error"], 0.9);
}

#[test]
fn the_default_placement_is_greedy_at_the_thresholds_fraction() {
    let (dir, scene) = demo_copy();
    let out = lpnnd(dir.path(), &["place"], &scene);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let file: serde_json::Value = serde_json::from_slice(&std::fs::read(dir.path().join("two_rooms.probes.json")).unwrap()).unwrap();
    assert_eq!(file["method"]["name"], "greedy");
    assert_eq!(file["method"]["threshold"], 0.9);
    let valid = file["elps"]["valid"].as_u64().unwrap() as usize;
    assert_eq!(file["probes"].as_array().unwrap().len(), valid.div_ceil(10), "a tenth of the {valid} valid ELPs, rounded up");
    assert_eq!(file["objective_points"], 150, "a small level's objective has `eval.points`");
    // With a low floor, the objective has `eval.points_per_elp` points per valid ELP.
    std::fs::write(dir.path().join("fast.toml"), FAST.replace("points = 150", "points = 4\npoints_per_elp = 0.5")).unwrap();
    let out = lpnnd(dir.path(), &["place"], &scene);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let file: serde_json::Value = serde_json::from_slice(&std::fs::read(dir.path().join("two_rooms.probes.json")).unwrap()).unwrap();
    assert_eq!(file["objective_points"], valid.div_ceil(2), "half a point per valid ELP");
    // Rounds and fast without a stopping rule stop at the same count.
    for method in ["rounds", "fast"] {
        let out = lpnnd(dir.path(), &["place", "--method", method], &scene);
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let file: serde_json::Value = serde_json::from_slice(&std::fs::read(dir.path().join("two_rooms.probes.json")).unwrap()).unwrap();
        assert_eq!(file["method"]["name"], method);
        assert_eq!(file["probes"].as_array().unwrap().len(), valid.div_ceil(10), "{method}");
    }
    let out = lpnnd(dir.path(), &["place", "--method", "uniform", "--budget", "9"], &scene);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let file: serde_json::Value = serde_json::from_slice(&std::fs::read(dir.path().join("two_rooms.probes.json")).unwrap()).unwrap();
    assert!(file.get("objective_points").is_none(), "uniform measures against no points");
}

#[test]
fn place_explains_missing_stopping_rules() {
    let (dir, scene) = demo_copy();
    let cases = [
        (&["place", "--method", "lumiprobes"][..], "--budget"),
        (&["place", "--method", "uniform", "--budget", "9", "--max-error", "0.1"], "greedy, rounds and fast only"),
        (&["place", "--method", "greedy", "--round-fraction", "0.1"], "belongs to --method rounds"),
        (&["place", "--method", "rounds", "--round-fraction", "0"], "within (0, 1]"),
    ];
    for (args, expected) in cases {
        let out = lpnnd(dir.path(), args, &scene);
        assert_eq!(out.status.code(), Some(2));
        assert!(String::from_utf8_lossy(&out.stderr).contains(expected), "{args:?}: {}", String::from_utf8_lossy(&out.stderr));
    }
}

#[test]
fn report_pareto_writes_csv_and_svg() {
    let (dir, scene) = demo_copy();
    let out = lpnnd(dir.path(), &["report", "pareto", "--counts", "16,24,200", "--lumiprobes-start", "30"], &scene);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let csv = std::fs::read_to_string(dir.path().join("two_rooms.pareto.csv")).unwrap();
    for row in ["uniform,", "greedy,", "greedy_from_subset,", "lumiprobes_from_subset,", "dense,", "reference_noise,"] {
        assert!(csv.lines().any(|l| l.starts_with(row)), "no {row} row in\n{csv}");
    }
    assert!(!csv.lines().any(|l| l.starts_with("lumiprobes_from_subset,30,200,")), "counts above the subset are skipped:\n{csv}");
    let svg = std::fs::read_to_string(dir.path().join("two_rooms.pareto.svg")).unwrap();
    assert!(svg.starts_with("<svg") && svg.contains("luminance SMAPE") && svg.contains("greedy"), "{}", &svg[..svg.len().min(400)]);
}
