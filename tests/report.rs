//! The accuracy report: every knob is swept, every point is measured against the one fixed
//! reference, and the Pareto front and the defaults' verdict follow from the numbers.

use lpnn::config::{self, Config, Layer};
use lpnn::report::accuracy::{sweep, Extent};
use std::path::PathBuf;

/// The shipped example with settings small enough for a test.
fn small_example() -> (PathBuf, Config) {
    let scene = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("examples/two_rooms.glb");
    let small = "[grid]\nspacing = 1.0\n[trace]\nrays = 32\n[eval]\npoints = 200\nreference_rays = 64";
    let (config, _) = config::for_scene(&scene, None, Some(Layer { origin: "test".into(), table: small.parse().unwrap() })).unwrap();
    (scene, config)
}

#[test]
fn the_quick_sweep_measures_every_knob_against_one_reference() {
    let (scene, config) = small_example();
    let (report, default_placement) = sweep(&scene, &config, Extent::Quick).unwrap();
    let knobs: Vec<&str> = report.points.iter().map(|p| p.knob).collect();
    for knob in ["default", "rays", "bounces", "spacing", "threshold", "method", "eval_points (greedy)", "reference_rays (greedy)", "effects", "joint"] {
        assert!(knobs.contains(&knob), "{knob} missing from {knobs:?}");
    }
    let default = report.points.iter().find(|p| p.knob == "default").unwrap();
    assert!(report.points.iter().all(|p| p.seconds > 0.0 && p.stages_ms.contains_key("trace")));
    // Another count of reference rays for greedy's points: greedy at the default's count, on the
    // same lattice.
    let fewer_rays = report.points.iter().find(|p| p.knob == "reference_rays (greedy)").unwrap();
    assert_eq!((fewer_rays.probes, fewer_rays.valid), (default.probes, default.valid));
    assert_ne!(fewer_rays.value, config.eval.reference_rays.to_string(), "the scene's own count is the default point");
    // The example is lit by bounced light too: without bounces it is clearly worse.
    let no_bounce = report.points.iter().find(|p| p.knob == "bounces" && p.value == "0").unwrap();
    assert!(no_bounce.errors.lum_smape > default.errors.lum_smape * 1.05, "{} vs {}", no_bounce.errors.lum_smape, default.errors.lum_smape);
    // Every valid ELP kept is at least as good as the model's tenth of them, on the same bake.
    let all = report.points.iter().find(|p| p.value == "all").unwrap();
    assert!(all.probes == all.valid && all.errors.lum_smape <= default.errors.lum_smape);
    // The front: nothing on it is beaten in both time and error by any point that trades time.
    let front = report.pareto_front();
    assert!(!front.is_empty());
    for &i in &front {
        let a = &report.points[i];
        assert!(a.trades_time());
        assert!(!report.points.iter().any(|b| b.trades_time() && b.seconds < a.seconds && b.errors.lum_smape < a.errors.lum_smape));
    }
    assert!(report.defaults_verdict().starts_with("defaults: luminance SMAPE"));
    assert_eq!(report.to_csv().lines().count(), report.points.len() + 1);
    assert!(report.to_markdown().contains("Effects plan"));
    assert!(report.time_plot_svg().unwrap().contains("<svg"));
    assert_eq!(default_placement.selection.kept.len(), default.probes, "the placement returned is the default point's");
}

#[test]
fn the_models_table_puts_every_method_at_the_same_count_on_the_held_out_points() {
    use lpnn::report::models::{compare, fast_name, rounds_name, to_markdown, Contender, TEACHER_RANKS};
    let (scene, config) = small_example();
    let rows = compare(&scene, &config, &[0.1, 0.2], &[0.2], &[2.0], &[Contender { name: "built-in".into(), path: None }], &[2.0]).unwrap();
    assert_eq!(rows.len(), 2, "a row per fraction");
    for (row, fraction) in rows.iter().zip([0.1, 0.2]) {
        let names: Vec<&str> = row.entries.iter().map(|e| e.method.as_str()).collect();
        let dense_objective = format!("{}, dense objective", rounds_name(0.2));
        assert_eq!(names, ["uniform", "greedy", &rounds_name(0.2), &dense_objective, &fast_name(2.0), TEACHER_RANKS, "built-in", "model pool ×2, greedy", "uniform pool ×2, greedy"]);
        assert_eq!(row.probes, lpnn::dataset::budget(fraction, row.valid));
        assert!(row.reference_noise.lum_smape > 0.0, "the held-out reference has noise of its own");
        for e in &row.entries {
            assert!(e.errors.lum_smape.is_finite() && e.milliseconds > 0.0, "{e:?}");
            // A fraction of the ELPs cannot beat all of them by more than the held-out points' noise.
            assert!(e.errors.lum_smape >= row.dense.lum_smape * 0.9, "{} beats dense: {e:?}", e.method);
        }
    }
    let table = to_markdown(&rows);
    assert!(table.contains("built-in") && table.contains("× g, ") && table.contains("rel. RMSE / greedy"));
    assert_eq!(table.lines().filter(|l| l.starts_with("| two_rooms.glb")).count(), 6, "two rows in each of the three per-scene tables");
}
