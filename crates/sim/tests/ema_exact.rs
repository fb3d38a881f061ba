//! The linear EMA (every scenario but backlash is linear time-invariant on each side of the
//! fault time) against its exact sampled solution: the matrix exponential of the augmented
//! matrix `[[A dt, B u dt], [0, 0]]` at dt = 1e-4 s (the 10 kHz output rate), stepped
//! through 2 s with the fault's parameters from t = 1 s, as `simulate_exact_lti` of
//! `benches/baselines/ema.py`. A and B are built by hand from Table 2 (see
//! `common::Ema::linear_ab`), independently of bgfdi's equation derivation.
//!
//! The requirement: at every 10 kHz sample, per state,
//! `max_k |x_k - x_exact,k| / max_k |x_exact,k| <= 2e-5`. It holds at rtol 1e-8, atol
//! 1e-13 (worst 5.4e-6), which the `exact_*` tests assert, and the errors converge as the
//! tolerances tighten. The defaults (ESDIRK34, rtol 1e-6, atol 1e-9) do not meet it (worst
//! 5.2e-4, on x_cL: a uniform atol of 1e-9 is a 1e-4 relative tolerance on the ~1e-5 m
//! deflections); their figures are pinned by `default_tolerances_errors_pinned` and stated
//! in docs/numerics.md. Run with `--nocapture` to see the measured errors.

mod common;

use bgfdi_sim::{Method, SimOptions};
use common::*;

/// The requirement.
const REQUIRED: f64 = 2e-5;

/// Errors of a bgfdi run against the exact solution, over all samples.
fn errors(fault: Option<&str>, opts: &SimOptions) -> [f64; 6] {
    let model = ema();
    let r = run(&model, opts);
    let x = physical(&r);
    let x_exact = exact(fault, opts.t_end, 1.0, opts.rate);
    assert_eq!(x.len(), x_exact.len());
    rel_errors(&x, &x_exact, 0..x.len())
}

#[test]
fn model_parameters_are_table_2() {
    // The hand-written parameters of the tests are the model file's.
    let m = ema();
    let p = NOMINAL;
    for (name, v) in [
        ("U_s", p.us),
        ("R_w", p.rw),
        ("L_w", p.lw),
        ("K_m", p.km),
        ("J_m", p.jm),
        ("R_fm", p.rfm),
        ("p", p.p),
        ("k_cr", p.kcr),
        ("R_cr", p.rcr),
        ("M_r", p.mr),
        ("R_fr", p.rfr),
        ("k_cL", p.kcl),
        ("R_cL", p.rcl),
        ("M_L", p.ml),
        ("F_aer", p.faer),
    ] {
        let k = m
            .param(name)
            .unwrap_or_else(|| panic!("no parameter {name}"));
        assert_eq!(m.params[k].value, v, "parameter {name}");
    }
}

#[test]
fn exact_solution_is_self_consistent() {
    // The discretisation is exact: two half steps make one step (semigroup property), and
    // the equilibrium is a fixed point of the map (bd = (I - Ad) x_ss).
    let dt = 1e-4;
    for p in [
        NOMINAL,
        NOMINAL.with_fault("open_circuit"),
        NOMINAL.with_fault("disconnection"),
    ] {
        let (ad, bd) = p.discretise(dt, &SCALE);
        let (ah, bh) = p.discretise(dt / 2.0, &SCALE);
        let a2 = &ah * &ah;
        let b2 = &ah * &bh + &bh;
        let x_ss = nalgebra::DVector::from_column_slice(&p.steady_state());
        let fixed = &ad * &x_ss + &bd;
        let mut worst_a = 0.0f64;
        for r in 0..6 {
            for c in 0..6 {
                // In scaled coordinates (the entries mix A, rad/s and m).
                let s = SCALE[c] / SCALE[r];
                worst_a = worst_a.max((a2[(r, c)] - ad[(r, c)]).abs() * s);
            }
        }
        let worst_b = (0..6)
            .map(|r| (b2[r] - bd[r]).abs() / SCALE[r])
            .fold(0.0, f64::max);
        let worst_fix = (0..6)
            .map(|r| (fixed[r] - x_ss[r]).abs() / x_ss[r].abs())
            .fold(0.0, f64::max);
        eprintln!(
            "expm self-consistency: |Ah^2 - Ad| {worst_a:.1e}, |bd(2 halves) - bd| {worst_b:.1e}, fixed point {worst_fix:.1e}"
        );
        assert!(
            worst_a < 1e-11 && worst_b < 1e-11,
            "{worst_a:e} {worst_b:e}"
        );
        assert!(worst_fix < 1e-9, "{worst_fix:e}");
    }
    // The nominal exact solution has reached the equilibrium by t = 2 s.
    let x = exact(None, 2.0, 1.0, 10_000.0);
    let x_ss = NOMINAL.steady_state();
    let x_cf = NOMINAL.steady_state_closed_form();
    for s in 0..6 {
        let rel = (x[20_000][s] - x_ss[s]).abs() / x_ss[s].abs();
        assert!(rel < 1e-6, "{}: {rel:e}", PHYS_NAMES[s]);
        // Solving A x = -B u and the closed form agree.
        let rel_cf = (x_cf[s] - x_ss[s]).abs() / x_ss[s].abs();
        assert!(rel_cf < 1e-12, "{}: {rel_cf:e}", PHYS_NAMES[s]);
    }
}

/// The scenarios with a linear exact solution.
const SCENARIOS: [Option<&str>; 5] = [
    None,
    Some("open_circuit"),
    Some("short_circuit"),
    Some("jamming"),
    Some("disconnection"),
];

fn with_tol(fault: Option<&str>, rtol: f64, atol: f64) -> SimOptions {
    SimOptions {
        rtol,
        atol,
        ..opts(fault)
    }
}

fn report(fault: Option<&str>, o: &SimOptions, e: &[f64; 6]) -> f64 {
    let worst = e.iter().cloned().fold(0.0, f64::max);
    eprintln!(
        "exact vs bgfdi ({}, rtol {:e}, atol {:e}), {}: {} (worst {worst:.2e})",
        o.method.name(),
        o.rtol,
        o.atol,
        fault.unwrap_or("normal"),
        fmt_errors(e)
    );
    worst
}

fn assert_within(fault: Option<&str>, e: &[f64; 6], bound: f64) {
    for (k, v) in e.iter().enumerate() {
        assert!(
            *v <= bound,
            "{}: state {} error {v:.3e} > {bound:e}",
            fault.unwrap_or("normal"),
            PHYS_NAMES[k]
        );
    }
}

/// The defaults' figures, pinned (this is a regression guard, NOT the 2e-5 requirement,
/// which they miss: docs/numerics.md). Measured worst per
/// scenario: 5.2e-4 (x_cL; normal, open and short circuit), 2.0e-4 (v_L; jamming), 5.0e-4
/// (x_cr; disconnection); the bound is 1e-3.
#[test]
fn default_tolerances_errors_pinned() {
    for fault in SCENARIOS {
        let o = opts(fault);
        let e = errors(fault, &o);
        report(fault, &o, &e);
        assert_within(fault, &e, 1e-3);
    }
}

/// The requirement holds with tighter tolerances: rtol 1e-8, atol 1e-13 (measured worst
/// 5.4e-6, on x_cL or x_cr; jamming 2.5e-6; rtol 1e-8 with atol 1e-12 gives 1.7e-5, too close).
fn check_tight(fault: Option<&str>) {
    let o = with_tol(fault, 1e-8, 1e-13);
    let e = errors(fault, &o);
    report(fault, &o, &e);
    assert_within(fault, &e, REQUIRED);
}

#[test]
fn exact_normal() {
    check_tight(None);
}

#[test]
fn exact_open_circuit() {
    check_tight(Some("open_circuit"));
}

#[test]
fn exact_short_circuit() {
    check_tight(Some("short_circuit"));
}

#[test]
fn exact_jamming() {
    check_tight(Some("jamming"));
}

#[test]
fn exact_disconnection() {
    check_tight(Some("disconnection"));
}

/// The errors converge to zero as the tolerances tighten (so the exact solution, not
/// bgfdi, is the yardstick: a wrong "exact" solution would make them level off).
/// Measured worst (x_cL): 5.2e-4, 5.4e-6, 3.7e-7.
#[test]
fn errors_converge_with_tolerance() {
    let mut last = f64::INFINITY;
    for (rtol, atol) in [(1e-6, 1e-9), (1e-8, 1e-13), (1e-10, 1e-14)] {
        let o = with_tol(None, rtol, atol);
        let worst = report(None, &o, &errors(None, &o));
        assert!(worst < last / 10.0, "rtol {rtol:e}: {worst:e} vs {last:e}");
        last = worst;
    }
    assert!(last < 1e-6, "{last:e}");
}

/// v_L(2 s) of the normal run against the equilibrium, and the errors against the exact
/// solution, for one method at the default tolerances. BDF does not settle: it keeps a
/// false oscillation of about 1e-4 relative on v_L around the equilibrium to the end
/// (v_L(2 s) off by 1.1e-4; ESDIRK34 and TR-BDF2 by 1e-11), the numerical artefact
/// `Method::Bdf`'s documentation warns of.
fn check_method(method: Method) {
    let o = SimOptions {
        method,
        ..Default::default()
    };
    let model = ema();
    let t0 = std::time::Instant::now();
    let r = run(&model, &o);
    let elapsed = t0.elapsed();
    let x = physical(&r);
    let x_exact = exact(None, o.t_end, 1.0, o.rate);
    let e = rel_errors(&x, &x_exact, 0..x.len());
    let v_l = *sensor(&r, "v_L").last().unwrap();
    let v_ss = NOMINAL.steady_state()[5];
    let rel = (v_l - v_ss).abs() / v_ss.abs();
    eprintln!(
        "{}: v_L(2 s) = {v_l:.9} m/s, steady state {v_ss:.9}, rel {rel:.1e}; vs exact: {}; {} steps, {:.0?}",
        method.name(),
        fmt_errors(&e),
        r.stats.steps,
        elapsed
    );
    assert!(rel < 1e-3, "{}: v_L(2 s) off by {rel:e}", method.name());
    // A sanity bound only (measured worst: esdirk34 5.2e-4, trbdf2 1.6e-3, bdf 4.3e-4, all
    // on x_cL): the 2e-5 requirement is checked for the default method above.
    assert_within(None, &e, 5e-3);
}

#[test]
fn method_esdirk34_steady_state() {
    check_method(Method::Esdirk34);
}

#[test]
fn method_trbdf2_steady_state() {
    check_method(Method::TrBdf2);
}

#[test]
fn method_bdf_steady_state() {
    check_method(Method::Bdf);
}
