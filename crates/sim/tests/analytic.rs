//! Textbook models against their closed-form solutions: the RC charge, the underdamped
//! mass-spring-damper step response, and the energy of a lossless LC circuit over 1,000
//! periods (numerical damping of the methods). Run with `--nocapture` for the figures.

mod common;

use bgfdi_sim::{Method, SimOptions, SimResult};
use common::*;

/// `max_k |x_k - f(t_k)|`.
fn max_err(r: &SimResult, x: &[f64], f: impl Fn(f64) -> f64) -> f64 {
    r.t.iter()
        .zip(x)
        .map(|(t, v)| (v - f(*t)).abs())
        .fold(0.0, f64::max)
}

/// tests/models/rc.bg: q_C(t) = C_1 U_0 (1 - exp(-t / (R_1 C_1))), tau = 1 ms, over 10 tau
/// at 100 kHz, against 1e-6 of the final charge at every sample. The charge is ~5e-6 C, so
/// the default atol (1e-9) is a 2e-4 relative tolerance on it: measured 1.4e-4 with the
/// defaults, 2.2e-6 with rtol 1e-6 and atol 1e-13 (ESDIRK34 takes only 83 steps over the
/// 10 ms), 4.7e-7 at rtol 1e-7, 8.6e-8 at rtol 1e-8 and atol 1e-14: the test asserts 1e-6
/// at rtol 1e-8, atol 1e-14.
#[test]
fn rc_charge() {
    let m = load("tests/models/rc.bg");
    let (u0, r1, c1) = (5.0, 1e3, 1e-6);
    let q_f = c1 * u0;
    let tau = r1 * c1;
    let closed = |t: f64| q_f * (1.0 - (-t / tau).exp());
    let base = SimOptions {
        t_end: 10.0 * tau,
        rate: 1e5,
        ..Default::default()
    };
    let defaults = run(&m, &base);
    let e_default = max_err(&defaults, state(&defaults, "q_C"), closed) / q_f;
    let tight = run(
        &m,
        &SimOptions {
            rtol: 1e-8,
            atol: 1e-14,
            ..base.clone()
        },
    );
    let q = state(&tight, "q_C");
    let e = max_err(&tight, q, closed) / q_f;
    // The voltmeter reads q_C / C_1.
    let e_u = max_err(&tight, sensor(&tight, "u_C"), |t| closed(t) / c1) / u0;
    eprintln!(
        "rc: max |q - closed form| / (C U): defaults (rtol 1e-6, atol 1e-9) {e_default:.2e}, rtol 1e-8 atol 1e-14 {e:.2e}; u_C {e_u:.2e}; {} samples",
        q.len()
    );
    assert!(e < 1e-6, "{e:e}");
    assert!(e_u < 1e-6, "{e_u:e}");
}

/// tests/models/mass_spring_damper.bg: omega_n = 10 rad/s, zeta = 0.1, static deflection
/// F_0 / k = 0.1 m. Underdamped step response from rest:
///   x(t) = x_s (1 - e^(-zeta w_n t) (cos w_d t + zeta / sqrt(1 - zeta^2) sin w_d t))
///   v(t) = x_s w_n / sqrt(1 - zeta^2) e^(-zeta w_n t) sin w_d t
/// over 10 s (16 periods) at 100 Hz. With the default options the error is 2e-5 of the
/// static deflection (and of the peak speed): 20 times rtol, the global error of a
/// per-step error control over 16 lightly damped periods; the test bounds it by 1e-4, and
/// asserts 1e-6 at rtol 1e-9, atol 1e-12.
#[test]
fn mass_spring_damper_step() {
    let m = load("tests/models/mass_spring_damper.bg");
    let (mass, k, b, f0) = (2.0f64, 200.0f64, 4.0f64, 20.0f64);
    let wn = (k / mass).sqrt();
    let zeta = b / (2.0 * (k * mass).sqrt());
    let wd = wn * (1.0 - zeta * zeta).sqrt();
    let xs = f0 / k;
    let x = |t: f64| {
        xs * (1.0
            - (-zeta * wn * t).exp()
                * ((wd * t).cos() + zeta / (1.0 - zeta * zeta).sqrt() * (wd * t).sin()))
    };
    let v = |t: f64| xs * wn / (1.0 - zeta * zeta).sqrt() * (-zeta * wn * t).exp() * (wd * t).sin();
    for (rtol, atol, bound) in [(1e-6, 1e-9, 1e-4), (1e-9, 1e-12, 1e-6)] {
        let r = run(
            &m,
            &SimOptions {
                t_end: 10.0,
                rate: 100.0,
                rtol,
                atol,
                ..Default::default()
            },
        );
        let e_x = max_err(&r, state(&r, "x_s"), x) / xs;
        let p = state(&r, "p_m");
        let v_peak = xs * wn / (1.0 - zeta * zeta).sqrt();
        let e_p = max_err(&r, p, |t| mass * v(t)) / (mass * v_peak);
        let e_v = max_err(&r, sensor(&r, "v"), v) / v_peak;
        let e_f = max_err(&r, sensor(&r, "F_s"), |t| k * x(t)) / f0;
        eprintln!(
            "mass-spring-damper (esdirk34, rtol {rtol:e}, atol {atol:e}): x_s {e_x:.2e}, p_m {e_p:.2e}, v {e_v:.2e}, F_s {e_f:.2e}; {} steps",
            r.stats.steps
        );
        for e in [e_x, e_p, e_v, e_f] {
            assert!(e < bound, "rtol {rtol:e}: {e:e}");
        }
    }
}

/// Energy q^2 / (2 C) + lambda^2 / (2 L) of tests/models/lc.bg over 1,000 periods (1 s at
/// 20 kHz, 20 samples per period): the largest relative deviation from the initial energy.
fn lc_energy(method: Method, rtol: f64, atol: f64) -> (f64, f64, SimResult) {
    let m = load("tests/models/lc.bg");
    let (c, l) = (1e-6f64, 2.533029591058444e-2f64);
    // The model's period is 1 ms.
    assert!((2.0 * std::f64::consts::PI * (l * c).sqrt() - 1e-3).abs() < 1e-15);
    let t0 = std::time::Instant::now();
    let r = run(
        &m,
        &SimOptions {
            t_end: 1.0,
            rate: 20_000.0,
            method,
            rtol,
            atol,
            ..Default::default()
        },
    );
    let elapsed = t0.elapsed();
    let (q, lam) = (state(&r, "q_C"), state(&r, "lambda_L"));
    let energy: Vec<f64> = (0..q.len())
        .map(|k| q[k] * q[k] / (2.0 * c) + lam[k] * lam[k] / (2.0 * l))
        .collect();
    let e0 = energy[0];
    assert!((e0 - 0.5e-6).abs() < 1e-18, "initial energy {e0}");
    let drift = energy
        .iter()
        .map(|e| (e - e0).abs() / e0)
        .fold(0.0, f64::max);
    let last = (energy[energy.len() - 1] - e0) / e0;
    eprintln!(
        "lc energy over 1000 periods, {} rtol {rtol:e} atol {atol:e}: max |E - E0| / E0 = {drift:.2e}, final {last:+.2e}; {} steps, {elapsed:.0?}",
        method.name(),
        r.stats.steps
    );
    (drift, last, r)
}

/// With the defaults (ESDIRK34, rtol 1e-6, atol 1e-9), ESDIRK34's numerical damping
/// (L-stable) loses energy: measured 66 % over 1,000 periods (the atol of 1e-9 is loose for
/// a 1e-6 C charge; with atol 1e-12 it is 4.4 %). What the test asserts is what holds:
/// the energy never grows, it decays, and the loss shrinks with the tolerance.
#[test]
fn lc_defaults_damp_energy() {
    let (_, last, r) = lc_energy(Method::Esdirk34, 1e-6, 1e-9);
    let (q, lam) = (state(&r, "q_C"), state(&r, "lambda_L"));
    let (c, l) = (1e-6f64, 2.533029591058444e-2f64);
    let e0 = 0.5e-6;
    let e_max = (0..q.len())
        .map(|k| q[k] * q[k] / (2.0 * c) + lam[k] * lam[k] / (2.0 * l))
        .fold(0.0, f64::max);
    assert!(e_max <= e0 * (1.0 + 1e-6), "energy grew: {e_max} > {e0}");
    assert!(last < -0.1, "{last}");
    let (drift_tight, _, _) = lc_energy(Method::Esdirk34, 1e-6, 1e-12);
    assert!(drift_tight < last.abs() / 10.0);
}

/// The 1e-4 energy bound over 1,000 periods holds with variable-order BDF at rtol 1e-9,
/// atol 1e-15 (measured 4.6e-5; at rtol 1e-8, atol 1e-14 it is 1.0e-4, on the edge).
#[test]
fn lc_energy_conserved_bdf_tight() {
    let (drift, _, _) = lc_energy(Method::Bdf, 1e-9, 1e-15);
    assert!(drift < 1e-4, "{drift:e}");
}

/// ESDIRK34 and TR-BDF2 also hold 1e-4, but need many more steps (release only: in debug
/// they take tens of seconds). Measured: ESDIRK34 rtol 1e-10 atol 1e-16 8.1e-5 (1.0e6
/// steps; rtol 1e-11 atol 1e-17 1.0e-5, 2.0e6 steps); TR-BDF2 rtol 1e-7 atol 1e-13 4.5e-5
/// (7.3e5 steps; rtol 1e-6 atol 1e-12 4.9e-4; defaults 1.6e-2). TR-BDF2 damps the
/// energy less than ESDIRK34 at equal tolerance but has a much larger phase error.
#[test]
fn lc_energy_conserved_esdirk34_trbdf2_tight() {
    if cfg!(debug_assertions) {
        eprintln!("lc_energy_conserved_esdirk34_trbdf2_tight: skipped in debug builds (slow)");
        return;
    }
    let (drift, _, _) = lc_energy(Method::Esdirk34, 1e-10, 1e-16);
    assert!(drift < 1e-4, "esdirk34: {drift:e}");
    let (drift, _, _) = lc_energy(Method::TrBdf2, 1e-7, 1e-13);
    assert!(drift < 1e-4, "trbdf2: {drift:e}");
}

/// The LC oscillation itself: q_C = Q_0 cos(w t) over the first 10 periods at rtol 1e-8,
/// atol 1e-14 (the charge is 1e-6 C); tolerance 5e-5 of Q_0, measured 9.0e-6 (with rtol
/// 1e-6 and atol 1e-13 it is 2.6e-4 after 10 periods).
#[test]
fn lc_closed_form_first_periods() {
    let m = load("tests/models/lc.bg");
    let r = run(
        &m,
        &SimOptions {
            t_end: 0.01,
            rate: 20_000.0,
            rtol: 1e-8,
            atol: 1e-14,
            ..Default::default()
        },
    );
    let w = 2.0 * std::f64::consts::PI * 1e3;
    let e = max_err(&r, state(&r, "q_C"), |t| 1e-6 * (w * t).cos()) / 1e-6;
    let e_i = max_err(&r, sensor(&r, "i"), |t| -1e-6 * w * (w * t).sin()) / (1e-6 * w);
    eprintln!("lc closed form over 10 periods: q_C {e:.2e}, i {e_i:.2e}");
    assert!(e < 5e-5 && e_i < 5e-5, "{e:e} {e_i:e}");
}
