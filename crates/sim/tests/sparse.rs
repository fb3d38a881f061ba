//! Sparse Jacobians and LU (faer) against the dense path (nalgebra): the same runs, to the
//! solvers' round-off, on a system that switches (the EMA's backlash, whose contact law
//! restarts the integration at located roots) and on a line large enough that the default
//! picks the sparse path.

#[path = "../../../benches/common/rlc_line.rs"]
mod rlc_line;

use bgfdi_sim::{LinearAlgebra, SimOptions, Simulator, SPARSE_FROM_STATES};

/// Largest difference between two runs' states and sensors, in units of the solver's error
/// weight `rtol · max|x| + atol` of each column (DEFAULT_RTOL, DEFAULT_ATOL).
///
/// Two paths that factor the Newton matrix differently stop their Newton iterations at
/// different points inside the same tolerance, so they agree to the tolerance, not to
/// round-off, and the gap accumulates over the run: measured on the EMA, 0.8 (backlash) and
/// 7.4 (fault-free) error weights, 1e-5 on the linear line (one Newton iteration is exact).
/// The tests allow 50. A wrong Jacobian would still converge, to the same tolerance, but in
/// other steps: so the step counts are compared too.
fn tolerance_gap(a: &bgfdi_sim::SimResult, b: &bgfdi_sim::SimResult) -> f64 {
    assert_eq!(a.t, b.t);
    let (rtol, atol) = (bgfdi_sim::DEFAULT_RTOL, bgfdi_sim::DEFAULT_ATOL);
    let cols = |r: &bgfdi_sim::SimResult| -> Vec<Vec<f64>> {
        r.states.iter().chain(&r.sensors).cloned().collect()
    };
    let (ca, cb) = (cols(a), cols(b));
    let mut worst: f64 = 0.0;
    for (x, y) in ca.iter().zip(&cb) {
        let scale = x.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        let gap = x
            .iter()
            .zip(y)
            .fold(0.0f64, |m, (p, q)| m.max((p - q).abs()));
        worst = worst.max(gap / (rtol * scale + atol));
    }
    worst
}

/// The dense and the sparse run of `what` agree: within 50 error weights
/// ([`tolerance_gap`]) and in the same number of steps, to 1 %.
fn assert_agree(what: &str, dense: &bgfdi_sim::SimResult, sparse: &bgfdi_sim::SimResult) {
    let gap = tolerance_gap(dense, sparse);
    eprintln!(
        "{what}: gap {gap:.2e} error weights, steps dense {} sparse {}",
        dense.stats.steps, sparse.stats.steps
    );
    assert!(
        gap < 50.0,
        "{what}: sparse and dense differ by {gap:.2} error weights"
    );
    let (x, y) = (dense.stats.steps as f64, sparse.stats.steps as f64);
    assert!(
        (x - y).abs() <= 0.01 * x.max(y),
        "{what}: steps {x} and {y}"
    );
}

#[test]
fn the_sparse_path_gives_the_dense_paths_run_on_the_switching_ema() {
    let src = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../../models/ema.bg"))
        .expect("models/ema.bg");
    let model = bgfdi_model::parse_model("ema.bg", &src).expect("the EMA parses");
    let sim = Simulator::new(&model, Some("backlash")).expect("the EMA compiles");
    let opts = |la| SimOptions {
        t_end: 1.5,
        rate: 2_000.0,
        fault: Some("backlash".into()),
        linear_algebra: la,
        ..Default::default()
    };
    let dense = sim.run(&opts(LinearAlgebra::Dense)).expect("dense run");
    let sparse = sim.run(&opts(LinearAlgebra::Sparse)).expect("sparse run");
    // The contact law switches: the roots are located on both paths.
    assert!(dense.stats.switches > 10, "{:?}", dense.stats);
    assert_eq!(sparse.stats.switches, dense.stats.switches);
    assert_agree("EMA backlash", &dense, &sparse);
    // Without the fault (no switching).
    let nominal = Simulator::new(&model, None).expect("the EMA compiles");
    let fault_free = |la| SimOptions {
        fault: None,
        ..opts(la)
    };
    let d = nominal.run(&fault_free(LinearAlgebra::Dense)).unwrap();
    let s = nominal.run(&fault_free(LinearAlgebra::Sparse)).unwrap();
    assert_agree("EMA fault-free", &d, &s);
    // The default is dense for the EMA's 6 states.
    assert!(!LinearAlgebra::Auto.sparse_for(6));
}

#[test]
fn a_line_of_100_states_defaults_to_sparse_and_matches_dense() {
    let model =
        bgfdi_model::parse_model("line.bg", &rlc_line::rlc_line(50)).expect("the line parses");
    let sim = Simulator::new(&model, None).expect("the line compiles");
    assert_eq!(sim.equations().states.len(), 100);
    assert!(100 >= SPARSE_FROM_STATES && LinearAlgebra::Auto.sparse_for(100));
    let opts = |la| SimOptions {
        t_end: 4e-6,
        rate: 1e7,
        linear_algebra: la,
        ..Default::default()
    };
    let auto = sim.run(&opts(LinearAlgebra::Auto)).expect("default run");
    let sparse = sim.run(&opts(LinearAlgebra::Sparse)).expect("sparse run");
    let dense = sim.run(&opts(LinearAlgebra::Dense)).expect("dense run");
    assert_eq!(
        auto.states, sparse.states,
        "the default is the sparse path here"
    );
    assert_agree("line", &dense, &sparse);
    // The wave front (one cell per sqrt(L C) = 32 ns) has passed the middle of the 50-cell
    // line by 4 µs: the 25th capacitor holds more than 1 pC (1 mV on its 1 nF).
    let mid = sim
        .equations()
        .states
        .iter()
        .position(|s| s.name.contains("c25"))
        .expect("a state of the 25th capacitor");
    assert!(sparse.states[mid].last().unwrap().abs() > 1e-12);
}
