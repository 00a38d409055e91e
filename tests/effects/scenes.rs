//! One scene per effect the effects plan can skip, each lacking that effect, with the settings
//! of its planned run and of its forced-on run (`trace.force_effects`, and for `bounces =
//! "auto"` the most bounces it would ever run). Shared by `tests/effects_plan.rs` (the proof)
//! and `benches/effects.rs` (the time it saves).

use lpnn::config::{self, Config, Layer};
use lpnn::scene::export::{box_mesh, mode, GltfBuilder, MaterialDesc, Transform};
use lpnn::transport::plan::MAX_AUTO_BOUNCES;
use std::path::{Path, PathBuf};

pub struct Case {
    /// The effect, as the plan's summary names it.
    pub effect: &'static str,
    pub scene: PathBuf,
    pub planned: Config,
    pub forced: Config,
}

/// A closed 4.5 m room seen from inside (or without its ceiling when `open`), of albedo
/// `albedo`, with a 1 m block on the floor; `glow` makes the ceiling emit radiance 1.
fn room(dir: &Path, name: &str, albedo: [f32; 3], open: bool, glow: bool) -> PathBuf {
    let mut b = GltfBuilder::new();
    let walls = b.material(&MaterialDesc::diffuse("walls", albedo));
    let ceiling = b.material(&MaterialDesc { emissive: if glow { [1.0; 3] } else { [0.0; 3] }, ..MaterialDesc::diffuse("ceiling", albedo) });
    let (corners, mut indices) = box_mesh([-2.25; 3], [2.25; 3]);
    indices.chunks_exact_mut(3).for_each(|t| t.swap(1, 2));
    // Faces in `box_mesh` order: x−, x+, y− (floor), y+ (ceiling), z−, z+.
    let (ceiling_tris, rest) = (&indices[18..24], [&indices[..18], &indices[24..]].concat());
    let mesh = b.mesh("walls", &corners, Some(&rest), mode::TRIANGLES, Some(walls));
    b.node("walls", Transform::Identity, Some(mesh), None, &[]);
    if !open {
        let mesh = b.mesh("ceiling", &corners, Some(ceiling_tris), mode::TRIANGLES, Some(ceiling));
        b.node("ceiling", Transform::Identity, Some(mesh), None, &[]);
    }
    b.add_box("block", [-0.5, -2.25, -0.5], [0.5, -1.25, 0.5], Some(walls));
    let path = dir.join(name);
    b.write_glb(&path).unwrap();
    path
}

const LAMP: &str = "[[lights]]\nname = \"lamp\"\ntype = \"point\"\nposition = [0.25, 1.5, 0.25]\nintensity = 30.0\n";
const FAR_LAMP: &str = "[[lights]]\nname = \"far lamp\"\ntype = \"point\"\nposition = [50.0, 0.0, 0.0]\nintensity = 1000.0\nrange = 10.0\n";
const BLACK_LAMP: &str = "[[lights]]\nname = \"black lamp\"\ntype = \"point\"\nposition = [-1.0, 1.0, 0.0]\nintensity = 0.0\n";
const BLACK_SPOT: &str = "[[lights]]\nname = \"black spot\"\ntype = \"spot\"\nposition = [1.0, 2.0, 1.0]\ndirection = [0.0, -1.0, 0.0]\nintensity = 0.0\n";

/// Every case, its scene written into `dir`, with ELPs `spacing` metres apart tracing `rays`
/// rays each (small for the tests, larger for timings that mean something).
pub fn cases(dir: &Path, spacing: f64, rays: u32) -> Vec<Case> {
    let settings = |lights: &str| -> (Config, Config) {
        let text = format!("[volume]\nmin = [-2.0, -2.0, -2.0]\nmax = [2.0, 2.0, 2.0]\n[grid]\nspacing = {spacing:?}\n[trace]\nrays = {rays}\nbounces = 2\n{lights}");
        let planned = config::merge([Layer::parse("effects case", &text).unwrap()]).unwrap();
        let mut forced = planned.clone();
        forced.trace.force_effects = true;
        (planned, forced)
    };
    let grey = [0.6; 3];
    let coloured = [0.7, 0.5, 0.3];
    let case = |effect, scene, (planned, forced): (Config, Config)| Case { effect, scene, planned, forced };
    // Dark walls (albedo 0.05): `auto` stops after one bounce, since the next would add < 1 %;
    // forced, it runs the most `auto` ever would.
    let (mut auto, mut most) = settings(LAMP);
    auto.trace.bounces = config::Bounces::Auto;
    most.trace.bounces = config::Bounces::Fixed(MAX_AUTO_BOUNCES);
    vec![
        case("lights out of reach or black", room(dir, "lights.glb", coloured, false, false), settings(&[LAMP, FAR_LAMP, BLACK_LAMP].concat())),
        case("emission", room(dir, "emission.glb", coloured, false, false), settings(LAMP)),
        case("sky", room(dir, "sky.glb", coloured, true, false), settings(LAMP)),
        case("spot cones", room(dir, "spot.glb", coloured, false, false), settings(&[LAMP, BLACK_SPOT].concat())),
        case("direct light at probes", room(dir, "probe_light.glb", coloured, false, true), settings(BLACK_LAMP)),
        case("one channel (grey)", room(dir, "grey.glb", grey, false, false), settings(LAMP)),
        case("shading (nothing emits)", room(dir, "dark.glb", coloured, false, false), settings("")),
        case("bounces (auto)", room(dir, "bounces.glb", [0.05; 3], false, false), (auto, most)),
    ]
}
