//! Fault-free, noise-free residuals stay bounded over a 100 s run on every model of the
//! test suite that derives a DBG and simulates: never a non-finite value, and no growth
//! from the middle of the run (40–60 s) to its end (90–100 s) beyond a factor 10, above the
//! simulation's own error level (its rtol, 1e-6, of the largest sensor value: a model
//! integrated in 11 steps over 100 s, `fields/radiation.bg`, has a residual floor of
//! 2e-4 W from the dense output alone). A diverging generator grows without bound
//! between the two windows. The implicit trapezoid and the observers make this hold for
//! undamped and lightly damped unmeasured modes (the explicit two-step update they replaced
//! reached 1e81 on a belt-and-drum model).
//!
//! The extended residual set of each model is checked on the same runs.
//!
//! Filter 10 Hz and 500 samples per second keep the 100 s runs short; this checks the
//! generator's stability, not its sensitivity.

mod common;

use bgfdi_diagnosis::{Diagnoser, ResidualSettings};
use std::path::{Path, PathBuf};

fn models() -> Vec<PathBuf> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let mut out = vec![root.join("models/ema.bg")];
    for dir in [
        "tests/models",
        "tests/models/textbook",
        "tests/models/fields",
    ] {
        let mut v: Vec<PathBuf> = std::fs::read_dir(root.join(dir))
            .unwrap()
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.extension().is_some_and(|e| e == "bg"))
            .collect();
        v.sort();
        out.extend(v);
    }
    out
}

#[test]
fn residuals_stay_bounded_over_100_s_on_every_test_model() {
    let settings = ResidualSettings {
        filter_hz: 10.0,
        ..Default::default()
    };
    let (mut checked, mut skipped) = (Vec::new(), Vec::new());
    let mut extended = 0;
    for path in models() {
        let name = path.file_name().unwrap().to_string_lossy().to_string();
        let src = std::fs::read_to_string(&path).unwrap();
        let Ok(model) = bgfdi_model::parse_model(&name, &src) else {
            skipped.push(format!("{name}: does not parse (a malformed-input case)"));
            continue;
        };
        if model.sensors.is_empty() {
            skipped.push(format!("{name}: no sensor"));
            continue;
        }
        let Ok(d) = Diagnoser::new(&model, &src, settings) else {
            skipped.push(format!("{name}: no DBG (refused with a located error)"));
            continue;
        };
        let run = match d.simulate(None, 0.0, 0, 100.0, 500.0) {
            Ok(r) => r,
            Err(e) => {
                skipped.push(format!("{name}: does not simulate: {e}"));
                continue;
            }
        };
        let r = d
            .residuals(&run.t, &run.sensors)
            .unwrap_or_else(|e| panic!("{name}: {e}"));
        if let Some(why) = common::growing_residual(&d, &run, &r) {
            panic!("{name}: {why}");
        }
        // The extended set on the same run: its extra relations (combined junctions,
        // alternative inversions with their own integrated states) stay bounded too.
        let x = Diagnoser::extended(&model, settings).unwrap_or_else(|e| panic!("{name}: {e}"));
        if x.dbg.residuals.len() > d.dbg.residuals.len() {
            let r = x
                .residuals(&run.t, &run.sensors)
                .unwrap_or_else(|e| panic!("{name} (extended): {e}"));
            if let Some(why) = common::growing_residual(&x, &run, &r) {
                panic!("{name} (extended): {why}");
            }
            extended += 1;
        }
        checked.push(name);
    }
    eprintln!("checked {} models: {}", checked.len(), checked.join(", "));
    eprintln!("skipped {}:\n  {}", skipped.len(), skipped.join("\n  "));
    eprintln!("{extended} with an extended set larger than the DBG's");
    assert!(checked.len() >= 25, "{checked:?}");
    assert!(extended >= 15, "{extended}");
}
