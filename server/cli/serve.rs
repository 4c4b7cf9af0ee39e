//! `microsteer serve`: the control loop on the rig `[hardware]` asks for (the twin by default),
//! the dashboard and the API.

use std::path::Path;

use anyhow::Context;
use microsteer::config::Config;
use microsteer::rig::RigKind;
use microsteer::secret::Secret;

use super::stop_signals::{exit_now, StopSignals, EXIT_DEADLINE};
use super::{load_config_from, usage};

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

pub fn run(args: ServeArgs, config: Option<&Path>) -> anyhow::Result<()> {
    let (mut config, source) = load_config_from(config)?;
    // Before any thread starts (the log writer's too): SIGINT and SIGTERM go to their own
    // thread, and every thread started after this has them blocked. It runs one real-time step
    // above the loop (0: neither is real-time).
    let priority = match config.control_loop.realtime_priority {
        0 => 0,
        p => p.saturating_add(1),
    };
    let signals = StopSignals::install(priority).context("install the SIGINT/SIGTERM thread")?;
    // The first log line: which configuration this server runs on.
    tracing::info!("configuration: {source}");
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
        config.server.operator_token = Secret::new(t);
    } else if let Some(path) = args.operator_token_file {
        let text = std::fs::read_to_string(&path)
            .map_err(|e| usage(format!("--operator-token-file {}: {e}", path.display())))?;
        config.server.operator_token = Secret::new(text.lines().next().unwrap_or("").trim());
    } else if config.server.operator_token.is_empty() {
        if let Ok(t) = std::env::var("MICROSTEER_OPERATOR_TOKEN") {
            config.server.operator_token = Secret::new(t);
        }
    }
    config.validate().map_err(|e| usage(e.to_string()))?;
    open_files_for(&config.server)?;
    serve(config, signals)
}

/// Open files the server needs beside its client connections: the recorder's catalog and MCAP
/// file, the camera and serial port, the runtime's and threads' descriptors.
const OWN_FILES: u64 = 256;

/// Raise the open-file limit to what the process may have (the soft limit up to the hard one)
/// and refuse connection caps that do not fit under it: past the limit `accept` fails for
/// everyone, the operator's reserve included, so a cap above it protects nothing.
fn open_files_for(server: &microsteer::config::ServerConfig) -> anyhow::Result<()> {
    let needed = server.max_connections as u64 + server.operator_connections as u64 + OWN_FILES;
    let Some(limit) = raise_open_files_limit() else {
        return Ok(());
    };
    if needed > limit.soft {
        return Err(usage(format!(
            "server.max_connections {} + server.operator_connections {} + {OWN_FILES} of the \
             server's own need {needed} open files, and this process may open {} (ulimit -n; \
             hard limit {}): lower server.max_connections or raise the limit",
            server.max_connections, server.operator_connections, limit.soft, limit.hard
        )));
    }
    Ok(())
}

struct FileLimit {
    soft: u64,
    hard: u64,
}

/// The soft limit raised to the hard one (at most 2^20, Linux's default `nr_open`); `None`
/// where there is no such limit to read.
#[cfg(unix)]
fn raise_open_files_limit() -> Option<FileLimit> {
    let mut lim = libc::rlimit {
        rlim_cur: 0,
        rlim_max: 0,
    };
    // SAFETY: getrlimit writes the limit into the struct we own.
    if unsafe { libc::getrlimit(libc::RLIMIT_NOFILE, &mut lim) } != 0 {
        return None;
    }
    let wanted = lim.rlim_max.min(1 << 20);
    if wanted > lim.rlim_cur {
        let raised = libc::rlimit {
            rlim_cur: wanted,
            rlim_max: lim.rlim_max,
        };
        // SAFETY: setrlimit reads the struct; raising the soft limit up to the hard one is
        // allowed to any process.
        if unsafe { libc::setrlimit(libc::RLIMIT_NOFILE, &raised) } == 0 {
            lim.rlim_cur = wanted;
        }
    }
    // rlim_t is u64 on Linux, not on every Unix.
    #[allow(clippy::unnecessary_cast)]
    Some(FileLimit {
        soft: lim.rlim_cur as u64,
        hard: lim.rlim_max as u64,
    })
}

#[cfg(not(unix))]
fn raise_open_files_limit() -> Option<FileLimit> {
    None
}

/// How long HTTP may drain after a stop signal before the server closes what is left: the
/// loop and the recorder then finish within the rest of [`EXIT_DEADLINE`].
const DRAIN: std::time::Duration = std::time::Duration::from_millis(1500);
/// How long the loop thread and the recorder each get to finish after HTTP.
const FINISH: std::time::Duration = std::time::Duration::from_millis(500);

/// Log to stderr through `tracing` (`RUST_LOG`, default `info,tower_http=warn`), by way of the
/// log queue ([`super::log_writer`]): no thread of the server waits on a stalled stderr.
pub fn init_tracing() {
    tracing_subscriber::fmt()
        .with_writer(super::log_writer::LossyStderr)
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info,tower_http=warn")),
        )
        .with_target(false)
        .init();
}

/// Serve until a stop signal or a crashed loop; then end the process with [`exit_now`] (see
/// `stop_signals`: no C++ destructors while a thread may still be in OpenCV), within
/// [`EXIT_DEADLINE`] of the signal whatever blocking work is in flight.
fn serve(mut config: Config, signals: StopSignals) -> anyhow::Result<()> {
    let generated = config.server.operator_token.is_empty();
    if generated {
        config.server.operator_token = Secret::new(microsteer::api::auth::new_token());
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
    let result = runtime.block_on(async move {
        // What can fail is done before the loop starts: a start that fails leaves nothing
        // that drives the coils.
        let listener = tokio::net::TcpListener::bind(&config.server.bind)
            .await
            .with_context(|| format!("cannot listen on {}", config.server.bind))?;
        let addr = listener.local_addr()?;
        let foxglove = match config.server.foxglove_bind.as_str() {
            "" => None,
            at => Some(tokio::net::TcpListener::bind(at).await.with_context(|| {
                format!("cannot listen on {at} (Foxglove live, server.foxglove_bind)")
            })?),
        };
        let data_dir = config.data_dir();
        let recorder = microsteer::recording::Recorder::open(&data_dir, &config)
            .with_context(|| format!("cannot record runs in {}", data_dir.display()))?;
        let handle = microsteer::runtime::spawn(config.clone(), rig)?;
        // From here the first signal zeroes the coils through the gate, on its own thread.
        let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
        signals.arm(handle.gate().clone(), stop_tx.clone());
        let state = match microsteer::api::AppState::new(config.clone(), handle.clone(), token.clone()) {
            Ok(state) => state.with_recorder(recorder.clone()),
            Err(e) => {
                handle.gate().trip("the server did not start");
                let _ = tokio::time::timeout(FINISH, handle.shutdown()).await;
                return Err(anyhow::Error::from(e));
            }
        };
        println!("microsteer on {what}, loop at {} Hz", config.control_loop.rate_hz);
        println!("  dashboard (viewers):   http://{addr}/");
        // The token is printed only when this start made it: one given by a file, the
        // environment or the config is the user's, and stdout may be a shared log.
        if generated {
            println!("  dashboard (operator):  http://{addr}/#token={}", token.expose());
        } else {
            println!("  dashboard (operator):  http://{addr}/#token=<your operator token>");
        }
        println!("  API docs:              http://{addr}/api/v1/docs");
        println!("  runs recorded in:      {}", data_dir.display());
        if let Some(foxglove) = foxglove {
            let at = foxglove.local_addr()?;
            // Stopped by the same signal as HTTP; its sessions end with the loop.
            tokio::spawn(microsteer::api::foxglove_live::serve(
                foxglove,
                state.clone(),
                stop_rx.clone(),
                DRAIN,
            ));
            println!("  Foxglove live:         ws://{at}/ (Foxglove: Open connection, Foxglove WebSocket)");
        }
        if generated {
            println!(
                "  operator token (new each start; set MICROSTEER_OPERATOR_TOKEN to fix it): {}",
                token.expose()
            );
        }
        println!(
            "Ctrl-C (or SIGTERM) zeroes the coils at once and stops within {} s; again to exit at once.",
            EXIT_DEADLINE.as_secs()
        );
        // A crashed loop stops the server the same way, and the exit status says so.
        let crash_handle = handle.clone();
        let crash_stop = stop_tx.clone();
        let crashed = tokio::spawn(async move {
            let reason = crash_handle.wait_crashed().await;
            let _ = crash_stop.send(true);
            reason
        });
        let end = microsteer::api::http_server::serve(listener, state, stop_rx, DRAIN).await;
        if end == microsteer::api::http_server::ServeEnd::DrainTimedOut {
            super::log_writer::message(&format!(
                "HTTP did not drain within {:.1} s: closed the remaining connections",
                DRAIN.as_secs_f64()
            ));
        }
        // Every exit path: stop the loop, which zeroes the coils (again); finish a run
        // recording. Each bounded: the gate has zeroed the coils already, and an unfinished
        // recording is repaired at the next start.
        if tokio::time::timeout(FINISH, handle.shutdown()).await.is_err() {
            super::log_writer::message(&format!("the control loop did not end within {:.1} s (coils zeroed by the gate)", FINISH.as_secs_f64()));
        }
        let finished = tokio::task::spawn_blocking(move || recorder.shutdown());
        if tokio::time::timeout(FINISH, finished).await.is_err() {
            super::log_writer::message(&format!("the run recording did not finish within {:.1} s: it is repaired at the next start", FINISH.as_secs_f64()));
        }
        println!("stopped; coils zeroed");
        crashed.abort();
        if let Some(reason) = handle.crashed() {
            anyhow::bail!("{reason} (the coils were zeroed)");
        }
        anyhow::Ok(())
    });
    // Blocking work still in flight (a viewer's field map, the start-up authority map) is not
    // waited for.
    runtime.shutdown_timeout(std::time::Duration::from_millis(200));
    let code = match result {
        Ok(()) => 0,
        Err(e) => {
            super::log_writer::message(&format!("error: {e:#}"));
            if e.downcast_ref::<super::UsageError>().is_some() {
                2
            } else {
                1
            }
        }
    };
    exit_now(code)
}
