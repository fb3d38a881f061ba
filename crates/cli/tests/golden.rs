//! Golden-file tests of `bgfdi check` and `bgfdi equations` on the EMA model and the
//! textbook models of `tests/models/`: text and JSON outputs are compared with
//! `tests/golden/<stem>.<command>.<txt|json>` (run with `BLESS=1` to rewrite them after a
//! deliberate change, then read the diff).

mod common;

use common::{bgfdi, golden, texts};
use serde_json::Value;

/// Run `bgfdi <command> <model> [--format json]`: (exit code, stdout, stderr).
fn run(command: &str, model: &str, json: bool) -> (Option<i32>, String, String) {
    let mut args = vec![command, model];
    if json {
        args.extend(["--format", "json"]);
    }
    let o = bgfdi(&args);
    let (out, err) = texts(&o);
    (o.status.code(), out, err)
}

/// A model that gives explicit equations: `check` and `equations`, text and JSON, all exit
/// 0 without any message on stderr and match their golden files.
fn golden_ok(stem: &str, model: &str) {
    for (command, json, ext) in [
        ("check", false, "check.txt"),
        ("check", true, "check.json"),
        ("equations", false, "equations.txt"),
        ("equations", true, "equations.json"),
    ] {
        let (code, out, err) = run(command, model, json);
        assert_eq!(
            code,
            Some(0),
            "bgfdi {command} {model} (json: {json}) failed:\n{err}"
        );
        assert!(
            err.is_empty(),
            "bgfdi {command} {model} (json: {json}) wrote to stderr:\n{err}"
        );
        if json {
            serde_json::from_str::<Value>(&out).unwrap_or_else(|e| {
                panic!("bgfdi {command} {model} --format json is not JSON: {e}\n{out}")
            });
        }
        golden(&format!("{stem}.{ext}"), &out);
    }
}

/// A model whose causality has dependent storage or an algebraic loop: `check` exits 0 and
/// says so on stderr as warnings (golden) naming every element of `names`; `equations`
/// (text and JSON) exits 0 with the eliminated form (golden).
fn golden_solved(stem: &str, model: &str, names: &[&str]) {
    let (code, out, check_err) = run("check", model, false);
    assert_eq!(
        code,
        Some(0),
        "bgfdi check {model} should exit 0:\n{check_err}"
    );
    golden(&format!("{stem}.check.txt"), &out);
    golden(&format!("{stem}.check.stderr.txt"), &check_err);
    assert!(
        check_err.contains(model),
        "warnings are located:\n{check_err}"
    );
    for name in names {
        assert!(
            check_err.contains(&format!("`{name}`")),
            "check stderr does not name `{name}`:\n{check_err}"
        );
    }
    let (code, out, err) = run("check", model, true);
    assert_eq!(code, Some(0), "{err}");
    let v: Value = serde_json::from_str(&out).expect("check --format json prints JSON");
    assert_eq!(v["ok"], Value::Bool(true));
    golden(&format!("{stem}.check.json"), &out);
    for (json, ext) in [(false, "equations.txt"), (true, "equations.json")] {
        let (code, out, err) = run("equations", model, json);
        assert_eq!(code, Some(0), "bgfdi equations {model}:\n{err}");
        golden(&format!("{stem}.{ext}"), &out);
    }
}

#[test]
fn ema() {
    golden_ok("ema", "models/ema.bg");
}

#[test]
fn rc() {
    golden_ok("rc", "tests/models/rc.bg");
}

#[test]
fn rlc() {
    golden_ok("rlc", "tests/models/rlc.bg");
}

#[test]
fn mass_spring_damper() {
    golden_ok("mass_spring_damper", "tests/models/mass_spring_damper.bg");
}

#[test]
fn dc_motor() {
    golden_ok("dc_motor", "tests/models/dc_motor.bg");
}

#[test]
fn two_tank() {
    golden_ok("two_tank", "tests/models/two_tank.bg");
}

#[test]
fn derivative_causality() {
    let model = "tests/models/derivative_causality.bg";
    golden_solved("derivative_causality", model, &["flywheel"]);
    let (_, out, _) = run("check", model, true);
    let v: Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["non_preferred"], serde_json::json!(["flywheel"]));
    assert_eq!(v["algebraic_loops"], serde_json::json!([]));
    assert_eq!(v["conflicts"], serde_json::json!([]));
    let storage: Vec<(&str, &str)> = v["storage"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| {
            (
                s["element"].as_str().unwrap(),
                s["causality"].as_str().unwrap(),
            )
        })
        .collect();
    assert_eq!(storage, [("rotor", "integral"), ("flywheel", "derivative")]);
}

#[test]
fn algebraic_loop() {
    let model = "tests/models/algebraic_loop.bg";
    golden_solved("algebraic_loop", model, &["r1", "r2", "r3"]);
    let (_, out, _) = run("check", model, true);
    let v: Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["non_preferred"], serde_json::json!([]));
    assert_eq!(v["conflicts"], serde_json::json!([]));
    let loops = v["algebraic_loops"].as_array().unwrap();
    assert_eq!(loops.len(), 1, "{out}");
    let elements: Vec<&str> = loops[0]["elements"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| e.as_str().unwrap())
        .collect();
    for name in ["r1", "r2", "r3", "feed", "node", "branch"] {
        assert!(
            elements.contains(&name),
            "loop misses `{name}`: {elements:?}"
        );
    }
    assert!(
        !elements.contains(&"capacitor"),
        "the loop has no storage: {elements:?}"
    );
}

#[test]
fn ema_json_contents() {
    let (code, out, err) = run("check", "models/ema.bg", true);
    assert_eq!(code, Some(0), "{err}");
    let v: Value = serde_json::from_str(&out).expect("check --format json prints JSON");
    assert_eq!(v["ok"], Value::Bool(true));
    assert_eq!(v["bonds"].as_array().expect("bonds").len(), 22);
    let storage = v["storage"].as_array().expect("storage");
    assert_eq!(storage.len(), 6);
    for s in storage {
        assert_eq!(s["causality"], "integral", "{s}");
    }

    let (code, out, err) = run("equations", "models/ema.bg", true);
    assert_eq!(code, Some(0), "{err}");
    let v: Value = serde_json::from_str(&out).expect("equations --format json prints JSON");
    let states: Vec<&str> = v["equations"]
        .as_array()
        .expect("equations")
        .iter()
        .map(|e| e["state"].as_str().expect("state name"))
        .collect();
    assert_eq!(
        states,
        [
            "em.lambda_w",
            "em.h_m",
            "mpt.x_cr",
            "mpt.p_r",
            "coupling.x_cL",
            "load.p_L"
        ]
    );
}

/// The models of `tests/models/` checked with the textbook suite (dependent storage,
/// algebraic loops, nonlinear laws).
const SUITE_MODELS: [&str; 10] = [
    "geared_inertias",
    "series_dampers",
    "diode_loop",
    "orifice_meter",
    "sqrt_tank",
    "voltage_divider",
    "resistor_network",
    "two_masses_one_junction",
    "derivative_causality",
    "algebraic_loop",
];

/// `bgfdi equations` on every model of the textbook suite: each `tests/models/textbook/<stem>.bg`
/// against `tests/golden/textbook/<stem>.equations.txt`, each model of [`SUITE_MODELS`]
/// against `tests/golden/textbook/models/<stem>.equations.txt` (a folder of its own: two
/// stems, `series_dampers` and `voltage_divider`, are in both places). Every run must exit
/// 0. All failures are collected and reported together.
///
/// How each printed state equation compares with the hand derivation at the end of the
/// model file — symbolically (the same expression up to the order of factors and terms and
/// the printer's parentheses) or only numerically (an equivalent form; the numbers are
/// checked by `crates/sim/tests/textbook.rs` and, for the textbook models' compiled
/// right-hand sides, by `textbook_numeric.rs`) — is tabulated in
/// `tests/models/textbook/README.md`.
#[test]
fn textbook_suite_equations() {
    let root = common::root();
    let mut models: Vec<(String, String)> = std::fs::read_dir(root.join("tests/models/textbook"))
        .expect("read tests/models/textbook")
        .filter_map(|e| {
            let name = e.ok()?.file_name().to_string_lossy().into_owned();
            let stem = name.strip_suffix(".bg")?.to_string();
            Some((
                format!("textbook/{stem}.equations.txt"),
                format!("tests/models/textbook/{name}"),
            ))
        })
        .collect();
    models.sort();
    assert!(models.len() >= 22, "only {} textbook models", models.len());
    for stem in SUITE_MODELS {
        models.push((
            format!("textbook/models/{stem}.equations.txt"),
            format!("tests/models/{stem}.bg"),
        ));
    }
    let mut fail = Vec::new();
    for (golden_name, model) in &models {
        let (code, out, err) = run("equations", model, false);
        if code != Some(0) {
            fail.push(format!("bgfdi equations {model} exited {code:?}:\n{err}"));
            continue;
        }
        if let Err(e) = std::panic::catch_unwind(|| golden(golden_name, &out)) {
            let msg = e
                .downcast_ref::<String>()
                .cloned()
                .or_else(|| e.downcast_ref::<&str>().map(|s| s.to_string()))
                .unwrap_or_default();
            fail.push(format!("{model}: {msg}"));
        }
    }
    assert!(
        fail.is_empty(),
        "{} of {} models failed:\n{}",
        fail.len(),
        models.len(),
        fail.join("\n\n")
    );
}
