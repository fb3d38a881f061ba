//! `bgfdi`: the command line. Only glue: it reads files, calls the library crates, prints
//! and writes results, and turns failures into exit codes.

mod demo;
mod diagnose;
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
        /// Draw the Diagnostic Bond Graph: sensors inverted into sources, storage in
        /// preferred derivative causality.
        #[arg(long)]
        dbg: bool,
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
        /// Sensor noise of the sensors that declare none: standard deviation as a fraction
        /// of the RMS of the sensor's fault-free signal over the run (0.01 = 1 %). Noise
        /// declared in the model (`Df i on j noise 0.04`) always applies.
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
    /// Derive the Diagnostic Bond Graph and print its analytical redundancy relations.
    ///
    /// Every sensor is inverted into a source of its measured variable, storage elements
    /// take preferred derivative causality (those the structure keeps integral are
    /// reported: their states are integrated from measured signals), and one virtual
    /// residual sink per sensor evaluates the junction law the sensor over-determines.
    Dbg {
        model: PathBuf,
        #[arg(long, value_enum, default_value_t = Format::Text)]
        format: Format,
    },
    /// Fault Signature Matrix from causal paths in the DBG, with detectability (D) and
    /// isolability (I) indices.
    ///
    /// With `--thresholds`, `--format json` adds `numerical`: per component and residual,
    /// the RMS sensitivity dr/dθ over the calibration's nominal, noise-free run (for a
    /// sensor: to a constant bias) and the smallest change that moves the residual's RMS
    /// to its threshold (first order). Structural detectability is not numerical
    /// detectability.
    Fsm {
        model: PathBuf,
        #[arg(long, value_enum, default_value_t = diagnose::FsmFormat::Table)]
        format: diagnose::FsmFormat,
        /// A thresholds file from `bgfdi calibrate`: its sensitivities, designs and
        /// thresholds give the smallest detectable changes.
        #[arg(long)]
        thresholds: Option<PathBuf>,
    },
    /// Compute the residuals of a measurement file (a `t` column and one column per
    /// sensor, as `bgfdi simulate` writes, or a recorded file of the same shape).
    Residuals {
        model: PathBuf,
        #[arg(long)]
        measurements: PathBuf,
        #[arg(long, short)]
        out: PathBuf,
        /// Also plot them (.svg or .png), with thresholds if given.
        #[arg(long)]
        plot: Option<PathBuf>,
        /// Thresholds file from `bgfdi calibrate` (drawn on the plot).
        #[arg(long)]
        thresholds: Option<PathBuf>,
        #[command(flatten)]
        residual: diagnose::ResidualArgs,
        #[arg(long)]
        force: bool,
    },
    /// Calibrate one threshold per residual from fault-free noisy simulations.
    ///
    /// Rule: threshold = margin × the largest |r| seen over all runs, after the warm-up
    /// (five filter time constants plus five start-up observer time constants after the start and after input steps).
    /// The file names the model and its hash, and is refused for anything else.
    Calibrate {
        model: PathBuf,
        /// Number of fault-free noisy runs (overrides --cal-runs).
        #[arg(long)]
        runs: Option<usize>,
        #[command(flatten)]
        cal: diagnose::CalArgs,
        /// Sensor noise of the calibration runs (fraction of each sensor's fault-free RMS;
        /// declared noise always applies).
        #[arg(long, default_value_t = 0.01)]
        noise: f64,
        #[arg(long, default_value_t = 2.0)]
        t_end: f64,
        #[arg(long, default_value_t = 10_000.0)]
        rate: f64,
        #[command(flatten)]
        residual: diagnose::ResidualArgs,
        #[arg(long, short)]
        out: PathBuf,
        #[arg(long)]
        force: bool,
    },
    /// Detect and isolate: simulate a fault (or read a recorded file), compute residuals,
    /// raise alarms (threshold + persistence), print the coherence vector and the fault
    /// candidates (components whose signature equals it).
    Diagnose {
        model: PathBuf,
        /// Fault mode to simulate (normal operation when absent).
        #[arg(long)]
        fault: Option<String>,
        #[arg(long, default_value_t = 0.01)]
        noise: f64,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        #[arg(long, default_value_t = 2.0)]
        t_end: f64,
        #[arg(long, default_value_t = 10_000.0)]
        rate: f64,
        /// Thresholds file (calibrated on the fly from --runs runs when absent).
        #[arg(long)]
        thresholds: Option<PathBuf>,
        /// Diagnose a recorded measurement file instead of a simulation.
        #[arg(long)]
        measurements: Option<PathBuf>,
        #[arg(long, value_enum, default_value_t = diagnose::DiagFormat::Text)]
        format: diagnose::DiagFormat,
        /// Plot the residuals with their thresholds (.svg or .png).
        #[arg(long)]
        plot: Option<PathBuf>,
        #[command(flatten)]
        cal: diagnose::CalArgs,
        #[command(flatten)]
        residual: diagnose::ResidualArgs,
        #[arg(long)]
        force: bool,
    },
    /// Monte-Carlo campaign: every fault mode and normal operation over seeds, in
    /// parallel; detection, false-alarm, delay and isolation rates per fault.
    Campaign {
        model: PathBuf,
        #[arg(long, default_value_t = 100)]
        runs: usize,
        #[arg(long, default_value_t = 0.01)]
        noise: f64,
        #[arg(long, default_value_t = 2.0)]
        t_end: f64,
        #[arg(long, default_value_t = 10_000.0)]
        rate: f64,
        /// Only these fault modes (default: all).
        #[arg(long)]
        fault: Vec<String>,
        #[arg(long)]
        thresholds: Option<PathBuf>,
        /// Folder for campaign.md, campaign.csv and runs.csv.
        #[arg(long, short)]
        out: Option<PathBuf>,
        /// Monte-Carlo plants: each run's plant draws every parameter that declares an
        /// uncertainty (`param R_w = 1.5 [Ohm] +- 15%`) uniformly within it, while the
        /// diagnoser keeps the nominal model and its adaptive thresholds. False alarms and
        /// missed faults are then those of a plant that differs from the model.
        #[arg(long)]
        mismatch: bool,
        #[command(flatten)]
        cal: diagnose::CalArgs,
        #[command(flatten)]
        residual: diagnose::ResidualArgs,
        #[arg(long)]
        force: bool,
    },
    /// The EMA study of the paper, end to end, into a report folder (index.md and
    /// index.html with drawings, the FSM beside the paper's, response and residual plots of
    /// every scenario, the Table 3 summary and the campaign metrics).
    Demo {
        /// The model (default models/ema.bg).
        #[arg(long, default_value = "models/ema.bg")]
        model: PathBuf,
        /// Output folder.
        #[arg(long, short, default_value = "report")]
        out: PathBuf,
        /// Campaign runs per scenario.
        #[arg(long, default_value_t = 100)]
        runs: usize,
        /// Replace an existing report folder's files.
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
    // A reader that stops early (`bgfdi ... | head`) closes stdout: that is not a bug, so
    // exit quietly with the shell's status for SIGPIPE (128 + 13) instead of reporting an
    // internal error. Output files are written atomically, so none is left half-written.
    let default_hook = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        let msg = info
            .payload()
            .downcast_ref::<String>()
            .map(String::as_str)
            .or_else(|| info.payload().downcast_ref::<&str>().copied())
            .unwrap_or("");
        if msg.starts_with("failed printing to stdout") && msg.contains("Broken pipe") {
            std::process::exit(141);
        }
        default_hook(info);
    }));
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
            dbg,
        } => report::draw(&model, &out, force, derivative, dbg),
        Command::Dbg { model, format } => diagnose::dbg(&model, format == Format::Json),
        Command::Fsm {
            model,
            format,
            thresholds,
        } => diagnose::fsm(&model, format, thresholds.as_deref()),
        Command::Residuals {
            model,
            measurements,
            out,
            plot,
            thresholds,
            residual,
            force,
        } => diagnose::residuals_cmd(
            &model,
            &residual,
            &measurements,
            &out,
            plot.as_deref(),
            thresholds.as_deref(),
            force,
        ),
        Command::Calibrate {
            model,
            runs,
            mut cal,
            noise,
            t_end,
            rate,
            residual,
            out,
            force,
        } => {
            if let Some(r) = runs {
                cal.runs = r;
            }
            diagnose::calibrate_cmd(&model, &residual, &cal, noise, t_end, rate, &out, force)
        }
        Command::Diagnose {
            model,
            fault,
            noise,
            seed,
            t_end,
            rate,
            thresholds,
            measurements,
            format,
            plot,
            cal,
            residual,
            force,
        } => diagnose::diagnose_cmd(
            &model,
            &residual,
            &cal,
            fault.as_deref(),
            noise,
            seed,
            t_end,
            rate,
            thresholds.as_deref(),
            measurements.as_deref(),
            format,
            plot.as_deref(),
            force,
        ),
        Command::Campaign {
            model,
            runs,
            noise,
            t_end,
            rate,
            fault,
            thresholds,
            out,
            mismatch,
            cal,
            residual,
            force,
        } => diagnose::campaign_cmd(
            &model,
            &residual,
            &cal,
            runs,
            noise,
            t_end,
            rate,
            &fault,
            thresholds.as_deref(),
            out.as_ref(),
            mismatch,
            force,
        ),
        Command::Demo {
            model,
            out,
            runs,
            force,
        } => demo::run(&model, &out, runs, force),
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
