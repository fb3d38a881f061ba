//! Simulation of bond graphs: the compiled equations of `bgfdi-equations`, integrated with a
//! stiff, error-controlled solver, with fault injection and measured (noisy, faulty) sensors.
//!
//! The principal function is [`simulate`], configured by [`SimOptions`], returning a
//! [`SimResult`] sampled at a fixed rate by dense output.
//!
//! * **Solver**: diffsol's variable-order BDF by default, rtol 1e-8, atol 1e-12 (ESDIRK34 and TR-BDF2 selectable), with the
//!   compiled sparse Jacobian supplying the Jacobian-vector products the implicit methods
//!   need. See `docs/numerics.md` for the choice.
//! * **Events**: integration restarts at every known discontinuity in time (signal steps,
//!   ramp starts, table points, the fault time), and at every zero crossing of a switching
//!   function of a nonsmooth law (arguments of comparisons, `abs`, `sign`, `min`, `max`,
//!   `sat`, `deadzone`), located by the solver's root finding.
//! * **Faults**: at `t_f`, parameter changes take effect, replaced laws switch the
//!   equations (same states), sensor faults (bias, gain, drift, stuck, noise) apply to the
//!   measured signals.
//! * **Noise**: white Gaussian, from a ChaCha8 stream seeded with `seed` (stable across runs
//!   and platforms). A sensor that declares its noise (`Df i on j noise 0.04 [A]`) has that
//!   standard deviation; the others `noise × RMS`, the RMS of the sensor's fault-free,
//!   noise-free signal over the run ([`noise_sigmas`]). A level that cannot be formed (a
//!   sensor reading 0 all along) is an error naming the sensor, never a silent 0.
//!
//! ```
//! use bgfdi_sim::{simulate, SimOptions};
//! let src = "param R = 1\nparam C = 1\nsignal on = step(0)\nSe U = on\nR r = R\nC c = C state q\n1 j\nU -> j\nj -> r, c\nDf i on j\n";
//! let model = bgfdi_model::parse_model("rc.bg", src).unwrap();
//! let run = simulate(&model, &SimOptions { t_end: 1.0, rate: 100.0, ..Default::default() }).unwrap();
//! let q = run.column("q").unwrap();
//! // q(t) = C U (1 - exp(-t / (R C)))
//! assert!((q[100] - (1.0 - (-1.0f64).exp())).abs() < 1e-5);
//! ```

mod integrate;
mod measure;
pub mod sensitivity;
mod sparse_ode;
pub mod table;

pub use integrate::{Method, SPARSE_FROM_STATES};

use bgfdi_equations::{derive_equations, Compiled, EquationError, Equations};
use bgfdi_model::{Fault, FaultChange, Model, ParamId, SignalKind};

/// Default relative tolerance (with [`DEFAULT_ATOL`] and BDF: at most 4.7e-6 relative
/// error on the EMA's states against the exact solution; docs/numerics.md).
pub const DEFAULT_RTOL: f64 = 1e-8;
/// Default absolute tolerance, for every state.
pub const DEFAULT_ATOL: f64 = 1e-12;

/// Options of a simulation.
#[derive(Clone, Debug)]
pub struct SimOptions {
    /// End time in seconds (the run starts at 0).
    pub t_end: f64,
    /// Output sample rate in Hz (samples at `k / rate`, `k = 0 ..= t_end * rate`).
    pub rate: f64,
    /// Fault mode to inject (by name), or none.
    pub fault: Option<String>,
    /// Sensor noise of the sensors that declare none (`Df i on j noise 0.04`): standard
    /// deviation as a fraction of the RMS of the sensor's fault-free, noise-free signal over
    /// the run (0 for none). Declared noise always applies.
    pub noise: f64,
    /// Noise standard deviations per sensor, absolute, given instead of being resolved
    /// from `noise` and the declarations (a campaign resolves them once; see
    /// [`noise_sigmas`]).
    pub noise_sigma: Option<Vec<f64>>,
    /// Seed of the noise stream.
    pub seed: u64,
    pub method: Method,
    pub rtol: f64,
    pub atol: f64,
    /// Largest number of internal steps per segment between events.
    pub max_steps: usize,
    /// Dense or sparse Jacobians and LU (by default chosen by the number of states).
    pub linear_algebra: LinearAlgebra,
}

/// How the implicit methods store the Jacobian and solve their Newton systems.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum LinearAlgebra {
    /// Dense below [`SPARSE_FROM_STATES`] states, sparse from there.
    #[default]
    Auto,
    /// A dense Jacobian and nalgebra's LU: `O(n^3)` per factorization.
    Dense,
    /// A sparse Jacobian (the compiled pattern, evaluated by colour groups) and faer's
    /// sparse LU: per step about linear in the states on a banded system.
    Sparse,
}

impl LinearAlgebra {
    /// Whether a system of `n` states is solved with sparse matrices.
    pub fn sparse_for(self, n: usize) -> bool {
        match self {
            LinearAlgebra::Auto => n >= SPARSE_FROM_STATES,
            LinearAlgebra::Dense => false,
            LinearAlgebra::Sparse => true,
        }
    }
}

impl Default for SimOptions {
    fn default() -> Self {
        SimOptions {
            t_end: 2.0,
            rate: 10_000.0,
            fault: None,
            noise: 0.0,
            noise_sigma: None,
            seed: 0,
            method: Method::Bdf,
            rtol: DEFAULT_RTOL,
            atol: DEFAULT_ATOL,
            max_steps: 10_000_000,
            linear_algebra: LinearAlgebra::Auto,
        }
    }
}

/// Counters of a run.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct SimStats {
    pub steps: usize,
    pub segments: usize,
    /// Zero crossings of switching functions located (nonsmooth laws).
    pub switches: usize,
    pub error_test_failures: usize,
    /// Jacobian evaluations whose non-finite entries (a law with an infinite slope, such
    /// as `sqrt` at 0) were left out of the iteration matrix (set to 0).
    pub jacobian_regularized: usize,
}

/// A sampled simulation: sensors (as measured) then states, at fixed times.
#[derive(Clone, Debug)]
pub struct SimResult {
    pub t: Vec<f64>,
    pub sensor_names: Vec<String>,
    /// Measured sensor signals, `sensors[k][i]` at `t[i]`.
    pub sensors: Vec<Vec<f64>>,
    /// True (noise-free, fault-free) sensor signals.
    pub sensors_true: Vec<Vec<f64>>,
    pub state_names: Vec<String>,
    pub states: Vec<Vec<f64>>,
    /// Noise standard deviation used per sensor (absolute).
    pub noise_sigma: Vec<f64>,
    /// Fault time, if a fault was injected.
    pub fault_time: Option<f64>,
    pub stats: SimStats,
}

impl SimResult {
    /// A column by name: a sensor (measured) or a state.
    pub fn column(&self, name: &str) -> Option<&[f64]> {
        if let Some(k) = self.sensor_names.iter().position(|n| n == name) {
            return Some(&self.sensors[k]);
        }
        self.state_names
            .iter()
            .position(|n| n == name)
            .map(|k| self.states[k].as_slice())
    }

    /// Write the run as CSV: header `t,<sensors>,<states>`, one row per sample, numbers in
    /// shortest round-trip form, streamed row by row ([`table::write_csv`]).
    pub fn write_csv(&self, w: &mut dyn std::io::Write) -> std::io::Result<()> {
        let (names, cols) = self.table();
        table::write_csv(w, &names, &self.t, &cols)
    }

    /// Write the run as Parquet, with the columns of [`SimResult::write_csv`]
    /// ([`table::write_parquet`]).
    pub fn write_parquet(&self, w: &mut (dyn std::io::Write + Send)) -> std::io::Result<()> {
        let (names, cols) = self.table();
        table::write_parquet(w, &names, &self.t, &cols)
    }

    /// Write the run in the format the file name `path` asks for (Parquet for
    /// `.parquet`, CSV otherwise; [`table::write_for_path`]).
    pub fn write_for_path(
        &self,
        path: &std::path::Path,
        w: &mut (dyn std::io::Write + Send),
    ) -> std::io::Result<()> {
        let (names, cols) = self.table();
        table::write_for_path(path, w, &names, &self.t, &cols)
    }

    /// The column names and columns after `t`: sensors (measured), then states.
    fn table(&self) -> (Vec<&str>, Vec<&[f64]>) {
        let names = self
            .sensor_names
            .iter()
            .chain(&self.state_names)
            .map(String::as_str)
            .collect();
        let cols = self
            .sensors
            .iter()
            .chain(&self.states)
            .map(Vec::as_slice)
            .collect();
        (names, cols)
    }
}

/// Why a simulation failed.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error(transparent)]
    Equations(#[from] EquationError),
    #[error("unknown fault mode `{name}`; the model's fault modes are: {known}")]
    UnknownFault { name: String, known: String },
    #[error("bad options: {0}")]
    Options(String),
    #[error("cannot set the sensor noise: {0}")]
    Noise(String),
    #[error("signal `{0}` reads a CSV file: load its data first (not supported by this version)")]
    CsvSignal(String),
    #[error("the solver failed at t = {time:.9} s: {message}\n  state: {state}\n  hint: {hint}")]
    Solver {
        time: f64,
        message: String,
        state: String,
        hint: String,
    },
    /// The sink of a streamed run refused a sample or could not write it.
    #[error("{0}")]
    Sink(SinkError),
    #[error("{what} at t = {time:.9} s\n  state: {state}\n  hint: {hint}")]
    NonFinite {
        time: f64,
        what: &'static str,
        state: String,
        hint: String,
    },
}

/// Reported with `miette`, a failure of the equations renders its problems located in
/// the model's file; the others carry their time, state and hint in the message.
impl miette::Diagnostic for SimError {
    fn code<'a>(&'a self) -> Option<Box<dyn std::fmt::Display + 'a>> {
        let code = match self {
            SimError::Equations(_) => "bgfdi::equations",
            SimError::UnknownFault { .. } => "bgfdi::unknown-fault",
            SimError::Options(_) => "bgfdi::sim::options",
            SimError::Noise(_) => "bgfdi::sim::noise",
            SimError::CsvSignal(_) => "bgfdi::sim::csv-signal",
            SimError::Solver { .. } => "bgfdi::sim::solver",
            SimError::Sink(_) => "bgfdi::sim::sink",
            SimError::NonFinite { .. } => "bgfdi::sim::non-finite",
        };
        Some(Box::new(code))
    }
    fn related<'a>(&'a self) -> Option<Box<dyn Iterator<Item = &'a dyn miette::Diagnostic> + 'a>> {
        match self {
            SimError::Equations(e) => miette::Diagnostic::related(e),
            _ => None,
        }
    }
}

/// One prepared system: compiled equations, the parameter values in force, and the
/// switching functions of its nonsmooth laws.
#[derive(Clone)]
pub(crate) struct Phase {
    pub sys: Compiled,
    pub theta: Vec<f64>,
    pub switching: Option<integrate::Switching>,
}

impl Phase {
    fn new(sys: Compiled, theta: Vec<f64>) -> Phase {
        let switching = integrate::switching(&sys);
        Phase {
            sys,
            theta,
            switching,
        }
    }
}

/// Compiled nominal and faulty systems of one model and fault mode: what every run of a
/// [`Simulator`] shares.
#[derive(Clone)]
pub(crate) struct Prepared {
    pub eqs: Equations,
    pub nominal: Phase,
    pub faulty: Option<(f64, Phase, Fault)>,
    pub signals: Vec<SignalKind>,
    /// Known discontinuities of the inputs (not merged: that depends on the run's length;
    /// the fault time is added by a run that injects the fault).
    pub events: Vec<f64>,
}

/// Refuse options no run can use (each message names the option's field).
fn check_options(opts: &SimOptions) -> Result<(), SimError> {
    if !(opts.t_end.is_finite() && opts.t_end > 0.0) {
        return Err(SimError::Options(format!(
            "the end time t_end must be a positive time, got {}",
            opts.t_end
        )));
    }
    if !(opts.rate.is_finite() && opts.rate > 0.0) {
        return Err(SimError::Options(format!(
            "the sample rate must be positive, got {}",
            opts.rate
        )));
    }
    if opts.t_end * opts.rate > 1e9 {
        return Err(SimError::Options(format!(
            "{} samples requested ({} s at {} Hz): more than a billion",
            opts.t_end * opts.rate,
            opts.t_end,
            opts.rate
        )));
    }
    if !(opts.rtol > 0.0 && opts.rtol < 1.0 && opts.atol > 0.0 && opts.atol.is_finite()) {
        return Err(SimError::Options(format!(
            "tolerances must be positive (rtol < 1), got rtol {} atol {}",
            opts.rtol, opts.atol
        )));
    }
    if !(opts.noise >= 0.0 && opts.noise.is_finite()) {
        return Err(SimError::Options(format!(
            "the relative noise level must be a fraction >= 0, got {}",
            opts.noise
        )));
    }
    Ok(())
}

impl Prepared {
    /// Derive and compile the equations of `model`, nominal and (when `fault` names one of
    /// its fault modes) faulty.
    fn new(model: &Model, fault: Option<&str>) -> Result<Prepared, SimError> {
        for s in &model.signals {
            if matches!(s.kind, SignalKind::Csv { .. }) {
                return Err(SimError::CsvSignal(s.name.clone()));
            }
        }
        let eqs = derive_equations(model)?;
        Prepared::from_equations(model, eqs, fault)
    }

    fn from_equations(
        model: &Model,
        eqs: Equations,
        fault: Option<&str>,
    ) -> Result<Prepared, SimError> {
        let nominal = Phase::new(eqs.compile(), model.nominal_values());
        let faulty = match fault {
            None => None,
            Some(name) => {
                let Some(f) = model.fault(name) else {
                    let known: Vec<&str> = model.faults.iter().map(|f| f.name.as_str()).collect();
                    return Err(SimError::UnknownFault {
                        name: name.to_string(),
                        known: if known.is_empty() {
                            "none".into()
                        } else {
                            known.join(", ")
                        },
                    });
                };
                let fm = model.with_fault_laws(f);
                let feqs = derive_equations(&fm)?;
                let mut theta = model.nominal_values();
                model.apply_fault_params(f, &mut theta);
                Some((f.time, Phase::new(feqs.compile(), theta), f.clone()))
            }
        };
        let events: Vec<f64> = model
            .signals
            .iter()
            .flat_map(|s| s.kind.event_times())
            .collect();
        Ok(Prepared {
            eqs,
            nominal,
            faulty,
            signals: model.signals.iter().map(|s| s.kind.clone()).collect(),
            events,
        })
    }
}

/// Events closer together than this fraction of the run length are one event (the
/// integration restarts once, at the last of them), and events this close to the start or
/// the end of the run are none: a segment between two events one floating-point step
/// apart (`step(0.1 * 3)` and a fault `at 0.3`) is shorter than the solver can step.
/// See docs/numerics.md.
pub const EVENT_MERGE_TOL: f64 = 1e-9;

/// The restart times of a run of `t_end` seconds: `times` sorted, those within
/// [`EVENT_MERGE_TOL`]` × t_end` of the first of a cluster merged into the cluster's last,
/// and none within that of 0 or `t_end`.
pub fn merge_events(mut times: Vec<f64>, t_end: f64) -> Vec<f64> {
    let tol = EVENT_MERGE_TOL * t_end.abs();
    times.retain(|t| t.is_finite() && *t > tol && *t < t_end - tol);
    times.sort_by(|a, b| a.total_cmp(b));
    let mut out: Vec<f64> = Vec::with_capacity(times.len());
    let mut first = f64::NEG_INFINITY;
    for t in times {
        match out.last_mut() {
            Some(last) if t - first <= tol => *last = t,
            _ => {
                first = t;
                out.push(t);
            }
        }
    }
    out
}

/// RMS of each column.
fn rms_of(cols: &[Vec<f64>]) -> Vec<f64> {
    cols.iter()
        .map(|c| (c.iter().map(|v| v * v).sum::<f64>() / c.len().max(1) as f64).sqrt())
        .collect()
}

/// Per-sensor noise: the declared standard deviation, else `noise ×` the sensor's RMS
/// (`rms`, empty when `noise` is 0). A relative level that cannot be formed — a sensor
/// whose fault-free signal is 0 over the run, or not finite — is an error naming it.
fn declared_sigmas(model: &Model, noise: f64, rms: &[f64]) -> Result<Vec<f64>, SimError> {
    model
        .sensors
        .iter()
        .enumerate()
        .map(|(k, s)| match s.noise {
            Some(v) => Ok(v),
            None if noise == 0.0 => Ok(0.0),
            None => {
                let r = rms.get(k).copied().unwrap_or(f64::NAN);
                if r > 0.0 && r.is_finite() {
                    Ok(noise * r)
                } else {
                    Err(SimError::Noise(format!(
                        "sensor `{}` reads {} over the fault-free run (RMS {r:e}), so a noise level relative to its signal is {}: declare its noise in the model (`{} {} on ... noise SIGMA`), or use a relative noise level of 0",
                        s.name,
                        if r == 0.0 { "exactly 0" } else { "a non-finite value" },
                        if r == 0.0 { "0" } else { "undefined" },
                        match s.kind { bgfdi_model::SensorKind::De => "De", bgfdi_model::SensorKind::Df => "Df" },
                        s.name
                    )))
                }
            }
        })
        .collect()
}

/// The noise standard deviation of each sensor for relative level `noise`: the declared
/// value where the model gives one (`Df i on j noise 0.04`), else `noise ×` the RMS of the
/// sensor's signal over a fault-free, noise-free run of `t_end` seconds at `rate` (the
/// whole run, inputs as they come: not a steady state, not the inputs frozen at `t_end`).
/// An error names the sensor whose level cannot be formed.
pub fn noise_sigmas(
    model: &Model,
    noise: f64,
    t_end: f64,
    rate: f64,
) -> Result<Vec<f64>, SimError> {
    if noise == 0.0 || model.sensors.iter().all(|s| s.noise.is_some()) {
        return declared_sigmas(model, noise, &[]);
    }
    Simulator::new(model, None)?.noise_sigmas(noise, t_end, rate)
}

/// The options of the fault-free, noise-free run that sets relative noise levels: the
/// default method and tolerances, whatever the run it serves uses.
fn reference_options(n_sensors: usize, t_end: f64, rate: f64) -> SimOptions {
    SimOptions {
        t_end,
        rate,
        noise: 0.0,
        noise_sigma: Some(vec![0.0; n_sensors]),
        ..Default::default()
    }
}

/// A model and fault mode ready to run: equations derived and compiled once, run as often
/// as needed (seeds, noise levels, lengths, methods). This is the stage a campaign or a
/// calibration holds; [`simulate`] builds one and runs it once.
///
/// A model whose laws read sensors (a controller) reads the *measured* signals: a run with
/// noise or a sensor fault rewrites those reads into sample-and-hold signals of that run's
/// noise, so its equations are derived again for each such run (see [`simulate`]).
///
/// ```
/// use bgfdi_sim::{SimOptions, Simulator};
/// let src = "param R = 1\nparam C = 1\nsignal on = step(0)\nSe U = on\nR r = R\nC c = C state q\n1 j\nU -> j\nj -> r, c\nDf i on j\n";
/// let model = bgfdi_model::parse_model("rc.bg", src).unwrap();
/// let sim = Simulator::new(&model, None).unwrap();
/// let opts = SimOptions { t_end: 1.0, rate: 100.0, noise: 0.01, ..Default::default() };
/// let a = sim.run(&SimOptions { seed: 1, ..opts.clone() }).unwrap();
/// let b = sim.run(&SimOptions { seed: 2, ..opts }).unwrap();
/// assert_eq!(a.states, b.states); // the same trajectory,
/// assert_ne!(a.sensors, b.sensors); // measured with other noise
/// ```
#[derive(Clone)]
pub struct Simulator {
    model: Model,
    fault: Option<String>,
    feedback: Vec<usize>,
    prepared: Prepared,
}

impl Simulator {
    /// Derive and compile the equations of `model`, nominal and, when `fault` names one of
    /// its fault modes, faulty.
    pub fn new(model: &Model, fault: Option<&str>) -> Result<Simulator, SimError> {
        Ok(Simulator {
            model: model.clone(),
            fault: fault.map(str::to_string),
            feedback: feedback_sensors(model),
            prepared: Prepared::new(model, fault)?,
        })
    }

    /// [`Simulator::new`] from equations already derived from `model` (by
    /// `bgfdi_equations::derive_equations`), so that they are not derived again.
    pub fn from_equations(
        model: &Model,
        equations: Equations,
        fault: Option<&str>,
    ) -> Result<Simulator, SimError> {
        for s in &model.signals {
            if matches!(s.kind, SignalKind::Csv { .. }) {
                return Err(SimError::CsvSignal(s.name.clone()));
            }
        }
        Ok(Simulator {
            model: model.clone(),
            fault: fault.map(str::to_string),
            feedback: feedback_sensors(model),
            prepared: Prepared::from_equations(model, equations, fault)?,
        })
    }

    /// Give this simulator's fault the onset `time` and its parameters the values
    /// `values` (the same compiled equations, so nothing is derived again): for fits that
    /// vary them (`bgfdi identify`). Refused for a simulator without a fault, and for a
    /// parameter the fault does not set (its equations may not read it as a value).
    pub fn retune(&mut self, time: f64, values: &[(ParamId, f64)]) -> Result<(), SimError> {
        let Some((t, phase, fault)) = self.prepared.faulty.as_mut() else {
            return Err(SimError::Options(
                "retune: this simulator injects no fault".into(),
            ));
        };
        if !(time.is_finite() && time >= 0.0) {
            return Err(SimError::Options(format!(
                "retune: the fault time must be >= 0, got {time}"
            )));
        }
        for &(param, value) in values {
            let set = fault.changes.iter_mut().find_map(|c| match c {
                FaultChange::SetParam { param: p, value: v } if *p == param => Some(v),
                _ => None,
            });
            let Some(v) = set else {
                return Err(SimError::Options(format!(
                    "retune: the fault does not set parameter {}",
                    self.model.params[param].name
                )));
            };
            *v = value;
            phase.theta[param.index()] = value;
        }
        *t = time;
        fault.time = time;
        Ok(())
    }

    /// The model this simulator runs.
    pub fn model(&self) -> &Model {
        &self.model
    }

    /// The fault mode it injects, if any.
    pub fn fault(&self) -> Option<&str> {
        self.fault.as_deref()
    }

    /// The nominal equations.
    pub fn equations(&self) -> &Equations {
        &self.prepared.eqs
    }

    /// Run from the initial state to `opts.t_end`. `opts.fault` must be this simulator's
    /// fault mode (a run never silently injects another one).
    pub fn run(&self, opts: &SimOptions) -> Result<SimResult, SimError> {
        self.run_with_progress(opts, &mut |_| {})
    }

    /// [`Simulator::run`], calling `progress(t)` after every internal step.
    pub fn run_with_progress(
        &self,
        opts: &SimOptions,
        progress: &mut dyn FnMut(f64),
    ) -> Result<SimResult, SimError> {
        self.check_fault(opts)?;
        check_options(opts)?;
        if self.feedback.is_empty() {
            return run_prepared(&self.model, &self.prepared, true, opts, progress, None);
        }
        closed_loop(self, opts, progress)
    }

    /// A run must inject this simulator's fault mode, never silently another one.
    fn check_fault(&self, opts: &SimOptions) -> Result<(), SimError> {
        if opts.fault.as_deref() != self.fault.as_deref() {
            return Err(SimError::Options(format!(
                "this simulator was built for {}, the run asks for {}: build a simulator for that fault mode",
                fault_text(self.fault.as_deref()),
                fault_text(opts.fault.as_deref())
            )));
        }
        Ok(())
    }

    /// The noise standard deviation of each sensor for relative level `noise` over a run
    /// of `t_end` seconds at `rate` (see [`noise_sigmas`]), from this simulator's nominal
    /// equations.
    pub fn noise_sigmas(&self, noise: f64, t_end: f64, rate: f64) -> Result<Vec<f64>, SimError> {
        let model = &self.model;
        if noise == 0.0 || model.sensors.iter().all(|s| s.noise.is_some()) {
            return declared_sigmas(model, noise, &[]);
        }
        declared_sigmas(
            model,
            noise,
            &reference_rms(model, &self.prepared, t_end, rate)?,
        )
    }
}

fn fault_text(f: Option<&str>) -> String {
    match f {
        Some(f) => format!("fault mode `{f}`"),
        None => "no fault".into(),
    }
}

/// Simulate `model` from its initial state (every state at its `init` value) to
/// `opts.t_end`. See the crate documentation.
pub fn simulate(model: &Model, opts: &SimOptions) -> Result<SimResult, SimError> {
    simulate_with_progress(model, opts, &mut |_| {})
}

/// [`simulate`], calling `progress(t)` after every internal step (for progress bars).
pub fn simulate_with_progress(
    model: &Model,
    opts: &SimOptions,
    progress: &mut dyn FnMut(f64),
) -> Result<SimResult, SimError> {
    check_options(opts)?;
    Simulator::new(model, opts.fault.as_deref())?.run_with_progress(opts, progress)
}

/// The sensors a law or modulus reads (feedback, in the nominal model or a fault's
/// replacement law).
pub fn feedback_sensors(model: &Model) -> Vec<usize> {
    let mut exprs: Vec<bgfdi_expr::Id> = Vec::new();
    for e in &model.elements {
        exprs.extend(e.law.as_ref().map(|l| l.expr));
        exprs.extend(e.modulus);
    }
    for f in &model.faults {
        for c in &f.changes {
            if let bgfdi_model::FaultChange::ReplaceLaw { law, .. } = c {
                exprs.push(law.expr);
            }
        }
    }
    let mut out: Vec<usize> = exprs
        .iter()
        .flat_map(|&e| model.pool.vars(e))
        .filter_map(|v| match model.syms.get(v as usize) {
            Some(bgfdi_model::Sym::Sensor(k)) => Some(k.index()),
            _ => None,
        })
        .collect();
    out.sort_unstable();
    out.dedup();
    out
}

/// A model whose laws read sensors (a controller): they read the **measured** signal —
/// noise and sensor faults included — sampled at the output rate and held in between (a
/// digital controller sampling with the record). Each read `y_k` becomes
/// `gain_k(t) · y_k + offset_k(t)` with two sample-and-hold signals carrying the sensor
/// faults' affine map and the noise of the same stream the record gets; the record's
/// measured column is exactly what the law read at each sample.
fn closed_loop(
    sim: &Simulator,
    opts: &SimOptions,
    progress: &mut dyn FnMut(f64),
) -> Result<SimResult, SimError> {
    let model = &sim.model;
    let fb = &sim.feedback;
    let sigma = match &opts.noise_sigma {
        Some(s) => s.clone(),
        None => sim.noise_sigmas(opts.noise, opts.t_end, opts.rate)?,
    };
    let fault = sim.prepared.faulty.as_ref().map(|(_, _, f)| f.clone());
    let n_samples = (opts.t_end * opts.rate).round() as usize + 1;
    let times: Vec<f64> = (0..n_samples).map(|k| k as f64 / opts.rate).collect();
    let noise = measure::noise_matrix(&times, &sigma, fault.as_ref(), opts.seed);
    let sensor_faulted = fault.as_ref().is_some_and(|f| {
        f.changes.iter().any(
            |c| matches!(c, bgfdi_model::FaultChange::Sensor { sensor, .. } if fb.contains(&sensor.index())),
        )
    });
    let open = SimOptions {
        noise_sigma: Some(sigma.clone()),
        ..opts.clone()
    };
    if noise.is_none() && !sensor_faulted {
        // Measured = true for what the laws read: nothing to sample.
        return run_prepared(model, &sim.prepared, true, &open, progress, None);
    }
    let mut m = model.clone();
    let mut replace: Vec<(u32, bgfdi_expr::Id)> = Vec::new();
    for &k in fb {
        let mut gain = Vec::with_capacity(n_samples);
        let mut offset = Vec::with_capacity(n_samples);
        for (i, &t) in times.iter().enumerate() {
            let (g, o) = measure::fault_map(fault.as_ref(), k, t).map_err(|why| {
                SimError::Options(format!(
                    "sensor `{}` is read by a law (feedback), which reads its measured signal; {why} is not supported there: give the stuck value (`sensor {} stuck VALUE`)",
                    model.sensors[k].name, model.sensors[k].name
                ))
            })?;
            gain.push((t, g));
            offset.push((t, o + noise.as_ref().map_or(0.0, |n| n[k][i])));
        }
        let signal = |name: String, pts: Vec<(f64, f64)>, m: &mut Model| -> bgfdi_expr::Id {
            let j = m.signals.len();
            m.signals.push(bgfdi_model::Signal {
                name,
                kind: SignalKind::Held(pts),
                span: 0..0,
            });
            let v = m.syms.len() as u32;
            m.syms
                .push(bgfdi_model::Sym::Signal(bgfdi_model::SignalId(j)));
            m.pool.var(v)
        };
        let name = &model.sensors[k].name;
        let g = signal(format!("{name}#gain"), gain, &mut m);
        let o = signal(format!("{name}#offset"), offset, &mut m);
        let sv = model
            .syms
            .iter()
            .position(|s| *s == bgfdi_model::Sym::Sensor(bgfdi_model::SensorId(k)))
            .expect("a feedback sensor has a symbol") as u32;
        let y = m.pool.var(sv);
        let gy = m.pool.mul(g, y);
        replace.push((sv, m.pool.add(gy, o)));
    }
    let subst = |p: &mut bgfdi_expr::Pool, e: bgfdi_expr::Id| {
        p.substitute(&[e], |v| replace.iter().find(|r| r.0 == v).map(|r| r.1))[0]
    };
    for e in &mut m.elements {
        if let Some(l) = &mut e.law {
            l.expr = subst(&mut m.pool, l.expr);
        }
        if let Some(md) = e.modulus {
            e.modulus = Some(subst(&mut m.pool, md));
        }
    }
    for f in &mut m.faults {
        for c in &mut f.changes {
            if let bgfdi_model::FaultChange::ReplaceLaw { law, .. } = c {
                law.expr = subst(&mut m.pool, law.expr);
            }
        }
    }
    let prep = Prepared::new(&m, opts.fault.as_deref())?;
    run_prepared(&m, &prep, true, &open, progress, noise.as_deref())
}

/// The noise levels `opts` give up front: `noise_sigma` (checked), or the declared levels
/// when no relative level needs a fault-free signal; `None` when one does.
fn sigma_given(model: &Model, opts: &SimOptions) -> Result<Option<Vec<f64>>, SimError> {
    if let Some(s) = &opts.noise_sigma {
        if s.len() != model.sensors.len() || s.iter().any(|v| !(v.is_finite() && *v >= 0.0)) {
            return Err(SimError::Options(format!(
                "noise_sigma must give a finite standard deviation >= 0 for each of the {} sensors, got {s:?}",
                model.sensors.len()
            )));
        }
        return Ok(Some(s.clone()));
    }
    let needs_rms = opts.noise > 0.0 && model.sensors.iter().any(|s| s.noise.is_none());
    if needs_rms {
        Ok(None)
    } else {
        declared_sigmas(model, 0.0, &[]).map(Some)
    }
}

/// The sample times and the merged restart times of a run.
fn grid(
    prep: &Prepared,
    faulty: Option<&(f64, Phase, Fault)>,
    opts: &SimOptions,
) -> (SampleGrid, Vec<f64>) {
    let times = SampleGrid {
        len: (opts.t_end * opts.rate).round() as usize + 1,
        rate: opts.rate,
    };
    let mut events = prep.events.clone();
    events.extend(faulty.map(|f| f.0));
    (times, merge_events(events, opts.t_end))
}

/// The sample times of a run, `k / rate` for `k` in `0..len`, computed when asked for:
/// a streamed run holds no per-sample array, so its memory is constant in its length.
#[derive(Clone, Copy, Debug)]
pub(crate) struct SampleGrid {
    len: usize,
    rate: f64,
}

impl SampleGrid {
    /// The number of samples.
    pub(crate) fn len(&self) -> usize {
        self.len
    }

    /// The time of sample `k` (the same value, bit for bit, for every caller).
    pub(crate) fn at(&self, k: usize) -> f64 {
        k as f64 / self.rate
    }
}

/// A sensor output that is not a number is an error naming the sensor, the time and the
/// state, never a silent NaN in the record.
fn check_outputs(prep: &Prepared, t: f64, y: &[f64], x: &[f64]) -> Result<(), SimError> {
    let Some(k) = y.iter().position(|v| !v.is_finite()) else {
        return Ok(());
    };
    let state = prep
        .eqs
        .states
        .iter()
        .zip(x)
        .map(|(s, v)| format!("{} = {v:.6e}", s.name))
        .collect::<Vec<_>>()
        .join(", ");
    Err(SimError::NonFinite {
        time: t,
        what: if y[k].is_nan() { "a sensor output became NaN" } else { "a sensor output became infinite" },
        state,
        hint: format!(
            "sensor `{}` reads {}: a law outside its domain (sqrt or log of a negative number, a division by zero) at this state",
            prep.eqs.outputs[k].name, y[k]
        ),
    })
}

/// Receives `(index, t, true outputs, states)` of each sample of a run.
type IndexedSampleSink<'a> = dyn FnMut(usize, f64, &[f64], &[f64]) -> Result<(), SimError> + 'a;

/// Integrate `prep` (with `faulty`, if given) from the initial state over the run's sample
/// grid, checking each sample's outputs ([`check_outputs`]) before handing it to `out` as
/// `(index, t, true outputs, states)`. The one driver of kept runs, streamed runs and the
/// reference run of relative noise levels. Returns the sample count and the counters.
fn drive_samples(
    prep: &Prepared,
    faulty: Option<&(f64, Phase, Fault)>,
    opts: &SimOptions,
    progress: &mut dyn FnMut(f64),
    out: &mut IndexedSampleSink,
) -> Result<(usize, SimStats), SimError> {
    let (times, events) = grid(prep, faulty, opts);
    let x0: Vec<f64> = prep.eqs.states.iter().map(|s| s.initial).collect();
    let mut index = 0;
    let stats = integrate::run(
        prep,
        faulty,
        &events,
        &x0,
        times,
        opts,
        progress,
        &mut |t, y, x| {
            check_outputs(prep, t, y, x)?;
            let i = index;
            index += 1;
            out(i, t, y, x)
        },
    )?;
    Ok((times.len(), stats))
}

/// The RMS of each sensor's true signal over a fault-free, noise-free run of `t_end` at
/// `rate` with the default method and tolerances, streamed (no samples kept): the sum of
/// squares in sample order, as over a column.
fn reference_rms(
    model: &Model,
    prep: &Prepared,
    t_end: f64,
    rate: f64,
) -> Result<Vec<f64>, SimError> {
    let opts = reference_options(model.sensors.len(), t_end, rate);
    let rms = (|| {
        check_options(&opts)?;
        let mut sq = vec![0.0; prep.eqs.outputs.len()];
        let (samples, _) = drive_samples(prep, None, &opts, &mut |_| {}, &mut |_, _, y, _| {
            for (a, v) in sq.iter_mut().zip(y) {
                *a += v * v;
            }
            Ok(())
        })?;
        let n = samples.max(1) as f64;
        Ok(sq.into_iter().map(|a| (a / n).sqrt()).collect())
    })();
    rms.map_err(|e: SimError| {
        SimError::Noise(format!(
            "the fault-free run that sets the relative noise level failed: {e}"
        ))
    })
}

/// One run of prepared equations, without the feedback rewrite, kept in columns: with the
/// fault when `with_fault` (and `prep` has one), else fault-free. `noise`, when given, is
/// the noise matrix the measured record gets. `opts` are checked ([`check_options`]).
fn run_prepared(
    model: &Model,
    prep: &Prepared,
    with_fault: bool,
    opts: &SimOptions,
    progress: &mut dyn FnMut(f64),
    noise: Option<&[Vec<f64>]>,
) -> Result<SimResult, SimError> {
    let faulty = if with_fault {
        prep.faulty.as_ref()
    } else {
        None
    };
    // The noise level first: a run whose noise cannot be set must not be computed at all.
    // Relative noise needs the fault-free signal: of this run when it is fault-free (known
    // after it), of a nominal run otherwise.
    let mut sigma = match sigma_given(model, opts)? {
        Some(s) => Some(s),
        None if faulty.is_some() => Some(declared_sigmas(
            model,
            opts.noise,
            &reference_rms(model, prep, opts.t_end, opts.rate)?,
        )?),
        None => None,
    };
    let (times, _) = grid(prep, faulty, opts);
    let mut sensors_true: Vec<Vec<f64>> = (0..prep.eqs.outputs.len())
        .map(|_| Vec::with_capacity(times.len()))
        .collect();
    let mut states: Vec<Vec<f64>> = (0..prep.eqs.states.len())
        .map(|_| Vec::with_capacity(times.len()))
        .collect();
    let (_, stats) = drive_samples(prep, faulty, opts, progress, &mut |_, _, y, x| {
        for (col, v) in sensors_true.iter_mut().zip(y) {
            col.push(*v);
        }
        for (col, v) in states.iter_mut().zip(x) {
            col.push(*v);
        }
        Ok(())
    })?;
    let sigma = match sigma.take() {
        Some(s) => s,
        None => declared_sigmas(model, opts.noise, &rms_of(&sensors_true))?,
    };
    let fault = faulty.map(|(_, _, f)| f);
    let t: Vec<f64> = (0..times.len()).map(|k| times.at(k)).collect();
    let sensors = measure::measured(&t, &sensors_true, &sigma, fault, opts.seed, noise);
    Ok(SimResult {
        t,
        sensor_names: prep.eqs.outputs.iter().map(|o| o.name.clone()).collect(),
        sensors,
        sensors_true,
        state_names: prep.eqs.states.iter().map(|s| s.name.clone()).collect(),
        states,
        noise_sigma: sigma,
        fault_time: faulty.map(|f| f.0),
        stats,
    })
}

/// One sample of a streamed run ([`Simulator::stream`]).
#[derive(Clone, Copy, Debug)]
pub struct Sample<'a> {
    /// Its index (0 at t = 0).
    pub index: usize,
    pub t: f64,
    /// The sensors as measured (noise and sensor faults), in the model's order.
    pub sensors: &'a [f64],
    /// The true sensor signals.
    pub sensors_true: &'a [f64],
    pub states: &'a [f64],
}

/// What a streamed run reports once its samples are out.
#[derive(Clone, Debug)]
pub struct StreamSummary {
    pub samples: usize,
    pub sensor_names: Vec<String>,
    pub state_names: Vec<String>,
    pub noise_sigma: Vec<f64>,
    pub fault_time: Option<f64>,
    pub stats: SimStats,
}

/// What a sample sink may fail with (an I/O error, a value it refuses).
pub type SinkError = Box<dyn std::error::Error + Send + Sync>;

impl Simulator {
    /// Run as [`Simulator::run`] does, handing each sample to `sink` as it is produced
    /// instead of keeping the run: memory stays constant in the run's length. The samples
    /// are those `run` returns, bit for bit. A relative noise level (`opts.noise` for a
    /// sensor without declared noise, no `noise_sigma`) needs the RMS of the fault-free
    /// signal first: a streamed run gets it from a fault-free, noise-free pass of its own
    /// before the run (streamed too), which `run` of a fault-free run does not need. A
    /// model whose laws read sensors is run in columns, then streamed from them.
    ///
    /// An error of `sink` stops the run and is returned as [`SimError::Sink`].
    pub fn stream(
        &self,
        opts: &SimOptions,
        progress: &mut dyn FnMut(f64),
        sink: &mut dyn FnMut(&Sample) -> Result<(), SinkError>,
    ) -> Result<StreamSummary, SimError> {
        if !self.feedback.is_empty() {
            let r = self.run_with_progress(opts, progress)?;
            let mut y = vec![0.0; r.sensors.len()];
            let mut yt = vec![0.0; r.sensors.len()];
            let mut x = vec![0.0; r.states.len()];
            for (i, &t) in r.t.iter().enumerate() {
                for (v, c) in y.iter_mut().zip(&r.sensors) {
                    *v = c[i];
                }
                for (v, c) in yt.iter_mut().zip(&r.sensors_true) {
                    *v = c[i];
                }
                for (v, c) in x.iter_mut().zip(&r.states) {
                    *v = c[i];
                }
                sink(&Sample {
                    index: i,
                    t,
                    sensors: &y,
                    sensors_true: &yt,
                    states: &x,
                })
                .map_err(SimError::Sink)?;
            }
            return Ok(StreamSummary {
                samples: r.t.len(),
                sensor_names: r.sensor_names,
                state_names: r.state_names,
                noise_sigma: r.noise_sigma,
                fault_time: r.fault_time,
                stats: r.stats,
            });
        }
        self.check_fault(opts)?;
        check_options(opts)?;
        let (model, prep) = (&self.model, &self.prepared);
        let faulty = prep.faulty.as_ref();
        let sigma = match sigma_given(model, opts)? {
            Some(s) => s,
            None => declared_sigmas(
                model,
                opts.noise,
                &reference_rms(model, prep, opts.t_end, opts.rate)?,
            )?,
        };
        let mut measurer = measure::Measurer::new(&sigma, faulty.map(|f| &f.2), opts.seed, None);
        let mut y = vec![0.0; prep.eqs.outputs.len()];
        let (samples, stats) =
            drive_samples(prep, faulty, opts, progress, &mut |index, t, yt, x| {
                y.copy_from_slice(yt);
                measurer.apply(index, t, &mut y);
                sink(&Sample {
                    index,
                    t,
                    sensors: &y,
                    sensors_true: yt,
                    states: x,
                })
                .map_err(SimError::Sink)
            })?;
        Ok(StreamSummary {
            samples,
            sensor_names: prep.eqs.outputs.iter().map(|o| o.name.clone()).collect(),
            state_names: prep.eqs.states.iter().map(|s| s.name.clone()).collect(),
            noise_sigma: sigma,
            fault_time: faulty.map(|f| f.0),
            stats,
        })
    }
}
