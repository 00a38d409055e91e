//! A synthetic decimation input shared by the selection benches: a lattice of unit spacing lit by
//! three coloured point lights with inverse-square falloff, EPs uniform in its box, no bake.

use glam::{DVec3, IVec3, Vec3};
use lpnn::eval::{metric::Errors, EvalSet};
use lpnn::grid::Grid;
use lpnn::pipeline::Silent;
use lpnn::sampling::HashRng;
use lpnn::select::{select, Method, Selection};
use lpnn::sh::Sh9Rgb;
use lpnn::transport::ElpLight;
use std::time::Instant;

const LIGHTS: [(Vec3, Vec3); 3] = [
    (Vec3::new(-0.5, 1.0, -0.5), Vec3::new(6.0, 4.0, 2.0)),
    (Vec3::new(20.0, 3.0, 12.0), Vec3::new(1.0, 3.0, 6.0)),
    (Vec3::new(8.0, 8.0, 4.0), Vec3::new(3.0, 3.0, 3.0)),
];

fn light_at(x: Vec3) -> Sh9Rgb {
    let mut sh = Sh9Rgb::ZERO;
    sh.coeffs[0] = Vec3::new(0.05, 0.06, 0.08);
    for (position, colour) in LIGHTS {
        let to = position - x;
        let delta = Sh9Rgb::from_delta(to.normalize(), colour / (1.0 + to.length_squared()));
        sh.coeffs.iter_mut().zip(delta.coeffs).for_each(|(a, b)| *a += b);
    }
    sh
}

pub struct Case {
    pub grid: Grid,
    pub light: Vec<ElpLight>,
    pub eval: EvalSet,
}

pub fn case(dims: IVec3, eval_points: usize) -> Case {
    let grid = Grid::new(1.0, DVec3::ZERO, (dims - 1).as_dvec3(), |id| id.as_vec3()).unwrap();
    let light = grid.elps.iter().map(|e| ElpLight { sh: light_at(e.position), valid: true, occlusion: 0.0, normal_variance: 0.0 }).collect();
    let mut rng = HashRng::new(IVec3::ZERO, 1, 0);
    let extent = (dims - 1).as_vec3();
    let points: Vec<Vec3> = (0..eval_points).map(|_| Vec3::new(rng.next_f32(), rng.next_f32(), rng.next_f32()) * extent).collect();
    let reference = points.iter().map(|&p| light_at(p)).collect();
    Case { grid, light, eval: EvalSet { points, reference, reference_noise: Errors::default() } }
}

/// Seconds `method` takes on `case` (given `scores` for the model) and the luminance SMAPE of the
/// probes it keeps, against the case's reference.
pub fn run(case: &Case, method: Method, scores: Option<&[f32]>) -> (f64, f64, Selection) {
    let t = Instant::now();
    let selection = select(&case.grid, &case.light, method, Some(&case.eval), scores, &Silent).unwrap();
    let seconds = t.elapsed().as_secs_f64();
    let positions: Vec<Vec3> = selection.kept.iter().map(|&i| case.grid.elps[i].position).collect();
    let sh: Vec<Sh9Rgb> = selection.kept.iter().map(|&i| case.light[i].sh).collect();
    (seconds, case.eval.error_of(&positions, &sh).unwrap().lum_smape, selection)
}
