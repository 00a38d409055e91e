//! Light from 1e-6 to 1e9, and both in one scene.

use super::*;
use lpnn::features::FeatureVector;
use lpnn::pipeline::{place, Placement};
use lpnn::select::{Method, Stop};

/// Lamp intensities (candela) spanning the range the issue asks for.
const INTENSITIES: [f32; 4] = [1e-6, 1e-2, 1e4, 1e9];
/// The reference lamp: every other intensity is compared with it, scaled.
const REFERENCE_CD: f32 = 1.0;

/// Feature `i`'s power of the light's intensity: irradiance scales with it, variances with its
/// square, occlusion and normal variance not at all (`src/features.rs`).
fn intensity_power(i: usize) -> i32 {
    match i {
        0..=23 => 1,
        24 | 27..=29 => 2,
        _ => 0,
    }
}

/// `features` divided by the powers of `exposure` they scale with.
fn normalised(features: &FeatureVector, exposure: f64) -> Vec<f64> {
    features.iter().enumerate().map(|(i, &f)| f64::from(f) / exposure.powi(intensity_power(i))).collect()
}

/// The largest magnitude of each feature over the ELPs (1 where a feature is zero everywhere).
fn feature_peaks(features: &[FeatureVector]) -> Vec<f64> {
    (0..features[0].len()).map(|i| features.iter().map(|f| f64::from(f[i].abs())).fold(0.0, f64::max)).map(|p| if p > 0.0 { p } else { 1.0 }).collect()
}

fn lit_room(dir: &Path, lamp_cd: f32) -> Placement {
    let at = Placing::PLAIN;
    place(&room(dir, &format!("room_{lamp_cd}.glb"), at, lamp_cd), &room_settings(at, ""), Method::All).unwrap()
}

#[test]
fn light_from_1e_minus_6_to_1e9_candela_scales_sh_and_features_in_proportion() {
    let dir = tempfile::tempdir().unwrap();
    let reference = lit_room(dir.path(), REFERENCE_CD);
    let peaks = feature_peaks(reference.features());
    for cd in INTENSITIES {
        let p = lit_room(dir.path(), cd);
        assert_finite(&p);
        let exposure = f64::from(cd / REFERENCE_CD);
        let (mut worst_sh, mut worst_feature) = (0.0f64, 0.0f64);
        for (a, b) in p.bake.elps.iter().zip(&reference.bake.elps) {
            let peak = b.sh.to_array().iter().fold(0.0f32, |m, c| m.max(c.abs())) as f64;
            for (x, y) in a.sh.to_array().into_iter().zip(b.sh.to_array()) {
                worst_sh = worst_sh.max((f64::from(x) / exposure - f64::from(y)).abs() / peak.max(f64::MIN_POSITIVE));
            }
        }
        let mut worst_context = 0.0f64;
        for (a, b) in p.features().iter().zip(reference.features()) {
            for (i, (x, y)) in normalised(a, exposure).into_iter().zip(normalised(b, 1.0)).enumerate() {
                if i < lpnn::features::PAPER_COUNT {
                    worst_feature = worst_feature.max((x - y).abs() / peaks[i]);
                } else {
                    worst_context = worst_context.max((x - y).abs());
                }
            }
        }
        println!("{cd:e} cd: SH/exposure differs by {worst_sh:.1e} of the peak, normalised features by {worst_feature:.1e}, context features by {worst_context:.1e}");
        // Transport is linear in the light and sums in f64; what is left is the f32 rounding of
        // the stored SH and features (6e-8 relative) and a few f32 operations on them.
        assert!(worst_sh < 1e-6 && worst_feature < 1e-6, "{cd} cd: SH {worst_sh:e}, features {worst_feature:e}");
        // The context features are ratios in [0, 1] of differences of neighbouring features, so
        // that rounding is amplified where neighbours nearly agree: an absolute bound.
        assert!(worst_context < 1e-5, "{cd} cd: context features {worst_context:e}");
    }
}

/// The room lit at `lamp_cd`, placed by greedy (1 m spacing, a small evaluation set).
fn greedy_room(dir: &Path, lamp_cd: f32) -> Placement {
    let at = Placing::PLAIN;
    let mut config = room_settings(at, "");
    config.grid.spacing = 1.0;
    config.eval.points = 300;
    config.eval.reference_rays = 64;
    place(&room(dir, &format!("greedy_{lamp_cd}.glb"), at, lamp_cd), &config, Method::Greedy { stop: Stop::at_budget(20) }).unwrap()
}

#[test]
fn greedy_and_uniform_placement_do_not_depend_on_exposure() {
    let dir = tempfile::tempdir().unwrap();
    let uniform = |p: &Placement| lpnn::select::select(&p.grid, &p.bake.elps, Method::Uniform { budget: 20 }, None, None, &lpnn::pipeline::Silent).unwrap().kept;
    let reference = greedy_room(dir.path(), REFERENCE_CD);
    let reference_decimation = reference.selection.decimation.as_ref().unwrap();
    for cd in [1e-6, 1e9] {
        let p = greedy_room(dir.path(), cd);
        let decimation = p.selection.decimation.as_ref().unwrap();
        // SMAPE compares ratios, so a global factor cancels: the same removals in the same order.
        let order = |d: &lpnn::select::Decimation| d.removals.iter().map(|r| r.index).collect::<Vec<_>>();
        assert_eq!(order(decimation), order(reference_decimation), "{cd} cd: greedy's removal order changed");
        assert_eq!(p.selection.kept, reference.selection.kept);
        // The errors agree to the f32 rounding of the SH they compare (≈ 1e-7 relative).
        let worst = decimation.removals.iter().zip(&reference_decimation.removals).map(|(a, b)| (a.error - b.error).abs()).fold(0.0, f64::max);
        println!("{cd:e} cd: {} removals in the same order; errors differ by {worst:.1e}", decimation.removals.len());
        assert!(worst < 1e-6, "{cd} cd: errors differ by {worst:e}");
        assert!(p.selection.scores.as_ref().unwrap().iter().all(|s| s.is_finite()));
        // Uniform reads positions only.
        assert_eq!(uniform(&p), uniform(&reference));
    }
}

/// Two closed rooms 3.5 m apart, x < 0 and x > 0, each with a lamp of the given intensity.
fn two_rooms(dir: &Path, dim_cd: f32, bright_cd: f32, spacing: f64, method: Method) -> Placement {
    let mut b = GltfBuilder::new();
    let grey = b.material(&MaterialDesc::diffuse("grey", [0.6, 0.6, 0.6]));
    for (name, centre) in [("dim room", -4.0f32), ("bright room", 4.0)] {
        let (corners, indices) = inward_box([centre - 2.25, -2.25, -2.25], [centre + 2.25, 2.25, 2.25]);
        add_mesh(&mut b, name, Placing::PLAIN, &corners, &indices, grey);
    }
    let scene = write_glb(dir, "two_rooms.glb", &b);
    let lamp = |x: f32, cd: f32| format!("[[lights]]\ntype = \"point\"\nposition = [{x:?}, 1.5, 0.25]\nintensity = {cd:e}\n");
    let config = settings(&format!(
        "[volume]\nmin = [-6.0, -2.0, -2.0]\nmax = [6.0, 2.0, 2.0]\n[grid]\nspacing = {spacing:?}\n[trace]\nrays = 32\nbounces = 2\n[eval]\npoints = 300\nreference_rays = 32\n{}{}",
        lamp(-4.0, dim_cd),
        lamp(4.0, bright_cd)
    ));
    place(&scene, &config, method).unwrap()
}

#[test]
fn a_1e9_lamp_beside_a_1e_minus_6_lamp_leaves_the_dim_room_exact() {
    let dir = tempfile::tempdir().unwrap();
    let mixed = two_rooms(dir.path(), 1e-6, 1e9, 0.5, Method::All);
    let dim_only = two_rooms(dir.path(), 1e-6, 0.0, 0.5, Method::All);
    assert_finite(&mixed);
    assert!(mixed.plan.lights.iter().all(|l| l.enabled), "{:?}", mixed.plan.lights);
    let mut n_dim = 0;
    for (i, elp) in mixed.grid.elps.iter().enumerate() {
        let (a, b) = (&mixed.bake.elps[i], &dim_only.bake.elps[i]);
        assert_eq!(a.valid, b.valid);
        if !a.valid || elp.position.x > -1.75 {
            continue;
        }
        n_dim += 1;
        // The bright lamp's shadow rays from the dim room are all blocked and add nothing, so the
        // dim room's light is the same to the bit, not swamped by a sum 1e15 times larger.
        assert_eq!(a.sh, b.sh, "ELP {} in the dim room", elp.id);
        assert_eq!(mixed.features()[i], dim_only.features()[i], "ELP {} in the dim room", elp.id);
        assert!(a.sh.coeffs[0].x > 0.0, "the dim room is lit");
    }
    assert!(n_dim > 100, "{n_dim} valid ELPs in the dim room");
}

#[test]
fn greedy_keeps_probes_in_a_room_1e15_times_dimmer_than_the_other() {
    let dir = tempfile::tempdir().unwrap();
    let p = two_rooms(dir.path(), 1e-6, 1e9, 1.0, Method::Greedy { stop: Stop::at_budget(30) });
    assert_finite(&p);
    let decimation = p.selection.decimation.as_ref().unwrap();
    assert!(decimation.rank.iter().all(|r| r.is_finite()) && decimation.removals.iter().all(|r| r.error.is_finite()));
    let in_dim_room = p.selection.kept.iter().filter(|&&i| p.grid.elps[i].position.x < 0.0).count();
    println!("greedy keeps {in_dim_room} of {} probes in the dim room", p.selection.kept.len());
    // SMAPE is relative, so each room's error counts alike however bright it is, and the rooms
    // are mirror images: about half the probes each. An error in absolute units would leave the
    // dim room its 4 hull corners only.
    assert!(in_dim_room >= 10, "{in_dim_room} probes in the dim room");
}

#[test]
fn a_closed_box_lets_no_sun_in_at_its_concave_corners() {
    // Secondary rays used to skip every surface within MIN_T (0.1 mm) of their origin, so a
    // shading point that close to a wall saw the sun through it. In a 5 cm closed box (walls of
    // zero thickness, the sun outside, forced on past the effects plan, no sky) a few hundred of
    // the 64k paths' vertices lie that close to a wall the sun shines through; none may be lit.
    let dir = tempfile::tempdir().unwrap();
    let mut b = GltfBuilder::new();
    let grey = b.material(&MaterialDesc::diffuse("grey", [0.8, 0.8, 0.8]));
    let (corners, indices) = inward_box([0.0; 3], [0.05; 3]);
    add_mesh(&mut b, "box", Placing::PLAIN, &corners, &indices, grey);
    let scene = write_glb(dir.path(), "box.glb", &b);
    let config = settings(concat!(
        "[volume]\nmin = [0.005, 0.005, 0.005]\nmax = [0.045, 0.045, 0.045]\n[grid]\nspacing = 0.01\n",
        "[trace]\nrays = 1024\nbounces = 1\nforce_effects = true\n",
        "[[lights]]\ntype = \"directional\"\nname = \"sun\"\ndirection = [-0.5, -0.7, -0.4]\nintensity = 1000.0\n",
    ));
    let p = place(&scene, &config, Method::All).unwrap();
    let valid: Vec<_> = p.bake.elps.iter().filter(|e| e.valid).collect();
    assert!(valid.len() == p.bake.elps.len() && valid.len() >= 27, "every ELP of the box is in free space: {} of {}", valid.len(), p.bake.elps.len());
    let lit = valid.iter().filter(|e| e.sh.to_array().iter().any(|&c| c != 0.0)).count();
    assert_eq!(lit, 0, "{lit} of {} ELPs inside a closed box see the sun", valid.len());
}
