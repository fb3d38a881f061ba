//! Residual evaluation: thresholds, persistence, alarms, the coherence vector and the fault
//! candidates.

use crate::fsm::FaultSignatureMatrix;
use crate::residual::ResidualSettings;

/// How alarms are raised.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DecisionSettings {
    /// A residual must stay above its threshold this long to raise an alarm [s].
    pub persistence_s: f64,
}

impl Default for DecisionSettings {
    fn default() -> Self {
        DecisionSettings {
            persistence_s: 0.002,
        }
    }
}

/// What the evaluation of one record found.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct Decision {
    /// Time of each residual's first alarm (alarms latch), or none.
    pub alarm_times: Vec<Option<f64>>,
    /// 1 for each residual that alarmed.
    pub coherence: Vec<u8>,
    /// Components whose signature equals the coherence vector.
    pub candidates: Vec<String>,
    /// First alarm of any residual.
    pub detection_time: Option<f64>,
    /// When the coherence vector took its final value (last residual to alarm).
    pub isolation_time: Option<f64>,
    /// Graded isolation ([`crate::rank`]): every component, best first (empty without an
    /// alarm).
    pub ranking: Vec<crate::Ranked>,
    /// No component is consistent with the alarms: no single fault fits.
    pub unknown: bool,
    /// When no single component's signature equals the coherence vector: the pairs whose
    /// signatures together (OR) equal it, a double fault, best fit first (the sum of their
    /// graded scores). Empty otherwise.
    pub pairs: Vec<[String; 2]>,
}

/// Blanking intervals: the warm-up after the record start and after each known input event,
/// during which residual filters settle and no alarm is raised.
#[derive(Clone, Debug)]
pub struct Blanking {
    pub intervals: Vec<(f64, f64)>,
}

impl Blanking {
    /// Warm-up of `settings` after `t0` and after each event time.
    pub fn new(settings: &ResidualSettings, t0: f64, events: &[f64]) -> Blanking {
        let w = settings.warmup_s();
        let mut intervals = vec![(t0, t0 + w)];
        for &e in events {
            intervals.push((e, e + w));
        }
        Blanking { intervals }
    }

    /// True when no alarm may be raised at `t`.
    #[inline]
    pub fn blanked(&self, t: f64) -> bool {
        self.intervals.iter().any(|&(a, b)| t >= a && t < b)
    }
}

/// Evaluate residuals against thresholds with persistence; alarms latch.
pub fn decide(
    t: &[f64],
    residuals: &[Vec<f64>],
    thresholds: &[f64],
    settings: &DecisionSettings,
    blanking: &Blanking,
    fsm: &FaultSignatureMatrix,
) -> Decision {
    decide_adaptive(t, residuals, thresholds, &[], settings, blanking, fsm, None)
}

/// [`decide`] with adaptive thresholds: residual `k` alarms when
/// `|r_k(t)| > thresholds[k] + bands[k][i]` (the fixed noise band plus the band of the
/// declared parameter uncertainties, [`crate::Diagnoser::residuals_and_bands`]). Empty
/// `bands` means none. `isolation` feeds the ranking with sensitivities.
#[allow(clippy::too_many_arguments)]
pub fn decide_adaptive(
    t: &[f64],
    residuals: &[Vec<f64>],
    thresholds: &[f64],
    bands: &[Vec<f64>],
    settings: &DecisionSettings,
    blanking: &Blanking,
    fsm: &FaultSignatureMatrix,
    isolation: Option<&crate::IsolationModel>,
) -> Decision {
    let n = residuals.len();
    let mut alarm_times = vec![None; n];
    for k in 0..n {
        let mut since: Option<f64> = None;
        for (i, &ti) in t.iter().enumerate() {
            let r = residuals[k][i];
            let band = bands.get(k).map_or(0.0, |b| b[i]);
            let over = !blanking.blanked(ti) && (r.abs() > thresholds[k] + band || !r.is_finite());
            if over {
                let s = *since.get_or_insert(ti);
                if ti - s >= settings.persistence_s - 1e-12 {
                    alarm_times[k] = Some(ti);
                    break;
                }
            } else {
                since = None;
            }
        }
    }
    let coherence: Vec<u8> = alarm_times.iter().map(|a| a.is_some() as u8).collect();
    let detection_time = alarm_times.iter().flatten().copied().reduce(f64::min);
    let isolation_time = alarm_times.iter().flatten().copied().reduce(f64::max);
    let peaks = excursions(t, residuals, blanking);
    let ranking = crate::rank(fsm, &coherence, &peaks, thresholds, isolation);
    let unknown = coherence.contains(&1) && !ranking.iter().any(|r| r.consistent);
    let candidates = fsm.candidates(&coherence);
    let pairs = if candidates.is_empty() {
        fsm.pairs(&coherence, &ranking)
    } else {
        Vec::new()
    };
    Decision {
        candidates,
        pairs,
        ranking,
        unknown,
        alarm_times,
        coherence,
        detection_time,
        isolation_time,
    }
}

/// Largest excursion `max |r|` of each residual outside the blanked intervals.
pub fn excursions(t: &[f64], residuals: &[Vec<f64>], blanking: &Blanking) -> Vec<f64> {
    excursions_after(t, residuals, blanking, f64::NEG_INFINITY)
}

/// [`excursions`] over the samples at or after `from` (a fault time).
pub fn excursions_after(
    t: &[f64],
    residuals: &[Vec<f64>],
    blanking: &Blanking,
    from: f64,
) -> Vec<f64> {
    residuals
        .iter()
        .map(|r| {
            t.iter()
                .zip(r)
                .filter(|(ti, _)| **ti >= from && !blanking.blanked(**ti))
                .map(|(_, v)| v.abs())
                .fold(0.0, f64::max)
        })
        .collect()
}
