//! `laplass`: the offline tools (plan, risk, bench).

use clap::{Parser, Subcommand};

mod risk;

#[derive(Parser)]
#[command(name = "laplass", version, about = "Risk-bounded trajectory planning (LaPlaSS) offline tools")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Collision probability of a Gaussian N(mean, cov) with an ellipsoid.
    Risk(risk::RiskArgs),
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Risk(args) => risk::run(args),
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
