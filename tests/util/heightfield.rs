//! A bumpy heightfield for tracer tests, shared with the tracer's unit tests.

use glam::{vec3, Vec3};

/// A 40 m × 40 m bumpy heightfield of 60 × 60 quads (an indexed grid, so neighbours share
/// vertices exactly), each quad two triangles with their front side up (+y): CCW seen from above.
pub fn heightfield() -> Vec<[Vec3; 3]> {
    const N: usize = 60;
    let height = |x: f32, z: f32| 1.5 * (0.31 * x).sin() * (0.23 * z).cos() + 0.4 * (1.7 * x + 0.9 * z).sin();
    let vertex = |i: usize, j: usize| {
        let (x, z) = (i as f32 / N as f32 * 40.0 - 20.0, j as f32 / N as f32 * 40.0 - 20.0);
        vec3(x, height(x, z), z)
    };
    let mut tris = Vec::new();
    for i in 0..N {
        for j in 0..N {
            let (a, b, c, d) = (vertex(i, j), vertex(i + 1, j), vertex(i + 1, j + 1), vertex(i, j + 1));
            tris.push([a, c, b]);
            tris.push([a, d, c]);
        }
    }
    tris
}
