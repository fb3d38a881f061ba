//! Unknowns solved at every evaluation: a law with no closed-form inverse follows its
//! branch while it is monotone and stops, naming the law, where it is not.

mod common;

use bgfdi_sim::{simulate, Method, SimError, SimOptions};
use common::*;

/// On `|f| < 1` the cubic `f^3 - 3 f = -t` has one solution on the middle branch: the
/// simulated flow matches it (by bisection) to 1e-12 up to t = 1.9.
#[test]
fn a_law_without_closed_form_inverse_is_solved_on_its_monotone_branch() {
    let m = load("tests/models/nonmonotone_law.bg");
    let r = run(
        &m,
        &SimOptions {
            t_end: 1.9,
            rate: 10.0,
            ..Default::default()
        },
    );
    let i = sensor(&r, "i");
    for (k, &t) in r.t.iter().enumerate() {
        let (mut lo, mut hi) = (-1.0f64, 1.0f64);
        for _ in 0..200 {
            let mid = 0.5 * (lo + hi);
            // g(f) = f^3 - 3 f + t is decreasing on (-1, 1).
            if mid * mid * mid - 3.0 * mid + t > 0.0 {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        let f = 0.5 * (lo + hi);
        assert!((i[k] - f).abs() < 1e-12, "t = {t}: {} vs {f}", i[k]);
    }
}

/// Past the turning point (t = 2) the run stops with an error naming the law and the time,
/// not a value from the other branch.
#[test]
fn past_its_turning_point_a_non_monotone_law_is_an_error_naming_it() {
    let m = load("tests/models/nonmonotone_law.bg");
    let e = simulate(
        &m,
        &SimOptions {
            t_end: 3.0,
            rate: 10.0,
            ..Default::default()
        },
    )
    .unwrap_err();
    let SimError::Solver { time, message, .. } = &e else {
        panic!("unexpected error {e}")
    };
    assert!((2.0..=2.1 + 1e-9).contains(time), "{time}");
    assert!(message.contains("`r.f` is not monotone"), "{message}");
}

/// tests/models/cube_root_from_zero.bg starts exactly at a law's infinite slope. Every
/// method, at the default tolerances, must match a fine RK4 of the same equation
/// (dt = 1e-6; its own error, by step halving, is below 1e-9 of the result) to 1e-5.
#[test]
fn a_run_starting_at_an_infinite_slope_keeps_the_singular_term() {
    let f = |q: f64| -300.0 - q.signum() * q.abs().cbrt();
    let rk4 = |h: f64| {
        let mut q = 0.0f64;
        for _ in 0..(0.1 / h).round() as usize {
            let k1 = f(q);
            let k2 = f(q + 0.5 * h * k1);
            let k3 = f(q + 0.5 * h * k2);
            let k4 = f(q + h * k3);
            q += h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4);
        }
        q
    };
    let (fine, coarse) = (rk4(1e-6), rk4(2e-6));
    assert!((fine - coarse).abs() < 1e-9 * fine.abs(), "{fine} {coarse}");
    let m = load("tests/models/cube_root_from_zero.bg");
    for method in [Method::Esdirk34, Method::TrBdf2, Method::Bdf] {
        let r = run(
            &m,
            &SimOptions {
                t_end: 0.1,
                rate: 10.0,
                method,
                ..Default::default()
            },
        );
        let q = *state(&r, "q").last().unwrap();
        assert!(
            (q - fine).abs() < 1e-5 * fine.abs(),
            "{method:?}: {q} vs RK4 {fine}"
        );
    }
}
