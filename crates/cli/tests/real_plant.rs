//! Diagnosis on a plant that differs from its model (issue 10): adaptive thresholds from
//! declared parameter uncertainty, and level-sensitive residuals.
//!
//! * `models/ema.bg` with every parameter declared `+- 1%` (R_w `+- 15%`), diagnosing a
//!   plant with U_s, K_m and p off by 0.8 % and R_w +10 %: no alarm; the same plant
//!   diagnosed with the nominal model (no uncertainty declared) alarms with a backlash-like
//!   signature — the band is what makes the difference.
//! * A jam growing from 1x to 1000x friction over 10 s is detected and isolated
//!   (`M_r`, `R_fr`): the observer-corrected residual keeps its level.

mod common;

use common::*;
use std::path::PathBuf;

fn ema() -> String {
    std::fs::read_to_string(root().join("models/ema.bg")).unwrap()
}

/// Each `param NAME = VALUE [unit]` line, transformed by `f(name, value, unit part)`.
fn map_params(src: &str, f: impl Fn(&str, &str, &str) -> String) -> String {
    src.lines()
        .map(|l| {
            let Some(rest) = l.strip_prefix("param ") else {
                return l.to_string();
            };
            let (name, after) = rest.split_once('=').unwrap();
            let after = after.trim_start();
            let (value, tail) = after.split_once(' ').unwrap_or((after, ""));
            format!("param {} = {}", name.trim(), f(name.trim(), value, tail))
        })
        .collect::<Vec<_>>()
        .join("\n")
        + "\n"
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("bgfdi-real-plant-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d.join(name)
}

fn run_ok(args: &[&str]) -> String {
    let o = bgfdi(args);
    let (out, err) = texts(&o);
    assert!(o.status.success(), "{args:?}\n{out}\n{err}");
    out
}

#[test]
fn a_mismatched_plant_raises_no_alarm_with_declared_uncertainty() {
    let uncertain = map_params(&ema(), |name, value, tail| {
        if name == "b_bl" {
            return format!("{value} {tail}");
        }
        let (unit, desc) = match tail.trim_start().strip_prefix('[') {
            Some(r) => {
                let (u, d) = r.split_once(']').unwrap();
                (format!("[{u}]"), d.to_string())
            }
            None => (String::new(), tail.to_string()),
        };
        let pm = if name == "R_w" { "15%" } else { "1%" };
        format!("{value} {unit} +- {pm} {desc}")
    });
    let plant = map_params(&ema(), |name, value, tail| {
        let v: f64 = value.parse().unwrap();
        let f = match name {
            "U_s" | "K_m" | "p" => 1.008,
            "R_w" => 1.10,
            _ => 1.0,
        };
        format!("{:e} {tail}", v * f)
    });
    let (mu, mp) = (tmp("ema_uncertain.bg"), tmp("ema_plant.bg"));
    std::fs::write(&mu, uncertain).unwrap();
    std::fs::write(&mp, plant).unwrap();
    let (rec, th_u, th_n) = (tmp("plant.csv"), tmp("th_u.json"), tmp("th_n.json"));
    let s = |p: &PathBuf| p.to_str().unwrap().to_string();
    run_ok(&[
        "simulate",
        &s(&mp),
        "--noise",
        "0.01",
        "--seed",
        "4",
        "--out",
        &s(&rec),
        "--force",
    ]);
    let tau = ["--observer-tau", "0.05"];
    let cal = |model: &PathBuf, out: &PathBuf| {
        let mut a = vec!["calibrate", s(model).leak() as &str];
        a.extend(tau);
        a.extend(["--out", s(out).leak(), "--force"]);
        run_ok(&a);
    };
    cal(&mu, &th_u);
    cal(&s(&root().join("models/ema.bg")).into(), &th_n);
    let diag = |model: &str, th: &PathBuf| -> serde_json::Value {
        let mut a = vec!["diagnose", model];
        a.extend(tau);
        a.extend([
            "--measurements",
            s(&rec).leak(),
            "--thresholds",
            s(th).leak(),
            "--format",
            "json",
        ]);
        serde_json::from_str(&run_ok(&a)).unwrap()
    };
    let with_band = diag(s(&mu).leak(), &th_u);
    assert_eq!(
        with_band["coherence"],
        serde_json::json!([0, 0, 0, 0]),
        "{with_band}"
    );
    let nominal = diag(s(&root().join("models/ema.bg")).leak(), &th_n);
    assert_ne!(
        nominal["coherence"],
        serde_json::json!([0, 0, 0, 0]),
        "{nominal}"
    );
}

#[test]
fn a_jam_growing_over_ten_seconds_is_detected_and_isolated() {
    let src = ema()
        + "fault jam_growing at 1 \"friction grows linearly 1x to 1000x over 10 s\" {\n  law mpt.friction : e = R_fr * (1 + 999 * min(1, (t - 1) / 10)) * f\n}\n";
    let m = tmp("ema_jam.bg");
    std::fs::write(&m, src).unwrap();
    let th = tmp("th_jam.json");
    let ms = m.to_str().unwrap();
    run_ok(&["calibrate", ms, "--out", th.to_str().unwrap(), "--force"]);
    let out = run_ok(&[
        "diagnose",
        ms,
        "--fault",
        "jam_growing",
        "--noise",
        "0.01",
        "--seed",
        "7",
        "--t-end",
        "11",
        "--thresholds",
        th.to_str().unwrap(),
        "--format",
        "json",
    ]);
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["coherence"], serde_json::json!([0, 0, 1, 0]), "{v}");
    assert_eq!(v["candidates"], serde_json::json!(["M_r", "R_fr"]), "{v}");
    let t = v["detection_time"].as_f64().unwrap();
    assert!(t > 1.0 && t < 2.0, "detected at {t} s");
}

#[test]
fn calibration_designs_each_residual_and_the_fsm_gains_numerical_detectability() {
    let th = tmp("th_auto.json");
    let ema = root().join("models/ema.bg");
    let (ms, ts) = (ema.to_str().unwrap(), th.to_str().unwrap());
    let o = bgfdi(&["calibrate", ms, "--out", ts, "--force"]);
    let (_, err) = texts(&o);
    assert!(o.status.success(), "{err}");
    assert!(
        err.contains("design r_i_m"),
        "the choice is printed:\n{err}"
    );
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&th).unwrap()).unwrap();
    let cutoffs: Vec<f64> = v["designs"]
        .as_array()
        .unwrap()
        .iter()
        .map(|d| d["filter_hz"].as_f64().unwrap())
        .collect();
    assert_eq!(cutoffs.len(), 4);
    // A slow residual and a fast one in the same diagnoser.
    let (lo, hi) = cutoffs
        .iter()
        .fold((f64::INFINITY, 0.0f64), |(a, b), &c| (a.min(c), b.max(c)));
    assert!(lo < hi, "one design for all: {cutoffs:?}");
    // Both kinds of fault are isolated in one campaign with these designs.
    let out = run_ok(&["campaign", ms, "--runs", "10", "--thresholds", ts]);
    for line in out
        .lines()
        .filter(|l| l.starts_with("| ") && !l.starts_with("| scenario"))
    {
        let cells: Vec<&str> = line.split('|').map(str::trim).collect();
        if cells[1] == "demagnetization" {
            // K_m × 0.8 moves r_omega_m by ΔK_m i_m ≈ 0.37 N·m, below its threshold
            // (~2.4 N·m, the integrated compliance force's noise): detected by r_i_m, never
            // with its full signature on the DBG's four residuals. The extended set's
            // level relation sees it (docs/diagnosis.md, section 8).
            assert_eq!(cells[4], "100 %", "detection: {line}");
            assert_eq!(cells[8], "0 %", "correct coherence: {line}");
            continue;
        }
        assert_eq!(cells[8], "100 %", "correct coherence: {line}");
    }
    // Numerical detectability beside the FSM.
    let fsm: serde_json::Value = serde_json::from_str(&run_ok(&[
        "fsm",
        ms,
        "--format",
        "json",
        "--thresholds",
        ts,
    ]))
    .unwrap();
    let comps = fsm["numerical"]["components"].as_array().unwrap();
    assert_eq!(comps.len(), 19);
    let km = comps.iter().find(|c| c["name"] == "K_m").unwrap();
    let smallest = km["smallest_detectable_change_any_residual"]
        .as_f64()
        .unwrap();
    assert!(smallest > 0.0 && smallest < 0.01 * 0.46, "K_m: {smallest}");
    // Graded isolation: the ranking is printed, the injected sensor among the best.
    let dg: serde_json::Value = serde_json::from_str(&run_ok(&[
        "diagnose",
        ms,
        "--fault",
        "bias_i_m",
        "--noise",
        "0.01",
        "--seed",
        "3",
        "--thresholds",
        ts,
        "--format",
        "json",
    ]))
    .unwrap();
    assert_eq!(dg["unknown"], false);
    let ranking = dg["ranking"].as_array().unwrap();
    assert_eq!(ranking.len(), 19);
    let best = ranking[0]["score"].as_f64().unwrap();
    let im = ranking.iter().find(|r| r["name"] == "i_m").unwrap();
    assert_eq!(im["consistent"], true);
    assert!(best - im["score"].as_f64().unwrap() <= 0.05, "{ranking:?}");
}
