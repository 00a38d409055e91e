//! The measuring stick: evaluation points, the traced reference, and `lpnnd eval` end to end.

use lpnn::config::{self, Layer};
use lpnn::eval::EvalSet;
use lpnn::grid::{volume_local, Grid};
use lpnn::pipeline::place;
use lpnn::scene::export::GltfBuilder;
use lpnn::select::Method;
use lpnn::trace::{Ray, Tracer};
use lpnn::transport::{self, plan::EffectsPlan, validity};
use std::path::{Path, PathBuf};
use std::process::Command;

fn demo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("examples/two_rooms.glb")
}

fn small_settings(scene: &Path, extra: &str) -> lpnn::config::Config {
    let (config, _) = config::for_scene(scene, None, Some(Layer { origin: "test".into(), table: extra.parse().unwrap() })).unwrap();
    config
}

#[test]
fn evaluation_points_are_in_free_space_with_clearance_and_reproducible() {
    let scene_path = demo();
    let config = small_settings(&scene_path, "[eval]\npoints = 300\nreference_rays = 16\nclearance = 0.1\n[trace]\nrays = 16\nbounces = 1");
    let scene = lpnn::scene::load(&scene_path, &config).unwrap();
    let tracer = Tracer::build(&scene.triangles);
    let volume = volume_local(&scene, &config).unwrap();
    let grid = Grid::for_scene(&scene, &config).unwrap();
    let plan = EffectsPlan::new(&scene, &config, transport::reach(&scene, &grid));
    let eval = EvalSet::build(&scene, &tracer, volume, &config, &plan);
    assert_eq!(eval.points.len(), 300);
    let directions = validity::directions(64);
    for &p in &eval.points {
        assert!(p.cmpge(volume.min).all() && p.cmple(volume.max).all(), "{p} outside the volume");
        assert!(validity::is_free_space(&scene, &tracer, p, &directions, 0.3).0, "{p} is inside geometry");
        for d in lpnn::sampling::fibonacci_sphere(64) {
            if let Some(hit) = tracer.closest_hit(&Ray::new(p, d)) {
                assert!(hit.t >= 0.09, "{p} is {} m from a surface", hit.t);
            }
        }
    }
    let again = EvalSet::build(&scene, &tracer, volume, &config, &plan);
    assert_eq!(eval.points, again.points);
    assert_eq!(eval.reference, again.reference);
    // Two seeds of a 16-ray reference disagree measurably, but not wildly.
    assert!(eval.reference_noise.lum_smape > 0.0 && eval.reference_noise.lum_smape < 1.0, "{:?}", eval.reference_noise);
}

#[test]
fn a_constant_field_is_reproduced_by_any_probe_set() {
    let dir = tempfile::tempdir().unwrap();
    let scene_path = dir.path().join("sky.glb");
    std::fs::write(&scene_path, GltfBuilder::new().to_glb()).unwrap();
    let config = small_settings(
        &scene_path,
        "[volume]\nmin = [0.0, 0.0, 0.0]\nmax = [4.0, 2.0, 3.0]\n[sky]\ncolor = [0.4, 0.5, 0.9]\nintensity = 2.0\n\
         [trace]\nrays = 64\n[eval]\npoints = 200\nreference_rays = 64",
    );
    let p = place(&scene_path, &config, Method::Uniform { budget: 12 }).unwrap();
    let scene = &p.scene;
    let tracer = Tracer::build(&scene.triangles);
    let eval = EvalSet::build(scene, &tracer, volume_local(scene, &config).unwrap(), &config, &p.plan);
    let positions: Vec<_> = p.selection.kept.iter().map(|&i| p.grid.elps[i].position).collect();
    let sh: Vec<_> = p.selection.kept.iter().map(|&i| p.bake.elps[i].sh).collect();
    let e = eval.error_of(&positions, &sh).unwrap();
    // Only the quadrature residue of 64 directions in bands 1 and 2 (about 0.2 %) remains.
    assert!(e.lum_smape < 5e-3 && e.lum_rel_rmse < 5e-3 && e.chroma_smape < 5e-3, "{e:?}");
    assert!(eval.error_of(&positions[..3], &sh[..3]).is_err(), "3 probes cannot be tetrahedralized");
}

#[test]
fn the_dense_set_is_the_floor_and_a_sparse_set_is_worse() {
    let scene_path = demo();
    let config = small_settings(&scene_path, "[grid]\nspacing = 0.5\n[trace]\nrays = 64\nbounces = 1\n[eval]\npoints = 400\nreference_rays = 128");
    let dense = place(&scene_path, &config, Method::All).unwrap();
    let tracer = Tracer::build(&dense.scene.triangles);
    let eval = EvalSet::build(&dense.scene, &tracer, volume_local(&dense.scene, &config).unwrap(), &config, &dense.plan);
    let error = |selected: &[usize]| {
        let positions: Vec<_> = selected.iter().map(|&i| dense.grid.elps[i].position).collect();
        let sh: Vec<_> = selected.iter().map(|&i| dense.bake.elps[i].sh).collect();
        eval.error_of(&positions, &sh).unwrap()
    };
    let sparse = lpnn::select::select(&dense.grid, &dense.bake.elps, Method::Uniform { budget: 60 }, None, None, &lpnn::pipeline::Silent).unwrap().kept;
    let (floor, coarse) = (error(&dense.selection.kept), error(&sparse));
    assert!(floor.lum_smape < coarse.lum_smape, "dense {floor:?} vs 60 probes {coarse:?}");
    assert!(floor.lum_smape > eval.reference_noise.lum_smape, "the dense set cannot beat the reference's own noise");
}

#[test]
fn lpnnd_place_then_eval_prints_every_documented_key() {
    let dir = tempfile::tempdir().unwrap();
    let scene = dir.path().join("two_rooms.glb");
    std::fs::copy(demo(), &scene).unwrap();
    std::fs::copy(demo().with_file_name("two_rooms.lpnn.toml"), dir.path().join("two_rooms.lpnn.toml")).unwrap();
    std::fs::write(dir.path().join("fast.toml"), "[trace]\nrays = 32\nbounces = 1\n[eval]\npoints = 150\nreference_rays = 32\n").unwrap();
    let lpnnd = env!("CARGO_BIN_EXE_lpnnd");
    let status = Command::new(lpnnd).args(["place", "--method", "uniform", "--budget", "40", "--config"]).arg(dir.path().join("fast.toml")).arg(&scene).status().unwrap();
    assert!(status.success());
    let probes = dir.path().join("two_rooms.probes.json");
    let file: serde_json::Value = serde_json::from_slice(&std::fs::read(&probes).unwrap()).unwrap();
    assert_eq!(file["probes"].as_array().unwrap().len(), 40);
    assert!(!file["tetrahedra"]["cells"].as_array().unwrap().is_empty());
    let out = Command::new(lpnnd).args(["eval", "--json", "--probes"]).arg(&probes).arg("--config").arg(dir.path().join("fast.toml")).arg(&scene).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    for key in ["probes", "eval_points", "lum_smape", "lum_rel_rmse", "chroma_smape", "chroma_rel_rmse", "dense_lum_smape", "reference_noise_lum_smape", "ms"] {
        assert!(report[key].as_f64().is_some_and(f64::is_finite), "{key} missing or not finite in {report}");
    }
    assert_eq!(report["probes"], 40);
    assert_eq!(report["points"], "held-out");
    assert!(report["dense_lum_smape"].as_f64() < report["lum_smape"].as_f64());

    // A probe file from another scene version is refused, naming both files.
    std::fs::write(&scene, b"not the same scene").unwrap();
    let out = Command::new(lpnnd).args(["eval", "--probes"]).arg(&probes).arg(&scene).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    let message = String::from_utf8_lossy(&out.stderr);
    assert!(message.contains("two_rooms.glb"), "{message}");
}

#[test]
fn eval_measures_on_points_greedy_never_saw_unless_asked() {
    let dir = tempfile::tempdir().unwrap();
    let scene = dir.path().join("two_rooms.glb");
    std::fs::copy(demo(), &scene).unwrap();
    std::fs::write(dir.path().join("fast.toml"), "[trace]\nrays = 32\nbounces = 1\n[eval]\npoints = 150\nreference_rays = 32\n").unwrap();
    let lpnnd = env!("CARGO_BIN_EXE_lpnnd");
    let status = Command::new(lpnnd).args(["place", "--method", "greedy", "--budget", "30", "--config"]).arg(dir.path().join("fast.toml")).arg(&scene).status().unwrap();
    assert!(status.success());
    let probes = dir.path().join("two_rooms.probes.json");
    let eval = |extra: &[&str]| -> serde_json::Value {
        let out = Command::new(lpnnd).args(["eval", "--json", "--probes"]).arg(&probes).args(extra).arg("--config").arg(dir.path().join("fast.toml")).arg(&scene).output().unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        serde_json::from_slice(&out.stdout).unwrap()
    };
    let (held_out, objective) = (eval(&[]), eval(&["--objective-points"]));
    assert_eq!((held_out["points"].as_str(), objective["points"].as_str()), (Some("held-out"), Some("objective")));
    // Greedy fitted the objective's points and their reference's noise: it looks better there.
    assert!(objective["lum_smape"].as_f64() < held_out["lum_smape"].as_f64(), "objective {objective} vs held-out {held_out}");
}

#[test]
fn place_explains_bad_arguments() {
    let lpnnd = env!("CARGO_BIN_EXE_lpnnd");
    let out = Command::new(lpnnd).args(["place", "--method", "uniform"]).arg(demo()).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--budget"));
    let out = Command::new(lpnnd).args(["place", "no/such/level.glb"]).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("no/such/level.glb"));
}

/// Probe files record their settings; one written before a settings section existed still reads,
/// with that section's built-in values.
#[test]
fn probe_files_from_before_a_settings_section_existed_still_read() {
    let scene = demo();
    let config = small_settings(&scene, "[trace]\nrays = 8");
    let p = place(&scene, &config, Method::All).unwrap();
    let mut json: serde_json::Value = serde_json::from_slice(&p.file.to_json()).unwrap();
    for section in ["select", "cache"] {
        json["settings"].as_object_mut().unwrap().remove(section).expect("the section is written");
    }
    let dir = tempfile::tempdir().unwrap();
    let old = dir.path().join("old.probes.json");
    std::fs::write(&old, serde_json::to_vec(&json).unwrap()).unwrap();
    let read = lpnn::output::read(&old).unwrap();
    let defaults = config::merge([]).unwrap();
    assert_eq!(read.settings.select, defaults.select);
    assert_eq!(read.settings.cache, defaults.cache);
    assert_eq!(read.probes.len(), p.file.probes.len());
}
