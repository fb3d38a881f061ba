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
    match parse_record(text, &sensors(), min_rate) {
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

// ---- accepted records the residual generator cannot run on ---------------------------
//
// `parse_record` has a lower bound on the sample rate but none above it, so it accepts
// records sampled 1e-300 s (or one subnormal, 5e-324 s) apart. `ResidualGenerator::new`
// (residual.rs:152-167) then sizes its moving window `(window_s / h).round() as usize`,
// which saturates at `usize::MAX`, and `vec![0.0; window * ns]` panics ("attempt to
// multiply with overflow" in a debug build, "capacity overflow" in a release build, where
// `bgfdi residuals --measurements` stops on an internal error). Between about
// 1e10 Hz and 1e18 Hz the same allocation is merely enormous and aborts the process
// ("memory allocation failed"). Either the reader rejects such rates or the generator
// copes; only the crash is the bug.

fn residuals_of(text: &str) {
    let r = check(text).expect("parse_record accepts this record (the premise of the test)");
    let src = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../../models/ema.bg"))
        .expect("models/ema.bg");
    let model = bgfdi_model::parse_model("ema.bg", &src).expect("the EMA parses");
    let d = Diagnoser::new(&model, &src, ResidualSettings::default()).expect("the EMA has a DBG");
    let res = d.residuals(&r.t, &r.y);
    assert_eq!(res.len(), SENSORS.len());
}

#[test]
#[ignore = "panics in bgfdi_diagnosis::residual::ResidualGenerator::new, residual.rs:167 (`window * ns`: multiply with overflow in debug builds, capacity overflow in release) for a record parse_record accepts with h = 1e-300 s"]
fn a_record_sampled_1e300_times_a_second_does_not_crash_the_residuals() {
    residuals_of(&rows(&["0", "1e-300", "2e-300", "3e-300"]));
}

#[test]
#[ignore = "panics in bgfdi_diagnosis::residual::ResidualGenerator::new, residual.rs:167 (`window * ns`: multiply with overflow in debug builds, capacity overflow in release) for a record parse_record accepts with a subnormal interval h = 5e-324 s (1/h is infinite)"]
fn a_record_with_a_subnormal_sampling_interval_does_not_crash_the_residuals() {
    residuals_of(&rows(&["0", "5e-324", "1e-323", "1.5e-323"]));
}
