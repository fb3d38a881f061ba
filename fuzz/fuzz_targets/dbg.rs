//! Fuzz the diagnosis front end on arbitrary models (an extension of `parse_model`): for a
//! model that parses, what `bgfdi dbg` / `bgfdi fsm` / `bgfdi residuals` do before reading
//! a measurement file: derive the Diagnostic Bond Graph (checking that every sensor is inverted
//! or compared directly) and the Fault Signature Matrix, print them and the warnings, and run the residual generator over a short all-zero record (10 kHz).
#![no_main]

use bgfdi_diagnosis::{Diagnoser, ResidualSettings};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(src) = std::str::from_utf8(data) else {
        return;
    };
    let Ok(m) = bgfdi_model::parse_model("fuzz.bg", src) else {
        return;
    };
    let Ok(d) = Diagnoser::new(&m, src, ResidualSettings::default()) else {
        return;
    };
    // Every sensor is inverted or compared directly, never both.
    let c = &d.dbg.causality;
    let inverted: Vec<usize> = c.inverted.values().flatten().copied().collect();
    let direct: Vec<usize> = c.direct.values().flatten().copied().collect();
    assert_eq!(inverted.len() + direct.len(), m.sensors.len());
    assert!(inverted.iter().all(|k| !direct.contains(k)));
    for (k, r) in d.dbg.residuals.iter().enumerate() {
        assert_eq!(r.direct, direct.contains(&k));
        let _ = d.dbg.arr_text(k);
    }
    for i in 0..d.dbg.integral.len() {
        let _ = d.dbg.rate_text(i);
    }
    let _ = bgfdi_model::Diagnostics::new("fuzz.bg", src, d.dbg.warnings.clone()).render_plain();
    let _ = d.fsm.to_table();
    let _ = d.fsm.to_markdown();
    let _ = d.fsm.to_csv();
    let _ = d.fsm.to_json();
    let t: Vec<f64> = (0..8).map(|i| i as f64 * 1e-4).collect();
    let y = vec![vec![0.0; t.len()]; d.model.sensors.len()];
    let _ = d.residuals(&t, &y);
});
