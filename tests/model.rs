//! The model boundary: the LPNN authors' published model runs on lpnnd's features, and models
//! that read something else are refused before they score anything.

mod util;

use lpnn::config::{self, Layer};
use lpnn::model::Model;
use lpnn::pipeline::place;
use lpnn::select::Method;
use std::path::{Path, PathBuf};

/// A minimal ONNX model, hand-encoded: `y = Identity(x)` with `x: float[1, N, width]`, and the
/// given metadata. Enough to exercise every check before inference.
fn identity_model(width: i64, metadata: &[(&str, &str)]) -> Vec<u8> {
    fn varint(mut v: u64, out: &mut Vec<u8>) {
        while v >= 0x80 {
            out.push((v as u8) | 0x80);
            v >>= 7;
        }
        out.push(v as u8);
    }
    fn field(number: u32, bytes: &[u8], out: &mut Vec<u8>) {
        varint(u64::from(number << 3 | 2), out);
        varint(bytes.len() as u64, out);
        out.extend_from_slice(bytes);
    }
    fn int(number: u32, v: i64, out: &mut Vec<u8>) {
        varint(u64::from(number << 3), out);
        varint(v as u64, out);
    }
    let value_info = |name: &str, last: i64| {
        let mut shape = Vec::new();
        for dim in [Some(1), None, Some(last)] {
            let mut d = Vec::new();
            match dim {
                Some(v) => int(1, v, &mut d),
                None => field(2, b"N", &mut d),
            }
            field(1, &d, &mut shape);
        }
        let mut tensor = Vec::new();
        int(1, 1, &mut tensor); // FLOAT
        field(2, &shape, &mut tensor);
        let mut ty = Vec::new();
        field(1, &tensor, &mut ty);
        let mut info = Vec::new();
        field(1, name.as_bytes(), &mut info);
        field(2, &ty, &mut info);
        info
    };
    let mut node = Vec::new();
    field(1, b"x", &mut node);
    field(2, b"y", &mut node);
    field(4, b"Identity", &mut node);
    let mut graph = Vec::new();
    field(1, &node, &mut graph);
    field(2, b"identity", &mut graph);
    field(11, &value_info("x", width), &mut graph);
    field(12, &value_info("y", width), &mut graph);
    let mut model = Vec::new();
    int(1, 8, &mut model); // IR version 8
    let mut opset = Vec::new();
    int(2, 17, &mut opset);
    field(8, &opset, &mut model);
    field(7, &graph, &mut model);
    for (k, v) in metadata {
        let mut entry = Vec::new();
        field(1, k.as_bytes(), &mut entry);
        field(2, v.as_bytes(), &mut entry);
        field(14, &entry, &mut model);
    }
    model
}

fn write(dir: &Path, name: &str, bytes: &[u8]) -> PathBuf {
    let path = dir.join(name);
    std::fs::write(&path, bytes).unwrap();
    path
}

fn load_error(path: &Path) -> String {
    match Model::load(path) {
        Ok(_) => panic!("{} should be refused", path.display()),
        Err(e) => e.to_string(),
    }
}

#[test]
fn models_that_read_another_layout_are_refused_with_the_reason() {
    let dir = tempfile::tempdir().unwrap();
    let narrow = write(dir.path(), "narrow.onnx", &identity_model(12, &[]));
    let message = load_error(&narrow);
    assert!(message.contains("narrow.onnx") && message.contains("12 features") && message.contains("lpnn-30"), "{message}");
    let foreign = write(dir.path(), "foreign.onnx", &identity_model(30, &[("lpnn.feature_layout", "other-30")]));
    assert!(load_error(&foreign).contains("'other-30'"));
    let lying = write(dir.path(), "lying.onnx", &identity_model(30, &[("lpnn.feature_layout", "lpnn-30"), ("lpnn.feature_count", "31")]));
    assert!(load_error(&lying).contains("declares 31 features"));
    assert!(load_error(&dir.path().join("missing.onnx")).contains("no such file"));
    let garbage = write(dir.path(), "garbage.onnx", b"not a model");
    assert!(load_error(&garbage).contains("cannot load"));
}

#[test]
fn a_model_whose_output_is_not_one_score_per_elp_is_an_error_not_garbage() {
    let dir = tempfile::tempdir().unwrap();
    let wide = write(dir.path(), "wide.onnx", &identity_model(30, &[("lpnn.feature_layout", "lpnn-30"), ("lpnn.feature_count", "30")]));
    let mut model = Model::load(&wide).unwrap();
    assert!(!model.layout_assumed);
    let message = model.score(&[[0.5; lpnn::features::FEATURE_COUNT]; 7]).unwrap_err().to_string();
    assert!(message.contains("expected [1, N, 1]"), "{message}");
}

#[test]
fn the_published_lpnn_model_scores_lpnnd_features() {
    let Some(scenes) = util::shared_scenes("the_published_lpnn_model_scores_lpnnd_features") else { return };
    let published = scenes.join("../reference/lpnn-published/lightprobe_model.onnx");
    let mut model = Model::load(&published).unwrap();
    assert!(model.layout_assumed, "the authors' model declares nothing; its 30 inputs are the paper's layout");
    let scene = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("examples/two_rooms.glb");
    let fast = Layer { origin: "test".into(), table: "[trace]\nrays = 32\nbounces = 1".parse().unwrap() };
    let (config, _) = config::for_scene(&scene, None, Some(fast)).unwrap();
    let p = place(&scene, &config, Method::All).unwrap();
    let features: Vec<_> = p.selection.kept.iter().map(|&i| p.features()[i]).collect();
    let scores = model.score(&features).unwrap();
    assert_eq!(scores.len(), features.len());
    assert!(scores.iter().all(|s| s.is_finite() && (0.0..=1.0).contains(s)), "sigmoid outputs");
    // Its scores are not informative on lpnnd's raw features (they saturate: the authors trained on
    // Unity SH values around 1e-3); what is checked here is that it runs, one finite score per ELP.
    assert_eq!(model.score(&features[..1]).unwrap().len(), 1);
    assert!(model.score(&[]).unwrap().is_empty());
}

/// `training/train.py` stores the training framework's scores on a validation input next to the
/// model it exports; ONNX Runtime through `ort` must reproduce them.
#[test]
fn the_shipped_model_reproduces_the_training_frameworks_scores() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let parity: serde_json::Value = serde_json::from_slice(&std::fs::read(root.join("models/lpnn.parity.json")).unwrap()).unwrap();
    let features: Vec<[f32; lpnn::features::FEATURE_COUNT]> = parity["features"]
        .as_array()
        .unwrap()
        .iter()
        .map(|row| {
            let row: Vec<f32> = row.as_array().unwrap().iter().map(|v| v.as_f64().unwrap() as f32).collect();
            row.try_into().expect("the parity input has the full layout's width")
        })
        .collect();
    let expected: Vec<f64> = parity["scores"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
    let mut model = Model::open(None).unwrap();
    assert_eq!(model.layout, lpnn::features::FEATURE_LAYOUT);
    let scores = model.score(&features).unwrap();
    assert_eq!(scores.len(), expected.len());
    let worst = scores.iter().zip(&expected).map(|(&s, &e)| (s as f64 - e).abs()).fold(0.0, f64::max);
    assert!(worst < 1e-4, "ONNX Runtime differs from JAX by {worst}");
    let spread = expected.iter().cloned().fold(f64::NEG_INFINITY, f64::max) - expected.iter().cloned().fold(f64::INFINITY, f64::min);
    assert!(spread > 0.05, "the scores tell ELPs apart (range {spread})");
}

fn two_rooms_fast() -> (PathBuf, lpnn::config::Config) {
    let scene = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("examples/two_rooms.glb");
    let fast = Layer { origin: "test".into(), table: "[trace]\nrays = 32\nbounces = 1\n[eval]\npoints = 300\nreference_rays = 64".parse().unwrap() };
    let (config, _) = config::for_scene(&scene, None, Some(fast)).unwrap();
    (scene, config)
}

#[test]
fn the_model_method_keeps_the_threshold_fraction_with_the_hull_and_is_deterministic() {
    let (scene, config) = two_rooms_fast();
    let method = Method::Model { rule: lpnn::select::ModelRule::Threshold(0.9), spread: config.select.spread() };
    let p = place(&scene, &config, method).unwrap();
    let valid = p.selection.candidates.len();
    assert_eq!(p.selection.kept.len(), (valid as f64 * 0.1).ceil() as usize);
    let anchors = lpnn::select::hull_anchors(&p.grid, &p.selection.candidates);
    assert!(anchors.iter().all(|a| p.selection.kept.contains(a)), "the hull anchors are kept");
    let scores = p.selection.scores.as_ref().unwrap();
    assert!(scores.iter().all(|s| (0.0..=1.0).contains(s)), "normalised scores");
    assert!(p.file.run.timings_ms.contains_key("placement") && p.file.run.timings_ms.contains_key("model_load"));
    let again = place(&scene, &config, method).unwrap();
    assert_eq!(again.selection.kept, p.selection.kept);
    assert_eq!(again.file.probes.len(), p.file.probes.len());
}

#[test]
fn the_target_error_is_met_with_fewer_probes_than_the_dense_set() {
    let (scene, config) = two_rooms_fast();
    let dense = place(&scene, &config, Method::All).unwrap();
    let eval = dense.eval.clone().unwrap_or_else(|| {
        let tracer = lpnn::trace::Tracer::build(&dense.scene.triangles);
        lpnn::pipeline::eval_set(&dense.scene, &tracer, &config, &dense.plan).unwrap()
    });
    let error_of = |kept: &[usize]| {
        let positions: Vec<_> = kept.iter().map(|&i| dense.grid.elps[i].position).collect();
        let sh: Vec<_> = kept.iter().map(|&i| dense.bake.elps[i].sh).collect();
        eval.error_of(&positions, &sh).unwrap().lum_smape
    };
    let floor = error_of(&dense.selection.kept);
    let target = floor * 1.5;
    let method = Method::Model { rule: lpnn::select::ModelRule::TargetError(target), spread: config.select.spread() };
    let p = place(&scene, &config, method).unwrap();
    assert!(p.selection.kept.len() < dense.selection.kept.len(), "{} of {}", p.selection.kept.len(), dense.selection.kept.len());
    let reached = error_of(&p.selection.kept);
    assert!(reached <= target, "luminance SMAPE {reached} above the target {target} (dense {floor})");
}

#[test]
fn the_shipped_model_gives_finite_scores_at_the_edges_of_its_inputs() {
    use lpnn::features::FEATURE_COUNT;
    let mut model = Model::open(None).unwrap();
    let mut cases: Vec<[f32; FEATURE_COUNT]> = vec![[0.0; FEATURE_COUNT], [1e-30; FEATURE_COUNT], [1e30; FEATURE_COUNT], [f32::MIN_POSITIVE; FEATURE_COUNT]];
    // A black ELP beside a blinding one, in one scene: the exposure normalisation sees both.
    let mut bright = [0.0; FEATURE_COUNT];
    bright[..24].fill(1e9);
    cases.push(bright);
    let mut context_only = [0.0; FEATURE_COUNT];
    context_only[30..].fill(1.0);
    cases.push(context_only);
    for (i, case) in cases.iter().enumerate() {
        let alone = model.score(&[*case]).unwrap();
        assert!(alone[0].is_finite() && (0.0..=1.0).contains(&alone[0]), "case {i} alone: {alone:?}");
    }
    let together = model.score(&cases).unwrap();
    assert!(together.iter().all(|s| s.is_finite() && (0.0..=1.0).contains(s)), "{together:?}");
}

#[test]
fn a_global_exposure_factor_leaves_the_models_selection_unchanged() {
    let (scene, config) = two_rooms_fast();
    let p = place(&scene, &config, Method::All).unwrap();
    let features: Vec<_> = p.selection.candidates.iter().map(|&i| p.features()[i]).collect();
    let mut model = Model::open(None).unwrap();
    let method = Method::Model { rule: lpnn::select::ModelRule::Budget(features.len() / 10), spread: config.select.spread() };
    let kept = |scores: &[f32]| lpnn::select::select(&p.grid, &p.bake.elps, method, None, Some(scores), &lpnn::pipeline::Silent).unwrap().kept;
    let reference = kept(&model.score(&features).unwrap());
    // Irradiance scales with the exposure, variances with its square, the rest not at all.
    for exposure in [1e-4f32, 1e3] {
        let scaled: Vec<_> = features
            .iter()
            .map(|f| {
                let mut g = *f;
                g[..24].iter_mut().for_each(|v| *v *= exposure);
                for i in [24, 27, 28, 29] {
                    g[i] *= exposure * exposure;
                }
                g
            })
            .collect();
        let scores = model.score(&scaled).unwrap();
        assert_eq!(kept(&scores), reference, "exposure {exposure}");
    }
}
