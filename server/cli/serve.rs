//! `microsteer serve`: the control loop on the rig `[hardware]` asks for (the twin by default),
//! the dashboard and the API.

use std::path::Path;

use anyhow::Context;
use microsteer::config::Config;
use microsteer::rig::RigKind;

use super::{load_config, usage};

#[derive(clap::Args)]
pub struct ServeArgs {
    /// Listen address (default server.bind, 127.0.0.1:8080).
    #[arg(long)]
    bind: Option<String>,
    /// Operator token (default: MICROSTEER_OPERATOR_TOKEN, server.operator_token, or a new
    /// random token, printed).
    #[arg(long)]
    operator_token: Option<String>,
    /// Seed of the twin (default sim.seed).
    #[arg(long)]
    seed: Option<u64>,
    /// Where runs are recorded: the catalog `runs.sqlite` and `runs/<id>.mcap` (default
    /// recording.data_dir, else $XDG_DATA_HOME/microsteer or ~/.local/share/microsteer).
    #[arg(long)]
    data_dir: Option<std::path::PathBuf>,
}

pub fn run(args: ServeArgs, config: &Path) -> anyhow::Result<()> {
    let mut config = load_config(config)?;
    if let Some(b) = args.bind {
        config.server.bind = b;
    }
    if let Some(s) = args.seed {
        config.sim.seed = s;
    }
    if let Some(d) = args.data_dir {
        // Relative to where the command runs, not to the config file.
        let d = std::path::absolute(&d).unwrap_or(d);
        config.recording.data_dir = d.display().to_string();
    }
    if let Some(t) = args.operator_token {
        config.server.operator_token = t;
    } else if config.server.operator_token.is_empty() {
        if let Ok(t) = std::env::var("MICROSTEER_OPERATOR_TOKEN") {
            config.server.operator_token = t;
        }
    }
    config.validate().map_err(|e| usage(e.to_string()))?;
    serve(config)
}

/// Log to stderr through `tracing` (`RUST_LOG`, default `info,tower_http=warn`).
pub fn init_tracing() {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info,tower_http=warn")),
        )
        .with_target(false)
        .init();
}

fn serve(mut config: Config) -> anyhow::Result<()> {
    let generated = config.server.operator_token.is_empty();
    if generated {
        config.server.operator_token = microsteer::api::auth::new_token();
    }
    let token = config.server.operator_token.clone();
    let built =
        RigKind::of(&config.hardware).and_then(|kind| Ok((microsteer::rig::build(&config)?, kind)));
    let (rig, what) = built.map_err(|e| {
        if e.is_config_error() {
            usage(e.to_string())
        } else {
            anyhow::Error::new(e)
        }
    })?;
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .thread_name("server")
        .build()?;
    runtime.block_on(async move {
        let handle = microsteer::runtime::spawn(config.clone(), rig)?;
        let listener = tokio::net::TcpListener::bind(&config.server.bind)
            .await
            .with_context(|| format!("cannot listen on {}", config.server.bind))?;
        let addr = listener.local_addr()?;
        let data_dir = if config.recording.data_dir.is_empty() {
            microsteer::recording::RecordingConfig::default_data_dir()
        } else {
            config.resolve(&config.recording.data_dir)
        };
        let recorder = microsteer::recording::Recorder::open(&data_dir, &config)
            .with_context(|| format!("cannot record runs in {}", data_dir.display()))?;
        let state = microsteer::api::AppState::new(config.clone(), handle.clone(), token.clone())?
            .with_recorder(recorder.clone());
        println!("microsteer on {what}, loop at {} Hz", config.control_loop.rate_hz);
        println!("  dashboard (viewers):   http://{addr}/");
        println!("  dashboard (operator):  http://{addr}/#token={token}");
        println!("  API docs:              http://{addr}/api/v1/docs");
        println!("  runs recorded in:      {}", data_dir.display());
        if generated {
            println!("  operator token (new each start; set MICROSTEER_OPERATOR_TOKEN to fix it): {token}");
        }
        println!("Ctrl-C stops the loop and zeroes the coils.");
        let shutdown = async {
            let ctrl_c = tokio::signal::ctrl_c();
            #[cfg(unix)]
            {
                let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())
                    .expect("install the SIGTERM handler");
                tokio::select! { _ = ctrl_c => {}, _ = term.recv() => {} }
            }
            #[cfg(not(unix))]
            {
                let _ = ctrl_c.await;
            }
        };
        let served = axum::serve(listener, microsteer::api::app(state))
            .with_graceful_shutdown(shutdown)
            .await;
        // Every exit path: stop the loop, which zeroes the coils; finish a run recording.
        handle.shutdown().await;
        let _ = tokio::task::spawn_blocking(move || recorder.shutdown()).await;
        println!("stopped; coils zeroed");
        served.map_err(anyhow::Error::from)
    })
}
