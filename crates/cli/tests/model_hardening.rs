//! Regression tests of the `bgfdi` binary for the defect classes a hostile test of it
//! found in the model, equations and simulation layers. Each test is named after the bug it
//! pins (the sample the hostile test reported; the library tests of each crate pin the rest
//! of its class). Every refusal must exit non-zero with the file, line, column and element
//! in the message, and nothing may panic (exit 101) or take unbounded time or output.

use std::path::PathBuf;
use std::process::{Command, Output};
use std::time::{Duration, Instant};

/// A fresh folder for one test's files.
fn dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!(
        "bgfdi-model-hardening-{}-{name}",
        std::process::id()
    ));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Run `bgfdi args` in folder `d`, without colours.
fn run_in(d: &PathBuf, args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_bgfdi"))
        .args(args)
        .current_dir(d)
        .env("NO_COLOR", "1")
        .output()
        .expect("run bgfdi")
}

/// Write `src` to `<d>/m.bg` and run `bgfdi <cmd> m.bg <rest>`: (exit code, stdout, stderr).
fn bgfdi(d: &PathBuf, src: &str, cmd: &str, rest: &[&str]) -> (i32, String, String) {
    std::fs::write(d.join("m.bg"), src).unwrap();
    let mut args = vec![cmd, "m.bg"];
    args.extend_from_slice(rest);
    let o = run_in(d, &args);
    let code = o.status.code().unwrap_or(-1);
    let (out, err) = (
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    );
    assert!(
        !err.contains("panicked") && code != 101,
        "bgfdi {cmd} panicked:\n{err}"
    );
    (code, out, err)
}

/// `check` must refuse `src` (exit 1) with every one of `expect` in its messages.
fn refused(name: &str, src: &str, expect: &[&str]) -> String {
    let d = dir(name);
    let (code, _, err) = bgfdi(&d, src, "check", &[]);
    assert_eq!(code, 1, "{err}");
    for e in expect {
        assert!(err.contains(e), "missing {e:?} in:\n{err}");
    }
    err
}

const RC: &str = "param R = 1e3
param C = 1e-6
signal on = step(0)
Se U = 5 * on
R R1 = R
C C1 = C state q
1 loop
U -> loop
loop -> R1, C1
";

// ---- 1. Name collisions: refused with both locations ----

#[test]
fn bug_sensor_and_parameter_both_named_y_pass_check() {
    let src = "param R = 1e3
param C = 1e-6
param y = 2
MSe U : e = y
R R1 = R
C C1 = C state q
1 loop
U -> loop
loop -> R1, C1
Df y on loop
fault f at 0.5 { sensor y bias 1 }
";
    refused(
        "sensor-param",
        src,
        &[
            "× `y` is declared twice: as a parameter and as a sensor",
            "[m.bg:3:7]",
            " 3 │ param y = 2",
            "first declared here, as a parameter",
            "[m.bg:10:4]",
            "10 │ Df y on loop",
            "declared again here, as a sensor",
            "error: m.bg could not be used: 1 error(s)",
        ],
    );
}

#[test]
fn bug_duplicate_state_names_give_a_csv_header_x_x() {
    let src = RC
        .replace("C C1 = C state q", "C C1 = C state x\nC C2 = C state x")
        .replace("loop -> R1, C1", "loop -> R1, C1, C2");
    let err = refused(
        "states-x-x",
        &src,
        &[
            "× `x` is declared twice: as the state of `C1` and as the state of `C2`",
            "[m.bg:7:16]",
            " 6 │ C C1 = C state x",
            "first declared here, as the state of `C1`",
            "declared again here, as the state of `C2`",
        ],
    );
    let _ = err;
    // simulate refuses it too, before writing anything.
    let d = dir("states-x-x-sim");
    let (code, _, err) = bgfdi(&d, &src, "simulate", &["--out", "run.csv"]);
    assert_eq!(code, 1, "{err}");
    assert!(!d.join("run.csv").exists());
}

#[test]
fn bug_sensor_or_state_named_t_gives_a_second_t_column() {
    refused(
        "sensor-t",
        &format!("{RC}Df t on loop\n"),
        &[
            "× `t` is a reserved name and cannot name a sensor",
            "[m.bg:10:4]",
            "first column of every simulation output",
        ],
    );
    refused(
        "state-t",
        &RC.replace("state q", "state t"),
        &[
            "× `t` is a reserved name and cannot name a state",
            "[m.bg:6:16]",
        ],
    );
}

// ---- 2. Fault values: the nominal checks, at the fault's edit ----

#[test]
fn bug_fault_values_skip_the_nominal_checks() {
    let src = format!(
        "{RC}Df i on loop
fault a at 0.5 {{ C = -1e-6 }}
fault b at 0.5 {{ C = 0 }}
fault c at 0.5 {{ R = -1000 }}
fault d at 0.5 {{ R *= 1e306 }}
"
    );
    refused(
        "fault-values",
        &src,
        &[
            "× fault `a` makes the capacitance of `C1` -0.000001, it must be positive and finite",
            "[m.bg:11:18]",
            "× fault `b` makes the capacitance of `C1` 0, it must be positive and finite",
            "[m.bg:12:18]",
            "× fault `c` makes the resistance of `R1` -1000, it must be non-negative and finite",
            "[m.bg:13:18]",
            "× fault `d` makes parameter `R` infinite (nominal 1000)",
            "[m.bg:14:18]",
            "error: m.bg could not be used: 4 error(s)",
        ],
    );
}

#[test]
fn bug_zero_resistance_in_conductance_causality_fails_only_in_simulate() {
    let src = "param R = 1e3
param C = 1e-6
signal on = step(0)
Sf U = 5 * on
R R1 = R
C C1 = C state q
0 n
U -> n
n -> R1, C1
De v on n
fault z at 0.5 { R = 0 }
";
    refused(
        "r-zero",
        src,
        &[
            "× fault `z` makes the resistance of `R1` 0, and `R1` is in conductance causality",
            "[m.bg:11:18]",
            "resistance 0 from here",
            "model the fault with a small non-zero resistance",
        ],
    );
    // simulate names the element and the fault, not "Step size is too small".
    let d = dir("r-zero-sim");
    let (code, _, err) = bgfdi(
        &d,
        src,
        "simulate",
        &[
            "--fault", "z", "--t-end", "1", "--rate", "10", "--out", "run.csv",
        ],
    );
    assert_eq!(code, 1, "{err}");
    assert!(
        err.contains("fault `z` makes the resistance of `R1` 0"),
        "{err}"
    );
    assert!(!err.contains("Step size is too small"), "{err}");
}

// ---- 3. Submodel expansion: counted first, refused past the budget ----

fn doubling(depth: usize) -> String {
    let mut s = String::from(
        "param R = 1\nparam C = 1\nSe U = 1\nsubmodel L0 {\n  1 j\n  R r = R\n  C c = C\n  j -> r, c\n  port a = j\n}\n",
    );
    for k in 1..=depth {
        s.push_str(&format!(
            "submodel L{k} {{\n  0 j\n  use x = L{}\n  use y = L{}\n  j -> x.a, y.a\n  port a = j\n}}\n",
            k - 1,
            k - 1
        ));
    }
    s.push_str(&format!("use top = L{depth}\nU -> top.a\n"));
    s
}

#[test]
fn bug_submodels_doubling_twenty_levels_deep_take_4_gb_in_check() {
    // Before: 4.9 GB resident and an allocation failure after 110 s.
    let started = Instant::now();
    let err = refused(
        "doubling",
        &doubling(20),
        &[
            "bgfdi::too-large",
            "× the model expands to 8388607 elements, junctions, bonds and sensors, more than the 1000000",
            "[m.bg:151:5]",
            "151 │ use top = L20",
            "this instance expands to most of them",
            "help: instantiation chain: `use top = L20` (8388605) -> L20 uses L19 twice (4194301 each) -> L19",
            "-> L1 uses L0 twice (5 each)",
        ],
    );
    assert!(
        started.elapsed() < Duration::from_secs(10),
        "{:?}",
        started.elapsed()
    );
    assert!(err.len() < 3_000, "{err}");
}

// ---- 4. Equations of a shared DAG: linear output ----

fn chain(stages: usize) -> String {
    let mut s = String::from(
        "param R = 1\nparam C = 1\nsignal on = step(0)\nSe s_0 = on\n1 j_0\nR r_0 = R\nC c_0 = C\ns_0 -> j_0\nj_0 -> r_0, c_0\nDf y_0 on j_0\n",
    );
    for k in 1..=stages {
        let p = k - 1;
        s.push_str(&format!(
            "MSe s_{k} : e = y_{p}*y_{p} + y_{p}\n1 j_{k}\nR r_{k} = R\ns_{k} -> j_{k}\nj_{k} -> r_{k}\nDf y_{k} on j_{k}\n"
        ));
    }
    s
}

#[test]
fn bug_equations_of_a_feed_forward_chain_use_3_5_gb() {
    // Before: 3.5 GB and still growing after 60 s (text and JSON alike).
    let src = chain(20);
    assert_eq!(src.lines().count(), 130);
    let d = dir("chain");
    let started = Instant::now();
    let (code, out, err) = bgfdi(&d, &src, "equations", &[]);
    assert_eq!(code, 0, "{err}");
    assert!(out.len() < 10_000, "{} bytes", out.len());
    assert!(
        out.contains("shared subexpressions (10), each printed once\n  _s1 = "),
        "{out}"
    );
    assert!(
        out.contains("\n  y_20 = (_s10 * _s10 + _s10) / R\n"),
        "{out}"
    );
    let (code, json, err) = bgfdi(&d, &src, "equations", &["--format", "json"]);
    assert_eq!(code, 0, "{err}");
    assert!(json.len() < 300_000, "{} bytes", json.len());
    let v: serde_json::Value = serde_json::from_str(&json).unwrap();
    let y20 = v["outputs"][20]["expr"].as_str().unwrap();
    assert!(
        y20.starts_with("(_s10 * _s10 + _s10) / R where _s1 = "),
        "{y20}"
    );
    // The DBG printer shares the same way.
    let (code, dbg, err) = bgfdi(&d, &src, "dbg", &[]);
    assert_eq!(code, 0, "{err}");
    assert!(dbg.len() < 100_000, "{} bytes", dbg.len());
    assert!(
        started.elapsed() < Duration::from_secs(30),
        "{:?}",
        started.elapsed()
    );
}

// ---- 5. Panics ----

const NO_STORAGE: &str = "param R = 1e3
signal on = step(0.1)
Se U = 5 * on
R R1 = R
1 loop
U -> loop
loop -> R1
Df i on loop
fault f at 0.5 { R *= 2 }
";

#[test]
fn bug_model_without_storage_panics_in_simulate_calibrate_diagnose_campaign() {
    // "Matrix slicing out of bounds" (nalgebra) in every command that simulates.
    let d = dir("no-storage");
    let (code, _, err) = bgfdi(
        &d,
        NO_STORAGE,
        "simulate",
        &[
            "--t-end", "1", "--rate", "10", "--noise", "0.01", "--fault", "f", "--out", "run.csv",
        ],
    );
    assert_eq!(code, 0, "{err}");
    let csv = std::fs::read_to_string(d.join("run.csv")).unwrap();
    assert!(csv.starts_with("t,i\n0.0,"), "{csv}");
    assert_eq!(csv.lines().count(), 12);
    let (code, _, err) = bgfdi(
        &d,
        NO_STORAGE,
        "calibrate",
        &[
            "--runs", "2", "--t-end", "1", "--rate", "100", "--out", "th.json",
        ],
    );
    assert_eq!(code, 0, "{err}");
    let (code, out, err) = bgfdi(
        &d,
        NO_STORAGE,
        "diagnose",
        &[
            "--fault",
            "f",
            "--thresholds",
            "th.json",
            "--t-end",
            "1",
            "--rate",
            "100",
        ],
    );
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("scenario:          f"), "{out}");
    let (code, out, err) = bgfdi(
        &d,
        NO_STORAGE,
        "campaign",
        &[
            "--runs",
            "2",
            "--thresholds",
            "th.json",
            "--t-end",
            "1",
            "--rate",
            "100",
        ],
    );
    assert_eq!(code, 0, "{err}");
    assert!(
        out.contains("| normal | 2 |") && out.contains("| f | 2 |"),
        "{out}"
    );
}

#[test]
fn bug_error_past_column_65535_panics_in_the_renderer() {
    let src = format!("param R = 1\nR r = R{} + zz\n", " ".repeat(70_000));
    let err = refused(
        "column-65535",
        &src,
        &[
            "× unknown name `zz` in the law of `r`",
            "[m.bg:2:70011]",
            " 2 │ …",
        ],
    );
    assert!(err.len() < 3_000, "{} bytes", err.len());
}

// ---- 6. Events one floating-point step apart ----

#[test]
fn bug_events_one_floating_point_step_apart_stop_the_solver() {
    let src = RC.replace("step(0)", "step(0.1*3)") + "Df i on loop\nfault f at 0.3 { R *= 2 }\n";
    let d = dir("events");
    let (code, _, err) = bgfdi(
        &d,
        &src,
        "simulate",
        &[
            "--fault", "f", "--t-end", "1", "--rate", "100", "--out", "run.csv",
        ],
    );
    assert_eq!(code, 0, "{err}");
    assert!(
        !err.contains("Stop time is at the current state time"),
        "{err}"
    );
    assert!(err.starts_with("wrote run.csv (101 samples"), "{err}");
}

// ---- 7. csv() signals ----

#[test]
fn bug_csv_signal_passes_check_but_not_simulate() {
    let src = RC.replace("step(0)", "csv(\"nofile.csv\", \"u\")");
    refused(
        "csv",
        &src,
        &[
            "bgfdi::unsupported",
            "× recorded inputs via csv() are not supported",
            "[m.bg:3:13]",
            "table(t0: v0, t1: v1, ...)",
        ],
    );
}

// ---- 8. Messages ----

#[test]
fn bug_use_let_hint_when_a_let_was_used() {
    let err = refused(
        "let-hint",
        "let a = 2\nparam b = a * 3\nSe U = b\nR r = 1\nU -> r\n",
        &[
            "× A parameter value must be a number, but it uses `a`",
            "[m.bg:2:11]",
            "`a` is a `let`",
        ],
    );
    assert!(
        !err.contains("quantities derived from parameters go in"),
        "{err}"
    );
}

#[test]
fn bug_cr_only_line_ends_reported_as_no_elements_at_line_0() {
    let d = dir("cr");
    let (code, out, err) = bgfdi(
        &d,
        "# rc\rparam R = 1\rSe U = 1\rR r = R\rU -> r\r",
        "check",
        &[],
    );
    assert_eq!(code, 0, "{err}");
    assert!(
        out.starts_with("model m: 2 elements, 0 junctions, 1 bond"),
        "{out}"
    );
    let err = refused(
        "cr-error",
        "# rc\rparam R = 1\rSe U = 1\rR r = RR\rU -> r\r",
        &["[m.bg:4:7]", " 4 │ R r = RR"],
    );
    assert!(!err.contains("no elements"), "{err}");
}

#[test]
fn bug_error_on_a_ten_megabyte_line_writes_45_mb_to_stderr() {
    let src = format!("param R = 1\nR r = zz{} + R\n", " ".repeat(10_000_000));
    let err = refused(
        "long-line",
        &src,
        &[
            "× unknown name `zz` in the law of `r`",
            "[m.bg:2:7]",
            " 2 │ R r = zz ",
        ],
    );
    assert!(err.len() < 3_000, "{} bytes", err.len());
}
