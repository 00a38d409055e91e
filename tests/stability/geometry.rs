//! Degenerate geometry: zero-area and sliver triangles, duplicate vertices, coincident faces,
//! ELPs exactly on a surface, an edge or a corner, and rays grazing edges.

use super::*;
use glam::Vec3;
use lpnn::grid::Elp;
use lpnn::pipeline::{place, Placement};
use lpnn::select::Method;
use lpnn::trace::{Ray, Tracer};
use proptest::prelude::*;

fn place_plain(dir: &Path, name: &str, b: &GltfBuilder) -> Placement {
    place(&write_glb(dir, name, b), &room_settings(Placing::PLAIN, ""), Method::All).unwrap()
}

/// A mesh without an index buffer: three vertices of its own per triangle.
fn add_triangles(b: &mut GltfBuilder, name: &str, triangles: &[[[f32; 3]; 3]], material: usize) {
    let positions: Vec<[f32; 3]> = triangles.iter().flatten().copied().collect();
    let mesh = b.mesh(name, &positions, None, mode::TRIANGLES, Some(material));
    b.node(name, Transform::Identity, Some(mesh), None, &[]);
}

fn assert_same_light(a: &Placement, b: &Placement, what: &str) {
    for (i, (x, y)) in a.bake.elps.iter().zip(&b.bake.elps).enumerate() {
        assert_eq!(x, y, "{what}: ELP {}", a.grid.elps[i].id);
    }
    for (i, (x, y)) in a.features().iter().zip(b.features()).enumerate() {
        if let Some(k) = (0..x.len()).find(|&k| x[k] != y[k]) {
            panic!("{what}: ELP {} feature {k}: {} vs {}", a.grid.elps[i].id, x[k], y[k]);
        }
    }
}

#[test]
fn zero_area_triangles_change_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let plain = place_plain(dir.path(), "plain.glb", &room_builder(Placing::PLAIN, 30.0));
    let mut b = room_builder(Placing::PLAIN, 30.0);
    // Through ELPs and across the room: a point, a line with distinct corners, a repeated corner.
    let (o, x) = ([0.0, 0.0, 0.0], [1.5, 0.0, 0.0]);
    add_triangles(&mut b, "degenerate", &[[o, o, o], [o, x, [3.0, 0.0, 0.0]], [[-1.0, 1.0, 0.5], [-1.0, 1.0, 0.5], [1.0, -1.0, 0.5]]], 0);
    let degenerate = place_plain(dir.path(), "degenerate.glb", &b);
    assert_eq!(degenerate.scene.triangles.len(), plain.scene.triangles.len() + 3, "loaded, not dropped");
    // No ray can hit a triangle without area, and it adds no area to the mean albedo.
    assert_eq!(degenerate.plan, plain.plan);
    assert_same_light(&degenerate, &plain, "zero-area triangles");
}

#[test]
fn sliver_triangles_give_finite_light_and_the_narrowest_change_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let plain = place_plain(dir.path(), "plain.glb", &room_builder(Placing::PLAIN, 30.0));
    // 3.8 m long, from 1 mm down to 1e-30 m wide (whose normal underflows in f32), some through
    // ELPs, some across the lamp's light, lit on both sides.
    let slivers: Vec<[[f32; 3]; 3]> = [1e-3f32, 1e-6, 1e-9, 1e-12, 1e-30]
        .iter()
        .enumerate()
        .flat_map(|(k, &w)| {
            let z = 0.25 * k as f32 - 0.5;
            [[[-1.9, 0.0, z], [1.9, 0.0, z], [0.0, w, z]], [[0.0, -1.9, z + 0.1], [0.0, 1.9, z + 0.1], [w, 0.0, z + 0.1]]]
        })
        .collect();
    let room_with = |name: &str, slivers: &[[[f32; 3]; 3]]| {
        let mut b = room_builder(Placing::PLAIN, 30.0);
        let bright = b.material(&MaterialDesc { double_sided: true, ..MaterialDesc::diffuse("bright", [0.9, 0.9, 0.9]) });
        add_triangles(&mut b, "slivers", slivers, bright);
        place_plain(dir.path(), name, &b)
    };
    let with_slivers = room_with("slivers.glb", &slivers);
    assert_finite(&with_slivers);
    // The 1 mm sliver is a real occluder: it sits exactly on the line from ELP (0.5, -1, -1) to
    // the lamp and takes its direct light, as any surface there would.
    let sh = |p: &Placement| p.bake.elps.iter().map(|e| e.sh).collect::<Vec<_>>();
    println!("slivers from 1 mm to 1e-30 m wide change the light by {:.2e} (relative RMSE)", light_difference(&sh(&with_slivers), &sh(&plain)));
    // From 1 µm down: about 4e-6 m² in all, so none of the 729 × 64 rays (nor a shadow ray)
    // touches one, and the light is unchanged to the bit.
    assert_same_light(&room_with("narrow.glb", &slivers[2..]), &plain, "slivers of 1 µm and less");
}

/// A grey room around a closed, double-sided block whose faces lie on lattice planes (x, z = ±0.5,
/// top y = -1), so ELPs sit exactly on its faces, edges and corners, lit by a lamp above.
fn block_room(b: &mut GltfBuilder, indexed: bool, block_albedo: f32) {
    let grey = b.material(&MaterialDesc::diffuse("grey", [0.6, 0.6, 0.6]));
    let (corners, indices) = inward_box([-2.25; 3], [2.25; 3]);
    add_mesh(b, "walls", Placing::PLAIN, &corners, &indices, grey);
    add_block(b, indexed, block_albedo);
    let lamp = b.light("lamp", &LightDesc::Point { color: [1.0, 1.0, 1.0], intensity: 30.0, range: None });
    b.node("lamp", Transform::translation([0.25, 1.5, 0.25]), None, Some(lamp), &[]);
}

/// The block of [`block_room`]. `indexed`: it shares its 8 corners; otherwise every triangle has
/// its own copies (36 vertices, 28 of them duplicates).
fn add_block(b: &mut GltfBuilder, indexed: bool, albedo: f32) {
    let material = b.material(&MaterialDesc { double_sided: true, ..MaterialDesc::diffuse("block", [albedo; 3]) });
    let (corners, indices) = box_mesh([-0.5, -2.25, -0.5], [0.5, -1.0, 0.5]);
    if indexed {
        add_mesh(b, "block", Placing::PLAIN, &corners, &indices, material);
    } else {
        let triangles: Vec<[[f32; 3]; 3]> = indices.chunks_exact(3).map(|t| [0, 1, 2].map(|k| corners[t[k] as usize])).collect();
        add_triangles(b, "block", &triangles, material);
    }
}

fn place_block_room(dir: &Path, name: &str, before: impl FnOnce(&mut GltfBuilder), indexed: bool, block_albedo: f32, after: impl FnOnce(&mut GltfBuilder)) -> Placement {
    let mut b = GltfBuilder::new();
    before(&mut b);
    block_room(&mut b, indexed, block_albedo);
    after(&mut b);
    place_plain(dir, name, &b)
}

const WHITE: f32 = 0.8;
const DARK: f32 = 0.2;

#[test]
fn duplicate_vertices_change_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let shared = place_block_room(dir.path(), "shared.glb", |_| {}, true, WHITE, |_| {});
    let duplicated = place_block_room(dir.path(), "duplicated.glb", |_| {}, false, WHITE, |_| {});
    // Watertightness is decided on positions, not indices: the block is closed either way, so
    // the ELPs inside it are excluded although it is double-sided.
    assert_eq!(duplicated.scene.closed, shared.scene.closed);
    assert!(duplicated.scene.closed.iter().all(|&c| c));
    for p in [&shared, &duplicated] {
        let strictly_inside = |e: &Elp| e.position.x.abs() < 0.5 && e.position.z.abs() < 0.5 && e.position.y < -1.0;
        let excluded: Vec<bool> = p.grid.elps.iter().zip(&p.bake.elps).filter(|(e, _)| strictly_inside(e)).map(|(_, l)| !l.valid).collect();
        assert_eq!(excluded, [true, true], "ELPs (0, -2, 0) and (0, -1.5, 0) are inside the block");
    }
    assert_same_light(&duplicated, &shared, "duplicate vertices");
}

#[test]
fn coincident_faces_resolve_to_the_first_one() {
    let dir = tempfile::tempdir().unwrap();
    let white = place_block_room(dir.path(), "white.glb", |_| {}, true, WHITE, |_| {});
    let dark = place_block_room(dir.path(), "dark.glb", |_| {}, true, DARK, |_| {});
    // A dark copy of the block after the room: every hit ties, and goes to the lower index.
    let copy_after = place_block_room(dir.path(), "after.glb", |_| {}, true, WHITE, |b| add_block(b, true, DARK));
    assert_same_light(&copy_after, &white, "a dark copy after the white block");
    // The copy first: it wins every tie, as if the block were dark.
    let copy_first = place_block_room(dir.path(), "first.glb", |b| add_block(b, true, DARK), true, WHITE, |_| {});
    assert_same_light(&copy_first, &dark, "a dark copy before the white block");
    assert!(white.bake.elps != dark.bake.elps, "the block's albedo shows in the light");
}

#[test]
fn elps_on_a_face_an_edge_and_a_corner_follow_the_backface_rule() {
    let dir = tempfile::tempdir().unwrap();
    let p = place_block_room(dir.path(), "block.glb", |_| {}, true, WHITE, |_| {});
    let directions = lpnn::transport::validity::directions(p.file.settings.validity.rays);
    let max_back = (p.file.settings.validity.backface_fraction * directions.len() as f64).floor() as usize;
    // Each ELP, and the directions in which a ray from it enters the block (x, z ≤ 0.5, y ≤ -1).
    type Enters = fn(Vec3) -> bool;
    let into_block: [([f32; 3], Enters); 5] = [
        ([0.0, -1.0, 0.0], |d| d.y < 0.0),
        ([0.5, -1.5, 0.0], |d| d.x < 0.0),
        ([0.5, -1.0, 0.0], |d| d.y < 0.0 && d.x < 0.0),
        ([0.5, -1.5, 0.5], |d| d.x < 0.0 && d.z < 0.0),
        ([0.5, -1.0, 0.5], |d| d.y < 0.0 && d.x < 0.0 && d.z < 0.0),
    ];
    for (position, enters) in into_block {
        let i = p.grid.elps.iter().position(|e| e.position == Vec3::from(position)).expect("a lattice point");
        // The faces through the ELP are at t = 0 < MIN_T, ignored; every ray that enters the
        // solid meets its far side from behind, every other ray a front face or nothing.
        let n_back = directions.iter().filter(|&&d| enters(d)).count();
        let light = &p.bake.elps[i];
        assert_eq!(light.valid, n_back <= max_back, "ELP at {position:?}: {n_back} of {} rays enter the block", directions.len());
        assert!(light.sh.to_array().iter().all(|c| c.is_finite()), "ELP at {position:?}");
        assert!(!light.valid || light.sh.coeffs[0].x > 0.0, "a kept ELP at {position:?} is lit");
        println!("ELP on the block at {position:?}: {n_back} back faces, {}", if light.valid { "kept" } else { "excluded" });
    }
    assert_finite(&p);
}

/// The closed test room's inside, 4.5 m across: triangles facing inward.
fn closed_room() -> Vec<lpnn::scene::Triangle> {
    let (corners, indices) = inward_box([-2.25; 3], [2.25; 3]);
    indices.chunks_exact(3).map(|t| lpnn::scene::Triangle { v: [0, 1, 2].map(|k| Vec3::from(corners[t[k] as usize])), material: 0 }).collect()
}

/// A point on an edge of the closed room's triangles: the 12 box edges and the 6 face diagonals.
fn room_edge_point(edge: usize, s: f32) -> Vec3 {
    let (corners, indices) = inward_box([-2.25; 3], [2.25; 3]);
    let mut edges: Vec<(usize, usize)> = indices.chunks_exact(3).flat_map(|t| [(t[0], t[1]), (t[1], t[2]), (t[2], t[0])]).map(|(a, b)| (a.min(b) as usize, a.max(b) as usize)).collect();
    edges.sort_unstable();
    edges.dedup();
    let (a, b) = edges[edge % edges.len()];
    Vec3::from(corners[a]).lerp(Vec3::from(corners[b]), s)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(1000))]

    /// Rays from inside the closed room aimed at a point on an edge (where two triangles meet,
    /// at 90° or within a face) or a corner: the watertight test lets none out.
    #[test]
    fn rays_grazing_an_edge_never_leave_a_closed_room(origin in prop::array::uniform3(-2.0f32..2.0), edge in 0usize..18, s in prop::sample::select(vec![0.0f32, 0.25, 0.5, 0.73, 1.0])) {
        let tracer = Tracer::build(&closed_room());
        let (origin, target) = (Vec3::from(origin), room_edge_point(edge, s));
        let hit = tracer.closest_hit(&Ray::new(origin, (target - origin).normalize()));
        let hit = hit.expect("a ray at an edge of a closed room hits it");
        let distance = (target - origin).length();
        // The direction is rounded to f32, so the ray passes within ~1e-7 rad of the target.
        prop_assert!((hit.t - distance).abs() < 1e-5 * distance, "t {} vs {distance}", hit.t);
        prop_assert!(hit.front, "the room is seen from inside");
    }

    /// Rays running exactly in the floor's plane (parallel to it, so the floor cannot report
    /// them) still meet the wall whose lower edge they cross.
    #[test]
    fn rays_in_the_plane_of_a_face_hit_the_next_face(x in -2.0f32..2.0, z in -2.0f32..2.0, angle in 0.0f32..std::f32::consts::TAU) {
        let tracer = Tracer::build(&closed_room());
        let origin = Vec3::new(x, -2.25, z);
        let dir = Vec3::new(angle.cos(), 0.0, angle.sin());
        let hit = tracer.closest_hit(&Ray::new(origin, dir)).expect("a ray along the floor stays in the room");
        let to_wall = |o: f32, d: f32| if d > 0.0 { (2.25 - o) / d } else if d < 0.0 { (-2.25 - o) / d } else { f32::INFINITY };
        let expected = to_wall(x, dir.x).min(to_wall(z, dir.z));
        prop_assert!((hit.t - expected).abs() < 1e-5 * expected, "t {} vs {expected}", hit.t);
    }
}
