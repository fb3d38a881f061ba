//! Modulation by the graph's own variables (a modulus reading a state, modulated sources
//! reading `flow(j)` / `effort(j)`), and `init` expressions in the printed equations: the
//! derived text, the compiled right-hand side against hand-written formulas at random
//! points, the Jacobian through a modulus against central differences, and the causal
//! links these reads add.

use bgfdi_equations::{derive_equations, Equations};
use bgfdi_model::Model;
use bgfdi_structure::{assign_causality, CausalGraph, CausalityOptions, Var};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn parse(src: &str) -> Model {
    bgfdi_model::parse_model("test.bg", src).unwrap_or_else(|d| panic!("{}", d.render_plain()))
}

fn derive(m: &Model) -> Equations {
    derive_equations(m).unwrap_or_else(|e| panic!("{e}"))
}

/// A crank: a torque drives a flywheel (`fly`, inertia J, friction b); the crank `MTF` of
/// modulus `r_c cos(theta)` turns its speed into the slider's, loaded by a spring and a
/// damper. The crank angle `theta` is the state of a C on a 0-junction fed by an MSf that
/// reads the flywheel's speed `flow(shaft)`: an angle integrated from a speed.
const CRANK: &str = "
model crank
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

/// The crank's rates by hand: m = r_c cos(theta), omega = p_w / J,
/// dp_w/dt = T_0 - b omega - m (x / C_s + R_d m omega), dx/dt = m omega, dtheta/dt = omega.
fn crank_rates(p: &[f64], x: &[f64]) -> [f64; 3] {
    let [j, b, t0, rc, cs, rd] = [p[0], p[1], p[2], p[3], p[4], p[5]];
    let (pw, xs, th) = (x[0], x[1], x[2]);
    let m = rc * th.cos();
    let w = pw / j;
    [t0 - b * w - m * (xs / cs + rd * m * w), m * w, w]
}

#[test]
fn crank_modulus_reads_a_state_text_and_rhs() {
    let m = parse(CRANK);
    let e = derive(&m);
    let names: Vec<&str> = e.states.iter().map(|s| s.name.as_str()).collect();
    assert_eq!(names, ["p_w", "x", "theta"]);
    assert_eq!(
        e.state_equation_text(0),
        "dp_w/dt = T_0 - b * (p_w / J) - r_c * cos(theta) * (x / C_s + R_d * (r_c * cos(theta) * (p_w / J)))"
    );
    assert_eq!(
        e.state_equation_text(1),
        "dx/dt = r_c * cos(theta) * (p_w / J)"
    );
    assert_eq!(e.state_equation_text(2), "dtheta/dt = p_w / J");
    assert_eq!(e.output_equation_text(0), "omega = p_w / J");

    let c = e.compile();
    let mut ws = c.workspace();
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let mut worst = 0.0f64;
    for _ in 0..500 {
        // Parameters in model order: J, b, T_0, r_c, C_s, R_d, theta_0.
        let p: Vec<f64> = (0..7).map(|_| rng.gen_range(0.05..3.0)).collect();
        let x: Vec<f64> = vec![
            rng.gen_range(-5.0..5.0),
            rng.gen_range(-1.0..1.0),
            rng.gen_range(-10.0..10.0),
        ];
        let mut dx = [0.0; 3];
        c.rhs(rng.gen_range(0.0..10.0), &x, &p, &[], &mut dx, &mut ws);
        let want = crank_rates(&p, &x);
        for i in 0..3 {
            let err = (dx[i] - want[i]).abs() / want[i].abs().max(1.0);
            worst = worst.max(err);
        }
    }
    assert!(worst < 1e-13, "worst relative error {worst:e}");
}

#[test]
fn crank_jacobian_through_the_modulus() {
    let m = parse(CRANK);
    let e = derive(&m);
    let c = e.compile();
    // d(dx/dt)/dtheta = -r_c sin(theta) omega is structurally present.
    assert!(c.jac_pattern.contains(&(1, 2)), "{:?}", c.jac_pattern);
    let mut ws = c.workspace();
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    for _ in 0..100 {
        let p: Vec<f64> = (0..7).map(|_| rng.gen_range(0.05..3.0)).collect();
        let x: Vec<f64> = vec![
            rng.gen_range(-5.0..5.0),
            rng.gen_range(-1.0..1.0),
            rng.gen_range(-10.0..10.0),
        ];
        let mut jac = vec![0.0; 9];
        c.jacobian_dense(0.0, &x, &p, &[], &mut jac, &mut ws);
        // Exact partials of the hand-written rates.
        let [j, b, _, rc, cs, rd] = [p[0], p[1], p[2], p[3], p[4], p[5]];
        let (pw, xs, th) = (x[0], x[1], x[2]);
        let (mm, dm) = (rc * th.cos(), -rc * th.sin());
        let w = pw / j;
        let want = [
            -b / j - mm * rd * mm / j,
            -mm / cs,
            -dm * (xs / cs + rd * mm * w) - mm * rd * dm * w,
            mm / j,
            0.0,
            dm * w,
            1.0 / j,
            0.0,
            0.0,
        ];
        for k in 0..9 {
            let err = (jac[k] - want[k]).abs() / want[k].abs().max(1.0);
            assert!(err < 1e-12, "entry {k}: {} vs {}", jac[k], want[k]);
        }
    }
}

#[test]
fn graph_reads_are_links_of_the_causal_graph() {
    let m = parse(CRANK);
    let c = assign_causality(&m, &CausalityOptions::default());
    let g = CausalGraph::new(&m, &c);
    let angle = m.element("angle").unwrap();
    let fly = m.element("fly").unwrap();
    let spring = m.element("spring").unwrap();
    // The angle modulates the crank: it reaches the flywheel's and the spring's rates.
    assert!(g.reaches(Var::State(angle), Var::Rate(fly)));
    assert!(g.reaches(Var::State(angle), Var::Rate(spring)));
    // The flywheel's speed feeds the angle through `flow(shaft)`.
    assert!(g.reaches(Var::State(fly), Var::Rate(angle)));
    // And nothing reaches the angle's rate but the flywheel (and its parameter J).
    let anc = g.ancestors(&[Var::Rate(angle)]);
    assert!(!anc.contains(&Var::State(spring)));
    let crank = m.element("crank").unwrap();
    let rel = g
        .relations
        .iter()
        .find(|r| r.element == Some(crank))
        .unwrap();
    assert!(rel.inputs.contains(&Var::State(angle)), "{:?}", rel.inputs);
}

/// A mass on a spring pushed by a force, damped by `DAMPER`.
fn msd(damper: &str) -> String {
    format!(
        "
param M = 2
param K = 50
param c = 0.7
param F_0 = 3
Se F = F_0
1 v
I mass = M state p
C spring = 1 / K state x
{damper}
F -> v
v -> mass, spring
Df speed on v
"
    )
}

#[test]
fn velocity_feedback_mse_equals_a_damper() {
    let with_r = parse(&msd("R d = c\nv -> d"));
    let with_mse = parse(&msd("MSe d : e = -c * flow(v)\nd -> v"));
    // Reading the mass's own bond is the same flow (the bond points into the mass).
    let with_mse_bond = parse(&msd("MSe d : e = -c * flow(mass)\nd -> v"));
    // The bond turned round: the source's effort opposes the junction's balance.
    let with_mse_out = parse(&msd("MSe d : e = c * flow(v)\nv -> d"));
    let e_r = derive(&with_r);
    assert_eq!(
        e_r.state_equation_text(0),
        "dp/dt = F_0 - c * (p / M) - x * K"
    );
    // The same text: the feedback source is the damper.
    let e_s = derive(&with_mse);
    assert_eq!(
        e_s.state_equation_text(0),
        "dp/dt = F_0 - c * (p / M) - x * K"
    );
    let systems = [
        e_r.compile(),
        e_s.compile(),
        derive(&with_mse_bond).compile(),
        derive(&with_mse_out).compile(),
    ];
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    for _ in 0..200 {
        let p: Vec<f64> = (0..4).map(|_| rng.gen_range(0.1..5.0)).collect();
        let x = [rng.gen_range(-3.0..3.0), rng.gen_range(-1.0..1.0)];
        let (m, k, c, f0) = (p[0], p[1], p[2], p[3]);
        let want = [f0 - k * x[1] - c * x[0] / m, x[0] / m];
        for sys in &systems {
            let mut ws = sys.workspace();
            let mut dx = [0.0; 2];
            sys.rhs(0.0, &x, &p, &[], &mut dx, &mut ws);
            for i in 0..2 {
                assert!(
                    (dx[i] - want[i]).abs() <= 1e-13 * want[i].abs().max(1.0),
                    "{dx:?} vs {want:?}"
                );
            }
        }
    }
}

#[test]
fn msf_reading_effort_of_a_zero_junction_equals_a_leak_resistor() {
    let tank = |leak: &str| {
        format!(
            "
param R_1 = 2
param R_l = 5
param C_1 = 0.1
param U_0 = 1
Se U = U_0
1 loop
R r1 = R_1
0 n
C c1 = C_1 state q
{leak}
U -> loop
loop -> r1, n
n -> c1
"
        )
    };
    let with_r = derive(&parse(&tank("R leak = R_l\nn -> leak")));
    let with_msf = derive(&parse(&tank("MSf leak : f = effort(n) / R_l\nn -> leak")));
    // Reading the capacitor's bond instead of the junction: the same effort.
    let with_msf_c = derive(&parse(&tank("MSf leak : f = -effort(c1) / R_l\nleak -> n")));
    assert_eq!(
        with_msf.state_equation_text(0),
        "dq/dt = (U_0 - q / C_1) / R_1 - q / C_1 / R_l"
    );
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    for _ in 0..200 {
        let p: Vec<f64> = (0..4).map(|_| rng.gen_range(0.1..5.0)).collect();
        let x = [rng.gen_range(-3.0..3.0)];
        let (r1, rl, c1, u0) = (p[0], p[1], p[2], p[3]);
        let e = x[0] / c1;
        let want = (u0 - e) / r1 - e / rl;
        for eqs in [&with_r, &with_msf, &with_msf_c] {
            let sys = eqs.compile();
            let mut ws = sys.workspace();
            let mut dx = [0.0];
            sys.rhs(0.0, &x, &p, &[], &mut dx, &mut ws);
            assert!((dx[0] - want).abs() <= 1e-13 * want.abs().max(1.0));
        }
    }
}

#[test]
fn a_source_reading_its_own_imposed_variable_is_an_algebraic_loop() {
    // The MSe imposes the effort of its bond and reads it back: a zero-order causal loop,
    // `e = 1 - e / 2`. Either it is refused as an algebraic loop, located, or (where
    // bgfdi solves such loops) it is solved: `e = 2/3`.
    let m = parse(&msd("MSe d : e = 1 - 0.5 * effort(d)\nd -> v"));
    let c = assign_causality(&m, &CausalityOptions::default());
    let d = m.element("d").unwrap();
    assert!(
        c.report
            .algebraic_loops
            .iter()
            .any(|l| l.elements.contains(&d)),
        "{:?}",
        c.report.algebraic_loops
    );
    match derive_equations(&m) {
        Err(err) => assert!(
            err.problems
                .iter()
                .any(|p| p.code == "bgfdi::algebraic-loop"),
            "{err}"
        ),
        Ok(e) => {
            let sys = e.compile();
            let mut ws = sys.workspace();
            let p = [2.0, 50.0, 0.7, 3.0];
            let x = [0.4, 0.1];
            let mut dx = [0.0; 2];
            sys.rhs(0.0, &x, &p, &[], &mut dx, &mut ws);
            let want = 3.0 + 2.0 / 3.0 - 50.0 * 0.1;
            assert!((dx[0] - want).abs() < 1e-12, "{} vs {want}", dx[0]);
        }
    }
}

#[test]
fn initial_values_section_lists_init_expressions() {
    let m = parse(
        "
param C_1 = 1e-5
param U_0 = 1
param R_1 = 1e3
param M = 2
Se U = U_0
R r = R_1
C c = C_1 state q_C init 2 * C_1 * U_0
I l = M state p_l init 0.5
1 j
U -> j
j -> r, c, l
",
    );
    let e = derive(&m);
    assert_eq!(e.states[0].initial, 2e-5);
    assert!(e.states[0].initial_expr.is_some());
    assert!(e.states[1].initial_expr.is_some());
    let text = e.to_text();
    // The plain number is not repeated; the expression is shown with its value.
    assert!(
        text.ends_with("\ninitial values (1)\n  q_C(0) = 2 * C_1 * U_0 = 2e-5\n"),
        "{text}"
    );
    // The crank: an init of a parameter and pi, in shortest round-trip form.
    let text = derive(&parse(CRANK)).to_text();
    let want = format!(
        "\ninitial values (1)\n  theta(0) = theta_0 * pi = {}\n",
        0.2 * std::f64::consts::PI
    );
    assert!(text.ends_with(&want), "{text}");
    // No init expression: no section.
    let text = derive(&parse(&msd("R d = c\nv -> d"))).to_text();
    assert!(!text.contains("initial values"), "{text}");
}

#[test]
fn a_state_read_of_dependent_storage_is_its_computed_state() {
    // Two inertias on one 1-junction: `b` is dependent storage (derivative causality), its
    // momentum p_b = K p_a / J computed from the independent state; an MSe reads it.
    let m = parse(
        "
param J = 1
param K = 2
Se T = 1
1 s
I a = J state p_a
I b = K state p_b
MSe d : e = -0.1 * p_b
T -> s
s -> a, b
d -> s
",
    );
    let e = derive(&m);
    assert_eq!(e.states.len(), 1);
    let text = e.to_text();
    assert!(!text.contains("NaN"), "{text}");
    assert!(text.contains("-0.1 * (p_a / J * K)"), "{text}");
}

#[test]
fn the_documented_crank_prints_the_documented_equations() {
    let md = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../docs/model-format.md"
    ))
    .unwrap();
    let start = md.find("Se T = T_0\n1 shaft").expect("the crank example");
    let block = &md[start..start + md[start..].find("```").unwrap()];
    let params =
        "param T_0 = 1\nparam J = 2\nparam r_c = 0.1\nparam C_s = 0.5\nparam theta_0 = 0.3\n";
    let e = derive(&parse(&format!("{params}{block}")));
    let text = e.to_text();
    for line in [
        "dx/dt = r_c * cos(theta) * (p_w / J)",
        "dtheta/dt = p_w / J",
    ] {
        assert!(md.contains(&format!("`{line}`")), "{line}");
        assert!(text.contains(line), "{text}");
    }
}
