//! The measuring stick: how well a probe set reproduces the light where dynamic objects go.
//!
//! An [`EvalSet`] is a set of evaluation points (EPs) in the volume's free space with a *traced*
//! reference at each (the same transport as the ELPs, with `eval.reference_rays` rays), not an
//! interpolation of dense probes: the error then includes what the probe lattice itself misses,
//! and the dense set's error is the floor any subset can reach. A second reference with another
//! seed measures the reference's own noise, the floor of the floor.
//!
//! Two sets come from one scene: the *objective's* points, from `trace.seed`, which greedy and
//! LumiProbes decimate against, and the *held-out* points ([`held_out`]), on which every
//! measurement is taken unless asked otherwise.
//!
//! A probe set is evaluated by tetrahedralizing it ([`crate::tetra`]), interpolating at every EP
//! exactly as an engine would, and comparing irradiance ([`metric`]).

pub mod metric;
pub mod points;

use crate::config::Config;
use crate::grid::Elp;
use crate::scene::{Aabb, Scene};
use crate::sh::Sh9Rgb;
use crate::tetra::{TetraError, Tetrahedralization, Weights};
use crate::trace::Tracer;
use crate::transport::{self, plan::EffectsPlan};
use glam::Vec3;
use metric::{EpError, Errors};
use rayon::prelude::*;

/// Mixed into `trace.seed` for the references, so they never reuse an ELP's random numbers.
const REFERENCE_SEED_SALT: u64 = 0x5245_4645_5245_4E43;
const NOISE_SEED_SALT: u64 = 0x4E4F_4953_4520_5345;
/// Mixed into `trace.seed` for held-out evaluation points.
const HELD_OUT_SEED_SALT: u64 = 0x484F_4C44_4F55_5421;

/// `config` with the seed of the held-out evaluation points: other points and other reference
/// rays than the ones the error-driven methods decimate against (those come from `trace.seed`),
/// so a placement is never measured on the points it was fitted to.
pub fn held_out(config: &Config) -> Config {
    let mut held_out = config.clone();
    held_out.trace.seed ^= HELD_OUT_SEED_SALT;
    held_out
}

/// `config` with as many evaluation points as the error-driven methods' objective needs for
/// `candidates` valid ELPs: `eval.points`, or `eval.points_per_elp` per candidate if that is more.
pub fn for_objective(config: &Config, candidates: usize) -> std::borrow::Cow<'_, Config> {
    let wanted = (config.eval.points_per_elp * candidates as f64).ceil().min(f64::from(1u32 << 22)) as u32;
    if wanted <= config.eval.points {
        return std::borrow::Cow::Borrowed(config);
    }
    let mut more = config.clone();
    more.eval.points = wanted;
    std::borrow::Cow::Owned(more)
}

/// Queries per chunk of parallel point location: fixed, so results never depend on thread count.
const LOCATE_CHUNK: usize = 256;

/// Evaluation points and their traced reference light.
#[derive(Clone, Debug)]
pub struct EvalSet {
    /// Local frame.
    pub points: Vec<Vec3>,
    pub reference: Vec<Sh9Rgb>,
    /// The error of an independent second reference against the first: the noise floor (zero
    /// for an [`EvalSet::objective`]).
    pub reference_noise: Errors,
}

impl EvalSet {
    /// Places EPs in `volume` and traces their references with `plan`'s effects, and a second
    /// reference for the noise.
    pub fn build(scene: &Scene, tracer: &Tracer, volume: Aabb, config: &Config, plan: &EffectsPlan) -> EvalSet {
        let mut set = EvalSet::objective(scene, tracer, volume, config, plan);
        let second = trace_reference(scene, tracer, &set.points, config, plan, NOISE_SEED_SALT);
        set.reference_noise = Errors::between(&second, &set.reference);
        set
    }

    /// The same points and reference without the second reference (half the rays), for what
    /// only decimates against them; its `reference_noise` is zero, not measured.
    pub fn objective(scene: &Scene, tracer: &Tracer, volume: Aabb, config: &Config, plan: &EffectsPlan) -> EvalSet {
        let (points, eps, reference_config) = objective_inputs(scene, tracer, volume, config);
        let reference = transport::bake_points(scene, tracer, &eps, &reference_config, plan, &|| ()).elps.into_iter().map(|e| e.sh).collect();
        EvalSet { points, reference, reference_noise: Errors::default() }
    }

    /// Points with, as their reference, what probes at `positions` carrying `sh` give there (the
    /// dense set's light, for an objective that costs no rays); no noise of its own.
    pub fn interpolated(points: Vec<Vec3>, positions: &[Vec3], sh: &[Sh9Rgb]) -> Result<EvalSet, TetraError> {
        let reference = interpolate(&Tetrahedralization::new(positions)?, sh, &points);
        Ok(EvalSet { points, reference, reference_noise: Errors::default() })
    }

    /// The error of probes at `positions` (local frame) carrying `sh`.
    pub fn error_of(&self, positions: &[Vec3], sh: &[Sh9Rgb]) -> Result<Errors, TetraError> {
        let mesh = Tetrahedralization::new(positions)?;
        Ok(Errors::between(&interpolate(&mesh, sh, &self.points), &self.reference))
    }

    /// The same, and each EP's part of it (what `lpnnd eval` writes for the live view).
    pub fn errors_by_point(&self, positions: &[Vec3], sh: &[Sh9Rgb]) -> Result<(Errors, Vec<EpError>), TetraError> {
        let eps = self.ep_errors(&Tetrahedralization::new(positions)?, sh);
        Ok((Errors::of(&eps), eps))
    }

    /// Per-EP errors of interpolating `sh` over `mesh` (for searches that update a few at a time).
    pub fn ep_errors(&self, mesh: &Tetrahedralization, sh: &[Sh9Rgb]) -> Vec<EpError> {
        interpolate(mesh, sh, &self.points).iter().zip(&self.reference).map(|(a, b)| EpError::between(a, b)).collect()
    }
}

fn trace_reference(scene: &Scene, tracer: &Tracer, points: &[Vec3], config: &Config, plan: &EffectsPlan, salt: u64) -> Vec<Sh9Rgb> {
    let (eps, reference_config) = reference_inputs(points, config, salt);
    transport::bake_points(scene, tracer, &eps, &reference_config, plan, &|| ()).elps.into_iter().map(|e| e.sh).collect()
}

/// The EPs as transport sees them, and the settings a reference at them is traced with.
fn reference_inputs(points: &[Vec3], config: &Config, salt: u64) -> (Vec<Elp>, Config) {
    let mut reference_config = config.clone();
    reference_config.trace.rays = config.eval.reference_rays;
    reference_config.trace.seed = config.trace.seed ^ salt;
    let eps: Vec<Elp> = points.iter().enumerate().map(|(i, &position)| Elp { id: points::point_id(i), position }).collect();
    (eps, reference_config)
}

/// The objective's points in `volume` as transport sees them, and the settings their reference
/// is traced with: what [`EvalSet::objective`] traces, for a caller that keeps its records
/// ([`crate::cache::points`]).
pub fn objective_inputs(scene: &Scene, tracer: &Tracer, volume: Aabb, config: &Config) -> (Vec<Vec3>, Vec<Elp>, Config) {
    let points = points::evaluation_points(scene, tracer, volume, config);
    let (eps, reference_config) = reference_inputs(&points, config, REFERENCE_SEED_SALT);
    (points, eps, reference_config)
}

/// The SH an engine would use at each of `points`: tetrahedral interpolation of the probes' `sh`
/// (nearest hull face outside the hull).
pub fn interpolate(mesh: &Tetrahedralization, sh: &[Sh9Rgb], points: &[Vec3]) -> Vec<Sh9Rgb> {
    locate(mesh, points).iter().map(|w| blend(sh, w)).collect()
}

/// The interpolation weights of every one of `points`, located in parallel.
pub fn locate(mesh: &Tetrahedralization, points: &[Vec3]) -> Vec<Weights> {
    points.par_chunks(LOCATE_CHUNK).flat_map_iter(|chunk| mesh.locate_all(chunk)).collect()
}

/// `Σ wᵢ · shᵢ` for one location.
pub fn blend(sh: &[Sh9Rgb], w: &Weights) -> Sh9Rgb {
    Sh9Rgb::weighted_sum((0..4).filter(|&k| w.weights[k] != 0.0).map(|k| (&sh[w.indices[k] as usize], w.weights[k])))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_objective_has_points_per_elp_above_the_floor() {
        let config = Config::default();
        assert_eq!((config.eval.points, config.eval.points_per_elp), (2000, 0.2));
        assert!(matches!(for_objective(&config, 10_000), std::borrow::Cow::Borrowed(_)), "0.2 × 10k is the floor itself");
        let more = for_objective(&config, 53_008);
        assert_eq!(more.eval.points, 10_602);
        assert_eq!(Config { eval: config.eval.clone(), ..more.into_owned() }, config, "only the point count changes");
        let mut off = config.clone();
        off.eval.points_per_elp = 0.0;
        assert_eq!(for_objective(&off, 1 << 30).eval.points, 2000);
    }
}
