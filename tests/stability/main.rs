//! Hard cases stay numerically stable (issue 7): a named test per case, each checking that every
//! output is finite, that the documented behaviour holds, and, where a well-conditioned version
//! of the same case exists, that the two agree within a stated tolerance.
//!
//! The scenes are built here, in metres, and written in whatever units and at whatever offset a
//! case needs, so the well-conditioned twin is the same level written plainly.

mod delaunay;
mod empty;
mod frames;
mod geometry;
mod light;
mod sh;

use glam::DVec3;
use lpnn::config::{self, Config, Layer};
use lpnn::eval::metric::Errors;
use lpnn::sh::Sh9Rgb;
use lpnn::scene::export::{box_mesh, mode, GltfBuilder, LightDesc, MaterialDesc, Transform};
use std::path::{Path, PathBuf};

fn settings(text: &str) -> Config {
    config::merge([Layer::parse("test", text).unwrap()]).unwrap()
}

/// `b` written as `dir/name`.
fn write_glb(dir: &Path, name: &str, b: &GltfBuilder) -> PathBuf {
    let path = dir.join(name);
    b.write_glb(&path).unwrap();
    path
}

/// How far two lists of SH are apart by the measuring stick (`eval::metric`): the larger of the
/// luminance and chroma relative RMSE of their irradiance over 14 normals.
fn light_difference(a: &[Sh9Rgb], b: &[Sh9Rgb]) -> f64 {
    let e = Errors::between(a, b);
    e.lum_rel_rmse.max(e.chroma_rel_rmse)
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

/// A mesh of `indices` into `corners` (metres), written with `at`, as its own root node.
fn add_mesh(b: &mut GltfBuilder, name: &str, at: Placing, corners: &[[f32; 3]], indices: &[u32], material: usize) {
    let positions: Vec<[f32; 3]> = corners.iter().map(|c| at.units(c.map(f64::from))).collect();
    let mesh = b.mesh(name, &positions, Some(indices), mode::TRIANGLES, Some(material));
    b.node(name, Transform::Identity, Some(mesh), None, &[]);
}

/// The corners and triangles of a box seen from inside (faces turned inward); the first two
/// triangles are the x = min wall.
fn inward_box(min: [f32; 3], max: [f32; 3]) -> (Vec<[f32; 3]>, Vec<u32>) {
    let (corners, mut indices) = box_mesh(min, max);
    indices.chunks_exact_mut(3).for_each(|t| t.swap(1, 2));
    (corners, indices)
}

/// The test room: a closed 4.5 m box seen from inside (grey, one wall red), a white block on the
/// floor and a warm point light of `lamp_cd` candela under the ceiling. Every coordinate is a
/// multiple of 0.25 m, so the plain file holds it exactly.
fn room(dir: &Path, name: &str, at: Placing, lamp_cd: f32) -> PathBuf {
    write_glb(dir, name, &room_builder(at, lamp_cd))
}

/// [`room`], still open for more geometry.
fn room_builder(at: Placing, lamp_cd: f32) -> GltfBuilder {
    let mut b = GltfBuilder::new();
    let grey = b.material(&MaterialDesc::diffuse("grey", [0.6, 0.6, 0.6]));
    let red = b.material(&MaterialDesc::diffuse("red", [0.7, 0.1, 0.1]));
    let white = b.material(&MaterialDesc::diffuse("white", [0.8, 0.8, 0.8]));
    let (corners, indices) = inward_box([-2.25; 3], [2.25; 3]);
    let (red_wall, rest) = indices.split_at(6);
    add_mesh(&mut b, "red wall", at, &corners, red_wall, red);
    add_mesh(&mut b, "walls", at, &corners, rest, grey);
    let (block, block_indices) = box_mesh([-0.5, -2.25, -0.5], [0.5, -1.25, 0.5]);
    add_mesh(&mut b, "block", at, &block, &block_indices, white);
    let lamp = b.light("lamp", &LightDesc::Point { color: [1.0, 0.8, 0.6], intensity: lamp_cd, range: None });
    b.node("lamp", Transform::translation(at.units([0.25, 1.5, 0.25])), None, Some(lamp), &[]);
    b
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

/// Every probe coefficient and every feature of a placement is finite.
fn assert_finite(p: &lpnn::pipeline::Placement) {
    for probe in &p.file.probes {
        assert!(probe.sh.iter().all(|c| c.is_finite()), "{:?}", probe.sh);
    }
    for f in p.features() {
        assert!(f.iter().all(|v| v.is_finite()), "{f:?}");
    }
}
