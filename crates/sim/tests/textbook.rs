//! Textbook bond graphs (Karnopp, Margolis & Rosenberg, *System Dynamics*; Borutzky, *Bond
//! Graph Methodology*) in `tests/models/textbook/`, each simulated by `bgfdi_sim::simulate`
//! and compared, state by state and sensor by sensor, with a hand-written reference
//! right-hand side in the model's own energy variables (`q` of a C, `p` of an I; reduced
//! by hand where storage is dependent, solved by hand or by bisection where there is an
//! algebraic loop), integrated by fixed-step RK4 whose convergence is shown by step
//! halving. The hand derivations are in the comment at the end of each model file; the
//! harness (RK4, step halving, comparison, tolerances) is described in
//! `textbook_support/mod.rs`.
//!
//! Every test checks two runs against the same reference:
//! * rtol 1e-10 and atol 1e-10 of the smallest state scale: every column within 1e-6 of its
//!   scale (unless a test's comment argues for another bound);
//! * default options (only `t_end` and `rate` set): within 1e-3 of the scale. The default
//!   tolerances are rtol 1e-6 and atol 1e-9; a global error of 1e-3 is a thousand times
//!   rtol, far beyond the error accumulation of any of these runs (at most some tens of
//!   time constants or periods), so a default run beyond it is wrong, not inaccurate.
//!
//! Run with `--nocapture` for the figures.

mod common;
mod textbook_support;

use std::f64::consts::PI;
use textbook_support::{check, col, sign, step, table, x, Case};

const RHO_G: f64 = 1000.0 * 9.81;

/// tests/models/textbook/gears.bg: rigid gear pair, the wheel inertia in derivative
/// causality. Reference: `(J_1 + n^2 J_2) domega_1/dt = T_0 - (b_1 + n^2 b_2) omega_1` in
/// the pinion momentum `p_1` (or the wheel momentum `p_2 = n (J_2 / J_1) p_1`, whichever
/// the causality keeps). One time constant of 0.5 s, smooth: the default bounds.
#[test]
fn gears_dependent_inertia_reflected_through_tf() {
    let (t0, j1, j2, b1, b2, n) = (0.1, 0.01, 0.04, 0.02, 0.08, 0.5);
    let (j_eff, b_eff) = (j1 + n * n * j2, b1 + n * n * b2);
    check(Case {
        path: "tests/models/textbook/gears.bg",
        x0: vec![0.0],
        rhs: Box::new(move |t, x, dx| {
            dx[0] = j1 / j_eff * (t0 * step(0.0, t) - b_eff * x[0] / j1);
        }),
        t_end: 2.0,
        rate: 500.0,
        substeps: 4,
        cols: vec![
            x("p_1", 0).alt("momentum"),
            col("p_2", move |_, x| n * j2 / j1 * x[0]).alt("momentum"),
            col("omega_1", move |_, x| x[0] / j1),
            col("omega_2", move |_, x| n * x[0] / j1),
        ],
    });
}

/// tests/models/textbook/rigid_masses.bg: two masses on one 1-junction (one in derivative
/// causality), a spring and a damper. Reference: `(m_1 + m_2) dv/dt = F_0 - b v - k x` in
/// `(p_1, x)`. omega_n = 10 rad/s, zeta = 0.2, 3 periods: the default bounds.
#[test]
fn rigid_masses_dependent_mass_on_one_junction() {
    let (f0, m1, m2, k, b) = (2.0, 1.0, 3.0, 400.0, 16.0);
    check(Case {
        path: "tests/models/textbook/rigid_masses.bg",
        x0: vec![0.0, 0.0],
        rhs: Box::new(move |t, x, dx| {
            let v = x[0] / m1;
            dx[0] = m1 / (m1 + m2) * (f0 * step(0.0, t) - b * v - k * x[1]);
            dx[1] = v;
        }),
        t_end: 2.0,
        rate: 500.0,
        substeps: 20,
        cols: vec![
            x("p_1", 0).alt("momentum"),
            col("p_2", move |_, x| m2 / m1 * x[0]).alt("momentum"),
            x("x", 1),
            col("v", move |_, x| x[0] / m1),
        ],
    });
}

/// tests/models/textbook/series_dampers.bg: two dampers in series on a 0-junction, a
/// linear algebraic loop. Reference: `dp/dt = F_0 - b_1 b_2 / (b_1 + b_2) p / m`.
/// Time constant 0.25 s, 6 of them: the default bounds.
#[test]
fn series_dampers_linear_algebraic_loop() {
    let (f0, m, b1, b2) = (4.0, 2.0, 10.0, 40.0);
    let bs = b1 * b2 / (b1 + b2);
    check(Case {
        path: "tests/models/textbook/series_dampers.bg",
        x0: vec![0.0],
        rhs: Box::new(move |t, x, dx| dx[0] = f0 * step(0.0, t) - bs * x[0] / m),
        t_end: 1.5,
        rate: 1000.0,
        substeps: 2,
        cols: vec![
            x("p", 0),
            col("v", move |_, x| x[0] / m),
            col("F_d", move |_, x| bs * x[0] / m),
        ],
    });
}

/// tests/models/textbook/resistor_ladder.bg: two-section ladder, a linear algebraic loop
/// through R_1, R_2, R_3. Reference: the node equation at `a` solved by hand. Time
/// constant 21.9 ms, 4.6 of them: the default bounds.
#[test]
fn resistor_ladder_linear_algebraic_loop() {
    let (u0, r1, r2, r3, r4, c1) = (10.0, 100.0, 400.0, 200.0, 1000.0, 1e-4);
    let ua = move |t: f64, q: f64| {
        (u0 * step(0.0, t) / r1 + q / c1 / r3) / (1.0 / r1 + 1.0 / r2 + 1.0 / r3)
    };
    check(Case {
        path: "tests/models/textbook/resistor_ladder.bg",
        x0: vec![0.0],
        rhs: Box::new(move |t, x, dx| {
            dx[0] = (ua(t, x[0]) - x[0] / c1) / r3 - x[0] / (c1 * r4);
        }),
        t_end: 0.1,
        rate: 10_000.0,
        substeps: 2,
        cols: vec![
            x("q_C", 0),
            col("u_a", move |t, x| ua(t, x[0])),
            col("u_C", move |_, x| x[0] / c1),
            col("i_1", move |t, x| (u0 * step(0.0, t) - ua(t, x[0])) / r1),
        ],
    });
}

/// tests/models/textbook/parallel_resistors.bg: two parallel branches (one written as a
/// conductance, `f = G_b e`) in series with the source resistance: a linear loop.
/// Reference: `i = (U_0 - q_C / C_1) / (R_s + R_a || R_b)`. Time constant 50 ms, 5 of
/// them: the default bounds.
#[test]
fn parallel_conductances_linear_algebraic_loop() {
    let (u0, rs, ra, gb, c1) = (5.0, 50.0, 300.0, 1.0 / 600.0, 2e-4);
    let rp = 1.0 / (1.0 / ra + gb);
    let i = move |t: f64, q: f64| (u0 * step(0.0, t) - q / c1) / (rs + rp);
    check(Case {
        path: "tests/models/textbook/parallel_resistors.bg",
        x0: vec![0.0],
        rhs: Box::new(move |t, x, dx| dx[0] = i(t, x[0])),
        t_end: 0.25,
        rate: 4000.0,
        substeps: 2,
        cols: vec![
            x("q_C", 0),
            col("i", move |t, x| i(t, x[0])),
            col("u_p", move |t, x| rp * i(t, x[0])),
        ],
    });
}

/// tests/models/textbook/tank_sqrt_from_empty.bg: Torricelli outflow `k_o sqrt(p)` from an
/// empty tank: `dV/dt = Q_in - k_o sqrt(V / C_t)`, whose Jacobian is infinite at the initial
/// state V = 0. The exact V stays >= 0 (RK4's stages too: the first stage is `Q_in > 0`).
///
/// Bounds: the states and the pressure the defaults. The outflow `k_o sqrt(V / C_t)`
/// amplifies a small absolute error of a small V: dq = k_o dV / (2 sqrt(C_t V)); at the
/// first sample (1 ms in, V = 2e-6 m^3) an error of the default atol 1e-9 m^3 is 1.2e-5 of
/// the final outflow, an error of the tight atol (9e-14) 1e-9. The defaults hold for it.
#[test]
fn tank_from_empty_sqrt_orifice_singular_jacobian() {
    let (a, q_in, k_o) = (2e-3, 2e-3, 3e-5);
    let c_t = a / RHO_G;
    check(Case {
        path: "tests/models/textbook/tank_sqrt_from_empty.bg",
        x0: vec![0.0],
        rhs: Box::new(move |t, x, dx| {
            dx[0] = q_in * step(0.0, t) - k_o * (x[0] / c_t).sqrt();
        }),
        t_end: 5.0,
        rate: 200.0,
        substeps: 500,
        cols: vec![
            x("V", 0),
            col("p", move |_, x| x[0] / c_t),
            col("q_out", move |_, x| k_o * (x[0] / c_t).sqrt()),
        ],
    });
}

/// tests/models/textbook/orifice_tanks.bg: two tanks equalising through a square-law
/// orifice `q = K sqrt(|dp|) sign(dp)`; the levels meet at t* = 1.043 s and stay equal.
/// The reference is also checked against the closed form
/// `sqrt(dp(t)) = max(0, sqrt(dp_0) - a t / 2)`, `a = K (1/C_1 + 1/C_2)`.
///
/// Bounds: states and pressures the defaults. The flow `K sqrt(|dp|)` is the square root
/// of a quantity that goes to zero: near and after t* a pressure error `d` shows as a flow
/// error `K sqrt(d)`, i.e. a relative state error `eps` as a relative flow error
/// `sqrt(eps)`. RK4 itself (h = 5e-6 s) chatters around dp = 0 after t* with an
/// amplitude of some 3e-8 Pa, a flow of 2.4e-6 of the scale (measured with the same
/// scheme in double precision); the tight run's atol (1.6e-13 m^3, 8e-7 Pa of tank 1)
/// allows a flow error of 1.2e-5. So the flow's tight bound is 1e-4 (the square root of a
/// 1e-8 relative state error) and its loose bound 3e-2 (the square root of the 1e-3 state
/// bound).
#[test]
fn orifice_tanks_square_law_finite_time_equalisation() {
    let (a1, a2, k) = (2e-3, 4e-3, 2e-5);
    let (c1, c2) = (a1 / RHO_G, a2 / RHO_G);
    let q = move |x: &[f64]| {
        let dp: f64 = x[0] / c1 - x[1] / c2;
        k * dp.abs().sqrt() * sign(dp)
    };
    let x0 = vec![1.6e-3, 0.8e-3];
    // The closed form against the reference's own trajectory (t* = 1.043 s is inside).
    let case = Case {
        path: "tests/models/textbook/orifice_tanks.bg",
        x0: x0.clone(),
        rhs: Box::new(move |_, x, dx| {
            dx[0] = -q(x);
            dx[1] = q(x);
        }),
        t_end: 2.0,
        rate: 500.0,
        substeps: 200,
        cols: vec![
            x("V_1", 0),
            x("V_2", 1),
            col("p_1", move |_, x| x[0] / c1),
            col("p_2", move |_, x| x[1] / c2),
            col("q", move |_, x| q(x)).tol(1e-4, 3e-2),
        ],
    };
    let r = textbook_support::reference(&case);
    let dp0 = x0[0] / c1 - x0[1] / c2;
    let a = k * (1.0 / c1 + 1.0 / c2);
    let t_star = 2.0 * dp0.sqrt() / a;
    assert!((t_star - 1.0428).abs() < 1e-3, "t* = {t_star}");
    let mut worst = 0.0f64;
    for (t, x) in r.times.iter().zip(&r.traj) {
        let s = (dp0.sqrt() - a * t / 2.0).max(0.0);
        let v1 = x0[0] - (dp0 - s * s) / (1.0 / c1 + 1.0 / c2);
        worst = worst.max((x[0] - v1).abs() / x0[0]);
    }
    eprintln!("orifice_tanks: t* = {t_star:.4} s, reference vs closed form {worst:.2e}");
    assert!(worst < 1e-10, "reference vs closed form: {worst:e}");
    check(case);
}

/// tests/models/textbook/orifice_tanks_level.bg: the square-law orifice between two equal
/// tanks at exactly equal levels: the solution is constant, the flow exactly zero, the
/// Jacobian infinite at the only state visited. Reference: constant (RK4 stays exactly on
/// it, `sign(0) = 0`). The flow's scale floor is the flow a 0.1 m level difference would
/// drive, `K sqrt(rho g 0.1)`.
#[test]
fn orifice_tanks_equal_levels_stay_at_rest() {
    let (a, k) = (3e-3, 2e-5);
    let c = a / RHO_G;
    let q = move |x: &[f64]| {
        let dp: f64 = x[0] / c - x[1] / c;
        k * dp.abs().sqrt() * sign(dp)
    };
    check(Case {
        path: "tests/models/textbook/orifice_tanks_level.bg",
        x0: vec![1.2e-3, 1.2e-3],
        rhs: Box::new(move |_, x, dx| {
            dx[0] = -q(x);
            dx[1] = q(x);
        }),
        t_end: 1.0,
        rate: 100.0,
        substeps: 10,
        cols: vec![
            x("V_1", 0),
            x("V_2", 1),
            col("p_1", move |_, x| x[0] / c),
            col("p_2", move |_, x| x[1] / c),
            col("q", move |_, x| q(x)).floor(k * (RHO_G * 0.1f64).sqrt()),
        ],
    });
}

/// The orifice of orifice_conductance.bg / orifice_flow_meter.bg: the law
/// `e = f |f| / K^2` inverted, `q = K sqrt(|e|) sign(e)`, `e = P_s - V / C_t`.
fn orifice_supply_case(path: &'static str, with_meter: bool) -> Case<'static> {
    let (p_s, k, a, r_out) = (1e4, 2e-5, 2e-3, 3.5e6);
    let c_t = a / RHO_G;
    let q = move |t: f64, x: &[f64]| {
        let e: f64 = p_s * step(0.0, t) - x[0] / c_t;
        k * e.abs().sqrt() * sign(e)
    };
    let mut cols = vec![x("V", 0), col("p", move |_, x| x[0] / c_t)];
    if with_meter {
        cols.push(col("q", q));
    }
    Case {
        path,
        x0: vec![0.0],
        rhs: Box::new(move |t, x, dx| dx[0] = q(t, x) - x[0] / (c_t * r_out)),
        t_end: 2.5,
        rate: 400.0,
        substeps: 25,
        cols,
    }
}

/// tests/models/textbook/orifice_conductance.bg: a square-law orifice written as
/// `e = f |f| / K^2` between two efforts (supply and tank): conductance causality, the
/// nonlinear law inverted. The drop stays near 5 kPa (no singularity): the default
/// bounds. Time constant 0.48 s, 5 of them.
#[test]
fn orifice_law_of_flow_inverted_for_conductance_causality() {
    check(orifice_supply_case(
        "tests/models/textbook/orifice_conductance.bg",
        false,
    ));
}

/// tests/models/textbook/orifice_flow_meter.bg: the same with a flow meter in series (the
/// DBG needs the orifice the other way round; simulation must not change): the same
/// reference plus the meter's reading `q`. The default bounds.
#[test]
fn orifice_law_of_flow_with_flow_meter_in_series() {
    check(orifice_supply_case(
        "tests/models/textbook/orifice_flow_meter.bg",
        true,
    ));
}

/// tests/models/textbook/quarter_car.bg: quarter car over a 5 cm bump given as a table
/// of the road velocity (events at the table points, on the 1 kHz sample grid). Four
/// independent states `(q_t, p_u, q_s, p_s)`. Body mode 1.3 Hz, wheel hop 11 Hz, 2 s: the
/// default bounds.
#[test]
fn quarter_car_road_velocity_table() {
    let (ms, mu, ks, bs, kt) = (250.0, 35.0, 16000.0, 1000.0, 160000.0);
    const ROAD: [(f64, f64); 5] = [
        (0.1, 0.0),
        (0.15, 1.0),
        (0.2, 0.0),
        (0.25, -1.0),
        (0.3, 0.0),
    ];
    let fs = move |x: &[f64]| ks * x[2] + bs * (x[1] / mu - x[3] / ms);
    check(Case {
        path: "tests/models/textbook/quarter_car.bg",
        x0: vec![0.0; 4],
        rhs: Box::new(move |t, x, dx| {
            let (vu, vs) = (x[1] / mu, x[3] / ms);
            dx[0] = table(&ROAD, t) - vu;
            dx[1] = kt * x[0] - fs(x);
            dx[2] = vu - vs;
            dx[3] = fs(x);
        }),
        t_end: 2.0,
        rate: 1000.0,
        substeps: 50,
        cols: vec![
            x("q_t", 0),
            x("p_u", 1),
            x("q_s", 2),
            x("p_s", 3),
            col("v_s", move |_, x| x[3] / ms),
            col("v_u", move |_, x| x[1] / mu),
            col("F_t", move |_, x| kt * x[0]),
            col("F_s", move |_, x| fs(x)),
        ],
    });
}

/// The DC motor parameters of both gearbox models.
const U_A: f64 = 24.0;
const R_A: f64 = 1.0;
const L_A: f64 = 2e-3;
const K_M: f64 = 0.05;
const J_M: f64 = 1e-5;
const B_M: f64 = 1e-6;
const N_G: f64 = 0.1;
const J_L: f64 = 2e-3;
const B_L: f64 = 1e-3;
const T_L: f64 = 0.5;

/// tests/models/textbook/dc_motor_flexible_gearbox.bg: GY (motor), TF (gearbox) and a C
/// (flexible shaft) between the inertias: four independent states
/// `(lambda_a, h_m, theta_s, h_L)`, a load torque step at 50 ms (on the 10 kHz grid).
/// Time constants 2 ms (electrical) to ~12 ms, shaft resonance ~270 rad/s, 0.1 s: the
/// default bounds.
#[test]
fn dc_motor_gearbox_flexible_shaft_independent_storage() {
    let ks = 50.0;
    check(Case {
        path: "tests/models/textbook/dc_motor_flexible_gearbox.bg",
        x0: vec![0.0; 4],
        rhs: Box::new(move |t, x, dx| {
            let (i, wm, wl, ts) = (x[0] / L_A, x[1] / J_M, x[3] / J_L, ks * x[2]);
            dx[0] = U_A * step(0.0, t) - R_A * i - K_M * wm;
            dx[1] = K_M * i - B_M * wm - N_G * ts;
            dx[2] = N_G * wm - wl;
            dx[3] = ts - B_L * wl - T_L * step(0.05, t);
        }),
        t_end: 0.1,
        rate: 10_000.0,
        substeps: 50,
        cols: vec![
            x("lambda_a", 0),
            x("h_m", 1),
            x("theta_s", 2),
            x("h_L", 3),
            col("i", |_, x| x[0] / L_A),
            col("omega_m", |_, x| x[1] / J_M),
            col("omega_L", |_, x| x[3] / J_L),
            col("T_s", move |_, x| ks * x[2]),
        ],
    });
}

/// tests/models/textbook/dc_motor_rigid_gearbox.bg: the load inertia tied to the rotor
/// through GY and TF, derivative causality. Reference: `J_eff = J_m + n^2 J_L`,
/// `b_eff = b_m + n^2 b_L`, load torque reflected `n T_L`, in `(lambda_a, h_m)` (or
/// `h_L = n (J_L / J_m) h_m`). 0.1 s with a load step at 50 ms: the default bounds.
#[test]
fn dc_motor_rigid_gearbox_dependent_load_inertia() {
    let j_eff = J_M + N_G * N_G * J_L;
    let b_eff = B_M + N_G * N_G * B_L;
    check(Case {
        path: "tests/models/textbook/dc_motor_rigid_gearbox.bg",
        x0: vec![0.0; 2],
        rhs: Box::new(move |t, x, dx| {
            let (i, wm) = (x[0] / L_A, x[1] / J_M);
            dx[0] = U_A * step(0.0, t) - R_A * i - K_M * wm;
            dx[1] = J_M / j_eff * (K_M * i - b_eff * wm - N_G * T_L * step(0.05, t));
        }),
        t_end: 0.1,
        rate: 10_000.0,
        substeps: 20,
        cols: vec![
            x("lambda_a", 0),
            x("h_m", 1).alt("momentum"),
            col("h_L", |_, x| N_G * J_L / J_M * x[1]).alt("momentum"),
            col("i", |_, x| x[0] / L_A),
            col("omega_m", |_, x| x[1] / J_M),
            col("omega_L", |_, x| N_G * x[1] / J_M),
        ],
    });
}

/// tests/models/textbook/pendulum.bg: an MTF modulated by a state (`L sin(theta)`), the
/// angle a C with `e = 0`. Reference: `dtheta/dt = p / J`,
/// `dp/dt = -b p / J - m g L sin(theta)`, from theta = 1 rad at rest. 3.5 periods of a
/// lightly damped oscillator: the default bounds.
#[test]
fn pendulum_mtf_modulated_by_a_state() {
    let (m, l, g, b) = (0.5, 0.5, 9.81, 0.02);
    let j = m * l * l;
    // The states in the model's order of declaration: p (bob), theta (angle).
    check(Case {
        path: "tests/models/textbook/pendulum.bg",
        x0: vec![0.0, 1.0],
        rhs: Box::new(move |_, x, dx| {
            dx[0] = -b * x[0] / j - m * g * l * x[1].sin();
            dx[1] = x[0] / j;
        }),
        t_end: 5.0,
        rate: 200.0,
        substeps: 25,
        cols: vec![
            x("p", 0),
            x("theta", 1),
            col("omega", move |_, x| x[0] / j),
            col("v_y", move |_, x| l * x[1].sin() * x[0] / j),
        ],
    });
}

/// tests/models/textbook/crank_slider.bg: a crank and a slider tied by an MTF whose ratio
/// `r(theta)` is the crank-slider kinematics; the slider mass is dependent storage.
/// Reference, written from the kinematics by hand (not from the printed equations):
/// `(J + m r^2) domega/dt = T_0 - b omega - c r^2 omega - m r r' omega^2` in `(h, theta)`,
/// with `r'` differentiated by hand. About 6 revolutions in 3 s, smooth: the default
/// bounds.
#[test]
fn crank_slider_configuration_dependent_inertia_and_m_r_r_prime_term() {
    let (j, m, rc, lr, t0, b, c) = (0.02, 1.5, 0.05, 0.2, 0.5, 0.01, 2.0);
    let lam: f64 = rc / lr;
    let r = move |th: f64| {
        let (s, co) = th.sin_cos();
        let d = (1.0 - lam * lam * s * s).sqrt();
        -rc * s - rc * lam * s * co / d
    };
    let dr = move |th: f64| {
        let (s, co) = th.sin_cos();
        let d2 = 1.0 - lam * lam * s * s;
        let d = d2.sqrt();
        -rc * co - rc * lam * ((co * co - s * s) * d2 + lam * lam * s * s * co * co) / (d2 * d)
    };
    check(Case {
        path: "tests/models/textbook/crank_slider.bg",
        x0: vec![0.0, 0.0],
        rhs: Box::new(move |t, x, dx| {
            let (w, th) = (x[0] / j, x[1]);
            let (rr, rp) = (r(th), dr(th));
            let dw = (t0 * step(0.0, t) - b * w - c * rr * rr * w - m * rr * rp * w * w)
                / (j + m * rr * rr);
            dx[0] = j * dw;
            dx[1] = w;
        }),
        t_end: 3.0,
        rate: 500.0,
        substeps: 20,
        cols: vec![
            x("h", 0),
            x("theta", 1),
            col("omega", move |_, x| x[0] / j),
            col("v", move |_, x| r(x[1]) * x[0] / j),
        ],
    });
}

/// tests/models/textbook/check_valve_tanks.bg: a check valve `if(e > 0, G e, 0)` between
/// two tanks, from rest with both empty (the law starts at its switching point). Reference
/// with the same conditional law. Time constants 5-10 s, 40 s: the default bounds.
#[test]
fn check_valve_between_tanks_from_rest() {
    let (q, c1, c2, g, ro) = (1e-3, 0.1, 0.2, 0.02, 50.0);
    let valve = move |x: &[f64]| {
        let e = x[0] / c1 - x[1] / c2;
        if e > 0.0 {
            g * e
        } else {
            0.0
        }
    };
    check(Case {
        path: "tests/models/textbook/check_valve_tanks.bg",
        x0: vec![0.0, 0.0],
        rhs: Box::new(move |t, x, dx| {
            let f = valve(x);
            dx[0] = q * step(0.0, t) - f;
            dx[1] = f - x[1] / c2 / ro;
        }),
        t_end: 40.0,
        rate: 10.0,
        substeps: 20,
        cols: vec![
            x("V_1", 0),
            x("V_2", 1),
            col("pressure1", move |_, x| x[0] / c1),
            col("pressure2", move |_, x| x[1] / c2),
        ],
    });
}

const SIGMA: f64 = 5.670374419e-8;

/// tests/models/textbook/radiation_cooling.bg: a nonlinear R `f = s (e^4 - T_a^4)` on the
/// plate's 0-junction and a linear conduction to an Se ambient through a 1-junction.
/// Reference: `dQ_h/dt = -s ((Q_h / C)^4 - T_a^4) - G (Q_h / C - T_a)` from 600 K. Time
/// constant ~0.7 s at the start, 4 s: the default bounds.
#[test]
fn radiation_cooling_nonlinear_r_and_ambient_source() {
    let (c, eps, a, g, ta) = (0.9, 0.8, 0.02, 0.5, 300.0f64);
    let s = eps * SIGMA * a;
    check(Case {
        path: "tests/models/textbook/radiation_cooling.bg",
        x0: vec![540.0],
        rhs: Box::new(move |_, x, dx| {
            let t = x[0] / c;
            dx[0] = -s * (t.powi(4) - ta.powi(4)) - g * (t - ta);
        }),
        t_end: 4.0,
        rate: 250.0,
        substeps: 4,
        cols: vec![
            x("Q_h", 0),
            col("T", move |_, x| x[0] / c),
            col("q_c", move |_, x| g * (x[0] / c - ta)),
        ],
    });
}

/// tests/models/textbook/radiation_two_bodies.bg: radiative exchange between two plates
/// as two MSf reading `effort(plate1)` and `effort(plate2)`, plate 2 conducting to an
/// ambient. Reference: `f_r = s (T_1^4 - T_2^4)`, `dQ_1/dt = -f_r`,
/// `dQ_2/dt = f_r - G (T_2 - T_a)`. Smooth, 5 s against time constants ~1 s: the default
/// bounds.
#[test]
fn radiation_exchange_msf_reading_junction_efforts() {
    let (c1, c2, eps, a, g, ta) = (0.45, 0.9, 0.8, 0.02, 0.5, 300.0f64);
    let s = eps * SIGMA * a;
    check(Case {
        path: "tests/models/textbook/radiation_two_bodies.bg",
        x0: vec![270.0, 270.0],
        rhs: Box::new(move |_, x, dx| {
            let (t1, t2) = (x[0] / c1, x[1] / c2);
            let fr = s * (t1.powi(4) - t2.powi(4));
            dx[0] = -fr;
            dx[1] = fr - g * (t2 - ta);
        }),
        t_end: 5.0,
        rate: 200.0,
        substeps: 5,
        cols: vec![
            x("Q_1", 0),
            x("Q_2", 1),
            col("T_1", move |_, x| x[0] / c1),
            col("T_2", move |_, x| x[1] / c2),
        ],
    });
}

/// tests/models/textbook/hydraulic_cylinder.bg: pump, chamber compliance, piston TF
/// `1 / A_p`, mass, spring and friction. Reference in `(V_c, p_m, x)`. A fast (460 rad/s,
/// zeta 0.1) and a slow (0.5 s) mode, 2.5 s: the default bounds.
#[test]
fn hydraulic_cylinder_piston_tf_spring_load() {
    let (qp, v0, beta, r_leak, ap, m, b, k) = (1e-4, 1e-3, 1e9, 2.5e10, 2e-3, 20.0, 2000.0, 2e5);
    let ch = v0 / beta;
    check(Case {
        path: "tests/models/textbook/hydraulic_cylinder.bg",
        x0: vec![0.0; 3],
        rhs: Box::new(move |t, x, dx| {
            let (p, v) = (x[0] / ch, x[1] / m);
            dx[0] = qp * step(0.0, t) - p / r_leak - ap * v;
            dx[1] = ap * p - b * v - k * x[2];
            dx[2] = v;
        }),
        t_end: 2.5,
        rate: 2000.0,
        substeps: 200,
        cols: vec![
            x("V_c", 0),
            x("p_m", 1),
            x("x", 2),
            col("p", move |_, x| x[0] / ch),
            col("v", move |_, x| x[1] / m),
        ],
    });
}

/// Two tanks in series, common to the linear and nonlinear variants: areas 2e-3 and
/// 1e-3 m^2, pump 1e-3 m^3/s.
const A_T1: f64 = 2e-3;
const A_T2: f64 = 1e-3;
const Q_T: f64 = 1e-3;

/// tests/models/textbook/two_tank_linear.bg: linear restrictions, from empty. Eigenvalues
/// -0.657 and -9.15 1/s, 6 s: the default bounds.
#[test]
fn two_tanks_in_series_linear() {
    let (c1, c2, r12, rout) = (A_T1 / RHO_G, A_T2 / RHO_G, 2e6, 4e6);
    let q12 = move |x: &[f64]| (x[0] / c1 - x[1] / c2) / r12;
    check(Case {
        path: "tests/models/textbook/two_tank_linear.bg",
        x0: vec![0.0; 2],
        rhs: Box::new(move |t, x, dx| {
            dx[0] = Q_T * step(0.0, t) - q12(x);
            dx[1] = q12(x) - x[1] / (c2 * rout);
        }),
        t_end: 6.0,
        rate: 200.0,
        substeps: 50,
        cols: vec![
            x("V_1", 0),
            x("V_2", 1),
            col("p_1", move |_, x| x[0] / c1),
            col("p_2", move |_, x| x[1] / c2),
            col("q_12", move |_, x| q12(x)),
        ],
    });
}

/// tests/models/textbook/two_tank_nonlinear.bg: square-law valve and Torricelli outlet,
/// from partly filled tanks; the drop and p_2 stay positive (smooth). 5 s against
/// linearised time constants ~0.8 s: the default bounds.
#[test]
fn two_tanks_in_series_square_law() {
    let (c1, c2, k12, ko) = (A_T1 / RHO_G, A_T2 / RHO_G, 2.2e-5, 1.6e-5);
    let q12 = move |x: &[f64]| {
        let dp: f64 = x[0] / c1 - x[1] / c2;
        k12 * dp.abs().sqrt() * sign(dp)
    };
    let qout = move |x: &[f64]| ko * (x[1] / c2).sqrt();
    check(Case {
        path: "tests/models/textbook/two_tank_nonlinear.bg",
        x0: vec![6e-4, 1e-4],
        rhs: Box::new(move |t, x, dx| {
            dx[0] = Q_T * step(0.0, t) - q12(x);
            dx[1] = q12(x) - qout(x);
        }),
        t_end: 5.0,
        rate: 200.0,
        substeps: 50,
        cols: vec![
            x("V_1", 0),
            x("V_2", 1),
            col("p_1", move |_, x| x[0] / c1),
            col("p_2", move |_, x| x[1] / c2),
            col("q_12", move |_, x| q12(x)),
            col("q_out", move |_, x| qout(x)),
        ],
    });
}

/// tests/models/textbook/rlc_init_expr.bg: initial values by parameter expressions,
/// `init 2*C_1*U_0` and `init lambda_0` (a let). Reference from `q_C(0) = 2 C_1 U_0`,
/// `lambda(0) = L_1 I_0`. omega_n = 316 rad/s, zeta 0.32, 60 ms: the default bounds.
#[test]
fn rlc_initial_values_from_parameter_expressions() {
    let (u0, r1, l1, c1, i0) = (5.0, 20.0, 0.1, 1e-4, 0.05);
    // States in declaration order: lambda (inductor), q_C (capacitor).
    check(Case {
        path: "tests/models/textbook/rlc_init_expr.bg",
        x0: vec![l1 * i0, 2.0 * c1 * u0],
        rhs: Box::new(move |t, x, dx| {
            dx[0] = u0 * step(0.0, t) - r1 * x[0] / l1 - x[1] / c1;
            dx[1] = x[0] / l1;
        }),
        t_end: 0.06,
        rate: 10_000.0,
        substeps: 40,
        cols: vec![
            x("lambda", 0),
            x("q_C", 1),
            col("i", move |_, x| x[0] / l1),
            col("u_C", move |_, x| x[1] / c1),
        ],
    });
}

/// tests/models/textbook/voltage_divider.bg: no storage at all; the outputs are evaluated
/// at every sample. Reference: closed form, `i = u / (R_1 + R_2 || R_L)`,
/// `u_m = (R_2 || R_L) i`, `u = 10 sin(2 pi 5 t)` (no state: the RK4 is empty). The
/// outputs are exact up to rounding: the default bounds are generous.
#[test]
fn voltage_divider_without_storage_outputs_only() {
    let (r1, r2, rl) = (1000.0, 3000.0, 6000.0);
    let rp = r2 * rl / (r2 + rl);
    let u = |t: f64| 10.0 * (2.0 * PI * 5.0 * t).sin();
    check(Case {
        path: "tests/models/textbook/voltage_divider.bg",
        x0: vec![],
        rhs: Box::new(|_, _, _| {}),
        t_end: 0.4,
        rate: 1000.0,
        substeps: 1,
        cols: vec![
            col("i", move |t, _| u(t) / (r1 + rp)),
            col("u_m", move |t, _| rp * u(t) / (r1 + rp)),
        ],
    });
}

/// The diode current of diode_rc.bg for `u = U_0 on - u_C`: the root of
/// `g(i) = i - I_s (exp((u - R_s i) / V_t) - 1)` (increasing in i) by bisection on
/// `[-I_s, max(0, u / R_s)]`, to the last bit.
fn diode_current(u: f64, rs: f64, is: f64, vt: f64) -> f64 {
    let g = |i: f64| i - is * (((u - rs * i) / vt).exp() - 1.0);
    let (mut lo, mut hi) = (-is, (u / rs).max(0.0));
    assert!(g(lo) <= 0.0 && g(hi) >= 0.0, "bracket at u = {u}");
    for _ in 0..2000 {
        let mid = 0.5 * (lo + hi);
        if mid <= lo || mid >= hi {
            break;
        }
        if g(mid) > 0.0 {
            hi = mid;
        } else {
            lo = mid;
        }
    }
    0.5 * (lo + hi)
}

/// tests/models/textbook/diode_rc.bg: a Shockley diode in series with a resistor behind a
/// source, charging a capacitor: a nonlinear algebraic loop (Newton in bgfdi, bisection in
/// the reference). The diode's exponential amplifies a voltage error `d` into a current
/// error `i d / V_t`, but `u_D = U_0 - R_s i - u_C` is computed from the same i: the
/// default bounds hold for all three outputs. 10 ms = 10 R_s C_1.
#[test]
fn diode_resistor_nonlinear_algebraic_loop() {
    let (u0, rs, is, vt, c1) = (5.0, 100.0, 1e-12, 0.02585, 1e-5);
    let i = move |t: f64, q: f64| diode_current(u0 * step(0.0, t) - q / c1, rs, is, vt);
    check(Case {
        path: "tests/models/textbook/diode_rc.bg",
        x0: vec![0.0],
        rhs: Box::new(move |t, x, dx| dx[0] = i(t, x[0])),
        t_end: 0.01,
        rate: 100_000.0,
        substeps: 10,
        cols: vec![
            x("q_C", 0),
            col("i", move |t, x| i(t, x[0])),
            col("u_D", move |t, x| {
                u0 * step(0.0, t) - rs * i(t, x[0]) - x[0] / c1
            }),
            col("u_C", move |_, x| x[0] / c1),
        ],
    });
}
