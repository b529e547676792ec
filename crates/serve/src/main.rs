//! `serve --bundle DIR [--addr 127.0.0.1:8700] [--backend flex|ndarray|wgpu] [--token-file F]`:
//! SPAN-Nav planning sessions over HTTP (docs/deployment.md). Prints `listening on ADDR` once
//! bound; SIGTERM or Ctrl-C stops it after the requests in flight.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::time::Duration;

use anyhow::{Context, Result, bail};
use clap::Parser;
use model::backend::BackendKind;
use serve::{AppState, Compat, ServerConfig};

#[derive(Parser)]
#[command(name = "serve", about = "SPAN-Nav planning sessions over HTTP from an export bundle")]
struct Cli {
    /// The export bundle (`train export`).
    #[arg(long)]
    bundle: PathBuf,
    /// Where to listen; loopback unless an address is given (port 0 picks a free one).
    #[arg(long, default_value = "127.0.0.1:8700")]
    addr: SocketAddr,
    #[arg(long, default_value = "flex")]
    backend: BackendKind,
    /// A file whose first line is the bearer token every route but /healthz then requires.
    #[arg(long)]
    token_file: Option<PathBuf>,
    /// Also serve a peer's route for its unchanged robot client (`/eval_vln`, `/eval_dual`).
    #[arg(long, value_enum)]
    compat: Option<Compat>,
    /// The instruction of the --compat route's episodes (those clients send none).
    #[arg(long)]
    instruction: Option<String>,
    /// The largest request body accepted, in bytes.
    #[arg(long, default_value_t = ServerConfig::default().max_body_bytes)]
    max_body_bytes: usize,
    #[arg(long, default_value_t = ServerConfig::default().max_sessions)]
    max_sessions: usize,
    /// A session idle for this many seconds is closed.
    #[arg(long, default_value_t = ServerConfig::default().idle_timeout.as_secs_f64())]
    idle_timeout_s: f64,
    /// A request not answered within this many seconds is refused with 503.
    #[arg(long, default_value_t = ServerConfig::default().request_timeout.as_secs_f64())]
    request_timeout_s: f64,
    /// Steps planned at once (blocking workers sharing the model).
    #[arg(long, default_value_t = ServerConfig::default().workers)]
    workers: usize,
    /// Steps a session takes before it must be reset (its history grows with each).
    #[arg(long, default_value_t = ServerConfig::default().max_steps_per_session)]
    max_steps_per_session: usize,
    /// Without a stop output, a plan ending closer than this many metres is a stop.
    #[arg(long, default_value_t = ServerConfig::default().stop_distance)]
    stop_distance: f64,
}

fn main() -> ExitCode {
    model::occ_vqvae::allocator::keep_freed_memory();
    let cli = Cli::parse();
    cli.backend.pin_default_device();
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()),
        )
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn seconds(value: f64, flag: &str) -> Result<Duration> {
    Duration::try_from_secs_f64(value)
        .ok()
        .filter(|d| !d.is_zero())
        .with_context(|| format!("{flag}: expected a positive number of seconds, got {value}"))
}

fn run(cli: Cli) -> Result<()> {
    let token = match &cli.token_file {
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("{}: cannot read the token file", path.display()))?;
            let token = text.lines().next().unwrap_or("").trim().to_owned();
            if token.len() < 16 {
                bail!(
                    "{}: the token's first line must hold at least 16 characters, got {}",
                    path.display(),
                    token.len()
                );
            }
            Some(token)
        }
        None => None,
    };
    let compat = match (cli.compat, cli.instruction) {
        (Some(compat), Some(instruction)) => Some((compat, instruction)),
        (Some(compat), None) => bail!("--compat {compat:?} needs --instruction: its clients send none"),
        (None, Some(_)) => bail!("--instruction is the --compat route's; native sessions carry their own"),
        (None, None) => None,
    };
    if !(cli.stop_distance.is_finite() && cli.stop_distance >= 0.0) {
        bail!("--stop-distance: expected a non-negative number of metres, got {}", cli.stop_distance);
    }
    let config = ServerConfig {
        max_body_bytes: cli.max_body_bytes,
        max_sessions: cli.max_sessions,
        idle_timeout: seconds(cli.idle_timeout_s, "--idle-timeout-s")?,
        request_timeout: seconds(cli.request_timeout_s, "--request-timeout-s")?,
        workers: cli.workers,
        max_steps_per_session: cli.max_steps_per_session,
        stop_distance: cli.stop_distance,
        token,
        compat,
    };
    let device = cli.backend.device()?;
    let bundle = model::span_nav::load_bundle(&cli.bundle, &device)
        .with_context(|| format!("{}: cannot load the bundle", cli.bundle.display()))?;
    // The model lives as long as the server: sessions borrow it from every worker.
    let bundle = Box::leak(Box::new(bundle));
    let state = Arc::new(AppState::new(bundle, config)?);
    let runtime = tokio::runtime::Builder::new_multi_thread().enable_all().build()?;
    runtime.block_on(async move {
        let listener = tokio::net::TcpListener::bind(cli.addr)
            .await
            .with_context(|| format!("cannot bind {}", cli.addr))?;
        let addr = listener.local_addr()?;
        println!("listening on {addr}");
        tracing::info!(%addr, bundle = %cli.bundle.display(), backend = %cli.backend, "serving");
        tokio::spawn(serve::expire_idle_sessions(state.clone()));
        axum::serve(listener, serve::router(state)).with_graceful_shutdown(shutdown()).await?;
        tracing::info!("stopped after the requests in flight");
        Ok(())
    })
}

/// Resolves on SIGTERM or Ctrl-C.
async fn shutdown() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    #[cfg(unix)]
    let terminate = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut signal) => {
                signal.recv().await;
            }
            Err(_) => std::future::pending().await,
        }
    };
    #[cfg(not(unix))]
    let terminate = std::future::pending::<()>();
    tokio::select! {
        () = ctrl_c => {},
        () = terminate => {},
    }
    tracing::info!("shutdown signal: finishing the requests in flight");
}
