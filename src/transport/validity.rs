//! Telling free space from the inside of geometry.
//!
//! From a fixed set of directions (the same for every ELP, so the test is reproducible and cheap
//! to reason about), an ELP inside a closed solid sees mostly the solid's back faces. A back face
//! counts when its material is single-sided, or when it belongs to a watertight primitive (a box
//! marked `doubleSided` still has an inside). Open double-sided geometry (leaves, sheets,
//! single-layer walls) is front from both sides: it encloses nothing.

use crate::sampling::fibonacci_sphere;
use crate::scene::Scene;
use super::{Oracle, Query, Traced};
use crate::trace::{Ray, Tracer};
use glam::Vec3;

/// The fixed validity directions: an unrotated spherical Fibonacci set.
pub fn directions(count: u32) -> Vec<Vec3> {
    fibonacci_sphere(count as usize)
}

/// Whether `position` is in free space: at most `limit` (a fraction) of the `directions` from it
/// first hit the back of a solid. Rays are cast in order and casting stops as soon as the answer
/// is certain, so the result is exact; the second value is the number of rays cast.
pub fn is_free_space(scene: &Scene, tracer: &Tracer, position: Vec3, directions: &[Vec3], limit: f64) -> (bool, u64) {
    // Validity reads no distances, so "near" is never asked for.
    is_free_space_with(scene, position, directions, limit, &mut Traced::new_with_near(tracer, 0.0))
}

/// [`is_free_space`], the rays answered by `oracle`.
pub fn is_free_space_with<O: Oracle>(scene: &Scene, position: Vec3, directions: &[Vec3], limit: f64, oracle: &mut O) -> (bool, u64) {
    let n = directions.len();
    let max_back = (limit * n as f64).floor() as usize;
    let mut n_back = 0;
    for (cast, &dir) in directions.iter().enumerate() {
        let back = oracle.closest(&Ray::new(position, dir), Query::Validity(cast as u32)).is_some_and(|hit| {
            let i = hit.triangle as usize;
            let material = &scene.materials[scene.triangles[i].material as usize];
            !hit.front && (!material.double_sided || scene.closed[i])
        });
        n_back += usize::from(back);
        let remaining = n - cast - 1;
        if n_back > max_back || n_back + remaining <= max_back {
            return (n_back <= max_back, cast as u64 + 1);
        }
    }
    (true, n as u64)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::export::GltfBuilder;

    #[test]
    fn inside_a_solid_box_is_not_free_space_and_the_answer_comes_early() {
        let mut b = GltfBuilder::new();
        b.add_box("solid", [-1.0; 3], [1.0; 3], None);
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("box.glb");
        std::fs::write(&path, b.to_glb()).unwrap();
        let scene = crate::scene::gltf::load(&path, 1.0).unwrap();
        let tracer = Tracer::build(&scene.triangles);
        let dirs = directions(64);
        let (free, cast) = is_free_space(&scene, &tracer, Vec3::ZERO, &dirs, 0.3);
        assert!(!free);
        assert_eq!(cast, 20, "certain after 20 back faces (> 0.3 × 64 = 19.2)");
        let (free, cast) = is_free_space(&scene, &tracer, Vec3::new(3.0, 0.0, 0.0), &dirs, 0.3);
        assert!(free);
        assert!(cast < 64, "no back face can be seen from outside: certain before the last ray ({cast})");
        assert!(is_free_space(&scene, &tracer, Vec3::ZERO, &dirs, 1.0).0, "limit 1 accepts everything");
    }
}
