//! The glTF loader: hand-built files with known answers, every third-party scene, and every kind of
//! bad input the loader promises to explain instead of crashing on.

mod util;

use glam::Vec3;
use lpnn::scene::export::{mode, GltfBuilder, LightDesc, MaterialDesc, Transform};
use lpnn::scene::gltf::{load, SceneErrorKind};
use lpnn::scene::{LightKind, Scene};
use serde_json::{json, Value};
use std::path::{Path, PathBuf};

const QUAD: [[f32; 3]; 4] = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [1.0, 1.0, 0.0]];
const QUAD_INDICES: [u32; 6] = [0, 1, 2, 2, 1, 3];
const TRIANGLE: [[f32; 3]; 3] = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]];
const S45: f32 = std::f32::consts::FRAC_1_SQRT_2;

fn write(dir: &Path, name: &str, bytes: &[u8]) -> PathBuf {
    let path = dir.join(name);
    std::fs::write(&path, bytes).unwrap();
    path
}

fn assert_close(a: Vec3, b: Vec3, what: &str) {
    assert!((a - b).abs().max_element() < 1e-5, "{what}: {a} != {b}");
}

fn normal(scene: &Scene, i: usize) -> Vec3 {
    scene.triangles[i].normal_raw().normalize()
}

/// Every feature the loader handles, with the answer worked out by hand.
fn reference_scene() -> GltfBuilder {
    let mut b = GltfBuilder::new();
    let red = b.material(&MaterialDesc {
        name: "glowing red".into(),
        base_color: [0.8, 0.2, 0.1, 1.0],
        emissive: [1.0, 0.5, 0.0],
        emissive_strength: Some(7.5),
        double_sided: true,
    });
    // Nested TRS: root T(10,0,0)·S(2) → child T(0,1,0)·R(90° about +Y) → quad.
    let quad = b.mesh("quad", &QUAD, Some(&QUAD_INDICES), mode::TRIANGLES, Some(red));
    let child = b.node("child", Transform::Trs { translation: [0.0, 1.0, 0.0], rotation: [0.0, S45, 0.0, S45], scale: [1.0; 3] }, Some(quad), None, &[]);
    b.node("root", Transform::Trs { translation: [10.0, 0.0, 0.0], rotation: [0.0, 0.0, 0.0, 1.0], scale: [2.0; 3] }, None, None, &[child]);
    // Matrix node: non-uniform scale (1, 2, 3) and translation (5, 5, 5), column-major.
    let tri = b.mesh("triangle", &TRIANGLE, None, mode::TRIANGLES, None);
    let matrix = [1.0, 0.0, 0.0, 0.0, 0.0, 2.0, 0.0, 0.0, 0.0, 0.0, 3.0, 0.0, 5.0, 5.0, 5.0, 1.0];
    b.node("matrix", Transform::Matrix(matrix), Some(tri), None, &[]);
    // Mirror in x: the winding must flip so the front stays +z.
    b.node("mirrored", Transform::Trs { translation: [0.0, 0.0, 20.0], rotation: [0.0, 0.0, 0.0, 1.0], scale: [-1.0, 1.0, 1.0] }, Some(tri), None, &[]);
    // A strip and a fan in the xz plane, both facing +y.
    let strip = b.mesh("strip", &[[0.0, 0.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [1.0, 0.0, 1.0], [2.0, 0.0, 0.0]], None, mode::TRIANGLE_STRIP, None);
    b.node("strip", Transform::translation([0.0, -5.0, 0.0]), Some(strip), None, &[]);
    let fan = b.mesh("fan", &[[0.0, 0.0, 0.0], [1.0, 0.0, 1.0], [1.0, 0.0, -1.0], [-1.0, 0.0, -1.0], [-1.0, 0.0, 1.0]], None, mode::TRIANGLE_FAN, None);
    b.node("fan", Transform::translation([0.0, -6.0, 0.0]), Some(fan), None, &[]);
    // Points and lines are skipped.
    let points = b.mesh("points", &TRIANGLE, None, mode::POINTS, None);
    let lines = b.mesh("lines", &TRIANGLE, None, mode::LINES, None);
    b.node("points", Transform::Identity, Some(points), None, &[]);
    b.node("lines", Transform::Identity, Some(lines), None, &[]);
    // Lights: they shine down their node's local −Z.
    let bulb = b.light("bulb", &LightDesc::Point { color: [1.0, 0.9, 0.8], intensity: 25.0, range: Some(10.0) });
    let spot = b.light("spot", &LightDesc::Spot { color: [0.5, 0.5, 1.0], intensity: 300.0, range: None, inner_cone: 0.2, outer_cone: 0.6 });
    let sun = b.light("sun", &LightDesc::Directional { color: [1.0, 1.0, 0.9], intensity: 1000.0 });
    b.node("bulb", Transform::translation([1.0, 3.0, 2.0]), None, Some(bulb), &[]);
    b.node("spot", Transform::Trs { translation: [0.0, 4.0, 0.0], rotation: [-S45, 0.0, 0.0, S45], scale: [1.0; 3] }, None, Some(spot), &[]);
    b.node("sun", Transform::Identity, None, Some(sun), &[]);
    b
}

fn check_reference(scene: &Scene) {
    // 2 (quad) + 1 (matrix) + 1 (mirrored) + 3 (strip) + 3 (fan); points and lines skipped.
    assert_eq!(scene.triangles.len(), 10);
    assert!(scene.warnings.iter().any(|w| w.contains("skipped 2 point/line")), "{:?}", scene.warnings);
    let world = |i: usize, k: usize| scene.frame.to_world(scene.triangles[i].v[k]).as_vec3();

    // Quad: local (1,0,0) → R → (0,0,−1) → +(0,1,0) → ×2 → +(10,0,0) = (10,2,−2).
    assert_close(world(0, 0), Vec3::new(10.0, 2.0, 0.0), "quad v0");
    assert_close(world(0, 1), Vec3::new(10.0, 2.0, -2.0), "quad v1");
    assert_close(world(0, 2), Vec3::new(10.0, 4.0, 0.0), "quad v2");
    assert_close(world(1, 2), Vec3::new(10.0, 4.0, -2.0), "quad v3");
    // Its front (+z locally) turns to +x.
    assert_close(normal(scene, 0), Vec3::X, "quad normal");
    assert_close(normal(scene, 1), Vec3::X, "quad normal");

    assert_eq!(world(2, 1), Vec3::new(6.0, 5.0, 5.0));
    assert_eq!(world(2, 2), Vec3::new(5.0, 7.0, 5.0));
    assert_close(normal(scene, 2), Vec3::Z, "matrix triangle normal");

    assert_close(normal(scene, 3), Vec3::Z, "mirrored triangle keeps facing +z");
    let mirrored: Vec<Vec3> = (0..3).map(|k| world(3, k)).collect();
    assert!(mirrored.contains(&Vec3::new(-1.0, 0.0, 20.0)) && mirrored.contains(&Vec3::new(0.0, 1.0, 20.0)));

    for i in 4..10 {
        assert_close(normal(scene, i), Vec3::Y, &format!("strip/fan triangle {i} faces +y"));
    }
    assert_close(world(4, 0), Vec3::new(0.0, -5.0, 0.0), "strip v0");

    // Materials: the red one, then glTF's default for primitives without one.
    assert_eq!(scene.materials.len(), 2);
    let red = &scene.materials[0];
    assert_eq!((red.name.as_str(), red.albedo, red.emission, red.double_sided), ("glowing red", Vec3::new(0.8, 0.2, 0.1), Vec3::new(7.5, 3.75, 0.0), true));
    assert_eq!(scene.triangles[0].material, 0);
    assert_eq!(scene.materials[scene.triangles[2].material as usize].albedo, Vec3::ONE);
    assert!(!scene.materials[1].double_sided);

    assert_eq!(scene.lights.len(), 3);
    let bulb = &scene.lights[0];
    assert_eq!((bulb.kind, bulb.intensity, bulb.range, bulb.color), (LightKind::Point, 25.0, Some(10.0), Vec3::new(1.0, 0.9, 0.8)));
    assert_eq!(scene.frame.to_world(bulb.position).as_vec3(), Vec3::new(1.0, 3.0, 2.0));
    let spot = &scene.lights[1];
    assert_eq!(spot.kind, LightKind::Spot { inner_cone: 0.2, outer_cone: 0.6 });
    assert_eq!((spot.intensity, spot.range), (300.0, None));
    assert_close(spot.direction, Vec3::NEG_Y, "spot points down");
    let sun = &scene.lights[2];
    assert_eq!((sun.kind, sun.intensity), (LightKind::Directional, 1000.0));
    assert_eq!(sun.direction, Vec3::NEG_Z);
}

#[test]
fn embedded_gltf_loads_exactly() {
    let dir = tempfile::tempdir().unwrap();
    let path = write(dir.path(), "reference.gltf", &reference_scene().to_embedded_gltf());
    check_reference(&load(&path, 1.0).unwrap());
}

#[test]
fn glb_and_external_bin_load_the_same() {
    let dir = tempfile::tempdir().unwrap();
    let glb = write(dir.path(), "reference.glb", &reference_scene().to_glb());
    check_reference(&load(&glb, 1.0).unwrap());
    let gltf = dir.path().join("split.gltf");
    reference_scene().write_gltf_with_bin(&gltf).unwrap();
    assert!(dir.path().join("split.bin").is_file());
    check_reference(&load(&gltf, 1.0).unwrap());
}

#[test]
fn unit_scale_converts_geometry_and_ranges_to_metres() {
    let dir = tempfile::tempdir().unwrap();
    let path = write(dir.path(), "cm.glb", &reference_scene().to_glb());
    let scene = load(&path, 0.01).unwrap();
    let metres = scene.frame.to_world(scene.triangles[2].v[1]) * scene.frame.unit_scale;
    assert!((metres.as_vec3() - Vec3::new(0.06, 0.05, 0.05)).length() < 1e-6);
    assert_eq!(scene.lights[0].range, Some(0.1));
}

#[test]
fn a_level_far_from_the_origin_keeps_precision() {
    let mut b = GltfBuilder::new();
    let quad = b.mesh("quad", &QUAD, Some(&QUAD_INDICES), mode::TRIANGLES, None);
    b.node("far", Transform::Matrix([1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 1.0e6, 0.0, 1.0e6, 1.0]), Some(quad), None, &[]);
    let dir = tempfile::tempdir().unwrap();
    let scene = load(&write(dir.path(), "far.glb", &b.to_glb()), 1.0).unwrap();
    // Local coordinates are small, so a unit quad stays a unit quad in f32.
    assert!(scene.bounds.max.abs().max_element() < 300.0, "{:?}", scene.bounds);
    assert_eq!(scene.bounds.size(), Vec3::new(1.0, 1.0, 0.0));
    assert_eq!(scene.frame.to_world(scene.triangles[0].v[0]).x, 1.0e6);
}

// ---- every third-party scene ----------------------------------------------------------------

#[test]
fn every_shared_scene_loads_with_its_triangle_count() {
    let Some(scenes) = util::shared_scenes("every_shared_scene_loads_with_its_triangle_count") else { return };
    // Counts from shared/scenes/README.md; Cornell box (fazil47) is cornell-box.glb.
    let expected = [
        ("godot_zdm2/zdm2.glb", 58_772, 0),
        ("sauerbraten_pandora/pandora.glb", 60_810, 0),
        ("littlest_tokyo/LittlestTokyo_untextured.glb", 141_802, 0),
        ("godot_room/room.glb", 63_720, 0),
        ("godot_living_room/living_room.glb", 5_088, 0),
        ("godot_truck_town/town_model_untextured.glb", 30_477, 0),
        ("khronos_LightsPunctualLamp/LightsPunctualLamp.gltf", 6_000, 5),
        ("khronos_EmissiveStrengthTest/EmissiveStrengthTest.gltf", 90, 0),
        ("bevy_MixedLightingExample/MixedLightingExample.gltf", 40_898, 1),
        ("bevy_DepthOfFieldExample/DepthOfFieldExample.glb", 10_610, 1),
        ("bevy_VolumetricFogExample/VolumetricFogExample.glb", 360, 1),
        ("bevy_CornellBox/CornellBox.glb", 36, 0),
        ("bevy_IrradianceVolumeExample/IrradianceVolumeExample.glb", 32, 0),
        ("bevy_cubes/Cubes.glb", 36, 1),
        ("fazil47_cornell_box/cornell-box.glb", 1_040, 0),
    ];
    for (file, triangles, lights) in expected {
        let scene = load(&scenes.join(file), 1.0).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!((scene.triangles.len(), scene.lights.len()), (triangles, lights), "{file}");
        assert!(scene.triangles.iter().all(|t| t.v.iter().all(|v| v.is_finite())), "{file}");
    }
    // Known facts that check materials and light units on real files.
    let lamp = load(&scenes.join("khronos_LightsPunctualLamp/LightsPunctualLamp.gltf"), 1.0).unwrap();
    let mut intensities: Vec<f32> = lamp.lights.iter().map(|l| l.intensity).collect();
    intensities.sort_by(f32::total_cmp);
    assert_eq!(intensities, [1.5, 15.0, 80.0, 80.0, 180.0]);
    assert!(lamp.materials.iter().any(|m| m.is_emissive()), "the lamp has emissive textures");
    let emissive = load(&scenes.join("khronos_EmissiveStrengthTest/EmissiveStrengthTest.gltf"), 1.0).unwrap();
    let strongest = emissive.materials.iter().map(|m| m.emission.max_element()).fold(0.0, f32::max);
    assert!(strongest > 14.0, "KHR_materials_emissive_strength 16 × emissiveFactor 0.9: {strongest}");
    let cornell = load(&scenes.join("bevy_CornellBox/CornellBox.glb"), 1.0).unwrap();
    assert!(cornell.materials.iter().any(|m| m.albedo.x > 2.0 * m.albedo.y), "a red wall");
    assert!(cornell.materials.iter().any(|m| m.albedo.y > 2.0 * m.albedo.x), "a green wall");
}

// ---- bad input ------------------------------------------------------------------------------

/// The reference document as JSON with an embedded buffer, for tests to break.
fn reference_json() -> Value {
    serde_json::from_slice(&reference_scene().to_embedded_gltf()).unwrap()
}

fn load_json(doc: &Value) -> lpnn::scene::gltf::SceneError {
    let dir = tempfile::tempdir().unwrap();
    let path = write(dir.path(), "broken.gltf", &serde_json::to_vec(doc).unwrap());
    let err = load(&path, 1.0).expect_err("the broken file must be refused");
    assert!(err.to_string().contains("broken.gltf"), "the message names the file: {err}");
    err
}

#[test]
fn unsupported_required_extensions_name_the_extension_and_the_fix() {
    for (ext, fix) in [("KHR_draco_mesh_compression", "Compression"), ("EXT_meshopt_compression", "compression"), ("EXT_texture_webp", "PNG")] {
        let mut doc = reference_json();
        doc["extensionsUsed"] = json!([ext]);
        doc["extensionsRequired"] = json!([ext]);
        let err = load_json(&doc);
        assert_eq!(err.kind, SceneErrorKind::UnsupportedExtension);
        assert!(err.message.contains(ext), "{err}");
        assert!(err.hint.as_deref().unwrap_or("").contains(fix), "{err}");
    }
    // Several at once are named together, each with its fix, so one conversion fixes the file.
    let mut doc = reference_json();
    let both = ["EXT_texture_webp", "KHR_draco_mesh_compression"];
    doc["extensionsUsed"] = json!(both);
    doc["extensionsRequired"] = json!(both);
    let err = load_json(&doc);
    assert!(both.iter().all(|ext| err.message.contains(ext)), "{err}");
    assert!(["PNG", "Compression"].iter().all(|fix| err.hint.as_deref().unwrap_or("").contains(fix)), "{err}");
}

#[test]
fn truncated_and_garbage_files_are_malformed() {
    let dir = tempfile::tempdir().unwrap();
    let glb = reference_scene().to_glb();
    for cut in [glb.len() / 2, 20, 11] {
        let path = write(dir.path(), "cut.glb", &glb[..cut]);
        let err = load(&path, 1.0).unwrap_err();
        assert!(matches!(err.kind, SceneErrorKind::Malformed | SceneErrorKind::Invalid), "cut at {cut}: {err}");
    }
    let err = load(&write(dir.path(), "empty.gltf", b""), 1.0).unwrap_err();
    assert!(err.message.contains("empty"), "{err}");
    let err = load(&write(dir.path(), "garbage.gltf", b"{ not json"), 1.0).unwrap_err();
    assert_eq!(err.kind, SceneErrorKind::Malformed);
    let err = load(&dir.path().join("nope.glb"), 1.0).unwrap_err();
    assert_eq!(err.kind, SceneErrorKind::Io);
}

#[test]
fn a_glb_whose_binary_chunk_is_shorter_than_declared_is_refused() {
    let b = reference_scene();
    let mut doc = b.document(None);
    doc["buffers"][0]["byteLength"] = json!(1_000_000);
    let dir = tempfile::tempdir().unwrap();
    let err = load(&write(dir.path(), "short.glb", &lpnn::scene::export::glb(&doc, &[0u8; 64])), 1.0).unwrap_err();
    assert!(err.message.contains("declares byteLength 1000000"), "{err}");
}

#[test]
fn missing_buffer_files_are_named() {
    let mut doc = reference_json();
    doc["buffers"][0]["uri"] = json!("level.bin");
    let err = load_json(&doc);
    assert_eq!(err.kind, SceneErrorKind::Io);
    assert!(err.message.contains("level.bin"), "{err}");
}

#[test]
fn uris_cannot_escape_the_scene_folder() {
    for uri in ["../secret.bin", "sub/../../secret.bin", "/etc/hostname", "file:///etc/hostname", "http://example.invalid/x.bin"] {
        let mut doc = reference_json();
        doc["buffers"][0]["uri"] = json!(uri);
        let err = load_json(&doc);
        assert_eq!(err.kind, SceneErrorKind::Invalid, "{uri}: {err}");
        assert!(err.message.contains("outside the scene's folder"), "{uri}: {err}");
    }
}

#[test]
fn out_of_range_indices_are_refused() {
    let mut b = GltfBuilder::new();
    let mesh = b.mesh("bad", &TRIANGLE, Some(&[0, 1, 7]), mode::TRIANGLES, None);
    b.node("bad", Transform::Identity, Some(mesh), None, &[]);
    let err = load_json(&serde_json::from_slice(&b.to_embedded_gltf()).unwrap());
    assert!(err.message.contains("index 2 is 7, but there are only 3 vertices"), "{err}");
}

#[test]
fn non_finite_positions_are_refused() {
    for bad in [f32::NAN, f32::INFINITY] {
        let mut b = GltfBuilder::new();
        let mesh = b.mesh("nan", &[[0.0, 0.0, 0.0], [1.0, bad, 0.0], [0.0, 1.0, 0.0]], None, mode::TRIANGLES, None);
        b.node("nan", Transform::Identity, Some(mesh), None, &[]);
        let mut doc: Value = serde_json::from_slice(&b.to_embedded_gltf()).unwrap();
        // serde_json writes non-finite min/max as null; give plausible ones like a careless exporter.
        doc["accessors"][0]["min"] = json!([0.0, 0.0, 0.0]);
        doc["accessors"][0]["max"] = json!([1.0, 1.0, 0.0]);
        let err = load_json(&doc);
        assert!(err.message.contains("vertex 1 has a non-finite position"), "{err}");
    }
}

#[test]
fn absurd_sizes_are_checked_against_the_data_before_use() {
    // An accessor claiming a billion vertices in a 36-byte view.
    let mut doc = reference_json();
    doc["accessors"][0]["count"] = json!(1_000_000_000u64);
    let err = load_json(&doc);
    assert!(err.message.contains("past the end of bufferView"), "{err}");
    // A buffer declaring a terabyte.
    let mut doc = reference_json();
    doc["buffers"][0]["byteLength"] = json!(1_000_000_000_000u64);
    let err = load_json(&doc);
    assert!(err.message.contains("declares byteLength"), "{err}");
    // A view reaching past its buffer.
    let mut doc = reference_json();
    doc["bufferViews"][0]["byteLength"] = json!(1u64 << 40);
    let err = load_json(&doc);
    assert!(err.message.contains("bufferView 0 spans"), "{err}");
    // Positions of the wrong type would be misread; they are refused.
    let mut doc = reference_json();
    doc["accessors"][0]["type"] = json!("VEC2");
    let err = load_json(&doc);
    assert!(err.message.contains("expected one of"), "{err}");
}

#[test]
fn dangling_references_are_invalid_not_a_panic() {
    let mut doc = reference_json();
    doc["meshes"][0]["primitives"][0]["attributes"]["POSITION"] = json!(999);
    let err = load_json(&doc);
    assert_eq!(err.kind, SceneErrorKind::Invalid, "{err}");
    assert!(err.message.contains("accessor 999"), "{err}");
    let mut doc = reference_json();
    doc["meshes"][0]["primitives"][0]["material"] = json!(999);
    assert_eq!(load_json(&doc).kind, SceneErrorKind::Invalid);
    let mut doc = reference_json();
    doc["scenes"][0]["nodes"] = json!([999]);
    assert_eq!(load_json(&doc).kind, SceneErrorKind::Invalid);
}

#[test]
fn boxes_face_outward() {
    let mut b = GltfBuilder::new();
    b.add_box("box", [-1.0, -2.0, -3.0], [1.0, 2.0, 3.0], None);
    let dir = tempfile::tempdir().unwrap();
    let scene = load(&write(dir.path(), "box.glb", &b.to_glb()), 1.0).unwrap();
    assert_eq!(scene.triangles.len(), 12);
    for t in &scene.triangles {
        let centre = (t.v[0] + t.v[1] + t.v[2]) / 3.0;
        assert!(t.normal_raw().dot(centre - Vec3::ZERO) > 0.0, "{t:?} faces inward");
    }
    let total: f32 = scene.triangles.iter().map(|t| t.area()).sum();
    assert!((total - 2.0 * (2.0 * 4.0 + 2.0 * 6.0 + 4.0 * 6.0)).abs() < 1e-4);
}

#[test]
fn watertight_primitives_are_marked_closed() {
    let mut b = GltfBuilder::new();
    b.add_box("solid", [0.0; 3], [1.0; 3], None);
    let open = b.mesh("open", &QUAD, Some(&QUAD_INDICES), mode::TRIANGLES, None);
    b.node("open", Transform::Identity, Some(open), None, &[]);
    let dir = tempfile::tempdir().unwrap();
    let scene = load(&write(dir.path(), "mixed.glb", &b.to_glb()), 1.0).unwrap();
    assert_eq!(scene.closed, [vec![true; 12], vec![false; 2]].concat());
}
