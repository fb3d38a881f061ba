//! The compiled right-hand sides (and outputs and Jacobians) of three textbook models
//! against hand-written state equations, at random states, times and parameter values.
//!
//! The states are energy variables: the charge `q` of a C (effort `q / C`), the momentum or
//! flux linkage `p` of an I (flow `p / I`). The hand formulas are those derived in the
//! comments at the end of each model file.

mod common;

use bgfdi_equations::{derive_equations, Compiled, Equations};
use bgfdi_model::Model;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const SAMPLES: usize = 1000;
const RTOL: f64 = 1e-12;

/// Named values of one evaluation point, for the hand formulas.
struct Point<'a> {
    model: &'a Model,
    eqs: &'a Equations,
    x: &'a [f64],
    theta: &'a [f64],
    u: &'a [f64],
}

impl Point<'_> {
    fn param(&self, name: &str) -> f64 {
        let i = self
            .model
            .param(name)
            .unwrap_or_else(|| panic!("no parameter `{name}`"));
        self.theta[i.index()]
    }
    fn state(&self, name: &str) -> f64 {
        let i = self
            .eqs
            .states
            .iter()
            .position(|s| s.name == name)
            .unwrap_or_else(|| panic!("no state `{name}`"));
        self.x[i]
    }
    fn signal(&self, name: &str) -> f64 {
        let k = self
            .model
            .signals
            .iter()
            .position(|s| s.name == name)
            .unwrap_or_else(|| panic!("no signal `{name}`"));
        self.u[k]
    }
}

/// A hand-written value with the scale to judge its rounding error by: the sum of the
/// magnitudes of its terms (a difference of large terms may be tiny).
#[derive(Clone, Copy, Debug)]
struct Hand {
    value: f64,
    scale: f64,
}

/// `sum of terms`, with the sum of their magnitudes as the scale.
fn sum(terms: &[f64]) -> Hand {
    Hand {
        value: terms.iter().sum(),
        scale: terms.iter().map(|t| t.abs()).sum(),
    }
}

fn one(v: f64) -> Hand {
    sum(&[v])
}

/// What each model must give, by hand.
struct Expected {
    rates: Vec<(&'static str, Hand)>,
    outputs: Vec<(&'static str, Hand)>,
    /// Non-zero Jacobian entries `(d rate of, with respect to, value)`.
    jacobian: Vec<(&'static str, &'static str, f64)>,
}

fn close(what: &str, got: f64, want: Hand) {
    let tol = RTOL * want.scale.max(want.value.abs());
    assert!(
        (got - want.value).abs() <= tol,
        "{what}: compiled {got:e}, by hand {:e} (difference {:e}, tolerance {tol:e})",
        want.value,
        (got - want.value).abs()
    );
}

fn load(path: &str) -> (Model, Equations, Compiled) {
    let src = std::fs::read_to_string(common::root().join(path)).expect("read the model");
    let model = bgfdi_model::parse_model(path, &src).unwrap_or_else(|d| panic!("{path}: {d:?}"));
    let eqs = derive_equations(&model).unwrap_or_else(|e| panic!("{path}: {e}"));
    let sys = eqs.compile();
    (model, eqs, sys)
}

/// Compare at `SAMPLES` random points: states uniform in `±ranges[i]`, time in [-1, 2] s
/// (before and after every step), parameters nominal for the first half of the samples and
/// scaled by random factors in [0.5, 2] for the second.
fn compare(path: &str, seed: u64, state_ranges: &[(&str, f64)], hand: impl Fn(&Point) -> Expected) {
    let (model, eqs, sys) = load(path);
    let n = eqs.states.len();
    assert_eq!(n, state_ranges.len(), "{path}: number of states");
    let range_of = |name: &str| {
        state_ranges
            .iter()
            .find(|(s, _)| *s == name)
            .unwrap_or_else(|| panic!("{path}: unexpected state `{name}`"))
            .1
    };
    let ranges: Vec<f64> = eqs.states.iter().map(|s| range_of(&s.name)).collect();
    let nominal = model.nominal_values();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut ws = sys.workspace();
    let mut dx = vec![0.0; n];
    let mut y = vec![0.0; sys.n_outputs];
    let mut jac = vec![0.0; n * n];
    for sample in 0..SAMPLES {
        let t: f64 = rng.gen_range(-1.0..2.0);
        let x: Vec<f64> = ranges.iter().map(|r| rng.gen_range(-r..*r)).collect();
        let theta: Vec<f64> = if sample < SAMPLES / 2 {
            nominal.clone()
        } else {
            nominal
                .iter()
                .map(|v| v * rng.gen_range(0.5..2.0))
                .collect()
        };
        let u: Vec<f64> = model.signals.iter().map(|s| s.kind.value(t)).collect();
        sys.rhs(t, &x, &theta, &u, &mut dx, &mut ws);
        sys.outputs(t, &x, &theta, &u, &mut y, &mut ws);
        sys.jacobian_dense(t, &x, &theta, &u, &mut jac, &mut ws);
        let p = Point {
            model: &model,
            eqs: &eqs,
            x: &x,
            theta: &theta,
            u: &u,
        };
        let want = hand(&p);
        let at = format!("{path}, sample {sample}, t = {t}, x = {x:?}, theta = {theta:?}");

        assert_eq!(want.rates.len(), n, "{path}: hand rates");
        for (name, h) in &want.rates {
            let i = eqs.states.iter().position(|s| s.name == *name).unwrap();
            close(&format!("d{name}/dt at {at}"), dx[i], *h);
        }
        assert_eq!(want.outputs.len(), sys.n_outputs, "{path}: hand outputs");
        for (name, h) in &want.outputs {
            let k = eqs.outputs.iter().position(|o| o.name == *name).unwrap();
            close(&format!("output {name} at {at}"), y[k], *h);
        }
        let mut hand_jac = vec![0.0; n * n];
        for (row, col, v) in &want.jacobian {
            let i = eqs.states.iter().position(|s| s.name == *row).unwrap();
            let j = eqs.states.iter().position(|s| s.name == *col).unwrap();
            hand_jac[i * n + j] = *v;
        }
        for i in 0..n {
            for j in 0..n {
                let what = format!(
                    "d(d{}/dt)/d{} at {at}",
                    eqs.states[i].name, eqs.states[j].name
                );
                close(&what, jac[i * n + j], one(hand_jac[i * n + j]));
            }
        }
    }
}

#[test]
fn rc_matches_hand_derivation() {
    // dq_C/dt = (U_0 on - q_C / C_1) / R_1; i = dq_C/dt; u_C = q_C / C_1.
    compare("tests/models/rc.bg", 1, &[("q_C", 2e-5)], |p| {
        let (u0, r1, c1) = (p.param("U_0"), p.param("R_1"), p.param("C_1"));
        let on = p.signal("on");
        let q = p.state("q_C");
        let i = sum(&[u0 * on / r1, -(q / c1) / r1]);
        Expected {
            rates: vec![("q_C", i)],
            outputs: vec![("i", i), ("u_C", one(q / c1))],
            jacobian: vec![("q_C", "q_C", -1.0 / (c1 * r1))],
        }
    });
}

#[test]
fn mass_spring_damper_matches_hand_derivation() {
    // dp_m/dt = F_0 on - b p_m / m - k x_s; dx_s/dt = p_m / m; v = p_m / m; F_s = k x_s.
    compare(
        "tests/models/mass_spring_damper.bg",
        2,
        &[("p_m", 5.0), ("x_s", 0.3)],
        |p| {
            let (m, k, b, f0) = (p.param("m"), p.param("k"), p.param("b"), p.param("F_0"));
            let on = p.signal("on");
            let (pm, xs) = (p.state("p_m"), p.state("x_s"));
            let v = pm / m;
            Expected {
                rates: vec![("p_m", sum(&[f0 * on, -b * v, -k * xs])), ("x_s", one(v))],
                outputs: vec![("v", one(v)), ("F_s", one(k * xs))],
                jacobian: vec![
                    ("p_m", "p_m", -b / m),
                    ("p_m", "x_s", -k),
                    ("x_s", "p_m", 1.0 / m),
                ],
            }
        },
    );
}

#[test]
fn dc_motor_matches_hand_derivation() {
    // dlambda_a/dt = U_a on - R_a i - K omega; dh/dt = K i - b omega - T_L load;
    // i = lambda_a / L_a; omega = h / J.
    compare(
        "tests/models/dc_motor.bg",
        3,
        &[("lambda_a", 0.1), ("h", 0.05)],
        |p| {
            let (ua, ra, la) = (p.param("U_a"), p.param("R_a"), p.param("L_a"));
            let (k, j, b, tl) = (p.param("K"), p.param("J"), p.param("b"), p.param("T_L"));
            let (on, load) = (p.signal("on"), p.signal("load"));
            let (lambda, h) = (p.state("lambda_a"), p.state("h"));
            let (i, omega) = (lambda / la, h / j);
            Expected {
                rates: vec![
                    ("lambda_a", sum(&[ua * on, -ra * i, -k * omega])),
                    ("h", sum(&[k * i, -b * omega, -tl * load])),
                ],
                outputs: vec![("i", one(i)), ("omega", one(omega))],
                jacobian: vec![
                    ("lambda_a", "lambda_a", -ra / la),
                    ("lambda_a", "h", -k / j),
                    ("h", "lambda_a", k / la),
                    ("h", "h", -b / j),
                ],
            }
        },
    );
}

/// The time inputs are really exercised: the step signals switch inside the sampled span.
#[test]
fn dc_motor_load_torque_switches_at_half_a_second() {
    let (model, _, _) = load("tests/models/dc_motor.bg");
    let load = model.signals.iter().find(|s| s.name == "load").unwrap();
    assert_eq!(load.kind.value(0.49), 0.0);
    assert_eq!(load.kind.value(0.5), 1.0);
}
