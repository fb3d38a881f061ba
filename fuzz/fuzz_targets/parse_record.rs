//! Fuzz the measurement-file readers with the EMA's four sensors and the residual filters'
//! default minimum and maximum rates: `bgfdi_diagnosis::parse_record` (CSV text), and, for
//! an input that starts with Parquet's magic `PAR1` (the seeds include small Parquet
//! records written by `bgfdi simulate`), `parse_record_parquet`. Any panic is a finding;
//! on success the record's invariants are checked too, the same for both readers.
#![no_main]

use libfuzzer_sys::fuzz_target;

/// libFuzzer's panic hook aborts on any panic. A panic of the parquet crate inside
/// `read_parquet` is caught there and becomes an error (as in the `bgfdi` binary, whose hook
/// stays quiet for it); every other panic is a finding.
fn hook() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        let fuzzer_hook = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            if bgfdi_sim::table::decoding_parquet() {
                return;
            }
            fuzzer_hook(info);
        }));
    });
}

fuzz_target!(|data: &[u8]| {
    hook();
    let sensors: Vec<String> = ["i_m", "omega_m", "v_r", "v_L"]
        .iter()
        .map(|s| s.to_string())
        .collect();
    let parsed = if data.starts_with(b"PAR1") {
        bgfdi_diagnosis::parse_record_parquet(data.to_vec(), &sensors, 2000.0, 2.097152e7)
    } else {
        let Ok(text) = std::str::from_utf8(data) else {
            return;
        };
        bgfdi_diagnosis::parse_record(text, &sensors, 2000.0, 2.097152e7)
    };
    match parsed {
        Ok(r) => {
            assert!(r.t.len() >= 3, "fewer than three samples accepted");
            assert_eq!(r.y.len(), sensors.len());
            let plausible = |v: &f64| v.is_finite() && v.abs() <= bgfdi_diagnosis::MAX_MAGNITUDE;
            assert!(r.t.iter().all(plausible), "implausible time accepted");
            for col in &r.y {
                assert_eq!(col.len(), r.t.len());
                assert!(col.iter().all(plausible), "implausible sample accepted");
            }
            assert!(
                r.t.windows(2).all(|w| w[1] > w[0]),
                "non-increasing time accepted"
            );
            assert!(r.h > 0.0 && r.h.is_finite());
            // The reader allows a relative 1e-9 below the minimum (rounding of 1/h).
            assert!(
                1.0 / r.h >= 2000.0 * (1.0 - 1e-9),
                "rate below the minimum accepted"
            );
            assert!(
                1.0 / r.h <= 2.097152e7 * (1.0 + 1e-9),
                "rate above the maximum accepted"
            );
        }
        Err(e) => {
            let _ = e.to_string();
        }
    }
});
