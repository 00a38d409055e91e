//! Delaunay tetrahedralization and interpolation on degenerate point sets, through the public
//! API and the pipeline: lattices (every cell cospherical) moved and scaled, flat and colinear
//! sets, duplicates, four points, and slivers.

use super::*;
use glam::{DVec3, Vec3};
use lpnn::pipeline::place;
use lpnn::select::Method;
use lpnn::tetra::{LocateHint, TetraError, Tetrahedralization};
use proptest::prelude::*;

fn lattice(n: i32, spacing: f32, origin: Vec3) -> Vec<Vec3> {
    let mut points = Vec::new();
    for z in 0..n {
        for y in 0..n {
            for x in 0..n {
                points.push(origin + Vec3::new(x as f32, y as f32, z as f32) * spacing);
            }
        }
    }
    points
}

/// A linear field sampled at the points: interpolation must reproduce it inside the hull. (No
/// constant term: the f32 weights sum to 1 only to ~1e-7, which would swamp a small range.)
fn linear(p: Vec3) -> f64 {
    let p = p.as_dvec3();
    0.5 * p.x - 2.0 * p.y + 0.25 * p.z
}

/// Checks the mesh's invariants and that, at `queries` inside it, the weights are finite,
/// barycentric (in [0, 1], summing to 1) and reproduce a linear field. Returns the largest
/// reproduction error relative to the field's range over the points.
fn check_interpolation(points: &[Vec3], queries: &[Vec3]) -> f64 {
    let mesh = Tetrahedralization::new(points).unwrap();
    assert_eq!(mesh.validate(), Ok(()));
    let range = points.iter().map(|&p| linear(p)).fold(f64::NEG_INFINITY, f64::max) - points.iter().map(|&p| linear(p)).fold(f64::INFINITY, f64::min);
    let mut hint = LocateHint::default();
    let mut worst = 0.0f64;
    for &q in queries {
        let w = mesh.locate(q, &mut hint);
        assert!(w.weights.iter().all(|x| x.is_finite() && (-1e-6..=1.0 + 1e-6).contains(x)), "{q}: {w:?}");
        assert!((w.weights.iter().sum::<f32>() - 1.0).abs() < 1e-5, "{q}: {w:?}");
        let blended: f64 = (0..4).map(|k| f64::from(w.weights[k]) * linear(points[w.indices[k] as usize])).sum();
        worst = worst.max((blended - linear(q)).abs() / range);
    }
    worst
}

#[test]
fn a_lattice_moved_by_an_exact_offset_or_scaled_by_a_power_of_two_gives_the_same_mesh() {
    // Every cell of a lattice is cospherical; Simulation of Simplicity breaks the ties by
    // lexicographic rank, which moving or scaling exactly does not change.
    let base = lattice(4, 0.5, Vec3::ZERO);
    let mesh = Tetrahedralization::new(&base).unwrap();
    assert_eq!(mesh.tetrahedra().len(), 6 * 27, "6 tetrahedra per cell");
    for (scale, offset) in [(2f32.powi(-10), Vec3::ZERO), (2f32.powi(13), Vec3::ZERO), (1.0, Vec3::new(1e6, -1e6, 1e6)), (2f32.powi(-20), Vec3::splat(-3.0))] {
        let moved: Vec<Vec3> = base.iter().map(|&p| p * scale + offset).collect();
        assert!(moved.iter().zip(&base).all(|(m, b)| (*m - offset) / scale == *b), "exact in f32");
        let other = Tetrahedralization::new(&moved).unwrap();
        assert_eq!(other.validate(), Ok(()));
        assert_eq!(other.tetrahedra(), mesh.tetrahedra(), "scale {scale:e}, offset {offset}");
        assert_eq!(other.hull_faces(), mesh.hull_faces());
    }
}

#[test]
fn a_lattice_at_millimetre_and_ten_kilometre_scale_interpolates_exactly() {
    // Scaled by 1e-3 or 1e4 the lattice is no longer exact in f32 (each coordinate rounds), so
    // the mesh may differ, but it stays valid and linear fields are reproduced to f32 precision.
    for scale in [1e-3f32, 1e4] {
        let points = lattice(5, 0.5 * scale, Vec3::splat(0.1 * scale));
        let queries: Vec<Vec3> = lattice(9, 0.25 * scale, Vec3::splat(0.1 * scale)).iter().map(|&q| q + Vec3::new(0.01, 0.02, 0.005) * scale).filter(|q| q.max_element() < 2.1 * scale).collect();
        let worst = check_interpolation(&points, &queries);
        println!("lattice at scale {scale:e}: linear field reproduced to {worst:.1e} of its range");
        // The weights are f32 (6e-8 relative); a few roundings of them is all that may show.
        assert!(worst < 1e-6, "scale {scale:e}: {worst:e}");
    }
}

#[test]
fn flat_and_colinear_probe_sets_are_refused_with_the_reason() {
    let flat: Vec<Vec3> = lattice(4, 1.0, Vec3::ZERO).into_iter().filter(|p| p.z == 0.0).collect();
    let line: Vec<Vec3> = (0..6).map(|i| Vec3::new(i as f32, 2.0 * i as f32, -(i as f32))).collect();
    assert_eq!(Tetrahedralization::new(&flat).unwrap_err(), TetraError::Coplanar);
    assert_eq!(Tetrahedralization::new(&line).unwrap_err(), TetraError::Colinear);
    // Through the pipeline: a level one ELP layer thick keeps its probes, and its probe file
    // says why it has no tetrahedra instead of failing or holding a degenerate mesh.
    let dir = tempfile::tempdir().unwrap();
    let config = settings("[volume]\nmin = [-1.0, 0.0, -1.0]\nmax = [1.0, 0.4, 1.0]\n[grid]\nspacing = 0.5\n[trace]\nrays = 8\n[sky]\ncolor = [1.0, 1.0, 1.0]\nintensity = 1.0\n");
    let p = place(&write_glb(dir.path(), "empty.glb", &GltfBuilder::new()), &config, Method::All).unwrap();
    assert_eq!(p.file.probes.len(), 25);
    assert!(p.file.tetrahedra.is_none());
    assert_eq!(p.file.tetrahedra_error.as_deref(), Some("all probes lie in one plane; tetrahedralization needs a 3D set"));
}

#[test]
fn duplicate_probes_interpolate_as_one() {
    let unique = lattice(3, 1.0, Vec3::ZERO);
    let mut points = unique.clone();
    points.extend(unique.iter().step_by(2).copied());
    points.push(-Vec3::ZERO);
    let mesh = Tetrahedralization::new(&points).unwrap();
    assert_eq!(mesh.validate(), Ok(()));
    let mut hint = LocateHint::default();
    for (i, &p) in points.iter().enumerate() {
        // At a probe (or a copy of it), all the weight goes to the copy that was kept.
        let w = mesh.locate(p, &mut hint);
        let kept = mesh.merged_into()[i];
        let on_kept: f32 = (0..4).filter(|&k| w.indices[k] == kept).map(|k| w.weights[k]).sum();
        assert!((on_kept - 1.0).abs() < 1e-6, "point {i} at {p}: {w:?}");
    }
    let queries = lattice(5, 0.5, Vec3::splat(0.01)).into_iter().filter(|q| q.max_element() < 2.0).collect::<Vec<_>>();
    assert!(check_interpolation(&points, &queries) < 1e-6);
}

#[test]
fn four_points_make_one_tetrahedron_and_project_outside_queries() {
    let points = [Vec3::ZERO, Vec3::X, Vec3::Y, Vec3::Z];
    let mesh = Tetrahedralization::new(&points).unwrap();
    assert_eq!(mesh.tetrahedra().len(), 1);
    assert!(check_interpolation(&points, &[Vec3::splat(0.25), Vec3::new(0.1, 0.2, 0.3), Vec3::ZERO, Vec3::new(0.5, 0.5, 0.0)]) < 1e-6);
    // Outside: the nearest point of the hull, with the fourth weight 0.
    let w = mesh.locate(Vec3::new(0.25, 0.25, -5.0), &mut LocateHint::default());
    assert!(!w.inside && w.weights[3] == 0.0, "{w:?}");
    let projected: DVec3 = (0..4).map(|k| points[w.indices[k] as usize].as_dvec3() * f64::from(w.weights[k])).sum();
    assert!((projected - DVec3::new(0.25, 0.25, 0.0)).length() < 1e-6, "{projected}");
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    /// A grid of points on a plane with one or two lifted off it by as little as 1e-7: every
    /// tetrahedron is a sliver, yet the mesh is valid and interpolation stays barycentric.
    #[test]
    fn nearly_coplanar_slivers_stay_valid_and_barycentric(
        n in 2i32..5,
        lifted in prop::collection::vec((0usize..25, prop::sample::select(vec![1e-7f32, -1e-6, 1e-5, 3e-4])), 1..3),
        query in prop::array::uniform2(0.0f32..1.0),
    ) {
        let mut points: Vec<Vec3> = (0..=n).flat_map(|y| (0..=n).map(move |x| Vec3::new(x as f32, y as f32, 0.0))).collect();
        for &(i, h) in &lifted {
            let k = i % points.len();
            points[k].z = h;
        }
        let lifted_off = points.iter().any(|p| p.z != 0.0);
        prop_assume!(lifted_off);
        let q = Vec3::new(query[0] * n as f32, query[1] * n as f32, 0.0);
        let mesh = Tetrahedralization::new(&points).unwrap();
        prop_assert_eq!(mesh.validate(), Ok(()));
        let w = mesh.locate(q, &mut LocateHint::default());
        prop_assert!(w.weights.iter().all(|x| x.is_finite() && *x >= -1e-6 && *x <= 1.0 + 1e-6), "{:?}", w);
        prop_assert!((w.weights.iter().sum::<f32>() - 1.0).abs() < 1e-5, "{:?}", w);
        // The blended position is the query (or its projection onto the hull, within the
        // sliver's thickness of it).
        let blended: Vec3 = (0..4).map(|k| points[w.indices[k] as usize] * w.weights[k]).sum();
        prop_assert!((blended - q).length() < 1e-3 + 1e-5 * n as f32, "{} vs {}", blended, q);
    }
}
