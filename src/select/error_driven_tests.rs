//! Tests of the error-driven methods on synthetic light fields: a point light near one corner of a
//! lattice, so the error is concentrated where a good method keeps its probes.

use super::greedy::{self, Evaluation, Schedule};
use super::objective::{Metric, Objective};
use super::*;
use crate::eval::metric::Errors;
use crate::pipeline::Silent;
use crate::sampling::HashRng;
use glam::{DVec3, IVec3};

/// Strong, colourful light falling off from a point just outside the lattice's low corner.
fn light_at(x: Vec3) -> Sh9Rgb {
    let to_light = Vec3::new(-0.6, -0.4, -0.5) - x;
    let mut sh = Sh9Rgb::from_delta(to_light.normalize(), Vec3::new(4.0, 2.5, 1.0) / to_light.length_squared());
    sh.coeffs[0] += Vec3::new(0.05, 0.08, 0.12);
    sh
}

fn rng(stream: u64) -> HashRng {
    HashRng::new(IVec3::ZERO, 7, stream)
}

/// `count` EPs in the lattice's box grown by `margin` (so some lie outside the hull).
fn eval_points(extent: f32, margin: f32, count: usize, stream: u64) -> EvalSet {
    let mut r = rng(stream);
    let points: Vec<Vec3> = (0..count).map(|_| Vec3::new(r.next_f32(), r.next_f32(), r.next_f32()) * (extent + 2.0 * margin) - margin).collect();
    let reference = points.iter().map(|&p| light_at(p)).collect();
    EvalSet { points, reference, reference_noise: Errors::default() }
}

/// An `n`³ lattice of unit spacing with a fraction `holes` of its ELPs invalid, lit by [`light_at`].
fn lattice(n: i32, holes: f32, stream: u64) -> (Grid, Vec<ElpLight>) {
    let grid = Grid::new(1.0, DVec3::ZERO, DVec3::splat(n as f64 - 1.0), |id| id.as_vec3()).unwrap();
    let mut r = rng(stream);
    let light = grid.elps.iter().map(|e| ElpLight { sh: light_at(e.position), valid: r.next_f32() >= holes, occlusion: 0.0, normal_variance: 0.0 }).collect();
    (grid, light)
}

/// The decimation inputs of a lattice's valid ELPs, with the hull anchors flagged.
fn inputs(grid: &Grid, light: &[ElpLight], eval: &EvalSet, metric: Metric) -> (Vec<Vec3>, Objective, Vec<bool>) {
    let candidates: Vec<usize> = (0..light.len()).filter(|&i| light[i].valid).collect();
    let positions: Vec<Vec3> = candidates.iter().map(|&i| grid.elps[i].position).collect();
    let sh: Vec<Sh9Rgb> = candidates.iter().map(|&i| light[i].sh).collect();
    let anchors = hull_anchors(grid, &candidates);
    let is_anchor = candidates.iter().map(|c| anchors.binary_search(c).is_ok()).collect();
    let reference = match metric {
        Metric::LumSmape => eval.reference.clone(),
        Metric::LumiProbes => crate::eval::interpolate(&Tetrahedralization::new(&positions).unwrap(), &sh, &eval.points),
    };
    (positions.clone(), Objective::new(metric, &sh, &eval.points, &reference), is_anchor)
}

/// Random points in the unit cube plus its corners; every hull vertex is an anchor.
fn scattered(count: usize, stream: u64) -> (Vec<Vec3>, Vec<Sh9Rgb>, Vec<bool>) {
    let mut r = rng(stream);
    let corners = (0..8).map(|k| Vec3::new((k & 1) as f32, (k >> 1 & 1) as f32, (k >> 2) as f32));
    let positions: Vec<Vec3> = corners.chain((0..count).map(|_| Vec3::new(r.next_f32(), r.next_f32(), r.next_f32()))).collect();
    let mesh = Tetrahedralization::new(&positions).unwrap();
    let mut anchors = vec![false; positions.len()];
    mesh.hull_faces().iter().flatten().for_each(|&v| anchors[v as usize] = true);
    (positions.clone(), positions.iter().map(|&p| light_at(p)).collect(), anchors)
}

fn order(d: &Decimation) -> Vec<usize> {
    d.removals.iter().map(|r| r.index).collect()
}

fn assert_same_decimation(a: &Decimation, b: &Decimation) {
    assert_eq!(order(a), order(b), "removal orders differ");
    for (x, y) in a.removals.iter().zip(&b.removals) {
        assert!((x.error - y.error).abs() <= 1e-9 * y.error.max(1e-12), "errors after removing {}: {} vs {}", x.index, x.error, y.error);
    }
}

#[test]
fn local_and_global_evaluation_remove_in_the_same_order() {
    // A lattice with holes (cospherical ties, hull points that are not anchors, EPs outside the
    // hull) and scattered points.
    let (grid, light) = lattice(5, 0.25, 1);
    let eval = eval_points(4.0, 0.3, 150, 2);
    let (positions, objective, anchors) = inputs(&grid, &light, &eval, Metric::LumSmape);
    let stop = Stop::at_budget(30);
    let local = greedy::decimate(&positions, &objective, &anchors, stop, Schedule::Sequential, Evaluation::Local, &Silent).unwrap();
    let global = greedy::decimate(&positions, &objective, &anchors, stop, Schedule::Sequential, Evaluation::Global, &Silent).unwrap();
    assert_eq!(local.kept.len(), 30);
    assert_same_decimation(&local, &global);

    // Fewer EPs than probes: most probes start blended by none and cost nothing.
    let eval = eval_points(4.0, 0.3, 12, 5);
    let (positions, objective, anchors) = inputs(&grid, &light, &eval, Metric::LumSmape);
    let local = greedy::decimate(&positions, &objective, &anchors, stop, Schedule::Sequential, Evaluation::Local, &Silent).unwrap();
    let global = greedy::decimate(&positions, &objective, &anchors, stop, Schedule::Sequential, Evaluation::Global, &Silent).unwrap();
    let free = std::iter::once(local.initial_error).chain(local.removals.iter().map(|r| r.error)).collect::<Vec<_>>().windows(2).filter(|w| w[0] == w[1]).count();
    assert!(free > 20, "{free} removals cost nothing");
    assert_same_decimation(&local, &global);

    let (positions, sh, anchors) = scattered(60, 3);
    let eval = eval_points(1.0, 0.1, 200, 4);
    let objective = Objective::new(Metric::LumSmape, &sh, &eval.points, &eval.reference);
    let local = greedy::decimate(&positions, &objective, &anchors, Stop::default(), Schedule::Sequential, Evaluation::Local, &Silent).unwrap();
    let global = greedy::decimate(&positions, &objective, &anchors, Stop::default(), Schedule::Sequential, Evaluation::Global, &Silent).unwrap();
    assert!(local.kept.iter().all(|&k| anchors[k]) && local.kept.len() == anchors.iter().filter(|&&a| a).count(), "without a stop, only anchors stay");
    assert_same_decimation(&local, &global);
}

#[test]
fn greedy_with_the_lumiprobes_metric_removes_what_lumiprobes_removes() {
    let (grid, light) = lattice(5, 0.3, 5);
    let eval = eval_points(4.0, 0.2, 120, 6);
    let (positions, objective, anchors) = inputs(&grid, &light, &eval, Metric::LumiProbes);
    let stop = Stop::at_budget(25);
    let greedy = greedy::decimate(&positions, &objective, &anchors, stop, Schedule::Sequential, Evaluation::Local, &Silent).unwrap();
    let published = lumiprobes::decimate(&positions, &objective, &anchors, stop, &Silent).unwrap();
    assert_eq!(order(&greedy), order(&published));
    for (g, l) in greedy.removals.iter().zip(&published.removals) {
        assert!((g.error - l.error).abs() <= 1e-9 * l.error, "after removing {}: {} vs {}", g.index, g.error, l.error);
    }
    assert_eq!(greedy.kept, published.kept);
    assert_eq!(greedy.rank, published.rank, "the kept probes rank alike too");
}

fn place(grid: &Grid, light: &[ElpLight], eval: &EvalSet, method: Method) -> Selection {
    select(grid, light, method, Some(eval), None, &Silent).unwrap()
}

fn error_of(grid: &Grid, light: &[ElpLight], eval: &EvalSet, kept: &[usize]) -> f64 {
    let positions: Vec<Vec3> = kept.iter().map(|&i| grid.elps[i].position).collect();
    let sh: Vec<Sh9Rgb> = kept.iter().map(|&i| light[i].sh).collect();
    eval.error_of(&positions, &sh).unwrap().lum_smape
}

/// The error of what `method` keeps.
fn placed_error(grid: &Grid, light: &[ElpLight], eval: &EvalSet, method: Method) -> f64 {
    error_of(grid, light, eval, &place(grid, light, eval, method).kept)
}

#[test]
fn greedy_fills_its_budget_exactly_keeps_the_anchors_and_reports_its_true_error() {
    let (grid, light) = lattice(7, 0.1, 7);
    let eval = eval_points(6.0, 0.3, 600, 8);
    let candidates: Vec<usize> = (0..light.len()).filter(|&i| light[i].valid).collect();
    let anchors = hull_anchors(&grid, &candidates);
    for budget in [anchors.len(), 40, 150] {
        let s = place(&grid, &light, &eval, Method::Greedy { stop: Stop::at_budget(budget) });
        assert_eq!(s.kept.len(), budget);
        assert!(anchors.iter().all(|a| s.kept.contains(a)), "an anchor was removed at budget {budget}");
        let d = s.decimation.as_ref().unwrap();
        let fresh = error_of(&grid, &light, &eval, &s.kept);
        assert!((d.final_error - fresh).abs() <= 1e-5 * fresh, "reported {} vs fresh {fresh} at budget {budget}", d.final_error);
        assert_eq!(d.removals.len(), candidates.len() - budget);
        let scores = s.scores.as_ref().unwrap();
        assert!(scores.iter().all(|&r| r > d.removals.len() as f32 / candidates.len() as f32 - 1e-6 && r <= 1.0), "kept probes rank above every removed one");
    }
}

#[test]
fn greedy_beats_uniform_under_a_strong_light_gradient() {
    let (grid, light) = lattice(8, 0.0, 9);
    let eval = eval_points(7.0, 0.0, 800, 10);
    for budget in [30, 60] {
        let greedy = place(&grid, &light, &eval, Method::Greedy { stop: Stop::at_budget(budget) });
        let uniform = place(&grid, &light, &eval, Method::Uniform { budget });
        let (g, u) = (error_of(&grid, &light, &eval, &greedy.kept), error_of(&grid, &light, &eval, &uniform.kept));
        assert!(g < 0.8 * u, "{budget} probes: greedy {g} vs uniform {u}");
    }
}

#[test]
fn max_error_stops_before_the_first_removal_too_many() {
    let (grid, light) = lattice(6, 0.1, 11);
    let eval = eval_points(5.0, 0.2, 400, 12);
    let full = place(&grid, &light, &eval, Method::Greedy { stop: Stop::at_budget(0) }).decimation.unwrap();
    let limit = full.removals[full.removals.len() / 2].error * 1.0001;
    let stopped = place(&grid, &light, &eval, Method::Greedy { stop: Stop { max_error: Some(limit), ..Stop::default() } }).decimation.unwrap();
    let n = stopped.removals.len();
    assert!(stopped.final_error <= limit);
    assert_eq!(order(&stopped), order(&full)[..n], "the same greedy order, cut short");
    assert!(full.removals[n].error > limit, "the next removal ({}) would have stayed within {limit}", full.removals[n].error);
    let valid = light.iter().filter(|l| l.valid).count();
    let both = place(&grid, &light, &eval, Method::Greedy { stop: Stop { budget: Some(valid - 5), max_error: Some(limit), threshold: None } }).decimation.unwrap();
    assert_eq!(both.removals.len(), 5.min(n), "the first stop wins");
}

/// Cancelled once it has removed `after` probes.
struct CancelledAfter {
    after: u64,
    removed: std::sync::atomic::AtomicU64,
}

impl crate::pipeline::Progress for CancelledAfter {
    fn start(&self, _: &'static str, _: u64) {}
    fn advance(&self, done: u64) {
        self.removed.fetch_add(done, std::sync::atomic::Ordering::Relaxed);
    }
    fn finish(&self) {}
    fn cancelled(&self) -> bool {
        self.removed.load(std::sync::atomic::Ordering::Relaxed) >= self.after
    }
}

#[test]
fn a_cancelled_decimation_stops_at_the_next_round() {
    let (grid, light) = lattice(6, 0.1, 11);
    let eval = eval_points(5.0, 0.2, 400, 12);
    let (positions, objective, anchors) = inputs(&grid, &light, &eval, Metric::LumSmape);
    for schedule in [Schedule::Sequential, Schedule::Rounds { fraction: 0.1 }] {
        let full = greedy::decimate(&positions, &objective, &anchors, Stop::at_budget(10), schedule, Evaluation::Local, &Silent).unwrap();
        let progress = CancelledAfter { after: 7, removed: Default::default() };
        let cut = greedy::decimate(&positions, &objective, &anchors, Stop::at_budget(10), schedule, Evaluation::Local, &progress).unwrap();
        let n = cut.removals.len();
        assert!(n >= 7 && n < full.removals.len() / 2, "{schedule:?}: {n} of {} removals made after the cancel at 7", full.removals.len());
        assert_eq!(order(&cut), order(&full)[..n], "{schedule:?}: the same order, cut short");
    }
    let progress = CancelledAfter { after: 3, removed: Default::default() };
    let cut = lumiprobes::decimate(&positions, &objective, &anchors, Stop::at_budget(10), &progress).unwrap();
    assert_eq!(cut.removals.len(), 3, "LumiProbes stops after the removal that cancelled it");
}

#[test]
fn greedy_is_the_same_on_1_and_2_threads() {
    let (grid, light) = lattice(6, 0.2, 13);
    let eval = eval_points(5.0, 0.2, 300, 14);
    let run = |threads| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        pool.install(|| place(&grid, &light, &eval, Method::Greedy { stop: Stop::at_budget(20) }).decimation.unwrap())
    };
    assert_eq!(run(1), run(2));
}

#[test]
fn error_driven_methods_need_evaluation_points() {
    let (grid, light) = lattice(3, 0.0, 15);
    let err = select(&grid, &light, Method::LumiProbes { budget: 10 }, None, None, &Silent).unwrap_err();
    assert!(matches!(err, SelectError::NoEvalSet(_)), "{err}");
}

fn rounds(budget: usize, round_fraction: f64) -> Method {
    Method::Rounds { stop: Stop::at_budget(budget), round_fraction }
}

#[test]
fn rounds_of_one_removal_are_greedy() {
    let (grid, light) = lattice(6, 0.2, 17);
    let eval = eval_points(5.0, 0.2, 300, 18);
    let greedy = place(&grid, &light, &eval, Method::Greedy { stop: Stop::at_budget(15) }).decimation.unwrap();
    // A fraction this small rounds up to one removal per round.
    let one_by_one = place(&grid, &light, &eval, rounds(15, 1e-9)).decimation.unwrap();
    assert_eq!(one_by_one, greedy);
}

#[test]
fn rounds_report_their_true_error_by_either_evaluation() {
    // Removing two probes that share a tetrahedron in one round would make a drawn cost differ
    // from what its removal does (a debug assertion in the loop); the reported error must also be
    // the fresh error of what is kept.
    let (grid, light) = lattice(6, 0.25, 19);
    let eval = eval_points(5.0, 0.2, 300, 20);
    let (positions, objective, anchors) = inputs(&grid, &light, &eval, Metric::LumSmape);
    for fraction in [0.05, 0.2, 0.5] {
        let schedule = Schedule::Rounds { fraction };
        let local = greedy::decimate(&positions, &objective, &anchors, Stop::at_budget(20), schedule, Evaluation::Local, &Silent).unwrap();
        let global = greedy::decimate(&positions, &objective, &anchors, Stop::at_budget(20), schedule, Evaluation::Global, &Silent).unwrap();
        assert_same_decimation(&local, &global);
        assert_eq!(local.kept.len(), 20);
        let kept: Vec<usize> = local.kept.iter().map(|&k| (0..light.len()).filter(|&i| light[i].valid).nth(k).unwrap()).collect();
        let fresh = error_of(&grid, &light, &eval, &kept);
        assert!((local.final_error - fresh).abs() <= 1e-5 * fresh, "fraction {fraction}: reported {} vs fresh {fresh}", local.final_error);
    }
}

#[test]
fn rounds_stay_close_to_greedy_and_beat_uniform() {
    let (grid, light) = lattice(8, 0.0, 9);
    let eval = eval_points(7.0, 0.0, 800, 10);
    for budget in [30, 60] {
        let greedy = placed_error(&grid, &light, &eval, Method::Greedy { stop: Stop::at_budget(budget) });
        let uniform = placed_error(&grid, &light, &eval, Method::Uniform { budget });
        let rounds = placed_error(&grid, &light, &eval, rounds(budget, 0.1));
        assert!(rounds < 1.1 * greedy && rounds < 0.8 * uniform, "{budget} probes: rounds {rounds}, greedy {greedy}, uniform {uniform}");
    }
}

#[test]
fn rounds_are_the_same_on_1_and_2_threads_and_stop_at_the_threshold() {
    let (grid, light) = lattice(6, 0.2, 21);
    let eval = eval_points(5.0, 0.2, 300, 22);
    let method = Method::Rounds { stop: Stop::at_threshold(0.9), round_fraction: 0.2 };
    let run = |threads| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        pool.install(|| place(&grid, &light, &eval, method))
    };
    let (one, two) = (run(1), run(2));
    assert_eq!(one.decimation, two.decimation);
    assert_eq!(one.kept.len(), one.candidates.len().div_ceil(10), "a tenth of the valid ELPs, rounded up");
}

#[test]
fn a_flat_set_is_spread_evenly_instead_of_decimated() {
    let grid = Grid::new(1.0, DVec3::ZERO, DVec3::new(5.0, 5.0, 0.0), |id| id.as_vec3()).unwrap();
    let light: Vec<ElpLight> = grid.elps.iter().map(|e| ElpLight { sh: light_at(e.position), valid: true, occlusion: 0.0, normal_variance: 0.0 }).collect();
    let eval = eval_points(5.0, 0.0, 100, 23);
    for method in [Method::Greedy { stop: Stop::at_budget(10) }, rounds(10, 0.05)] {
        let s = place(&grid, &light, &eval, method);
        assert_eq!(s.kept, place(&grid, &light, &eval, Method::Uniform { budget: 10 }).kept, "{method:?}");
        assert!(s.decimation.is_none());
    }
}

fn fast(budget: usize, exact_from: f64) -> Method {
    Method::Fast { stop: Stop::at_budget(budget), round_fraction: 0.05, exact_from }
}

#[test]
fn fast_is_greedy_where_greedy_makes_every_removal() {
    let (grid, light) = lattice(6, 0.2, 25);
    let eval = eval_points(5.0, 0.2, 300, 26);
    let greedy = place(&grid, &light, &eval, Method::Greedy { stop: Stop::at_budget(15) }).decimation.unwrap();
    let candidates = light.iter().filter(|l| l.valid).count();
    let exact_throughout = place(&grid, &light, &eval, fast(15, candidates as f64 / 15.0)).decimation.unwrap();
    assert_eq!(exact_throughout, greedy);
    // Without a budget there is no multiple of it to start from: greedy throughout too.
    let limit = greedy.removals[greedy.removals.len() / 2].error;
    let by_error = |method| place(&grid, &light, &eval, method).decimation.unwrap();
    let stop = Stop { max_error: Some(limit), ..Stop::default() };
    assert_eq!(by_error(Method::Fast { stop, round_fraction: 0.05, exact_from: 2.0 }), by_error(Method::Greedy { stop }));
}

#[test]
fn fast_reports_its_true_error_stays_close_to_greedy_and_is_the_same_on_1_and_2_threads() {
    let (grid, light) = lattice(8, 0.0, 9);
    let eval = eval_points(7.0, 0.0, 800, 10);
    for budget in [30, 60] {
        let greedy = placed_error(&grid, &light, &eval, Method::Greedy { stop: Stop::at_budget(budget) });
        let uniform = placed_error(&grid, &light, &eval, Method::Uniform { budget });
        // 1: the stand-in draws every removal; 2: greedy makes the last half, and does better.
        let mut errors = Vec::new();
        for exact_from in [1.0, 2.0] {
            let run = |threads| {
                let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
                pool.install(|| place(&grid, &light, &eval, fast(budget, exact_from)))
            };
            let (one, two) = (run(1), run(2));
            assert_eq!(one.decimation, two.decimation, "{budget} probes, greedy from {exact_from}×");
            assert_eq!(one.kept.len(), budget);
            let fresh = error_of(&grid, &light, &eval, &one.kept);
            let reported = one.decimation.unwrap().final_error;
            assert!((reported - fresh).abs() <= 1e-5 * fresh, "{budget} probes, greedy from {exact_from}×: reported {reported} vs fresh {fresh}");
            assert!(fresh < 0.6 * uniform, "{budget} probes, greedy from {exact_from}×: fast {fresh}, uniform {uniform}");
            errors.push(fresh);
        }
        assert!(errors[1] < errors[0] && errors[1] < 1.05 * greedy, "{budget} probes: fast {errors:?} (greedy from 1×, 2×), greedy {greedy}");
    }
}
