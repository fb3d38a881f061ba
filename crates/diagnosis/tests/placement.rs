//! Sensor placement against an exhaustive search of its own: on every small model of the
//! suite, the size of the set `place_sensors` returns is the size of the smallest set, over
//! all subsets of the candidates, that tells apart every pair of components (and detects
//! every component) that all candidates together do. The EMA without its rod-velocity
//! sensor gets one back on the rod.

mod common;

use bgfdi_diagnosis::{
    candidate_sensors, place_sensors, with_sensors, CandidateSensor, DiagnosticBondGraph,
    FaultSignatureMatrix, PlacementGoal,
};
use std::collections::BTreeSet;

fn load_src(path: &str) -> String {
    std::fs::read_to_string(format!("{}/../../{path}", env!("CARGO_MANIFEST_DIR"))).unwrap()
}

/// Pairs of components told apart, and the components detected.
type Judged = (BTreeSet<(String, String)>, BTreeSet<String>);

/// The model's own components told apart and detected with the sensors `add`.
fn judged(m: &bgfdi_model::Model, add: &[&CandidateSensor], extended: bool) -> Option<Judged> {
    let mm = with_sensors(m, add);
    let dbg = if extended {
        DiagnosticBondGraph::extended(&mm).ok()?.0
    } else {
        DiagnosticBondGraph::derive(&mm).ok()?
    };
    let fsm = FaultSignatureMatrix::derive(&mm, &dbg);
    let own: Vec<_> = fsm
        .components
        .iter()
        .filter(|c| !add.iter().any(|a| a.name == c.name))
        .collect();
    Some(common::told_apart(&own))
}

/// The size of a smallest subset reaching what all candidates give, by brute force over
/// every subset.
fn brute_force(
    m: &bgfdi_model::Model,
    cands: &[CandidateSensor],
    goal: PlacementGoal,
    extended: bool,
) -> usize {
    let all: Vec<&CandidateSensor> = cands.iter().collect();
    let (ta, td) = judged(m, &all, extended).expect("a DBG with every candidate");
    let mut best = cands.len();
    for mask in 0u32..(1 << cands.len()) {
        let n = mask.count_ones() as usize;
        if n >= best {
            continue;
        }
        let set: Vec<&CandidateSensor> = (0..cands.len())
            .filter(|i| mask >> i & 1 == 1)
            .map(|i| &cands[i])
            .collect();
        if let Some((a, d)) = judged(m, &set, extended) {
            if d == td && (goal == PlacementGoal::Detectable || a == ta) {
                best = n;
            }
        }
    }
    best
}

#[test]
fn the_ema_without_its_rod_sensor_gets_one_on_the_rod() {
    let src = load_src("models/ema.bg")
        .replace("Df v_r     on mpt.rod\n", "")
        .replace("sensor v_r bias", "sensor v_L bias");
    let m = bgfdi_model::parse_model("ema.bg", &src).unwrap();
    let cands = candidate_sensors(&m);
    let p = place_sensors(&m, &cands, PlacementGoal::Isolable, true).unwrap();
    let on: Vec<&str> = p.added.iter().map(|c| c.on.as_str()).collect();
    assert_eq!(on, ["mpt.rod"]);
    assert_eq!(p.added[0].name, "f_mpt_rod");
    assert!(p.exact);
    assert_eq!(p.after, p.all);
    assert!(p.before.classes < p.after.classes);
    assert!(
        p.after.isolable.contains(&"p".to_string())
            && !p.before.isolable.contains(&"p".to_string())
    );
    assert_eq!(brute_force(&m, &cands, PlacementGoal::Isolable, true), 1);
    // Every component is detectable already: nothing to add for that goal.
    let d = place_sensors(&m, &cands, PlacementGoal::Detectable, true).unwrap();
    assert!(d.added.is_empty());
}

#[test]
fn placement_equals_exhaustive_search_on_every_small_model() {
    let root = format!("{}/../..", env!("CARGO_MANIFEST_DIR"));
    let mut files: Vec<String> = Vec::new();
    for dir in ["models", "tests/models", "tests/models/textbook"] {
        for e in std::fs::read_dir(format!("{root}/{dir}")).unwrap() {
            let p = e.unwrap().path();
            if p.extension().is_some_and(|x| x == "bg") {
                files.push(format!(
                    "{dir}/{}",
                    p.file_name().unwrap().to_str().unwrap()
                ));
            }
        }
    }
    files.sort();
    // Each model with one of its sensors taken away, and with only its first sensor
    // kept: the junctions left unmeasured are the candidates (faults dropped, as they may
    // name a removed sensor; models whose laws read a sensor are left out).
    let mut variants: Vec<(String, bgfdi_model::Model)> = Vec::new();
    for f in &files {
        let Ok(m) = bgfdi_model::parse_model(f, &load_src(f)) else {
            continue;
        };
        if m.sensors.len() < 2
            || m.syms
                .iter()
                .any(|s| matches!(s, bgfdi_model::Sym::Sensor(_)))
        {
            continue;
        }
        let mut base = m.clone();
        base.faults.clear();
        for k in 0..m.sensors.len() {
            let mut v = base.clone();
            let gone = v.sensors.remove(k);
            variants.push((format!("{f} without {}", gone.name), v));
        }
        if m.sensors.len() > 2 {
            let mut v = base.clone();
            v.sensors.truncate(1);
            variants.push((format!("{f} with {} only", m.sensors[0].name), v));
        }
    }
    let mut checked = 0;
    let mut added_somewhere = 0;
    for (f, m) in variants {
        if DiagnosticBondGraph::derive(&m).is_err() {
            continue;
        }
        let cands = candidate_sensors(&m);
        if cands.is_empty() || cands.len() > 10 {
            continue;
        }
        let all: Vec<&CandidateSensor> = cands.iter().collect();
        if judged(&m, &all, false).is_none() {
            continue; // every candidate at once makes a causal conflict: nothing to compare
        }
        for goal in [PlacementGoal::Detectable, PlacementGoal::Isolable] {
            // The DBG's own residuals everywhere; the extended set where it stays cheap.
            for extended in [false, true] {
                if extended && cands.len() > 4 {
                    continue;
                }
                let p = place_sensors(&m, &cands, goal, extended).unwrap();
                assert!(p.exact, "{f}");
                let want = brute_force(&m, &cands, goal, extended);
                assert_eq!(
                    p.added.len(),
                    want,
                    "{f} {goal:?} extended={extended}: {:?}",
                    p.added
                );
                // And the set it returns reaches the target.
                let set: Vec<&CandidateSensor> = p.added.iter().collect();
                let (a, d) = judged(&m, &set, extended).unwrap();
                let (ta, td) = judged(&m, &all, extended).unwrap();
                assert_eq!(d, td, "{f}");
                if goal == PlacementGoal::Isolable {
                    assert_eq!(a, ta, "{f}");
                }
                added_somewhere += (!p.added.is_empty()) as usize;
            }
        }
        checked += 1;
    }
    assert!(checked >= 100, "{checked}");
    assert!(added_somewhere >= 150, "{added_somewhere}");
}
