//! Nothing to work with: all-equal costs, one valid ELP, none, an empty scene, no light at all.

use super::*;
use lpnn::pipeline::{place, PlaceError, Placement};
use lpnn::select::{Method, Stop};

const GREEDY: Method = Method::Greedy { stop: Stop { budget: Some(5), max_error: None, threshold: None } };
const FAST: Method = Method::Fast { stop: Stop { budget: Some(5), max_error: None, threshold: None }, round_fraction: 0.05, exact_from: 2.0 };
const METHODS: [Method; 5] = [Method::All, Method::Uniform { budget: 5 }, GREEDY, FAST, Method::LumiProbes { budget: 5 }];

/// A constant white sky of radiance 1 and a volume `min..max` (metres), few rays.
fn sky_settings(min: f64, max: f64) -> Config {
    let mut config = settings(&format!("[volume]\nmin = [{min:?}, {min:?}, {min:?}]\nmax = [{max:?}, {max:?}, {max:?}]\n[trace]\nrays = 8\n[sky]\ncolor = [1.0, 1.0, 1.0]\nintensity = 1.0\n"));
    config.eval.points = 100;
    config.eval.reference_rays = 16;
    config
}

fn error_of(result: Result<Placement, PlaceError>) -> String {
    result.err().map(|e| e.to_string()).unwrap_or_default()
}

/// 2√π: the DC coefficient of a constant radiance of 1.
const DC_PER_RADIANCE: f32 = 3.544_907_7;

#[test]
fn an_empty_scene_without_a_volume_says_there_is_nowhere_to_put_probes() {
    let dir = tempfile::tempdir().unwrap();
    let empty = write_glb(dir.path(), "empty.glb", &GltfBuilder::new());
    for method in METHODS {
        let message = error_of(place(&empty, &settings("[trace]\nrays = 8\n"), method));
        assert!(message.contains("no geometry") && message.contains("[volume]"), "{method:?}: {message}");
    }
    // Given a volume, it is open sky everywhere: every ray escapes and sees radiance 1.
    let p = place(&empty, &sky_settings(-1.0, 1.0), Method::All).unwrap();
    assert_eq!(p.file.probes.len(), 27);
    for probe in &p.file.probes {
        assert!((probe.sh[0] - DC_PER_RADIANCE).abs() < 1e-6 * DC_PER_RADIANCE, "{:?}", probe.sh);
    }
    assert_finite(&p);
}

#[test]
fn a_single_valid_elp_is_kept_or_refused_with_the_reason() {
    let dir = tempfile::tempdir().unwrap();
    let empty = write_glb(dir.path(), "empty.glb", &GltfBuilder::new());
    let config = sky_settings(0.0, 0.5);
    // Greedy and fast have no tetrahedra to decimate by, so they spread their count like uniform.
    for method in [Method::All, Method::Uniform { budget: 5 }, GREEDY, FAST] {
        let p = place(&empty, &config, method).unwrap();
        assert_eq!(p.file.probes.len(), 1, "{method:?}");
        assert_finite(&p);
        // One probe cannot be tetrahedralized; the file says why instead of holding a mesh.
        assert!(p.file.tetrahedra.is_none());
        assert_eq!(p.file.tetrahedra_error.as_deref(), Some("tetrahedralization needs at least 4 distinct probes, got 1"));
    }
    let message = error_of(place(&empty, &config, Method::LumiProbes { budget: 5 }));
    assert!(message.contains("cannot be tetrahedralized") && message.contains("got 1"), "{message}");
}

#[test]
fn zero_valid_elps_give_no_probes_and_say_why() {
    let dir = tempfile::tempdir().unwrap();
    let mut b = GltfBuilder::new();
    b.add_box("solid", [-2.0; 3], [2.0; 3], None);
    let solid = write_glb(dir.path(), "solid.glb", &b);
    // Every ELP is inside the solid box.
    let config = sky_settings(-1.0, 1.0);
    for method in [Method::All, Method::Uniform { budget: 5 }, GREEDY, FAST] {
        let p = place(&solid, &config, method).unwrap();
        assert_eq!((p.file.probes.len(), p.file.elps.valid, p.file.elps.inside_geometry), (0, 0, 27), "{method:?}");
        assert!(p.features().iter().all(|f| f.iter().all(|&v| v == 0.0)), "ELPs inside geometry have zero features");
        assert_eq!(p.file.tetrahedra_error.as_deref(), Some("tetrahedralization needs at least 4 distinct probes, got 0"));
    }
    let message = error_of(place(&solid, &config, Method::LumiProbes { budget: 5 }));
    assert!(message.contains("cannot be tetrahedralized") && message.contains("got 0"), "{message}");
}

/// A closed grey room with no light, no emission and no sky.
fn dark_room(dir: &Path) -> PathBuf {
    let mut b = GltfBuilder::new();
    let grey = b.material(&MaterialDesc::diffuse("grey", [0.6, 0.6, 0.6]));
    let (corners, indices) = inward_box([-2.25; 3], [2.25; 3]);
    add_mesh(&mut b, "walls", Placing::PLAIN, &corners, &indices, grey);
    write_glb(dir, "dark.glb", &b)
}

#[test]
fn a_black_field_has_zero_error_everywhere_and_greedy_thins_its_equal_costs_evenly() {
    let dir = tempfile::tempdir().unwrap();
    let mut config = room_settings(Placing::PLAIN, "");
    config.grid.spacing = 1.0;
    config.eval.points = 200;
    config.eval.reference_rays = 16;
    let p = place(&dark_room(dir.path()), &config, Method::Greedy { stop: Stop::at_budget(20) }).unwrap();
    assert!(!p.plan.shading.enabled && p.plan.shading.reason.contains("nothing emits light"), "{}", p.plan.shading.reason);
    assert_finite(&p);
    // Black against black is no error (SMAPE's 0/0 is defined as 0, relative RMSE's too): the
    // measuring set's two references agree (the placement's own set measures no noise).
    let tracer = lpnn::trace::Tracer::build(&p.scene.triangles);
    let measured = lpnn::pipeline::eval_set(&p.scene, &tracer, &config, &p.plan).unwrap();
    assert_eq!(measured.reference_noise, lpnn::eval::metric::Errors::default());
    assert!(measured.reference.iter().all(|sh| sh.to_array().iter().all(|&c| c == 0.0)));
    let decimation = p.selection.decimation.as_ref().unwrap();
    assert_eq!(decimation.initial_error, 0.0);
    assert!(decimation.removals.iter().all(|r| r.error == 0.0));
    assert_eq!(p.file.probes.len(), 20);
    assert!(decimation.rank.iter().all(|r| (0.0..=1.0).contains(r)), "ranks in [0, 1]");
    let errors = measured.error_of(&p.selection.kept.iter().map(|&i| p.grid.elps[i].position).collect::<Vec<_>>(), &p.selection.kept.iter().map(|&i| p.bake.elps[i].sh).collect::<Vec<_>>()).unwrap();
    assert_eq!(errors, lpnn::eval::metric::Errors::default(), "the kept probes' error, measured apart");
    // Every removal costs exactly 0, so the most crowded probe goes first each time: the kept
    // probes spread over the room. By index alone, the hull corners and the last candidates in
    // grid order would stay, bunched at one end.
    let anchors = lpnn::select::hull_anchors(&p.grid, &p.selection.candidates);
    let by_index: Vec<usize> = p.selection.candidates.iter().copied().filter(|c| !anchors.contains(c)).rev().take(20 - anchors.len()).chain(anchors.iter().copied()).collect();
    let farthest_from = |kept: &[usize]| {
        let position = |i: usize| p.grid.elps[i].position;
        p.selection.candidates.iter().map(|&c| kept.iter().map(|&k| position(c).distance(position(k))).fold(f32::INFINITY, f32::min)).fold(0.0, f32::max)
    };
    let (spread, bunched) = (farthest_from(&p.selection.kept), farthest_from(&by_index));
    assert!(spread < 0.75 * bunched, "every ELP within {spread} m of a kept probe, against {bunched} m by index");
    // Fast's stand-in costs are exactly 0 too: its rounds thin by crowding as well.
    let fast = place(&dark_room(dir.path()), &config, Method::Fast { stop: Stop::at_budget(20), round_fraction: 0.05, exact_from: 2.0 }).unwrap();
    assert_finite(&fast);
    assert_eq!(fast.file.probes.len(), 20);
    assert!(fast.selection.decimation.as_ref().unwrap().removals.iter().all(|r| r.error == 0.0));
    let spread = farthest_from(&fast.selection.kept);
    assert!(spread < 0.75 * bunched, "fast: every ELP within {spread} m of a kept probe, against {bunched} m by index");
}
