//! `lpnnd view SCENE`: the live view of one scene and its probe file, without watching; and the
//! `--serve` flags it shares with the daemon.

use anyhow::{bail, Result};
use clap::Args;
use lpnn::view::{files::Scope, Serve, View};
use std::net::SocketAddr;
use std::path::PathBuf;

#[derive(Args, Debug)]
pub struct ViewArgs {
    /// A .gltf or .glb file.
    pub scene: PathBuf,
    /// The probe file to show (default: `<scene-stem>.probes.json` next to the scene).
    #[arg(long, value_name = "FILE")]
    pub probes: Option<PathBuf>,
    /// Where the page is served.
    #[arg(long, value_name = "ADDR", default_value = lpnn::view::DEFAULT_ADDRESS)]
    pub serve: SocketAddr,
    #[command(flatten)]
    pub public: PublicArg,
}

/// Shared by `view` and `--watch DIR --serve`.
#[derive(Args, Debug)]
pub struct PublicArg {
    /// Allow `--serve` on an address other than loopback (the page shows your levels to anyone
    /// who can reach it).
    #[arg(long)]
    pub serve_public: bool,
}

pub fn run(args: ViewArgs) -> Result<()> {
    if !lpnn::daemon::is_scene(&args.scene) || !args.scene.is_file() {
        bail!("{}: not a .gltf or .glb file", args.scene.display());
    }
    let scope = Scope::scene(&args.scene, args.probes.as_deref()).map_err(|e| anyhow::anyhow!("{}: {e}", args.scene.display()))?;
    if let Scope::Scene { probes, .. } = &scope {
        if !probes.is_file() {
            tracing::warn!("{}: no probe file yet; the page shows the level alone (`lpnnd place {}` makes one)", probes.display(), args.scene.display());
        }
    }
    let view = View::start(scope, Serve { addr: args.serve, public: args.public.serve_public })?;
    eprintln!("lpnnd: serving http://{}/ (Ctrl-C stops)", view.addr());
    let (stop_tx, stop_rx) = crossbeam_channel::bounded(1);
    ctrlc::set_handler(move || {
        let _ = stop_tx.try_send(());
    })?;
    let _ = stop_rx.recv();
    Ok(())
}
