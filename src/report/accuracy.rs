//! What accuracy costs in time (`lpnnd report accuracy`): every knob that trades one for the
//! other, swept one at a time around the scene's settings and along a joint path, each point a
//! full placement, timed per stage and measured against one fixed reference.
//!
//! The reference is a held-out set of evaluation points traced with the scene's `eval` settings
//! and automatic bounces (the best physics the transport has), with its own noise measured by a
//! second, independent reference; it never changes across the sweep, so every point's error is
//! comparable. A point's error is that of its probes, as written (its own bake's SH at its own
//! positions), interpolated at those points.

use crate::config::{Bounces, Config};
use crate::eval::{metric::Errors, EvalSet};
use crate::pipeline::{self, PlaceError, Placement};
use crate::select::{Method, ModelRule, Stop};
use crate::trace::Tracer;
use crate::transport::plan::EffectsPlan;
use plotters::prelude::*;
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::Path;
use std::time::Instant;

/// One placement of the sweep.
#[derive(Clone, Debug, Serialize)]
pub struct Point {
    /// The knob varied (`default` for the scene's own settings, `joint` for the joint path).
    pub knob: &'static str,
    pub value: String,
    pub method: String,
    pub elps: usize,
    pub valid: usize,
    pub probes: usize,
    pub errors: Errors,
    /// The whole placement, load to probe file, seconds.
    pub seconds: f64,
    /// The pipeline's stage timings, milliseconds.
    pub stages_ms: BTreeMap<&'static str, f64>,
}

impl Point {
    /// Whether the point trades placement time for accuracy. Points that buy accuracy with more
    /// probes (the threshold, every valid ELP) do not: probes cost memory and shading time in the
    /// engine, not placement time, and the probe-count plot shows them.
    pub fn trades_time(&self) -> bool {
        self.knob != "threshold" && !(self.knob == "method" && self.value == "all")
    }
}

#[derive(Clone, Debug, Serialize)]
pub struct ReferencePoint {
    pub rays: u32,
    pub noise: Errors,
    pub seconds: f64,
}

#[derive(Clone, Debug, Serialize)]
pub struct Accuracy {
    pub scene: String,
    pub reference_points: usize,
    pub reference_rays: u32,
    pub reference_noise: Errors,
    /// What a better reference costs: per reference ray count, the noise of two independent
    /// references against each other and the seconds to trace both.
    pub reference_sweep: Vec<ReferencePoint>,
    /// The knobs' values in the scene's settings (the default point).
    pub settings: String,
    /// The effects plan the scene's settings choose, one line per effect.
    pub plan: Vec<String>,
    pub points: Vec<Point>,
}

/// How wide the sweep is.
#[derive(Clone, Copy, Debug)]
pub enum Extent {
    /// Every knob over its whole range (minutes per scene).
    Full,
    /// Three values per knob, for tests and a first look.
    Quick,
}

/// Sweeps `scene_path` around `config`; also returns the default placement (for its picture).
pub fn sweep(scene_path: &Path, config: &Config, extent: Extent) -> Result<(Accuracy, Placement), PlaceError> {
    let dense = pipeline::place(scene_path, config, Method::All)?;
    let tracer = Tracer::build(&dense.scene.triangles);
    let mut reference_config = crate::eval::held_out(config);
    reference_config.trace.bounces = Bounces::Auto;
    let reference_plan = EffectsPlan::new(&dense.scene, &reference_config, crate::transport::reach(&dense.scene, &dense.grid));
    let volume = crate::grid::volume_local(&dense.scene, config).ok_or_else(|| PlaceError::NoVolume { scene: scene_path.display().to_string() })?;
    let reference = EvalSet::build(&dense.scene, &tracer, volume, &reference_config, &reference_plan);

    let quick = matches!(extent, Extent::Quick);
    let reference_sweep = pick_rays(quick)
        .into_iter()
        .map(|rays| {
            let mut c = reference_config.clone();
            c.eval.reference_rays = rays;
            let t = Instant::now();
            let set = EvalSet::build(&dense.scene, &tracer, volume, &c, &reference_plan);
            ReferencePoint { rays, noise: set.reference_noise, seconds: t.elapsed().as_secs_f64() }
        })
        .collect();
    let pick = |full: &[f64], short: &[f64]| -> Vec<f64> { if quick { short.to_vec() } else { full.to_vec() } };
    let base = config.clone();
    // The count the default placement keeps, so the other methods are compared at equal count.
    let count = crate::select::learned::count_for_threshold(config.select.threshold, dense.selection.candidates.len());
    let mut runs: Vec<(&'static str, String, Config, Method)> = vec![("default", "scene settings".into(), base.clone(), Method::default_for(&base))];
    for rays in pick(&[16.0, 32.0, 64.0, 128.0, 256.0, 512.0, 1024.0], &[16.0, 64.0, 256.0]) {
        let mut c = base.clone();
        c.trace.rays = rays as u32;
        runs.push(("rays", format!("{rays}"), c, Method::default_for(&base)));
    }
    for bounces in [Some(0), Some(1), Some(2), Some(3), None].into_iter().filter(|b| !quick || matches!(b, Some(0) | None)) {
        let mut c = base.clone();
        c.trace.bounces = bounces.map_or(Bounces::Auto, Bounces::Fixed);
        runs.push(("bounces", bounces.map_or("auto".into(), |b| b.to_string()), c, Method::default_for(&base)));
    }
    for factor in pick(&[2.0, 1.5, 0.75], &[2.0]) {
        let mut c = base.clone();
        c.grid.spacing *= factor;
        runs.push(("spacing", format!("{:.3} m", c.grid.spacing), c, Method::default_for(&base)));
    }
    for threshold in pick(&[0.5, 0.8, 0.95, 0.98], &[0.8, 0.95]) {
        let mut c = base.clone();
        c.select.threshold = threshold;
        runs.push(("threshold", format!("{threshold}"), c.clone(), Method::default_for(&c)));
    }
    runs.push(("method", "uniform".into(), base.clone(), Method::Uniform { budget: count }));
    runs.push(("method", "model".into(), base.clone(), Method::Model { rule: ModelRule::Budget(count), spread: base.select.spread() }));
    runs.push(("method", "all".into(), base.clone(), Method::All));
    for points in pick(&[250.0, 500.0, 1000.0, 2000.0], &[250.0]) {
        // The evaluation points greedy decimates against (the measuring set stays fixed).
        let mut c = base.clone();
        c.eval.points = points as u32;
        c.eval.points_per_elp = 0.0;
        runs.push(("eval_points (greedy)", format!("{points}"), c, Method::Greedy { stop: Stop::at_budget(count) }));
    }
    // The rays of the references greedy decimates against (the measuring set's stay fixed). As
    // the default method, so that the scene's own count is the default point, measured once.
    for rays in pick(&[128.0, 256.0, 512.0, 1024.0], &[128.0]) {
        let mut c = base.clone();
        c.eval.reference_rays = rays as u32;
        runs.push(("reference_rays (greedy)", format!("{rays}"), c, Method::default_for(&base)));
    }
    if dense.selection.candidates.len() <= LUMIPROBES_LIMIT {
        let mut c = base.clone();
        c.eval.points = 250;
        c.eval.points_per_elp = 0.0;
        runs.push(("method", "lumiprobes".into(), c, Method::LumiProbes { budget: count }));
    }
    let mut forced = base.clone();
    forced.trace.force_effects = true;
    runs.push(("effects", "all forced on".into(), forced, Method::default_for(&base)));
    for (rays, factor) in if quick { vec![(32.0, 2.0)] } else { vec![(32.0, 2.0), (64.0, 1.5), (256.0, 0.75)] } {
        let mut c = base.clone();
        c.trace.rays = rays as u32;
        c.grid.spacing *= factor;
        runs.push(("joint", format!("{rays} rays, {:.3} m", c.grid.spacing), c, Method::default_for(&base)));
    }

    // A knob value equal to the scene's own is the default point again: measured once.
    let default_run = (base.clone(), Method::default_for(&base));
    let runs: Vec<_> = runs.into_iter().enumerate().filter(|(i, (_, _, c, m))| *i == 0 || (c, m) != (&default_run.0, &default_run.1)).map(|(_, r)| r).collect();
    // Warm up what a first placement pays once (the model runtime, the file cache), untimed.
    let default_placement = pipeline::place(scene_path, &base, Method::default_for(&base))?;
    let mut points = Vec::with_capacity(runs.len());
    for (knob, value, c, method) in runs {
        tracing::info!("accuracy: {knob} = {value}");
        // The faster of two runs (the same bytes each time), with that run's stage times.
        let (placement, seconds) = super::fastest(TIMED_RUNS, || {
            let t = Instant::now();
            let placement = pipeline::place(scene_path, &c, method)?;
            Ok::<_, PlaceError>((placement, t.elapsed().as_secs_f64()))
        })?;
        points.push(measure(knob, value, &placement, &reference, seconds));
    }
    let accuracy = Accuracy {
        scene: scene_path.display().to_string(),
        reference_points: reference.points.len(),
        reference_rays: config.eval.reference_rays,
        reference_noise: reference.reference_noise,
        reference_sweep,
        settings: format!(
            "{} rays, bounces {}, spacing {} m, threshold {} (the default method keeps {count} of {} valid ELPs), {} evaluation points for greedy ({} reference rays each)",
            config.trace.rays,
            match config.trace.bounces {
                Bounces::Auto => "auto".to_string(),
                Bounces::Fixed(n) => n.to_string(),
            },
            config.grid.spacing,
            config.select.threshold,
            dense.selection.candidates.len(),
            config.eval.points,
            config.eval.reference_rays
        ),
        plan: dense.plan.summary(),
        points,
    };
    Ok((accuracy, default_placement))
}

/// Reference ray counts whose noise is measured.
fn pick_rays(quick: bool) -> Vec<u32> {
    if quick { vec![64, 256] } else { vec![128, 256, 512, 1024, 2048] }
}

/// Runs per point; the fastest is kept.
const TIMED_RUNS: usize = 2;

/// LumiProbes is O(E·P³): it runs only where it finishes in minutes.
const LUMIPROBES_LIMIT: usize = 300;

fn measure(knob: &'static str, value: String, p: &Placement, reference: &EvalSet, seconds: f64) -> Point {
    let positions: Vec<_> = p.selection.kept.iter().map(|&i| p.grid.elps[i].position).collect();
    let sh: Vec<_> = p.selection.kept.iter().map(|&i| p.bake.elps[i].sh).collect();
    let errors = reference.error_of(&positions, &sh).unwrap_or(Errors { lum_smape: f64::NAN, ..Errors::default() });
    let method = serde_json::to_value(p.file.method).ok().and_then(|v| v["name"].as_str().map(String::from)).unwrap_or_default();
    Point { knob, value, method, elps: p.grid.elps.len(), valid: p.selection.candidates.len(), probes: positions.len(), errors, seconds, stages_ms: p.file.run.timings_ms.clone() }
}

impl Accuracy {
    /// Indices of the points no other point beats in both time and luminance SMAPE, among those
    /// [`Point::trades_time`].
    pub fn pareto_front(&self) -> Vec<usize> {
        let ok = |p: &Point| p.errors.lum_smape.is_finite() && p.trades_time();
        (0..self.points.len())
            .filter(|&i| ok(&self.points[i]))
            .filter(|&i| {
                let a = &self.points[i];
                !self.points.iter().any(|b| ok(b) && b.seconds <= a.seconds && b.errors.lum_smape <= a.errors.lum_smape && (b.seconds < a.seconds || b.errors.lum_smape < a.errors.lum_smape))
            })
            .collect()
    }

    /// Where the default placement sits: on the front, or which front point beats it.
    pub fn defaults_verdict(&self) -> String {
        let front = self.pareto_front();
        let Some(d) = self.points.iter().position(|p| p.knob == "default") else { return String::new() };
        let p = &self.points[d];
        let head = format!("defaults: luminance SMAPE {:.4} in {:.2} s with {} probes", p.errors.lum_smape, p.seconds, p.probes);
        if front.contains(&d) {
            return format!("{head}, on the Pareto front");
        }
        let dominating: Vec<String> = front
            .iter()
            .map(|&i| &self.points[i])
            .filter(|b| b.seconds <= p.seconds && b.errors.lum_smape <= p.errors.lum_smape)
            .map(|b| format!("{} = {} ({:.4} in {:.2} s)", b.knob, b.value, b.errors.lum_smape, b.seconds))
            .collect();
        format!("{head}, off the Pareto front: beaten by {}", dominating.join("; "))
    }

    pub fn to_csv(&self) -> String {
        let stages: Vec<&str> = self.stage_names();
        let mut csv = format!("knob,value,method,elps,valid,probes,lum_smape,lum_rel_rmse,chroma_smape,chroma_rel_rmse,seconds,{}\n", stages.iter().map(|s| format!("{s}_ms")).collect::<Vec<_>>().join(","));
        for p in &self.points {
            let e = &p.errors;
            let ms: Vec<String> = stages.iter().map(|s| p.stages_ms.get(s).map_or(String::new(), |v| format!("{v:.1}"))).collect();
            csv += &format!(
                "{},{},{},{},{},{},{:.6},{:.6},{:.6},{:.6},{:.3},{}\n",
                p.knob,
                p.value.replace(',', ";"),
                p.method,
                p.elps,
                p.valid,
                p.probes,
                e.lum_smape,
                e.lum_rel_rmse,
                e.chroma_smape,
                e.chroma_rel_rmse,
                p.seconds,
                ms.join(",")
            );
        }
        csv
    }

    fn stage_names(&self) -> Vec<&'static str> {
        let mut names: Vec<&'static str> = self.points.iter().flat_map(|p| p.stages_ms.keys().copied()).collect();
        names.sort_unstable();
        names.dedup();
        names
    }

    pub fn to_markdown(&self) -> String {
        let front = self.pareto_front();
        let name = Path::new(&self.scene).file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        let mut md = format!(
            "## {name}\n\nScene settings (the default point): {}.\n\nReference: {} held-out evaluation points, {} rays each, automatic bounces; its own noise (a second reference against the first): luminance SMAPE {:.4}.\n\n{}.\n\nEffects plan of the scene's settings:\n\n",
            self.settings, self.reference_points, self.reference_rays, self.reference_noise.lum_smape, self.defaults_verdict()
        );
        for line in &self.plan {
            md += &format!("- `{line}`\n");
        }
        md += "\nWhat a better reference costs (two independent references of every evaluation point, against each other):\n\n| reference rays | noise, lum SMAPE | noise, chroma SMAPE | seconds (both) |\n|---|---|---|---|\n";
        for r in &self.reference_sweep {
            md += &format!("| {} | {:.4} | {:.4} | {:.2} |\n", r.rays, r.noise.lum_smape, r.noise.chroma_smape, r.seconds);
        }
        md += "\n| knob | value | method | ELPs (valid) | probes | lum SMAPE | chroma SMAPE | total s | trace ms | features ms | placement ms | front |\n|---|---|---|---|---|---|---|---|---|---|---|---|\n";
        for (i, p) in self.points.iter().enumerate() {
            let ms = |stage: &str| p.stages_ms.get(stage).map_or("–".into(), |v| format!("{v:.0}"));
            md += &format!(
                "| {} | {} | {} | {} ({}) | {} | {:.4} | {:.4} | {:.2} | {} | {} | {} | {} |\n",
                p.knob,
                p.value,
                p.method,
                p.elps,
                p.valid,
                p.probes,
                p.errors.lum_smape,
                p.errors.chroma_smape,
                p.seconds,
                ms("trace"),
                ms("features"),
                ms("placement"),
                if front.contains(&i) { "●" } else { "" }
            );
        }
        md
    }

    /// Luminance SMAPE against seconds: each knob a series of its own colour, its points joined
    /// in sweep order (the method's values are not an order: not joined) and labelled with their
    /// value; the Pareto front as a line, the default placement ringed; the time axis labelled
    /// at 1, 2 and 5 times each power of ten.
    pub fn time_plot_svg(&self) -> Result<String, String> {
        let finite: Vec<&Point> = self.points.iter().filter(|p| p.errors.lum_smape.is_finite()).collect();
        let (t_lo, t_hi) = finite.iter().fold((f64::INFINITY, 0.0f64), |(lo, hi), p| (lo.min(p.seconds), hi.max(p.seconds)));
        let (x_lo, x_hi) = (t_lo.max(1e-3) * 0.8, t_hi.max(1e-3) * 1.25);
        let e_hi = finite.iter().map(|p| p.errors.lum_smape).fold(self.reference_noise.lum_smape, f64::max);
        let mut front: Vec<&Point> = self.pareto_front().into_iter().map(|i| &self.points[i]).collect();
        front.sort_by(|a, b| a.seconds.total_cmp(&b.seconds));
        let (labelled, light) = super::log_ticks(x_lo, x_hi);
        let mut svg = String::new();
        {
            let root = SVGBackend::with_string(&mut svg, (1000, 650)).into_drawing_area();
            root.fill(&WHITE).map_err(|e| e.to_string())?;
            let title = format!("{}: error against time", Path::new(&self.scene).file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default());
            let mut chart = ChartBuilder::on(&root)
                .caption(title, ("sans-serif", 20))
                .margin(15)
                .x_label_area_size(45)
                .y_label_area_size(70)
                .build_cartesian_2d((x_lo..x_hi).log_scale().with_key_points(labelled).with_light_points(light), 0.0..e_hi * 1.1)
                .map_err(|e| e.to_string())?;
            chart
                .configure_mesh()
                .x_desc("placement time, s (log scale)")
                .y_desc("luminance SMAPE")
                .x_label_formatter(&|x| super::tick_label(*x))
                .y_max_light_lines(1)
                .draw()
                .map_err(|e| e.to_string())?;
            let knobs = ["default", "rays", "bounces", "spacing", "threshold", "method", "eval_points (greedy)", "reference_rays (greedy)", "effects", "joint"];
            let colours = [BLACK, BLUE, RED, RGBColor(0, 150, 0), MAGENTA, RGBColor(0, 150, 170), RGBColor(200, 120, 0), RGBColor(160, 110, 60), RGBColor(120, 120, 120), RGBColor(120, 0, 160)];
            let mut labels = Vec::new();
            for (knob, colour) in knobs.iter().zip(colours) {
                let series: Vec<&&Point> = finite.iter().filter(|p| p.knob == *knob).collect();
                if series.is_empty() {
                    continue;
                }
                let joined = series.len() > 1 && *knob != "method";
                if joined {
                    chart.draw_series(LineSeries::new(series.iter().map(|p| (p.seconds, p.errors.lum_smape)), colour.stroke_width(1))).map_err(|e| e.to_string())?;
                }
                labels.extend(series.iter().map(|p| ((p.seconds, p.errors.lum_smape), if p.knob == "default" { "defaults".to_string() } else { point_label(&p.value) }, colour)));
                chart
                    .draw_series(series.iter().map(|p| Circle::new((p.seconds, p.errors.lum_smape), 4, colour.filled())))
                    .map_err(|e| e.to_string())?
                    .label(*knob)
                    .legend(move |(x, y)| {
                        let line = if joined { vec![(0, 0), (20, 0)] } else { vec![] };
                        EmptyElement::at((x, y)) + PathElement::new(line, colour.stroke_width(1)) + Circle::new((10, 0), 4, colour.filled())
                    });
            }
            // Each label where it covers no point and no label placed before it.
            let mut taken: Vec<[i32; 4]> = labels.iter().map(|(xy, ..)| chart.backend_coord(xy)).map(|(x, y)| [x - 5, y - 5, x + 5, y + 5]).collect();
            let placed: Vec<_> = labels
                .into_iter()
                .map(|(xy, text, colour)| {
                    let offset = free_offset(chart.backend_coord(&xy), &text, &mut taken);
                    (xy, text, colour, offset)
                })
                .collect();
            chart
                .draw_series(placed.into_iter().map(|(xy, text, colour, offset)| EmptyElement::at(xy) + Text::new(text, offset, ("sans-serif", LABEL_PX).into_font().color(&colour))))
                .map_err(|e| e.to_string())?;
            chart
                .draw_series(LineSeries::new(front.iter().map(|p| (p.seconds, p.errors.lum_smape)), BLACK.stroke_width(2)))
                .map_err(|e| e.to_string())?
                .label("Pareto front")
                .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK.stroke_width(2)));
            if let Some(d) = finite.iter().find(|p| p.knob == "default") {
                chart.draw_series([Circle::new((d.seconds, d.errors.lum_smape), 9, BLACK.stroke_width(2))]).map_err(|e| e.to_string())?;
            }
            let noise = self.reference_noise.lum_smape;
            chart
                .draw_series(DashedLineSeries::new([(x_lo, noise), (x_hi, noise)], 6, 4, RGBColor(150, 150, 150).stroke_width(1)))
                .map_err(|e| e.to_string())?
                .label("reference noise")
                .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], RGBColor(150, 150, 150).stroke_width(1)));
            chart.configure_series_labels().position(SeriesLabelPosition::LowerLeft).background_style(WHITE.mix(0.85)).border_style(BLACK).draw().map_err(|e| e.to_string())?;
            root.present().map_err(|e| e.to_string())?;
        }
        Ok(svg)
    }
}

/// A point's value as its label: numbers without the zeros they were printed with (`6.000 m` →
/// `6 m`, `32 rays; 4.500 m` → `32 rays; 4.5 m`).
fn point_label(value: &str) -> String {
    let words: Vec<String> = value.split(' ').map(|word| word.parse::<f64>().map_or_else(|_| word.to_string(), super::tick_label)).collect();
    words.join(" ")
}

/// Point labels' font size, and the width of a character at that size (for placing them).
const LABEL_PX: i32 = 11;
const LABEL_CHAR_PX: i32 = 6;

/// Where beside the point at pixel `at` its label covers none of the `taken` boxes (points and
/// labels placed so far): right, left, then further above or below; the first if none is free.
/// The label's box is added to `taken`.
fn free_offset(at: (i32, i32), text: &str, taken: &mut Vec<[i32; 4]>) -> (i32, i32) {
    let width = LABEL_CHAR_PX * text.chars().count() as i32;
    let candidates = [(6, -14), (6, 2), (-width - 6, -14), (-width - 6, 2), (6, -27), (6, 15), (-width - 6, -27), (-width - 6, 15)];
    let overlaps = |b: &[i32; 4], c: &[i32; 4]| b[0] < c[2] && c[0] < b[2] && b[1] < c[3] && c[1] < b[3];
    let boxed = |(dx, dy): (i32, i32)| [at.0 + dx, at.1 + dy, at.0 + dx + width, at.1 + dy + LABEL_PX];
    let offset = candidates.iter().copied().find(|&o| !taken.iter().any(|t| overlaps(&boxed(o), t))).unwrap_or(candidates[0]);
    taken.push(boxed(offset));
    offset
}

#[cfg(test)]
mod tests {
    use super::*;

    fn point(knob: &'static str, value: &str, seconds: f64, lum_smape: f64) -> Point {
        Point { knob, value: value.into(), method: "greedy".into(), elps: 0, valid: 0, probes: 0, errors: Errors { lum_smape, ..Errors::default() }, seconds, stages_ms: BTreeMap::new() }
    }

    #[test]
    fn the_time_plot_names_every_point_and_labels_the_log_axis_at_one_two_five() {
        let points = vec![point("default", "scene settings", 1.2, 0.3), point("rays", "64", 0.6, 0.35), point("rays", "512", 3.1, 0.29), point("spacing", "4.500 m", 0.7, 0.4)];
        let report = Accuracy { scene: "a.glb".into(), reference_points: 0, reference_rays: 0, reference_noise: Errors::default(), reference_sweep: vec![], settings: String::new(), plan: vec![], points };
        let svg = report.time_plot_svg().unwrap();
        for label in ["defaults", "64", "512", "4.5 m", "0.5", "1", "2"] {
            assert!(svg.contains(&format!(">\n{label}\n</text>")), "{label} missing");
        }
    }

    #[test]
    fn labels_do_not_cover_each_other() {
        let mut taken = vec![[95, 95, 105, 105]];
        let first = free_offset((100, 100), "1024", &mut taken);
        let second = free_offset((100, 100), "1024", &mut taken);
        assert_ne!(first, second);
        assert_eq!(taken.len(), 3);
    }
}
