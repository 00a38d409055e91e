//! `lpnnd place SCENE`: one placement, written next to the scene (or to `-o`).

use super::SceneArgs;
use anyhow::{bail, Context, Result};
use clap::{Args, ValueEnum};
use lpnn::config::Config;
use lpnn::select::{Method, ModelRule, Stop};
use std::time::Instant;

#[derive(Args, Debug)]
pub struct PlaceArgs {
    #[command(flatten)]
    pub scene: SceneArgs,
    /// Output file (default: `<scene-stem>.probes.json` next to the scene).
    #[arg(short, long, value_name = "FILE")]
    pub output: Option<std::path::PathBuf>,
    #[command(flatten)]
    pub method: MethodArgs,
    /// Model: the ONNX importance model to use (default `select.model`, else the built-in one).
    #[arg(long, value_name = "FILE")]
    pub model: Option<std::path::PathBuf>,
    /// Reuse and update the incremental cache at FILE (the daemon's is `DIR/.lpnn/cache.redb`).
    #[arg(long, value_name = "FILE")]
    pub cache: Option<std::path::PathBuf>,
}

/// How probes are chosen: shared by `place` and the daemon.
#[derive(Args, Debug)]
pub struct MethodArgs {
    /// How probes are chosen among the valid ELPs (the default, greedy, is the best of
    /// models/README.md's table).
    #[arg(long, value_enum, default_value_t = MethodArg::Greedy)]
    pub method: MethodArg,
    /// Probe count, for methods that take one.
    #[arg(long, value_name = "N")]
    pub budget: Option<usize>,
    /// Greedy, rounds, fast: stop before a removal would raise the luminance SMAPE (a fraction in [0, 2]) above E.
    #[arg(long, value_name = "E")]
    pub max_error: Option<f64>,
    /// Rounds, fast: the fraction of the removable probes each round removes (default `select.round_fraction`).
    #[arg(long, value_name = "F")]
    pub round_fraction: Option<f64>,
    /// Model: keep the top (1 − T) fraction of the valid ELPs by score (default `select.threshold`).
    #[arg(long, value_name = "T")]
    pub threshold: Option<f64>,
    /// Model: the fewest probes whose luminance SMAPE at the evaluation points is at most E.
    #[arg(long, value_name = "E")]
    pub target_error: Option<f64>,
}

#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum MethodArg {
    /// Every valid ELP.
    All,
    /// An evenly spread subset of `--budget` probes.
    Uniform,
    /// Error-driven decimation down to `--budget` probes or `--max-error` luminance SMAPE
    /// (default: 1 − `select.threshold` of the valid ELPs).
    Greedy,
    /// Greedy's decimation in parallel rounds (`--round-fraction`): faster, nearly as good.
    Rounds,
    /// Rounds drawn by a cheap stand-in cost, greedy itself from `select.exact_from` × the budget: faster than rounds, nearly as good.
    Fast,
    /// The published LumiProbes decimation down to `--budget` probes (slow: for comparisons).
    Lumiprobes,
    /// The learned importance model's best-scored ELPs, by `--threshold`, `--budget` or `--target-error`.
    Model,
}

impl MethodArgs {
    /// The method these flags ask for, with `config` supplying what they leave open (the model's
    /// threshold and spread rule).
    pub fn method(&self, config: &Config) -> Result<Method> {
        let decimates = matches!(self.method, MethodArg::Greedy | MethodArg::Rounds | MethodArg::Fast);
        if self.max_error.is_some() && !decimates {
            bail!("--max-error is a stopping rule of --method greedy, rounds and fast only (the model's is --target-error)");
        }
        if self.round_fraction.is_some() && !matches!(self.method, MethodArg::Rounds | MethodArg::Fast) {
            bail!("--round-fraction belongs to --method rounds and fast");
        }
        let round_fraction = self.round_fraction.unwrap_or(config.select.round_fraction);
        if !(round_fraction > 0.0 && round_fraction <= 1.0) {
            bail!("--round-fraction must be within (0, 1] (0.1 removes a tenth of the removable probes per round), found {round_fraction}");
        }
        // Without a budget or an error limit, greedy keeps what the model's threshold would.
        let stop = match (self.budget, self.max_error) {
            (None, None) => Stop::at_threshold(config.select.threshold),
            (budget, max_error) => Stop { budget, max_error, threshold: None },
        };
        if !matches!(self.method, MethodArg::Model) && (self.threshold.is_some() || self.target_error.is_some()) {
            bail!("--threshold and --target-error belong to --method model");
        }
        Ok(match (self.method, self.budget) {
            (MethodArg::Model, budget) => {
                let rule = match (self.threshold, budget, self.target_error) {
                    (None, None, None) => ModelRule::Threshold(config.select.threshold),
                    (Some(t), None, None) if (0.0..=1.0).contains(&t) => ModelRule::Threshold(t),
                    (Some(t), None, None) => bail!("--threshold must be within 0..=1 (0.9 keeps the top 10 %), found {t}"),
                    (None, Some(n), None) => ModelRule::Budget(n),
                    (None, None, Some(e)) if e.is_finite() && e >= 0.0 => ModelRule::TargetError(e),
                    (None, None, Some(e)) => bail!("--target-error must be a non-negative luminance SMAPE, found {e}"),
                    _ => bail!("--method model takes one of --threshold, --budget and --target-error"),
                };
                Method::Model { rule, spread: config.select.spread() }
            }
            (MethodArg::All, None) => Method::All,
            (MethodArg::All, Some(_)) => bail!("--budget has no effect with --method all; use --method uniform --budget N"),
            (MethodArg::Uniform, Some(budget)) => Method::Uniform { budget },
            (MethodArg::Uniform, None) => bail!("--method uniform needs --budget N (the number of probes to keep)"),
            (MethodArg::Greedy, _) => Method::Greedy { stop },
            (MethodArg::Rounds, _) => Method::Rounds { stop, round_fraction },
            (MethodArg::Fast, _) => Method::Fast { stop, round_fraction, exact_from: config.select.exact_from },
            (MethodArg::Lumiprobes, Some(budget)) => Method::LumiProbes { budget },
            (MethodArg::Lumiprobes, None) => bail!("--method lumiprobes needs --budget N (the number of probes to keep)"),
        })
    }
}

pub fn run(args: PlaceArgs) -> Result<()> {
    let (mut config, _) = args.scene.settings()?;
    if let Some(model) = &args.model {
        config.select.model = model.to_string_lossy().into_owned();
    }
    let method = args.method.method(&config)?;
    if args.model.is_some() && !matches!(method, Method::Model { .. }) {
        bail!("--model belongs to --method model");
    }
    // A cache a daemon holds is its own, and one that cannot be opened only saves time: this
    // one-shot run then places without it (same result, slower).
    let store = match args.cache.as_deref().map(lpnn::cache::Store::open).transpose() {
        Err(e) => {
            tracing::warn!("{e}; placing without the cache");
            None
        }
        Ok(store) => store,
    };
    let mut placement = lpnn::pipeline::place_cached(&args.scene.scene, &config, method, &super::TerminalProgress::default(), store.as_ref())?;
    let path = args.output.clone().unwrap_or_else(|| lpnn::output::default_path(&args.scene.scene));
    let t = Instant::now();
    // Timing the write would need writing twice; the file records everything before it.
    let bytes = placement.file.to_json();
    lpnn::output::write_atomic(&path, &bytes).with_context(|| format!("cannot write {}", path.display()))?;
    placement.file.run.timings_ms.insert("write", t.elapsed().as_secs_f64() * 1e3);
    let timings: Vec<String> = placement.file.run.timings_ms.iter().map(|(k, v)| format!("{k} {v:.0} ms")).collect();
    eprintln!(
        "lpnnd: wrote {} probes ({} of {} ELPs valid) to {} [{}]",
        placement.file.probes.len(),
        placement.file.elps.valid,
        placement.file.elps.total,
        path.display(),
        timings.join(", ")
    );
    Ok(())
}
