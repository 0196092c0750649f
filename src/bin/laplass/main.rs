//! `laplass`: the offline tools (plan, risk, train, eval-model, upgrade-model, bench).
//!
//! Exit status: 0 on success, 1 on bad input or failure (the message says what to fix),
//! 2 when `plan` ran but found no safe plan.

use clap::{Parser, Subcommand};

mod bench;
mod bench_sampler;
mod eval_model;
mod plan;
mod risk;
mod train;

#[derive(Parser)]
#[command(name = "laplass", version, about = "Risk-bounded trajectory planning (LaPlaSS) offline tools")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Plan a mission: generate and test until the plan is safe (exit 2 if it is not).
    Plan(plan::PlanArgs),
    /// Collision probability of a Gaussian N(mean, cov) with an ellipsoid.
    Risk(risk::RiskArgs),
    /// Train the learned dynamics (state and control VAEs, latent linear map) on flight logs.
    Train(train::TrainArgs),
    /// Evaluate a trained model against the baselines on the test split.
    EvalModel(eval_model::EvalArgs),
    /// Add the checksums of its files to a model written before laplass kept them (after
    /// checking its metadata and weights); planning refuses a model without them.
    UpgradeModel(UpgradeArgs),
    /// Run the paper's experiments.
    Bench(bench::BenchArgs),
}

#[derive(clap::Args)]
struct UpgradeArgs {
    /// The model directory (as `laplass train --out` wrote it).
    dir: std::path::PathBuf,
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Plan(args) => plan::run(args),
        Command::Risk(args) => risk::run(args).map(|()| std::process::ExitCode::SUCCESS),
        Command::Train(args) => train::run(args).map(|()| std::process::ExitCode::SUCCESS),
        Command::EvalModel(args) => eval_model::run(args).map(|()| std::process::ExitCode::SUCCESS),
        Command::UpgradeModel(args) => laplass::learn::model::LearnedModel::upgrade(&args.dir)
            .map(|d| {
                println!(
                    "{}: up to date: the joint state check's training states and the checksums are in place (accurate {}, latent_linear {}, metadata {})",
                    args.dir.display(),
                    d.accurate,
                    d.latent_linear,
                    d.metadata
                );
                std::process::ExitCode::SUCCESS
            })
            .map_err(anyhow::Error::from),
        Command::Bench(args) => bench::run(args).map(|()| std::process::ExitCode::SUCCESS),
    };
    match result {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
