//! Fault identification: after isolation, estimate the faulty parameters' values and the
//! fault's onset by output-error least squares (`bgfdi identify`).
//!
//! A candidate is a set of parameters `θ` (one for a single fault, two for a pair). The
//! hypothesis is that they keep their nominal values until the onset `t₀` and then take
//! unknown values. For a given `t₀`, the simulated outputs `ŷ(t; θ)` are fitted to the
//! record by Levenberg–Marquardt on
//!
//! ```text
//! J(u) = Σ_k Σ_i ((y_k(t_i) − ŷ_k(t_i; θ(u))) / σ_k)²,   θ_j = θ_j,nominal · e^{u_j}
//! ```
//!
//! (a log scale: faults are factors, 0.1× to 1000×; a parameter whose nominal value is 0
//! is estimated on a linear scale). The Jacobian `∂ŷ/∂θ` comes from the forward
//! sensitivity equations along each simulated run
//! ([`bgfdi_sim::Simulator::output_sensitivities`]), never from differences of runs. `σ_k`
//! is the noise floor of sensor `k` estimated from the record (the standard deviation of
//! successive differences over √2). The onset is fitted with the parameters (its
//! sensitivity comes from the same forward equations), within 0.1 s before the first
//! window where the nominal model's output error leaves the noise; the parameters are
//! first fitted alone at three onsets across that bracket, and the best start kept.
//!
//! The 95 % interval is the linearised one: `cov(u) = s² (JᵀJ)⁻¹` with `s² = J/(N − p)`,
//! mapped through the log scale. Candidates are ranked by their fitted cost; those within
//! [`COST_TIE`] of the best are not told apart by the fit, and the result says so.

use bgfdi_model::{Fault, FaultChange, Model, ParamId};
use bgfdi_sim::{SimOptions, Simulator};

/// Fitted costs closer than this (in squared noise units, a likelihood-ratio of about
/// 3.2 standard deviations for one parameter) do not tell candidates apart.
pub const COST_TIE: f64 = 10.0;

/// A fit explains the record when its RMS output error is at most this, in noise units
/// (1 for a perfect fit of white noise at the estimated floor; what is left above it is
/// the simulation's own error and the onset's sampling).
pub const EXPLAINED_RMS: f64 = 2.0;

/// A single parameter that the local fit cannot explain is scanned over this many decades
/// either side of its nominal value, in steps of this factor.
const SCAN_DECADES: f64 = 2.0;
const SCAN_STEP: f64 = 1.06;

/// At most this many pairs are fitted when no single candidate explains the record.
const MAX_PAIRS: usize = 10;

/// Levenberg–Marquardt iterations per fit, at most.
const MAX_ITERATIONS: usize = 40;

/// The name of the fault mode a fit injects (not a name a model can declare).
const FIT_FAULT: &str = "identify fit";

/// How to identify.
#[derive(Clone, Debug, Default)]
pub struct IdentifyOptions {
    /// The onset, when known; else it is estimated.
    pub onset: Option<f64>,
    /// Integration settings of the fitted runs (t_end, rate and fault are the record's and
    /// the fit's own).
    pub sim: SimOptions,
}

/// One parameter's estimate.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct Estimate {
    pub parameter: String,
    pub value: f64,
    pub nominal: f64,
    /// Linearised 95 % interval.
    pub ci95: [f64; 2],
}

/// The fit of one candidate.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct Fit {
    /// The candidate's parameters, joined with `+` for a pair.
    pub name: String,
    pub onset: f64,
    /// Linearised 95 % interval of the onset, when it was estimated.
    pub onset_ci95: Option<[f64; 2]>,
    pub estimates: Vec<Estimate>,
    /// RMS of the output error in noise units (about 1 when the fit explains the record).
    pub residual_rms: f64,
    /// The fitted cost `J`.
    pub cost: f64,
    pub iterations: usize,
    /// The minimisation stopped on its own criteria (no step lowers the cost, or the last
    /// lowered it by less than 10⁻¹⁰), not at the iteration limit.
    pub converged: bool,
}

/// What identification found: the fits, best first.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct Identification {
    /// The nominal model's RMS output error in noise units.
    pub nominal_rms: f64,
    /// Where the nominal model's error leaves the noise (`None`: it never does).
    pub deviation_time: Option<f64>,
    /// The noise floor used per sensor.
    pub sigma: Vec<f64>,
    /// Fits, best (lowest cost) first.
    pub fits: Vec<Fit>,
    /// The candidates the fit does not tell apart from the best (within [`COST_TIE`]),
    /// the best included.
    pub best: Vec<String>,
    /// The best fit explains the record (RMS output error at most [`EXPLAINED_RMS`]).
    pub explained: bool,
    /// Pairs of single candidates were fitted too, because no single one explained it.
    pub pairs_tried: bool,
}

impl Identification {
    /// What the fits say, in words: the best candidate, the candidates the fit cannot
    /// tell apart, or that none explains the record (checked first: a tie among fits that
    /// do not explain it is no answer).
    pub fn verdict(&self) -> String {
        let best = &self.fits[0];
        if !self.explained {
            format!(
                "{} fits best, but no candidate explains the record (output error {:.3} > {EXPLAINED_RMS}){}",
                best.name,
                best.residual_rms,
                if self.pairs_tried { ", pairs included" } else { "" }
            )
        } else if self.best.len() > 1 {
            format!(
                "not told apart by the fit: {} (costs within {COST_TIE})",
                self.best.join(", ")
            )
        } else {
            format!("{} (its fit explains the record best)", best.name)
        }
    }
}

/// Why identification could not be done.
#[derive(Clone, Debug, thiserror::Error, miette::Diagnostic)]
pub enum IdentifyError {
    #[error("the record {0}")]
    Record(String),
    #[error("parameter `{0}` is not a parameter of the model")]
    UnknownParameter(String),
    #[error("`{0}` is not a fault mode of the model")]
    UnknownMode(String),
    #[error("simulating the model failed: {0}")]
    Simulation(String),
    #[error("no candidate to fit: {0}")]
    NoCandidate(String),
    #[error("identification of a closed-loop model is not supported: its laws read sensors ({0}), so the plant's trajectory depends on the noise the controller read, which a noise-free simulation cannot reproduce (the recorded controller inputs would have to drive the fit; not built)")]
    ClosedLoop(String),
}

/// Noise floor of each signal: the standard deviation of successive differences over √2
/// (the smooth part of a signal sampled fast differs little from sample to sample), at
/// least 10⁻⁶ of the signal's RMS (a noise-free record is then weighted by its scale).
pub fn noise_floor(y: &[Vec<f64>]) -> Vec<f64> {
    y.iter()
        .map(|c| {
            let n = c.len().saturating_sub(1).max(1) as f64;
            let d2: f64 = c.windows(2).map(|w| (w[1] - w[0]).powi(2)).sum::<f64>() / n;
            let rms = (c.iter().map(|v| v * v).sum::<f64>() / c.len().max(1) as f64).sqrt();
            (d2 / 2.0).sqrt().max(1e-6 * rms).max(f64::MIN_POSITIVE)
        })
        .collect()
}

/// The record's rate, checked: it starts at t = 0 (fits simulate from the model's
/// initial state) on a uniform grid.
fn record_rate(t: &[f64]) -> Result<f64, IdentifyError> {
    if t.len() < 3 {
        return Err(IdentifyError::Record("has fewer than 3 samples".into()));
    }
    if t[0].abs() > 1e-9 {
        return Err(IdentifyError::Record(format!(
            "starts at t = {} s: identification simulates from the model's initial state, so the record must start at t = 0 from it",
            t[0]
        )));
    }
    let h = t[1] - t[0];
    for (i, w) in t.windows(2).enumerate() {
        if ((w[1] - w[0]) - h).abs() > 1e-6 * h {
            return Err(IdentifyError::Record(format!(
                "is not uniformly sampled (step {} s at sample {}, {} s at the first)",
                w[1] - w[0],
                i + 1,
                h
            )));
        }
    }
    Ok(1.0 / h)
}

/// A fitting problem: the record and what every fit shares.
struct Problem<'a> {
    model: &'a Model,
    y: &'a [Vec<f64>],
    sigma: Vec<f64>,
    opts: SimOptions,
}

impl Problem<'_> {
    /// A simulator of the model whose fault mode sets `params` (at their nominal values
    /// until [`Problem::run`] retunes it), or the nominal one for no parameters.
    /// With `mode`, the fault mode's own changes come too (its replaced laws, its other
    /// parameter changes), and `params` are set on top of them.
    fn simulator(&self, mode: Option<&Fault>, params: &[ParamId]) -> Result<Simulator, String> {
        if params.is_empty() && mode.is_none() {
            return Simulator::new(self.model, None).map_err(|e| e.to_string());
        }
        let mut m = self.model.clone();
        let mut changes: Vec<FaultChange> = mode
            .map(|f| {
                f.changes
                    .iter()
                    .filter(|c| match c {
                        FaultChange::SetParam { param, .. }
                        | FaultChange::ScaleParam { param, .. } => !params.contains(param),
                        _ => true,
                    })
                    .cloned()
                    .collect()
            })
            .unwrap_or_default();
        changes.extend(params.iter().map(|&param| FaultChange::SetParam {
            param,
            value: self.model.params[param].value,
        }));
        m.faults.push(Fault {
            name: FIT_FAULT.into(),
            time: 0.0,
            description: None,
            change_spans: changes.iter().map(|_| 0..0).collect(),
            changes,
            keep: mode.map(|f| f.keep).unwrap_or_default(),
            span: 0..0,
        });
        Simulator::new(&m, Some(FIT_FAULT)).map_err(|e| e.to_string())
    }

    /// Tune `sim` to `values` of `params` from `onset` on (nothing for no parameters).
    fn tune(
        &self,
        sim: &mut Simulator,
        params: &[ParamId],
        values: &[f64],
        onset: f64,
    ) -> Result<(), String> {
        if params.is_empty() {
            return Ok(());
        }
        let set: Vec<(ParamId, f64)> = params.iter().copied().zip(values.iter().copied()).collect();
        sim.retune(onset, &set).map_err(|e| e.to_string())
    }

    /// Simulate with `params` at `values` from `onset` on (the nominal model without
    /// parameters).
    fn run(
        &self,
        sim: &mut Simulator,
        params: &[ParamId],
        values: &[f64],
        onset: f64,
    ) -> Result<bgfdi_sim::SimResult, String> {
        self.tune(sim, params, values, onset)?;
        let mut o = self.opts.clone();
        o.fault = sim.fault().map(Into::into);
        let run = sim.run(&o).map_err(|e| e.to_string())?;
        if run.t.len() != self.y[0].len() {
            return Err(format!(
                "the simulated grid has {} samples, the record {}",
                run.t.len(),
                self.y[0].len()
            ));
        }
        Ok(run)
    }

    /// Output error in noise units, sensor-major.
    fn errors(&self, run: &bgfdi_sim::SimResult) -> Vec<f64> {
        let mut e = Vec::with_capacity(self.y.len() * self.y[0].len());
        for (k, col) in self.y.iter().enumerate() {
            for (i, v) in col.iter().enumerate() {
                e.push((v - run.sensors_true[k][i]) / self.sigma[k]);
            }
        }
        e
    }

    fn rate(&self) -> f64 {
        self.opts.rate
    }

    fn n(&self) -> usize {
        self.y.len() * self.y[0].len()
    }
}

/// `(1 + ρ)/(1 − ρ)` for the lag-1 autocorrelation `ρ` of the errors `e` (sensor-major,
/// `sensors` blocks), weighted by each block's energy; at least 1 (white errors), at
/// most 10⁶. The AR(1) ratio of the sample count to the effective one.
fn correlation_inflation(e: &[f64], sensors: usize) -> f64 {
    let len = e.len() / sensors.max(1);
    if len < 3 {
        return 1.0;
    }
    let (mut num, mut den) = (0.0, 0.0);
    for block in e.chunks(len) {
        num += block.windows(2).map(|w| w[0] * w[1]).sum::<f64>();
        den += block.iter().map(|v| v * v).sum::<f64>();
    }
    let rho = if den > 0.0 {
        (num / den).clamp(-0.999_999, 0.999_999)
    } else {
        0.0
    };
    ((1.0 + rho) / (1.0 - rho)).clamp(1.0, 1e6)
}

/// The fit variable of value `value` of a parameter whose nominal value is `nominal`: the
/// inverse of [`values_of`] (a log ratio; the value itself for a nominal 0).
fn u_of(nominal: f64, value: f64) -> f64 {
    if nominal != 0.0 {
        (value / nominal).abs().max(1e-300).ln()
    } else {
        value
    }
}

/// θ from the fit variables `u`.
fn values_of(nominal: &[f64], u: &[f64]) -> Vec<f64> {
    nominal
        .iter()
        .zip(u)
        .map(|(&n, &u)| if n != 0.0 { n * u.exp() } else { u })
        .collect()
}

/// Solve the small symmetric system `a x = b` (`p × p`, row-major) by Gaussian
/// elimination with partial pivoting; `None` when singular.
fn solve(mut a: Vec<f64>, mut b: Vec<f64>, p: usize) -> Option<Vec<f64>> {
    let mut piv = vec![0usize; p];
    if !bgfdi_equations::lu_factor_into(&mut a, p, &mut piv) {
        return None;
    }
    let mut tmp = vec![0.0; p];
    bgfdi_equations::lu_apply_into(&a, &piv, &mut b, &mut tmp, p);
    b.iter().all(|v| v.is_finite()).then_some(b)
}

/// A fit's variables: `u` (the parameters on their scales) and the onset.
#[derive(Clone, Debug)]
struct Point {
    u: Vec<f64>,
    onset: f64,
}

/// What a converged fit gives: the point, its cost, `JᵀJ` there (variables `u`, then
/// the onset when fitted) and the iterations taken.
struct Converged {
    at: Point,
    cost: f64,
    iterations: usize,
    converged: bool,
}

/// One Levenberg–Marquardt fit of `params` from `start`, the onset fitted with them
/// when `fit_onset` (its sensitivity from the same forward equations), kept within
/// `bracket`.
fn fit_from(
    pb: &Problem,
    sim: &mut Simulator,
    params: &[ParamId],
    nominal: &[f64],
    start: Point,
    fit_onset: bool,
    bracket: (f64, f64),
) -> Result<Converged, String> {
    let p = params.len();
    let q = p + usize::from(fit_onset);
    let cost_of = |e: &[f64]| e.iter().map(|v| v * v).sum::<f64>();
    let mut at = start;
    let mut run = pb.run(sim, params, &values_of(nominal, &at.u), at.onset)?;
    let mut e = pb.errors(&run);
    let mut cost = cost_of(&e);
    let mut lambda = 1e-3;
    let mut jtj;
    let mut iterations = 0;
    // The onset moves at most 10 sample intervals per step (its cost is smooth only
    // locally: the fault's effect is a transient).
    let max_dt = 10.0 / pb.rate();
    for it in 0..MAX_ITERATIONS {
        iterations = it + 1;
        // Tuned to `at` again (a rejected trial retuned it): the sensitivities of `run`.
        pb.tune(sim, params, &values_of(nominal, &at.u), at.onset)?;
        let jac = error_jacobian(pb, sim, &run, params, nominal, &at.u, fit_onset)?;
        jtj = normal_matrix(&jac);
        let grad: Vec<f64> = (0..q)
            .map(|a| jac[a].iter().zip(&e).map(|(x, y)| x * y).sum())
            .collect();
        let mut improved = false;
        for _ in 0..12 {
            let mut m = jtj.clone();
            for a in 0..q {
                m[a * q + a] += lambda * jtj[a * q + a].max(1e-12);
            }
            let Some(step) = solve(m, grad.iter().map(|g| -g).collect(), q) else {
                lambda *= 10.0;
                continue;
            };
            // Bounded steps: a factor of e² per parameter, 10 samples of onset.
            let mut scale = step[..p].iter().fold(1.0f64, |a, s| a.max(s.abs() / 2.0));
            if fit_onset {
                scale = scale.max(step[p].abs() / max_dt);
            }
            let mut trial = at.clone();
            for (u, st) in trial.u.iter_mut().zip(&step) {
                *u += st / scale;
            }
            if fit_onset {
                trial.onset = (at.onset + step[p] / scale).clamp(bracket.0, bracket.1);
            }
            match pb.run(sim, params, &values_of(nominal, &trial.u), trial.onset) {
                Ok(r2) => {
                    let e2 = pb.errors(&r2);
                    let c2 = cost_of(&e2);
                    if c2.is_finite() && c2 < cost {
                        let small = (cost - c2) <= 1e-10 * cost
                            || step.iter().take(p).all(|s| s.abs() / scale < 1e-8)
                                && (!fit_onset
                                    || (trial.onset - at.onset).abs() < 1e-3 / pb.rate());
                        at = trial;
                        e = e2;
                        cost = c2;
                        run = r2;
                        lambda = (lambda / 3.0).max(1e-9);
                        improved = true;
                        if small {
                            return Ok(Converged {
                                at,
                                cost,
                                iterations,
                                converged: true,
                            });
                        }
                        break;
                    }
                    lambda *= 4.0;
                }
                Err(_) => lambda *= 4.0,
            }
        }
        if !improved {
            // No step lowers the cost: a (local) minimum.
            return Ok(Converged {
                at,
                cost,
                iterations,
                converged: true,
            });
        }
    }
    Ok(Converged {
        at,
        cost,
        iterations,
        converged: false,
    })
}

/// The Jacobian of the noise-scaled errors of `run` (a run of `sim`, tuned to `u`), one
/// column per variable: `−(∂ŷ/∂v)/σ`, with `∂θ/∂u = θ` on the log scale; the onset's
/// column last when `with_onset`.
fn error_jacobian(
    pb: &Problem,
    sim: &Simulator,
    run: &bgfdi_sim::SimResult,
    params: &[ParamId],
    nominal: &[f64],
    u: &[f64],
    with_onset: bool,
) -> Result<Vec<Vec<f64>>, String> {
    let p = params.len();
    let theta = values_of(nominal, u);
    let s = sim
        .output_sensitivities(run, params, with_onset)
        .map_err(|e| e.to_string())?;
    Ok(s.iter()
        .enumerate()
        .map(|(j, sj)| {
            let chain = if j < p && nominal[j] != 0.0 {
                theta[j]
            } else {
                1.0
            };
            sj.iter()
                .enumerate()
                .flat_map(|(k, sk)| sk.iter().map(move |v| -v * chain / pb.sigma[k]))
                .collect()
        })
        .collect())
}

/// `JᵀJ` (row-major) of the Jacobian's columns.
fn normal_matrix(cols: &[Vec<f64>]) -> Vec<f64> {
    let q = cols.len();
    let mut m = vec![0.0; q * q];
    for a in 0..q {
        for b in 0..q {
            m[a * q + b] = cols[a].iter().zip(&cols[b]).map(|(x, y)| x * y).sum();
        }
    }
    m
}

/// `JᵀJ` of the noise-scaled errors at `at` (variables `u`, then the onset when
/// `with_onset`), and the errors there.
fn jtj_at(
    pb: &Problem,
    sim: &mut Simulator,
    params: &[ParamId],
    nominal: &[f64],
    at: &Point,
    with_onset: bool,
) -> Result<(Vec<f64>, Vec<f64>), String> {
    let run = pb.run(sim, params, &values_of(nominal, &at.u), at.onset)?;
    let jac = error_jacobian(pb, sim, &run, params, nominal, &at.u, with_onset)?;
    let jtj = normal_matrix(&jac);
    Ok((jtj, pb.errors(&run)))
}

/// Golden-section search of the onset within 10 sample intervals of the best fit's, the
/// parameters fitted at each point (from the best so far): the cost is sharp in the onset
/// where a large fault starts (the joint step can stall a sample or two off), and smooth
/// enough within those samples for the section to close on it.
fn refine_onset(
    pb: &Problem,
    sim: &mut Simulator,
    params: &[ParamId],
    nominal: &[f64],
    bracket: (f64, f64),
    best: &mut Option<Converged>,
) {
    let Some(b) = best.as_ref() else { return };
    let h = 1.0 / pb.rate();
    let (mut a, mut c) = (
        (b.at.onset - 10.0 * h).max(bracket.0),
        (b.at.onset + 10.0 * h).min(bracket.1),
    );
    let mut eval = |t0: f64, best: &mut Option<Converged>| -> f64 {
        let u = best
            .as_ref()
            .map_or(vec![0.0; params.len()], |b| b.at.u.clone());
        let start = Point { u, onset: t0 };
        match fit_from(pb, sim, params, nominal, start, false, bracket) {
            Ok(r) => {
                let cost = r.cost;
                if best.as_ref().is_none_or(|b| cost < b.cost) {
                    *best = Some(r);
                }
                cost
            }
            Err(_) => f64::INFINITY,
        }
    };
    let g = 0.618_033_988_75;
    let (mut x1, mut x2) = (c - g * (c - a), a + g * (c - a));
    let (mut f1, mut f2) = (eval(x1, best), eval(x2, best));
    for _ in 0..10 {
        if c - a < 0.2 * h {
            break;
        }
        if f1 < f2 {
            c = x2;
            (x2, f2) = (x1, f1);
            x1 = c - g * (c - a);
            f1 = eval(x1, best);
        } else {
            a = x1;
            (x1, f1) = (x2, f2);
            x2 = a + g * (c - a);
            f2 = eval(x2, best);
        }
    }
}

/// Starting points far from the nominal values: every parameter 10⁻³ or 10³ times it, in
/// every combination (at most 2⁴; used for single parameters).
fn far_starts(p: usize) -> Vec<Vec<f64>> {
    let far = 1e3f64.ln();
    let p = p.min(4);
    (0..1usize << p)
        .map(|bits| {
            (0..p)
                .map(|j| if bits >> j & 1 == 1 { far } else { -far })
                .collect()
        })
        .collect()
}

/// Fit a candidate (its parameters jointly), the onset fixed or fitted with them from a
/// few starts within `bracket`.
fn fit(
    pb: &Problem,
    mode: Option<&Fault>,
    params: &[ParamId],
    onset: Option<f64>,
    bracket: (f64, f64),
    warm: Option<&[f64]>,
    thorough: bool,
) -> Result<Fit, String> {
    let p = params.len();
    let nominal: Vec<f64> = params.iter().map(|&j| pb.model.params[j].value).collect();
    let mut sim = pb.simulator(mode, params)?;
    let mut best: Option<Converged> = None;
    // A start that fails is not fatal while another one succeeds; the last failure is
    // the error when none does.
    let last_error = std::cell::RefCell::new(None::<String>);
    let keep = |c: Result<Converged, String>, best: &mut Option<Converged>| match c {
        Ok(c) => {
            if best.as_ref().is_none_or(|b| c.cost < b.cost) {
                *best = Some(c);
            }
        }
        Err(e) => *last_error.borrow_mut() = Some(e),
    };
    match onset {
        Some(t0) => {
            let start = Point {
                u: vec![0.0; p],
                onset: t0,
            };
            keep(
                fit_from(pb, &mut sim, params, &nominal, start, false, (t0, t0)),
                &mut best,
            );
        }
        None => {
            // The parameters first, at three onsets across the bracket; then both from
            // the best of them.
            let (lo, hi) = bracket;
            for f in [1.0, 0.5, 0.0] {
                let start = Point {
                    u: best
                        .as_ref()
                        .map(|b| b.at.u.clone())
                        .or_else(|| warm.map(<[f64]>::to_vec))
                        .unwrap_or_else(|| vec![0.0; p]),
                    onset: lo + f * (hi - lo),
                };
                keep(
                    fit_from(pb, &mut sim, params, &nominal, start, false, bracket),
                    &mut best,
                );
            }
            if let Some(b) = &best {
                let start = b.at.clone();
                keep(
                    fit_from(pb, &mut sim, params, &nominal, start, true, bracket),
                    &mut best,
                );
            }
            refine_onset(pb, &mut sim, params, &nominal, bracket, &mut best);
        }
    }
    // A fit that does not explain the record may sit where the outputs barely depend on
    // the parameters (a stiff spring made 10⁶ times softer changes nothing until it is
    // soft): start again from 10⁻³ and 10³ times the nominal values.
    let explained = |b: &Option<Converged>| {
        b.as_ref()
            .is_some_and(|b| (b.cost / pb.n() as f64).sqrt() <= EXPLAINED_RMS)
    };
    if thorough && !explained(&best) && p == 1 {
        let t0 = best
            .as_ref()
            .map_or(onset.unwrap_or(bracket.1), |b| b.at.onset);
        // The cost of a law's parameter can have a narrow basin (a backlash gap: ±10 %
        // around the truth, worse than nominal outside it): scan 1/100 to 100 times the
        // nominal value in 6 % steps, and start from the best point too.
        let mut scan_best: Option<(f64, f64)> = None;
        let steps = (2.0 * SCAN_DECADES * 10f64.ln() / SCAN_STEP.ln()).ceil() as usize;
        for i in 0..=steps {
            let u = -SCAN_DECADES * 10f64.ln() + i as f64 * SCAN_STEP.ln();
            let values = values_of(&nominal, &[u]);
            if let Ok(run) = pb.run(&mut sim, params, &values, t0) {
                let c: f64 = pb.errors(&run).iter().map(|v| v * v).sum();
                if c.is_finite() && scan_best.is_none_or(|b| c < b.1) {
                    scan_best = Some((u, c));
                }
            }
        }
        let mut starts = far_starts(p);
        starts.extend(scan_best.map(|(u, _)| vec![u]));
        for start in starts {
            let start = Point {
                u: start,
                onset: t0,
            };
            keep(
                fit_from(pb, &mut sim, params, &nominal, start, false, bracket),
                &mut best,
            );
        }
        if onset.is_none() {
            if let Some(b) = &best {
                let start = b.at.clone();
                keep(
                    fit_from(pb, &mut sim, params, &nominal, start, true, bracket),
                    &mut best,
                );
            }
        }
    }
    let Some(Converged {
        at,
        cost,
        iterations,
        converged,
        ..
    }) = best
    else {
        return Err(last_error
            .into_inner()
            .unwrap_or_else(|| "no start gave a fit".into()));
    };
    if !cost.is_finite() {
        return Err(format!("the fitted cost is not finite ({cost})"));
    }
    // JᵀJ at the final point, with the onset's column when it was estimated (a fixed-onset
    // refinement may have found the best point).
    let (jtj, errors) = jtj_at(pb, &mut sim, params, &nominal, &at, onset.is_none())?;
    let q = jtj.len().isqrt();
    let n = pb.n() as f64;
    // What the fit leaves that is not white noise (the model's and the simulation's own
    // error, correlated in time) carries less information than N samples would: the
    // variance grows by (1 + ρ)/(1 − ρ), ρ the lag-1 autocorrelation of the errors.
    let inflation = correlation_inflation(&errors, pb.y.len());
    let s2 = cost / (n - q as f64).max(1.0) * inflation;
    // cov = s² (JᵀJ)⁻¹, column by column.
    let mut sd = vec![f64::INFINITY; q];
    for (j, sdj) in sd.iter_mut().enumerate() {
        let mut e = vec![0.0; q];
        e[j] = 1.0;
        if let Some(col) = solve(jtj.clone(), e, q) {
            if col[j] >= 0.0 {
                *sdj = (s2 * col[j]).sqrt();
            }
        }
    }
    let theta = values_of(&nominal, &at.u);
    let estimates = (0..p)
        .map(|j| {
            let (v, w) = (theta[j], 1.96 * sd[j]);
            let ci95 = if nominal[j] != 0.0 {
                let (a, b) = (v * (-w).exp(), v * w.exp());
                [a.min(b), a.max(b)]
            } else {
                [v - w, v + w]
            };
            Estimate {
                parameter: pb.model.params[params[j]].name.clone(),
                value: v,
                nominal: nominal[j],
                ci95,
            }
        })
        .collect();
    let onset_ci95 = (q > p).then(|| [at.onset - 1.96 * sd[p], at.onset + 1.96 * sd[p]]);
    let joined = params
        .iter()
        .map(|&j| pb.model.params[j].name.as_str())
        .collect::<Vec<_>>()
        .join("+");
    Ok(Fit {
        name: match mode {
            Some(f) => format!("{}({joined})", f.name),
            None => joined,
        },
        onset: at.onset,
        onset_ci95,
        estimates,
        residual_rms: (cost / n).sqrt(),
        cost,
        iterations,
        converged,
    })
}

/// The hypotheses identification tries after isolation, from the decision `dec` on a
/// record:
///
/// * each parameter among the candidates, alone: the exact candidates and the top of the
///   graded ranking;
/// * when no single signature matches, the pairs of parameters that explain it together
///   (`Decision::pairs`);
/// * each fault mode of the model that touches a candidate and is more than one parameter
///   change (a replaced law, or several parameters), with its own parameters free: those it
///   sets or scales, and those its replaced laws introduce (read by the new law, not by the
///   element's nominal one). A fit within it starts from the mode's values.
///
/// Also gives the sensor candidates, apart: a bias is not a parameter.
pub fn hypotheses_after(
    d: &crate::Diagnoser,
    dec: &crate::Decision,
) -> (Vec<Hypothesis>, Vec<String>) {
    let m = &d.model;
    // The exact candidates and the top of the graded ranking: where a fault's expected
    // response in some residual is below its threshold, the exact match names the wrong
    // components (a K_m loss seen by r_i_m alone matches the winding's signature), and
    // the ranking keeps the right one among its tied best.
    let mut names: Vec<String> = dec.candidates.clone();
    for c in crate::top_candidates(&dec.ranking) {
        if !names.iter().any(|n| n == c) {
            names.push(c.to_string());
        }
    }
    let is_param = |n: &str| m.param(n).is_some();
    let sensors: Vec<String> = names.iter().filter(|n| !is_param(n)).cloned().collect();
    names.retain(|n| is_param(n));
    let mut out: Vec<Hypothesis> = names
        .iter()
        .map(|n| Hypothesis::parameters(&[n.as_str()]))
        .collect();
    if dec.candidates.is_empty() {
        for [p, q] in &dec.pairs {
            if is_param(p) && is_param(q) {
                out.push(Hypothesis::parameters(&[p.as_str(), q.as_str()]));
            }
        }
    }
    let touched: std::collections::BTreeSet<&str> =
        names.iter().chain(&sensors).map(String::as_str).collect();
    for f in &m.faults {
        if f.changes
            .iter()
            .any(|c| matches!(c, FaultChange::Sensor { .. }))
        {
            continue;
        }
        let comps = d.fault_components(&f.name);
        if !comps.iter().any(|c| touched.contains(c.as_str())) {
            continue;
        }
        let mut params: Vec<String> = Vec::new();
        let mut laws = 0;
        for c in &f.changes {
            match c {
                FaultChange::SetParam { param, .. } | FaultChange::ScaleParam { param, .. } => {
                    params.push(m.params[*param].name.clone())
                }
                FaultChange::ReplaceLaw { element, law } => {
                    laws += 1;
                    let nominal: Vec<u32> = m.elements[*element]
                        .law
                        .as_ref()
                        .map(|l| m.pool.vars(l.expr))
                        .unwrap_or_default();
                    for v in m.pool.vars(law.expr) {
                        if let bgfdi_model::Sym::Param(p) = m.syms[v as usize] {
                            if !nominal.contains(&v) {
                                params.push(m.params[p].name.clone());
                            }
                        }
                    }
                }
                FaultChange::Sensor { .. } => {}
            }
        }
        params.sort();
        params.dedup();
        if params.is_empty() || (laws == 0 && params.len() < 2) {
            continue;
        }
        out.push(Hypothesis {
            mode: Some(f.name.clone()),
            parameters: params,
        });
    }
    (out, sensors)
}

/// A candidate to fit: parameters that change at the onset, fitted jointly, optionally
/// within one of the model's fault modes (its replaced laws and other changes applied
/// too): `backlash` with its gap `b_bl` free.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Hypothesis {
    pub mode: Option<String>,
    pub parameters: Vec<String>,
}

impl Hypothesis {
    /// How fits and reports name it: `R_w`, `R_w+R_fr`, `backlash(b_bl)`.
    pub fn name(&self) -> String {
        let joined = self.parameters.join("+");
        match &self.mode {
            Some(m) => format!("{m}({joined})"),
            None => joined,
        }
    }

    /// Parameters alone, fitted jointly.
    pub fn parameters(names: &[&str]) -> Hypothesis {
        Hypothesis {
            mode: None,
            parameters: names.iter().map(|n| n.to_string()).collect(),
        }
    }
}

/// Identify each candidate from the record `t`, `y` (the model's sensors, in model order,
/// measured).
pub fn identify(
    model: &Model,
    t: &[f64],
    y: &[Vec<f64>],
    candidates: &[Hypothesis],
    opts: &IdentifyOptions,
) -> Result<Identification, IdentifyError> {
    let rate = record_rate(t)?;
    let read = bgfdi_sim::feedback_sensors(model);
    if !read.is_empty() {
        let names: Vec<&str> = read
            .iter()
            .map(|&k| model.sensors[k].name.as_str())
            .collect();
        return Err(IdentifyError::ClosedLoop(names.join(", ")));
    }
    if model.sensors.is_empty() {
        return Err(IdentifyError::Record(
            "cannot be fitted: the model has no sensors".into(),
        ));
    }
    if y.len() != model.sensors.len() || y.iter().any(|c| c.len() != t.len()) {
        return Err(IdentifyError::Record(format!(
            "has {} sensor columns of the model's {}, or columns of another length than t",
            y.len(),
            model.sensors.len()
        )));
    }
    for (k, c) in y.iter().enumerate() {
        if let Some(i) = c.iter().position(|v| !v.is_finite()) {
            return Err(IdentifyError::Record(format!(
                "has a non-finite value of sensor `{}` at t = {} s (sample {i})",
                model.sensors[k].name, t[i]
            )));
        }
    }
    if candidates.is_empty() {
        return Err(IdentifyError::NoCandidate(
            "name the parameters to estimate".into(),
        ));
    }
    if let Some(t0) = opts.onset {
        if !(t0 > t[0] && t0 < t[t.len() - 1]) {
            return Err(IdentifyError::Record(format!(
                "runs from {} s to {} s: the onset {t0} s must lie inside it",
                t[0],
                t[t.len() - 1]
            )));
        }
    }
    let mut groups: Vec<Vec<ParamId>> = Vec::new();
    let mut modes: Vec<Option<&Fault>> = Vec::new();
    for c in candidates {
        let mut ids = Vec::new();
        for name in &c.parameters {
            ids.push(
                model
                    .param(name)
                    .ok_or_else(|| IdentifyError::UnknownParameter(name.clone()))?,
            );
        }
        let mode = match &c.mode {
            Some(m) => {
                let f = model
                    .fault(m)
                    .ok_or_else(|| IdentifyError::UnknownMode(m.clone()))?;
                // The fits compare the true outputs: a mode's sensor faults would be
                // applied to nothing.
                if f.changes
                    .iter()
                    .any(|c| matches!(c, FaultChange::Sensor { .. }))
                {
                    return Err(IdentifyError::NoCandidate(format!(
                        "fault mode `{m}` faults a sensor, and a sensor fault is not fitted (only parameters are)"
                    )));
                }
                Some(f)
            }
            None => None,
        };
        if ids.is_empty() {
            return Err(IdentifyError::NoCandidate(format!(
                "{}no parameter to estimate",
                c.mode
                    .as_ref()
                    .map(|m| format!("fault mode `{m}`: "))
                    .unwrap_or_default()
            )));
        }
        groups.push(ids);
        modes.push(mode);
    }
    let t_end = t[t.len() - 1];
    let mut sim = opts.sim.clone();
    sim.t_end = t_end;
    sim.rate = rate;
    sim.noise = 0.0;
    sim.noise_sigma = None;
    let sigma = noise_floor(y);
    for (k, s) in sigma.iter().enumerate() {
        if *s <= f64::MIN_POSITIVE {
            return Err(IdentifyError::Record(format!(
                "has sensor `{}` at 0 throughout: its noise floor, the weight of its errors, cannot be formed",
                model.sensors[k].name
            )));
        }
    }
    let pb = Problem {
        model,
        y,
        sigma,
        opts: sim,
    };
    // The nominal model's error, and where it leaves the noise: the first sample from
    // which the mean of the squared error over 5 ms exceeds 4 (1 for noise alone).
    let mut nominal_sim = pb.simulator(None, &[]).map_err(IdentifyError::Simulation)?;
    let nominal = pb
        .run(&mut nominal_sim, &[], &[], 0.0)
        .map_err(IdentifyError::Simulation)?;
    let e = pb.errors(&nominal);
    let ns = t.len();
    let window = ((0.005 * rate).round() as usize).max(1);
    let mut per_sample = vec![0.0; ns];
    for k in 0..y.len() {
        for i in 0..ns {
            per_sample[i] += e[k * ns + i].powi(2) / y.len() as f64;
        }
    }
    let mut deviation = None;
    let mut acc: f64 = per_sample[..window.min(ns)].iter().sum();
    for i in 0..ns.saturating_sub(window) {
        if acc / window as f64 > 4.0 {
            deviation = Some(t[i]);
            break;
        }
        acc += per_sample[i + window] - per_sample[i];
    }
    let nominal_rms = (e.iter().map(|v| v * v).sum::<f64>() / e.len() as f64).sqrt();
    // The window's mean rises from its first sample on: the onset may be up to a window
    // after the time found.
    let dev = deviation.unwrap_or(t_end);
    // Never at or before the first sample: a fault there is the initial state's.
    let bracket = (
        (dev - 0.1).max(t[1]),
        (dev + window as f64 / rate).min(t_end).max(t[1]),
    );
    // Within a fault mode, start from its own values of the parameters it changes.
    let warm_of = |g: &[ParamId], mode: Option<&Fault>| -> Option<Vec<f64>> {
        mode.map(|f| {
            g.iter()
                .map(|&j| {
                    let nom = model.params[j].value;
                    f.changes
                        .iter()
                        .find_map(|c| match c {
                            FaultChange::ScaleParam { param, factor } if *param == j => {
                                Some(u_of(nom, nom * factor))
                            }
                            FaultChange::SetParam { param, value } if *param == j => {
                                Some(u_of(nom, *value))
                            }
                            _ => None,
                        })
                        .unwrap_or(0.0)
                })
                .collect()
        })
    };
    // Local fits of every hypothesis, in parallel; then, if none explains the record, the
    // single parameters again with restarts and a scan.
    use rayon::prelude::*;
    let fit_all = |idx: &[usize], thorough: bool| -> Result<Vec<Fit>, IdentifyError> {
        idx.par_iter()
            .map(|&i| {
                let warm = warm_of(&groups[i], modes[i]);
                fit(
                    &pb,
                    modes[i],
                    &groups[i],
                    opts.onset,
                    bracket,
                    warm.as_deref(),
                    thorough,
                )
                .map_err(|e| IdentifyError::Simulation(format!("{}: {e}", candidates[i].name())))
            })
            .collect()
    };
    let all: Vec<usize> = (0..groups.len()).collect();
    let mut fits = fit_all(&all, false)?;
    if !fits.iter().any(|f| f.residual_rms <= EXPLAINED_RMS) {
        let singles: Vec<usize> = all
            .iter()
            .copied()
            .filter(|&i| groups[i].len() == 1)
            .collect();
        for (i, f) in singles.iter().zip(fit_all(&singles, true)?) {
            if f.cost < fits[*i].cost {
                fits[*i] = f;
            }
        }
    }
    // Multiple faults: when no single candidate explains the record, pairs of them.
    let singles: Vec<ParamId> = groups
        .iter()
        .zip(&modes)
        .filter(|(g, m)| g.len() == 1 && m.is_none())
        .map(|(g, _)| g[0])
        .collect();
    let mut pairs_tried = false;
    if !fits.iter().any(|f| f.residual_rms <= EXPLAINED_RMS) && singles.len() >= 2 {
        let mut pairs = Vec::new();
        for (i, &a) in singles.iter().enumerate() {
            for &b in &singles[i + 1..] {
                if !groups
                    .iter()
                    .any(|g| g.len() == 2 && g.contains(&a) && g.contains(&b))
                {
                    pairs.push(vec![a, b]);
                }
            }
        }
        pairs.truncate(MAX_PAIRS);
        pairs_tried = !pairs.is_empty();
        // Each pair starts from its members' single fits.
        let single_u = |id: ParamId| -> f64 {
            let name = &model.params[id].name;
            fits.iter()
                .find(|f: &&Fit| f.name == *name)
                .map_or(0.0, |f| u_of(f.estimates[0].nominal, f.estimates[0].value))
        };
        let mut more = Vec::new();
        for g in &pairs {
            let warm: Vec<f64> = g.iter().map(|&id| single_u(id)).collect();
            more.push(
                fit(&pb, None, g, opts.onset, bracket, Some(&warm), false)
                    .map_err(IdentifyError::Simulation)?,
            );
        }
        fits.extend(more);
    }
    fits.sort_by(|a, b| a.cost.total_cmp(&b.cost));
    let best_cost = fits[0].cost;
    let best = fits
        .iter()
        .filter(|f| f.cost - best_cost <= COST_TIE)
        .map(|f| f.name.clone())
        .collect();
    let explained = fits[0].residual_rms <= EXPLAINED_RMS;
    Ok(Identification {
        explained,
        pairs_tried,
        nominal_rms,
        deviation_time: deviation,
        sigma: pb.sigma,
        fits,
        best,
    })
}
