//! Tests of construction, validation and queries. Each mesh test calls
//! `validate()`, which checks the Delaunay property in exact arithmetic.

use glam::{DVec3, Vec3};
use proptest::prelude::*;

use super::delaunay::tetrahedralize;
use super::locate::closest_on_triangle;
use super::predicates::orient;
use super::*;

/// splitmix64: deterministic test data without a dependency.
struct Rng(u64);

impl Rng {
    fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    fn unit(&mut self) -> f32 {
        (self.next_u64() >> 40) as f32 / (1u64 << 24) as f32
    }
    fn vec3(&mut self) -> Vec3 {
        Vec3::new(self.unit(), self.unit(), self.unit())
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next_u64() % n as u64) as usize
    }
    fn shuffle<T>(&mut self, v: &mut [T]) {
        for i in (1..v.len()).rev() {
            v.swap(i, self.below(i + 1));
        }
    }
}

fn lattice(n: [u32; 3], spacing: f32, origin: Vec3) -> Vec<Vec3> {
    let mut v = Vec::new();
    for x in 0..n[0] {
        for y in 0..n[1] {
            for z in 0..n[2] {
                v.push(origin + Vec3::new(x as f32, y as f32, z as f32) * spacing);
            }
        }
    }
    v
}

fn valid_mesh(points: &[Vec3]) -> Tetrahedralization {
    let mesh =
        Tetrahedralization::new(points).unwrap_or_else(|e| panic!("construction failed: {e}"));
    if let Err(v) = mesh.validate() {
        panic!("invalid mesh of {} points: {v}", points.len());
    }
    mesh
}

/// Sum of exact `orient3d` (6 × volume) over the tetrahedra.
fn six_volume(mesh: &Tetrahedralization) -> f64 {
    mesh.tetrahedra()
        .iter()
        .map(|t| {
            let [a, b, c, d] = t.map(|i| mesh.point(i));
            orient(a, b, c, d)
        })
        .sum()
}

/// Tetrahedra as coordinates, to compare meshes of permuted inputs.
fn tets_as_points(mesh: &Tetrahedralization, points: &[Vec3]) -> Vec<[[u32; 3]; 4]> {
    mesh.tetrahedra()
        .iter()
        .map(|t| t.map(|i| points[i as usize].to_array().map(f32::to_bits)))
        .collect()
}

fn lattice_subset(rng: &mut Rng, n: u32, keep: f32) -> Vec<Vec3> {
    lattice([n; 3], 0.5, Vec3::ZERO)
        .into_iter()
        .filter(|_| rng.unit() < keep)
        .collect()
}

// --- Construction ---------------------------------------------------------

#[test]
fn full_lattice_has_six_tets_per_cell_and_exact_volume() {
    let n = 12;
    let mesh = valid_mesh(&lattice([n; 3], 0.5, Vec3::new(-2.0, 1.0, 3.5)));
    let cells = ((n - 1) as usize).pow(3);
    assert_eq!(mesh.tetrahedra().len(), 6 * cells);
    // Dyadic coordinates: every orientation and the sum are exact.
    assert_eq!(six_volume(&mesh), 6.0 * (5.5f64).powi(3));
    assert_eq!(mesh.hull_faces().len(), 6 * 2 * ((n - 1) as usize).pow(2));
}

#[test]
fn full_22_lattice_has_tetgens_count() {
    // The probe-grid case of the feasibility study: TetGen gives 55,566.
    let mesh = valid_mesh(&lattice([22; 3], 0.3, Vec3::new(-3.3, 0.15, 7.0)));
    assert_eq!(mesh.tetrahedra().len(), 6 * 21 * 21 * 21);
}

#[test]
fn lattice_subsets_are_delaunay() {
    let mut rng = Rng(1);
    for keep in [0.3, 0.5, 0.7, 0.9] {
        valid_mesh(&lattice_subset(&mut rng, 10, keep));
    }
}

#[test]
fn non_dyadic_lattice_is_delaunay() {
    // Spacing 0.3 at an odd origin: f32 rounding makes the lattice slightly
    // irregular, so cells are only cospherical where they are exact boxes.
    let mut rng = Rng(2);
    let pts: Vec<Vec3> = lattice([9, 7, 8], 0.3, Vec3::new(12.37, -3.1, 0.7))
        .into_iter()
        .filter(|_| rng.unit() < 0.8)
        .collect();
    valid_mesh(&pts);
}

#[test]
fn jittered_lattice_is_delaunay() {
    let mut rng = Rng(3);
    let pts: Vec<Vec3> = lattice([9; 3], 0.5, Vec3::ZERO)
        .into_iter()
        .map(|p| p + (rng.vec3() - 0.5) * 1e-5)
        .collect();
    valid_mesh(&pts);
}

#[test]
fn random_points_are_delaunay() {
    let mut rng = Rng(4);
    let pts: Vec<Vec3> = (0..3000).map(|_| rng.vec3() * 10.0).collect();
    let mesh = valid_mesh(&pts);
    assert!(mesh.tetrahedra().len() > 5 * pts.len());
}

#[test]
fn same_input_gives_identical_mesh() {
    let pts = lattice_subset(&mut Rng(5), 8, 0.6);
    let (a, b) = (valid_mesh(&pts), valid_mesh(&pts));
    assert_eq!(a.tetrahedra(), b.tetrahedra());
    assert_eq!(a.hull_faces(), b.hull_faces());
}

#[test]
fn permuted_input_gives_same_tetrahedra() {
    let mut rng = Rng(6);
    let pts = lattice_subset(&mut rng, 8, 0.6);
    let mut permuted = pts.clone();
    rng.shuffle(&mut permuted);
    let (a, b) = (valid_mesh(&pts), valid_mesh(&permuted));
    assert_eq!(tets_as_points(&a, &pts), tets_as_points(&b, &permuted));
}

#[test]
fn insertion_order_does_not_change_the_mesh() {
    // Internal API: distinct points in insertion order, with their ranks.
    let mut rng = Rng(7);
    for pts in [
        lattice_subset(&mut rng, 7, 0.7),
        (0..300).map(|_| rng.vec3()).collect(),
    ] {
        let pts: Vec<DVec3> = pts.iter().map(|p| p.as_dvec3()).collect();
        let ranked: Vec<DVec3> = lex_order(&pts)
            .into_iter()
            .map(|i| pts[i as usize])
            .collect();
        let build = |order: &[u32]| {
            let in_order: Vec<DVec3> = order.iter().map(|&r| ranked[r as usize]).collect();
            tetrahedralize(&in_order, order).map(|b| b.tets).ok()
        };
        let brio = order::brio_order(&ranked);
        let reference = build(&brio);
        assert!(reference.is_some());
        let mut shuffled = brio.clone();
        for _ in 0..3 {
            rng.shuffle(&mut shuffled);
            assert_eq!(build(&shuffled), reference);
        }
        let reversed: Vec<u32> = (0..ranked.len() as u32).rev().collect();
        assert_eq!(build(&reversed), reference);
    }
}

#[test]
fn points_in_hull_planes_give_the_same_mesh_in_every_order() {
    // A tetrahedron and a fifth point in the plane of its face z = 0: inside
    // the face, on an edge, and beyond an edge but inside the face's
    // circumcircle. Inserted last, such a point must also split the
    // coplanar hull face (a ghost in conflict through the circumcircle).
    let base = [
        DVec3::ZERO,
        DVec3::new(4.0, 0.0, 0.0),
        DVec3::new(0.0, 4.0, 0.0),
        DVec3::new(1.0, 1.0, 3.0),
    ];
    for fifth in [
        DVec3::new(1.0, 1.0, 0.0),
        DVec3::new(2.0, 0.0, 0.0),
        DVec3::new(3.0, 3.0, 0.0),
    ] {
        let pts: Vec<DVec3> = base.iter().copied().chain([fifth]).collect();
        let by_rank: Vec<DVec3> = lex_order(&pts)
            .into_iter()
            .map(|i| pts[i as usize])
            .collect();
        let mut rank = [0; 5];
        for (r, i) in lex_order(&pts).into_iter().enumerate() {
            rank[i as usize] = r as u32;
        }
        let mut reference = None;
        for code in 0..120 {
            // The code-th permutation of 0..5, in the factorial number system.
            let (mut left, mut order, mut c) = (vec![0, 1, 2, 3, 4], Vec::new(), code);
            for base in (1..=5).rev() {
                order.push(left.remove(c % base));
                c /= base;
            }
            let in_order: Vec<DVec3> = order.iter().map(|&i| pts[i]).collect();
            let ranks: Vec<u32> = order.iter().map(|&i| rank[i]).collect();
            let tets = tetrahedralize(&in_order, &ranks)
                .map(|b| b.tets)
                .expect("spans 3D");
            for t in &tets {
                let [a, b, c, d] = t.map(|r| by_rank[r as usize]);
                assert!(
                    orient(a, b, c, d) > 0.0,
                    "flat tetrahedron {t:?} with {fifth} in order {order:?}"
                );
            }
            assert_eq!(
                reference.get_or_insert_with(|| tets.clone()),
                &tets,
                "order {order:?}"
            );
        }
    }
}

// --- Degenerate input -----------------------------------------------------

#[test]
fn too_few_distinct_points_is_an_error() {
    let p = Vec3::new(1.0, 2.0, 3.0);
    assert_eq!(
        Tetrahedralization::new(&[]).err(),
        Some(TetraError::TooFewPoints { distinct: 0 })
    );
    assert_eq!(
        Tetrahedralization::new(&[p, Vec3::X, Vec3::Y]).err(),
        Some(TetraError::TooFewPoints { distinct: 3 })
    );
    assert_eq!(
        Tetrahedralization::new(&[p, Vec3::X, p, Vec3::Y, Vec3::X]).err(),
        Some(TetraError::TooFewPoints { distinct: 3 })
    );
}

#[test]
fn colinear_points_are_an_error() {
    let pts: Vec<Vec3> = (0..20)
        .map(|i| Vec3::new(1.0, 2.0, 3.0) * i as f32 * 0.25)
        .collect();
    assert_eq!(
        Tetrahedralization::new(&pts).err(),
        Some(TetraError::Colinear)
    );
}

#[test]
fn coplanar_points_are_an_error() {
    let mut rng = Rng(8);
    // An axis plane, and the tilted plane x + y + z = 16 on integers.
    let flat: Vec<Vec3> = (0..200)
        .map(|_| Vec3::new(rng.unit(), rng.unit(), 0.0) * 5.0 + Vec3::Z * 0.3)
        .collect();
    assert_eq!(
        Tetrahedralization::new(&flat).err(),
        Some(TetraError::Coplanar)
    );
    let tilted: Vec<Vec3> = (0..200)
        .map(|_| {
            let (x, y) = (rng.below(8) as f32, rng.below(8) as f32);
            Vec3::new(x, y, 16.0 - x - y)
        })
        .collect();
    assert_eq!(
        Tetrahedralization::new(&tilted).err(),
        Some(TetraError::Coplanar)
    );
}

#[test]
fn non_finite_points_are_an_error() {
    let pts = [
        Vec3::ZERO,
        Vec3::X,
        Vec3::Y,
        Vec3::new(0.0, f32::NAN, 1.0),
        Vec3::Z,
    ];
    assert_eq!(
        Tetrahedralization::new(&pts).err(),
        Some(TetraError::NonFinite { index: 3 })
    );
    let pts = [
        Vec3::ZERO,
        Vec3::X,
        Vec3::Y,
        Vec3::Z,
        Vec3::splat(f32::INFINITY),
    ];
    assert_eq!(
        Tetrahedralization::new(&pts).err(),
        Some(TetraError::NonFinite { index: 4 })
    );
    let pts = [Vec3::ZERO, Vec3::X, Vec3::new(0.0, -f32::MAX, 0.0), Vec3::Z];
    assert_eq!(
        Tetrahedralization::new(&pts).err(),
        Some(TetraError::OutOfRange { index: 2 })
    );
}

#[test]
fn huge_and_tiny_coordinates_are_exact() {
    // Near the range limit, and at subnormal spacing: the exact stages must cope.
    let big = lattice(
        [3; 3],
        MAX_COORDINATE / 4.0,
        Vec3::splat(-MAX_COORDINATE / 2.0),
    );
    valid_mesh(&big);
    let tiny: Vec<Vec3> = lattice([3; 3], f32::MIN_POSITIVE, Vec3::ZERO);
    valid_mesh(&tiny);
    let mixed: Vec<Vec3> = lattice([3; 3], 1.0, Vec3::ZERO)
        .into_iter()
        .chain([Vec3::splat(1e-30), Vec3::splat(1e20)])
        .collect();
    valid_mesh(&mixed);
}

#[test]
fn four_points_make_one_positive_tet() {
    for pts in [
        [Vec3::ZERO, Vec3::X, Vec3::Y, Vec3::Z],
        [Vec3::ZERO, Vec3::Y, Vec3::X, Vec3::Z],
    ] {
        let mesh = valid_mesh(&pts);
        assert_eq!(mesh.tetrahedra().len(), 1);
        assert_eq!(mesh.hull_faces().len(), 4);
        assert_eq!(mesh.neighbors(0), [None; 4]);
        let mut used = mesh.tetrahedra()[0];
        used.sort_unstable();
        assert_eq!(used, [0, 1, 2, 3]);
    }
}

#[test]
fn duplicates_are_merged_into_the_first() {
    let mut rng = Rng(9);
    let unique = lattice_subset(&mut rng, 6, 0.7);
    let mut pts = unique.clone();
    // Exact copies of random points, and −0.0 beside +0.0.
    for _ in 0..50 {
        pts.push(unique[rng.below(unique.len())]);
    }
    pts.push(-Vec3::ZERO);
    pts.insert(0, Vec3::ZERO);
    let mesh = valid_mesh(&pts);
    let reference = valid_mesh(&unique);
    for (i, &kept) in mesh.merged_into().iter().enumerate() {
        assert_eq!(pts[i], pts[kept as usize]);
        let first = pts.iter().position(|&p| p == pts[i]).unwrap_or(i);
        assert_eq!(kept as usize, first);
    }
    assert!(mesh
        .tetrahedra()
        .iter()
        .flatten()
        .all(|&v| mesh.merged_into()[v as usize] == v));
    assert_eq!(
        tets_as_points(&mesh, &pts),
        tets_as_points(&reference, &unique)
    );
}

#[test]
fn near_coplanar_slivers_are_valid() {
    let h = 1e-7;
    let one = valid_mesh(&[Vec3::ZERO, Vec3::X, Vec3::Y, Vec3::new(0.3, 0.3, h)]);
    assert_eq!(one.tetrahedra().len(), 1);
    // A square pyramid of height h: two slivers, split along a diagonal.
    let square = [
        Vec3::ZERO,
        Vec3::X,
        Vec3::Y,
        Vec3::new(1.0, 1.0, 0.0),
        Vec3::new(0.5, 0.5, h),
    ];
    let mesh = valid_mesh(&square);
    assert_eq!(mesh.tetrahedra().len(), 2);
    // A lattice with one point nudged off its plane.
    let mut pts = lattice([4; 3], 1.0, Vec3::ZERO);
    pts[21].z += h;
    valid_mesh(&pts);
}

// --- Queries ----------------------------------------------------------------

/// Σ wᵢ pᵢ: the point the weights reconstruct.
fn blend(mesh: &Tetrahedralization, w: &Weights) -> DVec3 {
    (0..4)
        .map(|k| mesh.point(w.indices[k]) * w.weights[k] as f64)
        .sum()
}

fn inside_hull(mesh: &Tetrahedralization, q: DVec3) -> bool {
    mesh.hull_faces().iter().all(|f| {
        let [a, b, c] = f.map(|i| mesh.point(i));
        orient(a, b, c, q) >= 0.0
    })
}

fn brute_force_hull_distance(mesh: &Tetrahedralization, q: DVec3) -> f64 {
    mesh.hull_faces()
        .iter()
        .map(|f| {
            let [a, b, c] = f.map(|i| mesh.point(i));
            let w = closest_on_triangle(q, a, b, c);
            (a * w[0] + b * w[1] + c * w[2]).distance(q)
        })
        .fold(f64::INFINITY, f64::min)
}

#[test]
fn inside_weights_are_barycentric() {
    let mut rng = Rng(10);
    let pts = lattice_subset(&mut rng, 8, 0.6);
    let mesh = valid_mesh(&pts);
    let mut hint = LocateHint::default();
    let mut n_inside = 0;
    for _ in 0..20_000 {
        let q = rng.vec3() * 4.0 - 0.25;
        let w = mesh.locate(q, &mut hint);
        assert_eq!(w.inside, inside_hull(&mesh, q.as_dvec3()), "at {q}");
        assert!((w.weights.iter().sum::<f32>() - 1.0).abs() < 1e-6, "{w:?}");
        if w.inside {
            n_inside += 1;
            assert!(w.weights.iter().all(|&x| x >= -1e-6), "{w:?}");
            assert!(
                blend(&mesh, &w).distance(q.as_dvec3()) < 1e-5,
                "{w:?} at {q}"
            );
        }
    }
    assert!(n_inside > 5_000);
}

#[test]
fn linear_functions_are_reproduced_inside() {
    let mut rng = Rng(11);
    let pts: Vec<Vec3> = (0..2000)
        .map(|_| rng.vec3() * 3.0)
        .chain(lattice([4; 3], 1.0, Vec3::ZERO))
        .collect();
    let mesh = valid_mesh(&pts);
    let (a, b) = (DVec3::new(0.7, -1.3, 2.1), 0.25);
    let f = |p: DVec3| a.dot(p) + b;
    let values: Vec<f64> = pts.iter().map(|p| f(p.as_dvec3())).collect();
    let mut hint = LocateHint::default();
    for _ in 0..20_000 {
        let q = rng.vec3() * 3.0;
        let w = mesh.locate(q, &mut hint);
        assert!(w.inside);
        let interpolated: f64 = (0..4)
            .map(|k| values[w.indices[k] as usize] * w.weights[k] as f64)
            .sum();
        assert!(
            (interpolated - f(q.as_dvec3())).abs() < 1e-5,
            "{w:?} at {q}"
        );
    }
}

#[test]
fn probes_get_their_own_value() {
    let pts = lattice_subset(&mut Rng(12), 6, 0.7);
    let mesh = valid_mesh(&pts);
    let mut hint = LocateHint::default();
    for (i, &p) in pts.iter().enumerate() {
        let w = mesh.locate(p, &mut hint);
        let k = w
            .indices
            .iter()
            .position(|&v| v as usize == i)
            .expect("probe among the weights");
        assert_eq!(w.weights[k], 1.0, "{w:?}");
    }
}

#[test]
fn outside_queries_project_onto_the_nearest_hull_point() {
    let mut rng = Rng(13);
    let lattice_pts = lattice_subset(&mut rng, 7, 0.6);
    let random_pts: Vec<Vec3> = (0..300).map(|_| rng.vec3() * 3.0).collect();
    for pts in [lattice_pts, random_pts] {
        let mesh = valid_mesh(&pts);
        let mut hint = LocateHint::default();
        let mut n_outside = 0;
        for _ in 0..3_000 {
            let q = rng.vec3() * 9.0 - 3.0;
            let w = mesh.locate(q, &mut hint);
            if w.inside {
                continue;
            }
            n_outside += 1;
            let q = q.as_dvec3();
            assert_eq!(w.weights[3], 0.0);
            assert!(w.weights.iter().all(|&x| x >= 0.0), "{w:?}");
            assert!((w.weights.iter().sum::<f32>() - 1.0).abs() < 1e-6, "{w:?}");
            let face = [w.indices[0], w.indices[1], w.indices[2]];
            assert!(
                mesh.hull_faces()
                    .iter()
                    .any(|f| f.iter().all(|v| face.contains(v))),
                "{w:?} is no hull face"
            );
            let nearest = brute_force_hull_distance(&mesh, q);
            assert!(
                (blend(&mesh, &w).distance(q) - nearest).abs() < 1e-5,
                "{w:?} at {q}: brute force {nearest}"
            );
        }
        assert!(n_outside > 1_000);
    }
}

#[test]
fn hints_change_the_walk_not_the_answer() {
    let mut rng = Rng(14);
    let mesh = valid_mesh(&lattice_subset(&mut rng, 8, 0.7));
    let queries: Vec<Vec3> = (0..2_000).map(|_| rng.vec3() * 5.0 - 0.5).collect();
    let batch = mesh.locate_all(&queries);
    let bigger = valid_mesh(&(0..3000).map(|_| rng.vec3()).collect::<Vec<_>>());
    let mut hint = LocateHint::default();
    for (q, w) in queries.iter().zip(&batch) {
        // A fresh hint, a coherent one, and one from a larger mesh.
        let fresh = mesh.locate(*q, &mut LocateHint::default());
        let coherent = mesh.locate(*q, &mut hint);
        let mut foreign = LocateHint::default();
        bigger.locate(Vec3::splat(0.9), &mut foreign);
        let foreign = mesh.locate(*q, &mut foreign);
        for other in [fresh, coherent, foreign] {
            assert_eq!(other.inside, w.inside);
            assert!(blend(&mesh, &other).distance(blend(&mesh, w)) < 1e-5);
        }
    }
}

#[test]
fn non_finite_queries_give_nan_weights() {
    let mesh = valid_mesh(&lattice([3; 3], 1.0, Vec3::ZERO));
    let w = mesh.locate(Vec3::new(f32::NAN, 0.5, 0.5), &mut LocateHint::default());
    assert!(!w.inside && w.weights.iter().all(|x| x.is_nan()));
}

// --- Validation catches broken meshes -----------------------------------------

#[test]
fn validate_detects_corruption() {
    let mesh = valid_mesh(&lattice_subset(&mut Rng(15), 5, 0.8));
    let mut flipped = mesh.clone();
    flipped.tets[3].swap(0, 1);
    assert!(matches!(
        flipped.validate(),
        Err(Violation::NonPositiveVolume { tet: 3 })
    ));
    let mut unglued = mesh.clone();
    let t = (0..unglued.tets.len())
        .find(|&t| unglued.adjacency[t][0] & HULL == 0)
        .unwrap_or(0);
    unglued.adjacency[t][0] = t as u32;
    assert!(matches!(
        unglued.validate(),
        Err(Violation::BadAdjacency { .. })
    ));
}

#[test]
fn validate_detects_non_delaunay_meshes() {
    // A tall bipyramid is two tetrahedra on the triangle; squashed flat, the
    // same two stay positive, but each apex falls inside the other's sphere.
    let tri = [
        Vec3::new(-1.0, -1.0, 0.0),
        Vec3::new(1.5, -1.0, 0.0),
        Vec3::new(0.0, 1.5, 0.0),
    ];
    let centroid = (tri[0] + tri[1] + tri[2]) / 3.0;
    let pts = [
        tri[0],
        tri[1],
        tri[2],
        centroid + Vec3::Z * 3.0,
        centroid - Vec3::Z * 3.0,
    ];
    let mut mesh = valid_mesh(&pts);
    assert_eq!(mesh.tetrahedra().len(), 2);
    mesh.points[3].z = centroid.z as f64 + 0.1;
    mesh.points[4].z = centroid.z as f64 - 0.1;
    assert!(matches!(
        mesh.validate(),
        Err(Violation::NotDelaunay { .. })
    ));
}

// --- Property tests ---------------------------------------------------------

/// Points on a coarse integer grid (many exact degeneracies) or anywhere.
fn point_set() -> impl Strategy<Value = Vec<Vec3>> {
    let on_grid = prop::collection::vec((0i8..4, 0i8..4, 0i8..4), 4..40).prop_map(|v| {
        v.into_iter()
            .map(|(x, y, z)| Vec3::new(x as f32, y as f32, z as f32) * 0.5)
            .collect()
    });
    let anywhere = prop::collection::vec((-1.0f32..1.0, -1.0f32..1.0, -1.0f32..1.0), 4..40)
        .prop_map(|v| v.into_iter().map(Vec3::from).collect());
    prop_oneof![on_grid, anywhere]
}

proptest! {
    #[test]
    fn prop_small_sets_validate_or_are_flat(pts in point_set()) {
        match Tetrahedralization::new(&pts) {
            Ok(mesh) => {
                prop_assert_eq!(mesh.validate(), Ok(()));
                let mut hint = LocateHint::default();
                for q in &pts {
                    let w = mesh.locate(*q * 0.9, &mut hint);
                    prop_assert!((w.weights.iter().sum::<f32>() - 1.0).abs() < 1e-6);
                }
            }
            Err(TetraError::Coplanar | TetraError::Colinear | TetraError::TooFewPoints { .. }) => {
                let p: Vec<DVec3> = pts.iter().map(|p| p.as_dvec3()).collect();
                let spans_3d = p.iter().any(|&a| p.iter().any(|&b| p.iter().any(|&c| p.iter().any(|&d| orient(a, b, c, d) != 0.0))));
                prop_assert!(!spans_3d);
            }
            Err(e) => prop_assert!(false, "unexpected error {}", e),
        }
    }
}

#[test]
fn spans_volume_is_whether_a_tetrahedralization_exists() {
    let e = |x: f32, y: f32, z: f32| Vec3::new(x, y, z);
    let mut cases: Vec<Vec<Vec3>> = vec![
        vec![],
        vec![e(1.0, 2.0, 3.0); 5],
        vec![e(0.0, 0.0, 0.0), e(-0.0, 0.0, 0.0), e(1.0, 0.0, 0.0), e(0.0, 1.0, 0.0), e(0.0, 0.0, 1.0)],
        (0..6).map(|i| e(i as f32, 2.0 * i as f32, 0.5)).collect(),
        lattice([3, 3, 1], 0.5, Vec3::ZERO),
        vec![e(0.0, 0.0, 0.0), e(0.0, 0.0, 0.0), e(1.0, 0.0, 0.0), e(1.0, 0.0, 0.0), e(0.0, 1.0, 0.0), e(0.0, 0.0, 1e-7)],
    ];
    // Subsets of a small lattice, from a few points (often flat) up.
    let mut rng = Rng(7);
    for _ in 0..300 {
        let mut all = lattice([3, 3, 3], 1.0, Vec3::splat(0.25));
        rng.shuffle(&mut all);
        all.truncate(1 + rng.below(8));
        cases.push(all);
    }
    for points in cases {
        assert_eq!(spans_volume(&points), Tetrahedralization::new(&points).is_ok(), "{points:?}");
    }
}
