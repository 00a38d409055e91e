//! Error against probe count for each placement method (uniform, the learned model, greedy,
//! LumiProbes) on one scene, with the time each took.
//!
//! One bake serves every method. The error-driven methods decimate against one set of evaluation
//! points; every selection is then measured on a second, held-out set (other points, other
//! reference rays: [`EvalSet::error_of`]), so a method that fits the first set's noise gains
//! nothing from it. The dense set's error is the floor; the reference's own noise the floor of
//! the floor.
//!
//! A decimation's removal order does not depend on where it stops, so one run to the smallest
//! count gives the selection at every larger count as well, and the time it took to get there
//! (recorded as each removal happens). LumiProbes costs O(E·P³), so it starts from an evenly spread
//! subset of `lumiprobes_start` ELPs (as it is used in practice, from a coarse grid); greedy is run
//! from the same subset too, to time both on identical work.

use super::Bench;
use crate::config::Config;
use crate::eval::{metric::Errors, EvalSet};
use crate::grid::Grid;
use crate::pipeline::{self, PlaceError, Progress};
use crate::select::{self, Method, Stop};
use crate::transport::ElpLight;
use plotters::prelude::*;
use serde::Serialize;
use std::path::Path;
use std::sync::Mutex;
use std::time::Instant;

/// What to measure.
#[derive(Clone, Debug)]
pub struct ParetoSettings {
    /// Probe counts; counts below the hull anchors or above the valid ELPs are skipped.
    pub counts: Vec<usize>,
    /// The size of the evenly spread subset LumiProbes (and greedy, for timing) starts from;
    /// 0 leaves LumiProbes out.
    pub lumiprobes_start: usize,
}

/// One method at one probe count.
#[derive(Clone, Debug, Serialize)]
pub struct Point {
    pub method: &'static str,
    /// How many candidates it chose from.
    pub candidates: usize,
    pub probes: usize,
    pub errors: Errors,
    /// Time the method took to reach this count (for decimations: from their start).
    pub seconds: f64,
}

#[derive(Clone, Debug, Serialize)]
pub struct Pareto {
    pub scene: String,
    pub elps: usize,
    pub valid: usize,
    /// In each of the two sets (the one decimated against, the held-out one measured on).
    pub eval_points: usize,
    /// Every valid ELP kept: the floor.
    pub dense: Errors,
    pub reference_noise: Errors,
    pub points: Vec<Point>,
}

/// Records when each removal happened.
struct Stopwatch {
    start: Instant,
    removals: Mutex<Vec<f64>>,
}

impl Stopwatch {
    fn new() -> Stopwatch {
        Stopwatch { start: Instant::now(), removals: Mutex::new(Vec::new()) }
    }

    /// Seconds from the start to the end of removal `k` (0-based); the start for `None`.
    fn at(&self, k: Option<usize>) -> f64 {
        k.map_or(0.0, |k| self.removals.lock().expect("stopwatch lock")[k])
    }
}

impl Progress for Stopwatch {
    fn start(&self, _: &'static str, _: u64) {}
    fn advance(&self, _: u64) {
        let seconds = self.start.elapsed().as_secs_f64();
        self.removals.lock().expect("stopwatch lock").push(seconds);
    }
    fn finish(&self) {}
}

/// Bakes `scene_path` once and measures every method at every count.
pub fn pareto(scene_path: &Path, config: &Config, settings: &ParetoSettings) -> Result<Pareto, PlaceError> {
    let bench = Bench::new(scene_path, config)?;
    let select_error = |source| PlaceError::Select { scene: scene_path.display().to_string(), source };
    let (grid, light, eval) = (&bench.dense.grid, &bench.dense.bake.elps, &bench.eval);
    let error = |kept: &[usize]| bench.error(kept);
    let candidates = &bench.dense.selection.candidates;
    let anchors = select::hull_anchors(grid, candidates).len();
    let counts: Vec<usize> = settings.counts.iter().copied().filter(|&c| c >= anchors && c <= candidates.len()).collect();
    let mut points = Vec::new();

    for &count in &counts {
        let t = Instant::now();
        let kept = select::select(grid, light, Method::Uniform { budget: count }, None, None, &pipeline::Silent).map_err(select_error)?.kept;
        let seconds = t.elapsed().as_secs_f64();
        points.push(Point { method: "uniform", candidates: candidates.len(), probes: count, errors: error(&kept), seconds });
    }
    let all = bench.dense.features();
    let features: Vec<_> = candidates.iter().map(|&i| all[i]).collect();
    // The scores do not depend on the count: inferred once, their time added to every count's.
    let mut model = crate::model::Model::open(config.select.model_path())?;
    let t = Instant::now();
    let scores = model.score(&features)?;
    let inference_seconds = t.elapsed().as_secs_f64();
    for &count in &counts {
        let t = Instant::now();
        let method = Method::Model { rule: select::ModelRule::Budget(count), spread: config.select.spread() };
        let kept = select::select(grid, light, method, None, Some(&scores), &pipeline::Silent).map_err(select_error)?.kept;
        let seconds = inference_seconds + t.elapsed().as_secs_f64();
        points.push(Point { method: "model", candidates: candidates.len(), probes: count, errors: error(&kept), seconds });
    }
    points.extend(decimation_curve("greedy", grid, light, Method::Greedy { stop: Stop::at_budget(counts.iter().copied().min().unwrap_or(0)) }, &counts, eval, &error).map_err(select_error)?);

    if settings.lumiprobes_start > 0 && settings.lumiprobes_start < candidates.len() {
        let start = select::select(grid, light, Method::Uniform { budget: settings.lumiprobes_start }, None, None, &pipeline::Silent).map_err(select_error)?.kept;
        let subset: Vec<ElpLight> = light.iter().enumerate().map(|(i, l)| ElpLight { valid: start.binary_search(&i).is_ok(), ..l.clone() }).collect();
        let small: Vec<usize> = counts.iter().copied().filter(|&c| c < start.len()).collect();
        let floor = small.iter().copied().min().unwrap_or(start.len());
        for (name, method) in [("greedy_from_subset", Method::Greedy { stop: Stop::at_budget(floor) }), ("lumiprobes_from_subset", Method::LumiProbes { budget: floor })] {
            points.extend(decimation_curve(name, grid, &subset, method, &small, eval, &error).map_err(select_error)?);
        }
    }
    Ok(Pareto {
        scene: scene_path.display().to_string(),
        elps: grid.elps.len(),
        valid: candidates.len(),
        eval_points: bench.held_out.points.len(),
        dense: error(candidates),
        reference_noise: bench.held_out.reference_noise,
        points,
    })
}

/// One decimation run down to the smallest of `counts`, measured at each count.
fn decimation_curve(name: &'static str, grid: &Grid, light: &[ElpLight], method: Method, counts: &[usize], eval: &EvalSet, error: &dyn Fn(&[usize]) -> Errors) -> Result<Vec<Point>, select::SelectError> {
    let stopwatch = Stopwatch::new();
    let selection = select::select(grid, light, method, Some(eval), None, &stopwatch)?;
    let decimation = selection.decimation.as_ref().expect("decimations record their removals");
    let n = selection.candidates.len();
    let mut points = Vec::new();
    for &count in counts.iter().filter(|&&c| c <= n && n - c <= decimation.removals.len()) {
        let removed = &decimation.removals[..n - count];
        let mut gone = vec![false; n];
        removed.iter().for_each(|r| gone[r.index] = true);
        let kept: Vec<usize> = (0..n).filter(|&k| !gone[k]).map(|k| selection.candidates[k]).collect();
        points.push(Point { method: name, candidates: n, probes: count, errors: error(&kept), seconds: stopwatch.at((n - count).checked_sub(1)) });
    }
    Ok(points)
}

impl Pareto {
    /// One row per point, then the dense floor and the reference noise (seconds empty).
    pub fn to_csv(&self) -> String {
        let mut csv = String::from("method,candidates,probes,lum_smape,lum_rel_rmse,chroma_smape,chroma_rel_rmse,seconds\n");
        let row = |method: &str, candidates: usize, probes: usize, e: &Errors, seconds: String| {
            format!("{method},{candidates},{probes},{:.6},{:.6},{:.6},{:.6},{seconds}\n", e.lum_smape, e.lum_rel_rmse, e.chroma_smape, e.chroma_rel_rmse)
        };
        for p in &self.points {
            csv += &row(p.method, p.candidates, p.probes, &p.errors, format!("{:.4}", p.seconds));
        }
        csv += &row("dense", self.valid, self.valid, &self.dense, String::new());
        csv += &row("reference_noise", 0, 0, &self.reference_noise, String::new());
        csv
    }

    /// Luminance SMAPE against probe count (log scale, labelled at 1, 2 and 5 times each power of
    /// ten), one line per method, the floors dashed.
    pub fn to_svg(&self) -> Result<String, String> {
        let mut svg = String::new();
        {
            let root = SVGBackend::with_string(&mut svg, (900, 600)).into_drawing_area();
            root.fill(&WHITE).map_err(|e| e.to_string())?;
            let probes = self.points.iter().map(|p| p.probes).chain([self.valid]);
            let (lo, hi) = (probes.clone().min().unwrap_or(1).max(1) as f64, probes.max().unwrap_or(2) as f64);
            let errors = self.points.iter().map(|p| p.errors.lum_smape).chain([self.dense.lum_smape, self.reference_noise.lum_smape]).filter(|e| e.is_finite());
            let top = errors.fold(0.0, f64::max) * 1.1;
            let (labelled, light) = super::log_ticks(lo * 0.9, hi * 1.1);
            let title = format!("{} ({} valid ELPs, {} EPs)", Path::new(&self.scene).file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default(), self.valid, self.eval_points);
            let mut chart = ChartBuilder::on(&root)
                .caption(title, ("sans-serif", 20))
                .margin(15)
                .x_label_area_size(45)
                .y_label_area_size(70)
                .build_cartesian_2d((lo * 0.9..hi * 1.1).log_scale().with_key_points(labelled).with_light_points(light), 0.0..top.max(1e-6))
                .map_err(|e| e.to_string())?;
            chart
                .configure_mesh()
                .x_desc("probes (log scale)")
                .y_desc("luminance SMAPE")
                .x_label_formatter(&|x| super::tick_label(*x))
                .y_max_light_lines(1)
                .draw()
                .map_err(|e| e.to_string())?;
            let methods = ["uniform", "model", "greedy", "greedy_from_subset", "lumiprobes_from_subset"];
            let colours = [BLUE, RGBColor(230, 150, 0), RED, MAGENTA, GREEN];
            for (method, colour) in methods.iter().zip(colours) {
                let line: Vec<(f64, f64)> = self.points.iter().filter(|p| p.method == *method).map(|p| (p.probes as f64, p.errors.lum_smape)).collect();
                if line.is_empty() {
                    continue;
                }
                chart
                    .draw_series(LineSeries::new(line.clone(), colour.stroke_width(2)))
                    .map_err(|e| e.to_string())?
                    .label(*method)
                    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(2)));
                chart.draw_series(line.iter().map(|&xy| Circle::new(xy, 3, colour.filled()))).map_err(|e| e.to_string())?;
            }
            for (label, level, colour) in [("dense (floor)", self.dense.lum_smape, BLACK), ("reference noise", self.reference_noise.lum_smape, RGBColor(150, 150, 150))] {
                chart
                    .draw_series(DashedLineSeries::new([(lo * 0.9, level), (hi * 1.1, level)], 6, 4, colour.stroke_width(1)))
                    .map_err(|e| e.to_string())?
                    .label(label)
                    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(1)));
            }
            chart.configure_series_labels().background_style(WHITE.mix(0.8)).border_style(BLACK).draw().map_err(|e| e.to_string())?;
            root.present().map_err(|e| e.to_string())?;
        }
        Ok(svg)
    }
}
