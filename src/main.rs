//! The `phenoplan` binary: parse the command line, set up logging, call into the library.
#![forbid(unsafe_code)]

use std::process::ExitCode;

use clap::{Parser, Subcommand};
use phenoplan::http::{LogFormat, ServeArgs};

#[derive(Parser)]
#[command(
    name = "phenoplan",
    version,
    about = "Adaptive robot-driven crop phenotyping service"
)]
struct Cli {
    /// Log line format on stderr (level via RUST_LOG, default info).
    #[arg(long, global = true, env = "PHENOPLAN_LOG_FORMAT", value_enum, default_value_t = LogFormat::Text)]
    log_format: LogFormat,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run the HTTP service.
    Serve(Box<ServeArgs>),
    /// Print the OpenAPI document (api/openapi.json) to stdout.
    Openapi,
    /// Run the paper's simulation experiments on a ground-truth CSV.
    Simulate(Box<phenoplan::sim::SimulateArgs>),
    /// Write the demo field (CSV ground truth + POST /v1/fields body).
    DemoField(phenoplan::sim::DemoFieldArgs),
}

fn init_tracing(format: LogFormat) {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    let builder = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()));
    match format {
        LogFormat::Json => builder.json().init(),
        LogFormat::Text => builder.init(),
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match cli.command {
        Command::Simulate(args) => report(phenoplan::sim::run_simulate(&args).map(|r| {
            print!("{}", r.table);
            println!(
                "{} plots; wrote {}/{{{}}} in {:.2} s",
                r.plots,
                args.out.display(),
                r.files.join(","),
                r.elapsed.as_secs_f64()
            );
        })),
        Command::DemoField(args) => report(phenoplan::sim::run_demo_field(&args).map(|files| {
            for f in files {
                println!("wrote {}", f.display());
            }
        })),
        Command::Openapi => match phenoplan::http::openapi().to_pretty_json() {
            Ok(json) => {
                println!("{json}");
                ExitCode::SUCCESS
            }
            Err(e) => {
                eprintln!("error: cannot serialise the OpenAPI document: {e}");
                ExitCode::FAILURE
            }
        },
        Command::Serve(args) => {
            init_tracing(cli.log_format);
            let runtime = match tokio::runtime::Builder::new_multi_thread()
                .enable_all()
                .build()
            {
                Ok(rt) => rt,
                Err(e) => {
                    eprintln!("error: cannot start the async runtime: {e}");
                    return ExitCode::FAILURE;
                }
            };
            let outcome = runtime.block_on(phenoplan::http::serve(*args));
            // `serve` has already waited --shutdown-timeout-ms: do not wait again for blocking
            // work that ignores its cancelled budget (returning from main ends those threads).
            runtime.shutdown_timeout(std::time::Duration::from_millis(100));
            match outcome {
                Ok(()) => ExitCode::SUCCESS,
                Err(e) => {
                    tracing::error!(error = %e, "phenoplan serve failed");
                    eprintln!("error: {e}");
                    ExitCode::FAILURE
                }
            }
        }
    }
}

fn report<E: std::fmt::Display>(result: Result<(), E>) -> ExitCode {
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}
