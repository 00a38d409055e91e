//! The tracer against a brute-force f64 reference, on a generated level and on a real scene, and
//! its determinism across thread counts and batch order.
//!
//! The reference is a plain Möller–Trumbore loop over every triangle in f64, independent of the
//! tracer's f32 watertight test. Rays whose answer is decided by rounding (passing within 1e-5
//! barycentric units of an edge, or two surfaces within the t tolerance) are only checked for
//! plausibility, and must stay rare.

mod util;

#[path = "util/rng.rs"]
mod rng;

#[path = "util/heightfield.rs"]
mod heightfield;

use glam::{vec3, DVec3, Mat3, Vec3};
use lpnn::scene::Triangle;
use lpnn::trace::{BuildPreset, Hit, Ray, Tracer, MIN_T};
use rng::Rng;

fn tri(a: Vec3, b: Vec3, c: Vec3) -> Triangle {
    Triangle { v: [a, b, c], material: 0 }
}

/// A 40 m × 40 m bumpy heightfield with boxes on it: some rotated, some floating, some sunk into
/// the ground, some overlapping.
fn level() -> Vec<Triangle> {
    let mut tris: Vec<Triangle> = heightfield::heightfield().into_iter().map(|[a, b, c]| tri(a, b, c)).collect();
    let mut rng = Rng(42);
    for _ in 0..40 {
        let size = vec3(rng.f32(), rng.f32(), rng.f32()) * 5.0 + 0.3;
        let centre = rng.in_box(vec3(-18.0, -1.0, -18.0), vec3(18.0, 6.0, 18.0));
        let turn = Mat3::from_rotation_y(rng.f32() * 6.0) * Mat3::from_rotation_x(rng.f32() * 0.5);
        tris.extend(cuboid(centre, size, turn));
    }
    tris
}

/// A closed box with outward-facing CCW triangles.
fn cuboid(centre: Vec3, size: Vec3, turn: Mat3) -> Vec<Triangle> {
    let corner = |k: usize| {
        let s = vec3([-0.5, 0.5][k & 1], [-0.5, 0.5][k >> 1 & 1], [-0.5, 0.5][k >> 2 & 1]);
        centre + turn * (s * size)
    };
    // Each face as four corner indices, CCW seen from outside.
    let faces = [[0, 4, 6, 2], [1, 3, 7, 5], [0, 1, 5, 4], [2, 6, 7, 3], [0, 2, 3, 1], [4, 5, 7, 6]];
    faces
        .iter()
        .flat_map(|f| {
            let [a, b, c, d] = f.map(corner);
            [tri(a, b, c), tri(a, c, d)]
        })
        .collect()
}

fn bounds(tris: &[Triangle]) -> (Vec3, Vec3) {
    tris.iter()
        .flat_map(|t| t.v)
        .fold((Vec3::INFINITY, Vec3::NEG_INFINITY), |(lo, hi), p| (lo.min(p), hi.max(p)))
}

/// One triangle the reference ray crosses (or nearly crosses).
#[derive(Clone, Copy, Debug)]
struct Crossing {
    t: f64,
    index: u32,
    u: f64,
    v: f64,
    /// min(u, v, 1 − u − v): negative outside the triangle.
    margin: f64,
    /// Cosine between the ray and the triangle's plane normal, signed like `normal_raw · dir`.
    cos: f64,
}

/// Every triangle whose plane the ray crosses at a point less than `slack` outside it, at any t,
/// in f64.
fn crossings(tris: &[Triangle], ray: &Ray, slack: f64) -> Vec<Crossing> {
    let (o, d) = (ray.origin.as_dvec3(), ray.dir.as_dvec3());
    let mut out = Vec::new();
    for (index, t) in tris.iter().enumerate() {
        let [p0, p1, p2] = t.v.map(|p| p.as_dvec3());
        let (e1, e2) = (p1 - p0, p2 - p0);
        let n = e1.cross(e2);
        let pvec = d.cross(e2);
        let det = e1.dot(pvec);
        if n.length() <= 1e-6 * e1.length_squared().max(e2.length_squared()) || det.abs() < 1e-12 * n.length()
        {
            continue; // degenerate, or parallel to the plane
        }
        let tvec = o - p0;
        let u = tvec.dot(pvec) / det;
        let qvec = tvec.cross(e1);
        let v = d.dot(qvec) / det;
        let t = e2.dot(qvec) / det;
        let margin = u.min(v).min(1.0 - u - v);
        if margin >= -slack {
            let cos = n.dot(d) / n.length();
            out.push(Crossing { t, index: index as u32, u, v, margin, cos });
        }
    }
    out
}

/// How far a correct f32 answer may be from the f64 one.
fn t_tolerance(t: f64, cos: f64, extent: f64) -> f64 {
    // The vertices are ~extent·6e-8 from their true position; t moves by that over |cos|.
    (1e-6 * extent + 1e-6 * t) / cos.abs().max(1e-3)
}

#[derive(Default, Debug)]
struct Tally {
    rays: usize,
    hits: usize,
    ambiguous: usize,
}

/// Checks the tracer against the reference on `rays`; returns the counts.
fn check_against_reference(tris: &[Triangle], tracer: &Tracer, rays: &[Ray]) -> Tally {
    const EDGE: f64 = 1e-5;
    let (lo, hi) = bounds(tris);
    let extent = (hi - lo).max_element() as f64 + lo.abs().max(hi.abs()).max_element() as f64;
    let hits = tracer.closest_hits(rays);
    let occluded = tracer.occluded_batch(rays);
    let mut tally = Tally { rays: rays.len(), ..Tally::default() };
    for ((ray, hit), &occ) in rays.iter().zip(&hits).zip(&occluded) {
        assert_eq!(occ, hit.is_some(), "occluded disagrees with closest_hit for {ray:?}");
        assert_eq!(tracer.closest_hit(ray), *hit, "batch and single ray differ for {ray:?}");
        if let Some(h) = hit {
            assert!(h.t.is_finite() && h.u.is_finite() && h.v.is_finite(), "{h:?}");
            assert!(h.u >= 0.0 && h.v >= 0.0 && h.u + h.v <= 1.0 + 1e-6, "{h:?}");
        }
        let (tmin, tmax) = (ray.tmin.max(MIN_T) as f64, ray.tmax as f64);
        let tol = |c: &Crossing| t_tolerance(c.t, c.cos, extent);
        let cands: Vec<Crossing> = crossings(tris, ray, EDGE)
            .into_iter()
            .filter(|c| c.t >= tmin - tol(c) && c.t <= tmax + tol(c))
            .collect();
        let inside = |c: &Crossing| c.margin > EDGE && c.t >= tmin + tol(c) && c.t <= tmax - tol(c);
        let best =
            cands.iter().filter(|c| inside(c)).min_by(|a, b| a.t.total_cmp(&b.t).then(a.index.cmp(&b.index)));
        // Decided by rounding: a doubtful crossing, or a second surface, at or before the best.
        let limit = best.map_or(f64::INFINITY, |b| b.t + tol(b));
        let ambiguous = cands.iter().any(|c| {
            let rival = best.is_some_and(|b| c.index != b.index) && c.t <= limit;
            (!inside(c) && c.t <= limit) || rival || c.cos.abs() < 1e-3
        });
        if ambiguous {
            tally.ambiguous += 1;
            if let Some(h) = hit {
                let c = cands.iter().find(|c| c.index == h.triangle);
                let c = c.unwrap_or_else(|| panic!("{ray:?} hit {h:?}, which the reference does not cross"));
                assert!((h.t as f64 - c.t).abs() <= tol(c), "{ray:?}: {h:?} vs {c:?}");
            }
            continue;
        }
        match (best, hit) {
            (None, None) => {}
            (Some(b), Some(h)) => {
                tally.hits += 1;
                assert_eq!(h.triangle, b.index, "{ray:?}: {h:?} vs {b:?}");
                assert!((h.t as f64 - b.t).abs() <= tol(b), "t: {ray:?}: {h:?} vs {b:?}");
                assert!(
                    (h.u as f64 - b.u).abs() < 1e-4 && (h.v as f64 - b.v).abs() < 1e-4,
                    "uv: {h:?} vs {b:?}"
                );
                assert_eq!(h.front, b.cos < 0.0, "front: {ray:?}: {h:?} vs {b:?}");
            }
            (b, h) => panic!("{ray:?}: tracer {h:?}, reference {b:?}"),
        }
    }
    tally
}

fn random_rays(n: usize, lo: Vec3, hi: Vec3, seed: u64) -> Vec<Ray> {
    let mut rng = Rng(seed);
    let pad = (hi - lo) * 0.1;
    (0..n)
        .map(|i| {
            let ray = Ray::new(rng.in_box(lo - pad, hi + pad), rng.on_sphere());
            // Every fourth ray is a bounded segment, as shadow rays are.
            if i % 4 == 3 {
                Ray { tmax: rng.f32() * 30.0, ..ray }
            } else {
                ray
            }
        })
        .collect()
}

#[test]
fn agrees_with_brute_force_on_a_generated_level() {
    let tris = level();
    assert!(tris.len() > 7000);
    let tracer = Tracer::build(&tris);
    let (lo, hi) = bounds(&tris);
    let mut rays = random_rays(4000, lo, hi, 1);
    // Probe-like bundles: many directions from a few points above the ground.
    let mut rng = Rng(2);
    for _ in 0..10 {
        let o = rng.in_box(vec3(-15.0, 2.0, -15.0), vec3(15.0, 8.0, 15.0));
        rays.extend((0..200).map(|_| Ray::new(o, rng.on_sphere())));
    }
    let tally = check_against_reference(&tris, &tracer, &rays);
    eprintln!("{tally:?}");
    assert!(tally.hits > rays.len() / 3, "{tally:?}");
    assert!(tally.ambiguous * 100 < tally.rays, "{tally:?}");
}

#[test]
fn agrees_with_brute_force_on_a_real_scene() {
    let Some(scenes) = util::shared_scenes("agrees_with_brute_force_on_a_real_scene") else { return };
    let scene = lpnn::scene::gltf::load(&scenes.join("godot_living_room/living_room.glb"), 1.0).unwrap();
    let tracer = Tracer::build(&scene.triangles);
    let (lo, hi) = (scene.bounds.min, scene.bounds.max);
    let rays = random_rays(2000, lo, hi, 3);
    let tally = check_against_reference(&scene.triangles, &tracer, &rays);
    eprintln!("living_room, {} triangles: {tally:?}", scene.triangles.len());
    assert!(tally.hits > rays.len() / 4, "{tally:?}");
    assert!(tally.ambiguous * 100 < tally.rays, "{tally:?}");
}

/// Rays straight down onto every vertex, edge midpoint and diagonal of the heightfield's grid,
/// and straight up from below: all must hit, none may slip through a shared edge.
#[test]
fn heightfield_has_no_cracks() {
    let tris = level();
    let tracer = Tracer::build(&tris);
    let step = 40.0 / 60.0;
    let mut n_rays = 0;
    for i in 1..60 {
        for j in 1..60 {
            let (x, z) = (i as f32 * step - 20.0, j as f32 * step - 20.0);
            for (dx, dz) in [(0.0, 0.0), (0.5, 0.0), (0.0, 0.5), (0.5, 0.5)] {
                let (x, z) = (x + dx * step, z + dz * step);
                for ray in [Ray::new(vec3(x, 50.0, z), -Vec3::Y), Ray::new(vec3(x, -50.0, z), Vec3::Y)] {
                    n_rays += 1;
                    assert!(tracer.closest_hit(&ray).is_some(), "slipped through at {ray:?}");
                }
            }
        }
    }
    assert!(n_rays > 10_000);
}

/// A hit's fields as bits, so that comparisons are exact.
type HitBits = (u32, u32, u32, u32, bool);

fn bits(hits: &[Option<Hit>]) -> Vec<Option<HitBits>> {
    hits.iter()
        .map(|h| h.map(|h| (h.t.to_bits(), h.triangle, h.u.to_bits(), h.v.to_bits(), h.front)))
        .collect()
}

#[test]
fn results_do_not_depend_on_threads_or_order() -> Result<(), rayon::ThreadPoolBuildError> {
    let tris = level();
    let (lo, hi) = bounds(&tris);
    let rays = random_rays(30_000, lo, hi, 4);
    let run = |threads: usize| -> Result<_, rayon::ThreadPoolBuildError> {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build()?;
        Ok(pool.install(|| {
            let tracer = Tracer::build(&tris);
            (bits(&tracer.closest_hits(&rays)), tracer.occluded_batch(&rays))
        }))
    };
    let one = run(1)?;
    assert_eq!(one, run(2)?);
    // Reversed batch, one ray at a time.
    let tracer = Tracer::build(&tris);
    let reversed: Vec<Option<Hit>> = rays.iter().rev().map(|r| tracer.closest_hit(r)).collect();
    let mut reversed = bits(&reversed);
    reversed.reverse();
    assert_eq!(one.0, reversed);
    Ok(())
}

/// The same triangles twice, the copies after the originals: every hit is on an original, and
/// on the lower index where two originals touch.
#[test]
fn duplicated_geometry_reports_the_lower_index() {
    let mut tris = level();
    let n = tris.len() as u32;
    tris.extend(tris.clone());
    let tracer = Tracer::build(&tris);
    let (lo, hi) = bounds(&tris);
    let rays = random_rays(3000, lo, hi, 5);
    let mut hits = 0;
    for hit in tracer.closest_hits(&rays).into_iter().flatten() {
        assert!(hit.triangle < n, "{hit:?}");
        hits += 1;
    }
    assert!(hits > 1000);
}

#[test]
fn degenerate_and_huge_inputs_give_no_nan() {
    let mut tris = level();
    let p = vec3(1.0, 2.0, 3.0);
    // Zero-area triangles at the centre of the level, and a very large one far away.
    tris.push(tri(p, p, p));
    tris.push(tri(vec3(0., 5., 0.), vec3(1., 5., 0.), vec3(2., 5., 0.)));
    tris.push(tri(vec3(1e6, 0., 0.), vec3(0., 1e6, 1e6), vec3(0., 0., 1e6)));
    let tracer = Tracer::build(&tris);
    assert_eq!(tracer.triangle_count(), tris.len() - 2);
    let mut rays = random_rays(2000, vec3(-1e3, -1e3, -1e3), vec3(1e3, 1e3, 1e3), 6);
    rays.push(Ray::new(p + Vec3::Y, -Vec3::Y));
    rays.push(Ray::new(vec3(-1., 5., 0.), Vec3::X));
    rays.push(Ray::new(Vec3::NAN, Vec3::X));
    rays.push(Ray::new(Vec3::ZERO, Vec3::NAN));
    rays.push(Ray { tmin: f32::NAN, tmax: f32::NAN, ..Ray::new(Vec3::ZERO, Vec3::Y) });
    for (ray, hit) in rays.iter().zip(tracer.closest_hits(&rays)) {
        if let Some(h) = hit {
            assert!(h.t.is_finite() && h.u.is_finite() && h.v.is_finite(), "{ray:?}: {h:?}");
            assert!(h.triangle != tris.len() as u32 - 3 && h.triangle != tris.len() as u32 - 2, "{h:?}");
        }
    }
    // Check the far triangle is really there (it has no NaN issue of its own).
    let far = Ray::new(DVec3::splat(1e6 / 3.0).as_vec3() * 2.0, -Vec3::ONE.normalize());
    assert_eq!(tracer.closest_hit(&far).map(|h| h.triangle), Some(tris.len() as u32 - 1));
}

/// Rays from random points toward every vertex, edge midpoint and centre of `tris`, and
/// segments ending on them (as shadow rays do).
fn rays_at(tris: &[Triangle], seed: u64) -> Vec<Ray> {
    let mut rng = Rng(seed);
    let mut rays = Vec::new();
    for t in tris {
        let [a, b, c] = t.v;
        for target in [a, b, c, (a + b) * 0.5, (b + c) * 0.5, (c + a) * 0.5, (a + b + c) / 3.0] {
            let from = target + rng.on_sphere() * (0.5 + 10.0 * rng.f32());
            let ray = Ray::new(from, (target - from).normalize());
            rays.push(ray);
            rays.push(Ray { tmax: (target - from).length(), ..ray });
        }
    }
    rays
}

/// Every field of every answer, bit for bit, and the occlusion answers.
fn assert_same_answers(edited: &Tracer, fresh: &Tracer, rays: &[Ray], what: &str) {
    assert_eq!(bits(&edited.closest_hits(rays)), bits(&fresh.closest_hits(rays)), "{what}: closest hits differ");
    assert_eq!(edited.occluded_batch(rays), fresh.occluded_batch(rays), "{what}: occlusion differs");
    assert_eq!(edited.triangle_count(), fresh.triangle_count(), "{what}");
}

/// A ray's answer does not depend on the BVH's shape: every obvhs build preset answers every ray
/// (from random points, and aimed at every vertex, edge and centre, where ties and shared edges
/// are decided) with the same bits as the shipped one, on the generated level.
#[test]
fn every_build_preset_gives_the_same_answers() {
    let tris = level();
    let (lo, hi) = bounds(&tris);
    let mut rays = random_rays(20_000, lo, hi, 17);
    rays.extend(rays_at(&tris, 23));
    let shipped = Tracer::build(&tris);
    for preset in BuildPreset::ALL {
        assert_same_answers(&Tracer::build_as(&tris, preset), &shipped, &rays, &format!("{preset:?}"));
    }
}

/// What the daemon does after an edit that moved a few triangles ([`Tracer::edited`]) answers
/// every ray as a BVH built afresh would: boxes moved (twice, the second edit made from the
/// first's tracer), removed, added, a degenerate one added, unrelated triangles swapped in the
/// list (new indices, same places), a triangle moved onto another's place (a tie), and rays
/// aimed at the edges and corners of everything that changed. An edit of most triangles
/// builds afresh.
#[test]
fn an_edited_tracer_answers_as_a_fresh_build() {
    let base = level();
    let n_ground = 60 * 60 * 2;
    let boxes = |tris: &[Triangle], k: usize| tris[n_ground + 12 * k..n_ground + 12 * (k + 1)].to_vec();
    let (lo, hi) = bounds(&base);
    let kept = Tracer::build(&base);

    // First edit: box 3 moved 1 m, box 7 removed, a new box, a degenerate triangle, two
    // ground triangles swapped, box 5's first triangle put exactly onto box 6's.
    let mut first = base.clone();
    for t in &mut first[n_ground + 36..n_ground + 48] {
        t.v = t.v.map(|p| p + vec3(1.0, 0.0, 0.0));
    }
    first.drain(n_ground + 84..n_ground + 96);
    first.swap(10, 2000);
    first[n_ground + 60].v = first[n_ground + 72].v;
    first.extend(cuboid(vec3(3.0, 2.0, -4.0), vec3(0.5, 0.5, 0.5), Mat3::IDENTITY));
    first.push(tri(vec3(0., 3., 0.), vec3(1., 3., 0.), vec3(2., 3., 0.)));
    let edited = kept.edited(&first).expect("a small edit is made from the kept tracer");
    let mut rays = random_rays(20_000, lo, hi, 7);
    rays.extend(rays_at(&boxes(&base, 3), 8));
    rays.extend(rays_at(&boxes(&first, 3), 9));
    rays.extend(rays_at(&boxes(&base, 7), 10));
    rays.extend(rays_at(&first[first.len() - 13..], 11));
    rays.extend(rays_at(&boxes(&first, 5), 12));
    assert_same_answers(&edited, &Tracer::build(&first), &rays, "first edit");

    // Second edit, from the first's tracer: box 3 moved on, the new box moved back out.
    let mut second = first.clone();
    for t in &mut second[n_ground + 36..n_ground + 48] {
        t.v = t.v.map(|p| p + vec3(0.0, 0.5, 0.3));
    }
    let n = second.len();
    second.drain(n - 13..n - 1);
    let twice = edited.edited(&second).expect("a second small edit");
    rays.extend(rays_at(&boxes(&second, 3), 13));
    assert_same_answers(&twice, &Tracer::build(&second), &rays, "second edit");

    // Every triangle moved: built afresh.
    let moved: Vec<Triangle> = base.iter().map(|t| tri(t.v[0] + Vec3::Y, t.v[1] + Vec3::Y, t.v[2] + Vec3::Y)).collect();
    assert!(kept.edited(&moved).is_none());
}

/// The same on a real scene: 40 of a room's triangles that rays see moved 0.3 m, rays from
/// where those saw them aimed at their corners, edge midpoints and centres, before and after.
#[test]
fn an_edited_tracer_answers_as_a_fresh_build_on_a_real_scene() {
    let Some(scenes) = util::shared_scenes("an_edited_tracer_answers_as_a_fresh_build_on_a_real_scene") else { return };
    let scene = lpnn::scene::gltf::load(&scenes.join("godot_living_room/living_room.glb"), 1.0).unwrap();
    let kept = Tracer::build(&scene.triangles);
    let mut rays = random_rays(5000, scene.bounds.min, scene.bounds.max, 14);
    let mut seen: Vec<(u32, Vec3)> = Vec::new();
    for (ray, hit) in rays.iter().zip(kept.closest_hits(&rays)) {
        if let Some(h) = hit.filter(|h| seen.len() < 40 && !seen.iter().any(|s| s.0 == h.triangle)) {
            seen.push((h.triangle, ray.origin));
        }
    }
    assert_eq!(seen.len(), 40);
    let mut edited = scene.triangles.clone();
    for &(t, _) in &seen {
        edited[t as usize].v = edited[t as usize].v.map(|p| p + vec3(0.3, 0.0, 0.0));
    }
    let tracer = kept.edited(&edited).expect("a small edit");
    for tris in [&scene.triangles, &edited] {
        for &(t, from) in &seen {
            let [a, b, c] = tris[t as usize].v;
            for target in [a, b, c, (a + b) * 0.5, (b + c) * 0.5, (c + a) * 0.5, (a + b + c) / 3.0] {
                let ray = Ray::new(from, (target - from).normalize());
                rays.extend([ray, Ray { tmax: (target - from).length(), ..ray }]);
            }
        }
    }
    assert_same_answers(&tracer, &Tracer::build(&edited), &rays, "living_room");
}
