//! The `phenoplan` binary: parse the command line, set up logging, call into the library.
#![forbid(unsafe_code)]

use std::process::ExitCode;

use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(name = "phenoplan", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run the paper's simulation experiments on a ground-truth CSV
    Simulate(Box<phenoplan::sim::SimulateArgs>),
    /// Write the demo field (CSV ground truth + POST /v1/fields body)
    DemoField(phenoplan::sim::DemoFieldArgs),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Simulate(args) => phenoplan::sim::run_simulate(&args).map(|r| {
            print!("{}", r.table);
            println!(
                "{} plots; wrote {}/{{curves.csv,summary.csv,curves.svg}} in {:.2} s",
                r.plots,
                args.out.display(),
                r.elapsed.as_secs_f64()
            );
        }),
        Command::DemoField(args) => phenoplan::sim::run_demo_field(&args).map(|files| {
            for f in files {
                println!("wrote {}", f.display());
            }
        }),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}
