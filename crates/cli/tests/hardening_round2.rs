//! Hardening, round 2 (issue 11): one test per defect class a hostile test of the release
//! binary found, named after the bug. Each asserts the refusal's status and message, and
//! that no output file was written, replaced or left behind.
//!
//! Exit statuses: 1 for bad input (a file, a value in a file, a failed run), 2 for a
//! command line that cannot run as given (a bad option value, conflicting options).

mod common;

use common::{bgfdi, root, texts};
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::OnceLock;

const TANKS: &str = "models/two_tank.bg";

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// A fresh, empty folder unique to this process and test.
fn fresh_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("bgfdi-r2-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Run; (status, stdout, stderr), with no panic or internal error whatever the status.
fn run(args: &[&str]) -> (Option<i32>, String, String) {
    let o = bgfdi(args);
    let (out, err) = texts(&o);
    assert!(
        !err.contains("panicked") && !err.contains("internal error"),
        "bgfdi {args:?} crashed:\n{err}"
    );
    (o.status.code(), out, err)
}

/// Must fail with `status`; returns stderr.
fn refused_with(status: i32, args: &[&str]) -> String {
    let (code, out, err) = run(args);
    assert_eq!(
        code,
        Some(status),
        "bgfdi {args:?} should exit with {status}:\nstdout:\n{out}\nstderr:\n{err}"
    );
    err
}

/// Names of the temporaries (`.NAME.PID.N.tmp`, `.NAME.PID.tmp`) left in `dir`.
fn leftovers(dir: &Path) -> Vec<String> {
    std::fs::read_dir(dir)
        .unwrap()
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".tmp"))
        .collect()
}

/// Thresholds of the two-tank model (2 runs of 1 s at 2 kHz, default designs), once.
fn tank_thresholds() -> &'static Path {
    static TH: OnceLock<PathBuf> = OnceLock::new();
    TH.get_or_init(|| {
        let dir = fresh_dir("thresholds");
        let th = dir.join("th.json");
        let (code, _, err) = run(&[
            "calibrate",
            TANKS,
            "--runs",
            "2",
            "--t-end",
            "1",
            "--rate",
            "2000",
            "--design",
            "default",
            "--out",
            s(&th),
        ]);
        assert_eq!(code, Some(0), "{err}");
        th
    })
}

/// The two-tank thresholds with `edit` applied, written to `dir/name`.
fn edited_thresholds(dir: &Path, name: &str, edit: impl FnOnce(&mut Value)) -> PathBuf {
    let mut v: Value =
        serde_json::from_str(&std::fs::read_to_string(tank_thresholds()).unwrap()).unwrap();
    edit(&mut v);
    let p = dir.join(name);
    std::fs::write(&p, serde_json::to_string_pretty(&v).unwrap()).unwrap();
    p
}

fn diagnose_tanks_with(th: &Path) -> Vec<String> {
    [
        "diagnose",
        TANKS,
        "--t-end",
        "1",
        "--rate",
        "2000",
        "--thresholds",
        s(th),
    ]
    .iter()
    .map(|x| x.to_string())
    .collect()
}

fn strs(v: &[String]) -> Vec<&str> {
    v.iter().map(String::as_str).collect()
}

#[test]
fn a_thresholds_hash_with_a_multibyte_character_is_refused_not_a_panic() {
    let dir = fresh_dir("hash");
    // 11 ASCII characters, then a two-byte one across the 12-byte slicing point.
    let th = edited_thresholds(&dir, "th.json", |v| {
        v["model_hash"] = Value::from("00000000000é0000");
    });
    let err = refused_with(1, &strs(&diagnose_tanks_with(&th)));
    assert!(
        err.contains("(hash 00000000000é…), not for `two_tank`"),
        "{err}"
    );
}

#[test]
fn zero_negative_or_non_finite_numbers_in_a_thresholds_file_are_refused() {
    let dir = fresh_dir("numbers");
    type Edit = Box<dyn FnOnce(&mut Value)>;
    let cases: Vec<(&str, Edit, &str)> = vec![
        (
            "zero threshold",
            Box::new(|v: &mut Value| v["residuals"][0]["threshold"] = Value::from(0.0)),
            "thresholds must be finite and positive",
        ),
        (
            "negative threshold",
            Box::new(|v: &mut Value| v["residuals"][1]["threshold"] = Value::from(-1.0)),
            "thresholds must be finite and positive",
        ),
        (
            "negative persistence",
            Box::new(|v: &mut Value| v["decision"]["persistence_s"] = Value::from(-0.01)),
            "the persistence is -0.01 s",
        ),
        (
            "zero margin",
            Box::new(|v: &mut Value| v["margin"] = Value::from(0.0)),
            "the margin is 0",
        ),
        (
            "zero rate",
            Box::new(|v: &mut Value| v["rate"] = Value::from(0.0)),
            "the sample rate [Hz] is 0",
        ),
        (
            "huge threshold",
            Box::new(|v: &mut Value| v["residuals"][0]["threshold"] = Value::from(f64::MAX)),
            "",
        ),
    ];
    for (i, (what, edit, expected)) in cases.into_iter().enumerate() {
        let th = edited_thresholds(&dir, &format!("th{i}.json"), edit);
        let args = diagnose_tanks_with(&th);
        if expected.is_empty() {
            // Finite and positive: accepted (an absurd but consistent file).
            let (code, _, err) = run(&strs(&args));
            assert_eq!(code, Some(0), "{what}: {err}");
            continue;
        }
        let err = refused_with(1, &strs(&args));
        assert!(err.contains(expected), "{what}: {err}");
        assert!(
            err.contains(s(&th)),
            "{what}: the message names the file: {err}"
        );
    }
}

#[test]
fn thresholds_calibrated_at_another_sample_rate_are_refused() {
    // 2 kHz thresholds on 10 kHz data gave false alarms.
    let err = refused_with(
        1,
        &[
            "diagnose",
            TANKS,
            "--t-end",
            "1",
            "--rate",
            "10000",
            "--thresholds",
            s(tank_thresholds()),
        ],
    );
    assert!(
        err.contains("sampled at 10000 Hz, the thresholds were calibrated at 2000 Hz"),
        "{err}"
    );
    // A recorded file at another rate, too.
    let dir = fresh_dir("rate");
    let rec = dir.join("rec.csv");
    let (code, _, err) = run(&[
        "simulate",
        TANKS,
        "--t-end",
        "1",
        "--rate",
        "4000",
        "--out",
        s(&rec),
    ]);
    assert_eq!(code, Some(0), "{err}");
    let err = refused_with(
        1,
        &[
            "diagnose",
            TANKS,
            "--measurements",
            s(&rec),
            "--thresholds",
            s(tank_thresholds()),
        ],
    );
    assert!(err.contains(s(&rec)) && err.contains("4000"), "{err}");
}

#[test]
fn persistence_and_margin_with_a_thresholds_file_are_refused_not_ignored() {
    for flag in ["--persistence", "--margin"] {
        let mut args = diagnose_tanks_with(tank_thresholds());
        args.extend([flag.to_string(), "3".to_string()]);
        let err = refused_with(2, &strs(&args));
        assert!(
            err.contains(&format!("{flag} is a calibration setting")),
            "{err}"
        );
    }
}

#[test]
fn calibration_shorter_than_the_warm_up_is_refused_not_zero_thresholds() {
    let dir = fresh_dir("short_cal");
    let th = dir.join("th.json");
    let err = refused_with(
        1,
        &[
            "calibrate",
            TANKS,
            "--runs",
            "2",
            "--t-end",
            "0.05",
            "--rate",
            "2000",
            "--design",
            "default",
            "--out",
            s(&th),
        ],
    );
    assert!(
        err.contains("calibration runs of 0.05 s are too short"),
        "{err}"
    );
    assert!(!th.exists(), "no thresholds file written");
}

#[test]
fn a_record_shorter_than_the_warm_up_is_refused_not_read_as_healthy() {
    let dir = fresh_dir("short_rec");
    let rec = dir.join("rec.csv");
    let (code, _, err) = run(&[
        "simulate",
        TANKS,
        "--t-end",
        "0.04",
        "--rate",
        "2000",
        "--out",
        s(&rec),
    ]);
    assert_eq!(code, Some(0), "{err}");
    let err = refused_with(
        1,
        &[
            "diagnose",
            TANKS,
            "--measurements",
            s(&rec),
            "--thresholds",
            s(tank_thresholds()),
        ],
    );
    assert!(err.contains(s(&rec)) && err.contains("of warm-up"), "{err}");
}

#[test]
fn absurd_run_counts_are_refused_up_front() {
    for args in [
        &["campaign", TANKS, "--runs", "18446744073709551615"][..],
        &["campaign", TANKS, "--runs", "0"],
        &["demo", "--model", TANKS, "--runs", "18446744073709551615"],
        &[
            "calibrate",
            TANKS,
            "--runs",
            "10000000",
            "--out",
            "/tmp/never.json",
        ],
    ] {
        let err = refused_with(2, args);
        assert!(err.contains("--runs"), "{args:?}: {err}");
    }
}

#[test]
fn a_fault_given_twice_to_a_campaign_is_refused_not_counted_twice() {
    let err = refused_with(
        2,
        &[
            "campaign",
            TANKS,
            "--fault",
            "pump_wear",
            "--fault",
            "pump_wear",
        ],
    );
    assert!(
        err.contains("--fault names the fault mode `pump_wear` twice"),
        "{err}"
    );
}

#[test]
fn huge_noise_is_an_error_naming_the_column_not_inf_cells() {
    let dir = fresh_dir("noise");
    let out = dir.join("run.csv");
    let err = refused_with(
        1,
        &[
            "simulate",
            TANKS,
            "--t-end",
            "0.1",
            "--noise",
            "1.7e308",
            "--out",
            s(&out),
        ],
    );
    assert!(err.contains("column `p_1` is inf"), "{err}");
    assert!(!out.exists(), "no CSV written");
    assert!(leftovers(&dir).is_empty());
}

#[test]
fn a_run_larger_than_the_memory_budget_is_refused_up_front() {
    // `--rate 1e9 --t-end 0.1` wrote an 8.3 GB CSV at 12.8 GB of memory.
    let dir = fresh_dir("budget");
    let out = dir.join("run.csv");
    let started = std::time::Instant::now();
    let err = refused_with(
        2,
        &[
            "simulate",
            TANKS,
            "--rate",
            "1e9",
            "--t-end",
            "0.1",
            "--out",
            s(&out),
        ],
    );
    assert!(err.contains("--allow-large"), "{err}");
    assert!(started.elapsed().as_secs() < 30, "refused before any work");
    assert!(!out.exists());
    // Calibration keeps all its runs: 20 runs of 200 s at 10 kHz are refused too.
    let err = refused_with(
        2,
        &[
            "calibrate",
            TANKS,
            "--t-end",
            "200",
            "--rate",
            "10000",
            "--out",
            s(&dir.join("th.json")),
        ],
    );
    assert!(err.contains("calibration would hold"), "{err}");
}

#[test]
fn devices_fifos_and_symlinks_are_never_replaced_even_with_force() {
    use std::os::unix::fs::FileTypeExt;
    let dir = fresh_dir("devices");
    let fifo = dir.join("pipe.csv");
    let st = Command::new("mkfifo").arg(&fifo).status().unwrap();
    assert!(st.success());
    let target = dir.join("target.csv");
    std::fs::write(&target, "keep me").unwrap();
    let link = dir.join("link.csv");
    std::os::unix::fs::symlink(&target, &link).unwrap();
    for (out, kind) in [
        (Path::new("/dev/null"), "a character device"),
        (fifo.as_path(), "a FIFO"),
        (link.as_path(), "a symbolic link"),
        (dir.as_path(), "a folder"),
    ] {
        let err = refused_with(
            1,
            &[
                "simulate",
                TANKS,
                "--t-end",
                "0.1",
                "--out",
                s(out),
                "--force",
            ],
        );
        assert!(err.contains(kind), "{}: {err}", out.display());
        assert!(
            err.contains("only creates or replaces regular files"),
            "{err}"
        );
    }
    let m = std::fs::symlink_metadata("/dev/null").unwrap();
    assert!(
        m.file_type().is_char_device(),
        "/dev/null is still a device"
    );
    assert!(std::fs::symlink_metadata(&fifo)
        .unwrap()
        .file_type()
        .is_fifo());
    assert!(std::fs::symlink_metadata(&link)
        .unwrap()
        .file_type()
        .is_symlink());
    assert_eq!(std::fs::read_to_string(&target).unwrap(), "keep me");
    assert!(leftovers(&dir).is_empty());
}

#[test]
fn equal_output_paths_are_refused_before_any_work() {
    let dir = fresh_dir("equal");
    let a = dir.join("a.svg");
    // `--out a.svg --plot a.svg` wrote the CSV, then the plot replaced it.
    let err = refused_with(
        1,
        &[
            "simulate",
            TANKS,
            "--t-end",
            "0.1",
            "--out",
            s(&a),
            "--plot",
            s(&a),
            "--force",
        ],
    );
    assert!(err.contains("--out and --plot name the same file"), "{err}");
    assert!(!a.exists(), "nothing written");
    // Spelled differently, still the same file.
    let dotted = format!("{}/./a.svg", dir.display());
    let err = refused_with(
        1,
        &[
            "simulate",
            TANKS,
            "--t-end",
            "0.1",
            "--out",
            s(&a),
            "--plot",
            &dotted,
        ],
    );
    assert!(err.contains("name the same file"), "{err}");
    // An output over the model itself.
    let model = dir.join("m.bg");
    std::fs::copy(root().join(TANKS), &model).unwrap();
    let before = std::fs::read_to_string(&model).unwrap();
    let err = refused_with(1, &["calibrate", s(&model), "--out", s(&model), "--force"]);
    assert!(
        err.contains("the model and --out name the same file"),
        "{err}"
    );
    assert_eq!(std::fs::read_to_string(&model).unwrap(), before);
}

#[test]
fn two_runs_racing_for_one_new_path_never_both_succeed() {
    let dir = fresh_dir("race");
    let mut both = 0;
    for trial in 0..12 {
        let out = dir.join(format!("model{trial}.svg"));
        let spawn = || {
            Command::new(env!("CARGO_BIN_EXE_bgfdi"))
                .args(["draw", TANKS, "--out", s(&out)])
                .current_dir(root())
                .stdout(Stdio::null())
                .stderr(Stdio::piped())
                .spawn()
                .unwrap()
        };
        let (a, b) = (spawn(), spawn());
        let (oa, ob) = (a.wait_with_output().unwrap(), b.wait_with_output().unwrap());
        let ok = [oa.status.success(), ob.status.success()];
        assert!(ok.iter().any(|&x| x), "one of them writes the file");
        if ok.iter().all(|&x| x) {
            both += 1;
        }
        for o in [&oa, &ob] {
            if !o.status.success() {
                let err = String::from_utf8_lossy(&o.stderr);
                assert!(err.contains("exists"), "{err}");
                assert!(!err.contains(".tmp"), "names the user's path: {err}");
            }
        }
    }
    assert_eq!(both, 0, "both runs succeeded in {both} of 12 trials");
    assert!(leftovers(&dir).is_empty(), "{:?}", leftovers(&dir));
}

#[test]
fn a_signal_during_a_report_leaves_no_temporaries_and_no_half_built_folder() {
    let dir = fresh_dir("signal");
    let report = dir.join("report");
    for sig in ["-TERM", "-INT"] {
        let mut child = Command::new(env!("CARGO_BIN_EXE_bgfdi"))
            .args(["demo", "--out", s(&report), "--runs", "5"])
            .current_dir(root())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        // Wait until the staging folder exists (the report is being built).
        let t0 = std::time::Instant::now();
        while leftovers(&dir).is_empty() && t0.elapsed().as_secs() < 60 {
            std::thread::sleep(std::time::Duration::from_millis(20));
        }
        assert!(!leftovers(&dir).is_empty(), "the demo stages its report");
        let st = Command::new("kill")
            .args([sig, &child.id().to_string()])
            .status()
            .unwrap();
        assert!(st.success());
        let status = child.wait().unwrap();
        assert_ne!(status.code(), Some(0));
        assert!(leftovers(&dir).is_empty(), "{sig}: {:?}", leftovers(&dir));
        assert!(!report.exists(), "{sig}: no half-built report folder");
    }
}

#[test]
fn write_errors_name_the_users_path_not_the_temporary() {
    // /proc accepts no new files, even for root.
    let (code, _, err) = run(&["draw", TANKS, "--out", "/proc/bgfdi-model.svg"]);
    assert_eq!(code, Some(1), "{err}");
    assert!(err.contains("/proc/bgfdi-model.svg"), "{err}");
    assert!(!err.contains(".tmp"), "{err}");
}

#[test]
fn an_endless_input_like_dev_zero_is_refused_not_read_until_memory_runs_out() {
    let err = refused_with(1, &["check", "/dev/zero"]);
    assert!(err.contains("longer than 512 MiB"), "{err}");
}

#[test]
fn isolated_at_is_not_printed_without_candidates() {
    // Thresholds far below the noise: every residual alarms, and no single component has
    // the all-ones signature.
    let dir = fresh_dir("isolated");
    let th = edited_thresholds(&dir, "tiny.json", |v| {
        for r in v["residuals"].as_array_mut().unwrap() {
            r["threshold"] = Value::from(1e-300);
        }
    });
    let (code, out, err) = run(&strs(&diagnose_tanks_with(&th)));
    assert_eq!(code, Some(0), "{err}");
    assert!(out.contains("coherence vector:  [1, 1, 1]"), "{out}");
    if out.contains("fault candidates:  none") {
        assert!(!out.contains("isolated at"), "{out}");
        assert!(out.contains("not isolated: no candidate"), "{out}");
    }
}

#[test]
fn usage_errors_exit_2_and_bad_input_exits_1() {
    // Usage: a bad option value, an unknown fault mode, clap's own errors.
    refused_with(
        2,
        &["simulate", TANKS, "--out", "/tmp/x.csv", "--t-end", "-1"],
    );
    refused_with(2, &["diagnose", TANKS, "--fault", "no_such_fault"]);
    refused_with(2, &["check"]);
    refused_with(2, &["simulate", TANKS, "--no-such-flag"]);
    // Bad input: a missing model, a malformed one, a file that exists.
    refused_with(1, &["check", "no/such/model.bg"]);
    refused_with(1, &["check", "tests/malformed/duplicate_element.bg"]);
    let dir = fresh_dir("exists");
    let out = dir.join("m.svg");
    std::fs::write(&out, "mine").unwrap();
    let err = refused_with(1, &["draw", TANKS, "--out", s(&out)]);
    assert!(err.contains("exists; pass --force"), "{err}");
    assert_eq!(std::fs::read_to_string(&out).unwrap(), "mine");
}

#[test]
fn a_model_with_no_storage_element_runs_every_command_without_a_panic() {
    // nalgebra's "Matrix slicing out of bounds" in simulate, calibrate, diagnose, campaign
    // and demo: a purely resistive circuit has no state.
    let dir = fresh_dir("no_storage");
    let model = dir.join("divider.bg");
    std::fs::write(
        &model,
        "model divider \"A source and a resistor: no storage element\"\n\
         param U = 2 [V]\nparam R0 = 4 [Ohm]\n\
         signal on = step(0)\n\
         Se u = U * on\nR r = R0\n1 j\nu -> j\nj -> r\n\
         Df i on j\n\
         fault drift at 0.5 { R0 *= 2 }\n",
    )
    .unwrap();
    let m = s(&model);
    let csv = dir.join("run.csv");
    let (code, _, err) = run(&[
        "simulate",
        m,
        "--t-end",
        "1",
        "--rate",
        "1000",
        "--out",
        s(&csv),
    ]);
    assert_eq!(code, Some(0), "{err}");
    let text = std::fs::read_to_string(&csv).unwrap();
    let th = dir.join("th.json");
    for args in [
        vec![
            "calibrate",
            m,
            "--runs",
            "2",
            "--t-end",
            "1",
            "--rate",
            "2000",
            "--out",
            s(&th),
        ],
        vec![
            "diagnose",
            m,
            "--fault",
            "drift",
            "--t-end",
            "1",
            "--rate",
            "2000",
            "--thresholds",
            s(&th),
        ],
        vec![
            "campaign",
            m,
            "--runs",
            "2",
            "--t-end",
            "1",
            "--rate",
            "2000",
            "--thresholds",
            s(&th),
        ],
    ] {
        let (code, out, err) = run(&args);
        assert_eq!(code, Some(0), "{args:?}:\n{out}\n{err}");
        if args[0] == "diagnose" {
            assert!(
                out.contains("coherence vector:  [1]"),
                "the drift is detected: {out}"
            );
        }
    }
    // The model's equation i = U/R0 by hand: 0.5 A before the drift.
    assert!(text.lines().nth(2).unwrap().contains(",0.5"), "{text:.200}");
}

#[test]
fn a_fifo_that_nothing_writes_to_is_refused_not_waited_for_forever() {
    let dir = fresh_dir("fifo_in");
    let fifo = dir.join("model.bg");
    assert!(Command::new("mkfifo")
        .arg(&fifo)
        .status()
        .unwrap()
        .success());
    let started = std::time::Instant::now();
    let err = refused_with(1, &["check", s(&fifo)]);
    assert!(
        err.contains("FIFO (named pipe) that nothing writes to"),
        "{err}"
    );
    assert!(started.elapsed().as_secs() < 20);
    // A pipe with a writer (`bgfdi check <(cat model.bg)`) is read.
    let out = Command::new("bash")
        .arg("-c")
        .arg(format!(
            "{} check <(cat models/two_tank.bg)",
            env!("CARGO_BIN_EXE_bgfdi")
        ))
        .current_dir(root())
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}
