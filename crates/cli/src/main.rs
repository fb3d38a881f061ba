//! `bgfdi`: the command line. Only glue: it reads files, calls the library crates, prints
//! and writes results, and turns failures into exit codes.

mod files;
mod report;
mod simulate;

use clap::{Parser, Subcommand, ValueEnum};
use std::path::PathBuf;
use std::process::ExitCode;

/// Bond-graph modelling, simulation and model-based fault detection and isolation.
///
/// A model is a text file describing a bond graph (see docs/model-format.md). Start with
///
///   bgfdi check models/ema.bg          validate, assign causality, report
///
///   bgfdi equations models/ema.bg      print the state and output equations
///
///   bgfdi draw models/ema.bg --out ema.svg
///
///   bgfdi simulate models/ema.bg --fault backlash --noise 0.01 --out run.csv --plot run.svg
#[derive(Parser, Debug)]
#[command(name = "bgfdi", version, about, long_about, propagate_version = true)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Validate a model, assign causality (SCAP) and print the causality report.
    ///
    /// Exits with status 1 when the model has errors, a causal conflict, storage forced
    /// into derivative causality (with the default integral preference) or an algebraic
    /// loop; every problem is reported with file, line, column and a hint.
    Check {
        /// The model file (.bg).
        model: PathBuf,
        /// Output format.
        #[arg(long, value_enum, default_value_t = Format::Text)]
        format: Format,
        /// Prefer derivative causality for storage elements (as the Diagnostic Bond Graph
        /// does); storage that must stay integral is reported, not an error.
        #[arg(long)]
        derivative: bool,
    },
    /// Derive and print the explicit state equations dx/dt = f(x, u, θ) and the sensor
    /// output equations, with the model's state and parameter names.
    Equations {
        /// The model file (.bg).
        model: PathBuf,
        /// Output format.
        #[arg(long, value_enum, default_value_t = Format::Text)]
        format: Format,
    },
    /// Draw the bond graph with causal strokes and power half-arrows.
    ///
    /// The format follows the extension of --out: `.svg` (standalone drawing) or `.dot`
    /// (Graphviz source, render with `dot -Tsvg`).
    Draw {
        /// The model file (.bg).
        model: PathBuf,
        /// Output file (.svg or .dot).
        #[arg(long, short)]
        out: PathBuf,
        /// Overwrite the output file if it exists.
        #[arg(long)]
        force: bool,
        /// Draw in preferred derivative causality.
        #[arg(long)]
        derivative: bool,
    },
    /// Simulate the model (optionally with a fault and sensor noise) and write the sampled
    /// signals as CSV: column `t`, one column per sensor (as measured), then the states.
    ///
    /// The solver is diffsol's ESDIRK34 (L-stable, error-controlled, see docs/numerics.md);
    /// integration restarts at input steps and at the fault time, and nonsmooth laws switch
    /// at located zero crossings. Output samples come from the solver's dense output.
    Simulate {
        /// The model file (.bg).
        model: PathBuf,
        /// End time in seconds.
        #[arg(long, default_value_t = 2.0)]
        t_end: f64,
        /// Output sample rate in Hz.
        #[arg(long, default_value_t = 10_000.0)]
        rate: f64,
        /// Fault mode to inject (one of the model's `fault` blocks), at its time.
        #[arg(long)]
        fault: Option<String>,
        /// Sensor noise: standard deviation as a fraction of each sensor's nominal
        /// steady-state value (0.01 = 1 %).
        #[arg(long, default_value_t = 0.0)]
        noise: f64,
        /// Seed of the noise generator (same seed, same noise, bit for bit).
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Integration method: esdirk34, trbdf2 or bdf.
        #[arg(long, default_value = "esdirk34")]
        method: String,
        /// Relative tolerance.
        #[arg(long, default_value_t = 1e-6)]
        rtol: f64,
        /// Absolute tolerance.
        #[arg(long, default_value_t = 1e-9)]
        atol: f64,
        /// Output CSV file.
        #[arg(long, short)]
        out: PathBuf,
        /// Also plot the sensor signals (.svg or .png).
        #[arg(long)]
        plot: Option<PathBuf>,
        /// Overwrite existing output files.
        #[arg(long)]
        force: bool,
    },
}

/// Output formats of `check` and `equations`.
#[derive(Copy, Clone, Debug, PartialEq, Eq, ValueEnum)]
enum Format {
    /// Readable text.
    Text,
    /// JSON for tools and tests.
    Json,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    // Deep models mean deep (but bounded) recursion in printing: run on a large stack.
    let child = std::thread::Builder::new()
        .stack_size(256 * 1024 * 1024)
        .spawn(move || run(cli))
        .expect("spawn the main thread");
    match child.join() {
        Ok(code) => code,
        Err(_) => {
            eprintln!("error: bgfdi stopped on an internal error (a bug: please report it with the model file)");
            ExitCode::from(101)
        }
    }
}

fn run(cli: Cli) -> ExitCode {
    let result = match cli.command {
        Command::Check {
            model,
            format,
            derivative,
        } => report::check(&model, format == Format::Json, derivative),
        Command::Equations { model, format } => report::equations(&model, format == Format::Json),
        Command::Draw {
            model,
            out,
            force,
            derivative,
        } => report::draw(&model, &out, force, derivative),
        Command::Simulate {
            model,
            t_end,
            rate,
            fault,
            noise,
            seed,
            method,
            rtol,
            atol,
            out,
            plot,
            force,
        } => simulate::run(simulate::SimulateArgs {
            model,
            t_end,
            rate,
            fault,
            noise,
            seed,
            method,
            rtol,
            atol,
            out,
            plot,
            force,
        }),
    };
    match result {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
    }
}
