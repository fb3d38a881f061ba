//! A residual that is not a number is an error naming it, never a NaN that raises no
//! alarm: the tank's DBG relation reads `sqrt(h)`, and with sensor noise the measured
//! level of the empty tank dips below 0 in the first samples.

mod common;

use common::{bgfdi, texts};

#[test]
fn a_relation_leaving_its_domain_on_noisy_data_stops_calibration_with_its_name() {
    let out = std::env::temp_dir().join(format!("bgfdi-nonfinite-{}.json", std::process::id()));
    let o = bgfdi(&[
        "calibrate",
        "tests/models/sqrt_tank.bg",
        "--runs",
        "2",
        "--noise",
        "0.01",
        "--t-end",
        "20",
        "--rate",
        "10",
        "--out",
        out.to_str().unwrap(),
        "--force",
    ]);
    let (_, err) = texts(&o);
    assert_ne!(o.status.code(), Some(0), "{err}");
    assert!(
        err.contains("residual `r_h` is NaN")
            && err.contains("sqrt(h)")
            && err.contains("leaves its domain"),
        "{err}"
    );
    assert!(!out.exists(), "no thresholds file is written");
}
