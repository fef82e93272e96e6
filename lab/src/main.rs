//! `uuv-lab`: the offline lab's command line. Each subcommand is a thin shell over the
//! library crates; see `uuv-lab <command> --help`.

mod commands;

use clap::{CommandFactory, FromArgMatches, Subcommand};
use uuv_inference::engine::process_kernels;

/// The offline lab of the UUV obstacle-avoidance runtime: inspection, missions, datasets,
/// training and evaluation.
#[derive(Debug, clap::Parser)]
#[command(name = "uuv-lab", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Print the 80 sonar ranges seen from a pose in a scenario, as JSON.
    Sonar(commands::sonar::Args),
    /// Integrate a CSV of piecewise-constant thrust through the vehicle model.
    Dynamics(commands::dynamics::Args),
    /// Draw a scenario's map (obstacles, start, target) as a PNG.
    Scenario(commands::scenario::Args),
    /// Run the CNN on JSON lines from stdin, one decision per line.
    Infer(commands::infer::Args),
    /// Run one in-process mission and write its trace CSV and figure.
    Mission(commands::mission::Args),
    /// Generate a training dataset on seeded learning maps (expert labels, DAgger rounds).
    Dataset(commands::dataset::Args),
    /// Train the CNN on a dataset.
    Train(commands::train::Args),
    /// Train the double-DQN baseline on seeded learning maps (issue 13).
    TrainDrl(commands::drl::Args),
    /// Evaluate a policy on random maps or a folder of scenarios (the paper's Table 1).
    Eval(commands::eval::Args),
    /// Join the partial results of a sharded `eval` or `dataset` run (`--shard I/N`).
    Merge(commands::merge::Args),
    /// Expand a grid of evaluations into array tasks, run them, gather one table and figure.
    Sweep(commands::sweep::Args),
    /// Run the whole evaluation suite of a policy (Table 1, rotated, dynamic speeds, sonar
    /// noise, designed scenarios) into one report (JSON, Markdown, PNG)
    Suite(commands::suite::Args),
    /// Rank the evaluation suites per policy by their mean success over all groups; `--check`:
    /// every default model is its policy's best.
    RankSuites(commands::rank_suites::Args),
    /// Draw the success per group of several evaluations as one figure.
    Compare(commands::compare::Args),
    /// Draw the track and yaw figures of a runtime recording (MCAP).
    Plot(commands::plot::Args),
    /// Draw the figure of a soak (`uuv-supervisor soak`): memory, descriptors, threads and
    /// shared-memory files of every process against time.
    PlotSoak(commands::plot_soak::Args),
    /// Print the CNN kernel families this CPU supports and the one this process runs.
    Kernels(commands::kernels::Args),
}

fn main() -> std::process::ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        .init();
    // `uuv-lab infer --help` names the kernel family this machine runs, and why.
    let note = match process_kernels() {
        Ok(s) => format!("CNN convolution kernels on this machine: {s}."),
        Err(e) => format!("CNN convolution kernels: {e} (every uuv-lab command refuses to start)."),
    };
    let command = Cli::command().mut_subcommand("infer", |c| {
        let help = c.get_after_help().map(|h| h.to_string()).unwrap_or_default();
        c.after_help(format!("{help}\n\n{note}"))
    });
    let cli = Cli::from_arg_matches(&command.get_matches()).unwrap_or_else(|e| e.exit());
    // A bad UUV_CNN_KERNELS is an error at start, whatever the command.
    if let Err(e) = process_kernels() {
        eprintln!("error: CNN kernel family: {e}");
        return std::process::ExitCode::FAILURE;
    }
    // Likewise a bad UUV_CNN_CONV.
    if let Err(e) = uuv_inference::engine::process_conv() {
        eprintln!("error: CNN convolution algorithm: {e}");
        return std::process::ExitCode::FAILURE;
    }
    // And a bad UUV_CNN_DENSE.
    if let Err(e) = uuv_inference::engine::process_dense() {
        eprintln!("error: CNN dense weights: {e}");
        return std::process::ExitCode::FAILURE;
    }
    let result = match cli.command {
        Command::Sonar(a) => commands::sonar::run(a),
        Command::Dynamics(a) => commands::dynamics::run(a),
        Command::Scenario(a) => commands::scenario::run(a),
        Command::Infer(a) => commands::infer::run(a),
        Command::Mission(a) => commands::mission::run(a),
        Command::Dataset(a) => commands::dataset::run(a),
        Command::Train(a) => commands::train::run(a),
        Command::TrainDrl(a) => commands::drl::run(a),
        Command::Eval(a) => commands::eval::run(a),
        Command::Merge(a) => commands::merge::run(a),
        Command::Sweep(a) => commands::sweep::run(a),
        Command::Suite(a) => commands::suite::run(a),
        Command::RankSuites(a) => commands::rank_suites::run(a),
        Command::Compare(a) => commands::compare::run(a),
        Command::Plot(a) => commands::plot::run(a),
        Command::PlotSoak(a) => commands::plot_soak::run(a),
        Command::Kernels(a) => commands::kernels::run(a),
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            // One line: the outermost context first, then each cause.
            eprintln!("error: {}", shared_types::ipc::error_line(e.as_ref()));
            std::process::ExitCode::FAILURE
        }
    }
}
