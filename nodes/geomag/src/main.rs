//! `geomag`: the nodes and jobs of the calibration pipeline.

use geomag::cli::{self, Cli, Command};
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

async fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Variometer(args) => cli::variometer(args, &cli.bus, shutdown::signal())
            .await
            .map(drop),
        Command::Absolute(args) => cli::absolute(args, &cli.bus, shutdown::signal())
            .await
            .map(drop),
        Command::Calibrate(args) => cli::calibrate(args, &cli.bus, shutdown::signal())
            .await
            .map(drop),
        Command::Router => geomag::router::run(&cli.bus, shutdown::signal()).await,
        Command::Demo(args) => {
            let (outcome, report) = cli::demo(args).await?;
            print!("{report}");
            print_warnings(&outcome.warnings);
            Ok(())
        }
        Command::Run(args) => {
            let outcome = cli::run(args).await?;
            print!("{}", geomag::report::render(&outcome, None));
            print_warnings(&outcome.warnings);
            Ok(())
        }
        Command::Record(args) => {
            let report = cli::record(args, &cli.bus, shutdown::signal()).await?;
            println!(
                "Recorded {} messages into {:?} ({} dropped, {} refused)",
                report.messages, report.files, report.dropped, report.refused
            );
            Ok(())
        }
        Command::Replay(args) => {
            let published = cli::replay(args, &cli.bus, shutdown::signal()).await?;
            println!("Replayed {published} messages");
            Ok(())
        }
        Command::Export { file, format, out } => {
            for path in geomag::export::export(&file, format, &out)? {
                println!("Wrote {}", path.display());
            }
            Ok(())
        }
        Command::Plot(args) => {
            for path in cli::plot(args)? {
                println!("Wrote {}", path.display());
            }
            Ok(())
        }
        Command::Inspect { file } => {
            print!("{}", geomag::replay::inspect(&file)?);
            Ok(())
        }
        Command::Correct(args) => {
            let outcome = cli::correct(args)?;
            for path in &outcome.written {
                println!("Wrote {}", path.display());
            }
            print_warnings(&outcome.warnings);
            Ok(())
        }
    }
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
    match runtime.block_on(run(cli)) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

/// The warnings a job ends with, on stderr, where they cannot be missed.
fn print_warnings(warnings: &[String]) {
    for warning in warnings {
        eprintln!("WARNING: {warning}");
    }
}
