//! Sensor placement (the paper's future work 4): the smallest set of sensors to add so that
//! every component is detectable, or isolable as far as the candidate sensors allow.
//!
//! A candidate is a `De` on a 0-junction (its effort) or a `Df` on a 1-junction (its flow)
//! that has no sensor of that kind yet. Each set of candidates is judged by the Fault
//! Signature Matrix of the model with those sensors added (the DBG's residuals, or the
//! extended set): the components judged are the model's own (its parameters and sensors),
//! not the added sensors. The target is what the whole candidate list gives together;
//! the answer is a smallest set that reaches it, found by exhaustive search by increasing
//! size while at most [`MAX_EVALUATIONS`] sets are tried, and greedily (add what helps
//! most, then drop what is not needed) beyond.
//!
//! ```
//! # let src = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../../models/ema.bg")).unwrap();
//! use bgfdi_diagnosis::{candidate_sensors, place_sensors, PlacementGoal};
//! // The EMA without its rod-velocity sensor.
//! let src = src.replace("Df v_r     on mpt.rod\n", "").replace("sensor v_r bias", "sensor v_L bias");
//! let model = bgfdi_model::parse_model("ema.bg", &src).unwrap();
//! // Judged by the extended residual set (`true`), one sensor on the rod is enough.
//! let p = place_sensors(&model, &candidate_sensors(&model), PlacementGoal::Isolable, true).unwrap();
//! assert!(p.added.iter().any(|s| model.elements[s.junction].name == "mpt.rod"));
//! ```

use crate::{DbgError, DiagnosticBondGraph, FaultSignatureMatrix};
use bgfdi_model::{ElementId, Kind, Model, Sensor, SensorKind};
use std::collections::BTreeSet;

/// Each of the model's own components with its signature.
type Signatures = Vec<(String, Vec<u8>)>;

/// At most this many candidate sets are evaluated by the exhaustive search; beyond it the
/// search is greedy (and says so).
pub const MAX_EVALUATIONS: usize = 1024;

/// A sensor that could be added.
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize)]
pub struct CandidateSensor {
    #[serde(serialize_with = "kind_name")]
    pub kind: SensorKind,
    #[serde(skip)]
    pub junction: ElementId,
    /// The junction's name.
    pub on: String,
    /// The name the added sensor gets: `e_<junction>` or `f_<junction>`, dots as `_`.
    pub name: String,
}

fn kind_name<S: serde::Serializer>(k: &SensorKind, s: S) -> Result<S::Ok, S::Error> {
    s.serialize_str(match k {
        SensorKind::De => "De",
        SensorKind::Df => "Df",
    })
}

/// What to reach.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PlacementGoal {
    /// Every component that any candidate set can make detectable.
    Detectable,
    /// The isolability the whole candidate list gives: every pair of components it tells
    /// apart, told apart (and the same components detectable).
    Isolable,
}

/// Detectable and isolable components of one sensor set (the model's own components).
#[derive(Clone, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct PlacementSummary {
    pub detectable: Vec<String>,
    pub undetectable: Vec<String>,
    pub isolable: Vec<String>,
    /// Distinct signatures among the components (the undetectable class included).
    pub classes: usize,
}

/// The answer of [`place_sensors`].
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize)]
pub struct Placement {
    pub added: Vec<CandidateSensor>,
    pub before: PlacementSummary,
    pub after: PlacementSummary,
    /// What all candidates together give: the target.
    pub all: PlacementSummary,
    /// A smallest set (exhaustive search); false: greedy, not proven smallest.
    pub exact: bool,
    /// Sensor sets evaluated.
    pub evaluated: usize,
}

/// Every sensor the model could gain: a `De` on each 0-junction and a `Df` on each
/// 1-junction that has no sensor of that kind. Those that read a storage element's own
/// co-energy variable come first — a `Df` where an inertia sits (a body's velocity, an
/// inductor's current), a `De` where a capacitance sits (a pressure, a voltage): the
/// quantities instruments usually measure, preferred among equally small sets — then the
/// others (relative velocities, transmitted forces); each group in model order.
pub fn candidate_sensors(model: &Model) -> Vec<CandidateSensor> {
    let mut natural = Vec::new();
    let mut other = Vec::new();
    for (j, el) in model.elements.iter().enumerate() {
        let (kind, storage) = match el.kind {
            Kind::Zero => (SensorKind::De, Kind::C),
            Kind::One => (SensorKind::Df, Kind::I),
            _ => continue,
        };
        if model
            .sensors
            .iter()
            .any(|s| s.junction == j && s.kind == kind)
        {
            continue;
        }
        let holds = el.bonds.iter().any(|&b| {
            let o = model.bonds[b].other(j);
            model.elements[o].kind == storage
        });
        let c = candidate(model, j, kind);
        if holds {
            natural.push(c);
        } else {
            other.push(c);
        }
    }
    natural.extend(other);
    natural
}

/// The candidate on junction `j`, with its name.
fn candidate(model: &Model, j: ElementId, kind: SensorKind) -> CandidateSensor {
    let on = model.elements[j].name.clone();
    let stem = on.replace('.', "_");
    let mut name = match kind {
        SensorKind::De => format!("e_{stem}"),
        SensorKind::Df => format!("f_{stem}"),
    };
    // Unique among the sensors and the model's names (parameters, lets, signals, states).
    let taken = |n: &str| {
        model.sensors.iter().any(|s| s.name == n)
            || model.params.iter().any(|p| p.name == n)
            || model.lets.iter().any(|l| l.name == n)
            || model.signals.iter().any(|s| s.name == n)
            || model.elements.iter().any(|e| e.state.as_deref() == Some(n))
    };
    while taken(&name) {
        name.push('_');
    }
    CandidateSensor {
        kind,
        junction: j,
        on,
        name,
    }
}

/// The candidate sensor on the junction named `on` (`None` when there is no such junction,
/// or it already has that sensor).
pub fn candidate_on(model: &Model, on: &str) -> Option<CandidateSensor> {
    candidate_sensors(model).into_iter().find(|c| c.on == on)
}

/// `model` with the sensors `add` added (after its own, so its sensor ids stay).
pub fn with_sensors(model: &Model, add: &[&CandidateSensor]) -> Model {
    let mut m = model.clone();
    for c in add {
        m.sensors.push(Sensor {
            name: c.name.clone(),
            kind: c.kind,
            junction: c.junction,
            noise: None,
            subsystem: "added".into(),
            span: model.elements[c.junction].span.clone(),
        });
    }
    m
}

/// The model's own components (by name) with their signatures over the residuals of
/// `model` plus `add`: `None` when that sensor set gives no DBG.
fn signatures(model: &Model, add: &[&CandidateSensor], extended: bool) -> Option<Signatures> {
    let m = with_sensors(model, add);
    let dbg = if extended {
        DiagnosticBondGraph::extended(&m).ok()?.0
    } else {
        DiagnosticBondGraph::derive(&m).ok()?
    };
    let fsm = FaultSignatureMatrix::derive(&m, &dbg);
    // The added sensors are the last rows (sensors follow the parameters, in order).
    let own = fsm.components.len() - add.len();
    Some(
        fsm.components
            .into_iter()
            .take(own)
            .map(|c| (c.name, c.signature))
            .collect(),
    )
}

/// Detectable, isolable and the classes of signatures.
fn summary(sigs: &[(String, Vec<u8>)]) -> PlacementSummary {
    let mut s = PlacementSummary::default();
    for (n, sig) in sigs {
        if sig.contains(&1) {
            s.detectable.push(n.clone());
            if sigs.iter().filter(|(_, o)| o == sig).count() == 1 {
                s.isolable.push(n.clone());
            }
        } else {
            s.undetectable.push(n.clone());
        }
    }
    s.classes = sigs.iter().map(|(_, g)| g).collect::<BTreeSet<_>>().len();
    s
}

/// The pairs of components told apart (by index in `sigs`), and the detectable ones.
fn score(
    sigs: &[(String, Vec<u8>)],
    goal: PlacementGoal,
) -> (BTreeSet<(usize, usize)>, BTreeSet<usize>) {
    let det: BTreeSet<usize> = (0..sigs.len())
        .filter(|&i| sigs[i].1.contains(&1))
        .collect();
    let mut apart = BTreeSet::new();
    if goal == PlacementGoal::Isolable {
        for i in 0..sigs.len() {
            for j in i + 1..sigs.len() {
                if sigs[i].1 != sigs[j].1 {
                    apart.insert((i, j));
                }
            }
        }
    }
    (apart, det)
}

/// A smallest set of `candidates` to add so that `model` reaches `goal` as far as all the
/// candidates together allow (see the module documentation). `extended` judges by the
/// extended residual set. `Err` when the model with every candidate added has no DBG.
pub fn place_sensors(
    model: &Model,
    candidates: &[CandidateSensor],
    goal: PlacementGoal,
    extended: bool,
) -> Result<Placement, DbgError> {
    place_sensors_with(model, candidates, goal, extended, &|| {})
}

/// [`place_sensors`], calling `tick` after each sensor set evaluated (a progress bar).
pub fn place_sensors_with(
    model: &Model,
    candidates: &[CandidateSensor],
    goal: PlacementGoal,
    extended: bool,
    tick: &dyn Fn(),
) -> Result<Placement, DbgError> {
    let all_refs: Vec<&CandidateSensor> = candidates.iter().collect();
    let all = match signatures(model, &all_refs, extended) {
        Some(s) => s,
        None => {
            let m = with_sensors(model, &all_refs);
            return Err(DiagnosticBondGraph::derive(&m).err().unwrap_or(DbgError {
                problems: Vec::new(),
            }));
        }
    };
    let target = score(&all, goal);
    let before_sigs = signatures(model, &[], extended);
    let before = before_sigs
        .as_deref()
        .map(summary)
        .unwrap_or_else(|| PlacementSummary {
            undetectable: all.iter().map(|(n, _)| n.clone()).collect(),
            classes: 1,
            ..Default::default()
        });
    let mut evaluated = 0usize;
    let n = candidates.len();
    let eval = |set: &[usize], evaluated: &mut usize| -> Option<Signatures> {
        *evaluated += 1;
        tick();
        let refs: Vec<&CandidateSensor> = set.iter().map(|&i| &candidates[i]).collect();
        signatures(model, &refs, extended)
    };
    // At least what every candidate together gives (a set may give more: sensors change
    // the causality, so isolability need not grow with each one added).
    let reaches = |s: &[(String, Vec<u8>)]| {
        let (a, d) = score(s, goal);
        d.is_superset(&target.1) && a.is_superset(&target.0)
    };
    // Exhaustive by increasing size, while affordable.
    let mut budget = 0usize;
    for m in 0..=n {
        budget = budget.saturating_add(binomial(n, m));
        if budget > MAX_EVALUATIONS {
            break;
        }
        let mut idx: Vec<usize> = (0..m).collect();
        loop {
            if let Some(s) = eval(&idx, &mut evaluated) {
                if reaches(&s) {
                    return Ok(Placement {
                        added: in_model_order(candidates, &idx),
                        before,
                        after: summary(&s),
                        all: summary(&all),
                        exact: true,
                        evaluated,
                    });
                }
            }
            if !next_combination(&mut idx, n) {
                break;
            }
        }
    }
    // Greedy: add the candidate that tells most apart (then detects most), until the
    // target is reached; then drop every sensor that is not needed.
    let progress = |s: &Option<Signatures>| {
        s.as_ref().map_or((0, 0), |s| {
            let (a, d) = score(s, goal);
            (d.len(), a.len())
        })
    };
    let mut set: Vec<usize> = Vec::new();
    let mut cur = eval(&set, &mut evaluated);
    while !cur.as_deref().is_some_and(reaches) {
        let mut best: Option<(usize, (usize, usize), Option<Signatures>)> = None;
        for c in (0..n).filter(|c| !set.contains(c)) {
            let mut s = set.clone();
            s.push(c);
            let got = eval(&s, &mut evaluated);
            let p = progress(&got);
            if best.as_ref().is_none_or(|b| p > b.1) {
                best = Some((c, p, got));
            }
        }
        let Some((c, _, got)) = best else { break };
        set.push(c);
        cur = got;
    }
    let mut i = set.len();
    while i > 0 {
        i -= 1;
        let mut s = set.clone();
        s.remove(i);
        if let Some(got) = eval(&s, &mut evaluated) {
            if reaches(&got) {
                set = s;
                cur = Some(got);
            }
        }
    }
    Ok(Placement {
        added: in_model_order(candidates, &set),
        before,
        after: cur.as_deref().map(summary).unwrap_or_default(),
        all: summary(&all),
        exact: false,
        evaluated,
    })
}

/// The chosen candidates, in the order of their junctions in the model.
fn in_model_order(candidates: &[CandidateSensor], set: &[usize]) -> Vec<CandidateSensor> {
    let mut v: Vec<CandidateSensor> = set.iter().map(|&i| candidates[i].clone()).collect();
    v.sort_by_key(|c| c.junction);
    v
}

/// The next combination of `idx.len()` out of `n` in lexicographic order; false after the
/// last.
pub(crate) fn next_combination(idx: &mut [usize], n: usize) -> bool {
    let m = idx.len();
    let mut i = m;
    while i > 0 && idx[i - 1] == n - m + i - 1 {
        i -= 1;
    }
    if i == 0 {
        return false;
    }
    idx[i - 1] += 1;
    for j in i..m {
        idx[j] = idx[j - 1] + 1;
    }
    true
}

/// `n` choose `k`, saturating.
pub(crate) fn binomial(n: usize, k: usize) -> usize {
    let mut r: usize = 1;
    for i in 0..k {
        r = r.saturating_mul(n - i) / (i + 1);
    }
    r
}
