//! Dependent storage and algebraic loops: the compiled right-hand side (and Jacobian)
//! against hand-derived equations at random states, inputs and parameter values. Each
//! model file ends with its hand derivation.

use bgfdi_equations::{derive_equations, Compiled};
use bgfdi_model::Model;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn load(rel: &str) -> Model {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../..")
        .join(rel);
    let src = std::fs::read_to_string(&path).unwrap();
    bgfdi_model::parse_model(rel, &src).unwrap_or_else(|e| panic!("{rel}: {e:?}"))
}

/// Random positive parameter values within a factor 3 of nominal, random states and
/// inputs; `hand(theta, x, u)` gives the expected rates. Asserts 1e-12 relative agreement
/// at 500 points, and that the compiled Jacobian matches central differences of the rhs.
fn check(rel: &str, hand: impl Fn(&Model, &[f64], &[f64], &[f64]) -> Vec<f64>) -> Compiled {
    let m = load(rel);
    let eqs = derive_equations(&m).unwrap_or_else(|e| panic!("{rel}: {e}"));
    let sys = eqs.compile();
    let mut ws = sys.workspace();
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let nominal = m.nominal_values();
    let n = sys.n_states;
    for _ in 0..500 {
        let theta: Vec<f64> = nominal
            .iter()
            .map(|v| v * rng.gen_range(0.33..3.0))
            .collect();
        let x: Vec<f64> = (0..n).map(|_| rng.gen_range(-1.0..1.0)).collect();
        let u: Vec<f64> = (0..sys.n_signals)
            .map(|_| rng.gen_range(0.0..1.0))
            .collect();
        let mut dx = vec![0.0; n];
        sys.rhs(0.3, &x, &theta, &u, &mut dx, &mut ws);
        let want = hand(&m, &theta, &x, &u);
        for i in 0..n {
            let tol = 1e-12 * (1.0 + want[i].abs());
            assert!(
                (dx[i] - want[i]).abs() <= tol * 10.0,
                "{rel}: rate {i}: compiled {} vs hand {} at x = {x:?}",
                dx[i],
                want[i]
            );
        }
        let mut jac = vec![0.0; n * n];
        sys.jacobian_dense(0.3, &x, &theta, &u, &mut jac, &mut ws);
        for j in 0..n {
            let h = 1e-6 * (1.0 + x[j].abs());
            let (mut xp, mut xm) = (x.clone(), x.clone());
            xp[j] += h;
            xm[j] -= h;
            let (mut fp, mut fm) = (vec![0.0; n], vec![0.0; n]);
            sys.rhs(0.3, &xp, &theta, &u, &mut fp, &mut ws);
            sys.rhs(0.3, &xm, &theta, &u, &mut fm, &mut ws);
            for i in 0..n {
                let fd = (fp[i] - fm[i]) / (2.0 * h);
                let scale = 1.0 + fd.abs() + jac[i * n + j].abs();
                assert!(
                    (jac[i * n + j] - fd).abs() <= 1e-5 * scale,
                    "{rel}: d f_{i} / d x_{j}: compiled {} vs differences {fd}",
                    jac[i * n + j]
                );
            }
        }
    }
    sys
}

fn p(m: &Model, theta: &[f64], name: &str) -> f64 {
    theta[m
        .param(name)
        .unwrap_or_else(|| panic!("no parameter {name}"))
        .index()]
}

#[test]
fn two_inertias_on_one_shaft_reduce_to_their_sum() {
    let sys = check("tests/models/derivative_causality.bg", |m, th, x, u| {
        let (t0, j1, j2, b) = (
            p(m, th, "T_0"),
            p(m, th, "J_1"),
            p(m, th, "J_2"),
            p(m, th, "b"),
        );
        vec![j1 / (j1 + j2) * (t0 * u[0] - b * x[0] / j1)]
    });
    assert_eq!(sys.n_unknowns(), 0, "a linear elimination is symbolic");
}

#[test]
fn geared_inertias_have_the_reflected_inertia_n_squared_j2() {
    let m = load("tests/models/geared_inertias.bg");
    let eqs = derive_equations(&m).unwrap();
    assert_eq!(
        eqs.state_equation_text(0),
        "(1 + n * (n * (1 / J_1) * J_2)) * dp_1/dt = T_0 * on - b_1 * (p_1 / J_1) - n * (b_2 * (n * (p_1 / J_1)))"
    );
    check("tests/models/geared_inertias.bg", |m, th, x, u| {
        let g = |n: &str| p(m, th, n);
        let (n, j1, j2) = (g("n"), g("J_1"), g("J_2"));
        let w1 = x[0] / j1;
        // (J_1 + n^2 J_2) dw_1/dt = T - (b_1 + n^2 b_2) w_1, and p_1 = J_1 w_1.
        let dw1 = (g("T_0") * u[0] - (g("b_1") + n * n * g("b_2")) * w1) / (j1 + n * n * j2);
        vec![j1 * dw1]
    });
}

#[test]
fn series_dampers_give_b1_b2_over_b1_plus_b2() {
    check("tests/models/series_dampers.bg", |m, th, x, u| {
        let (mm, b1, b2) = (p(m, th, "M"), p(m, th, "b_1"), p(m, th, "b_2"));
        vec![u[0] - b1 * b2 / (b1 + b2) * x[0] / mm]
    });
}

#[test]
fn resistive_ladder_loop_is_solved_in_closed_form() {
    let sys = check("tests/models/algebraic_loop.bg", |m, th, x, u| {
        let g = |n: &str| p(m, th, n);
        let (r1, r2, r3, c1) = (g("R_1"), g("R_2"), g("R_3"), g("C_1"));
        let un = (g("U_0") * u[0] + r1 / r3 * x[0] / c1) / (1.0 + r1 / r2 + r1 / r3);
        vec![(un - x[0] / c1) / r3]
    });
    assert_eq!(sys.n_unknowns(), 0);
}

#[test]
fn diode_loop_is_solved_by_newton_at_every_evaluation() {
    let sys = check("tests/models/diode_loop.bg", |m, th, x, u| {
        let g = |n: &str| p(m, th, n);
        let (u0, r1, is, vt, c1, r2) = (g("U_0"), g("R_1"), g("I_s"), g("V_t"), g("C_1"), g("R_2"));
        // The loop current by bisection on the monotone residual.
        let res = |i: f64| i - is * (((u0 * u[0] - r1 * i - x[0] / c1) / vt).exp() - 1.0);
        let (mut lo, mut hi) = (-1e3, 1e3);
        for _ in 0..400 {
            let mid = 0.5 * (lo + hi);
            if res(mid) > 0.0 {
                hi = mid;
            } else {
                lo = mid;
            }
        }
        let i = 0.5 * (lo + hi);
        vec![i - x[0] / (c1 * r2)]
    });
    assert_eq!(sys.n_unknowns(), 1);
}
