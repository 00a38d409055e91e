//! `lpnnd eval SCENE --probes FILE`: the error of a probe set against a traced reference, beside
//! the dense set's error (the floor) and the reference's own noise.

use super::SceneArgs;
use anyhow::{anyhow, Result};
use clap::Args;
use glam::DVec3;
use lpnn::eval::metric::{EpError, Errors};
use lpnn::grid::Grid;
use lpnn::sh::Sh9Rgb;
use lpnn::trace::Tracer;
use lpnn::transport::{self, plan::EffectsPlan};
use serde::Serialize;
use std::path::PathBuf;
use std::time::Instant;

#[derive(Args, Debug)]
pub struct EvalArgs {
    #[command(flatten)]
    pub scene: SceneArgs,
    /// The probe file to measure (made by `lpnnd place` for this scene).
    #[arg(long, value_name = "FILE")]
    pub probes: PathBuf,
    /// One JSON object on stdout instead of the table.
    #[arg(long)]
    pub json: bool,
    /// Measure on the points greedy decimates against (from `trace.seed`) instead of held-out
    /// ones: how well a placement fits its own objective, not how well it generalises.
    #[arg(long)]
    pub objective_points: bool,
}

#[derive(Serialize)]
struct Report {
    probes: usize,
    eval_points: usize,
    /// "held-out" or "objective".
    points: &'static str,
    lum_smape: f64,
    lum_rel_rmse: f64,
    chroma_smape: f64,
    chroma_rel_rmse: f64,
    dense_probes: usize,
    dense_lum_smape: f64,
    dense_lum_rel_rmse: f64,
    reference_noise_lum_smape: f64,
    reference_noise_lum_rel_rmse: f64,
    /// Where the points and their errors were written (for the live view).
    points_file: String,
    ms: f64,
}

/// Writes the evaluation points (world positions, as the probe file's) with each one's luminance
/// SMAPE beside the probe file, naming the probe file's blake3 so a reader can tell it is current.
fn write_points(probes: &std::path::Path, scene: &lpnn::scene::Scene, eval: &lpnn::eval::EvalSet, points: &str, by_point: &[EpError]) -> Result<PathBuf> {
    let errors: Vec<f64> = by_point.iter().map(EpError::mean_lum_smape).collect();
    let world: Vec<[f64; 3]> = eval.points.iter().map(|&p| scene.frame.to_world(p).to_array()).collect();
    let bytes = std::fs::read(probes).map_err(|e| anyhow!("{}: cannot read: {e}", probes.display()))?;
    let file = serde_json::json!({
        "format": "lpnn-eval-points",
        "probes_blake3": blake3::hash(&bytes).to_hex().to_string(),
        "points": points,
        "metric": "luminance SMAPE over 14 normals",
        "positions": world,
        "lum_smape": errors,
    });
    let path = lpnn::output::eval_points_path(probes);
    lpnn::output::write_atomic(&path, &serde_json::to_vec(&file)?).map_err(|e| anyhow!("cannot write {}: {e}", path.display()))?;
    Ok(path)
}

pub fn run(args: EvalArgs) -> Result<()> {
    let start = Instant::now();
    let file = lpnn::output::read(&args.probes).map_err(|e| anyhow!(e))?;
    // The probe file's own settings decide the light field; the current settings only how to measure.
    let (current, _) = args.scene.settings()?;
    let mut config = file.settings.clone();
    config.eval = current.eval;
    let scene = args.scene.load(&config)?;
    file.check_made_for(&args.probes, &args.scene.scene, &scene).map_err(|e| anyhow!(e))?;
    let tracer = Tracer::build(&scene.triangles);
    let grid = Grid::for_scene(&scene, &config)?;
    let plan = EffectsPlan::new(&scene, &config, transport::reach(&scene, &grid));
    let (points, measure_config) = if args.objective_points { ("objective", config.clone()) } else { ("held-out", lpnn::eval::held_out(&config)) };
    let eval = lpnn::pipeline::eval_set(&scene, &tracer, &measure_config, &plan).ok_or_else(|| anyhow!("{}: the scene is empty and no [volume] is set", args.scene.scene.display()))?;
    let positions: Vec<_> = file.probes.iter().map(|p| scene.frame.to_local(DVec3::from(p.position))).collect();
    let sh: Vec<Sh9Rgb> = file.probes.iter().map(|p| Sh9Rgb::from_array(p.sh)).collect();
    let (errors, by_point) = eval.errors_by_point(&positions, &sh).map_err(|e| anyhow!("{}: {e}", args.probes.display()))?;
    let points_file = write_points(&args.probes, &scene, &eval, points, &by_point)?;

    let bake = transport::bake(&scene, &tracer, &grid, &config, &plan, &|| ());
    let dense: Vec<usize> = (0..grid.elps.len()).filter(|&i| bake.elps[i].valid).collect();
    let dense_positions: Vec<_> = dense.iter().map(|&i| grid.elps[i].position).collect();
    let dense_sh: Vec<Sh9Rgb> = dense.iter().map(|&i| bake.elps[i].sh).collect();
    let dense_errors = eval.error_of(&dense_positions, &dense_sh).unwrap_or(Errors { lum_smape: f64::NAN, ..errors });

    let report = Report {
        probes: file.probes.len(),
        eval_points: eval.points.len(),
        points,
        lum_smape: errors.lum_smape,
        lum_rel_rmse: errors.lum_rel_rmse,
        chroma_smape: errors.chroma_smape,
        chroma_rel_rmse: errors.chroma_rel_rmse,
        dense_probes: dense.len(),
        dense_lum_smape: dense_errors.lum_smape,
        dense_lum_rel_rmse: dense_errors.lum_rel_rmse,
        reference_noise_lum_smape: eval.reference_noise.lum_smape,
        reference_noise_lum_rel_rmse: eval.reference_noise.lum_rel_rmse,
        points_file: points_file.display().to_string(),
        ms: start.elapsed().as_secs_f64() * 1e3,
    };
    if args.json {
        println!("{}", serde_json::to_string(&report)?);
    } else {
        println!("{} probes, {} {} evaluation points (reference: {} rays each)", report.probes, report.eval_points, report.points, config.eval.reference_rays);
        println!("{:<26} {:>10} {:>12}", "", "SMAPE", "rel. RMSE");
        println!("{:<26} {:>10.4} {:>12.4}", "luminance", report.lum_smape, report.lum_rel_rmse);
        println!("{:<26} {:>10.4} {:>12.4}", "chroma (rel. to luminance)", report.chroma_smape, report.chroma_rel_rmse);
        println!("{:<26} {:>10.4} {:>12.4}", format!("dense ({} probes), lum.", report.dense_probes), report.dense_lum_smape, report.dense_lum_rel_rmse);
        println!("{:<26} {:>10.4} {:>12.4}", "reference noise, lum.", report.reference_noise_lum_smape, report.reference_noise_lum_rel_rmse);
        println!("SMAPE is a fraction in [0, 2]; irradiance compared over 14 normals per point, in YCoCg. {:.0} ms", report.ms);
        println!("each point's error: {}", report.points_file);
    }
    Ok(())
}
