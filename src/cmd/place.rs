//! `lpnnd place SCENE`: one placement, written next to the scene (or to `-o`).

use super::SceneArgs;
use anyhow::{bail, Context, Result};
use clap::{Args, ValueEnum};
use lpnn::select::{Method, Stop};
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
    /// Reuse and update the incremental cache at FILE (the daemon's is `DIR/.lpnn/cache.redb`).
    #[arg(long, value_name = "FILE")]
    pub cache: Option<std::path::PathBuf>,
}

/// How probes are chosen: shared by `place` and the daemon.
#[derive(Args, Debug)]
pub struct MethodArgs {
    /// How probes are chosen among the valid ELPs.
    #[arg(long, value_enum, default_value_t = MethodArg::All)]
    pub method: MethodArg,
    /// Probe count, for methods that take one.
    #[arg(long, value_name = "N")]
    pub budget: Option<usize>,
    /// Greedy: stop before a removal would raise the luminance SMAPE (a fraction in [0, 2]) above E.
    #[arg(long, value_name = "E")]
    pub max_error: Option<f64>,
}

#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum MethodArg {
    /// Every valid ELP.
    All,
    /// An evenly spread subset of `--budget` probes.
    Uniform,
    /// Error-driven decimation down to `--budget` probes or `--max-error` luminance SMAPE.
    Greedy,
    /// The published LumiProbes decimation down to `--budget` probes (slow: for comparisons).
    Lumiprobes,
}

impl MethodArgs {
    /// The method these flags ask for.
    pub fn method(&self) -> Result<Method> {
        if self.max_error.is_some() && !matches!(self.method, MethodArg::Greedy) {
            bail!("--max-error is a stopping rule of --method greedy only");
        }
        Ok(match (self.method, self.budget) {
            (MethodArg::All, None) => Method::All,
            (MethodArg::All, Some(_)) => bail!("--budget has no effect with --method all; use --method uniform --budget N"),
            (MethodArg::Uniform, Some(budget)) => Method::Uniform { budget },
            (MethodArg::Uniform, None) => bail!("--method uniform needs --budget N (the number of probes to keep)"),
            (MethodArg::Greedy, budget) if budget.is_some() || self.max_error.is_some() => Method::Greedy { stop: Stop { budget, max_error: self.max_error } },
            (MethodArg::Greedy, _) => bail!("--method greedy needs --budget N (probes to keep) or --max-error E (luminance SMAPE to stay within), or both"),
            (MethodArg::Lumiprobes, Some(budget)) => Method::LumiProbes { budget },
            (MethodArg::Lumiprobes, None) => bail!("--method lumiprobes needs --budget N (the number of probes to keep)"),
        })
    }
}

pub fn run(args: PlaceArgs) -> Result<()> {
    let method = args.method.method()?;
    let (config, _) = args.scene.settings()?;
    let store = args.cache.as_deref().map(lpnn::cache::Store::open).transpose()?;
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
