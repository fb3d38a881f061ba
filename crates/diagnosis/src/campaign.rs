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
}

impl Default for CalibrationOptions {
    fn default() -> Self {
        CalibrationOptions {
            runs: 20,
            noise: 0.01,
            t_end: 2.0,
            rate: 10_000.0,
            margin: 1.5,
            seed0: 1_000_000,
            decision: DecisionSettings::default(),
        }
    }
}

/// Thresholds from `runs` fault-free noisy simulations: `margin ×` the largest `|r|` seen
/// after the warm-up, per residual.
pub fn calibrate(
    d: &Diagnoser,
    o: &CalibrationOptions,
    progress: &(dyn Fn() + Sync),
) -> Result<Thresholds, RunError> {
    let sigma = d.noise_sigmas(o.noise, o.t_end, o.rate)?;
    let exc: Result<Vec<Vec<f64>>, RunError> = (0..o.runs)
        .into_par_iter()
        .map(|i| {
            let run = d.simulate_with_sigma(None, &sigma, o.seed0 + i as u64, o.t_end, o.rate)?;
            let r = d.residuals(&run.t, &run.sensors)?;
            progress();
            Ok(excursions(&run.t, &r, &d.blanking(0.0)))
        })
        .collect();
    let exc = exc?;
    let residuals = d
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
}

/// Simulate every scenario (`None` is normal operation) over `runs` seeds and evaluate.
pub fn campaign(
    d: &Diagnoser,
    th: &Thresholds,
    scenarios: &[Option<String>],
    o: &CampaignOptions,
    progress: &(dyn Fn() + Sync),
) -> Result<(Vec<ScenarioMetrics>, Vec<RunOutcome>), RunError> {
    let jobs: Vec<(usize, u64)> = (0..scenarios.len())
        .flat_map(|s| (0..o.runs).map(move |i| (s, o.seed0 + i as u64)))
        .collect();
    let thr: Vec<f64> = th.residuals.iter().map(|r| r.threshold).collect();
    let sigma = d.noise_sigmas(o.noise, o.t_end, o.rate)?;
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
}
