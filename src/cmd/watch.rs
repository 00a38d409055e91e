//! `lpnnd --watch DIR`: the daemon. Flags → [`lpnn::daemon::Options`]; SIGINT/SIGTERM stop it.
//! With `--serve`, the live view of the folder follows its events.

use super::place::MethodArgs;
use anyhow::{bail, Result};
use clap::{Args, ValueEnum};
use lpnn::daemon::{self, Events, Options};
use lpnn::view::{files::Scope, Serve, View};
use std::path::PathBuf;
use std::time::Duration;

/// Flags of the daemon (given with `--watch DIR`).
#[derive(Args, Debug)]
pub struct WatchArgs {
    /// `json`: one JSON object per line on stdout for each event (queued, placed with timings and
    /// cells re-traced, errors), for editor plugins.
    #[arg(long, value_enum, value_name = "FORMAT", requires = "watch")]
    pub events: Option<EventFormat>,
    /// The incremental cache (default `DIR/.lpnn/cache.redb`); one daemon per cache.
    #[arg(long = "cache", value_name = "FILE", requires = "watch")]
    pub cache: Option<PathBuf>,
    /// Extra settings file, merged after each scene's side-cars.
    #[arg(long = "config", value_name = "FILE", requires = "watch")]
    pub config: Option<PathBuf>,
    /// Quiet time after a save before the scene is placed, milliseconds.
    #[arg(long, value_name = "MS", default_value_t = 150)]
    pub debounce_ms: u64,
    /// Scenes placed at the same time (each uses every thread).
    #[arg(long, value_name = "N", default_value_t = 2)]
    pub jobs: usize,
    #[command(flatten)]
    pub method: MethodArgs,
    /// Also serve the live view of the folder's scenes at ADDR (default 127.0.0.1:7878).
    #[arg(long, value_name = "ADDR", num_args = 0..=1, default_missing_value = lpnn::view::DEFAULT_ADDRESS, requires = "watch")]
    pub serve: Option<std::net::SocketAddr>,
    #[command(flatten)]
    pub public: super::view::PublicArg,
}

#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum EventFormat {
    Json,
}

pub fn run(dir: PathBuf, args: WatchArgs) -> Result<()> {
    if args.jobs == 0 {
        bail!("--jobs must be at least 1");
    }
    // Checked once here (against the built-in settings) so a bad flag stops the daemon at once;
    // resolved per scene, with that scene's settings, below.
    args.method.method(&lpnn::config::merge([])?)?;
    let method_args = args.method;
    let (stop_tx, stop_rx) = crossbeam_channel::bounded(1);
    ctrlc::set_handler(move || {
        let _ = stop_tx.try_send(());
    })?;
    // Started first, so the page sees every event; stopped when the daemon is.
    let view = match args.serve {
        Some(addr) => {
            let scope = Scope::folder(&dir).map_err(|e| anyhow::anyhow!("{}: {e}", dir.display()))?;
            let view = View::start(scope, Serve { addr, public: args.public.serve_public })?;
            eprintln!("lpnnd: live view at http://{}/", view.addr());
            Some(view)
        }
        None => None,
    };
    let options = Options {
        cache: args.cache.unwrap_or_else(|| dir.join(".lpnn").join("cache.redb")),
        dir,
        extra_config: args.config,
        method: Box::new(move |config| method_args.method(config).map_err(|e| format!("{e:#}"))),
        debounce: Duration::from_millis(args.debounce_ms),
        workers: args.jobs,
        events: Events { json: args.events.is_some(), listener: view.as_ref().map(View::listener) },
    };
    Ok(daemon::run(options, stop_rx)?)
}
