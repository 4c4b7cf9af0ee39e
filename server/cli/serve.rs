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
    /// Operator token, at least 16 characters (visible in `ps`: prefer --operator-token-file or
    /// MICROSTEER_OPERATOR_TOKEN; default server.operator_token, else a new random 128-bit token,
    /// printed).
    #[arg(long)]
    operator_token: Option<String>,
    /// Read the operator token from this file (first line), so it is not in `ps`.
    #[arg(long)]
    operator_token_file: Option<std::path::PathBuf>,
    /// Seed of the twin (default sim.seed).
    #[arg(long)]
    seed: Option<u64>,
    /// Where runs are recorded: the catalog `runs.sqlite` and `runs/<id>.mcap` (default
    /// recording.data_dir, else $XDG_DATA_HOME/microsteer or ~/.local/share/microsteer).
    #[arg(long)]
    data_dir: Option<std::path::PathBuf>,
    /// Serve Foxglove live (the Foxglove WebSocket protocol, read only) on this address, e.g.
    /// 127.0.0.1:8765 (default server.foxglove_bind, "": off).
    #[arg(long)]
    foxglove_bind: Option<String>,
}

pub fn run(args: ServeArgs, config: &Path) -> anyhow::Result<()> {
    let mut config = load_config(config)?;
    if let Some(b) = args.bind {
        config.server.bind = b;
    }
    if let Some(f) = args.foxglove_bind {
        config.server.foxglove_bind = f;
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
    } else if let Some(path) = args.operator_token_file {
        let text = std::fs::read_to_string(&path)
            .map_err(|e| usage(format!("--operator-token-file {}: {e}", path.display())))?;
        config.server.operator_token = text.lines().next().unwrap_or("").trim().to_string();
    } else if config.server.operator_token.is_empty() {
        if let Ok(t) = std::env::var("MICROSTEER_OPERATOR_TOKEN") {
            config.server.operator_token = t;
        }
    }
    config.validate().map_err(|e| usage(e.to_string()))?;
    serve(config)
}

/// How long HTTP may drain after a stop signal before the server exits anyway.
const DRAIN: std::time::Duration = std::time::Duration::from_secs(3);

/// SIGINT and SIGTERM, registered once (so that a second signal is never missed).
struct StopSignals {
    #[cfg(unix)]
    int: tokio::signal::unix::Signal,
    #[cfg(unix)]
    term: tokio::signal::unix::Signal,
}

impl StopSignals {
    fn install() -> std::io::Result<StopSignals> {
        #[cfg(unix)]
        {
            use tokio::signal::unix::{signal, SignalKind};
            Ok(StopSignals {
                int: signal(SignalKind::interrupt())?,
                term: signal(SignalKind::terminate())?,
            })
        }
        #[cfg(not(unix))]
        Ok(StopSignals {})
    }

    /// The next one, by name.
    async fn next(&mut self) -> &'static str {
        #[cfg(unix)]
        {
            tokio::select! {
                _ = self.int.recv() => "SIGINT",
                _ = self.term.recv() => "SIGTERM",
            }
        }
        #[cfg(not(unix))]
        {
            let _ = tokio::signal::ctrl_c().await;
            "Ctrl-C"
        }
    }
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
        // Stops Foxglove live and HTTP (see below).
        let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
        if !config.server.foxglove_bind.is_empty() {
            let at = microsteer::api::foxglove_live::start(
                &config.server.foxglove_bind,
                state.clone(),
                stop_rx.clone(),
            )
            .await
            .with_context(|| format!("cannot listen on {} (Foxglove live)", config.server.foxglove_bind))?;
            println!("  Foxglove live:         ws://{at}/ (Foxglove: Open connection, Foxglove WebSocket)");
        }
        if generated {
            println!("  operator token (new each start; set MICROSTEER_OPERATOR_TOKEN to fix it): {token}");
        }
        println!("Ctrl-C stops the loop and zeroes the coils.");
        // The first SIGINT/SIGTERM zeroes the coils at once through the safety gate (before
        // HTTP drains), then HTTP drains for at most DRAIN; a second signal exits at once. A
        // crashed loop stops the server the same way, and the exit status says so.
        let gate = handle.gate().clone();
        let signals_stop = stop_tx.clone();
        let mut signals = StopSignals::install().context("install the SIGINT/SIGTERM handlers")?;
        tokio::spawn(async move {
            let which = signals.next().await;
            let report = gate.trip(&format!("shutdown ({which})"));
            eprintln!(
                "{which}: coils zeroed ({}; {:.2} ms); draining HTTP for at most {} s (again to exit at once)",
                if report.coils_zero { "confirmed" } else { "NOT confirmed" },
                report.latency_ms,
                DRAIN.as_secs()
            );
            let _ = signals_stop.send(true);
            let which = signals.next().await;
            eprintln!("{which} again: exiting at once");
            std::process::exit(130);
        });
        let crash_handle = handle.clone();
        let crash_stop = stop_tx.clone();
        let crashed = tokio::spawn(async move {
            let reason = crash_handle.wait_crashed().await;
            let _ = crash_stop.send(true);
            reason
        });
        let mut drain_rx = stop_rx.clone();
        let mut shutdown_rx = stop_rx;
        // Connections counted per address and in all; `tap_io` keeps the peer's address.
        use axum::serve::ListenerExt;
        let listener = microsteer::api::session_caps::CappedListener::new(listener, &config.server)
            .tap_io(|_| {});
        let served = axum::serve(
            listener,
            microsteer::api::app(state).into_make_service_with_connect_info::<std::net::SocketAddr>(),
        )
        .with_graceful_shutdown(async move {
            let _ = shutdown_rx.wait_for(|s| *s).await;
        });
        let served = tokio::select! {
            r = served => r,
            _ = async {
                let _ = drain_rx.wait_for(|s| *s).await;
                tokio::time::sleep(DRAIN).await;
            } => {
                eprintln!("HTTP did not drain within {} s: closing the remaining connections", DRAIN.as_secs());
                Ok(())
            }
        };
        // Every exit path: stop the loop, which zeroes the coils (again); finish a run recording.
        handle.shutdown().await;
        let _ = tokio::task::spawn_blocking(move || recorder.shutdown()).await;
        println!("stopped; coils zeroed");
        if let Some(reason) = handle.crashed() {
            crashed.abort();
            anyhow::bail!("{reason} (the coils were zeroed)");
        }
        crashed.abort();
        served.map_err(anyhow::Error::from)
    })
}
