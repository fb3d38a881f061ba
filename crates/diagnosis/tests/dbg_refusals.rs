//! Models whose Diagnostic Bond Graph cannot give numerical residuals are refused with a
//! located problem, never with NaN relations.

#[test]
fn a_differential_loop_in_the_dbg_is_refused() {
    // Two RLC cells with voltage sensors only: in the DBG, the first inductor in derivative
    // causality gets its current through its own series resistor (its derivative depends on
    // itself). Found by the diagnosis benchmarks; it used to give `r_v_1 = NaN - ...`.
    let src = "param R_s = 1\nparam L_s = 1e-3\nparam C_s = 1e-3\nparam R_L = 10\nSe U = 1\nR load = R_L\n\
               1 j1\nR r1 = R_s\nI l1 = L_s\n0 k1\nC c1 = C_s\n1 j2\nR r2 = R_s\nI l2 = L_s\n0 k2\nC c2 = C_s\n\
               U -> j1\nj1 -> r1, l1, k1\nk1 -> c1, j2\nj2 -> r2, l2, k2\nk2 -> c2, load\nDe v_1 on k1\nDe v_2 on k2\n";
    let model = bgfdi_model::parse_model("rlc2.bg", src).unwrap();
    let err = bgfdi_diagnosis::DiagnosticBondGraph::derive(&model).unwrap_err();
    assert!(
        err.problems
            .iter()
            .any(|p| p.code == "bgfdi::differential-loop"),
        "{err}"
    );
}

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
