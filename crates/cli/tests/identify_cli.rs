//! `bgfdi identify`: the JSON the issue asks for, isolation first with a thresholds file,
//! and refusals with their exit codes.

mod common;

use common::{bgfdi, texts};
use serde_json::Value;
use std::path::PathBuf;

const EMA: &str = "models/ema.bg";

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("bgfdi-identify-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d.join(name)
}

fn ok(args: &[&str]) -> String {
    let o = bgfdi(args);
    let (out, err) = texts(&o);
    assert!(o.status.success(), "bgfdi {args:?} failed:\n{err}");
    out
}

/// A short-circuit record: isolation names {U_s, L_w, R_w}; the fit picks R_w with its
/// value (R_w × 0.1 = 0.15 Ohm), interval and onset, in the JSON shape.
#[test]
fn identify_isolates_then_estimates_the_short_circuit() {
    let run = tmp("sc.csv");
    let th = tmp("th.json");
    let (run_s, th_s) = (run.to_str().unwrap(), th.to_str().unwrap());
    ok(&[
        "simulate",
        EMA,
        "--fault",
        "short_circuit",
        "--t-end",
        "1.5",
        "--noise",
        "0.01",
        "--seed",
        "5",
        "--out",
        run_s,
        "--force",
    ]);
    ok(&[
        "calibrate",
        EMA,
        "--runs",
        "6",
        "--t-end",
        "1.5",
        "--design",
        "default",
        "--out",
        th_s,
        "--force",
    ]);
    let out = ok(&[
        "identify",
        EMA,
        "--measurements",
        run_s,
        "--thresholds",
        th_s,
        "--format",
        "json",
    ]);
    let v: Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["best"], "R_w", "{v:#}");
    assert_eq!(v["explained"], true);
    let onset = v["onset"].as_f64().unwrap();
    assert!((onset - 1.0).abs() < 1e-3, "{onset}");
    let e = &v["estimates"][0];
    assert_eq!(e["parameter"], "R_w");
    assert_eq!(e["nominal"], 1.5);
    let value = e["value"].as_f64().unwrap();
    assert!((value / 0.15 - 1.0).abs() < 0.01, "{value}");
    let ci: Vec<f64> = e["ci95"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    assert!(ci[0] < value && value < ci[1], "{ci:?}");
    assert!(v["residual_rms"].as_f64().unwrap() < 2.0);
    let fitted: Vec<&str> = v["fits"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| f["name"].as_str().unwrap())
        .collect();
    // Isolation's three candidates, and what the graded ranking ties with them (K_m:
    // its r_omega_m response to a change that explains r_i_m is below threshold).
    for c in ["U_s", "L_w", "R_w"] {
        assert!(fitted.contains(&c), "{fitted:?}");
    }
    assert!(fitted.len() <= 4, "{fitted:?}");
    assert_eq!(
        v["isolation"]["candidates"],
        serde_json::json!(["U_s", "L_w", "R_w"])
    );
    // The text form names the best and the interval.
    let text = ok(&[
        "identify",
        EMA,
        "--measurements",
        run_s,
        "--parameters",
        "R_w",
        "--onset",
        "1",
    ]);
    assert!(text.contains("best: R_w"), "{text}");
}

/// Without candidates (no thresholds, no parameters): a usage error (exit 2). An unknown
/// parameter and a record that starts late: errors of the input (exit 1).
#[test]
fn identify_refuses_what_it_cannot_use() {
    let run = tmp("short.csv");
    let run_s = run.to_str().unwrap();
    ok(&["simulate", EMA, "--t-end", "0.2", "--out", run_s, "--force"]);
    let o = bgfdi(&["identify", EMA, "--measurements", run_s]);
    assert_eq!(o.status.code(), Some(2));
    assert!(texts(&o).1.contains("--parameters"), "{}", texts(&o).1);
    let o = bgfdi(&[
        "identify",
        EMA,
        "--measurements",
        run_s,
        "--parameters",
        "R_nope",
    ]);
    assert_eq!(o.status.code(), Some(1));
    assert!(texts(&o).1.contains("R_nope"), "{}", texts(&o).1);
    let o = bgfdi(&[
        "identify",
        EMA,
        "--measurements",
        run_s,
        "--fault",
        "backlash",
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(texts(&o).1.contains("--parameters"), "{}", texts(&o).1);
    let o = bgfdi(&[
        "identify",
        EMA,
        "--measurements",
        run_s,
        "--parameters",
        "R_w",
        "--thresholds",
        run_s,
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(texts(&o).1.contains("give one of them"), "{}", texts(&o).1);
    let late = tmp("late.csv");
    let text = std::fs::read_to_string(&run).unwrap();
    let mut lines = text.lines();
    let mut shifted = vec![lines.next().unwrap().to_string()];
    for l in lines {
        let (t, rest) = l.split_once(',').unwrap();
        shifted.push(format!("{},{rest}", t.parse::<f64>().unwrap() + 1.0));
    }
    std::fs::write(&late, shifted.join("\n") + "\n").unwrap();
    let o = bgfdi(&[
        "identify",
        EMA,
        "--measurements",
        late.to_str().unwrap(),
        "--parameters",
        "R_w",
    ]);
    assert_eq!(o.status.code(), Some(1));
    assert!(
        texts(&o).1.contains("must start at t = 0"),
        "{}",
        texts(&o).1
    );
}
