//! The diagnosis pipeline on a second, different model: the hydraulic two-tank circuit of
//! `models/two_tank.bg` (pressure sensors on 0-junctions, a flow meter on a 1-junction, a
//! pump flow source), against the hand derivation of `docs/second-model.md`: `check`, the
//! ARRs of `dbg`, the Fault Signature Matrix of `fsm` (golden file
//! `tests/golden/second_model.two_tank.fsm.json`, `BLESS=1` rewrites it), then `calibrate`
//! and `diagnose` of every fault mode and of normal operation.

mod common;

use common::{bgfdi, golden, texts};
use serde_json::Value;
use std::path::PathBuf;

const MODEL: &str = "models/two_tank.bg";

/// Run `bgfdi`, require exit 0, return stdout.
fn ok(args: &[&str]) -> String {
    let o = bgfdi(args);
    let (out, err) = texts(&o);
    assert_eq!(
        o.status.code(),
        Some(0),
        "bgfdi {} failed:\n{err}",
        args.join(" ")
    );
    out
}

fn json(args: &[&str]) -> Value {
    let out = ok(args);
    serde_json::from_str(&out)
        .unwrap_or_else(|e| panic!("bgfdi {} is not JSON: {e}\n{out}", args.join(" ")))
}

/// The hand-derived FSM (docs/second-model.md): component, signature over
/// (r_p_1, r_p_2, r_q_out), isolable.
const HAND_FSM: &[(&str, [u8; 3], bool)] = &[
    ("Q_p", [1, 0, 0], false),
    ("V_1", [1, 0, 0], false),
    ("V_2", [0, 1, 0], true),
    ("beta", [1, 1, 0], false),
    ("R_12", [1, 1, 0], false),
    ("R_out", [0, 0, 1], true),
    ("G_leak", [1, 0, 0], false),
    ("p_1", [1, 1, 0], false),
    ("p_2", [1, 1, 1], true),
    ("q_out", [0, 1, 1], true),
];

/// Fault mode, the component it changes, the coherence vector its signature predicts.
const FAULTS: &[(&str, &str, [u8; 3])] = &[
    ("pump_wear", "Q_p", [1, 0, 0]),
    ("leak_tank1", "G_leak", [1, 0, 0]),
    ("pipe_clogging", "R_12", [1, 1, 0]),
    ("outlet_blockage", "R_out", [0, 0, 1]),
    ("bias_p_2", "p_2", [1, 1, 1]),
];

fn u8s(v: &Value) -> Vec<u8> {
    v.as_array()
        .expect("array")
        .iter()
        .map(|x| x.as_u64().expect("0 or 1") as u8)
        .collect()
}

fn strings(v: &Value) -> Vec<String> {
    v.as_array()
        .expect("array")
        .iter()
        .map(|x| x.as_str().expect("string").to_string())
        .collect()
}

#[test]
fn check_accepts_the_model() {
    let o = bgfdi(&["check", MODEL]);
    let (out, err) = texts(&o);
    assert_eq!(o.status.code(), Some(0), "check failed:\n{err}");
    assert!(err.is_empty(), "check wrote to stderr:\n{err}");
    assert!(
        out.contains("6 elements, 4 junctions, 9 bonds, 3 sensors, 5 fault modes"),
        "{out}"
    );
    assert!(
        out.contains(
            "0 causal conflict(s), 0 storage element(s) not in integral causality, 0 algebraic loop(s)"
        ),
        "{out}"
    );
}

#[test]
fn dbg_relations_match_the_hand_derivation() {
    let v = json(&["dbg", MODEL, "--format", "json"]);
    // Both tank capacitances go to derivative causality: nothing is integrated.
    assert_eq!(v["integral_states"], Value::Array(vec![]), "{v:#}");
    let res = v["residuals"].as_array().expect("residuals");
    let hand = [
        (
            "r_p_1",
            "Df*",
            "tank1.node",
            "r_p_1 = Q_p * on - C_1 * d(p_1)/dt - G_leak * p_1 - (p_1 - p_2) / R_12",
        ),
        (
            "r_p_2",
            "Df*",
            "tank2.node",
            "r_p_2 = (p_1 - p_2) / R_12 - C_2 * d(p_2)/dt - q_out",
        ),
        (
            "r_q_out",
            "De*",
            "outlet.line",
            "r_q_out = p_2 - R_out * q_out",
        ),
    ];
    assert_eq!(res.len(), hand.len());
    for (r, (name, sink, junction, text)) in res.iter().zip(hand) {
        assert_eq!(r["name"], name);
        assert_eq!(r["sink"], sink, "{name}");
        assert_eq!(r["junction"], junction, "{name}");
        assert_eq!(r["text"], text, "{name}");
        assert_eq!(r["observer"], false, "{name}");
    }
}

#[test]
fn fsm_is_golden_and_matches_the_hand_derivation() {
    let out = ok(&["fsm", MODEL, "--format", "json"]);
    golden("second_model.two_tank.fsm.json", &out);
    let v: Value = serde_json::from_str(&out).expect("fsm --format json prints JSON");
    assert_eq!(strings(&v["residuals"]), ["r_p_1", "r_p_2", "r_q_out"]);
    let comps = v["components"].as_array().expect("components");
    let names: Vec<&str> = comps.iter().map(|c| c["name"].as_str().unwrap()).collect();
    let hand_names: Vec<&str> = HAND_FSM.iter().map(|h| h.0).collect();
    assert_eq!(names, hand_names);
    for (c, (name, sig, isolable)) in comps.iter().zip(HAND_FSM) {
        assert_eq!(u8s(&c["signature"]), sig, "signature of {name}");
        assert_eq!(c["detectable"], true, "{name}");
        assert_eq!(c["isolable"], *isolable, "isolability of {name}");
    }
    // The two groups that cannot be told apart, and the subsystems of a few parameters.
    let sub = |n: &str| {
        comps.iter().find(|c| c["name"] == n).unwrap()["subsystem"]
            .as_str()
            .unwrap()
            .to_string()
    };
    assert_eq!(sub("Q_p"), "pump");
    assert_eq!(sub("R_12"), "pipe");
    assert_eq!(sub("R_out"), "outlet");
    assert_eq!(sub("V_2"), "tank2");
    assert_eq!(sub("p_2"), "sensors");
}

/// Thresholds of `model` from 10 fault-free runs (1 % noise, 2 s) in a fresh folder
/// `bgfdi-<tag>-<pid>`: (folder, thresholds file).
fn calibrated(model: &str, tag: &str) -> (PathBuf, String) {
    let dir: PathBuf = std::env::temp_dir().join(format!("bgfdi-{tag}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let th = dir.join("th.json").to_str().unwrap().to_string();
    let o = bgfdi(&[
        "calibrate",
        model,
        "--runs",
        "10",
        "--noise",
        "0.01",
        "--t-end",
        "2",
        "--out",
        &th,
        "--force",
    ]);
    let (_, err) = texts(&o);
    assert_eq!(o.status.code(), Some(0), "calibrate failed:\n{err}");
    (dir, th)
}

/// `bgfdi diagnose` of `model` with thresholds `th` (1 % noise, seed 1, 2 s), as JSON.
fn diagnosed(model: &str, th: &str, fault: Option<&str>) -> Value {
    let mut args = vec![
        "diagnose",
        model,
        "--noise",
        "0.01",
        "--seed",
        "1",
        "--t-end",
        "2",
        "--thresholds",
        th,
        "--format",
        "json",
    ];
    if let Some(f) = fault {
        args.extend(["--fault", f]);
    }
    json(&args)
}

#[test]
fn calibrate_then_diagnose_every_fault() {
    let (dir, th) = calibrated(MODEL, "second-model");
    let th_s = th.as_str();
    let thv: Value = serde_json::from_str(&std::fs::read_to_string(&th).unwrap()).unwrap();
    assert_eq!(thv["model"], "two_tank");
    assert_eq!(thv["runs"], 10);
    for r in thv["residuals"].as_array().unwrap() {
        let t = r["threshold"].as_f64().unwrap();
        assert!(t > 0.0 && t.is_finite(), "{r}");
    }

    let diagnose = |fault: Option<&str>| diagnosed(MODEL, th_s, fault);

    // Normal operation: no alarm.
    let n = diagnose(None);
    assert_eq!(u8s(&n["coherence"]), [0, 0, 0], "{n:#}");
    assert!(strings(&n["candidates"]).is_empty(), "{n:#}");
    assert_eq!(n["detection_time"], Value::Null, "{n:#}");

    let fsm = json(&["fsm", MODEL, "--format", "json"]);
    for (fault, component, coherence) in FAULTS {
        let d = diagnose(Some(fault));
        assert_eq!(
            u8s(&d["coherence"]),
            coherence,
            "coherence of {fault}:\n{d:#}"
        );
        // The coherence is the injected component's FSM signature ...
        let sig = fsm["components"]
            .as_array()
            .unwrap()
            .iter()
            .find(|c| c["name"] == *component)
            .map(|c| u8s(&c["signature"]))
            .unwrap();
        assert_eq!(&sig, coherence, "signature of {component}");
        // ... so the injected component is among the candidates.
        let cand = strings(&d["candidates"]);
        assert!(
            cand.iter().any(|c| c == component),
            "{fault}: {component} not among the candidates {cand:?}"
        );
        // Detected after the fault (t = 1 s), within 50 ms.
        let td = d["detection_time"].as_f64().expect("detected");
        assert!((1.0..1.05).contains(&td), "{fault}: detected at {td}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// With a flow meter at the pump outlet (`tests/models/two_tank_pump_meter.bg`, compared
/// directly in the DBG), pump wear is isolated: the one candidate is `Q_p`, where the
/// three-sensor model cannot tell it from a leak or the tank volume.
#[test]
fn a_pump_flow_meter_isolates_pump_wear() {
    const METER: &str = "tests/models/two_tank_pump_meter.bg";
    let (dir, th) = calibrated(METER, "pump-meter");
    let diagnose = |fault: &str| diagnosed(METER, &th, Some(fault));
    let wear = diagnose("pump_wear");
    assert_eq!(u8s(&wear["coherence"]), [1, 0, 0, 1], "{wear:#}");
    assert_eq!(strings(&wear["candidates"]), ["Q_p"], "{wear:#}");
    let leak = diagnose("leak_tank1");
    assert_eq!(u8s(&leak["coherence"]), [1, 0, 0, 0], "{leak:#}");
    let cand = strings(&leak["candidates"]);
    assert!(
        cand.contains(&"G_leak".to_string()) && !cand.contains(&"Q_p".to_string()),
        "{cand:?}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// The square-law orifice with a flow meter in series (`tests/models/orifice_meter_fdi.bg`):
/// the behavioural model uses the law as written, the DBG inverts it in closed form, and
/// calibrate + diagnose detect and isolate a clogged orifice (its coefficient `K` is in
/// the signature of the meter's residual alone) and an outlet blockage (signature shared
/// with the downstream tank's area, which one residual cannot tell apart).
#[test]
fn an_orifice_with_a_series_flow_meter_simulates_and_diagnoses() {
    const ORIFICE: &str = "tests/models/orifice_meter_fdi.bg";
    let (dir, th) = calibrated(ORIFICE, "orifice-meter");
    let diagnose = |fault: Option<&str>| diagnosed(ORIFICE, &th, fault);
    let n = diagnose(None);
    assert_eq!(u8s(&n["coherence"]), [0, 0, 0], "{n:#}");
    let clog = diagnose(Some("clogged_orifice"));
    assert_eq!(u8s(&clog["coherence"]), [0, 1, 0], "{clog:#}");
    assert_eq!(strings(&clog["candidates"]), ["K"], "{clog:#}");
    let td = clog["detection_time"].as_f64().expect("detected");
    assert!((1.0..1.05).contains(&td), "clog detected at {td}");
    let outlet = diagnose(Some("blocked_outlet"));
    assert_eq!(u8s(&outlet["coherence"]), [0, 0, 1], "{outlet:#}");
    let cand = strings(&outlet["candidates"]);
    assert!(cand.contains(&"R_o".to_string()), "{cand:?}");
    let _ = std::fs::remove_dir_all(&dir);
}
