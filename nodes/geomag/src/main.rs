//! `geomag`: the nodes and jobs of the calibration pipeline.

use geomag::cli;
use geomag_bus::shutdown;
use std::process::ExitCode;

/// Structured logs on stderr, filtered by `RUST_LOG` (default: info, zenoh's own at warn);
/// colours only on a terminal.
fn init_logging() {
    use std::io::IsTerminal;
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info,zenoh=warn,zenoh_ext=warn"));
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(std::io::stderr().is_terminal())
        .init();
}

fn main() -> ExitCode {
    let cli = match cli::parse(std::env::args_os().collect()) {
        Ok(cli) => cli,
        Err(cli::ParseFailure::Clap(e)) => e.exit(),
        Err(cli::ParseFailure::Settings(e)) => {
            eprintln!("error: --settings {e:#}");
            return ExitCode::FAILURE;
        }
    };
    init_logging();
    // zenoh needs the multi-thread runtime; extra workers keep blocking back-pressure from
    // starving the consumers.
    let runtime = match tokio::runtime::Builder::new_multi_thread()
        .worker_threads(4)
        .enable_all()
        .build()
    {
        Ok(runtime) => runtime,
        Err(e) => {
            eprintln!("error: cannot start the async runtime: {e}");
            return ExitCode::FAILURE;
        }
    };
    // The signal handlers are installed inside the runtime.
    match runtime.block_on(async { cli::dispatch(cli.command, shutdown::signal()).await }) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e)
            if e.downcast_ref::<geomag::commands::compare::ExitStatus>()
                .is_some() =>
        {
            let status = e
                .downcast_ref::<geomag::commands::compare::ExitStatus>()
                .expect("matched above");
            eprintln!("{status}");
            ExitCode::from(status.code)
        }
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
