//! The diagnosis commands on the EMA, end to end through the binary:
//!
//! * `bgfdi fsm` (JSON, table, Markdown) and `bgfdi dbg` against golden files
//!   (`tests/golden/ema.fsm.{json,txt,md}`, `tests/golden/ema.dbg.txt`; rewrite them with
//!   `BLESS=1` after a deliberate change, then read the diff), and the FSM checked entry by
//!   entry against the signatures written out below, so the golden file is not the only
//!   oracle;
//! * bad measurement files made from a real `bgfdi simulate` run (missing column,
//!   decreasing or duplicated time stamps, NaN and empty cells, too few samples, irregular
//!   sampling, a sample rate too low): refused with a message naming the row and column,
//!   and no output written;
//! * thresholds calibrated for another model, another model text or other settings:
//!   refused;
//! * the backlash fault isolated to `p`, `R_cr`, `k_cr` with coherence `[0, 1, 1, 0]`;
//! * no output file is replaced without `--force`.

mod common;

use common::{bgfdi, golden, texts};
use serde_json::Value;
use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

const EMA: &str = "models/ema.bg";

/// The expected FSM of the EMA: (subsystem, component, signature over r_i_m, r_omega_m,
/// r_v_r, r_v_L, isolable). Derived by hand from the ARRs `bgfdi dbg` prints: e.g. `r_v_L =
/// k_cL x_cL + R_cL (v_r - v_L) - M_L dv_L/dt - F_aer on` reads `v_r` (directly and through
/// `x_cL`), so the `v_r` sensor row has a 1 under `r_v_L` where the paper's Table 1 has a 0,
/// which makes `v_r` isolable.
const EXPECTED: &[(&str, &str, [u8; 4], bool)] = &[
    ("supply", "U_s", [1, 0, 0, 0], false),
    ("em", "L_w", [1, 0, 0, 0], false),
    ("em", "R_w", [1, 0, 0, 0], false),
    ("em", "K_m", [1, 1, 0, 0], false),
    ("em", "J_m", [0, 1, 0, 0], false),
    ("em", "R_fm", [0, 1, 0, 0], false),
    ("mpt", "p", [0, 1, 1, 0], false),
    ("mpt", "R_cr", [0, 1, 1, 0], false),
    ("mpt", "k_cr", [0, 1, 1, 0], false),
    ("mpt", "M_r", [0, 0, 1, 0], false),
    ("mpt", "R_fr", [0, 0, 1, 0], false),
    ("coupling", "R_cL", [0, 0, 1, 1], false),
    ("coupling", "k_cL", [0, 0, 1, 1], false),
    ("load", "M_L", [0, 0, 0, 1], false),
    ("load", "F_aer", [0, 0, 0, 1], false),
    ("sensors", "i_m", [1, 1, 0, 0], false),
    ("sensors", "omega_m", [1, 1, 1, 0], true),
    ("sensors", "v_r", [0, 1, 1, 1], true),
    ("sensors", "v_L", [0, 0, 1, 1], false),
];

/// Run and return (exit code, stdout, stderr).
fn run(args: &[&str]) -> (Option<i32>, String, String) {
    let o = bgfdi(args);
    let (out, err) = texts(&o);
    (o.status.code(), out, err)
}

/// `args` must succeed; returns stdout.
fn ok(args: &[&str]) -> String {
    let (code, out, err) = run(args);
    assert_eq!(code, Some(0), "bgfdi {args:?} failed:\n{err}");
    out
}

/// `args` must be refused for its input (exit status 1, not a crash); returns stderr.
fn refused(args: &[&str]) -> String {
    refused_with(1, args)
}

fn refused_with(status: i32, args: &[&str]) -> String {
    let (code, out, err) = run(args);
    assert_eq!(
        code,
        Some(status),
        "bgfdi {args:?} should be refused with exit status {status}:\nstdout:\n{out}\nstderr:\n{err}"
    );
    assert!(!err.contains("panicked"), "bgfdi {args:?} crashed:\n{err}");
    err
}

/// A fresh, empty folder under the system temp dir, unique to this process and test.
fn fresh_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("bgfdi-diagnosis-cli-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn s(p: &Path) -> &str {
    p.to_str().expect("UTF-8 temp path")
}

// ---- 1. FSM and DBG -------------------------------------------------------------------------

#[test]
fn fsm_json_matches_its_golden_file_and_the_expected_signatures() {
    let out = ok(&["fsm", EMA, "--format", "json"]);
    golden("ema.fsm.json", &out);
    let v: Value = serde_json::from_str(&out).expect("fsm --format json prints JSON");
    let top: BTreeSet<&str> = v.as_object().unwrap().keys().map(|k| k.as_str()).collect();
    assert_eq!(top, BTreeSet::from(["residuals", "components"]));
    let residuals: Vec<&str> = v["residuals"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r.as_str().unwrap())
        .collect();
    assert_eq!(residuals, ["r_i_m", "r_omega_m", "r_v_r", "r_v_L"]);
    let comps = v["components"].as_array().unwrap();
    assert_eq!(comps.len(), 19, "15 parameters and 4 sensors");
    assert_eq!(comps.len(), EXPECTED.len());
    for (c, (sub, name, sig, iso)) in comps.iter().zip(EXPECTED) {
        let keys: BTreeSet<&str> = c.as_object().unwrap().keys().map(|k| k.as_str()).collect();
        assert_eq!(
            keys,
            BTreeSet::from(["name", "subsystem", "signature", "detectable", "isolable"]),
            "{c}"
        );
        assert_eq!(c["name"], *name);
        assert_eq!(c["subsystem"], *sub, "{name}");
        let got: Vec<u8> = c["signature"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_u64().unwrap() as u8)
            .collect();
        assert_eq!(got, sig, "signature of {name}");
        assert_eq!(c["detectable"], true, "{name}");
        assert_eq!(c["isolable"], *iso, "{name}");
    }
    // The backlash width is only used by a fault law: not a component of the nominal model.
    assert!(
        !comps.iter().any(|c| c["name"] == "b_bl"),
        "b_bl is in the FSM"
    );
}

/// `--extended`: the same JSON shape with two more residuals (one that sees levels, one
/// with the current sensor left out); K_m, p and every sensor isolable; the relations and
/// their origins shown by `dbg --extended`.
#[test]
fn the_extended_fsm_and_dbg_match_their_golden_files() {
    let table = ok(&["fsm", EMA, "--extended"]);
    golden("ema.fsm-extended.txt", &table);
    let out = ok(&["fsm", EMA, "--extended", "--format", "json"]);
    let v: Value = serde_json::from_str(&out).unwrap();
    let top: BTreeSet<&str> = v.as_object().unwrap().keys().map(|k| k.as_str()).collect();
    assert_eq!(top, BTreeSet::from(["residuals", "components"]));
    assert_eq!(v["residuals"].as_array().unwrap().len(), 6);
    let isolable: Vec<&str> = v["components"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|c| c["isolable"] == true)
        .map(|c| c["name"].as_str().unwrap())
        .collect();
    assert_eq!(isolable, ["K_m", "p", "i_m", "omega_m", "v_r", "v_L"]);
    let dbg = ok(&["dbg", EMA, "--extended"]);
    golden("ema.dbg-extended.txt", &dbg);
    assert!(
        dbg.contains("in the DBG with i_m left out of the inversion"),
        "{dbg}"
    );
    let j: Value =
        serde_json::from_str(&ok(&["dbg", EMA, "--extended", "--format", "json"])).unwrap();
    let level = &j["residuals"][4];
    assert_eq!(level["origin"]["unused"], serde_json::json!([]));
    assert_eq!(
        level["origin"]["parts"],
        serde_json::json!(["omega_m", "v_r", "v_L"])
    );
    assert_eq!(level["observer"], false);
    let last = &j["residuals"][5];
    assert_eq!(last["origin"]["unused"], serde_json::json!(["i_m"]));
    assert_eq!(last["origin"]["parts"], serde_json::json!(["omega_m"]));
    assert_eq!(j["extension"]["exact"], true);
    // Thresholds of one set are refused for the other, with the flag to use.
    let dir = fresh_dir("extended-thresholds");
    let th = dir.join("th.json");
    ok(&[
        "calibrate",
        EMA,
        "--extended",
        "--runs",
        "2",
        "--t-end",
        "1.2",
        "--rate",
        "2000",
        "--out",
        s(&th),
    ]);
    let err = refused(&[
        "diagnose",
        EMA,
        "--fault",
        "backlash",
        "--t-end",
        "1.2",
        "--rate",
        "2000",
        "--thresholds",
        s(&th),
    ]);
    assert!(err.contains("add `--extended`"), "{err}");
}

/// `bgfdi sensors`: the EMA without its rod-velocity sensor gets it back; JSON shape.
#[test]
fn sensors_proposes_the_rod_velocity_for_the_ema_without_it() {
    let dir = fresh_dir("sensors");
    let src = std::fs::read_to_string(common::root().join(EMA))
        .unwrap()
        .replace("Df v_r     on mpt.rod\n", "")
        .replace("sensor v_r bias", "sensor v_L bias");
    let model = dir.join("ema_no_vr.bg");
    std::fs::write(&model, src).unwrap();
    let text = ok(&["sensors", s(&model)]);
    assert!(
        text.contains("add 1 sensor:\n  Df f_mpt_rod on mpt.rod"),
        "{text}"
    );
    let v: Value = serde_json::from_str(&ok(&["sensors", s(&model), "--format", "json"])).unwrap();
    assert_eq!(
        v["added"],
        serde_json::json!([{"kind": "Df", "on": "mpt.rod", "name": "f_mpt_rod"}])
    );
    for k in ["before", "after"] {
        let keys: BTreeSet<&str> = v[k]
            .as_object()
            .unwrap()
            .keys()
            .map(|k| k.as_str())
            .collect();
        assert_eq!(
            keys,
            BTreeSet::from(["detectable", "undetectable", "isolable", "classes"])
        );
    }
    assert_eq!(v["exact"], true);
    // With every sensor in place: nothing to add.
    let full: Value = serde_json::from_str(&ok(&["sensors", EMA, "--format", "json"])).unwrap();
    assert_eq!(full["added"], serde_json::json!([]));
    // A junction that is not one is refused with the list of those that are.
    let err = refused_with(2, &["sensors", s(&model), "--candidates", "mpt.rodd"]);
    assert!(
        err.contains("no junction `mpt.rodd`") && err.contains("mpt.rod,"),
        "{err}"
    );
    let err = refused_with(2, &["sensors", s(&model), "--candidates", "mpt.mass"]);
    assert!(err.contains("not a 0- or 1-junction"), "{err}");
}

/// `--fault` twice: a double fault simulated and diagnosed; the pairs whose signatures
/// together fit are listed; modes that change the same thing are refused as a command
/// line that cannot run (exit 2).
#[test]
fn a_double_fault_is_simulated_and_explained_by_pairs() {
    let dir = fresh_dir("double-fault");
    let th = dir.join("th.json");
    ok(&[
        "calibrate",
        EMA,
        "--runs",
        "3",
        "--t-end",
        "1.3",
        "--rate",
        "4000",
        "--out",
        s(&th),
    ]);
    let out = ok(&[
        "diagnose",
        EMA,
        "--fault",
        "short_circuit",
        "--fault",
        "jamming",
        "--t-end",
        "1.3",
        "--rate",
        "4000",
        "--thresholds",
        s(&th),
        "--format",
        "json",
    ]);
    let v: Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["fault"], "short_circuit+jamming");
    assert_eq!(v["coherence"], serde_json::json!([1, 0, 1, 0]));
    assert_eq!(v["candidates"], serde_json::json!([]));
    let pairs: Vec<(String, String)> = v["pairs"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| {
            (
                p[0].as_str().unwrap().to_string(),
                p[1].as_str().unwrap().to_string(),
            )
        })
        .collect();
    assert!(pairs.contains(&("R_w".into(), "R_fr".into())), "{pairs:?}");
    // Every pair is one winding-side and one rod-side component.
    for (a, b) in &pairs {
        assert!(
            ["U_s", "L_w", "R_w"].contains(&a.as_str()) && ["M_r", "R_fr"].contains(&b.as_str()),
            "{a} + {b}"
        );
    }
    let csv = dir.join("double.csv");
    ok(&[
        "simulate",
        EMA,
        "--fault",
        "short_circuit",
        "--fault",
        "jamming",
        "--t-end",
        "1.2",
        "--rate",
        "1000",
        "--out",
        s(&csv),
    ]);
    let err = refused_with(
        2,
        &[
            "simulate",
            EMA,
            "--fault",
            "short_circuit",
            "--fault",
            "open_circuit",
            "--out",
            s(&dir.join("x.csv")),
        ],
    );
    assert!(err.contains("both change parameter `R_w`"), "{err}");
    assert!(!dir.join("x.csv").exists());
    let err = refused_with(
        2,
        &[
            "simulate",
            EMA,
            "--fault",
            "jamming",
            "--fault",
            "jamming",
            "--out",
            s(&dir.join("y.csv")),
        ],
    );
    assert!(err.contains("named twice"), "{err}");
}

#[test]
fn fsm_table_and_markdown_match_their_golden_files() {
    let table = ok(&["fsm", EMA]);
    assert_eq!(
        table,
        ok(&["fsm", EMA, "--format", "table"]),
        "table is the default"
    );
    golden("ema.fsm.txt", &table);
    let lines: Vec<&str> = table.lines().collect();
    assert_eq!(lines.len(), 20, "header and 19 rows:\n{table}");
    assert_eq!(
        lines[0].split_whitespace().collect::<Vec<_>>(),
        [
            "subsystem",
            "component",
            "r_i_m",
            "r_omega_m",
            "r_v_r",
            "r_v_L",
            "D",
            "I"
        ]
    );
    for (line, (_, name, sig, iso)) in lines[1..].iter().zip(EXPECTED) {
        let w: Vec<&str> = line.split_whitespace().collect();
        let n = w.len();
        assert_eq!(w[n - 7], *name, "{line}");
        let cells: Vec<String> = sig.iter().map(|v| v.to_string()).collect();
        assert_eq!(w[n - 6..n - 2], cells[..], "{line}");
        assert_eq!(w[n - 2..], ["1", if *iso { "1" } else { "0" }], "{line}");
    }

    let md = ok(&["fsm", EMA, "--format", "markdown"]);
    golden("ema.fsm.md", &md);
    let rows: Vec<&str> = md.lines().collect();
    assert_eq!(
        rows[0],
        "| subsystem | component | r_i_m | r_omega_m | r_v_r | r_v_L | D | I |"
    );
    assert_eq!(rows[1], "|---|---|---|---|---|---|---|---|");
    assert_eq!(rows.len(), 21);
    for (row, (sub, name, sig, iso)) in rows[2..].iter().zip(EXPECTED) {
        let cells: Vec<String> = sig.iter().map(|v| v.to_string()).collect();
        assert_eq!(
            *row,
            format!(
                "| {sub} | {name} | {} | 1 | {} |",
                cells.join(" | "),
                *iso as u8
            )
        );
    }
}

#[test]
fn a_sensor_on_a_source_is_compared_directly_with_a_warning() {
    let model = "tests/models/two_tank_pump_meter.bg";
    let o = bgfdi(&["dbg", model]);
    let (out, err) = texts(&o);
    assert!(o.status.success(), "{err}");
    golden("two_tank_pump_meter.dbg.txt", &out);
    assert!(out.contains(
        "sensors compared directly (the DBG already fixes their variable; residual = measured - computed):\n  q_pump     Df on pumpline            residual sink Df* r_q_pump"
    ), "{out}");
    assert!(out.contains("  r_q_pump = q_pump - Q_p * on\n"), "{out}");
    assert!(
        err.contains("bgfdi::dbg-direct-sensor")
            && err.contains("sensor `q_pump` is not inverted")
            && err.contains("two_tank_pump_meter.bg:64:4"),
        "the warning names the sensor and its line:\n{err}"
    );
    let j: serde_json::Value =
        serde_json::from_slice(&bgfdi(&["dbg", model, "--format", "json"]).stdout).expect("JSON");
    assert_eq!(j["direct_sensors"][0]["sensor"], "q_pump");
    assert_eq!(j["inverted_sensors"].as_array().unwrap().len(), 3);
    let r = &j["residuals"][3];
    assert_eq!(
        (r["name"].as_str(), r["direct"].as_bool()),
        (Some("r_q_pump"), Some(true))
    );
}

#[test]
fn storage_on_a_differential_loop_is_kept_integral_with_a_warning() {
    let model = "tests/models/two_mass_one_sensor.bg";
    let o = bgfdi(&["dbg", model]);
    let (out, err) = texts(&o);
    assert!(o.status.success(), "{err}");
    golden("two_mass_one_sensor.dbg.txt", &out);
    assert!(out.contains("  C   k                    integral (kept: derivative causality would put it on a differential loop"), "{out}");
    assert_eq!(
        err.matches("bgfdi::dbg-integral-storage").count(),
        2,
        "{err}"
    );
    assert!(
        err.contains("two_mass_one_sensor.bg:32:4"),
        "the warning points at `k`:\n{err}"
    );
    let j: serde_json::Value =
        serde_json::from_slice(&bgfdi(&["dbg", model, "--format", "json"]).stdout).expect("JSON");
    // `draw --dbg` draws the derived DBG: `k` gives effort (stroke at the junction's end of
    // bond 4), `m2` receives it (stroke at its own end of bond 6): both integral.
    let dot = std::env::temp_dir().join(format!("bgfdi-two-mass-{}.dot", std::process::id()));
    let o = bgfdi(&[
        "draw",
        model,
        "--dbg",
        "--out",
        dot.to_str().unwrap(),
        "--force",
    ]);
    assert!(o.status.success(), "{}", texts(&o).1);
    let text = std::fs::read_to_string(&dot).unwrap();
    let _ = std::fs::remove_file(&dot);
    assert!(
        text.contains(r#"n4 -> n5 [arrowhead=lnormal, arrowtail=tee, label="4"]"#),
        "{text}"
    );
    assert!(
        text.contains(r#"n6 -> n7 [arrowhead=teelnormal, arrowtail=none, label="6"]"#),
        "{text}"
    );
    assert_eq!(
        j["kept_integral"],
        serde_json::json!([
            {"element": "k", "why": "differential-loop"},
            {"element": "m2", "why": "differential-loop"}
        ])
    );
}

#[test]
fn dbg_matches_its_golden_file() {
    let out = ok(&["dbg", EMA]);
    golden("ema.dbg.txt", &out);
    for needle in [
        "i_m        SSf on em.elec            residual sink De* r_i_m",
        "C   mpt.spring           integral (forced",
        "C   coupling.spring      integral (forced",
        "r_i_m = U_s * on - L_w * d(i_m)/dt - R_w * i_m - K_m * omega_m",
        "r_v_L = k_cL * coupling.x_cL + R_cL * (v_r - v_L) - M_L * d(v_L)/dt - F_aer * on   [observer-corrected integrated states]",
    ] {
        assert!(out.contains(needle), "`{needle}` not in:\n{out}");
    }
    let v: Value = serde_json::from_str(&ok(&["dbg", EMA, "--format", "json"])).unwrap();
    let names: Vec<&str> = v["residuals"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["name"].as_str().unwrap())
        .collect();
    assert_eq!(names, ["r_i_m", "r_omega_m", "r_v_r", "r_v_L"]);
    let observed: Vec<bool> = v["residuals"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["observer"].as_bool().unwrap())
        .collect();
    assert_eq!(observed, [false, true, true, true]);
}

// ---- 4. bad diagnostic input ---------------------------------------------------------------

/// A simulated 0.2 s EMA record (2001 samples at 10 kHz), as text, written once.
fn record() -> &'static str {
    static REC: OnceLock<String> = OnceLock::new();
    REC.get_or_init(|| {
        let dir = fresh_dir("record");
        let path = dir.join("run.csv");
        ok(&["simulate", EMA, "--t-end", "0.2", "--out", s(&path)]);
        let text = std::fs::read_to_string(&path).unwrap();
        let _ = std::fs::remove_dir_all(&dir);
        text
    })
}

/// The record as a header and rows of cells.
fn table_of(text: &str) -> (Vec<String>, Vec<Vec<String>>) {
    let mut lines = text.lines();
    let header = lines.next().unwrap().split(',').map(String::from).collect();
    let rows = lines
        .map(|l| l.split(',').map(String::from).collect())
        .collect();
    (header, rows)
}

fn text_of(header: &[String], rows: &[Vec<String>]) -> String {
    let mut s = header.join(",");
    s.push('\n');
    for r in rows {
        s.push_str(&r.join(","));
        s.push('\n');
    }
    s
}

/// `bgfdi residuals` on a corrupted copy of the record: refused, the message contains
/// every needle, and no output file is written.
fn assert_refused_record(case: &str, text: &str, needles: &[&str]) {
    let dir = fresh_dir(case);
    let bad = dir.join("bad.csv");
    let out = dir.join("r.csv");
    std::fs::write(&bad, text).unwrap();
    let err = refused(&[
        "residuals",
        EMA,
        "--measurements",
        s(&bad),
        "--out",
        s(&out),
    ]);
    assert!(
        err.starts_with(&format!("error: `{}`: ", bad.display())),
        "{case}: the message names the file:\n{err}"
    );
    for n in needles {
        assert!(err.contains(n), "{case}: `{n}` not in:\n{err}");
    }
    assert!(err.contains("hint: "), "{case}: no hint:\n{err}");
    assert!(!out.exists(), "{case}: {} was written", out.display());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn the_uncorrupted_record_is_accepted() {
    let dir = fresh_dir("good");
    let good = dir.join("run.csv");
    let out = dir.join("r.csv");
    std::fs::write(&good, record()).unwrap();
    let (code, _, err) = run(&[
        "residuals",
        EMA,
        "--measurements",
        s(&good),
        "--out",
        s(&out),
    ]);
    assert_eq!(code, Some(0), "{err}");
    assert!(err.contains("2001 samples"), "{err}");
    let r = std::fs::read_to_string(&out).unwrap();
    assert!(r.starts_with("t,r_i_m,r_omega_m,r_v_r,r_v_L\n"));
    assert_eq!(r.lines().count(), 2002);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn corrupted_records_are_refused_with_their_row_and_column() {
    let (header, rows) = table_of(record());
    assert_eq!(&header[..5], ["t", "i_m", "omega_m", "v_r", "v_L"]);
    assert_eq!(rows.len(), 2001);
    let col = |name: &str| header.iter().position(|c| c == name).unwrap();
    // Data row i is file row i + 2 (the header is row 1).
    let row_of = |i: usize| format!("row {}", i + 2);

    // A missing sensor column.
    let keep: Vec<usize> = (0..header.len()).filter(|&c| c != col("v_r")).collect();
    let pick = |r: &[String]| keep.iter().map(|&c| r[c].clone()).collect::<Vec<_>>();
    let rows_without: Vec<Vec<String>> = rows.iter().map(|r| pick(r)).collect();
    assert_refused_record(
        "missing_column",
        &text_of(&pick(&header), &rows_without),
        &["row 1, column `v_r`", "missing sensor column(s): v_r"],
    );

    // A decreasing time stamp: row 500's time is before row 499's.
    let mut r = rows.clone();
    r[500][0] = rows[498][0].clone();
    assert_refused_record(
        "decreasing",
        &text_of(&header, &r),
        &[
            &format!("{}, column `t`", row_of(500)),
            "decreasing time stamp",
        ],
    );

    // A duplicated time stamp.
    let mut r = rows.clone();
    r[700][0] = rows[699][0].clone();
    assert_refused_record(
        "duplicated",
        &text_of(&header, &r),
        &[
            &format!("{}, column `t`", row_of(700)),
            "duplicated time stamp",
        ],
    );

    // A NaN cell.
    let mut r = rows.clone();
    r[321][col("v_L")] = "NaN".into();
    assert_refused_record(
        "nan",
        &text_of(&header, &r),
        &[
            &format!("{}, column `v_L`", row_of(321)),
            "not a finite number",
        ],
    );

    // An empty cell.
    let mut r = rows.clone();
    r[42][col("i_m")] = String::new();
    assert_refused_record(
        "empty",
        &text_of(&header, &r),
        &[&format!("{}, column `i_m`", row_of(42)), "empty cell"],
    );

    // Too few samples.
    assert_refused_record(
        "too_few",
        &text_of(&header, &rows[..2]),
        &["2 sample(s): too few"],
    );

    // Irregular sampling: one time stamp shifted by 30 % of the interval.
    let mut r = rows.clone();
    let t: f64 = rows[1000][0].parse().unwrap();
    r[1000][0] = format!("{}", t + 0.3e-4);
    assert_refused_record(
        "irregular",
        &text_of(&header, &r),
        &[
            &format!("{}, column `t`", row_of(1000)),
            "irregular sampling",
        ],
    );

    // A sample rate too low for the 100 Hz filters: every tenth sample, 1 kHz.
    let sparse: Vec<Vec<String>> = rows.iter().step_by(10).cloned().collect();
    assert_refused_record(
        "rate_too_low",
        &text_of(&header, &sparse),
        &["column `t`", "sample rate 1000.0 Hz is below the 2000.0 Hz"],
    );
}

/// Default thresholds of the EMA (20 fault-free runs of 2 s at noise 0.01), calibrated once.
fn ema_thresholds() -> &'static Path {
    static TH: OnceLock<PathBuf> = OnceLock::new();
    TH.get_or_init(|| {
        let dir = fresh_dir("thresholds");
        let th = dir.join("th.json");
        let (code, _, err) = run(&["calibrate", EMA, "--out", s(&th)]);
        assert_eq!(code, Some(0), "{err}");
        th
    })
}

#[test]
fn thresholds_of_another_model_or_settings_are_refused() {
    let dir = fresh_dir("other_thresholds");
    // Thresholds of another model (the two-tank system has sensors and a DBG).
    let other = dir.join("two_tank.json");
    let (code, _, err) = run(&[
        "calibrate",
        "models/two_tank.bg",
        "--runs",
        "2",
        "--t-end",
        "0.5",
        "--out",
        s(&other),
    ]);
    assert_eq!(code, Some(0), "{err}");
    let err = refused(&[
        "diagnose",
        EMA,
        "--fault",
        "backlash",
        "--thresholds",
        s(&other),
    ]);
    assert!(
        err.contains("calibrated for model `two_tank`") && err.contains("not for `ema`"),
        "{err}"
    );
    assert!(
        err.contains("calibrate thresholds for this model")
            && err.contains("hint: `bgfdi calibrate MODEL --out FILE`"),
        "{err}"
    );

    // The EMA's thresholds with another model hash (the model text was edited since).
    let th = std::fs::read_to_string(ema_thresholds()).unwrap();
    let mut v: Value = serde_json::from_str(&th).unwrap();
    v["model_hash"] = Value::from("0".repeat(64));
    let edited = dir.join("edited.json");
    std::fs::write(&edited, serde_json::to_string_pretty(&v).unwrap()).unwrap();
    let err = refused(&["diagnose", EMA, "--thresholds", s(&edited)]);
    assert!(
        err.contains("calibrated for model `ema` (hash 000000000000…), not for `ema`"),
        "{err}"
    );

    // The EMA's thresholds with other residual settings than the command line's.
    let err = refused(&[
        "diagnose",
        EMA,
        "--filter-hz",
        "50",
        "--thresholds",
        s(ema_thresholds()),
    ]);
    assert!(err.contains("calibrated with residual settings"), "{err}");

    // Not a thresholds file at all.
    let err = refused(&["diagnose", EMA, "--thresholds", EMA]);
    assert!(
        err.contains("not a thresholds file written by bgfdi's calibration"),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn backlash_is_isolated_to_the_roller_screw() {
    let out = ok(&[
        "diagnose",
        EMA,
        "--fault",
        "backlash",
        "--noise",
        "0.01",
        "--seed",
        "1",
        "--thresholds",
        s(ema_thresholds()),
        "--format",
        "json",
    ]);
    let v: Value = serde_json::from_str(&out).expect("JSON");
    assert_eq!(v["fault"], "backlash");
    assert_eq!(v["coherence"], serde_json::json!([0, 1, 1, 0]), "{out}");
    assert_eq!(
        v["candidates"],
        serde_json::json!(["p", "R_cr", "k_cr"]),
        "{out}"
    );
    assert_eq!(v["fault_time"], 1.0);
    let td = v["detection_time"].as_f64().expect("detected");
    assert!((1.0..1.05).contains(&td), "detection at {td}");
}

// ---- outputs are kept without --force -----------------------------------------------------

/// `args` writes `target`, which exists: refused, and the file is unchanged.
fn assert_kept(args: &[&str], target: &Path) {
    std::fs::write(target, "precious").unwrap();
    let err = refused(args);
    assert!(
        err.contains(&format!(
            "`{}` exists; pass --force to overwrite it",
            target.display()
        )),
        "{args:?}:\n{err}"
    );
    assert_eq!(
        std::fs::read_to_string(target).unwrap(),
        "precious",
        "{args:?} replaced {}",
        target.display()
    );
}

#[test]
fn existing_outputs_are_not_overwritten_without_force() {
    let dir = fresh_dir("force");
    let rec = dir.join("run.csv");
    std::fs::write(&rec, record()).unwrap();
    let out = dir.join("r.csv");
    let plot = dir.join("r.svg");
    let th = dir.join("th.json");

    assert_kept(
        &["simulate", EMA, "--t-end", "0.01", "--out", s(&out)],
        &out,
    );
    assert_kept(
        &[
            "residuals",
            EMA,
            "--measurements",
            s(&rec),
            "--out",
            s(&out),
        ],
        &out,
    );
    std::fs::remove_file(&out).unwrap();
    assert_kept(
        &[
            "residuals",
            EMA,
            "--measurements",
            s(&rec),
            "--out",
            s(&out),
            "--plot",
            s(&plot),
        ],
        &plot,
    );
    assert!(
        !out.exists(),
        "residuals wrote its CSV before refusing the plot"
    );
    assert_kept(
        &[
            "calibrate",
            EMA,
            "--runs",
            "1",
            "--t-end",
            "0.2",
            "--out",
            s(&th),
        ],
        &th,
    );
    assert_kept(
        &[
            "diagnose",
            EMA,
            "--measurements",
            s(&rec),
            "--thresholds",
            s(ema_thresholds()),
            "--plot",
            s(&plot),
        ],
        &plot,
    );

    // With --force they are replaced.
    ok(&[
        "residuals",
        EMA,
        "--measurements",
        s(&rec),
        "--out",
        s(&out),
        "--force",
    ]);
    std::fs::write(&out, "precious").unwrap();
    ok(&[
        "residuals",
        EMA,
        "--measurements",
        s(&rec),
        "--out",
        s(&out),
        "--force",
    ]);
    let r = std::fs::read_to_string(&out).unwrap();
    assert!(r.starts_with("t,r_i_m,"), "not replaced: {r:.40}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn an_observer_time_constant_that_is_not_positive_is_refused_up_front() {
    let out = std::env::temp_dir().join(format!("bgfdi-no-tau-{}.csv", std::process::id()));
    for tau in [
        "--observer-tau=0",
        "--observer-tau=-1",
        "--observer-tau=nan",
    ] {
        let o = bgfdi(&[
            "residuals",
            EMA,
            tau,
            "--measurements",
            "tests/malformed_measurements/accepted_extra_columns.csv",
            "--out",
            out.to_str().unwrap(),
        ]);
        let (_, err) = texts(&o);
        assert_eq!(o.status.code(), Some(2), "{err}");
        assert!(err.contains("--observer-tau must be positive"), "{err}");
        assert!(!out.exists(), "no output written");
    }
}
