//! Subcommands of `lpnnd`, one file each, sharing the scene + settings arguments defined here.

mod dataset;
mod eval;
mod gen_scenes;
mod info;
mod place;
mod report;
mod view;
mod watch;

use anyhow::Result;
use clap::{Args, Parser, Subcommand};
use lpnn::config::{self, Config, Layer};
use std::path::{Path, PathBuf};

#[derive(Parser, Debug)]
#[command(name = "lpnnd", version, about = "Places light probes for real-time global illumination (LPNN method)", args_conflicts_with_subcommands = true)]
pub struct Cli {
    /// More log output on stderr (-v, -vv); RUST_LOG overrides.
    #[arg(short, long, action = clap::ArgAction::Count, global = true)]
    pub verbose: u8,
    /// Worker threads (default: one per core).
    #[arg(long, value_name = "N", global = true)]
    pub threads: Option<usize>,
    /// Run as a daemon: watch DIR (recursively) and keep each scene's `<stem>.probes.json` up to date.
    #[arg(long, value_name = "DIR")]
    pub watch: Option<PathBuf>,
    #[command(flatten)]
    pub daemon: watch::WatchArgs,
    #[command(subcommand)]
    pub command: Option<Command>,
}

#[derive(Subcommand, Debug)]
pub enum Command {
    /// Print what lpnnd sees in a scene: triangles, materials, lights (with units), bounds, volume.
    Info(info::InfoArgs),
    /// Bake the candidate probes of a scene and write the chosen ones to `<stem>.probes.json`.
    Place(place::PlaceArgs),
    /// Measure a probe file: interpolated irradiance against a traced reference at evaluation points.
    Eval(eval::EvalArgs),
    /// Write procedural training levels (glTF + side-car TOML), deterministic by seed.
    GenScenes(gen_scenes::GenScenesArgs),
    /// Label scenes for training: features of every valid ELP and the greedy teacher's ranks.
    Dataset(dataset::DatasetArgs),
    /// Compare placement methods on a scene (`pareto`: error against probe count, CSV + SVG).
    Report(report::ReportArgs),
    /// Serve a page that shows a scene and its probes in 3D (read-only, loopback by default).
    View(view::ViewArgs),
}

pub fn run(cli: Cli) -> Result<()> {
    if let Some(threads) = cli.threads {
        rayon::ThreadPoolBuilder::new().num_threads(threads).build_global()?;
    }
    let Some(command) = cli.command else {
        return match cli.watch {
            Some(dir) => watch::run(dir, cli.daemon),
            None => anyhow::bail!("give a command (see --help), or --watch DIR to run the daemon"),
        };
    };
    match command {
        Command::Info(args) => info::run(args),
        Command::Place(args) => place::run(args),
        Command::Eval(args) => eval::run(args),
        Command::GenScenes(args) => gen_scenes::run(args),
        Command::Dataset(args) => dataset::run(args),
        Command::Report(args) => report::run(args),
        Command::View(args) => view::run(args),
    }
}

/// The scene and the settings flags every scene command accepts.
#[derive(Args, Debug)]
pub struct SceneArgs {
    /// A .gltf or .glb file.
    pub scene: PathBuf,
    /// Extra settings file, merged after the scene's side-cars (`lpnn.toml`, `<stem>.lpnn.toml`).
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Metres per scene unit (overrides `unit_scale`).
    #[arg(long, value_name = "M")]
    pub unit_scale: Option<f64>,
    /// ELP spacing in metres (overrides `grid.spacing`).
    #[arg(long, value_name = "M")]
    pub spacing: Option<f64>,
    /// Rays per ELP (overrides `trace.rays`).
    #[arg(long, value_name = "N")]
    pub rays: Option<u32>,
}

impl SceneArgs {
    /// Merged settings for the scene, and the files they came from.
    pub fn settings(&self) -> Result<(Config, Vec<String>)> {
        Ok(config::for_scene(&self.scene, self.config.as_deref(), self.flag_layer())?)
    }

    /// The flags given, as a settings layer (`None` when no flag was given).
    fn flag_layer(&self) -> Option<Layer> {
        let mut table = toml::Table::new();
        let mut set = |section: Option<&str>, key: &str, value: toml::Value| {
            let target = match section {
                Some(s) => table.entry(s).or_insert_with(|| toml::Value::Table(Default::default())).as_table_mut().expect("flag sections are tables"),
                None => &mut table,
            };
            target.insert(key.into(), value);
        };
        if let Some(v) = self.unit_scale {
            set(None, "unit_scale", v.into());
        }
        if let Some(v) = self.spacing {
            set(Some("grid"), "spacing", v.into());
        }
        if let Some(v) = self.rays {
            set(Some("trace"), "rays", i64::from(v).into());
        }
        (!table.is_empty()).then(|| Layer { origin: "command line".into(), table })
    }

    pub fn load(&self, config: &Config) -> Result<lpnn::scene::Scene> {
        Ok(lpnn::scene::load(Path::new(&self.scene), config)?)
    }
}

/// A progress bar on stderr, drawn only when stderr is a terminal (indicatif hides it otherwise).
#[derive(Default)]
pub struct TerminalProgress {
    bar: std::sync::Mutex<Option<indicatif::ProgressBar>>,
}

impl lpnn::pipeline::Progress for TerminalProgress {
    fn start(&self, stage: &'static str, total: u64) {
        let bar = indicatif::ProgressBar::new(total).with_prefix(stage);
        let style = indicatif::ProgressStyle::with_template("{prefix:>8} [{bar:40}] {pos}/{len} ELPs, {eta} left").expect("the template is valid");
        bar.set_style(style.progress_chars("=> "));
        *self.bar.lock().expect("progress lock") = Some(bar);
    }
    fn advance(&self, done: u64) {
        if let Some(bar) = &*self.bar.lock().expect("progress lock") {
            bar.inc(done);
        }
    }
    fn finish(&self) {
        if let Some(bar) = self.bar.lock().expect("progress lock").take() {
            bar.finish_and_clear();
        }
    }
}
