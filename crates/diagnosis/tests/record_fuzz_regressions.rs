//! Regression tests from fuzzing the measurement-file reader `parse_record` (`fuzz/`,
//! target `parse_record`; see docs/reliability.md, "Fuzzing"): it must return on any text,
//! and a record it accepts must be one the residual generator can run on.

use bgfdi_diagnosis::{parse_record, Diagnoser, ResidualSettings, MAX_MAGNITUDE};

const SENSORS: [&str; 4] = ["i_m", "omega_m", "v_r", "v_L"];

fn sensors() -> Vec<String> {
    SENSORS.iter().map(|s| s.to_string()).collect()
}

/// The fuzz target's oracle: `parse_record` returns, and an accepted record is well formed.
fn check(text: &str) -> Result<bgfdi_diagnosis::Record, String> {
    let min_rate = ResidualSettings::default().min_rate_hz();
    let max_rate = ResidualSettings::default().max_rate_hz();
    match parse_record(text, &sensors(), min_rate, max_rate) {
        Ok(r) => {
            assert!(r.t.len() >= 3, "{text:?}");
            assert_eq!(r.y.len(), SENSORS.len());
            let plausible = |v: &f64| v.is_finite() && v.abs() <= MAX_MAGNITUDE;
            assert!(r.t.iter().all(plausible), "{text:?}");
            for col in &r.y {
                assert_eq!(col.len(), r.t.len(), "{text:?}");
                assert!(col.iter().all(plausible), "{text:?}");
            }
            assert!(r.t.windows(2).all(|w| w[1] > w[0]), "{text:?}");
            assert!(r.h > 0.0 && r.h.is_finite(), "{text:?}");
            assert!(1.0 / r.h >= min_rate * (1.0 - 1e-9), "{text:?}");
            assert!(1.0 / r.h <= max_rate * (1.0 + 1e-9), "{text:?}");
            Ok(r)
        }
        Err(e) => {
            let msg = e.to_string();
            assert!(!msg.is_empty());
            Err(msg)
        }
    }
}

const HEADER: &str = "t,i_m,omega_m,v_r,v_L\n";

fn rows(times: &[&str]) -> String {
    let mut s = HEADER.to_string();
    for t in times {
        s.push_str(&format!("{t},1,2,3,4\n"));
    }
    s
}

#[test]
fn edge_records_return_and_accepted_ones_are_well_formed() {
    let wide_header = format!("{}{}\n", HEADER.trim_end(), ",x".repeat(5_000));
    let cases: Vec<String> = vec![
        String::new(),
        "\n\n  \n".into(),
        "#\n#\n".into(),
        "\u{feff}".into(),
        "\u{feff}\u{feff}t,i_m,omega_m,v_r,v_L\n".into(),
        "t".into(),
        ",".repeat(4_000),
        "t,t\n".into(),
        "\"\",\"\"\n".into(),
        "t,i_m,omega_m,v_r,v_L,é,日本\n0,1,2,3,4,5,6\n".into(),
        "t,i_m,omega_m,v_r,v_L\r\r\n0,1,2,3,4\r".into(),
        rows(&["0", "0.0005", "0.001"]),
        rows(&["-1e100", "-1e100", "-1e100"]),
        rows(&["-1e100", "0", "1e100"]),
        rows(&["0", "1e-300", "2e-300"]),
        rows(&["0", "5e-324", "1e-323"]),
        rows(&["1e15", "1.0000000000001e15", "1.0000000000002e15"]),
        rows(&["0", "0.0005", "0.001", "0.0015000001"]),
        rows(&["0", "nan", "1"]),
        rows(&["0", "+inf", "1"]),
        rows(&["0", "1e309", "1"]),
        rows(&["0", "0x10", "1"]),
        rows(&["0", " ", "1"]),
        rows(&["0", "١", "1"]),
        format!("{wide_header}0{}\n", ",1".repeat(5_004)),
    ];
    for text in &cases {
        let _ = check(text);
    }
}

#[test]
fn a_utf8_bom_before_the_header_is_stripped() {
    let text = format!("\u{feff}{}", rows(&["0", "0.0005", "0.001"]));
    assert!(check(&text).is_ok());
}

#[test]
fn a_hundred_thousand_rows_parse() {
    let mut text = String::from(HEADER);
    for i in 0..100_000 {
        text.push_str(&format!("{:e},1,2,3,4\n", i as f64 * 1e-4));
    }
    let r = check(&text).expect("a regular 10 kHz record");
    assert_eq!(r.t.len(), 100_000);
}

// ---- records too fast for the residual generator -------------------------------------
//
// Before the reader had an upper bound on the sample rate it accepted records sampled
// 1e-300 s (or one subnormal, 5e-324 s) apart. `ResidualGenerator::new` then sized its
// moving window `(window_s / h).round() as usize`, which saturated at `usize::MAX`, and
// `vec![0.0; window * ns]` panicked ("attempt to multiply with overflow" in a debug build,
// "capacity overflow" in a release build, where `bgfdi residuals --measurements` stopped
// on an internal error); between about 1e10 Hz and 1e18 Hz the allocation was merely
// enormous and aborted the process. The moving window is gone (observer-corrected states
// need no history), and the reader still refuses rates above
// `ResidualSettings::max_rate_hz` (10^5 samples per filter period, where the discrete
// filter's coefficients lose their precision) with a message on the `t` column; the
// generator copes with any interval for callers that bypass the reader.

fn too_fast(times: &[&str]) {
    let e = check(&rows(times)).expect_err("a record too fast for the residual filters");
    assert!(e.contains("column `t`"), "{e}");
    assert!(
        e.contains("is above the") && e.contains("residual filters support"),
        "{e}"
    );
    assert!(e.contains("hint: check the time column's unit"), "{e}");
    // The generator itself copes with the interval, reader or not.
    let src = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../../models/ema.bg"))
        .expect("models/ema.bg");
    let model = bgfdi_model::parse_model("ema.bg", &src).expect("the EMA parses");
    let d = Diagnoser::new(&model, &src, ResidualSettings::default()).expect("the EMA has a DBG");
    let h: f64 = times[1].parse().unwrap();
    let mut g = d.generator(h);
    let mut out = vec![0.0; g.len()];
    let u = vec![0.0; model.signals.len()];
    for k in 0..3 {
        g.push(k as f64 * h, &[0.0; 4], &u, &mut out);
    }
    assert_eq!(out.len(), SENSORS.len());
}

#[test]
fn a_record_sampled_1e300_times_a_second_is_refused_and_does_not_crash_the_residuals() {
    too_fast(&["0", "1e-300", "2e-300", "3e-300"]);
}

#[test]
fn a_record_with_a_subnormal_sampling_interval_is_refused_and_does_not_crash_the_residuals() {
    too_fast(&["0", "5e-324", "1e-323", "1.5e-323"]);
}

#[test]
fn the_fastest_record_the_window_holds_is_accepted() {
    let h = 1.0 / ResidualSettings::default().max_rate_hz();
    let t: Vec<String> = (0..4).map(|k| format!("{:e}", k as f64 * h)).collect();
    let t: Vec<&str> = t.iter().map(|s| s.as_str()).collect();
    assert!(check(&rows(&t)).is_ok());
}

// ---- the model pipeline past the parser -------------------------------------------------
//
// Found while sizing the model fuzz target's inputs, not by a record: the parser now bounds
// expression depth (400) and submodel nesting (200), but an expression can also grow deep
// through the bond graph's structure. `n` transformers in series make the capacitor's rate
// `m * (m * (... q / C))`, `n` levels deep, and printing it (`bgfdi equations`,
// `Equations::to_text`, `Equations::display`) recursed once per level in
// `bgfdi_expr::pool::Pool::fmt`; derivation, compilation and evaluation coped with 100,000
// levels, but printing overflowed an 8 MiB stack at about 27,000 levels in a release build
// (a 1.4 MB model) and about 3,500 in a debug build (200 KB). `Pool::fmt` now works from an
// explicit stack. The test lives
// here because the diagnosis crate depends on bgfdi-equations (the model crate's tests
// cannot reach it).

fn transformer_chain(n: usize) -> String {
    let mut s = String::from(
        "param m = 1.001\nparam C = 1\nparam R = 1\nSe U = 1\n1 j0\nU -> j0\nR r = R\nj0 -> r\n",
    );
    for i in 1..=n {
        s.push_str(&format!(
            "TF t{i} = m\n1 j{i}\nj{} -> t{i}\nt{i} -> j{i}\n",
            i - 1
        ));
    }
    s.push_str(&format!("C c = C\nj{n} -> c\nDf i on j0\n"));
    s
}

#[test]
fn printing_the_equations_of_a_long_transformer_chain_does_not_overflow_the_stack() {
    const NAME: &str =
        "printing_the_equations_of_a_long_transformer_chain_does_not_overflow_the_stack";
    const CHILD: &str = "BGFDI_FUZZ_REGRESSION_CHILD";
    if std::env::var_os(CHILD).is_some() {
        // In the child: on a thread with a main thread's 8 MiB stack, as the CLI runs.
        std::thread::Builder::new()
            .stack_size(8 << 20)
            .spawn(|| {
                let src = transformer_chain(30_000);
                let model = bgfdi_model::parse_model("chain.bg", &src).expect("the chain parses");
                let eqs = bgfdi_equations::derive_equations(&model).expect("explicit equations");
                assert_eq!(eqs.states.len(), 1);
                assert!(eqs.to_text().contains("d(c.q)/dt"));
            })
            .expect("spawn")
            .join()
            .expect("no panic");
        return;
    }
    // A stack overflow aborts the process: run the case in a child and check how it ended.
    let out = std::process::Command::new(std::env::current_exe().expect("test binary"))
        .args([NAME, "--exact", "--include-ignored", "--test-threads=1"])
        .env(CHILD, "1")
        .output()
        .expect("run the test binary");
    assert!(
        out.status.success() && String::from_utf8_lossy(&out.stdout).contains("1 passed"),
        "the child ended with {} (a stack overflow aborts with SIGABRT)\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
}
