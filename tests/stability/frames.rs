//! The same level in other units and far from the origin.

use super::*;
use lpnn::grid::Elp;
use lpnn::pipeline::{place, Placement};
use lpnn::select::Method;
use lpnn::trace::Tracer;
use lpnn::transport::{self, Bake};

/// Probe positions in metres relative to the level, and their SH, from a placement written with `at`.
fn probes_in_metres(p: &Placement, at: Placing) -> Vec<(DVec3, Sh9Rgb)> {
    p.file.probes.iter().map(|probe| (DVec3::from(probe.position) * at.unit_scale - at.offset_m, Sh9Rgb::from_array(probe.sh))).collect()
}

fn probe_sh(probes: &[(DVec3, Sh9Rgb)]) -> Vec<Sh9Rgb> {
    probes.iter().map(|(_, sh)| *sh).collect()
}

fn bake_sh(bake: &Bake) -> Vec<Sh9Rgb> {
    bake.elps.iter().map(|e| e.sh).collect()
}

/// Where `uniform` would put 40 probes on this bake, metres relative to the level.
fn uniform_positions(p: &Placement, at: Placing) -> Vec<DVec3> {
    let selection = lpnn::select::select(&p.grid, &p.bake.elps, Method::Uniform { budget: 40 }, None, None, &lpnn::pipeline::Silent).unwrap();
    selection.kept.iter().map(|&i| p.scene.frame.to_world(p.grid.elps[i].position) * at.unit_scale - at.offset_m).collect()
}

/// The same lattice points, up to the f64 rounding of converting units back to metres.
fn assert_same_positions(a: impl IntoIterator<Item = DVec3>, b: impl IntoIterator<Item = DVec3>, what: &str) {
    let (a, b): (Vec<DVec3>, Vec<DVec3>) = (a.into_iter().collect(), b.into_iter().collect());
    assert_eq!(a.len(), b.len(), "{what}: count");
    for (x, y) in a.iter().zip(&b) {
        assert!((*x - *y).length() < 1e-9, "{what}: {x} m vs {y} m");
    }
}

#[test]
fn millimetre_and_ten_kilometre_units_give_the_same_probes_and_sh() {
    let dir = tempfile::tempdir().unwrap();
    let base_at = Placing::PLAIN;
    let base = place(&room(dir.path(), "m.glb", base_at, 30.0), &room_settings(base_at, ""), Method::All).unwrap();
    let base_probes = probes_in_metres(&base, base_at);
    for unit_scale in [1e-3, 1e4] {
        let at = Placing { unit_scale, ..Placing::PLAIN };
        let p = place(&room(dir.path(), &format!("{unit_scale}.glb"), at, 30.0), &room_settings(at, ""), Method::All).unwrap();
        assert_finite(&p);
        let probes = probes_in_metres(&p, at);
        assert_same_positions(probes.iter().map(|p| p.0), base_probes.iter().map(|p| p.0), &format!("unit_scale {unit_scale}: probes"));
        let diff = light_difference(&probe_sh(&probes), &probe_sh(&base_probes));
        println!("unit_scale {unit_scale}: light differs by {diff:.2e}");
        // The file's f32 coordinates may round one ulp apart (6e-8 relative) once scaled; that
        // moves hit points by < 1e-6 m and the light by about as much, far inside 1e-5.
        assert!(diff < 1e-5, "unit_scale {unit_scale}: SH differ by {diff:.2e}");
        assert_same_positions(uniform_positions(&p, at), uniform_positions(&base, base_at), &format!("unit_scale {unit_scale}: uniform placement"));
    }
}

#[test]
fn a_level_a_million_metres_from_the_origin_gives_the_same_probes_and_sh() {
    let dir = tempfile::tempdir().unwrap();
    let base_at = Placing::PLAIN;
    let base = place(&room(dir.path(), "near.glb", base_at, 30.0), &room_settings(base_at, ""), Method::All).unwrap();
    let reseeded = place(&room(dir.path(), "near.glb", base_at, 30.0), &room_settings(base_at, "seed = 1\n"), Method::All).unwrap();
    let far_at = Placing { offset_m: DVec3::new(1e6, -1e6, 1e6), ..Placing::PLAIN };
    let far = place(&room(dir.path(), "far.glb", far_at, 30.0), &room_settings(far_at, ""), Method::All).unwrap();
    assert_finite(&far);
    let (base_probes, far_probes) = (probes_in_metres(&base, base_at), probes_in_metres(&far, far_at));
    assert_same_positions(far_probes.iter().map(|p| p.0), base_probes.iter().map(|p| p.0), "probes");
    let noise = light_difference(&probe_sh(&probes_in_metres(&reseeded, base_at)), &probe_sh(&base_probes));
    let diff = light_difference(&probe_sh(&far_probes), &probe_sh(&base_probes));
    // Traced far away with the near ELPs' lattice ids, so both use the same random numbers.
    let same_ids: Vec<Elp> = base.grid.elps.iter().zip(&far.grid.elps).map(|(near, far)| Elp { id: near.id, position: far.position }).collect();
    let far_config = room_settings(far_at, "");
    let retraced = transport::bake_points(&far.scene, &Tracer::build(&far.scene.triangles), &same_ids, &far_config, &far.plan, &|| ());
    let precision = light_difference(&bake_sh(&retraced), &bake_sh(&base.bake));
    println!("1e6 m: light differs by {diff:.2e} (seed-to-seed noise {noise:.2e}); with the same random numbers {precision:.2e}");
    // The lattice ids differ, so the random numbers do: the placement is another draw of the same
    // estimate, as far from the near one as a second seed is (RMS over ~720 probes × 14 normals, so
    // the ratio concentrates near 1; 1.25 allows for that spread and nothing more).
    assert!(diff < 1.25 * noise, "far {diff:.2e} vs seed noise {noise:.2e}");
    // With the same random numbers only f32 precision in the local frame (the room sits 64 m
    // from the snapped origin: 8e-6 m steps) separates them.
    assert!(precision < 1e-5, "same random numbers, SH differ by {precision:.2e}");
    assert_same_positions(uniform_positions(&far, far_at), uniform_positions(&base, base_at), "uniform placement");
}
