//! Fuzz the diagnosis front end on arbitrary models (an extension of `parse_model`): for a
//! model that parses, what `bgfdi dbg` / `bgfdi fsm` / `bgfdi residuals` do before reading
//! a measurement file: derive the Diagnostic Bond Graph and the Fault Signature Matrix,
//! print them, and run the residual generator over a short all-zero record (10 kHz).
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
    for k in 0..d.dbg.residuals.len() {
        let _ = d.dbg.arr_text(k);
    }
    let _ = d.fsm.to_table();
    let _ = d.fsm.to_markdown();
    let _ = d.fsm.to_csv();
    let _ = d.fsm.to_json();
    let t: Vec<f64> = (0..8).map(|i| i as f64 * 1e-4).collect();
    let y = vec![vec![0.0; t.len()]; d.model.sensors.len()];
    let _ = d.residuals(&t, &y);
});
