//! Physical plausibility of the EMA simulations (models/ema.bg, default options unless
//! said): the nominal equilibrium derived here from the parameters, the start-up current
//! peak of the paper, the direction of every fault's effect, and the backlash run checked
//! against a tight-tolerance reference and an independent fixed-step RK4 integration of the
//! contact law of the project's former SciPy baseline. Run with `--nocapture` for the figures.

mod common;

use bgfdi_sim::{SimOptions, SimResult};
use common::*;
use std::sync::OnceLock;

/// The nominal run with the default options (shared by several tests).
fn normal() -> &'static SimResult {
    static R: OnceLock<SimResult> = OnceLock::new();
    R.get_or_init(|| run(&ema(), &opts(None)))
}

fn at(r: &SimResult, name: &str, t: f64) -> f64 {
    sensor(r, name)[idx(r, t)]
}

#[test]
fn normal_steady_state_and_peak_current() {
    let r = normal();
    // Equilibrium from the parameters, two ways (A x = -B u, and the force balance).
    let x_ss = NOMINAL.steady_state();
    let x_cf = NOMINAL.steady_state_closed_form();
    for s in 0..6 {
        assert!((x_ss[s] - x_cf[s]).abs() <= 1e-12 * x_ss[s].abs());
    }
    eprintln!(
        "nominal equilibrium: i {:.6} A, w {:.6} rad/s, x_cr {:.6e} m, v_r {:.9} m/s, x_cL {:.6e} m, v_L {:.9} m/s",
        x_ss[0], x_ss[1], x_ss[2], x_ss[3], x_ss[4], x_ss[5]
    );
    // Every sensor at 2 s within 0.1 % of the equilibrium (measured: ~1e-11: the start-up
    // transient has died out by 2 s).
    for (name, s) in [("i_m", 0), ("omega_m", 1), ("v_r", 3), ("v_L", 5)] {
        let y = at(r, name, 2.0);
        let rel = (y - x_ss[s]).abs() / x_ss[s].abs();
        eprintln!(
            "  {name}(2 s) = {y:.9}, equilibrium {:.9}, rel {rel:.1e}",
            x_ss[s]
        );
        assert!(rel < 1e-3, "{name}: {rel:e}");
    }
    // The start-up current peak: the paper says about 60 A.
    let i_m = sensor(r, "i_m");
    let (k_peak, i_peak) =
        i_m.iter().enumerate().fold(
            (0, f64::MIN),
            |m, (k, v)| if *v > m.1 { (k, *v) } else { m },
        );
    eprintln!("peak i_m = {i_peak:.3} A at t = {:.4} s", r.t[k_peak]);
    assert!((55.0..=61.0).contains(&i_peak), "peak i_m {i_peak}");
    // The peak is the start-up one (electrical time constant L_w / R_w = 2 ms).
    assert!(r.t[k_peak] < 0.02);
}

#[test]
fn open_circuit() {
    let r = run(&ema(), &opts(Some("open_circuit")));
    let i_m = sensor(&r, "i_m");
    let after = &i_m[idx(&r, 1.2)..];
    let worst = max_abs(after);
    let w2 = at(&r, "omega_m", 2.0);
    eprintln!(
        "open circuit: max |i_m| after 1.2 s = {worst:.4} A, i_m(2 s) = {:.4} A, omega_m(2 s) = {w2:.3} rad/s",
        i_m[i_m.len() - 1]
    );
    // The 1.5 kOhm winding passes well under 1 A; the load back-drives the motor.
    assert!(worst < 1.0);
    assert!(w2 < 0.0);
    // ... towards the equilibrium with R_w = 1.5 kOhm (i 0.207 A, omega -424 rad/s), not
    // reached by 2 s: with the winding's electrical damping K_m^2 / R_w gone, the
    // mechanical time constant is ~0.5 s (J_m + n^2 (M_r + M_L) over R_fm + n^2 R_fr).
    let x_f = NOMINAL.with_fault("open_circuit").steady_state();
    eprintln!(
        "  open-circuit equilibrium: i {:.4} A, omega {:.2} rad/s",
        x_f[0], x_f[1]
    );
    assert!(x_f[1] < w2, "{w2} vs {}", x_f[1]);
}

#[test]
fn short_circuit() {
    let r = run(&ema(), &opts(Some("short_circuit")));
    let n = normal();
    let x_f = NOMINAL.with_fault("short_circuit").steady_state();
    for (name, s) in [("i_m", 0), ("omega_m", 1)] {
        let (y, y_nom) = (at(&r, name, 2.0), at(n, name, 2.0));
        eprintln!(
            "short circuit: {name}(2 s) = {y:.6} (nominal {y_nom:.6}, faulty equilibrium {:.6})",
            x_f[s]
        );
        assert!(y > y_nom, "{name}: {y} <= {y_nom}");
        assert!((y - x_f[s]).abs() < 1e-3 * x_f[s].abs());
    }
}

#[test]
fn jamming() {
    let r = run(&ema(), &opts(Some("jamming")));
    let v = at(&r, "v_r", 2.0);
    let v_nom = at(normal(), "v_r", 2.0);
    eprintln!(
        "jamming: v_r(2 s) = {v:.6e} m/s = {:.2} % of nominal {v_nom:.6}",
        100.0 * v / v_nom
    );
    assert!(v.abs() < 0.1 * v_nom);
}

#[test]
fn disconnection() {
    let r = run(&ema(), &opts(Some("disconnection")));
    let v_l = sensor(&r, "v_L");
    let k2 = idx(&r, 2.0);
    let slope = (v_l[k2] - v_l[k2 - 1000]) / 0.1;
    let v_r2 = at(&r, "v_r", 2.0);
    eprintln!(
        "disconnection: v_L(2 s) = {:.4} m/s, dv_L/dt over (1.9, 2) s = {slope:.3} m/s^2 (-F_aer/M_L = {:.3}), v_r(2 s) = {v_r2:.4} m/s",
        v_l[k2],
        -NOMINAL.faer / NOMINAL.ml
    );
    assert!(v_l[k2] < 0.0);
    // Decreasing through the whole last 0.5 s: F_aer drives the load back.
    for k in idx(&r, 1.5)..k2 {
        assert!(v_l[k + 1] < v_l[k], "v_L not decreasing at t = {}", r.t[k]);
    }
    assert!(slope < 0.0);
    // The free-running actuator speeds up (no load).
    assert!(v_r2 > at(normal(), "v_r", 2.0));
}

/// The backlash contact force of `ema_model.py` (`backlash_force`): spring and damper on
/// the deflection beyond half the gap, push or pull only.
fn backlash_force(x: f64, dx: f64, k: f64, r: f64, h: f64) -> f64 {
    if x > h {
        (k * (x - h) + r * dx).max(0.0)
    } else if x < -h {
        (k * (x + h) + r * dx).min(0.0)
    } else {
        0.0
    }
}

/// Right-hand side of `make_rhs` of `ema_model.py` with backlash, physical coordinates.
fn rhs_backlash(p: &Ema, h: f64, y: &[f64; 6]) -> [f64; 6] {
    let n = p.n();
    let [i, w, x_cr, v_r, x_cl, v_l] = *y;
    let dx = n * w - v_r;
    let f_cr = backlash_force(x_cr, dx, p.kcr, p.rcr, h);
    let f_cl = p.kcl * x_cl + p.rcl * (v_r - v_l);
    [
        (p.us - p.rw * i - p.km * w) / p.lw,
        (p.km * i - p.rfm * w - n * f_cr) / p.jm,
        dx,
        (f_cr - p.rfr * v_r - f_cl) / p.mr,
        v_r - v_l,
        (f_cl - p.faer) / p.ml,
    ]
}

/// Classical RK4 with a fixed step `dt`, `per` steps between outputs, `n_out` outputs after
/// the initial state.
fn rk4(y0: [f64; 6], dt: f64, per: usize, n_out: usize, h: f64) -> Vec<[f64; 6]> {
    let p = NOMINAL;
    let mut y = y0;
    let mut out = vec![y];
    let add = |y: &[f64; 6], k: &[f64; 6], c: f64| -> [f64; 6] {
        std::array::from_fn(|s| y[s] + c * k[s])
    };
    for _ in 0..n_out {
        for _ in 0..per {
            let k1 = rhs_backlash(&p, h, &y);
            let k2 = rhs_backlash(&p, h, &add(&y, &k1, 0.5 * dt));
            let k3 = rhs_backlash(&p, h, &add(&y, &k2, 0.5 * dt));
            let k4 = rhs_backlash(&p, h, &add(&y, &k3, dt));
            y = std::array::from_fn(|s| {
                y[s] + dt / 6.0 * (k1[s] + 2.0 * k2[s] + 2.0 * k3[s] + k4[s])
            });
        }
        out.push(y);
    }
    out
}

/// `max_k |a_k - b_k| / max_k |b_k|` over `range`.
fn rel_diff(a: &[f64], b: &[f64], range: std::ops::Range<usize>) -> f64 {
    let d = range
        .clone()
        .map(|k| (a[k] - b[k]).abs())
        .fold(0.0, f64::max);
    d / max_abs(&b[range])
}

struct Backlash {
    default: SimResult,
    tight: SimResult,
}

/// The backlash runs: default options, and the reference at rtol 1e-10, atol 1e-14.
fn backlash() -> &'static Backlash {
    static R: OnceLock<Backlash> = OnceLock::new();
    R.get_or_init(|| {
        let m = ema();
        let t0 = std::time::Instant::now();
        let default = run(&m, &opts(Some("backlash")));
        let t1 = std::time::Instant::now();
        let tight = run(
            &m,
            &SimOptions {
                rtol: 1e-10,
                atol: 1e-14,
                ..opts(Some("backlash"))
            },
        );
        eprintln!(
            "backlash: default {:?} ({:?}), tight {:?} ({:?})",
            default.stats,
            t1 - t0,
            tight.stats,
            t1.elapsed()
        );
        Backlash { default, tight }
    })
}

#[test]
fn backlash_switches_and_extra_oscillation() {
    let b = backlash();
    let r = &b.default;
    assert!(r.stats.switches > 0, "{:?}", r.stats);
    let (v, v_nom) = (sensor(r, "v_r"), sensor(normal(), "v_r"));
    let (k1, k12, k2) = (idx(r, 1.0), idx(r, 1.2), idx(r, 2.0));
    let before = rel_window(v, v_nom, 0..k1 + 1);
    let during = rel_window(v, v_nom, k1 + 1..k12);
    let late = rel_window(v, v_nom, idx(r, 1.5)..k2 + 1);
    eprintln!(
        "backlash: {} located switches; max |v_r - v_r_normal|: {before:.2e} m/s before 1 s, {during:.4} m/s over (1, 1.2) s, {late:.2e} m/s over (1.5, 2) s",
        r.stats.switches
    );
    // Identical before the fault; after it, the lost contact and the impacts shake the rod
    // by a good fraction of its speed (0.1 m/s measured; 0.01 m/s is 10 % of nominal).
    assert!(before < 1e-6);
    assert!(during > 0.01, "{during}");
    // The tight reference locates the same number of switches.
    assert_eq!(b.tight.stats.switches, r.stats.switches);
}

fn rel_window(a: &[f64], b: &[f64], range: std::ops::Range<usize>) -> f64 {
    range.map(|k| (a[k] - b[k]).abs()).fold(0.0, f64::max)
}

/// What holds: the default run's figure (BDF, rtol 1e-8, atol 1e-12), pinned as a
/// regression guard (bound 1e-4, measured 3.3e-5), the run at rtol 1e-8, atol 1e-13 within
/// 1e-3 of the reference (measured 1.9e-5), and the former default (ESDIRK34, rtol 1e-6,
/// atol 1e-9; measured 4.8e-3 when it was the default) at least ten times further off. The
/// error falls with the tolerance: the switching is located, not smeared (a smeared switch
/// would leave an O(1) error at the impacts whatever the tolerance).
#[test]
fn backlash_converges_to_tight_reference() {
    let b = backlash();
    let v_ref = sensor(&b.tight, "v_r");
    let all = 0..b.tight.t.len();
    let e_default = rel_diff(sensor(&b.default, "v_r"), v_ref, all.clone());
    let mid = run(
        &ema(),
        &SimOptions {
            rtol: 1e-8,
            atol: 1e-13,
            ..opts(Some("backlash"))
        },
    );
    let e_mid = rel_diff(sensor(&mid, "v_r"), v_ref, all);
    let after = idx(&b.tight, 1.2)..b.tight.t.len();
    let e_default_late = rel_diff(sensor(&b.default, "v_r"), v_ref, after);
    eprintln!(
        "backlash vs rtol 1e-10 reference, v_r: default {e_default:.2e} (after 1.2 s {e_default_late:.2e}), rtol 1e-8 atol 1e-13 {e_mid:.2e}"
    );
    // The loose settings of the former default (ESDIRK34, rtol 1e-6, atol 1e-9).
    let loose = run(
        &ema(),
        &SimOptions {
            method: bgfdi_sim::Method::Esdirk34,
            rtol: 1e-6,
            atol: 1e-9,
            ..opts(Some("backlash"))
        },
    );
    let e_loose = rel_diff(sensor(&loose, "v_r"), v_ref, 0..b.tight.t.len());
    eprintln!("  esdirk34 rtol 1e-6 atol 1e-9: {e_loose:.2e}");
    assert!(e_default < 1e-4, "{e_default:e}");
    assert!(e_mid < 1e-3, "{e_mid:e}");
    assert!(e_default < e_loose / 10.0, "{e_default:e} vs {e_loose:e}");
    assert_eq!(mid.stats.switches, b.default.stats.switches);
    assert_eq!(loose.stats.switches, b.default.stats.switches);
}

/// An independent fixed-step RK4 (dt = 1e-7 s) of the contact law of `ema_model.py`, from
/// bgfdi's state at 1.0 s (the fault time) over 1.0-1.05 s, against bgfdi at the samples.
/// Measured, relative to max |v_r|: tight reference 1.3e-5, default 4.8e-4.
#[test]
fn backlash_matches_rk4() {
    let b = backlash();
    let h = 0.5 * 0.3e-3;
    let k1 = idx(&b.tight, 1.0);
    let n_out = 500; // 1.0-1.05 s at 10 kHz
    let xt = physical(&b.tight);
    let t0 = std::time::Instant::now();
    let reference = rk4(xt[k1], 1e-7, 1000, n_out, h);
    let elapsed = t0.elapsed();
    let e_tight = rel_errors(&xt[k1..=k1 + n_out], &reference, 0..n_out + 1);
    let xd = physical(&b.default);
    // The default run's own state at 1.0 s (it differs from the tight one by ~1e-5).
    let reference_d = rk4(xd[k1], 1e-7, 1000, n_out, h);
    let e_default = rel_errors(&xd[k1..=k1 + n_out], &reference_d, 0..n_out + 1);
    eprintln!(
        "backlash vs RK4 (dt 1e-7, 1.0-1.05 s, {elapsed:.0?}): tight: {}; default: {}",
        fmt_errors(&e_tight),
        fmt_errors(&e_default)
    );
    assert!(e_tight[3] < 1e-4, "{}", e_tight[3]);
    assert!(e_default[3] < 1e-3, "{}", e_default[3]);
    assert!(
        e_tight.iter().all(|e| *e < 1e-4),
        "{}",
        fmt_errors(&e_tight)
    );
}
