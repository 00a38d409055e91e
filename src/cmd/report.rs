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
    /// What accuracy costs in time: every knob swept around the scene's settings (CSV, Markdown, SVG).
    Accuracy(AccuracyArgs),
    /// A PNG of the level with the probes of a probe file drawn on it, coloured by score.
    Picture(PictureArgs),
}

#[derive(Args, Debug)]
pub struct AccuracyArgs {
    #[command(flatten)]
    pub scene: SceneArgs,
    /// Three values per knob instead of the whole range (a first look, in a fraction of the time).
    #[arg(long)]
    pub quick: bool,
    /// Folder for `<stem>.accuracy.{csv,md,svg}` and `<stem>.pareto.{csv,svg}` (default: next to the scene).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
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
    /// Probe counts as fractions of each scene's valid ELPs (comma-separated): one row each.
    #[arg(long, value_name = "F", value_delimiter = ',', default_value = "0.1")]
    pub fraction: Vec<f64>,
    /// `--method rounds` at these round fractions (comma-separated; the flag with no value: no
    /// rounds columns).
    #[arg(long, value_name = "F", value_delimiter = ',', num_args = 0..=1, default_value = "0.05,0.1,0.2,0.3")]
    pub rounds: Vec<f64>,
    /// `--method fast` (at `select.round_fraction`) with greedy from these multiples of the
    /// probes (comma-separated; the flag with no value: no fast columns).
    #[arg(long, value_name = "X", value_delimiter = ',', num_args = 0..=1, default_value = "2")]
    pub fast: Vec<f64>,
    /// Greedy from a pool of F × the probes (comma-separated; absent: no such columns), the pool
    /// chosen by the built-in model and by uniform.
    #[arg(long, value_name = "F", value_delimiter = ',')]
    pub pools: Vec<f64>,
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

#[derive(Args, Debug)]
pub struct PictureArgs {
    /// The scene (.gltf/.glb) the probe file was made for.
    pub scene: PathBuf,
    /// The probe file to draw (made by `lpnnd place` for this scene).
    #[arg(long, value_name = "FILE")]
    pub probes: PathBuf,
    /// The PNG to write (default: the probe file with `.png` for `.json`).
    #[arg(short, long, value_name = "FILE")]
    pub out: Option<PathBuf>,
    /// Image width in pixels.
    #[arg(long, value_name = "PX", default_value_t = 1280, value_parser = clap::value_parser!(u32).range(16..=8192))]
    pub width: u32,
    /// Image height in pixels.
    #[arg(long, value_name = "PX", default_value_t = 800, value_parser = clap::value_parser!(u32).range(16..=8192))]
    pub height: u32,
}

pub fn run(args: ReportArgs) -> Result<()> {
    match args.report {
        Report::Pareto(args) => run_pareto(args),
        Report::Models(args) => run_models(args),
        Report::Accuracy(args) => run_accuracy(args),
        Report::Picture(args) => run_picture(args),
    }
}

fn run_models(args: ModelsArgs) -> Result<()> {
    for (flag, values) in [("--fraction", &args.fraction), ("--rounds", &args.rounds)] {
        if let Some(bad) = values.iter().find(|f| !(**f > 0.0 && **f <= 1.0)) {
            anyhow::bail!("{flag} takes fractions within (0, 1], found {bad}");
        }
    }
    for (flag, values) in [("--pools", &args.pools), ("--fast", &args.fast)] {
        if let Some(bad) = values.iter().find(|f| !(**f >= 1.0 && f.is_finite())) {
            anyhow::bail!("{flag} takes factors of at least 1, found {bad}");
        }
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
        for row in models::compare(scene, &config, &args.fraction, &args.rounds, &args.fast, &contenders, &args.pools)? {
            eprintln!("lpnnd: {}: {} probes of {} valid ELPs measured", scene.display(), row.probes, row.valid);
            rows.push(row);
        }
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

fn run_accuracy(args: AccuracyArgs) -> Result<()> {
    use lpnn::report::accuracy::{self, Extent};
    let (config, _) = args.scene.settings()?;
    let extent = if args.quick { Extent::Quick } else { Extent::Full };
    let (report, default_placement) = accuracy::sweep(&args.scene.scene, &config, extent)?;
    let counts = ParetoSettings { counts: vec![16, 32, 64, 128, 256, 512, 1024], lumiprobes_start: 0 };
    let by_count = pareto::pareto(&args.scene.scene, &config, &counts)?;
    let (folder, stem) = output_place(&args.scene.scene, args.out);
    let time_svg = report.time_plot_svg().map_err(|e| anyhow::anyhow!("cannot draw the time plot: {e}"))?;
    let count_svg = by_count.to_svg().map_err(|e| anyhow::anyhow!("cannot draw the probe-count plot: {e}"))?;
    let markdown = report.to_markdown();
    std::fs::create_dir_all(&folder).with_context(|| format!("cannot create {}", folder.display()))?;
    for (suffix, bytes) in [
        ("accuracy.csv", report.to_csv().into_bytes()),
        ("accuracy.md", markdown.clone().into_bytes()),
        ("accuracy.svg", time_svg.into_bytes()),
        ("pareto.csv", by_count.to_csv().into_bytes()),
        ("pareto.svg", count_svg.into_bytes()),
    ] {
        let path = folder.join(format!("{stem}.{suffix}"));
        lpnn::output::write_atomic(&path, &bytes).with_context(|| format!("cannot write {}", path.display()))?;
    }
    let p = &default_placement;
    let probes: Vec<_> = p.selection.kept.iter().map(|&i| p.grid.elps[i].position).collect();
    let scores = p.selection.scores.as_ref().map(|s| lpnn::select::learned::normalise(s));
    let tracer = lpnn::trace::Tracer::build(&p.scene.triangles);
    write_png(&folder.join(format!("{stem}.placement.png")), &lpnn::report::picture::render(&p.scene, &tracer, &probes, scores.as_deref(), 1280, 800))?;
    print!("{markdown}");
    eprintln!("lpnnd: {}; wrote {stem}.accuracy.{{csv,md,svg}}, {stem}.pareto.{{csv,svg}} and {stem}.placement.png in {}", report.defaults_verdict(), folder.display());
    Ok(())
}

fn write_png(path: &std::path::Path, image: &image::RgbImage) -> Result<()> {
    let mut png = Vec::new();
    image.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png).context("cannot encode the PNG")?;
    lpnn::output::write_atomic(path, &png).with_context(|| format!("cannot write {}", path.display()))
}

/// The folder a report goes to (`out`, or the scene's own) and the scene's file stem.
fn output_place(scene: &std::path::Path, out: Option<PathBuf>) -> (PathBuf, String) {
    let stem = scene.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    (out.unwrap_or_else(|| scene.parent().map(PathBuf::from).unwrap_or_default()), stem)
}

fn run_pareto(args: ParetoArgs) -> Result<()> {
    let (config, _) = args.scene.settings()?;
    let settings = ParetoSettings { counts: args.counts, lumiprobes_start: args.lumiprobes_start };
    let report = pareto::pareto(&args.scene.scene, &config, &settings)?;
    let (folder, stem) = output_place(&args.scene.scene, args.out);
    let csv_path = folder.join(format!("{stem}.pareto.csv"));
    let svg_path = folder.join(format!("{stem}.pareto.svg"));
    lpnn::output::write_atomic(&csv_path, report.to_csv().as_bytes()).with_context(|| format!("cannot write {}", csv_path.display()))?;
    let svg = report.to_svg().map_err(|e| anyhow::anyhow!("{}: cannot draw the plot: {e}", svg_path.display()))?;
    lpnn::output::write_atomic(&svg_path, svg.as_bytes()).with_context(|| format!("cannot write {}", svg_path.display()))?;
    print!("{}", report.to_csv());
    eprintln!("lpnnd: wrote {} and {}", csv_path.display(), svg_path.display());
    Ok(())
}

fn run_picture(args: PictureArgs) -> Result<()> {
    use lpnn::report::picture;
    let file = lpnn::output::read(&args.probes).map_err(|e| anyhow::anyhow!(e))?;
    // Scores only when every probe has one (a method without scores writes none), spread over the
    // whole colormap: greedy's kept probes all rank near the top.
    let scores = file.probes.iter().map(|p| p.score).collect::<Option<Vec<f32>>>().map(|s| lpnn::select::learned::normalise(&s));
    // The positions are in the scene units of the settings the file was placed with.
    let scene = lpnn::scene::load(&args.scene, &file.settings)?;
    file.check_made_for(&args.probes, &args.scene, &scene).map_err(|e| anyhow::anyhow!(e))?;
    let probes: Vec<_> = file.probes.iter().map(|p| scene.frame.to_local(glam::DVec3::from(p.position))).collect();
    let tracer = lpnn::trace::Tracer::build(&scene.triangles);
    let image = picture::render(&scene, &tracer, &probes, scores.as_deref(), args.width, args.height);
    let out = args.out.unwrap_or_else(|| args.probes.with_extension("png"));
    write_png(&out, &image)?;
    eprintln!("lpnnd: wrote {} ({} probes{})", out.display(), probes.len(), if scores.is_some() { ", coloured by score" } else { "" });
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::super::{Cli, Command};
    use clap::Parser;

    fn models(args: &[&str]) -> super::ModelsArgs {
        let cli = Cli::try_parse_from(["lpnnd", "report", "models"].iter().chain(args)).expect("valid arguments");
        match cli.command {
            Some(Command::Report(super::ReportArgs { report: super::Report::Models(models) })) => models,
            other => panic!("not `report models`: {other:?}"),
        }
    }

    #[test]
    fn a_column_flag_with_no_value_drops_those_columns() {
        let default = models(&["a.glb"]);
        assert_eq!((default.rounds, default.fast), (vec![0.05, 0.1, 0.2, 0.3], vec![2.0]));
        let none = models(&["--rounds", "--fast", "--", "a.glb"]);
        assert_eq!((none.rounds, none.fast), (vec![], vec![]));
        let some = models(&["--rounds", "0.3", "--fast", "1.5,3", "a.glb"]);
        assert_eq!((some.rounds, some.fast, some.scenes.len()), (vec![0.3], vec![1.5, 3.0], 1));
    }
}
