//! `lpnnd report pareto SCENE`: error against probe count for every method, as CSV and SVG.
//! `lpnnd report models SCENE...`: learned models against uniform and greedy at equal count.

use super::SceneArgs;
use anyhow::{Context, Result};
use clap::{Args, Subcommand};
use lpnn::report::models::{self, Contender};
use lpnn::report::pareto::{self, ParetoSettings};
use std::path::PathBuf;

#[derive(Args, Debug)]
pub struct ReportArgs {
    #[command(subcommand)]
    pub report: Report,
}

#[derive(Subcommand, Debug)]
pub enum Report {
    /// Error against probe count for uniform, greedy and LumiProbes, with the time each took.
    Pareto(ParetoArgs),
    /// Learned models against uniform and greedy at equal probe count (the models/README.md table).
    Models(ModelsArgs),
}

#[derive(Args, Debug)]
pub struct ModelsArgs {
    /// Scenes (.gltf/.glb), each with its side-car settings.
    #[arg(required = true)]
    pub scenes: Vec<PathBuf>,
    /// Folder of per-scene settings (light rigs): `DIR/<scene-stem>.toml` is merged after that
    /// scene's side-cars.
    #[arg(long, value_name = "DIR")]
    pub rigs: Option<PathBuf>,
    /// Probe count as a fraction of each scene's valid ELPs.
    #[arg(long, value_name = "F", default_value_t = 0.1)]
    pub fraction: f64,
    /// More models to compare, as NAME=FILE (the built-in model is always the first, "model").
    #[arg(long = "compare", value_name = "NAME=FILE")]
    pub compare: Vec<String>,
    /// Also write the table and the raw numbers (`models.md`, `models.json`) into this folder.
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
}

#[derive(Args, Debug)]
pub struct ParetoArgs {
    #[command(flatten)]
    pub scene: SceneArgs,
    /// Probe counts to measure (comma-separated).
    #[arg(long, value_delimiter = ',', default_value = "16,32,64,128,256,512,1024")]
    pub counts: Vec<usize>,
    /// LumiProbes (and greedy, for timing) start from an evenly spread subset of this many ELPs; 0: no LumiProbes.
    #[arg(long, value_name = "N", default_value_t = 240)]
    pub lumiprobes_start: usize,
    /// Folder for `<stem>.pareto.csv` and `<stem>.pareto.svg` (default: next to the scene).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
}

pub fn run(args: ReportArgs) -> Result<()> {
    match args.report {
        Report::Pareto(args) => run_pareto(args),
        Report::Models(args) => run_models(args),
    }
}

fn run_models(args: ModelsArgs) -> Result<()> {
    if !(args.fraction > 0.0 && args.fraction <= 1.0) {
        anyhow::bail!("--fraction must be within (0, 1], found {}", args.fraction);
    }
    let mut contenders = vec![Contender { name: "model".into(), path: None }];
    for spec in &args.compare {
        let (name, path) = spec.split_once('=').with_context(|| format!("--compare {spec}: expected NAME=FILE"))?;
        contenders.push(Contender { name: name.into(), path: Some(path.into()) });
    }
    let mut rows = Vec::new();
    for scene in &args.scenes {
        let stem = scene.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
        let rig = args.rigs.as_ref().map(|dir| dir.join(format!("{stem}.toml"))).filter(|rig| rig.is_file());
        let (config, _) = lpnn::config::for_scene(scene, rig.as_deref(), None)?;
        let row = models::compare(scene, &config, args.fraction, &contenders)?;
        eprintln!("lpnnd: {}: {} probes of {} valid ELPs measured", scene.display(), row.probes, row.valid);
        rows.push(row);
    }
    let table = models::to_markdown(&rows);
    print!("{table}");
    if let Some(dir) = args.out {
        std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
        let json = serde_json::to_vec_pretty(&rows)?;
        for (name, bytes) in [("models.md", table.as_bytes()), ("models.json", json.as_slice())] {
            let path = dir.join(name);
            lpnn::output::write_atomic(&path, bytes).with_context(|| format!("cannot write {}", path.display()))?;
        }
    }
    Ok(())
}

fn run_pareto(args: ParetoArgs) -> Result<()> {
    let (config, _) = args.scene.settings()?;
    let settings = ParetoSettings { counts: args.counts, lumiprobes_start: args.lumiprobes_start };
    let report = pareto::pareto(&args.scene.scene, &config, &settings)?;
    let stem = args.scene.scene.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    let folder = args.out.unwrap_or_else(|| args.scene.scene.parent().map(PathBuf::from).unwrap_or_default());
    let csv_path = folder.join(format!("{stem}.pareto.csv"));
    let svg_path = folder.join(format!("{stem}.pareto.svg"));
    lpnn::output::write_atomic(&csv_path, report.to_csv().as_bytes()).with_context(|| format!("cannot write {}", csv_path.display()))?;
    let svg = report.to_svg().map_err(|e| anyhow::anyhow!("{}: cannot draw the plot: {e}", svg_path.display()))?;
    lpnn::output::write_atomic(&svg_path, svg.as_bytes()).with_context(|| format!("cannot write {}", svg_path.display()))?;
    print!("{}", report.to_csv());
    eprintln!("lpnnd: wrote {} and {}", csv_path.display(), svg_path.display());
    Ok(())
}
