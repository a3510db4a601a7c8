//! `mirrorview`: the command line of the mirrorview blind-spot camera service.
//!
//! Thin by design: it parses arguments, loads the config and calls the library crates.

mod config;
mod design;
mod trace;

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};

/// mirrorview: restore a combined-hyperbolic-mirror camera's image into natural views.
#[derive(Parser, Debug)]
#[command(name = "mirrorview", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Design figures of a mirror + camera (paper Section V): lens FOV, horizontal and vertical
    /// FOV, and each section's image footprint. Defaults to the paper's Table 1.
    Design {
        /// Config file with `[mirror]` and `[camera]` tables (deploy/paper-table1.toml).
        #[arg(long)]
        config: Option<PathBuf>,
        /// Print one JSON object instead of a table.
        #[arg(long)]
        json: bool,
    },
    /// Trace one ray (or many, one per stdin line with `-`) through the exact imaging model.
    Trace(trace::TraceArgs),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Design { config, json } => design::run(config.as_deref(), json),
        Command::Trace(args) => trace::run(&args),
    };
    match result {
        Ok(code) => code,
        Err(err) => {
            eprintln!("error: {err:#}");
            ExitCode::from(2)
        }
    }
}
