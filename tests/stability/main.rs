//! Hard cases stay numerically stable (issue 7): a named test per case, each checking that every
//! output is finite, that the documented behaviour holds, and, where a well-conditioned version
//! of the same case exists, that the two agree within a stated tolerance.
//!
//! The scenes are built here, in metres, and written in whatever units and at whatever offset a
//! case needs, so the well-conditioned twin is the same level written plainly.

mod frames;

use glam::DVec3;
use lpnn::config::{self, Config, Layer};
use lpnn::scene::export::{box_mesh, mode, GltfBuilder, LightDesc, MaterialDesc, Transform};
use std::path::{Path, PathBuf};

fn settings(text: &str) -> Config {
    config::merge([Layer { origin: "test".into(), table: text.parse().unwrap() }]).unwrap()
}

fn write_glb(dir: &Path, name: &str, b: &GltfBuilder) -> PathBuf {
    let path = dir.join(name);
    std::fs::write(&path, b.to_glb()).unwrap();
    path
}

/// How a level described in metres is written to its file: `scene units = (metres + offset_m) /
/// unit_scale`, in f64, then stored as the file's f32.
#[derive(Clone, Copy, Debug)]
struct Placing {
    unit_scale: f64,
    offset_m: DVec3,
}

impl Placing {
    const PLAIN: Placing = Placing { unit_scale: 1.0, offset_m: DVec3::ZERO };

    fn units(&self, metres: [f64; 3]) -> [f32; 3] {
        ((DVec3::from(metres) + self.offset_m) / self.unit_scale).as_vec3().to_array()
    }

    /// A TOML array of scene units, for the side-car.
    fn toml(&self, metres: [f64; 3]) -> String {
        let u = (DVec3::from(metres) + self.offset_m) / self.unit_scale;
        format!("[{:?}, {:?}, {:?}]", u.x, u.y, u.z)
    }
}

/// The test room: a closed 4.5 m box seen from inside (grey, one wall red), a white block on the
/// floor and a warm point light under the ceiling. Every coordinate is a multiple of 0.25 m, so
/// the plain file holds it exactly.
fn room(dir: &Path, name: &str, at: Placing) -> PathBuf {
    const HALF: f64 = 2.25;
    let mut b = GltfBuilder::new();
    let grey = b.material(&MaterialDesc::diffuse("grey", [0.6, 0.6, 0.6]));
    let red = b.material(&MaterialDesc::diffuse("red", [0.7, 0.1, 0.1]));
    let white = b.material(&MaterialDesc::diffuse("white", [0.8, 0.8, 0.8]));
    let (corners, mut indices) = box_mesh([-HALF as f32; 3], [HALF as f32; 3]);
    indices.chunks_exact_mut(3).for_each(|t| t.swap(1, 2));
    let positions: Vec<[f32; 3]> = corners.iter().map(|c| at.units(c.map(f64::from))).collect();
    // The box's first face (x = min) is the red wall; the rest is grey.
    let (red_wall, rest) = indices.split_at(6);
    let mesh = b.mesh("red wall", &positions, Some(red_wall), mode::TRIANGLES, Some(red));
    b.node("red wall", Transform::Identity, Some(mesh), None, &[]);
    let mesh = b.mesh("walls", &positions, Some(rest), mode::TRIANGLES, Some(grey));
    b.node("walls", Transform::Identity, Some(mesh), None, &[]);
    let (block, block_indices) = box_mesh([-0.5, -2.25, -0.5], [0.5, -1.25, 0.5]);
    let block: Vec<[f32; 3]> = block.iter().map(|c| at.units(c.map(f64::from))).collect();
    let mesh = b.mesh("block", &block, Some(&block_indices), mode::TRIANGLES, Some(white));
    b.node("block", Transform::Identity, Some(mesh), None, &[]);
    let lamp = b.light("lamp", &LightDesc::Point { color: [1.0, 0.8, 0.6], intensity: 30.0, range: None });
    b.node("lamp", Transform::translation(at.units([0.25, 1.5, 0.25])), None, Some(lamp), &[]);
    write_glb(dir, name, &b)
}

/// Settings for [`room`] written with `at`: probes 0.5 m apart over the inner 4 m.
fn room_settings(at: Placing, extra: &str) -> Config {
    settings(&format!(
        "unit_scale = {:?}\n[volume]\nmin = {}\nmax = {}\n[grid]\nspacing = 0.5\n[trace]\nrays = 64\nbounces = 1\n{extra}",
        at.unit_scale,
        at.toml([-2.0; 3]),
        at.toml([2.0; 3]),
    ))
}
