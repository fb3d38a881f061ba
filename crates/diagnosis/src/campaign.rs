//! Threshold calibration and Monte-Carlo campaigns over seeds, in parallel (rayon). Results
//! are collected in seed order, so they do not depend on the number of threads.

use crate::{
    decide_adaptive, excursions, Decision, DecisionSettings, Diagnoser, ResidualThreshold,
    Thresholds,
};
use bgfdi_sim::SimError;
use rayon::prelude::*;

/// Options of [`calibrate`].
#[derive(Clone, Debug)]
pub struct CalibrationOptions {
    pub runs: usize,
    pub noise: f64,
    pub t_end: f64,
    pub rate: f64,
    pub margin: f64,
    /// Seeds `seed0 .. seed0 + runs` (campaigns use other seeds by default).
    pub seed0: u64,
    pub decision: DecisionSettings,
    /// Choose each residual's design (filter cut-off, observer time constant) from a grid
    /// around the residual settings, by the fault-to-threshold ratio of the fault modes
    /// it must see ([`choose_designs`]); otherwise every residual keeps the settings.
    pub auto_design: bool,
    /// Designs fixed by the user, `(residual, filter_hz, observer_tau_s)`: not searched.
    pub fixed: Vec<(String, f64, f64)>,
}

impl Default for CalibrationOptions {
    fn default() -> Self {
        CalibrationOptions {
            runs: crate::DEFAULT_CAL_RUNS,
            noise: 0.01,
            t_end: 2.0,
            rate: 10_000.0,
            margin: 1.5,
            seed0: 1_000_000,
            decision: DecisionSettings::default(),
            auto_design: false,
            fixed: Vec::new(),
        }
    }
}

/// A fault-to-threshold ratio a design must reach before a faster one is preferred to it.
pub const DESIGN_TARGET_RATIO: f64 = 4.0;

/// Largest response, relative to the threshold, a design may give to a fault mode that the
/// FSM says the residual does not see (a leak above a quarter of the threshold rules it out: with noise on top it would alarm).
pub const DESIGN_LEAK_RATIO: f64 = 0.25;

/// The candidate designs of a residual: filter cut-offs `f, f/4, f/20` (those the sample
/// rate supports) and, for relations with integrated states, observer time constants
/// `τ, τ/4, τ/20`.
fn design_grid(d: &Diagnoser, integrates: bool, rate: f64) -> Vec<crate::ResidualSettings> {
    let s = d.settings;
    let mut out = Vec::new();
    for fd in [1.0, 4.0, 20.0] {
        let f = s.filter_hz / fd;
        if 20.0 * f > rate {
            continue;
        }
        let taus: &[f64] = if integrates {
            &[1.0, 4.0, 20.0]
        } else {
            &[1.0]
        };
        for td in taus {
            out.push(crate::ResidualSettings {
                filter_hz: f,
                observer_tau_s: s.observer_tau_s / td,
                ..s
            });
        }
    }
    out
}

/// A candidate design: its settings, its smallest ratio (and that fault mode), its leak.
type Evaluated = (crate::ResidualSettings, Option<(f64, String)>, f64);

/// The outcome of the design search for one residual.
#[derive(Clone, Debug)]
pub struct DesignChoice {
    pub design: crate::ResidualSettings,
    /// Smallest fault-to-threshold ratio over the fault modes the residual must see, and
    /// that fault mode (none when it must see none).
    pub score: Option<(f64, String)>,
    /// Largest ratio over the fault modes it must not see.
    pub leak: f64,
    pub why: String,
}

/// Choose each residual's design: for every candidate of [`design_grid`], thresholds from
/// the fault-free noisy runs `normal` and responses from one noise-free run per fault mode
/// (`faults`); the score of a design is the smallest `peak |r_k| / threshold` over the
/// fault modes whose FSM signature includes `k`, its leak the largest over the others.
/// Among designs with a leak below [`DESIGN_LEAK_RATIO`], the fastest (highest cut-off,
/// then the slowest observer) reaching [`DESIGN_TARGET_RATIO`] is chosen, else the best
/// score. A residual that must see no fault mode keeps the settings.
pub fn choose_designs(
    d: &Diagnoser,
    normal: &[bgfdi_sim::SimResult],
    faults: &[(String, bgfdi_sim::SimResult)],
    margin: f64,
    rate: f64,
) -> Result<Vec<DesignChoice>, RunError> {
    let ns = d.dbg.residuals.len();
    let expected: Vec<Vec<u8>> = faults
        .iter()
        .map(|(f, _)| d.fsm.predicted(&d.fault_components(f)))
        .collect();
    let mut choices = Vec::with_capacity(ns);
    for k in 0..ns {
        let grid = design_grid(d, d.compiled().integrates[k], rate);
        let mut evaluated: Vec<Evaluated> = Vec::new();
        for g in &grid {
            let mut probe = d.clone();
            probe.designs[k] = *g;
            let b = probe.blanking(0.0);
            let thr: Result<Vec<f64>, RunError> = normal
                .par_iter()
                .map(|run| {
                    let r = probe.residuals(&run.t, &run.sensors)?;
                    Ok(excursions(&run.t, &r, &b)[k])
                })
                .collect();
            let thr = margin * thr?.into_iter().fold(0.0, f64::max);
            let mut score: Option<(f64, String)> = None;
            let mut leak = 0.0f64;
            for ((name, run), exp) in faults.iter().zip(&expected) {
                if exp.iter().all(|e| *e == 0) {
                    continue;
                }
                let r = probe.residuals(&run.t, &run.sensors)?;
                let tf = run.fault_time.unwrap_or(0.0);
                let ratio =
                    crate::excursions_after(&run.t, &r, &b, tf)[k] / thr.max(f64::MIN_POSITIVE);
                if exp[k] == 1 {
                    if score.as_ref().is_none_or(|(s, _)| ratio < *s) {
                        score = Some((ratio, name.clone()));
                    }
                } else {
                    leak = leak.max(ratio);
                }
            }
            evaluated.push((*g, score, leak));
        }
        let feasible: Vec<&Evaluated> = evaluated
            .iter()
            .filter(|e| e.2 < DESIGN_LEAK_RATIO)
            .collect();
        let pick = if evaluated.iter().all(|e| e.1.is_none()) {
            None
        } else {
            let fast_enough = feasible
                .iter()
                .filter(|e| e.1.as_ref().is_some_and(|(s, _)| *s >= DESIGN_TARGET_RATIO))
                .max_by(|a, b| {
                    (a.0.filter_hz, a.0.observer_tau_s)
                        .partial_cmp(&(b.0.filter_hz, b.0.observer_tau_s))
                        .unwrap_or(std::cmp::Ordering::Equal)
                });
            fast_enough
                .or_else(|| {
                    feasible.iter().max_by(|a, b| {
                        let sa = a.1.as_ref().map_or(0.0, |x| x.0);
                        let sb = b.1.as_ref().map_or(0.0, |x| x.0);
                        sa.total_cmp(&sb)
                    })
                })
                .copied()
        };
        choices.push(match pick {
            Some((g, score, leak)) => DesignChoice {
                design: *g,
                score: score.clone(),
                leak: *leak,
                why: match score {
                    Some((s, f)) => format!(
                        "auto: fault/threshold {s:.3} (weakest: {f}), leak {leak:.3}, over {} designs",
                        evaluated.len()
                    ),
                    None => "auto".into(),
                },
            },
            None => DesignChoice {
                design: d.settings,
                score: None,
                leak: 0.0,
                why: if evaluated.iter().all(|e| e.1.is_none()) {
                    "default: no fault mode of the model is expected in this residual".into()
                } else {
                    format!("default: every candidate design leaks a fault mode outside the signature above {DESIGN_LEAK_RATIO} of its threshold")
                },
            },
        });
    }
    Ok(choices)
}

/// Thresholds from `runs` fault-free noisy simulations: `margin ×` the largest `|r|` seen
/// after the warm-up, per residual; with `auto_design`, after choosing each residual's
/// design ([`choose_designs`], which also simulates one noise-free run per fault mode).
pub fn calibrate(
    d: &Diagnoser,
    o: &CalibrationOptions,
    progress: &(dyn Fn() + Sync),
) -> Result<Thresholds, RunError> {
    o.validate()?;
    // Runs shorter than the residuals' warm-up would calibrate thresholds from nothing.
    let w = d.slowest_design().warmup_s();
    if o.t_end.is_nan() || o.t_end < 2.0 * w {
        return Err(RunError::Design(format!(
            "calibration runs of {} s are too short: the residuals need {w:.4} s of warm-up plus as much again, so give runs (t_end) of at least {:.4} s",
            o.t_end,
            2.0 * w
        )));
    }
    let sigma = d.noise_sigmas(o.noise, o.t_end, o.rate)?;
    let normal: Result<Vec<bgfdi_sim::SimResult>, RunError> = (0..o.runs)
        .into_par_iter()
        .map(|i| {
            let run = d.simulate_with_sigma(None, &sigma, o.seed0 + i as u64, o.t_end, o.rate)?;
            progress();
            Ok(run)
        })
        .collect();
    let normal = normal?;
    let mut designed = d.clone();
    let mut why: Vec<String> = vec!["default".into(); d.dbg.residuals.len()];
    if o.auto_design {
        let faults: Result<Vec<(String, bgfdi_sim::SimResult)>, RunError> = d
            .model
            .faults
            .par_iter()
            .filter(|f| f.time < o.t_end)
            .map(|f| {
                Ok((
                    f.name.clone(),
                    d.simulate_with_sigma(
                        Some(&f.name),
                        &vec![0.0; sigma.len()],
                        0,
                        o.t_end,
                        o.rate,
                    )?,
                ))
            })
            .collect();
        let choices = choose_designs(d, &normal, &faults?, o.margin, o.rate)?;
        for (k, c) in choices.into_iter().enumerate() {
            designed.designs[k] = c.design;
            why[k] = c.why;
        }
    }
    for (name, f, tau) in &o.fixed {
        let Some(k) = d.dbg.residuals.iter().position(|r| &r.name == name) else {
            return Err(RunError::Design(format!(
                "no residual `{name}`; the residuals are {}",
                d.dbg
                    .residuals
                    .iter()
                    .map(|r| r.name.as_str())
                    .collect::<Vec<_>>()
                    .join(", ")
            )));
        };
        designed.designs[k] = crate::ResidualSettings {
            filter_hz: *f,
            observer_tau_s: *tau,
            ..d.settings
        };
        why[k] = "user".into();
    }
    // Designs chosen or fixed above may be slower than the default.
    let w = designed.slowest_design().warmup_s();
    if o.t_end.is_nan() || o.t_end < 2.0 * w {
        return Err(RunError::Design(format!(
            "calibration runs of {} s are too short for the residual designs (slowest warm-up {w:.4} s): give runs (t_end) of at least {:.4} s",
            o.t_end,
            2.0 * w
        )));
    }
    let b = designed.blanking(0.0);
    let exc: Result<Vec<Vec<f64>>, RunError> = normal
        .par_iter()
        .map(|run| {
            let r = designed.residuals(&run.t, &run.sensors)?;
            Ok(excursions(&run.t, &r, &b))
        })
        .collect();
    let exc = exc?;
    let residuals: Vec<ResidualThreshold> = d
        .dbg
        .residuals
        .iter()
        .enumerate()
        .map(|(k, r)| {
            let m = exc.iter().map(|e| e[k]).fold(0.0, f64::max);
            ResidualThreshold {
                name: r.name.clone(),
                threshold: o.margin * m,
                max_excursion: m,
            }
        })
        .collect();
    // A threshold that is not a finite positive number cannot be trusted: an error, never
    // a stored value (a diverging residual, a residual identically zero).
    if let Some(r) = residuals
        .iter()
        .find(|r| !(r.threshold.is_finite() && r.threshold > 0.0))
    {
        return Err(RunError::Design(format!(
            "the calibrated threshold of `{}` is {:e}: its largest fault-free excursion over {} runs is {:e}, which gives no usable threshold (a residual identically 0 needs noise on its sensors; a huge one is a diverging relation)",
            r.name, r.threshold, o.runs, r.max_excursion
        )));
    }
    // Sensitivities over a nominal noise-free run, with the chosen designs.
    let nominal = d.simulate_with_sigma(None, &vec![0.0; sigma.len()], 0, o.t_end, o.rate)?;
    let sensitivity = designed
        .sensitivity_rms(&nominal.t, &nominal.sensors)
        .unwrap_or_default();
    let designs = designed
        .designs
        .iter()
        .zip(&d.dbg.residuals)
        .zip(why)
        .map(|((g, r), why)| crate::ResidualDesign {
            residual: r.name.clone(),
            filter_hz: g.filter_hz,
            observer_tau_s: g.observer_tau_s,
            chosen: why,
        })
        .collect();
    Ok(Thresholds {
        model: d.model.name.clone(),
        model_hash: d.model_hash.clone(),
        residual_settings: d.settings,
        decision: o.decision,
        rule: format!(
            "threshold = {} x max |r| over {} fault-free runs at {} noise, after the warm-up",
            o.margin, o.runs, o.noise
        ),
        margin: o.margin,
        runs: o.runs,
        noise: o.noise,
        sensor_noise: d
            .model
            .sensors
            .iter()
            .zip(&sigma)
            .map(|(s, &sigma)| crate::SensorNoise {
                sensor: s.name.clone(),
                sigma,
                source: if s.noise.is_some() {
                    "declared"
                } else {
                    "relative"
                }
                .into(),
            })
            .collect(),
        t_end: o.t_end,
        rate: o.rate,
        residuals,
        designs,
        sensitivity,
    })
}

/// Options of [`campaign`].
#[derive(Clone, Debug)]
pub struct CampaignOptions {
    pub runs: usize,
    pub noise: f64,
    pub t_end: f64,
    pub rate: f64,
    pub seed0: u64,
    /// Monte-Carlo plants: each run's plant draws the parameters that declare an
    /// uncertainty within it ([`Diagnoser::mismatched_plant`]); the diagnoser keeps the
    /// nominal model.
    pub mismatch: bool,
}

impl Default for CampaignOptions {
    fn default() -> Self {
        CampaignOptions {
            runs: 100,
            noise: 0.01,
            t_end: 2.0,
            rate: 10_000.0,
            seed0: 1,
            mismatch: false,
        }
    }
}

/// One run of a campaign.
#[derive(Clone, Debug, serde::Serialize)]
pub struct RunOutcome {
    pub scenario: String,
    pub seed: u64,
    pub fault_time: Option<f64>,
    pub decision: Decision,
}

/// Metrics of one scenario over its runs.
#[derive(Clone, Debug, serde::Serialize)]
pub struct ScenarioMetrics {
    pub scenario: String,
    pub runs: usize,
    pub injected: Vec<String>,
    /// Signature the FSM predicts for the injected components.
    pub expected_coherence: Vec<u8>,
    /// Runs with an alarm at or after the fault time (fault scenarios).
    pub detection_rate: f64,
    /// Runs with an alarm before the fault time (or any alarm, for normal operation).
    pub false_alarm_rate: f64,
    pub mean_delay_s: Option<f64>,
    pub worst_delay_s: Option<f64>,
    /// Runs whose coherence vector equals the expected one.
    pub correct_coherence_rate: f64,
    /// Runs whose candidates include every injected component.
    pub correct_isolation_rate: f64,
    /// Graded isolation ([`crate::grade`]): the only top-ranked candidate is injected.
    pub correct_unique_rate: f64,
    /// An injected component among several top-ranked candidates.
    pub correct_among_several_rate: f64,
    /// Neither (no alarm, unknown, or wrong top candidates).
    pub wrong_rate: f64,
}

/// Simulate every scenario (`None` is normal operation) over `runs` seeds and evaluate.
pub fn campaign(
    d: &Diagnoser,
    th: &Thresholds,
    scenarios: &[Option<String>],
    o: &CampaignOptions,
    progress: &(dyn Fn() + Sync),
) -> Result<(Vec<ScenarioMetrics>, Vec<RunOutcome>), RunError> {
    o.validate()?;
    let mut seen = std::collections::BTreeSet::new();
    if let Some(s) = scenarios.iter().find(|s| !seen.insert(s.as_deref())) {
        return Err(crate::OptionError {
            field: "scenarios",
            message: format!(
                "has {} twice: each scenario is run once over the seeds",
                s.as_deref()
                    .map_or("normal operation".to_string(), |f| format!("`{f}`"))
            ),
        }
        .into());
    }
    let jobs: Vec<(usize, u64)> = (0..scenarios.len())
        .flat_map(|s| (0..o.runs).map(move |i| (s, o.seed0 + i as u64)))
        .collect();
    let thr: Vec<f64> = th.residuals.iter().map(|r| r.threshold).collect();
    let sigma = d.noise_sigmas(o.noise, o.t_end, o.rate)?;
    let mut adopted = d.clone();
    adopted
        .adopt(th)
        .map_err(|e| RunError::Design(e.to_string()))?;
    let d = &adopted;
    let iso = th.isolation_model(d);
    let outcomes: Result<Vec<RunOutcome>, RunError> = jobs
        .par_iter()
        .map(|&(s, seed)| {
            let sc = scenarios[s].as_deref();
            let run = if o.mismatch {
                let plant = d.mismatched_plant(seed);
                d.simulate_plant(&plant, sc, &sigma, seed, o.t_end, o.rate)?
            } else {
                d.simulate_with_sigma(sc, &sigma, seed, o.t_end, o.rate)?
            };
            let (r, bands) = d.residuals_and_bands(&run.t, &run.sensors)?;
            let dec = decide_adaptive(
                &run.t,
                &r,
                &thr,
                &bands,
                &th.decision,
                &d.blanking(0.0),
                &d.fsm,
                Some(&iso),
            );
            progress();
            Ok(RunOutcome {
                scenario: sc.unwrap_or("normal").to_string(),
                seed,
                fault_time: run.fault_time,
                decision: dec,
            })
        })
        .collect();
    let outcomes = outcomes?;
    let mut metrics = Vec::new();
    for (s, sc) in scenarios.iter().enumerate() {
        let name = sc.clone().unwrap_or_else(|| "normal".into());
        let runs: Vec<&RunOutcome> = outcomes.iter().filter(|r| r.scenario == name).collect();
        let _ = s;
        let injected = sc
            .as_deref()
            .map(|f| d.fault_components(f))
            .unwrap_or_default();
        let expected = d.fsm.predicted(&injected);
        let n = runs.len().max(1) as f64;
        let mut detected = 0usize;
        let mut false_alarm = 0usize;
        let mut delays = Vec::new();
        let mut coh_ok = 0usize;
        let mut iso_ok = 0usize;
        let mut graded = [0usize; 3];
        for r in &runs {
            let dec = &r.decision;
            match r.fault_time {
                Some(tf) => {
                    let before = dec.alarm_times.iter().flatten().any(|&a| a < tf);
                    if before {
                        false_alarm += 1;
                    }
                    let after: Vec<f64> = dec
                        .alarm_times
                        .iter()
                        .flatten()
                        .copied()
                        .filter(|&a| a >= tf)
                        .collect();
                    if let Some(first) = after.iter().copied().reduce(f64::min) {
                        detected += 1;
                        delays.push(first - tf);
                    }
                }
                None => {
                    if dec.detection_time.is_some() {
                        false_alarm += 1;
                    }
                }
            }
            if dec.coherence == expected {
                coh_ok += 1;
            }
            if sc.is_some() {
                graded[match crate::grade(&dec.ranking, &injected) {
                    crate::Graded::CorrectUnique => 0,
                    crate::Graded::CorrectAmongSeveral => 1,
                    crate::Graded::Wrong => 2,
                }] += 1;
            }
            if !injected.is_empty() && injected.iter().all(|c| dec.candidates.contains(c)) {
                iso_ok += 1;
            }
        }
        if sc.is_none() {
            // Normal operation: "correct" means no alarm at all.
            iso_ok = runs
                .iter()
                .filter(|r| r.decision.detection_time.is_none())
                .count();
        }
        metrics.push(ScenarioMetrics {
            scenario: name,
            runs: runs.len(),
            injected,
            expected_coherence: expected,
            detection_rate: detected as f64 / n,
            false_alarm_rate: false_alarm as f64 / n,
            mean_delay_s: if delays.is_empty() {
                None
            } else {
                Some(delays.iter().sum::<f64>() / delays.len() as f64)
            },
            worst_delay_s: delays.iter().copied().reduce(f64::max),
            correct_coherence_rate: coh_ok as f64 / n,
            correct_isolation_rate: iso_ok as f64 / n,
            correct_unique_rate: graded[0] as f64 / n,
            correct_among_several_rate: graded[1] as f64 / n,
            wrong_rate: graded[2] as f64 / n,
        });
    }
    Ok((metrics, outcomes))
}

/// Why a calibration or campaign run failed: its simulation, or its residuals.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    #[error(transparent)]
    Sim(#[from] SimError),
    #[error(transparent)]
    Residual(#[from] crate::ResidualError),
    #[error("{0}")]
    Design(String),
    #[error(transparent)]
    Options(#[from] crate::OptionError),
}

impl miette::Diagnostic for RunError {
    fn code<'a>(&'a self) -> Option<Box<dyn std::fmt::Display + 'a>> {
        match self {
            RunError::Sim(e) => e.code(),
            RunError::Residual(e) => e.code(),
            RunError::Design(_) => Some(Box::new("bgfdi::design")),
            RunError::Options(e) => e.code(),
        }
    }
    fn related<'a>(&'a self) -> Option<Box<dyn Iterator<Item = &'a dyn miette::Diagnostic> + 'a>> {
        match self {
            RunError::Sim(e) => e.related(),
            _ => None,
        }
    }
}
