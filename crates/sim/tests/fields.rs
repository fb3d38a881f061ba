//! Multiport fields (`field C|I|R NAME (ports) : laws`, tests/models/fields/): each model
//! simulated by `bgfdi_sim::simulate` against a hand-written reference right-hand side
//! integrated by RK4 (the harness of the textbook suite: tight run within 1e-6 of each
//! column's scale, default run within 1e-3), plus the C-field against the same system
//! built from one-port springs, and the field's relations in the Diagnostic Bond Graph.

mod common;
mod textbook_support;

use bgfdi_sim::{simulate, SimOptions};
use textbook_support::{check, col, step, x, Case};

/// coupled_springs.bg: a 2-port C-field (springs to ground and a coupling spring) between
/// two masses. omega up to ~17 rad/s, 3 s.
#[test]
fn c_field_coupled_springs_match_the_hand_equations() {
    let (k1, k2, kc, m1, m2, b, f0) = (100.0, 200.0, 50.0, 1.0, 2.0, 0.5, 1.0);
    check(Case {
        path: "tests/models/fields/coupled_springs.bg",
        x0: vec![0.0, 0.0, 0.01, 0.0],
        rhs: Box::new(move |t, x, dx| {
            let (qa, qb) = (x[2], x[3]);
            let ea = k1 * qa + kc * (qa - qb);
            let eb = k2 * qb + kc * (qb - qa);
            dx[0] = f0 * step(0.0, t) - b * x[0] / m1 - ea;
            dx[1] = -eb;
            dx[2] = x[0] / m1;
            dx[3] = x[1] / m2;
        }),
        t_end: 3.0,
        rate: 200.0,
        substeps: 40,
        cols: vec![
            x("m1.p", 0),
            x("m2.p", 1),
            x("springs.q_a", 2),
            x("springs.q_b", 3),
            col("x1", move |_, x| x[0] / m1),
            col("x2", move |_, x| x[1] / m2),
        ],
    });
}

/// The C-field and the same springs as one-port elements give the same trajectories (to
/// the solvers' tolerance: they integrate different state sets).
#[test]
fn c_field_equals_the_one_port_springs() {
    let load = |p: &str| common::load(p);
    let opts = SimOptions {
        t_end: 3.0,
        rate: 100.0,
        rtol: 1e-10,
        atol: 1e-13,
        ..Default::default()
    };
    let a = simulate(&load("tests/models/fields/coupled_springs.bg"), &opts).unwrap();
    let b = simulate(
        &load("tests/models/fields/coupled_springs_oneports.bg"),
        &opts,
    )
    .unwrap();
    for (sa, sb) in [
        ("x1", "x1"),
        ("x2", "x2"),
        ("springs.q_a", "q_1"),
        ("springs.q_b", "q_2"),
    ] {
        let (ca, cb) = (a.column(sa).unwrap(), b.column(sb).unwrap());
        let scale = ca.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        let err = ca
            .iter()
            .zip(cb)
            .fold(0.0f64, |m, (u, v)| m.max((u - v).abs()));
        assert!(err <= 1e-7 * scale, "{sa} vs {sb}: {err:e} of {scale:e}");
    }
}

/// radiation.bg: a 2-port R-field (radiation between two bodies, both port laws reading
/// both temperatures), one body heated. Slow (time constants of minutes): 200 s.
#[test]
fn r_field_radiation_between_two_moving_temperatures() {
    let (c1, c2, s, p) = (500.0, 800.0, 2e-9, 100.0);
    check(Case {
        path: "tests/models/fields/radiation.bg",
        x0: vec![300.0 * c1, 300.0 * c2],
        rhs: Box::new(move |t, x, dx| {
            let (t1, t2) = (x[0] / c1, x[1] / c2);
            let f = s * (t1.powi(4) - t2.powi(4));
            dx[0] = p * step(0.0, t) - f;
            dx[1] = f;
        }),
        t_end: 200.0,
        rate: 5.0,
        substeps: 10,
        cols: vec![
            x("Q_1", 0),
            x("Q_2", 1),
            col("temp1", move |_, x| x[0] / c1),
            col("temp2", move |_, x| x[1] / c2),
        ],
    });
}

/// cylinder_chamber.bg: the chamber as a 2-port C-field of oil volume and piston stroke.
/// A stiff oil column (omega ~ 2,000 rad/s, lightly damped by the leak and friction): 0.2 s.
#[test]
fn c_field_hydraulic_chamber_couples_oil_volume_and_piston_stroke() {
    let (q0, ch, a, m, k, b, gl) = (1e-4, 1e-10, 1e-3, 5.0, 2e5, 2e3, 1e-11);
    check(Case {
        path: "tests/models/fields/cylinder_chamber.bg",
        x0: vec![0.0; 4],
        rhs: Box::new(move |t, x, dx| {
            let pr = (x[0] - a * x[1]) / ch;
            let v = x[2] / m;
            dx[0] = q0 * step(0.0, t) - gl * pr;
            dx[1] = v;
            dx[2] = a * pr - k * x[3] - b * v;
            dx[3] = v;
        }),
        t_end: 0.2,
        rate: 2000.0,
        substeps: 10,
        cols: vec![
            x("chamber.q_h", 0),
            x("chamber.q_m", 1),
            x("p", 2),
            x("x_s", 3),
            col("pressure", move |_, x| (x[0] - a * x[1]) / ch),
            col("velocity", move |_, x| x[2] / m),
        ],
    });
}

/// inertia_field.bg: a 2-port I-field (a mass matrix with a coupling term) on two
/// springs. omega ~ 10-25 rad/s, 2 s.
#[test]
fn i_field_mass_matrix_of_a_rigid_bar() {
    let (m11, m22, m12, k1, k2, b1, f0) = (2.0, 3.0, 0.5, 400.0, 600.0, 4.0, 10.0);
    let det = m11 * m22 - m12 * m12;
    let fa = move |x: &[f64]| (m22 * x[0] - m12 * x[1]) / det;
    let fb = move |x: &[f64]| (m11 * x[1] - m12 * x[0]) / det;
    check(Case {
        path: "tests/models/fields/inertia_field.bg",
        x0: vec![0.0; 4],
        rhs: Box::new(move |t, x, dx| {
            dx[0] = f0 * step(0.0, t) - k1 * x[2] - b1 * fa(x);
            dx[1] = -k2 * x[3];
            dx[2] = fa(x);
            dx[3] = fb(x);
        }),
        t_end: 2.0,
        rate: 500.0,
        substeps: 10,
        cols: vec![
            x("bar.p_a", 0),
            x("bar.p_b", 1),
            x("x_1", 2),
            x("x_2", 3),
            col("v_a", move |_, x| fa(x)),
            col("v_b", move |_, x| fb(x)),
        ],
    });
}
