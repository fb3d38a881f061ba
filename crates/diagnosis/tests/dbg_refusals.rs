//! Models whose Diagnostic Bond Graph cannot give numerical residuals are refused with a
//! located problem, never with NaN relations. (Differential loops, once refused, are now
//! resolved: `tests/differential_loops.rs`.)

#[test]
fn the_ema_dbg_has_no_nan() {
    let src = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../../models/ema.bg"))
        .unwrap();
    let model = bgfdi_model::parse_model("ema.bg", &src).unwrap();
    let dbg = bgfdi_diagnosis::DiagnosticBondGraph::derive(&model).unwrap();
    for k in 0..dbg.residuals.len() {
        assert!(!dbg.arr_text(k).contains("NaN"), "{}", dbg.arr_text(k));
    }
}
