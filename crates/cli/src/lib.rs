//! `bgfdi`: the command line. Only glue: it reads files, calls the library crates, prints
//! and writes results, and turns failures into exit codes.
//!
//! The binary (`src/main.rs`) calls [`main_entry`]; [`run_args`] runs one command line in
//! the calling thread, for the fuzzer over the whole argument surface (`fuzz/`).

mod demo;
mod diagnose;
mod files;
mod identify;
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
    /// Allow runs that hold more than 1.5 GB of sampled data in memory (a long run at a
    /// high rate, many calibration runs); refused by default.
    #[arg(long, global = true)]
    allow_large: bool,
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
    /// signals as CSV, or as Parquet for an `--out` ending in `.parquet`: column `t`, one
    /// column per sensor (as measured), then the states.
    ///
    /// The solver is diffsol's variable-order BDF (error-controlled, rtol 1e-8, atol 1e-12:
    /// about 5e-6 relative error on the EMA; see docs/numerics.md);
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
        /// Fault mode to inject (one of the model's `fault` blocks), at its time. Give it
        /// more than once to inject several together (a multiple fault: the modes must
        /// share their time and change different parameters, laws or sensors).
        #[arg(long)]
        fault: Vec<String>,
        /// Sensor noise of the sensors that declare none: standard deviation as a fraction
        /// of the RMS of the sensor's fault-free signal over the run (0.01 = 1 %). Noise
        /// declared in the model (`Df i on j noise 0.04`) always applies.
        #[arg(long, default_value_t = 0.0)]
        noise: f64,
        /// Seed of the noise generator (same seed, same noise, bit for bit).
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Integration method: bdf (variable order 1-5), esdirk34 or trbdf2.
        #[arg(long, default_value = "bdf")]
        method: String,
        /// Relative tolerance.
        #[arg(long, default_value_t = bgfdi_sim::DEFAULT_RTOL)]
        rtol: f64,
        /// Absolute tolerance (every state).
        #[arg(long, default_value_t = bgfdi_sim::DEFAULT_ATOL)]
        atol: f64,
        /// Jacobian and linear solver of the implicit methods: auto (dense below 48 states,
        /// sparse from there), dense (nalgebra's LU) or sparse (faer's sparse LU; per step
        /// about linear in the states of a banded system).
        #[arg(long, value_enum, default_value_t = simulate::LinearAlgebraArg::Auto)]
        linear_algebra: simulate::LinearAlgebraArg,
        /// Output file: CSV, or Parquet (one DOUBLE column per signal, bit-exact values)
        /// when it ends in `.parquet`.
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
    ///
    /// With `--extended`, the extended residual set: relations that combine the junctions
    /// of several sensors (eliminating the junction variables they share) and residual
    /// sinks of DBGs with a sensor left out of the inversion, the fewest that reach the
    /// best isolability they allow together; each residual's origin is printed.
    Dbg {
        model: PathBuf,
        #[arg(long, value_enum, default_value_t = Format::Text)]
        format: Format,
        /// Derive the extended residual set (more residuals than sensors).
        #[arg(long)]
        extended: bool,
    },
    /// Fault Signature Matrix from causal paths in the DBG, with detectability (D) and
    /// isolability (I) indices.
    ///
    /// With `--thresholds`, `--format json` adds `numerical`: per component and residual,
    /// the RMS sensitivity dr/dθ over the calibration's nominal, noise-free run (for a
    /// sensor: to a constant bias) and the smallest change that moves the residual's RMS
    /// to its threshold (first order). Structural detectability is not numerical
    /// detectability.
    ///
    /// With `--extended`, the matrix of the extended residual set (`bgfdi dbg --extended`
    /// shows each residual's relation), in the same shapes.
    Fsm {
        model: PathBuf,
        #[arg(long, value_enum, default_value_t = diagnose::FsmFormat::Table)]
        format: diagnose::FsmFormat,
        /// The extended residual set (more residuals than sensors).
        #[arg(long)]
        extended: bool,
        /// A thresholds file from `bgfdi calibrate`: its sensitivities, designs and
        /// thresholds give the smallest detectable changes.
        #[arg(long)]
        thresholds: Option<PathBuf>,
    },
    /// Compute the residuals of a measurement file (a `t` column and one column per
    /// sensor, as `bgfdi simulate` writes, or a recorded file of the same shape).
    Residuals {
        model: PathBuf,
        /// Measurement file: CSV, or Parquet when it ends in `.parquet`.
        #[arg(long)]
        measurements: PathBuf,
        /// Residuals file (`t`, then one column per residual): CSV, or Parquet when it
        /// ends in `.parquet`.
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
    /// Fault identification: estimate the faulty parameters' values and the fault's onset
    /// from a recorded run, by output-error least squares (Levenberg–Marquardt, Jacobian
    /// from the forward sensitivity equations of the model's compiled tapes).
    ///
    /// The candidates are those isolation names from the record (with --thresholds; a pair
    /// of candidates when no single fault's signature fits), or the parameters named by
    /// --parameters, fitted jointly. Each takes its nominal value until the onset and an
    /// estimated one after; the onset is searched within 0.1 s before the nominal model's
    /// output error leaves the noise, unless --onset fixes it. Candidates are ranked by
    /// fit; those the fit cannot tell apart are named together. The record must start at
    /// t = 0 from the model's initial state (docs/diagnosis.md, "Identification").
    ///
    ///   bgfdi simulate models/ema.bg --fault short_circuit --noise 0.01 --out run.csv
    ///   bgfdi calibrate models/ema.bg --out th.json
    ///   bgfdi identify models/ema.bg --measurements run.csv --thresholds th.json
    ///   bgfdi identify models/ema.bg --measurements run.csv --parameters R_w --format json
    ///   bgfdi identify models/ema.bg --measurements bl.csv --fault backlash --parameters b_bl
    #[command(verbatim_doc_comment)]
    Identify {
        model: PathBuf,
        /// Measurement file: CSV, or Parquet when it ends in `.parquet`.
        #[arg(long)]
        measurements: PathBuf,
        /// Thresholds file from `bgfdi calibrate`, to isolate the candidates first.
        #[arg(long)]
        thresholds: Option<PathBuf>,
        /// Parameters to estimate jointly, comma-separated (instead of isolation's
        /// candidates).
        #[arg(long, value_delimiter = ',')]
        parameters: Vec<String>,
        /// Fit within this fault mode of the model (its replaced laws applied), the
        /// parameters of --parameters free: `--fault backlash --parameters b_bl`.
        #[arg(long)]
        fault: Option<String>,
        /// The fault's onset [s], when known (else estimated).
        #[arg(long)]
        onset: Option<f64>,
        #[arg(long, value_enum, default_value_t = Format::Text)]
        format: Format,
        #[command(flatten)]
        residual: diagnose::ResidualArgs,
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
        /// Fault mode to simulate (normal operation when absent); more than once for a
        /// multiple fault (the modes injected together). When no single component fits,
        /// the pairs whose signatures together fit are listed.
        #[arg(long)]
        fault: Vec<String>,
        /// Sensor noise of the simulated run and of the calibration, a fraction of each
        /// sensor's fault-free RMS [default: 0.01]. With --measurements and --thresholds
        /// there is nothing to simulate, and it is refused.
        #[arg(long)]
        noise: Option<f64>,
        /// Seed of the simulated noise [default: 0]; refused with --measurements.
        #[arg(long)]
        seed: Option<u64>,
        /// Length of the simulated run and of the calibration runs [s] [default: 2, or the
        /// record's length with --measurements].
        #[arg(long)]
        t_end: Option<f64>,
        /// Sample rate of the simulated run and of the calibration runs [Hz] [default:
        /// 10000, or the record's rate with --measurements].
        #[arg(long)]
        rate: Option<f64>,
        /// Thresholds file (calibrated on the fly from --cal-runs runs when absent).
        #[arg(long)]
        thresholds: Option<PathBuf>,
        /// Diagnose a recorded measurement file (CSV, or Parquet when it ends in
        /// `.parquet`) instead of a simulation.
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
    /// Sensor placement: the smallest set of sensors to add (a De on a 0-junction, a Df on a
    /// 1-junction) that makes every component detectable, or isolable as far as the
    /// candidates allow together.
    ///
    /// Sets are judged by the Fault Signature Matrix of the extended residual set (the
    /// structure's limit; `--dbg-residuals`: the DBG's one residual per sensor), over the
    /// model's own components. The search is exhaustive by increasing size up to 1,024 sets
    /// evaluated, then greedy (the output says which). Among equally small sets, sensors of
    /// a storage element's own variable (a body's velocity, a tank's pressure) come first.
    ///
    ///   bgfdi sensors models/ema.bg --goal isolable
    ///   bgfdi sensors models/ema.bg --candidates mpt.rod,mpt.nut --format json
    #[command(verbatim_doc_comment)]
    Sensors {
        model: PathBuf,
        /// Junctions that may get a sensor, comma-separated (default: every 0- and
        /// 1-junction without one).
        #[arg(long, value_delimiter = ',')]
        candidates: Vec<String>,
        /// What to reach: every component detectable, or every pair of components the
        /// candidates can tell apart told apart.
        #[arg(long, value_enum, default_value_t = diagnose::GoalArg::Isolable)]
        goal: diagnose::GoalArg,
        /// Judge by the DBG's own residuals (one per sensor) instead of the extended set.
        #[arg(long)]
        dbg_residuals: bool,
        #[arg(long, value_enum, default_value_t = Format::Text)]
        format: Format,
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

/// Parse and run one command line in the calling thread, without the process-wide set-up
/// of [`main_entry`] (panic hook, large stack). A usage error is returned, not printed.
pub fn run_args<I, T>(args: I) -> Result<ExitCode, clap::Error>
where
    I: IntoIterator<Item = T>,
    T: Into<std::ffi::OsString> + Clone,
{
    Ok(run(Cli::try_parse_from(args)?))
}

/// The `bgfdi` process: parse `std::env::args`, run the command on a large stack, turn a
/// closed stdout into status 141 and a panic into an "internal error" with status 101.
pub fn main_entry() -> ExitCode {
    let cli = Cli::parse();
    files::install_signal_cleanup();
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
        if bgfdi_sim::table::decoding_parquet() {
            // The parquet crate on a damaged file: `read_parquet` catches it and reports
            // the file as damaged.
            return;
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

/// `--allow-large`, set once per process by [`run`].
static ALLOW_LARGE: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

pub(crate) fn allow_large() -> bool {
    ALLOW_LARGE.load(std::sync::atomic::Ordering::Relaxed)
}

fn run(cli: Cli) -> ExitCode {
    ALLOW_LARGE.store(cli.allow_large, std::sync::atomic::Ordering::Relaxed);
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
        Command::Dbg {
            model,
            format,
            extended,
        } => diagnose::dbg(&model, format == Format::Json, extended),
        Command::Fsm {
            model,
            format,
            thresholds,
            extended,
        } => diagnose::fsm(&model, format, thresholds.as_deref(), extended),
        Command::Identify {
            model,
            measurements,
            thresholds,
            parameters,
            fault,
            onset,
            format,
            residual,
        } => identify::run(identify::IdentifyArgs {
            model: &model,
            measurements: &measurements,
            thresholds: thresholds.as_deref(),
            parameters: &parameters,
            fault: fault.as_deref(),
            onset,
            json: format == Format::Json,
            residual: &residual,
        }),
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
                cal.runs = Some(r);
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
            &fault,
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
        Command::Sensors {
            model,
            candidates,
            goal,
            dbg_residuals,
            format,
        } => diagnose::sensors(
            &model,
            &candidates,
            goal,
            !dbg_residuals,
            format == Format::Json,
        ),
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
            linear_algebra,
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
            linear_algebra,
            out,
            plot,
            force,
        }),
    };
    match result {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(if e.downcast_ref::<UsageError>().is_some() {
                EXIT_USAGE
            } else {
                EXIT_BAD_INPUT
            })
        }
    }
}

/// Exit status of a command refused for its input (a model, a record, a thresholds file, a
/// file that exists) or failed on it (a simulation, a calibration).
pub const EXIT_BAD_INPUT: u8 = 1;
/// Exit status of a command line that cannot run as given: an unknown option or a bad
/// option value (clap's own usage errors exit with 2 too).
pub const EXIT_USAGE: u8 = 2;

/// A command line that cannot run as given: a bad option value, options that conflict.
/// Exits with [`EXIT_USAGE`].
#[derive(Debug)]
pub struct UsageError(pub String);

impl std::fmt::Display for UsageError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for UsageError {}

/// Refuse a command line ([`UsageError`]).
macro_rules! usage {
    ($($arg:tt)*) => {
        return Err(anyhow::Error::new($crate::UsageError(format!($($arg)*))))
    };
}
pub(crate) use usage;

/// Budget of sampled data one command holds in memory (samples × columns × 8 bytes, over
/// the runs it keeps at once), unless `--allow-large`: 1.5 GiB, so that a typo in `--rate`
/// or `--t-end` is refused up front instead of filling memory and disk.
pub const MAX_SAMPLED_BYTES: f64 = 1.5 * (1u64 << 30) as f64;

/// Numbers per sample a simulation keeps: `t`, each sensor measured and true, each state.
pub(crate) fn sample_columns(m: &bgfdi_model::Model) -> usize {
    1 + 2 * m.sensors.len() + m.elements.iter().filter(|e| e.kind.is_storage()).count()
}

/// Refuse to write a table with a non-finite cell: output is always finite, and a NaN or
/// infinity is an error naming the row (by its time) and the column.
pub(crate) fn check_finite_table<'a>(
    what: &str,
    t: &[f64],
    cols: impl IntoIterator<Item = (&'a str, &'a [f64])>,
) -> anyhow::Result<()> {
    for (name, col) in cols {
        if let Some(i) = col.iter().position(|v| !v.is_finite()) {
            anyhow::bail!(
                "{what}: column `{name}` is {} at t = {} s (sample {i}); no file was written\n  hint: a value beyond the range of f64 (an absurd --noise level, a diverging model), or a law outside its domain",
                col[i],
                t.get(i).copied().unwrap_or(f64::NAN)
            );
        }
    }
    Ok(())
}

/// Refuse, before any work, runs that would hold more sampled data than
/// [`MAX_SAMPLED_BYTES`] (`runs` held at once, each `t_end × rate + 1` samples of `columns`
/// numbers; `factor` for the output text, e.g. 3 for a CSV built in memory).
pub(crate) fn check_run_size(
    what: &str,
    runs: usize,
    t_end: f64,
    rate: f64,
    columns: usize,
    factor: f64,
    allow_large: bool,
) -> anyhow::Result<()> {
    if !(t_end.is_finite() && t_end > 0.0) {
        usage!("--t-end must be a positive time in seconds, got {t_end}");
    }
    if !(rate.is_finite() && rate > 0.0) {
        usage!("--rate must be a positive sample rate in Hz, got {rate}");
    }
    let samples = t_end * rate + 1.0;
    let bytes = runs as f64 * samples * columns as f64 * 8.0 * factor;
    if bytes > MAX_SAMPLED_BYTES && !allow_large {
        usage!(
            "{what} would hold {runs} run(s) of {samples:.3e} samples ({t_end} s at {rate} Hz) x {columns} columns, about {:.1} GB in memory, more than the {:.1} GB allowed by default\n  hint: lower --rate or --t-end (or --runs), or pass --allow-large if the machine has the memory",
            bytes / 1e9,
            MAX_SAMPLED_BYTES / 1e9
        );
    }
    Ok(())
}

/// A spinner with `msg` on stderr while long work runs, only when stderr is a terminal.
pub fn spinner(msg: &str) -> Option<indicatif::ProgressBar> {
    use std::io::IsTerminal;
    if !std::io::stderr().is_terminal() {
        return None;
    }
    let pb = indicatif::ProgressBar::new_spinner();
    pb.set_message(msg.to_string());
    pb.enable_steady_tick(std::time::Duration::from_millis(120));
    Some(pb)
}
