//! Model-based fault detection and isolation on bond graphs, after the method of the paper
//! (Diagnostic Bond Graph, numerical residuals, Fault Signature Matrix from causal paths).
//!
//! The principal type is [`Diagnoser`], built from a validated model: it derives the
//! [`DiagnosticBondGraph`] (sensors inverted into sources, storage in preferred derivative
//! causality, one residual sink per sensor), the [`FaultSignatureMatrix`] by reachability,
//! and compiles the residuals for a streaming [`ResidualGenerator`]. [`Thresholds`] are
//! calibrated from fault-free noisy runs; [`decide`] turns residuals into alarms, the
//! coherence vector and the fault candidates.
//!
//! # From a model file to fault candidates
//!
//! Load a model, build its diagnoser once, calibrate thresholds on fault-free noisy runs,
//! then diagnose a run (simulated here; [`parse_record`] reads a measured one). Each stage
//! owns its result and hands it on: the [`Diagnoser`] holds the DBG, the FSM, the compiled
//! residuals and one [`bgfdi_sim::Simulator`] per fault mode.
//!
//! Every error of these stages implements `miette::Diagnostic`, so `?` into
//! `miette::Result` gives the same located report as the CLI (file, line, column, caret
//! and help for a problem in the model), with no need to pass the source again.
//!
//! ```
//! use bgfdi_diagnosis::{calibrate, CalibrationOptions, Diagnoser};
//! use bgfdi_sim::SimOptions;
//! use miette::IntoDiagnostic;
//! # fn main() -> miette::Result<()> {
//! # let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../models/ema.bg");
//! let src = std::fs::read_to_string(path).into_diagnostic()?;
//! let model = bgfdi_model::parse_model("ema.bg", &src)?; // a located report on error
//! let d = Diagnoser::from_model(&model, Default::default())?;
//! // Thresholds from 4 fault-free runs of 1.5 s at 2 kHz with 1 % sensor noise.
//! let cal = CalibrationOptions { runs: 4, t_end: 1.5, rate: 2e3, ..Default::default() };
//! let thresholds = calibrate(&d, &cal, &|| {})?;
//! // The plant: a jammed roller screw from t = 1 s, measured with 1 % noise.
//! let fault = Some("jamming");
//! let opts = SimOptions { t_end: 1.5, rate: 2e3, noise: 0.01, seed: 7, ..Default::default() };
//! let run = d.simulator(fault)?.run(&SimOptions { fault: fault.map(Into::into), ..opts })?;
//! let (_residuals, decision) = d.evaluate(&run.t, &run.sensors, &thresholds)?;
//! assert_eq!(decision.coherence, [0, 0, 1, 0]); // only r_v_r alarms
//! assert_eq!(decision.candidates, ["M_r", "R_fr"]); // the rod's mass or its friction
//! assert!(decision.detection_time.unwrap() > 1.0);
//! # Ok(())
//! # }
//! ```
//!
//! A model the method cannot use fails with a report that points into its file:
//!
//! ```
//! // Two effort sources on one 0-junction: a causal conflict.
//! let model = bgfdi_model::parse_model("two.bg", "Se U = 1\nSe V = 2\n0 n\nU -> n\nV -> n\n")?;
//! let Err(err) = bgfdi_diagnosis::Diagnoser::from_model(&model, Default::default()) else {
//!     unreachable!("a causal conflict has no DBG")
//! };
//! let mut report = String::new();
//! miette::GraphicalReportHandler::new_themed(miette::GraphicalTheme::unicode_nocolor())
//!     .render_report(&mut report, &err)
//!     .unwrap();
//! assert!(report.contains("two.bg:3:1"), "{report}"); // the junction `0 n`, line 3
//! # Ok::<(), miette::Report>(())
//! ```
//!
//! # The Fault Signature Matrix
//!
//! ```
//! # let src = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../../models/ema.bg")).unwrap();
//! let model = bgfdi_model::parse_model("ema.bg", &src).unwrap();
//! let d = bgfdi_diagnosis::Diagnoser::from_model(&model, Default::default()).unwrap();
//! // The motor speed sensor is isolable, as in the paper's Table 1; so is v_r, whose derived
//! // signature includes r_v_L (r_v_L = k_cL x_cL + R_cL (v_r - v_L) - M_L dv_L/dt - F_aer
//! // reads v_r), where the paper's table has a 0.
//! let isolable: Vec<&str> = d.fsm.components.iter().filter(|c| c.isolable).map(|c| c.name.as_str()).collect();
//! assert_eq!(isolable, ["omega_m", "v_r"]);
//! ```

mod campaign;
mod dbg;
mod decide;
mod fsm;
mod identify;
mod placement;
mod rank;
mod record;
mod residual;
mod tables;

pub use campaign::*;
pub use dbg::*;
pub use decide::*;
pub use fsm::*;
pub use identify::*;
pub use placement::*;
pub use rank::*;
pub use record::*;
pub use residual::*;
pub use tables::*;

use bgfdi_model::{FaultChange, Model};
use bgfdi_sim::{SimOptions, SimResult, Simulator};
use sha2::{Digest, Sha256};
use std::sync::OnceLock;

/// Everything needed to diagnose one model.
#[derive(Clone)]
pub struct Diagnoser {
    pub model: Model,
    pub dbg: DiagnosticBondGraph,
    pub fsm: FaultSignatureMatrix,
    pub settings: ResidualSettings,
    /// The design of each residual (filter cut-off, observer time constant): `settings`
    /// for all until a calibration chooses them per residual ([`Diagnoser::adopt`]).
    pub designs: Vec<ResidualSettings>,
    /// SHA-256 of the model source text.
    pub model_hash: String,
    /// With the extended residual set ([`Diagnoser::extended`]), what its derivation
    /// found; `None` for the DBG's own residuals (one per sensor).
    pub extension: Option<Extension>,
    /// The simulators of `model`, fault-free and per fault mode, each built at its first
    /// use and then shared (by clones of this diagnoser too).
    simulators: std::sync::Arc<Simulators>,
    /// The DBG's relations compiled to tapes ([`Diagnoser::compiled`]), built at their first
    /// use: the FSM, isolability and sensor placement need only the DBG, and compiling a
    /// large DBG's derivative tapes is its most expensive step.
    compiled: std::sync::Arc<OnceLock<CompiledDbg>>,
}

/// Simulators built once per fault mode: a campaign or calibration runs the same equations
/// for every seed.
#[derive(Default)]
struct Simulators {
    normal: OnceLock<Simulator>,
    faults: Vec<OnceLock<Simulator>>,
}

/// Columns of samples, `[k][i]` for signal `k` at sample `i`.
pub type Columns = Vec<Vec<f64>>;

/// Receives `dr_k/dθ_j` (row-major) after every sample.
type SensitivitySink<'a> = &'a mut dyn FnMut(&[f64]);

/// Hex SHA-256 of a model's source.
pub fn model_hash(src: &str) -> String {
    let d = Sha256::digest(src.as_bytes());
    d.iter().map(|b| format!("{b:02x}")).collect()
}

impl Diagnoser {
    /// Derive the DBG and FSM of `model`; its source text ([`Model::source`]) is hashed
    /// to tie thresholds to it.
    pub fn from_model(model: &Model, settings: ResidualSettings) -> Result<Diagnoser, DbgError> {
        Diagnoser::new(model, model.source(), settings)
    }

    /// Derive the DBG and FSM of `model`, hashing `src` to tie thresholds to it (normally
    /// [`Diagnoser::from_model`], which hashes the model's own source).
    pub fn new(
        model: &Model,
        src: &str,
        settings: ResidualSettings,
    ) -> Result<Diagnoser, DbgError> {
        Diagnoser::with_dbg(
            model,
            src,
            settings,
            DiagnosticBondGraph::derive(model)?,
            None,
        )
    }

    /// Like [`Diagnoser::from_model`], with the extended residual set: the DBG's residual
    /// sinks, relations combining junctions and residuals of alternative sensor inversions,
    /// the fewest that reach the best isolability they allow together
    /// ([`DiagnosticBondGraph::extended`]).
    pub fn extended(model: &Model, settings: ResidualSettings) -> Result<Diagnoser, DbgError> {
        let (dbg, ext) = DiagnosticBondGraph::extended(model)?;
        Diagnoser::with_dbg(model, model.source(), settings, dbg, Some(ext))
    }

    fn with_dbg(
        model: &Model,
        src: &str,
        settings: ResidualSettings,
        dbg: DiagnosticBondGraph,
        extension: Option<Extension>,
    ) -> Result<Diagnoser, DbgError> {
        let fsm = FaultSignatureMatrix::derive(model, &dbg);
        let designs = vec![settings; dbg.residuals.len()];
        Ok(Diagnoser {
            model: model.clone(),
            dbg,
            fsm,
            settings,
            designs,
            model_hash: model_hash(src),
            extension,
            simulators: std::sync::Arc::new(Simulators {
                normal: OnceLock::new(),
                faults: model.faults.iter().map(|_| OnceLock::new()).collect(),
            }),
            compiled: Default::default(),
        })
    }

    /// The DBG's relations compiled to tapes (residuals, integrated states' rates, their
    /// derivatives), compiled at the first call and then shared, by clones of this
    /// diagnoser too.
    pub fn compiled(&self) -> &CompiledDbg {
        self.compiled.get_or_init(|| self.dbg.compile(&self.model))
    }

    /// The simulator of this diagnoser's model for `fault` (none: fault-free), built on
    /// first use. An unknown fault mode is the simulator's error.
    pub fn simulator(&self, fault: Option<&str>) -> Result<&Simulator, bgfdi_sim::SimError> {
        let cell = match fault {
            None => Some(&self.simulators.normal),
            Some(name) => self
                .model
                .faults
                .iter()
                .position(|f| f.name == name)
                .and_then(|k| self.simulators.faults.get(k)),
        };
        let Some(cell) = cell else {
            let known: Vec<&str> = self.model.faults.iter().map(|f| f.name.as_str()).collect();
            return Err(bgfdi_sim::SimError::UnknownFault {
                name: fault.unwrap_or_default().to_string(),
                known: if known.is_empty() {
                    "none".into()
                } else {
                    known.join(", ")
                },
            });
        };
        if let Some(s) = cell.get() {
            return Ok(s);
        }
        let s = Simulator::new(&self.model, fault)?;
        // Two threads may build it at once: one is kept, both are the same.
        let _ = cell.set(s);
        Ok(cell.get().expect("set above"))
    }

    /// Known input events (steps, table points): the residual filters are blanked after them.
    pub fn input_events(&self) -> Vec<f64> {
        self.model
            .signals
            .iter()
            .flat_map(|s| s.kind.event_times())
            .collect()
    }

    /// A residual generator for samples `h` apart.
    pub fn generator(&self, h: f64) -> ResidualGenerator {
        ResidualGenerator::with_designs(
            self.compiled(),
            &self.model.nominal_values(),
            &self.designs,
            h,
        )
    }

    /// Residuals of a record: times `t` (uniform), measured signals `y[k][i]`. A residual
    /// that is not finite (a relation leaving its domain on these measurements, an implicit
    /// solve of the DBG that failed) is an error naming it and the first such sample.
    pub fn residuals(&self, t: &[f64], y: &[Vec<f64>]) -> Result<Vec<Vec<f64>>, ResidualError> {
        self.run_generator(t, y, None)
    }

    /// True when some parameter declares an uncertainty (`+- 15%`): residuals then get
    /// adaptive thresholds.
    pub fn uncertain(&self) -> bool {
        self.model.params.iter().any(|p| p.delta() > 0.0)
    }

    /// Residuals and their **adaptive bands** `a_k(t) = Σ_j |δ_j · dr_k/dθ_j(t)|` (BG-LFT:
    /// the largest excursion the declared parameter uncertainties `δ_j` can cause, to first
    /// order, evaluated from the measured signals), both `[k][i]`. Bands are zero without
    /// uncertainty declarations.
    pub fn residuals_and_bands(
        &self,
        t: &[f64],
        y: &[Vec<f64>],
    ) -> Result<(Columns, Columns), ResidualError> {
        let ns = self.compiled().n_residuals;
        if !self.uncertain() {
            let r = self.residuals(t, y)?;
            let bands = vec![vec![0.0; t.len()]; ns];
            return Ok((r, bands));
        }
        let delta: Vec<f64> = self.model.params.iter().map(|p| p.delta()).collect();
        let ncol = self.compiled().n_sens_cols();
        let mut bands: Vec<Vec<f64>> = (0..ns).map(|_| Vec::with_capacity(t.len())).collect();
        let mut sink = |sens: &[f64]| {
            for (k, band) in bands.iter_mut().enumerate() {
                let row = &sens[k * ncol..k * ncol + delta.len()];
                band.push(row.iter().zip(&delta).map(|(s, d)| (s * d).abs()).sum());
            }
        };
        let r = self.run_generator(t, y, Some(&mut sink))?;
        Ok((r, bands))
    }

    /// RMS over a record (after the warm-up) of each residual's sensitivity to each
    /// parameter and to a constant bias of each sensor, `[k][c]` (columns: the parameters,
    /// then the sensors): the numerical counterpart of the FSM.
    pub fn sensitivity_rms(
        &self,
        t: &[f64],
        y: &[Vec<f64>],
    ) -> Result<Vec<Vec<f64>>, ResidualError> {
        let ns = self.compiled().n_residuals;
        let np = self.compiled().n_sens_cols();
        let mut sum = vec![vec![0.0; np]; ns];
        let mut count = 0usize;
        let b = self.blanking(t.first().copied().unwrap_or(0.0));
        let mut i = 0usize;
        let mut sink = |sens: &[f64]| {
            if !b.blanked(t[i]) {
                for k in 0..ns {
                    for j in 0..np {
                        sum[k][j] += sens[k * np + j] * sens[k * np + j];
                    }
                }
                count += 1;
            }
            i += 1;
        };
        self.run_generator(t, y, Some(&mut sink))?;
        let n = count.max(1) as f64;
        Ok(sum
            .into_iter()
            .map(|row| row.into_iter().map(|v| (v / n).sqrt()).collect())
            .collect())
    }

    /// The generator over a record; `sens`, when given, receives `dr_k/dθ_j` (row-major)
    /// after every sample.
    fn run_generator(
        &self,
        t: &[f64],
        y: &[Vec<f64>],
        mut sens: Option<SensitivitySink<'_>>,
    ) -> Result<Vec<Vec<f64>>, ResidualError> {
        // The mean interval: robust to the jitter the record reader tolerates.
        let h = if t.len() > 1 {
            (t[t.len() - 1] - t[0]) / (t.len() - 1) as f64
        } else {
            1.0
        };
        let mut g = self.generator(h);
        if sens.is_some() {
            g.enable_sensitivities().map_err(|why| ResidualError {
                residual: self
                    .dbg
                    .residuals
                    .first()
                    .map(|r| r.name.clone())
                    .unwrap_or_default(),
                time: t.first().copied().unwrap_or(0.0),
                sample: 0,
                what: "without sensitivities",
                cause: format!("adaptive thresholds and sensitivities need them: {why}"),
            })?;
        }
        let signals = &self.model.signals;
        let first = t.first().copied().unwrap_or(0.0);
        let ns = y.len();
        let nr = g.len();
        let mut r: Vec<Vec<f64>> = (0..nr).map(|_| Vec::with_capacity(t.len())).collect();
        let mut yy = vec![0.0; ns];
        let mut uu = vec![0.0; signals.len()];
        let mut rr = vec![0.0; nr];
        for (i, &ti) in t.iter().enumerate() {
            for k in 0..ns {
                yy[k] = y[k][i];
            }
            // The record's first sample sees the inputs just before it (the plant was at
            // rest before the record started).
            let at = if ti == first { ti.next_down() } else { ti };
            for (v, s) in uu.iter_mut().zip(signals) {
                *v = s.kind.value(at);
            }
            g.push(ti, &yy, &uu, &mut rr);
            for k in 0..nr {
                r[k].push(rr[k]);
            }
            if let (Some(f), Some(s)) = (sens.as_mut(), g.sensitivities()) {
                f(s);
            }
        }
        // The earliest non-finite sample over all residuals.
        let bad = r
            .iter()
            .enumerate()
            .filter_map(|(k, col)| col.iter().position(|v| !v.is_finite()).map(|i| (i, k)))
            .min();
        if let Some((i, k)) = bad {
            let cause = match g.failure() {
                Some((tf, why)) if *tf <= t[i] => format!("the implicit solve of the Diagnostic Bond Graph failed at t = {tf}: {why}"),
                _ => format!(
                    "its relation `{}` leaves its domain on these measurements (sqrt or log of a negative number, a division by zero)",
                    self.dbg.arr_text(k)
                ),
            };
            return Err(ResidualError {
                residual: self.dbg.residuals[k].name.clone(),
                time: t[i],
                sample: i,
                what: if r[k][i].is_nan() { "NaN" } else { "infinite" },
                cause,
            });
        }
        Ok(r)
    }

    /// The design with the longest warm-up: blanking holds for every residual until the
    /// slowest has settled.
    pub fn slowest_design(&self) -> ResidualSettings {
        self.designs
            .iter()
            .copied()
            .max_by(|a, b| a.warmup_s().total_cmp(&b.warmup_s()))
            .unwrap_or(self.settings)
    }

    /// The per-residual designs a thresholds file records, as settings.
    pub fn designs_of(&self, th: &Thresholds) -> Vec<ResidualSettings> {
        if th.designs.is_empty() {
            return vec![self.settings; self.dbg.residuals.len()];
        }
        th.designs
            .iter()
            .map(|d| ResidualSettings {
                filter_hz: d.filter_hz,
                observer_tau_s: d.observer_tau_s,
                ..self.settings
            })
            .collect()
    }

    /// True when this diagnoser already uses the designs of `th`.
    pub fn uses_designs_of(&self, th: &Thresholds) -> bool {
        self.designs == self.designs_of(th)
    }

    /// Use the per-residual designs a thresholds file records (checked by
    /// [`Thresholds::check`] first).
    pub fn adopt(&mut self, th: &Thresholds) -> Result<(), ThresholdMismatch> {
        th.check(self)?;
        self.designs = self.designs_of(th);
        Ok(())
    }

    /// Refuse a record (or a run) too short for its residuals to say anything: one that
    /// ends within the residuals' warm-up, where alarms are blanked, could never raise an
    /// alarm, and would silently read as healthy (or calibrate thresholds of 0). At least
    /// one warm-up of data must follow the warm-up.
    pub fn check_length(&self, t: &[f64]) -> Result<(), ThresholdMismatch> {
        let w = self.slowest_design().warmup_s();
        let span = match (t.first(), t.last()) {
            (Some(a), Some(b)) => b - a,
            _ => 0.0,
        };
        if span.is_nan() || span < 2.0 * w {
            return Err(ThresholdMismatch(format!(
                "the record spans {span} s, and the residuals need {w:.4} s of warm-up (filters settling, alarms blanked) plus as much again to see anything: give at least {:.4} s (a longer record or run, or a faster residual filter)",
                2.0 * w
            )));
        }
        Ok(())
    }

    /// Blanking for a record starting at `t0`.
    pub fn blanking(&self, t0: f64) -> Blanking {
        Blanking::new(&self.slowest_design(), t0, &self.input_events())
    }

    /// The components a fault mode changes: the parameters it sets or scales, the
    /// parameters of the elements whose laws it replaces, the sensors it faults.
    pub fn fault_components(&self, fault: &str) -> Vec<String> {
        let Some(f) = self.model.fault(fault) else {
            return Vec::new();
        };
        let m = &self.model;
        let mut out: Vec<String> = Vec::new();
        for c in &f.changes {
            match c {
                FaultChange::SetParam { param, .. } | FaultChange::ScaleParam { param, .. } => {
                    out.push(m.params[*param].name.clone())
                }
                FaultChange::Sensor { sensor, .. } => out.push(m.sensors[*sensor].name.clone()),
                FaultChange::ReplaceLaw { element, .. } => {
                    if let Some(l) = &m.elements[*element].law {
                        for v in m.pool.vars(l.expr) {
                            if let bgfdi_model::Sym::Param(p) = m.syms[v as usize] {
                                out.push(m.params[p].name.clone());
                            }
                        }
                    }
                }
            }
        }
        out.retain(|c| self.fsm.component(c).is_some());
        out.sort();
        out.dedup();
        out
    }

    /// The noise standard deviation of each sensor for relative level `noise` (declared
    /// noise where the model gives it, else `noise ×` the RMS of a fault-free run of
    /// `t_end` at `rate`; see [`bgfdi_sim::noise_sigmas`]).
    pub fn noise_sigmas(
        &self,
        noise: f64,
        t_end: f64,
        rate: f64,
    ) -> Result<Vec<f64>, bgfdi_sim::SimError> {
        if noise == 0.0 || self.model.sensors.iter().all(|s| s.noise.is_some()) {
            // Nothing to simulate: do not derive equations for it.
            return bgfdi_sim::noise_sigmas(&self.model, noise, t_end, rate);
        }
        self.simulator(None)?.noise_sigmas(noise, t_end, rate)
    }

    /// Simulate a scenario (fault or normal) with noise of relative level `noise` (resolved
    /// for this run: campaigns resolve it once with [`Diagnoser::noise_sigmas`] and call
    /// [`Diagnoser::simulate_with_sigma`]).
    pub fn simulate(
        &self,
        fault: Option<&str>,
        noise: f64,
        seed: u64,
        t_end: f64,
        rate: f64,
    ) -> Result<SimResult, bgfdi_sim::SimError> {
        self.simulator(fault)?.run(&SimOptions {
            t_end,
            rate,
            fault: fault.map(|s| s.to_string()),
            noise,
            seed,
            ..Default::default()
        })
    }

    /// A Monte-Carlo plant: the model with every parameter that declares an uncertainty
    /// drawn uniformly within `value ± δ` (ChaCha8 seeded with `seed`, stable across runs
    /// and platforms); the others at their nominal values.
    pub fn mismatched_plant(&self, seed: u64) -> Model {
        use rand::{Rng, SeedableRng};
        // A stream apart from the noise stream of the same seed.
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed ^ 0x9e37_79b9_7f4a_7c15);
        let mut m = self.model.clone();
        for p in &mut m.params {
            let d = p.delta();
            if d > 0.0 {
                p.value += d * (2.0 * rng.gen::<f64>() - 1.0);
            }
        }
        m
    }

    /// Simulate a scenario with the given absolute noise standard deviations per sensor.
    pub fn simulate_with_sigma(
        &self,
        fault: Option<&str>,
        sigma: &[f64],
        seed: u64,
        t_end: f64,
        rate: f64,
    ) -> Result<SimResult, bgfdi_sim::SimError> {
        self.simulate_plant(&self.model, fault, sigma, seed, t_end, rate)
    }

    /// Simulate `plant` (this model with other parameter values, e.g.
    /// [`Diagnoser::mismatched_plant`]) in a scenario with the given noise.
    pub fn simulate_plant(
        &self,
        plant: &Model,
        fault: Option<&str>,
        sigma: &[f64],
        seed: u64,
        t_end: f64,
        rate: f64,
    ) -> Result<SimResult, bgfdi_sim::SimError> {
        let opts = SimOptions {
            t_end,
            rate,
            fault: fault.map(|s| s.to_string()),
            noise_sigma: Some(sigma.to_vec()),
            seed,
            ..Default::default()
        };
        if std::ptr::eq(plant, &self.model) {
            // The model itself: its simulator, built once.
            return self.simulator(fault)?.run(&opts);
        }
        bgfdi_sim::simulate(plant, &opts)
    }

    /// Residuals and decision for one simulated or recorded run.
    pub fn evaluate(
        &self,
        t: &[f64],
        y: &[Vec<f64>],
        th: &Thresholds,
    ) -> Result<(Vec<Vec<f64>>, Decision), ResidualError> {
        self.evaluate_with_bands(t, y, th).map(|(r, _, d)| (r, d))
    }

    /// [`Diagnoser::evaluate`], also returning the adaptive bands it used (zero without
    /// declared uncertainty). Thresholds with their own designs are evaluated with them
    /// (adopt them once with [`Diagnoser::adopt`] to avoid a copy per call).
    pub fn evaluate_with_bands(
        &self,
        t: &[f64],
        y: &[Vec<f64>],
        th: &Thresholds,
    ) -> Result<(Columns, Columns, Decision), ResidualError> {
        if !th.designs.is_empty() && !self.uses_designs_of(th) {
            let mut adopted = self.clone();
            adopted.designs = self.designs_of(th);
            return adopted.evaluate_with_bands(t, y, th);
        }
        let (r, bands) = self.residuals_and_bands(t, y)?;
        let b = self.blanking(t.first().copied().unwrap_or(0.0));
        let thr: Vec<f64> = th.residuals.iter().map(|x| x.threshold).collect();
        let iso = th.isolation_model(self);
        let d = decide_adaptive(t, &r, &thr, &bands, &th.decision, &b, &self.fsm, Some(&iso));
        Ok((r, bands, d))
    }
}

/// One residual's threshold.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ResidualThreshold {
    pub name: String,
    pub threshold: f64,
    /// Largest fault-free excursion seen in calibration.
    pub max_excursion: f64,
}

/// Calibrated thresholds, tied to the model (name and hash) and to the residual and
/// decision settings they were calibrated with.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Thresholds {
    pub model: String,
    pub model_hash: String,
    pub residual_settings: ResidualSettings,
    pub decision: DecisionSettings,
    /// Rule: `threshold = margin × largest |r| over all fault-free runs, after warm-up`.
    pub rule: String,
    pub margin: f64,
    pub runs: usize,
    /// Relative noise level of the calibration runs (sensors without declared noise).
    pub noise: f64,
    /// The noise standard deviation each sensor had in the calibration runs (absolute, in
    /// the sensor's unit): `diagnose` warns when a record is noisier.
    #[serde(default)]
    pub sensor_noise: Vec<SensorNoise>,
    pub t_end: f64,
    pub rate: f64,
    pub residuals: Vec<ResidualThreshold>,
    /// The design of each residual, as calibration chose it (empty: `residual_settings`
    /// for all).
    #[serde(default)]
    pub designs: Vec<ResidualDesign>,
    /// RMS over a nominal, noise-free run of each residual's sensitivity to each model
    /// parameter, `[k][j]` (empty when the DBG does not support sensitivities): graded
    /// isolation and numerical detectability use it.
    #[serde(default)]
    pub sensitivity: Vec<Vec<f64>>,
}

impl Thresholds {
    /// What graded isolation needs from this calibration.
    pub fn isolation_model(&self, d: &Diagnoser) -> IsolationModel {
        IsolationModel {
            sensitivity: self.sensitivity.clone(),
            params: d
                .model
                .params
                .iter()
                .map(|p| p.name.clone())
                .chain(d.model.sensors.iter().map(|s| s.name.clone()))
                .collect(),
        }
    }
}

/// One residual's filter and observer, and why.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ResidualDesign {
    pub residual: String,
    pub filter_hz: f64,
    pub observer_tau_s: f64,
    /// `default`, `user`, or `auto: ...` with the fault-to-threshold ratio that chose it.
    pub chosen: String,
}

/// One sensor's calibration noise.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SensorNoise {
    pub sensor: String,
    pub sigma: f64,
    /// `declared` (in the model) or `relative` (`noise ×` the RMS of the fault-free signal).
    pub source: String,
}

/// White-noise standard deviation of a sampled signal, estimated from its second
/// differences `y[i+1] − 2 y[i] + y[i−1]` (variance `6 σ²` for white noise on a signal
/// smooth at the sample rate), robustly: the median absolute second difference / 0.6745
/// / √6, so that steps and spikes do not count. `None` for fewer than 3 samples.
///
/// ```
/// // A ramp is smooth: its second differences vanish.
/// let y: Vec<f64> = (0..100).map(|i| 0.5 * i as f64).collect();
/// assert!(bgfdi_diagnosis::estimate_noise(&y).unwrap() < 1e-12);
/// ```
pub fn estimate_noise(y: &[f64]) -> Option<f64> {
    if y.len() < 3 {
        return None;
    }
    let mut d: Vec<f64> = y
        .windows(3)
        .map(|w| (w[2] - 2.0 * w[1] + w[0]).abs())
        .collect();
    let mid = d.len() / 2;
    let (_, m, _) = d.select_nth_unstable_by(mid, f64::total_cmp);
    Some(*m / 0.6745 / 6f64.sqrt())
}

/// Why a thresholds file cannot be used.
#[derive(Debug)]
pub struct ThresholdMismatch(pub String);

impl std::fmt::Display for ThresholdMismatch {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for ThresholdMismatch {}

impl miette::Diagnostic for ThresholdMismatch {
    fn code<'a>(&'a self) -> Option<Box<dyn std::fmt::Display + 'a>> {
        Some(Box::new("bgfdi::thresholds"))
    }
}

/// The first `n` characters of `s` (never splits a character).
fn prefix_chars(s: &str, n: usize) -> &str {
    match s.char_indices().nth(n) {
        Some((i, _)) => &s[..i],
        None => s,
    }
}

impl Thresholds {
    /// Parse a thresholds file (JSON written by `bgfdi calibrate`) and check that it is
    /// consistent in itself ([`Thresholds::validate`]); whether it fits a model is
    /// [`Thresholds::check`]. A file from the moving-window version is named as such.
    ///
    /// ```
    /// let err = bgfdi_diagnosis::Thresholds::from_json("{}").unwrap_err();
    /// assert!(err.to_string().contains("not a thresholds file"));
    /// ```
    pub fn from_json(text: &str) -> Result<Thresholds, ThresholdMismatch> {
        let th: Thresholds = serde_json::from_str(text).map_err(|e| {
            let old = if text.contains("\"window_s\"") {
                " (it comes from a version with moving-window residuals, which observer-corrected residuals replaced: calibrate again)"
            } else {
                ""
            };
            ThresholdMismatch(format!(
                "not a thresholds file written by bgfdi's calibration{old}: {e}"
            ))
        })?;
        th.validate()?;
        Ok(th)
    }

    /// Refuse a file whose numbers cannot come from a calibration: a threshold that is not
    /// finite and positive, a negative persistence, a margin, rate or run length that is not
    /// positive, no calibration runs, a negative or non-finite noise. A hand-edited file
    /// that passed would silently change every decision.
    pub fn validate(&self) -> Result<(), ThresholdMismatch> {
        let bad = |what: String| Err(ThresholdMismatch(what));
        for r in &self.residuals {
            if !(r.threshold.is_finite() && r.threshold > 0.0) {
                return bad(format!(
                    "the threshold of `{}` is {}: thresholds must be finite and positive (recalibrate instead of editing the file)",
                    r.name, r.threshold
                ));
            }
            if !(r.max_excursion.is_finite() && r.max_excursion >= 0.0) {
                return bad(format!(
                    "the largest calibration excursion of `{}` is {}: it must be finite and not negative",
                    r.name, r.max_excursion
                ));
            }
        }
        let p = self.decision.persistence_s;
        if !(p.is_finite() && p >= 0.0) {
            return bad(format!(
                "the persistence is {p} s: it must be finite and not negative"
            ));
        }
        for (what, v) in [
            ("margin", self.margin),
            ("sample rate [Hz]", self.rate),
            ("calibration run length [s]", self.t_end),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return bad(format!("the {what} is {v}: it must be finite and positive"));
            }
        }
        if self.runs == 0 {
            return bad("the file records 0 calibration runs".into());
        }
        if !(self.noise.is_finite() && self.noise >= 0.0) {
            return bad(format!(
                "the noise level is {}: it must be finite and not negative",
                self.noise
            ));
        }
        if let Some(s) = self
            .sensor_noise
            .iter()
            .find(|s| !(s.sigma.is_finite() && s.sigma >= 0.0))
        {
            return bad(format!(
                "the noise of sensor `{}` is {}: it must be finite and not negative",
                s.sensor, s.sigma
            ));
        }
        let rs = &self.residual_settings;
        let usable = |v: f64| v.is_finite() && v > 0.0;
        if !(usable(rs.filter_hz) && usable(rs.observer_tau_s) && usable(rs.damping)) {
            return bad(format!(
                "the residual settings {rs:?} are not usable: filter, damping and observer time constant must be finite and positive"
            ));
        }
        Ok(())
    }

    /// Refuse a record sampled at another rate than the calibration runs: the residual
    /// filters' and observers' noise floor depends on the sample interval, so thresholds
    /// calibrated at one rate raise false alarms (or miss faults) at another. `rate` is the
    /// record's rate [Hz]; 1 % apart is accepted (clock jitter, rounding of the interval).
    pub fn check_rate(&self, rate: f64) -> Result<(), ThresholdMismatch> {
        let off = (rate - self.rate).abs();
        if off.is_nan() || off > 0.01 * self.rate {
            return Err(ThresholdMismatch(format!(
                "the record is sampled at {rate} Hz, the thresholds were calibrated at {} Hz: the residuals' noise floor depends on the rate, so recalibrate at {rate} Hz (or resample the record)",
                self.rate
            )));
        }
        Ok(())
    }

    /// Refuse thresholds calibrated for another model or other settings.
    pub fn check(&self, d: &Diagnoser) -> Result<(), ThresholdMismatch> {
        if self.model != d.model.name || self.model_hash != d.model_hash {
            return Err(ThresholdMismatch(format!(
                "these thresholds were calibrated for model `{}` (hash {}…), not for `{}` (hash {}…): calibrate thresholds for this model",
                self.model,
                prefix_chars(&self.model_hash, 12),
                d.model.name,
                prefix_chars(&d.model_hash, 12)
            )));
        }
        if self.residual_settings != d.settings {
            return Err(ThresholdMismatch(format!(
                "these thresholds were calibrated with residual settings {:?}, not {:?}: recalibrate or use the same settings",
                self.residual_settings, d.settings
            )));
        }
        let names: Vec<&str> = d.dbg.residuals.iter().map(|r| r.name.as_str()).collect();
        let theirs: Vec<&str> = self.residuals.iter().map(|r| r.name.as_str()).collect();
        if names != theirs {
            return Err(ThresholdMismatch(format!(
                "the thresholds name residuals {theirs:?}, the model has {names:?}"
            )));
        }
        let cols = d.compiled().n_sens_cols();
        if !self.sensitivity.is_empty()
            && (self.sensitivity.len() != names.len()
                || self
                    .sensitivity
                    .iter()
                    .any(|row| row.len() != cols || row.iter().any(|v| !v.is_finite())))
        {
            return Err(ThresholdMismatch(format!(
                "the sensitivities in the thresholds file do not fit this model ({} residuals x {} columns expected: its parameters, then its sensors) or are not finite: recalibrate",
                names.len(),
                cols
            )));
        }
        if !self.designs.is_empty() {
            let designed: Vec<&str> = self.designs.iter().map(|r| r.residual.as_str()).collect();
            if designed != names {
                return Err(ThresholdMismatch(format!(
                    "the thresholds file designs residuals {designed:?}, the model has {names:?}"
                )));
            }
            if let Some(bad) = self.designs.iter().find(|r| {
                !(r.filter_hz > 0.0
                    && r.filter_hz.is_finite()
                    && r.observer_tau_s > 0.0
                    && r.observer_tau_s.is_finite())
            }) {
                return Err(ThresholdMismatch(format!(
                    "the design of `{}` in the thresholds file is not usable (filter {} Hz, observer {} s): both must be positive and finite",
                    bad.residual, bad.filter_hz, bad.observer_tau_s
                )));
            }
        }
        Ok(())
    }
}
