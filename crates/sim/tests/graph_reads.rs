//! Simulations of models whose modulated elements read the graph's own variables, and of
//! `init` expressions: a velocity-feedback MSe (`e = -c flow(v)`) against the same model
//! written with an R damper, and a crank whose MTF modulus `r_c cos(theta)` reads the
//! state of an angle integrated from the shaft speed, against a fixed-step RK4 of the
//! hand-written equations.

use bgfdi_model::Model;
use bgfdi_sim::{simulate, SimOptions, SimResult};

fn parse(src: &str) -> Model {
    bgfdi_model::parse_model("test.bg", src).unwrap_or_else(|d| panic!("{}", d.render_plain()))
}

fn run(m: &Model, opts: &SimOptions) -> SimResult {
    simulate(m, opts).unwrap_or_else(|e| panic!("simulation failed: {e}"))
}

/// A mass on a spring, pushed by a force step at 0.5 s, started from a deflection and a
/// speed given by `init` expressions; the damper is `DAMPER`.
fn msd(damper: &str) -> String {
    format!(
        "
param M = 2
param K = 50
param c = 6
param F_0 = 3
param v_0 = 0.4
let x_s = F_0 / K
signal on = step(0.5)
Se F = F_0 * on
1 v
I mass = M state p init M * v_0
C spring = 1 / K state x init 2 * x_s
{damper}
F -> v
v -> mass, spring
Df speed on v
"
    )
}

#[test]
fn velocity_feedback_mse_simulates_as_the_damper() {
    let with_r = parse(&msd("R d = c\nv -> d"));
    let with_mse = parse(&msd("MSe d : e = -c * flow(v)\nd -> v"));
    let opts = SimOptions {
        t_end: 5.0,
        rate: 200.0,
        rtol: 1e-10,
        atol: 1e-12,
        ..Default::default()
    };
    let a = run(&with_r, &opts);
    let b = run(&with_mse, &opts);
    assert_eq!(a.state_names, ["p", "x"]);
    assert_eq!(b.state_names, a.state_names);
    // The init expressions at the nominal values: p(0) = M v_0, x(0) = 2 F_0 / K.
    assert_eq!(a.states[0][0], 2.0 * 0.4);
    assert_eq!(a.states[1][0], 2.0 * 3.0 / 50.0);
    assert_eq!(b.states[0][0], a.states[0][0]);
    assert_eq!(b.states[1][0], a.states[1][0]);
    assert_eq!(a.sensors[0][0], 0.4);
    let mut worst = 0.0f64;
    for (ca, cb) in a
        .states
        .iter()
        .chain(&a.sensors)
        .zip(b.states.iter().chain(&b.sensors))
    {
        assert_eq!(ca.len(), cb.len());
        for (x, y) in ca.iter().zip(cb) {
            worst = worst.max((x - y).abs());
        }
    }
    eprintln!("velocity feedback MSe vs R damper: largest difference {worst:e}");
    assert!(worst <= 1e-9, "largest difference {worst:e}");
    // The run is not trivial: the speed changes sign and the mass settles towards F_0 / K.
    let v = &a.sensors[0];
    assert!(v.iter().any(|s| *s < -0.1), "{v:?}");
    let x_end = *a.states[1].last().unwrap();
    assert!((x_end - 3.0 / 50.0).abs() < 0.02, "{x_end}");
}

const CRANK: &str = "
param J = 0.5
param b = 0.3
param T_0 = 2
param r_c = 0.1
param C_s = 0.05
param R_d = 4
param theta_0 = 0.2
Se T = T_0
1 shaft
I fly = J state p_w
R fric = b
MTF crank = r_c * cos(theta)
1 slider
C spring = C_s state x
R damper = R_d
MSf w : f = flow(shaft)
0 ang
C angle = 1 state theta init theta_0 * pi
T -> shaft
shaft -> fly, fric, crank
crank -> slider
slider -> spring, damper
w -> ang
ang -> angle
Df omega on shaft
";

fn crank_rates(x: &[f64; 3]) -> [f64; 3] {
    let (j, b, t0, rc, cs, rd) = (0.5, 0.3, 2.0, 0.1, 0.05, 4.0);
    let m = rc * f64::cos(x[2]);
    let w = x[0] / j;
    [t0 - b * w - m * (x[1] / cs + rd * m * w), m * w, w]
}

#[test]
fn crank_with_a_state_modulated_transformer_matches_rk4() {
    let m = parse(CRANK);
    // The solver's global error against RK4 (scaled) was measured at 2.1e-5 with rtol 1e-8,
    // 7.5e-7 at 1e-10 and 2.4e-8 at 1e-12 (atol rtol / 100): the test runs at 1e-12.
    let r = run(
        &m,
        &SimOptions {
            t_end: 4.0,
            rate: 50.0,
            rtol: 1e-12,
            atol: 1e-14,
            ..Default::default()
        },
    );
    assert_eq!(r.state_names, ["p_w", "x", "theta"]);
    let theta0 = 0.2 * std::f64::consts::PI;
    assert_eq!(r.states[2][0], theta0);
    // Fixed-step RK4 of the hand-written equations, h = 1e-4, sampled every 0.02 s; errors
    // scaled by 1 (p_w, theta) and 0.01 (x).
    let mut x = [0.0, 0.0, theta0];
    let h = 1e-4;
    let per_sample = 200;
    let add =
        |x: &[f64; 3], k: &[f64; 3], s: f64| [x[0] + s * k[0], x[1] + s * k[1], x[2] + s * k[2]];
    let mut worst = 0.0f64;
    for i in 0..r.t.len() {
        for (k, col) in r.states.iter().enumerate() {
            let scale = [1.0, 0.01, 1.0][k];
            let e = (col[i] - x[k]).abs() / scale;
            worst = worst.max(e);
        }
        for _ in 0..per_sample {
            let k1 = crank_rates(&x);
            let k2 = crank_rates(&add(&x, &k1, h / 2.0));
            let k3 = crank_rates(&add(&x, &k2, h / 2.0));
            let k4 = crank_rates(&add(&x, &k3, h));
            for d in 0..3 {
                x[d] += h / 6.0 * (k1[d] + 2.0 * k2[d] + 2.0 * k3[d] + k4[d]);
            }
        }
    }
    assert!(worst < 1e-7, "largest scaled difference to RK4 {worst:e}");
    // The crank turned through more than a revolution, so the modulus changed sign.
    let turned = r.states[2].last().unwrap() - theta0;
    assert!(turned > 2.0 * std::f64::consts::PI, "{turned}");
}
