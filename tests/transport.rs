//! Light transport against analytic answers, a real Cornell box, determinism across thread
//! counts, and the effects plan's promise that a skipped effect costs nothing and changes nothing.

mod util;

use glam::Vec3;
use lpnn::config::{self, Config, Layer};
use lpnn::pipeline::{place, Placement};
use lpnn::scene::export::{box_mesh, mode, GltfBuilder, LightDesc, MaterialDesc, Transform};
use lpnn::select::Method;
use lpnn::sh::basis;
use std::path::{Path, PathBuf};

/// 2√π: the DC coefficient of a constant radiance of 1.
const DC_PER_RADIANCE: f32 = 3.544_907_7;

fn settings(text: &str) -> Config {
    config::merge([Layer { origin: "test".into(), table: text.parse().unwrap() }]).unwrap()
}

fn write_glb(dir: &Path, name: &str, b: &GltfBuilder) -> PathBuf {
    let path = dir.join(name);
    std::fs::write(&path, b.to_glb()).unwrap();
    path
}

/// ELP lattice id `id` of a placement.
fn elp(p: &Placement, id: [i32; 3]) -> &lpnn::transport::ElpLight {
    &p.bake.elps[p.grid.index(glam::IVec3::from(id)).expect("in the grid")]
}

/// A closed box seen from inside: its faces turned inward.
fn inward_box(b: &mut GltfBuilder, half: f32, material: usize) {
    let (positions, mut indices) = box_mesh([-half; 3], [half; 3]);
    indices.chunks_exact_mut(3).for_each(|t| t.swap(1, 2));
    let mesh = b.mesh("furnace", &positions, Some(&indices), mode::TRIANGLES, Some(material));
    b.node("furnace", Transform::Identity, Some(mesh), None, &[]);
}

fn furnace(dir: &Path, albedo: f32, emission: f32) -> PathBuf {
    let mut b = GltfBuilder::new();
    let m = b.material(&MaterialDesc { name: "furnace".into(), base_color: [albedo, albedo, albedo, 1.0], emissive: [emission; 3], emissive_strength: None, double_sided: false });
    inward_box(&mut b, 1.0, m);
    write_glb(dir, "furnace.glb", &b)
}

#[test]
fn furnace_radiance_is_the_geometric_series_of_the_albedo() {
    let dir = tempfile::tempdir().unwrap();
    let scene = furnace(dir.path(), 0.5, 1.0);
    let base = "[volume]\nmin = [-0.5, -0.5, -0.5]\nmax = [0.5, 0.5, 0.5]\n[grid]\nspacing = 0.5\n[trace]\nrays = 64\n";
    for bounces in [0u32, 1, 3, 20] {
        let p = place(&scene, &settings(&format!("{base}bounces = {bounces}")), Method::All).unwrap();
        let expected: f64 = (0..=bounces).map(|k| 0.5f64.powi(k as i32)).sum();
        assert_eq!(p.file.elps.valid, 27, "every ELP is inside the furnace, in free space");
        for light in &p.bake.elps {
            let radiance = light.sh.coeffs[0] / DC_PER_RADIANCE;
            // A bounce from within MIN_T of a corner can start behind the adjacent wall and leave
            // the box (the price of not hitting the surface a ray leaves): a few 1e-5 are lost.
            assert!((radiance.x as f64 - expected).abs() < 1e-4 * expected, "{bounces} bounces: {radiance} vs {expected}");
            assert_eq!(radiance.x, radiance.z, "a grey furnace is grey");
            let irradiance = light.sh.irradiance(Vec3::Y).x as f64;
            assert!((irradiance - std::f64::consts::PI * expected).abs() < 0.02 * expected, "E = πL: {irradiance}");
        }
    }
    // Le / (1 − ρ) = 2 as the bounces grow; auto stops where its rule says and reports it.
    let p = place(&scene, &settings(&format!("{base}bounces = \"auto\"")), Method::All).unwrap();
    assert_eq!(p.plan.bounces.count, 5, "{}", p.plan.bounces.reason);
    assert!(p.plan.bounces.reason.contains("bounce 6 would add"), "{}", p.plan.bounces.reason);
    let radiance = (elp(&p, [0, 0, 0]).sh.coeffs[0] / DC_PER_RADIANCE).x as f64;
    let truncated: f64 = (0..=5).map(|k| 0.5f64.powi(k)).sum();
    assert!((radiance - truncated).abs() < 1e-4 * truncated, "{radiance} vs {truncated}");
    assert!((2.0 - radiance) / 2.0 < 0.02, "within 2 % of the infinite-bounce answer (the next bounce adds < 1 %)");
}

#[test]
fn a_point_light_in_empty_space_projects_as_an_inverse_square_delta() {
    let dir = tempfile::tempdir().unwrap();
    let scene = write_glb(dir.path(), "empty.glb", &GltfBuilder::new());
    let light = [0.5f32, 0.25, 0.1];
    let config = settings(&format!(
        "[volume]\nmin = [-1.0, -1.0, -1.0]\nmax = [2.0, 1.0, 1.0]\n[trace]\nrays = 16\n\
         [[lights]]\ntype = \"point\"\nposition = [{}, {}, {}]\nintensity = 50.0\ncolor = [1.0, 0.5, 0.25]",
        light[0], light[1], light[2]
    ));
    let p = place(&scene, &config, Method::All).unwrap();
    assert!(!p.plan.sky.enabled && !p.plan.emission.enabled);
    for id in [[0, 0, 0], [2, 1, -1], [-1, -1, 1]] {
        let offset = Vec3::from(light) - glam::IVec3::from(id).as_vec3();
        let e = 50.0 / offset.length_squared();
        let y = basis(offset.normalize());
        let sh = &elp(&p, id).sh;
        for (i, y_i) in y.iter().enumerate() {
            let expected = Vec3::new(1.0, 0.5, 0.25) * e * *y_i;
            assert!((sh.coeffs[i] - expected).abs().max_element() < 1e-5 * e, "ELP {id:?} coefficient {i}: {} vs {expected}", sh.coeffs[i]);
        }
    }
    assert_eq!(p.bake.work.bounce_rays, 0, "nothing to bounce off");
}

#[test]
fn cornell_box_bleeds_red_and_green_and_excludes_the_blocks() {
    let Some(scenes) = util::shared_scenes("cornell_box_bleeds_red_and_green_and_excludes_the_blocks") else { return };
    let dir = tempfile::tempdir().unwrap();
    // The box is modelled in millimetres; light it with a lamp under the ceiling as well.
    let scene = dir.path().join("CornellBox.glb");
    std::fs::copy(scenes.join("bevy_CornellBox/CornellBox.glb"), &scene).unwrap();
    std::fs::write(
        dir.path().join("CornellBox.lpnn.toml"),
        "unit_scale = 0.001\n[grid]\nspacing = 0.05\n[trace]\nrays = 128\nbounces = 2\n\
         [[lights]]\ntype = \"point\"\nposition = [-278.0, 500.0, -280.0]\nintensity = 2.0\n",
    )
    .unwrap();
    let (config, layers) = config::for_scene(&scene, None, None).unwrap();
    assert_eq!(layers.len(), 1, "the side-car is found next to the scene");
    let p = place(&scene, &config, Method::All).unwrap();

    // Which side is red comes from the file, not from this test.
    let wall_x = |name: &str| {
        let m = p.scene.materials.iter().position(|m| m.name.contains(name)).unwrap() as u32;
        let xs: Vec<f32> = p.scene.triangles.iter().filter(|t| t.material == m).flat_map(|t| t.v.map(|v| v.x)).collect();
        xs.iter().sum::<f32>() / xs.len() as f32
    };
    let (red_x, green_x) = (wall_x("red"), wall_x("green"));
    let redness = |near_x: f32| {
        let (mut r, mut g, mut n) = (0.0, 0.0, 0);
        for (e, light) in p.grid.elps.iter().zip(&p.bake.elps) {
            if light.valid && (e.position.x - near_x).abs() < 0.08 {
                r += light.sh.coeffs[0].x;
                g += light.sh.coeffs[0].y;
                n += 1;
            }
        }
        assert!(n > 5, "ELPs near x = {near_x}");
        r / g
    };
    let (near_red, near_green) = (redness(red_x + 0.5 * (green_x - red_x).signum() * 0.1), redness(green_x - 0.5 * (green_x - red_x).signum() * 0.1));
    assert!(near_red > 1.1 * near_green, "R/G near the red wall {near_red} vs near the green wall {near_green}");
    // ELPs inside the two blocks see their (closed, double-sided) insides and are excluded.
    let in_blocks = p.bake.elps.iter().filter(|l| !l.valid).count();
    assert!(in_blocks >= 4, "{in_blocks} ELPs excluded");
    assert_eq!(p.file.elps.inside_geometry, in_blocks);
    assert_eq!(p.file.probes.len(), p.file.elps.valid);
}

/// The probe file with the `run` section (timings, threads) removed.
fn result_json(p: &Placement) -> serde_json::Value {
    let mut v: serde_json::Value = serde_json::from_slice(&p.file.to_json()).unwrap();
    v.as_object_mut().unwrap().remove("run");
    v
}

#[test]
fn output_is_identical_for_one_and_two_threads() {
    let scene = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("examples/two_rooms.glb");
    let (mut config, _) = config::for_scene(&scene, None, None).unwrap();
    config.trace.rays = 48;
    config.trace.bounces = lpnn::config::Bounces::Fixed(2);
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        pool.install(|| place(&scene, &config, Method::Uniform { budget: 200 }).unwrap())
    };
    let (one, two) = (run(1), run(2));
    assert_eq!(one.file.run.threads, 1);
    assert_eq!(two.file.run.threads, 2);
    assert!(result_json(&one) == result_json(&two), "probe files differ between 1 and 2 threads");
    assert_eq!(one.features(), two.features());
    assert_eq!(one.file.probes.len(), 200);
}

/// A grey room with one point light: no emission, no sky, no spot, nothing coloured.
fn plain_room(dir: &Path, light_range: Option<f32>) -> PathBuf {
    let mut b = GltfBuilder::new();
    let grey = b.material(&MaterialDesc::diffuse("grey", [0.6, 0.6, 0.6]));
    inward_box(&mut b, 2.0, grey);
    b.add_box("block", [-0.5, -2.0, -0.5], [0.5, -1.0, 0.5], Some(grey));
    let lamp = b.light("lamp", &LightDesc::Point { color: [1.0, 1.0, 1.0], intensity: 30.0, range: None });
    b.node("lamp", Transform::translation([0.3, 1.5, 0.2]), None, Some(lamp), &[]);
    if let Some(range) = light_range {
        // A light whose range ends before the room: it cannot matter.
        let far = b.light("far lamp", &LightDesc::Point { color: [1.0, 0.2, 0.2], intensity: 1000.0, range: Some(range) });
        b.node("far lamp", Transform::translation([50.0, 0.0, 0.0]), None, Some(far), &[]);
    }
    write_glb(dir, "room.glb", &b)
}

#[test]
fn skipped_effects_cost_nothing_and_change_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let scene = plain_room(dir.path(), Some(10.0));
    let base = "[volume]\nmin = [-1.5, -1.5, -1.5]\nmax = [1.5, 1.5, 1.5]\n[grid]\nspacing = 0.5\n[trace]\nrays = 64\nbounces = 2\n";
    let planned = place(&scene, &settings(base), Method::All).unwrap();
    let forced = place(&scene, &settings(&format!("{base}force_effects = true")), Method::All).unwrap();

    let plan = &planned.plan;
    assert!(!plan.emission.enabled && !plan.sky.enabled && !plan.spot_cones.enabled, "{:#?}", plan);
    assert_eq!(plan.lights.iter().map(|l| l.enabled).collect::<Vec<_>>(), [true, false], "the far lamp is out of reach");
    assert!(plan.lights[1].reason.contains("range"), "{}", plan.lights[1].reason);
    assert_eq!(plan.channels, lpnn::transport::plan::Channels::Luminance, "{}", plan.channels_reason);

    let (w, f) = (&planned.bake.work, &forced.bake.work);
    assert_eq!((w.emission_terms, w.sky_terms, w.spot_cone_tests, w.shadow_rays[1], w.channels), (0, 0, 0, 0, 1));
    assert!(f.emission_terms > 0 && f.shadow_rays[1] == 0 && f.channels == 3, "forced on, the same work shows up: {f:?}");
    assert_eq!(w.primary_rays, f.primary_rays);

    // The far lamp never reaches a surface, the room is grey: identical light, bit for bit.
    for (a, b) in planned.bake.elps.iter().zip(&forced.bake.elps) {
        assert_eq!(a.sh, b.sh);
    }
    assert_eq!(planned.features(), forced.features());
}

#[test]
fn a_scene_without_light_is_black_and_finite() {
    let dir = tempfile::tempdir().unwrap();
    let mut b = GltfBuilder::new();
    let grey = b.material(&MaterialDesc::diffuse("grey", [0.6, 0.6, 0.6]));
    inward_box(&mut b, 2.0, grey);
    let scene = write_glb(dir.path(), "dark.glb", &b);
    let p = place(&scene, &settings("[grid]\nspacing = 0.5\n[trace]\nrays = 32\n"), Method::All).unwrap();
    assert!(!p.plan.shading.enabled, "{}", p.plan.shading.reason);
    assert!(p.plan.shading.reason.contains("nothing emits light"));
    assert_eq!(p.bake.work.bounce_rays + p.bake.work.shadow_rays.iter().sum::<u64>(), 0);
    assert!(p.file.elps.valid > 0);
    for (light, f) in p.bake.elps.iter().zip(p.features()) {
        assert!(light.sh.to_array().iter().all(|&c| c == 0.0));
        assert!(f.iter().all(|v| v.is_finite()), "{f:?}");
    }
    // Occlusion still works in the dark: from inside the 4 m room everything is within 10 m.
    let interior = p.grid.elps.iter().zip(p.features()).filter(|(e, _)| e.position.abs().max_element() < 1.9);
    assert!(interior.clone().count() > 100);
    assert!(interior.into_iter().all(|(_, f)| f[26] == 1.0));
}

#[test]
fn spot_cones_and_direct_probe_light_follow_the_settings() {
    let dir = tempfile::tempdir().unwrap();
    let scene = write_glb(dir.path(), "empty.glb", &GltfBuilder::new());
    let rig = "[volume]\nmin = [-2.0, 0.0, 0.0]\nmax = [2.0, 0.0, 0.0]\n[trace]\nrays = 8\n\
               [[lights]]\ntype = \"spot\"\nposition = [0.0, 2.0, 0.0]\ndirection = [0.0, -1.0, 0.0]\nintensity = 40.0\ninner_cone = 0.3\nouter_cone = 0.6\n";
    let p = place(&scene, &settings(rig), Method::All).unwrap();
    assert!(p.plan.spot_cones.enabled);
    // Straight below: full intensity, 40 / 2² = 10; 2 m to the side is outside the cone.
    let below = elp(&p, [0, 0, 0]).sh.coeffs[0].x;
    assert!((below - 10.0 * basis(Vec3::Y)[0]).abs() < 1e-5, "{below}");
    assert_eq!(elp(&p, [2, 0, 0]).sh.coeffs[0].x, 0.0);
    assert!(p.bake.work.spot_cone_tests > 0);
    let mut indirect_only = settings(rig);
    indirect_only.trace.probe_light = lpnn::config::ProbeLight::Indirect;
    let indirect = place(&scene, &indirect_only, Method::All).unwrap();
    assert!(!indirect.plan.probe_direct_light.enabled);
    assert_eq!(elp(&indirect, [0, 0, 0]).sh.coeffs[0].x, 0.0, "only indirect light: nothing in empty space");
}

#[test]
fn deringing_keeps_a_lone_directional_light_non_negative_and_reports_its_cost() {
    let dir = tempfile::tempdir().unwrap();
    let scene = write_glb(dir.path(), "empty.glb", &GltfBuilder::new());
    let rig = "[volume]\nmin = [0.0, 0.0, 0.0]\nmax = [1.0, 0.0, 0.0]\n[trace]\nrays = 8\n\
               [[lights]]\ntype = \"directional\"\ndirection = [0.3, -1.0, 0.2]\nintensity = 1000.0\n";
    let normals = lpnn::sampling::fibonacci_sphere(4096);
    let min_irradiance = |p: &Placement| {
        p.file.probes.iter().flat_map(|probe| {
            let sh = lpnn::sh::Sh9Rgb::from_array(probe.sh);
            normals.iter().map(move |&n| sh.irradiance(n).min_element())
        }).fold(f32::INFINITY, f32::min)
    };
    let raw = place(&scene, &settings(rig), Method::All).unwrap();
    assert!(raw.file.deringing.is_none());
    assert!(min_irradiance(&raw) < -10.0, "L2 SH of a delta rings negative behind the probe");
    let mut config = settings(rig);
    config.output.dering = true;
    let windowed = place(&scene, &config, Method::All).unwrap();
    assert!(min_irradiance(&windowed) >= 0.0, "{}", min_irradiance(&windowed));
    let report = windowed.file.deringing.as_ref().unwrap();
    assert_eq!(report.probes_windowed, 2);
    assert!((report.max_peak_irradiance_loss - 0.206).abs() < 0.01, "{report:?}");
}
