//! Fuzz the thresholds-file reader: arbitrary text to `bgfdi_diagnosis::Thresholds::from_json`
//! (parse and self-consistency check) and, on success, everything `bgfdi fsm / residuals /
//! diagnose / campaign --thresholds FILE` does with an accepted file before and while
//! deciding: `check` against the Diagnoser of `models/ema.bg` (built once), `check_rate`
//! with the calibration's own rate and a few others, and for a file that fits the model,
//! `adopt` (its designs) and `evaluate` over a short all-zero record (residuals, adaptive
//! decision, graded isolation with the file's sensitivities).
//!
//! Any panic is a finding; an `Err` is not.
//!
//! Seeds: with `BGFDI_FUZZ_WRITE_SEEDS=DIR` in the environment the first input also writes
//! real thresholds files (calibrated from a few short runs of the current model and code,
//! so the model hash and residual names are right) and mutated variants of them into DIR
//! (`fuzz/run.sh thresholds` does this on a fresh corpus).
#![no_main]

use bgfdi_diagnosis::{calibrate, CalibrationOptions, Diagnoser, ResidualSettings, Thresholds};
use libfuzzer_sys::fuzz_target;
use std::sync::OnceLock;

const EMA: &str = include_str!("../../models/ema.bg");

fn diagnoser() -> &'static Diagnoser {
    static D: OnceLock<Diagnoser> = OnceLock::new();
    D.get_or_init(|| {
        let m = bgfdi_model::parse_model("ema.bg", EMA).expect("models/ema.bg parses");
        let d = Diagnoser::new(&m, EMA, ResidualSettings::default()).expect("the EMA's DBG");
        if let Some(dir) = std::env::var_os("BGFDI_FUZZ_WRITE_SEEDS") {
            write_seeds(&d, std::path::Path::new(&dir));
        }
        d
    })
}

fuzz_target!(|data: &[u8]| {
    let d = diagnoser();
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let th = match Thresholds::from_json(text) {
        Ok(th) => th,
        Err(e) => {
            let _ = e.to_string();
            return;
        }
    };
    // `from_json` validated the numbers.
    assert!(
        th.rate.is_finite() && th.rate > 0.0,
        "rate {} accepted",
        th.rate
    );
    assert!(th.runs > 0);
    assert!(th
        .residuals
        .iter()
        .all(|r| r.threshold.is_finite() && r.threshold > 0.0));
    // Its own rate is always accepted, rates 1 % off and more are not.
    assert!(
        th.check_rate(th.rate).is_ok(),
        "own rate {} refused",
        th.rate
    );
    for rate in [
        0.0,
        -1.0,
        f64::NAN,
        f64::INFINITY,
        f64::MIN_POSITIVE,
        f64::MAX,
        10_000.0,
        th.rate * 1.005,
        th.rate * 1.5,
        th.rate * 0.5,
    ] {
        if let Err(e) = th.check_rate(rate) {
            let _ = e.to_string();
        }
    }
    assert!(th.check_rate(f64::NAN).is_err(), "a NaN rate accepted");
    match th.check(d) {
        Err(e) => {
            let _ = e.to_string();
        }
        Ok(()) => {
            // It fits the EMA: use it as diagnose does.
            let mut adopted = d.clone();
            adopted.adopt(&th).expect("adopt after a passing check");
            let _ = th.isolation_model(d);
            let _ = adopted.slowest_design();
            let h = 1.0 / th.rate;
            let n = 16;
            let t: Vec<f64> = (0..n).map(|i| i as f64 * h).collect();
            let y = vec![vec![0.0; n]; d.model.sensors.len()];
            if let Ok((r, dec)) = adopted.evaluate(&t, &y, &th) {
                assert_eq!(r.len(), d.dbg.residuals.len());
                let _ = format!("{dec:?}");
            }
            // The un-adopted path copies the designs per call.
            let _ = d.evaluate(&t, &y, &th);
        }
    }
});

/// Real files from the current code and model, and mutated variants (wrong types,
/// non-finite and huge numbers, a multibyte hash, missing and extra keys, wrong shapes).
fn write_seeds(d: &Diagnoser, dir: &std::path::Path) {
    use serde_json::{json, Value};
    std::fs::create_dir_all(dir).expect("create the seed folder");
    let mut files: Vec<(String, String)> = Vec::new();
    let mut originals: Vec<Value> = Vec::new();
    for (name, auto_design) in [("calibrated_auto", true), ("calibrated_default", false)] {
        let o = CalibrationOptions {
            runs: 2,
            t_end: 0.2,
            auto_design,
            ..Default::default()
        };
        let th = calibrate(d, &o, &|| {}).expect("calibrate the EMA");
        files.push((
            format!("{name}.json"),
            serde_json::to_string_pretty(&th).unwrap(),
        ));
        files.push((
            format!("{name}_compact.json"),
            serde_json::to_string(&th).unwrap(),
        ));
        originals.push(serde_json::to_value(&th).unwrap());
    }
    let base = originals[0].clone();
    let mut variants: Vec<(String, Value)> = Vec::new();
    let mut set = |tag: &str, path: &[&str], v: Value| {
        let mut doc = base.clone();
        let mut cur = &mut doc;
        for (i, key) in path.iter().enumerate() {
            let next = if let Ok(k) = key.parse::<usize>() {
                cur.get_mut(k)
            } else {
                cur.get_mut(*key)
            };
            match next {
                Some(n) if i + 1 < path.len() => cur = n,
                Some(n) => {
                    *n = v;
                    break;
                }
                None => return,
            }
        }
        variants.push((tag.to_string(), doc));
    };
    let numeric: &[&[&str]] = &[
        &["margin"],
        &["runs"],
        &["noise"],
        &["t_end"],
        &["rate"],
        &["decision", "persistence_s"],
        &["residual_settings", "filter_hz"],
        &["residual_settings", "observer_tau_s"],
        &["residual_settings", "damping"],
        &["residuals", "0", "threshold"],
        &["residuals", "0", "max_excursion"],
        &["designs", "0", "filter_hz"],
        &["designs", "0", "observer_tau_s"],
        &["sensor_noise", "0", "sigma"],
        &["sensitivity", "0", "0"],
    ];
    let values: &[(&str, Value)] = &[
        ("zero", json!(0)),
        ("neg", json!(-1.5)),
        ("huge", json!(1e308)),
        ("tiny", json!(5e-324)),
        ("str_nan", json!("NaN")),
        ("null", Value::Null),
        ("bool", json!(true)),
        ("bigint", json!(u64::MAX)),
        ("array", json!([1.0])),
    ];
    for p in numeric {
        for (tag, v) in values {
            set(&format!("{}_{tag}", p.join("_")), p, v.clone());
        }
    }
    let hash = d.model_hash.clone();
    for (tag, v) in [
        ("multibyte", json!("é".repeat(40))),
        ("cjk", json!(format!("{}日本語", &hash[..10]))),
        ("emoji_prefix", json!(format!("🦀{}", &hash[4..]))),
        ("short", json!(&hash[..5])),
        ("empty", json!("")),
        ("number", json!(12)),
    ] {
        set(&format!("model_hash_{tag}"), &["model_hash"], v);
    }
    set("model_other", &["model"], json!("two_tank"));
    set("residuals_empty", &["residuals"], json!([]));
    set("residuals_object", &["residuals"], json!({"r": 1}));
    set("residual_name", &["residuals", "0", "name"], json!("r_x"));
    set("designs_empty", &["designs"], json!([]));
    set("design_name", &["designs", "0", "residual"], json!("r_x"));
    set("sensitivity_ragged", &["sensitivity", "0"], json!([1.0]));
    set("sensitivity_one_row", &["sensitivity"], json!([[0.5]]));
    set("sensor_noise_empty", &["sensor_noise"], json!([]));
    set(
        "estimate_initial_state",
        &["residual_settings", "estimate_initial_state"],
        json!(true),
    );
    for (tag, v) in variants {
        files.push((
            format!("mut_{tag}.json"),
            serde_json::to_string(&v).unwrap(),
        ));
    }
    // Text-level variants that a JSON value cannot express.
    let text = serde_json::to_string(&base).unwrap();
    let rate = format!("\"rate\":{}", base["rate"]);
    for (tag, s) in [
        ("nan_literal", "\"rate\":NaN"),
        ("inf_literal", "\"rate\":Infinity"),
        ("overflow", "\"rate\":1e400"),
        ("neg_zero", "\"rate\":-0.0"),
        ("long_exponent", "\"rate\":1e-99999999999"),
    ] {
        files.push((format!("text_{tag}.json"), text.replace(&rate, s)));
    }
    files.push((
        "text_truncated.json".into(),
        text[..text.len() / 2].to_string(),
    ));
    files.push((
        "text_window_s.json".into(),
        text.replacen('{', "{\"window_s\":0.01,", 1),
    ));
    files.push((
        "text_duplicate_key.json".into(),
        text.replacen('{', "{\"rate\":1,", 1),
    ));
    files.push(("text_bom.json".into(), format!("\u{feff}{text}")));
    files.push(("empty_object.json".into(), "{}".into()));
    files.push((
        "other_model.json".into(),
        serde_json::to_string(&originals[1])
            .unwrap()
            .replace(&hash, &"0".repeat(64)),
    ));
    for (name, body) in &files {
        std::fs::write(dir.join(name), body).expect("write a seed");
    }
    eprintln!(
        "thresholds seeds: {} files in {}",
        files.len(),
        dir.display()
    );
}
