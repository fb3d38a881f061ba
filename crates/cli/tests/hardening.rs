//! Hardening of the command line (issue 5): bad measurement files, numerical failures,
//! file safety and determinism.
//!
//! * `tests/malformed_measurements/` holds one EMA measurement file per kind of mistake
//!   (derived from `bgfdi simulate models/ema.bg --t-end 0.02`). Files whose name starts
//!   with `accepted_` are valid variants that must be accepted; every other file must be
//!   refused by `bgfdi residuals` with a located message, compared with
//!   `tests/golden/malformed_measurements/<stem>.txt` (regenerate with
//!   `BLESS=1 cargo test -p bgfdi --test hardening` and read the diff). The policy of each
//!   case is documented in docs/reliability.md, "Bad input policies".
//! * `tests/models/numerics/` holds small models whose simulation fails numerically: the
//!   failure must be an error (time, states, hint), never NaN in a CSV.
//! * Outputs are never overwritten without `--force`, a failed run leaves no file behind,
//!   reading a model never modifies it.
//! * Same inputs, same bytes: noisy simulations, campaigns on 1 or 2 threads, calibrations.
//!
//! Bugs this suite found (and that were fixed) are pinned by the tests named `bug_*`; the
//! corpus files involved are listed in [`FIXED_BUGS`] with what was wrong.

mod common;

use common::{bgfdi, golden, root, texts};
use std::collections::BTreeSet;
use std::fs;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

/// The corpus folder, relative to the repository root (the path shown in messages).
const DIR: &str = "tests/malformed_measurements";

/// The EMA model the corpus is written for.
const EMA: &str = "models/ema.bg";

/// Corpus files whose behaviour was wrong (now fixed), with what was wrong. They are left
/// out of the corpus tests and checked by [`bug_measurement_policies`].
const FIXED_BUGS: &[(&str, &str)] = &[
    (
        "accepted_rate_exactly_minimum.csv",
        "written by `bgfdi simulate --rate 2000`, exactly the documented minimum (20 x 100 Hz), \
         and refused with `sample rate 2000.0 Hz is below the 2000.0 Hz`: the median interval \
         is 0.0005000000000000004 s, the rate 1999.9999999999982 Hz",
    ),
    (
        "accepted_utf8_bom.csv",
        "a UTF-8 byte-order mark (spreadsheet export) hides the `t` column: refused with \
         `no `t` column in the header (\\u{feff}t, ...)`, the mark invisible in the message",
    ),
    (
        "huge_value.csv",
        "a finite but huge sample (i_m = 1e308 at row 26) is accepted and the residual CSV \
         silently holds inf and NaN from t = 0.0024 s (row 26) on",
    ),
];

/// Where each refused corpus file must be located: (file, row, column).
const LOCATIONS: &[(&str, Option<usize>, Option<&str>)] = &[
    ("blank_lines_only.csv", None, None),
    ("decreasing_timestamp.csv", Some(16), Some("t")),
    ("duplicated_column.csv", Some(1), Some("i_m")),
    ("duplicated_timestamp.csv", Some(10), Some("t")),
    ("empty_cell.csv", Some(8), Some("v_L")),
    ("empty_file.csv", None, None),
    ("header_only.csv", None, None),
    ("inf_cell.csv", Some(30), Some("i_m")),
    ("irregular_timestamps.csv", Some(25), Some("t")),
    ("missing_row.csv", Some(34), Some("t")),
    ("missing_sensor_column.csv", Some(1), Some("v_L")),
    ("nan_cell.csv", Some(20), Some("v_r")),
    ("nan_timestamp.csv", Some(17), Some("t")),
    ("no_t_column.csv", Some(1), None),
    ("non_numeric_cell.csv", Some(12), Some("omega_m")),
    ("not_utf8.csv", None, None),
    ("other_model_rc.csv", Some(1), Some("i_m")),
    ("other_model_two_tank.csv", Some(1), Some("i_m")),
    ("overflowing_number.csv", Some(31), Some("v_L")),
    ("quoted_numbers.csv", Some(2), Some("t")),
    ("sample_rate_too_low.csv", None, Some("t")),
    ("sample_rate_too_high.csv", None, Some("t")),
    ("semicolon_separated.csv", Some(1), None),
    ("too_few_cells.csv", Some(7), None),
    ("too_many_cells.csv", Some(7), None),
    ("two_samples.csv", None, None),
];

// ---- helpers ----------------------------------------------------------------------------

/// A fresh, empty folder for one test.
fn fresh_dir(name: &str) -> PathBuf {
    let d = Path::new(env!("CARGO_TARGET_TMPDIR"))
        .join("hardening")
        .join(name);
    let _ = fs::remove_dir_all(&d);
    fs::create_dir_all(&d).expect("create the test folder");
    d
}

/// The names in a folder (hidden ones included), sorted.
fn listing(d: &Path) -> BTreeSet<String> {
    fs::read_dir(d)
        .map(|rd| {
            rd.map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
                .collect()
        })
        .unwrap_or_default()
}

fn names(list: &[&str]) -> BTreeSet<String> {
    list.iter().map(|s| s.to_string()).collect()
}

fn p(path: &Path) -> &str {
    path.to_str().expect("UTF-8 path")
}

/// Run `bgfdi` with extra environment variables.
fn bgfdi_env(args: &[&str], envs: &[(&str, &str)]) -> Output {
    let mut c = Command::new(env!("CARGO_BIN_EXE_bgfdi"));
    c.args(args).current_dir(root()).env("NO_COLOR", "1");
    for (k, v) in envs {
        c.env(k, v);
    }
    c.output().expect("run bgfdi")
}

/// Run `bgfdi`, killing it after `limit`; `None` when it had to be killed.
fn bgfdi_with_timeout(args: &[&str], limit: Duration) -> Option<Output> {
    let mut child = Command::new(env!("CARGO_BIN_EXE_bgfdi"))
        .args(args)
        .current_dir(root())
        .env("NO_COLOR", "1")
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("run bgfdi");
    let started = Instant::now();
    loop {
        if child.try_wait().expect("wait for bgfdi").is_some() {
            return Some(child.wait_with_output().expect("collect output"));
        }
        if started.elapsed() > limit {
            let _ = child.kill();
            let _ = child.wait();
            return None;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// A crash (panic or internal error) is never an acceptable way to refuse an input.
fn assert_no_crash(o: &Output, what: &str) {
    let (_, err) = texts(o);
    assert!(
        o.status.code() != Some(101)
            && !err.contains("panicked")
            && !err.contains("internal error"),
        "{what}: bgfdi crashed (status {:?}):\n{err}",
        o.status.code()
    );
}

/// The sorted `*.csv` files of the corpus.
fn corpus() -> Vec<String> {
    let mut files: Vec<String> = fs::read_dir(root().join(DIR))
        .expect("read tests/malformed_measurements")
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".csv"))
        .collect();
    files.sort();
    files
}

fn is_known_bug(file: &str) -> bool {
    FIXED_BUGS.iter().any(|(f, _)| *f == file)
}

/// `bgfdi residuals models/ema.bg --measurements DIR/file --out <dir>/r.csv`.
fn residuals_of(file: &str, dir: &Path) -> Output {
    let out = dir.join("r.csv");
    bgfdi(&[
        "residuals",
        EMA,
        "--measurements",
        &format!("{DIR}/{file}"),
        "--out",
        p(&out),
    ])
}

/// Every cell of a residual CSV after the header, parsed; panics on a non-number.
fn residual_values(csv: &str) -> Vec<Vec<f64>> {
    csv.lines()
        .skip(1)
        .map(|l| {
            l.split(',')
                .map(|c| c.parse::<f64>().unwrap_or_else(|_| panic!("cell `{c}`")))
                .collect()
        })
        .collect()
}

// ---- 1. bad measurement files -------------------------------------------------------------

/// Check one refused corpus file; `Err` with the reasons.
fn check_refused(file: &str) -> Result<(), String> {
    let dir = fresh_dir(&format!("refused_{}", file.trim_end_matches(".csv")));
    let o = residuals_of(file, &dir);
    let (_, err) = texts(&o);
    let mut wrong = Vec::new();
    if o.status.code() == Some(101) || err.contains("panicked") {
        wrong.push("bgfdi crashed".to_string());
    }
    if o.status.success() {
        wrong.push("accepted (exit status 0)".into());
    }
    let path = format!("{DIR}/{file}");
    if !err.starts_with(&format!("error: `{path}`")) {
        wrong.push(format!("the message does not start with `error: `{path}``"));
    }
    match LOCATIONS.iter().find(|(f, _, _)| *f == file) {
        None => wrong.push("no entry in LOCATIONS".into()),
        Some((_, row, col)) => {
            let first = err.lines().next().unwrap_or("");
            if let Some(r) = row {
                if !first.contains(&format!(": row {r}")) {
                    wrong.push(format!("row {r} not named in `{first}`"));
                }
            } else if first.contains(": row ") {
                wrong.push(format!("names a row where none applies: `{first}`"));
            }
            if let Some(c) = col {
                if !first.contains(&format!("column `{c}`")) {
                    wrong.push(format!("column `{c}` not named in `{first}`"));
                }
            }
        }
    }
    let left = listing(&dir);
    if !left.is_empty() {
        wrong.push(format!("files left behind: {left:?}"));
    }
    if !wrong.is_empty() {
        return Err(format!("{}\n--- stderr ---\n{err}", wrong.join("\n")));
    }
    let name = format!(
        "malformed_measurements/{}.txt",
        file.trim_end_matches(".csv")
    );
    std::panic::catch_unwind(|| golden(&name, &err)).map_err(|e| {
        e.downcast_ref::<String>()
            .cloned()
            .unwrap_or_else(|| "differs from its golden file".into())
    })
}

#[test]
fn malformed_measurement_files_are_refused_with_located_messages() {
    let files: Vec<String> = corpus()
        .into_iter()
        .filter(|f| !f.starts_with("accepted_") && !is_known_bug(f))
        .collect();
    assert!(
        files.len() >= 15,
        "only {} refused files in {DIR}",
        files.len()
    );
    let mut failures = Vec::new();
    for f in &files {
        if let Err(why) = check_refused(f) {
            failures.push(format!("{DIR}/{f}: {why}"));
        }
    }
    for (f, _, _) in LOCATIONS {
        if !files.iter().any(|x| x == f) {
            failures.push(format!(
                "LOCATIONS names {f}, which is not a refused corpus file"
            ));
        }
    }
    assert!(
        failures.is_empty(),
        "{} problem(s):\n\n{}",
        failures.len(),
        failures.join("\n\n")
    );
}

#[test]
fn every_measurement_golden_file_has_its_csv() {
    let Ok(entries) = fs::read_dir(root().join("tests/golden/malformed_measurements")) else {
        return;
    };
    let files = corpus();
    for e in entries {
        let name = e.unwrap().file_name().to_string_lossy().into_owned();
        let stem = name.trim_end_matches(".txt");
        assert!(
            files.contains(&format!("{stem}.csv")),
            "tests/golden/malformed_measurements/{name} has no {DIR}/{stem}.csv: delete it"
        );
    }
}

#[test]
fn valid_variants_of_a_measurement_file_are_accepted() {
    let files: Vec<String> = corpus()
        .into_iter()
        .filter(|f| f.starts_with("accepted_") && !is_known_bug(f))
        .collect();
    assert!(files.len() >= 5, "accepted files: {files:?}");
    let mut outputs = Vec::new();
    for f in &files {
        let dir = fresh_dir(&format!("accepted_{}", f.trim_end_matches(".csv")));
        let o = residuals_of(f, &dir);
        assert_no_crash(&o, f);
        let (_, err) = texts(&o);
        assert!(o.status.success(), "{DIR}/{f} was refused:\n{err}");
        assert_eq!(
            listing(&dir),
            names(&["r.csv"]),
            "{f}: files in the output folder"
        );
        let csv = fs::read_to_string(dir.join("r.csv")).unwrap();
        assert!(
            csv.starts_with("t,r_i_m,r_omega_m,r_v_r,r_v_L\n"),
            "{f}: header of the residuals: {}",
            csv.lines().next().unwrap_or("")
        );
        let v = residual_values(&csv);
        assert_eq!(v.len(), 51, "{f}: 51 samples expected");
        assert!(
            v.iter().flatten().all(|x| x.is_finite()),
            "{f}: non-finite residuals"
        );
        outputs.push((f.clone(), csv));
    }
    // Extra columns, column order, line endings and comment lines change nothing.
    let same = [
        "accepted_extra_columns.csv",
        "accepted_crlf_line_endings.csv",
        "accepted_reordered_columns.csv",
        "accepted_comments_and_blank_lines.csv",
    ];
    let reference = &outputs.iter().find(|(f, _)| f == same[0]).unwrap().1;
    for f in &same[1..] {
        let csv = &outputs.iter().find(|(g, _)| g == f).unwrap().1;
        assert!(
            csv == reference,
            "{f} gives other residuals than {}",
            same[0]
        );
    }
}

/// `diagnose --measurements` reads files with the same rules as `residuals`.
#[test]
fn diagnose_refuses_a_bad_measurement_file_too() {
    let o = bgfdi(&[
        "diagnose",
        EMA,
        "--measurements",
        "tests/malformed_measurements/nan_cell.csv",
        "--cal-runs",
        "1",
        "--t-end",
        "0.2",
    ]);
    assert_no_crash(&o, "diagnose nan_cell.csv");
    let (_, err) = texts(&o);
    assert!(!o.status.success(), "accepted:\n{err}");
    assert!(
        err.contains("row 20, column `v_r`: NaN is not a finite number"),
        "{err}"
    );
}

/// Intended behaviour of the corpus files in [`FIXED_BUGS`].
#[test]
fn bug_measurement_policies() {
    let mut failures = Vec::new();
    for (f, why) in FIXED_BUGS {
        let dir = fresh_dir(&format!("bug_{}", f.trim_end_matches(".csv")));
        let o = residuals_of(f, &dir);
        let (_, err) = texts(&o);
        if f.starts_with("accepted_") {
            if !o.status.success() {
                failures.push(format!("{f} is refused ({why}):\n{err}"));
            }
        } else if o.status.success() || !listing(&dir).is_empty() {
            failures.push(format!(
                "{f} is accepted and {:?} written ({why})",
                listing(&dir)
            ));
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n\n"));
}

// ---- 2. numerical failures ----------------------------------------------------------------

/// Simulate `model` with `extra` options into a fresh folder and check that it fails with
/// an error naming a time (`at t = <time_prefix>`), the given states and a hint, and that
/// neither the CSV nor the plot is left behind.
fn assert_numerical_failure(
    case: &str,
    model: &str,
    extra: &[&str],
    time_prefix: &str,
    states: &[&str],
) {
    let dir = fresh_dir(&format!("numerics_{case}"));
    let out = dir.join("x.csv");
    let plot = dir.join("x.svg");
    let mut args = vec!["simulate", model, "--out", p(&out), "--plot", p(&plot)];
    args.extend_from_slice(extra);
    let o = bgfdi(&args);
    assert_no_crash(&o, case);
    let (_, err) = texts(&o);
    assert_eq!(
        o.status.code(),
        Some(1),
        "{case}: exit status; stderr:\n{err}"
    );
    assert!(
        err.contains(&format!("t = {time_prefix}")),
        "{case}: the failure time `t = {time_prefix}...` is not named:\n{err}"
    );
    let state_line = err
        .lines()
        .find(|l| l.trim_start().starts_with("state: "))
        .unwrap_or_else(|| panic!("{case}: no `state:` line:\n{err}"));
    for s in states {
        assert!(
            state_line.contains(&format!("{s} = ")),
            "{case}: state `{s}` not named in `{state_line}`"
        );
    }
    assert!(
        err.lines().any(|l| l.trim_start().starts_with("hint: ")),
        "{case}: no hint:\n{err}"
    );
    assert!(!err.contains("NaN,"), "{case}: {err}");
    assert!(
        listing(&dir).is_empty(),
        "{case}: left behind {:?}",
        listing(&dir)
    );
}

#[test]
fn a_state_that_overflows_is_an_error() {
    assert_numerical_failure(
        "blowup_feedback",
        "tests/models/numerics/blowup_feedback.bg",
        &["--t-end", "0.01"],
        "0.0007",
        &["p"],
    );
}

#[test]
fn a_finite_time_blow_up_is_an_error() {
    assert_numerical_failure(
        "finite_time_blowup",
        "tests/models/numerics/finite_time_blowup.bg",
        &["--t-end", "2"],
        // The exact blow-up time is 1 s; the default BDF stops 2.6e-7 s before it.
        "0.99999",
        &["q"],
    );
}

#[test]
fn a_rate_that_becomes_nan_is_an_error() {
    assert_numerical_failure(
        "nan_rate",
        "tests/models/numerics/nan_rate.bg",
        &["--t-end", "1"],
        "0.5000",
        &["q"],
    );
}

#[test]
fn a_pole_the_solver_cannot_cross_is_an_error() {
    assert_numerical_failure(
        "pole_in_time",
        "tests/models/numerics/pole_in_time.bg",
        &["--t-end", "1"],
        "0.5000",
        &["q"],
    );
}

#[test]
fn impossible_tolerances_collapse_the_step_size_with_an_error() {
    assert_numerical_failure(
        "ema_rtol_1e-16",
        EMA,
        &["--t-end", "0.003", "--rtol", "1e-16", "--atol", "1e-30"],
        // BDF (the default) cannot take a first step (ESDIRK34 got to 1.95 ms).
        "0.000000000",
        &[
            "em.lambda_w",
            "em.h_m",
            "mpt.x_cr",
            "mpt.p_r",
            "coupling.x_cL",
            "load.p_L",
        ],
    );
}

#[test]
fn newton_divergence_is_an_error() {
    // The implicit stage equation of ideal Coulomb friction at rest has no solution.
    assert_numerical_failure(
        "coulomb_from_rest",
        "tests/models/numerics/coulomb_from_rest.bg",
        &["--t-end", "0.1"],
        // Within the first steps (BDF: 1.8e-9 s).
        "0.00000000",
        &["p"],
    );
    // log of a negative number at the initial state.
    assert_numerical_failure(
        "nan_initial_rate",
        "tests/models/numerics/nan_initial_rate.bg",
        &["--t-end", "0.1"],
        "0.000000000",
        &["q"],
    );
}

#[test]
fn a_failed_simulation_keeps_the_file_it_would_have_replaced() {
    let dir = fresh_dir("numerics_force_keeps_old");
    let out = dir.join("x.csv");
    fs::write(&out, "precious\n").unwrap();
    let o = bgfdi(&[
        "simulate",
        "tests/models/numerics/blowup_feedback.bg",
        "--t-end",
        "0.01",
        "--out",
        p(&out),
        "--force",
    ]);
    assert_no_crash(&o, "blowup --force");
    assert!(!o.status.success());
    assert_eq!(fs::read(&out).unwrap(), b"precious\n");
    assert_eq!(listing(&dir), names(&["x.csv"]));
}

#[test]
fn bug_a_sensor_output_that_becomes_nan_is_an_error() {
    // Today: exit 0 and `u` is NaN from t = 0.5001 s on (with --noise 0.01, from t = 0).
    assert_numerical_failure(
        "nan_output",
        "tests/models/numerics/nan_output.bg",
        &["--t-end", "1"],
        "0.5",
        &["q"],
    );
}

#[test]
fn bug_chattering_friction_fails_in_bounded_time() {
    // Today: progress stops at t = 0.0122 s and the run never ends (killed after the limit).
    let dir = fresh_dir("numerics_zeno");
    let out = dir.join("x.csv");
    let o = bgfdi_with_timeout(
        &[
            "simulate",
            "tests/models/numerics/coulomb_zeno.bg",
            "--t-end",
            "0.05",
            "--out",
            p(&out),
        ],
        Duration::from_secs(30),
    )
    .expect("the simulation did not end within 30 s");
    let (_, err) = texts(&o);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(err.contains("hint: "), "{err}");
    assert!(listing(&dir).is_empty());
}

// ---- 3. files -----------------------------------------------------------------------------

const PRECIOUS: &[u8] = b"precious: not written by bgfdi\n";

/// Run a command that must be refused because `existing` exists: non-zero status, a
/// message asking for --force, `existing` unchanged.
fn assert_refused_overwrite(what: &str, args: &[&str], existing: &Path) {
    let before = fs::read(existing).unwrap();
    let o = bgfdi(args);
    assert_no_crash(&o, what);
    let (_, err) = texts(&o);
    assert!(
        !o.status.success(),
        "{what}: overwrote without --force:\n{err}"
    );
    assert!(
        err.contains("--force"),
        "{what}: no mention of --force:\n{err}"
    );
    assert_eq!(
        fs::read(existing).unwrap(),
        before,
        "{what}: the file changed"
    );
}

#[test]
fn outputs_are_never_overwritten_without_force() {
    let d = fresh_dir("no_force");
    let file = |n: &str| {
        let f = d.join(n);
        fs::write(&f, PRECIOUS).unwrap();
        f
    };
    let run_csv = file("run.csv");
    assert_refused_overwrite(
        "simulate --out",
        &["simulate", EMA, "--t-end", "0.01", "--out", p(&run_csv)],
        &run_csv,
    );
    let run_svg = file("run.svg");
    let new_csv = d.join("new.csv");
    assert_refused_overwrite(
        "simulate --plot",
        &[
            "simulate",
            EMA,
            "--t-end",
            "0.01",
            "--out",
            p(&new_csv),
            "--plot",
            p(&run_svg),
        ],
        &run_svg,
    );
    let th = file("th.json");
    assert_refused_overwrite(
        "calibrate",
        &[
            "calibrate",
            EMA,
            "--runs",
            "1",
            "--t-end",
            "0.2",
            "--out",
            p(&th),
        ],
        &th,
    );
    let meas = "tests/malformed_measurements/accepted_extra_columns.csv";
    let r = file("r.csv");
    assert_refused_overwrite(
        "residuals --out",
        &["residuals", EMA, "--measurements", meas, "--out", p(&r)],
        &r,
    );
    let r_svg = file("r.svg");
    let new_r = d.join("new_r.csv");
    assert_refused_overwrite(
        "residuals --plot",
        &[
            "residuals",
            EMA,
            "--measurements",
            meas,
            "--out",
            p(&new_r),
            "--plot",
            p(&r_svg),
        ],
        &r_svg,
    );
    let draw = file("ema.svg");
    assert_refused_overwrite("draw", &["draw", EMA, "--out", p(&draw)], &draw);
    let dot = file("ema.dot");
    assert_refused_overwrite(
        "draw --dbg",
        &["draw", EMA, "--dbg", "--out", p(&dot)],
        &dot,
    );
    let diag = file("diag.svg");
    assert_refused_overwrite(
        "diagnose --plot",
        &[
            "diagnose",
            EMA,
            "--cal-runs",
            "1",
            "--t-end",
            "0.2",
            "--plot",
            p(&diag),
        ],
        &diag,
    );
    let camp = d.join("camp");
    fs::create_dir(&camp).unwrap();
    let md = camp.join("campaign.md");
    fs::write(&md, PRECIOUS).unwrap();
    let csv = camp.join("campaign.csv");
    fs::write(&csv, PRECIOUS).unwrap();
    assert_refused_overwrite(
        "campaign",
        &[
            "campaign",
            EMA,
            "--runs",
            "1",
            "--cal-runs",
            "1",
            "--t-end",
            "0.2",
            "--fault",
            "open_circuit",
            "--out",
            p(&camp),
        ],
        &md,
    );
    assert_eq!(fs::read(&csv).unwrap(), PRECIOUS);
    let report = d.join("report");
    fs::create_dir(&report).unwrap();
    let index = report.join("index.md");
    fs::write(&index, PRECIOUS).unwrap();
    assert_refused_overwrite(
        "demo",
        &[
            "demo",
            "--model",
            "tests/models/rc.bg",
            "--runs",
            "1",
            "--out",
            p(&report),
        ],
        &index,
    );
    assert_eq!(
        listing(&report),
        names(&["index.md"]),
        "demo wrote into the report"
    );
    // Nothing else appeared: no new file, no temporary file.
    assert_eq!(
        listing(&d),
        names(&[
            "camp", "diag.svg", "ema.dot", "ema.svg", "r.csv", "r.svg", "report", "run.csv",
            "run.svg", "th.json",
        ])
    );
    assert_eq!(listing(&camp), names(&["campaign.csv", "campaign.md"]));
}

#[test]
fn force_replaces_outputs() {
    let d = fresh_dir("force");
    let file = |n: &str| {
        let f = d.join(n);
        fs::write(&f, PRECIOUS).unwrap();
        f
    };
    let replaced = |f: &Path, starts: &str| {
        let text = fs::read_to_string(f).unwrap();
        assert!(
            text.starts_with(starts),
            "{}: not replaced (starts with {:?})",
            f.display(),
            &text[..text.len().min(40)]
        );
    };
    let ok = |what: &str, args: &[&str]| {
        let o = bgfdi(args);
        assert_no_crash(&o, what);
        assert!(o.status.success(), "{what}:\n{}", texts(&o).1);
    };
    let (run_csv, run_svg) = (file("run.csv"), file("run.svg"));
    ok(
        "simulate",
        &[
            "simulate",
            EMA,
            "--t-end",
            "0.01",
            "--out",
            p(&run_csv),
            "--plot",
            p(&run_svg),
            "--force",
        ],
    );
    replaced(&run_csv, "t,i_m,omega_m,v_r,v_L");
    replaced(&run_svg, "<");
    let th = file("th.json");
    ok(
        "calibrate",
        &[
            "calibrate",
            EMA,
            "--runs",
            "1",
            "--t-end",
            "0.2",
            "--out",
            p(&th),
            "--force",
        ],
    );
    replaced(&th, "{");
    let (r, r_svg) = (file("r.csv"), file("r.svg"));
    ok(
        "residuals",
        &[
            "residuals",
            EMA,
            "--measurements",
            p(&run_csv),
            "--out",
            p(&r),
            "--plot",
            p(&r_svg),
            "--force",
        ],
    );
    replaced(&r, "t,r_i_m");
    replaced(&r_svg, "<");
    let (svg, dot) = (file("ema.svg"), file("ema.dot"));
    ok("draw svg", &["draw", EMA, "--out", p(&svg), "--force"]);
    replaced(&svg, "<");
    ok("draw dot", &["draw", EMA, "--out", p(&dot), "--force"]);
    replaced(&dot, "digraph");
    let diag = file("diag.svg");
    ok(
        "diagnose",
        &[
            "diagnose",
            EMA,
            "--cal-runs",
            "1",
            "--t-end",
            "0.2",
            "--plot",
            p(&diag),
            "--force",
        ],
    );
    replaced(&diag, "<");
    let camp = d.join("camp");
    fs::create_dir(&camp).unwrap();
    fs::write(camp.join("campaign.md"), PRECIOUS).unwrap();
    fs::write(camp.join("campaign.csv"), PRECIOUS).unwrap();
    ok(
        "campaign",
        &[
            "campaign",
            EMA,
            "--runs",
            "1",
            "--cal-runs",
            "1",
            "--t-end",
            "0.2",
            "--fault",
            "open_circuit",
            "--out",
            p(&camp),
            "--force",
        ],
    );
    replaced(&camp.join("campaign.md"), "| scenario");
    replaced(&camp.join("campaign.csv"), "scenario,");
    let report = d.join("report");
    fs::create_dir(&report).unwrap();
    fs::write(report.join("index.md"), PRECIOUS).unwrap();
    ok(
        "demo",
        &[
            "demo",
            "--model",
            "tests/models/rc.bg",
            "--runs",
            "1",
            "--out",
            p(&report),
            "--force",
        ],
    );
    replaced(&report.join("index.md"), "#");
    for (folder, list) in [
        (&d, listing(&d)),
        (&camp, listing(&camp)),
        (&report, listing(&report)),
    ] {
        assert!(
            !list
                .iter()
                .any(|n| n.ends_with(".tmp") || n.starts_with('.')),
            "temporary files left in {}: {list:?}",
            folder.display()
        );
    }
    assert_eq!(
        listing(&d),
        names(&[
            "camp", "diag.svg", "ema.dot", "ema.svg", "r.csv", "r.svg", "report", "run.csv",
            "run.svg", "th.json",
        ])
    );
}

#[test]
fn failed_runs_leave_no_file_behind() {
    let d = fresh_dir("failed_runs");
    let x = d.join("x.csv");
    let svg = d.join("x.svg");
    let json = d.join("th.json");
    let pdf = d.join("x.pdf");
    let cases: Vec<(&str, Vec<&str>)> = vec![
        (
            "simulate, numerical failure",
            vec![
                "simulate",
                "tests/models/numerics/blowup_feedback.bg",
                "--t-end",
                "0.01",
                "--out",
                p(&x),
                "--plot",
                p(&svg),
            ],
        ),
        (
            "simulate, unknown fault",
            vec!["simulate", EMA, "--fault", "no_such_fault", "--out", p(&x)],
        ),
        (
            "simulate, malformed model",
            vec!["simulate", "tests/malformed/missing_law.bg", "--out", p(&x)],
        ),
        (
            "residuals, bad measurements",
            vec![
                "residuals",
                EMA,
                "--measurements",
                "tests/malformed_measurements/nan_cell.csv",
                "--out",
                p(&x),
                "--plot",
                p(&svg),
            ],
        ),
        (
            "calibrate, bad option",
            vec![
                "calibrate",
                EMA,
                "--runs",
                "1",
                "--margin",
                "0.5",
                "--out",
                p(&json),
            ],
        ),
        (
            "calibrate, numerical failure",
            vec![
                "calibrate",
                "tests/models/numerics/blowup_feedback.bg",
                "--runs",
                "1",
                "--t-end",
                "0.01",
                "--out",
                p(&json),
            ],
        ),
        (
            "draw, malformed model",
            vec!["draw", "tests/malformed/missing_law.bg", "--out", p(&svg)],
        ),
        ("draw, unknown format", vec!["draw", EMA, "--out", p(&pdf)]),
        (
            "diagnose, unknown fault",
            vec![
                "diagnose",
                EMA,
                "--fault",
                "no_such_fault",
                "--plot",
                p(&svg),
            ],
        ),
    ];
    for (what, args) in &cases {
        let o = bgfdi(args);
        assert_no_crash(&o, what);
        assert!(!o.status.success(), "{what}: succeeded:\n{}", texts(&o).1);
        let left = listing(&d);
        assert!(left.is_empty(), "{what}: left behind {left:?}");
    }
}

#[test]
fn bug_failed_runs_leave_partial_outputs() {
    let mut failures = Vec::new();
    // (a) simulate writes the CSV, then fails on the plot's missing folder.
    let d = fresh_dir("bug_simulate_plot");
    let o = bgfdi(&[
        "simulate",
        EMA,
        "--t-end",
        "0.01",
        "--out",
        p(&d.join("x.csv")),
        "--plot",
        p(&d.join("no_such_folder/x.svg")),
    ]);
    if o.status.success() || !listing(&d).is_empty() {
        failures.push(format!(
            "simulate --plot into a missing folder: status {:?}, left {:?}",
            o.status.code(),
            listing(&d)
        ));
    }
    // (b) residuals writes the CSV, then fails on the plot's missing folder.
    let d = fresh_dir("bug_residuals_plot");
    let o = bgfdi(&[
        "residuals",
        EMA,
        "--measurements",
        "tests/malformed_measurements/accepted_extra_columns.csv",
        "--out",
        p(&d.join("r.csv")),
        "--plot",
        p(&d.join("no_such_folder/r.svg")),
    ]);
    if o.status.success() || !listing(&d).is_empty() {
        failures.push(format!(
            "residuals --plot into a missing folder: status {:?}, left {:?}",
            o.status.code(),
            listing(&d)
        ));
    }
    // (c) campaign: campaign.csv exists, campaign.md does not: md is written, then the run
    // fails on csv (after the whole campaign has run).
    let d = fresh_dir("bug_campaign_half");
    fs::write(d.join("campaign.csv"), PRECIOUS).unwrap();
    let o = bgfdi(&[
        "campaign",
        EMA,
        "--runs",
        "1",
        "--cal-runs",
        "1",
        "--t-end",
        "0.2",
        "--fault",
        "open_circuit",
        "--out",
        p(&d),
    ]);
    if o.status.success() || listing(&d) != names(&["campaign.csv"]) {
        failures.push(format!(
            "campaign with an existing campaign.csv: status {:?}, folder {:?}",
            o.status.code(),
            listing(&d)
        ));
    }
    // (d) demo replaces files of a folder without index.md without --force.
    let d = fresh_dir("bug_demo_no_index");
    fs::write(d.join("thresholds.json"), PRECIOUS).unwrap();
    let o = bgfdi(&[
        "demo",
        "--model",
        "tests/models/rc.bg",
        "--runs",
        "1",
        "--out",
        p(&d),
    ]);
    if fs::read(d.join("thresholds.json")).unwrap() != PRECIOUS {
        failures.push(format!(
            "demo overwrote thresholds.json without --force (status {:?})",
            o.status.code()
        ));
    }
    // (e) demo with a missing model leaves an empty report folder.
    let d = fresh_dir("bug_demo_missing_model");
    let report = d.join("report");
    let o = bgfdi(&["demo", "--model", "no_such_model.bg", "--out", p(&report)]);
    if o.status.success() || report.exists() {
        failures.push(format!(
            "demo with a missing model: status {:?}, created {}",
            o.status.code(),
            report.display()
        ));
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

#[test]
fn reading_a_model_never_modifies_it() {
    let d = fresh_dir("model_read_only");
    let model = d.join("ema.bg");
    fs::copy(root().join(EMA), &model).unwrap();
    let out = fresh_dir("model_read_only_out");
    let before = fs::read(&model).unwrap();
    let mtime = fs::metadata(&model).unwrap().modified().unwrap();
    let m = p(&model);
    let x = out.join("x.csv");
    let svg = out.join("dbg.svg");
    let runs: Vec<Vec<&str>> = vec![
        vec!["check", m],
        vec!["check", m, "--format", "json"],
        vec!["draw", m, "--dbg", "--out", p(&svg)],
        vec!["equations", m],
        vec!["equations", m, "--format", "json"],
        vec!["simulate", m, "--t-end", "0.01", "--out", p(&x)],
        vec!["dbg", m],
        vec!["fsm", m],
        vec!["diagnose", m, "--cal-runs", "1", "--t-end", "0.2"],
    ];
    for args in &runs {
        let o = bgfdi(args);
        assert_no_crash(&o, args[0]);
        assert!(o.status.success(), "{args:?}:\n{}", texts(&o).1);
        assert_eq!(
            fs::read(&model).unwrap(),
            before,
            "{args:?} modified the model"
        );
        assert_eq!(
            fs::metadata(&model).unwrap().modified().unwrap(),
            mtime,
            "{args:?} touched the model"
        );
        assert_eq!(
            listing(&d),
            names(&["ema.bg"]),
            "{args:?} wrote beside the model"
        );
    }
}

// ---- 4. determinism -----------------------------------------------------------------------

#[test]
fn noisy_simulations_are_reproducible_bit_for_bit() {
    let d = fresh_dir("determinism_simulate");
    let sim = |name: &str, seed: &str| {
        let f = d.join(name);
        let o = bgfdi(&[
            "simulate",
            EMA,
            "--t-end",
            "0.05",
            "--noise",
            "0.01",
            "--seed",
            seed,
            "--out",
            p(&f),
        ]);
        assert!(o.status.success(), "{}", texts(&o).1);
        fs::read(&f).unwrap()
    };
    let a = sim("a.csv", "7");
    let b = sim("b.csv", "7");
    let c = sim("c.csv", "8");
    assert!(a == b, "same seed, different bytes");
    assert!(a != c, "seeds 7 and 8 gave the same noise");
}

#[test]
fn campaigns_do_not_depend_on_the_number_of_threads() {
    let d = fresh_dir("determinism_campaign");
    let run = |threads: &str| {
        let out = d.join(format!("threads_{threads}"));
        let o = bgfdi_env(
            &[
                "campaign",
                EMA,
                "--runs",
                "3",
                "--cal-runs",
                "3",
                "--t-end",
                "1.2",
                "--fault",
                "open_circuit",
                "--fault",
                "backlash",
                "--out",
                p(&out),
            ],
            &[("RAYON_NUM_THREADS", threads)],
        );
        assert!(o.status.success(), "{}", texts(&o).1);
        (
            fs::read(out.join("campaign.csv")).unwrap(),
            fs::read(out.join("campaign.md")).unwrap(),
            o.stdout,
        )
    };
    let one = run("1");
    let two = run("2");
    assert!(
        one.0 == two.0,
        "campaign.csv differs between 1 and 2 threads"
    );
    assert!(
        one.1 == two.1,
        "campaign.md differs between 1 and 2 threads"
    );
    assert!(
        one.2 == two.2,
        "the printed table differs between 1 and 2 threads"
    );
}

#[test]
fn calibrations_are_reproducible() {
    let d = fresh_dir("determinism_calibrate");
    let run = |name: &str, threads: &str| {
        let f = d.join(name);
        let o = bgfdi_env(
            &[
                "calibrate",
                EMA,
                "--runs",
                "3",
                "--t-end",
                "0.3",
                "--out",
                p(&f),
            ],
            &[("RAYON_NUM_THREADS", threads)],
        );
        assert!(o.status.success(), "{}", texts(&o).1);
        fs::read(&f).unwrap()
    };
    let a = run("a.json", "2");
    let b = run("b.json", "2");
    let c = run("c.json", "1");
    assert!(a == b, "two calibrations gave different JSON");
    assert!(a == c, "calibration differs between 1 and 2 threads");
    let v: serde_json::Value = serde_json::from_slice(&a).unwrap();
    assert_eq!(v["runs"], 3);
}
