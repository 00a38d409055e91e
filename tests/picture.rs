//! The placement picture: the example level traced with its probes drawn on it, coloured by score,
//! deterministic, and depth-tested against the geometry.

use glam::{vec3, Vec3};
use image::RgbImage;
use lpnn::config::{self, Layer};
use lpnn::report::picture::{render, score_colour, UNSCORED_PROBE};
use lpnn::scene::Scene;
use lpnn::select::Method;
use lpnn::trace::Tracer;
use std::collections::BTreeSet;
use std::path::PathBuf;

const SIZE: (u32, u32) = (160, 120);

/// The example level and 40 uniformly placed probes (local frame).
fn placed() -> (Scene, Vec<Vec3>) {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("examples/two_rooms.glb");
    let fast = Layer { origin: "test".into(), table: "[trace]\nrays = 16".parse().unwrap() };
    let (config, _) = config::for_scene(&path, None, Some(fast)).unwrap();
    let p = lpnn::pipeline::place(&path, &config, Method::Uniform { budget: 40 }).unwrap();
    let probes = p.selection.kept.iter().map(|&i| p.grid.elps[i].position).collect();
    (p.scene, probes)
}

fn count(image: &RgbImage, colour: image::Rgb<u8>) -> usize {
    image.pixels().filter(|&&p| p == colour).count()
}

#[test]
fn probes_are_drawn_coloured_by_score_the_same_every_time() {
    let (scene, probes) = placed();
    let tracer = Tracer::build(&scene.triangles);
    let scores: Vec<f32> = (0..probes.len()).map(|i| i as f32 / (probes.len() - 1) as f32).collect();
    let coloured = render(&scene, &tracer, &probes, Some(&scores), SIZE.0, SIZE.1);
    assert_eq!(coloured.dimensions(), SIZE);
    assert_eq!(coloured.as_raw(), render(&scene, &tracer, &probes, Some(&scores), SIZE.0, SIZE.1).as_raw());
    let distinct: BTreeSet<[u8; 3]> = coloured.pixels().map(|p| p.0).collect();
    assert!(distinct.len() > 20, "the level shows shaded geometry, not a flat image: {} colours", distinct.len());

    // The same probes without scores, from the same view (it depends on the probes only).
    let plain = render(&scene, &tracer, &probes, None, SIZE.0, SIZE.1);
    assert!(count(&plain, UNSCORED_PROBE) >= 40, "the probes show: {} pixels", count(&plain, UNSCORED_PROBE));
    let probe_colours: BTreeSet<[u8; 3]> = scores.iter().map(|&s| score_colour(s).0).collect();
    let painted: Vec<[u8; 3]> =
        plain.pixels().zip(coloured.pixels()).filter(|(p, _)| **p == UNSCORED_PROBE).map(|(_, c)| c.0).filter(|c| probe_colours.contains(c)).collect();
    assert!(painted.len() >= 40, "probe discs take their score's colour: {} pixels", painted.len());
    assert!(painted.iter().collect::<BTreeSet<_>>().len() >= 5, "probes of different scores differ in colour");
}

#[test]
fn a_probe_behind_geometry_leaves_it_as_it_is() {
    let (scene, probes) = placed();
    let tracer = Tracer::build(&scene.triangles);
    // Inside the floor slab (y −0.2..0) in the middle of the level: every view sees the floor over it.
    let hidden = vec3(1.5, -0.1, 0.0);
    let above_it = vec3(1.5, 0.5, 0.0);
    let alone = |p: Vec3| render(&scene, &tracer, &[p], None, SIZE.0, SIZE.1);
    assert!(count(&alone(above_it), UNSCORED_PROBE) > 0, "the same probe above the floor shows");
    assert_eq!(count(&alone(hidden), UNSCORED_PROBE), 0, "the hidden probe is not drawn");
    let with_hidden: Vec<Vec3> = probes.iter().copied().chain([hidden]).collect();
    assert_eq!(
        render(&scene, &tracer, &with_hidden, None, SIZE.0, SIZE.1).as_raw(),
        render(&scene, &tracer, &probes, None, SIZE.0, SIZE.1).as_raw(),
        "a hidden probe changes no pixel"
    );
}
