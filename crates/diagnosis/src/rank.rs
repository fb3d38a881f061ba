//! Graded isolation: fault candidates ranked by how well their expected residual pattern
//! explains what was seen, with an explicit "no single fault fits" answer.
//!
//! For component `c` with FSM signature `s_c` and residual `k` with threshold `T_k`:
//!
//! * an alarm in a residual outside the signature (`a_k = 1, s_ck = 0`) is a **contradiction**
//!   (a fault of `c` cannot reach `r_k`): weight 1;
//! * a residual of the signature that did not alarm (`a_k = 0, s_ck = 1`) contradicts `c`
//!   only as much as `c` was **expected** to move it: the magnitude of `c`'s change is
//!   estimated from the alarmed residuals of its signature, `Δ̂ = max_k peak|r_k| / S_ck`
//!   (`S_ck`: RMS sensitivity `dr_k/dθ_c` over a nominal run), and the expected excursion of
//!   the silent residual is `Δ̂ S_ck / T_k`: weight `min(1, that)`. A weak expected response
//!   that is absent is no contradiction. Without sensitivities (sensor components, or a
//!   model whose DBG has numeric unknowns) the weight is 1, as in exact matching. A sensor's
//!   column is the sensitivity to a constant bias of its signal.
//!
//! The score is `1 − (sum of weights) / (number of residuals)`; candidates are sorted by it.
//! A candidate with a full contradiction (weight ≥ 1 anywhere) is not *consistent*. The
//! answer is **unknown** when no candidate is consistent; confidence is the score divided by
//! the sum of the consistent candidates' scores.

use crate::fsm::FaultSignatureMatrix;

/// One ranked candidate.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct Ranked {
    pub name: String,
    /// How well the candidate explains the alarms, from 0 to 1 (1: every alarmed residual in
    /// its signature, every silent one expected to stay below its threshold).
    pub score: f64,
    /// No residual contradicts it fully.
    pub consistent: bool,
    /// Share of the consistent candidates' total score (0 for inconsistent ones).
    pub confidence: f64,
}

/// What graded isolation needs besides the FSM: per residual `k` and column `j`, the RMS
/// sensitivity `S[k][j]` over a nominal run, and the names of the columns (the model's
/// parameters, then its sensors, whose column is the sensitivity to a constant bias).
#[derive(Clone, Debug, Default)]
pub struct IsolationModel {
    pub sensitivity: Vec<Vec<f64>>,
    pub params: Vec<String>,
}

/// Rank the FSM's components for the alarm vector `alarms` with the largest excursions
/// `peaks[k]` (over the record, after warm-up) and thresholds `thresholds[k]`.
pub fn rank(
    fsm: &FaultSignatureMatrix,
    alarms: &[u8],
    peaks: &[f64],
    thresholds: &[f64],
    model: Option<&IsolationModel>,
) -> Vec<Ranked> {
    if alarms.iter().all(|a| *a == 0) {
        return Vec::new();
    }
    let n = alarms.len().max(1) as f64;
    let mut out: Vec<Ranked> = fsm
        .components
        .iter()
        .map(|c| {
            let sens: Option<Vec<f64>> = model.and_then(|m| {
                m.params
                    .iter()
                    .position(|p| *p == c.name)
                    .filter(|_| !m.sensitivity.is_empty())
                    .filter(|&j| m.sensitivity.iter().all(|row| row.len() > j))
                    .map(|j| m.sensitivity.iter().map(|row| row[j]).collect())
            });
            // Magnitude from the alarmed residuals the component reaches.
            let magnitude = sens.as_ref().map(|s| {
                (0..alarms.len())
                    .filter(|&k| alarms[k] == 1 && c.signature[k] == 1 && s[k] > 0.0)
                    .map(|k| peaks[k] / s[k])
                    .fold(0.0, f64::max)
            });
            let mut penalty = 0.0;
            let mut consistent = true;
            for k in 0..alarms.len() {
                let w = match (alarms[k], c.signature[k]) {
                    (1, 0) => 1.0,
                    (0, 1) => match (&sens, magnitude) {
                        (Some(s), Some(m)) if m > 0.0 && thresholds[k] > 0.0 => {
                            (m * s[k] / thresholds[k]).min(1.0)
                        }
                        _ => 1.0,
                    },
                    _ => 0.0,
                };
                if w >= 1.0 {
                    consistent = false;
                }
                penalty += w;
            }
            Ranked {
                name: c.name.clone(),
                score: (1.0 - penalty / n).max(0.0),
                consistent,
                confidence: 0.0,
            }
        })
        .collect();
    let total: f64 = out.iter().filter(|r| r.consistent).map(|r| r.score).sum();
    for r in &mut out {
        if r.consistent && total > 0.0 {
            r.confidence = r.score / total;
        }
    }
    out.sort_by(|a, b| {
        b.consistent
            .cmp(&a.consistent)
            .then(b.score.total_cmp(&a.score))
            .then(a.name.cmp(&b.name))
    });
    out
}

/// How a fault scenario's ranking compares with the injected components.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Graded {
    /// The only top-scoring consistent candidate is an injected component.
    CorrectUnique,
    /// An injected component is among several top-scoring consistent candidates.
    CorrectAmongSeveral,
    /// No alarm, no consistent candidate, or the top candidates are all wrong.
    Wrong,
}

/// Score differences below this are not evidence (a twentieth of one residual's full
/// contradiction): candidates that close to the best are tied at the top.
pub const SCORE_TIE: f64 = 0.05;

/// The consistent candidates within [`SCORE_TIE`] of the best score.
pub fn top_candidates(ranking: &[Ranked]) -> Vec<&str> {
    let Some(best) = ranking.iter().find(|r| r.consistent) else {
        return Vec::new();
    };
    ranking
        .iter()
        .filter(|r| r.consistent && best.score - r.score <= SCORE_TIE)
        .map(|r| r.name.as_str())
        .collect()
}

/// Grade a ranking against the injected components.
pub fn grade(ranking: &[Ranked], injected: &[String]) -> Graded {
    let top = top_candidates(ranking);
    let hit = top.iter().any(|c| injected.iter().any(|i| i == c));
    match (hit, top.len()) {
        (true, 1) => Graded::CorrectUnique,
        (true, _) => Graded::CorrectAmongSeveral,
        _ => Graded::Wrong,
    }
}
