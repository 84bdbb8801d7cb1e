//! The `indrive` command line: argument parsing, progress and output; glue only.

mod map_cmd;

use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(name = "indrive", version, about = "Curiosity-driven driving: InDRiVE in Rust")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Maps: list the built-in towns, inspect, render, generate, read waypoints
    Map(map_cmd::MapArgs),
}

fn main() {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Map(args) => map_cmd::run(args),
    };
    if let Err(e) = result {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}
