//! `init` expressions of storage elements: any expression of parameters, lets, `pi` and
//! numbers, evaluated once at the nominal parameter values into `Element::initial`, the
//! expression kept in `Element::initial_expr`; signals, time, sensors, states and local
//! variables are refused with located messages naming the element.

use bgfdi_model::{parse_model, Diagnostics, Model, Problem, Severity};

fn ok(src: &str) -> Model {
    parse_model("init.bg", src).unwrap_or_else(|d| panic!("{}", d.render_plain()))
}

fn errors(src: &str) -> Diagnostics {
    match parse_model("init.bg", src) {
        Ok(_) => panic!("expected errors for:\n{src}"),
        Err(d) => d,
    }
}

/// The only error of a refused file.
fn only_error(src: &str) -> Problem {
    let d = errors(src);
    let errs: Vec<&Problem> = d
        .problems
        .iter()
        .filter(|p| p.severity == Severity::Error)
        .collect();
    assert_eq!(errs.len(), 1, "{}", d.render_plain());
    errs[0].clone()
}

/// The text under a problem's primary span.
fn under<'s>(src: &'s str, p: &Problem) -> &'s str {
    &src[p.span.clone()]
}

const RC: &str = "
param C_1 = 1e-5 [F]
param U_0 = 1 [V]
param R_1 = 1e3
param M = 2
let n = U_0 / (2 * pi)
Se U = U_0
R r = R_1
C c = C_1 state q_C init 2 * C_1 * U_0
I m = M state p_m init n * M + pi
1 j
U -> j
j -> r, c, m
";

#[test]
fn init_of_parameters_lets_and_pi_is_evaluated_and_kept() {
    let m = ok(RC);
    let c = &m.elements[m.element("c").unwrap()];
    assert_eq!(c.initial, 2.0 * 1e-5 * 1.0);
    let e = c.initial_expr.expect("an init was written");
    assert_eq!(m.display_expr(e, None), "2 * C_1 * U_0");
    let i = &m.elements[m.element("m").unwrap()];
    let want = 1.0 / (2.0 * std::f64::consts::PI) * 2.0 + std::f64::consts::PI;
    assert!((i.initial - want).abs() < 1e-15, "{} vs {want}", i.initial);
    assert_eq!(m.display_expr(i.initial_expr.unwrap(), None), "n * M + pi");
    // No warning: a parameter used only in an init is used.
    assert!(
        m.warnings.problems.is_empty(),
        "{}",
        m.warnings.render_plain()
    );
}

#[test]
fn plain_number_and_missing_init() {
    let m = ok("param C_1 = 1\nSf s = 1\nC a = C_1 init 0.25\nC b = C_1\n0 j\ns -> j\nj -> a, b\n");
    let a = &m.elements[m.element("a").unwrap()];
    assert_eq!(a.initial, 0.25);
    assert_eq!(m.pool.as_num(a.initial_expr.unwrap()), Some(0.25));
    let b = &m.elements[m.element("b").unwrap()];
    assert_eq!((b.initial, b.initial_expr), (0.0, None));
}

#[test]
fn init_only_param_is_not_reported_unused() {
    let m = ok("param C_1 = 1\nparam q0 = 3\nSf s = 1\nC a = C_1 init q0\n0 j\ns -> j\nj -> a\n");
    assert!(
        m.warnings.problems.is_empty(),
        "{}",
        m.warnings.render_plain()
    );
    assert_eq!(m.elements[m.element("a").unwrap()].initial, 3.0);
}

#[test]
fn init_inside_a_submodel_reads_its_arguments() {
    let src = "
param k_1 = 4
param x_0 = 0.5
submodel Spring(k, x) {
  C s : e = k * q  init x / k
  0 n
  n -> s
  port a = n
}
Sf v = 1
use left = Spring(k = k_1, x = 2 * x_0)
v -> left.a
";
    let m = ok(src);
    let s = &m.elements[m.element("left.s").unwrap()];
    assert_eq!(s.initial, 2.0 * 0.5 / 4.0);
    assert_eq!(
        m.display_expr(s.initial_expr.unwrap(), None),
        "2 * x_0 / k_1"
    );
}

#[test]
fn init_refuses_signals_time_sensors_states_and_locals() {
    let base = "param C_1 = 1\nsignal on = step(0)\nSf s = on\nC a = C_1 INIT\nC b = C_1 state x\n0 j\ns -> j\nj -> a, b\nDe u on j\n";
    let cases = [
        (
            "init 2 * on",
            "on",
            "bgfdi::time-varying",
            "cannot use the signal `on`",
        ),
        (
            "init t",
            "t",
            "bgfdi::time-varying",
            "cannot depend on time",
        ),
        (
            "init u",
            "u",
            "bgfdi::sensor-in-law",
            "cannot read the sensor `u`",
        ),
        (
            "init x",
            "x",
            "bgfdi::graph-read",
            "cannot read the state `x`",
        ),
        ("init q", "q", "bgfdi::unknown-name", "unknown name `q`"),
        (
            "init effort(j)",
            "effort(j)",
            "bgfdi::graph-read",
            "cannot read `effort(j)`",
        ),
    ];
    for (init, culprit, code, msg) in cases {
        let src = base.replace("INIT", init);
        let p = only_error(&src);
        assert_eq!(p.code, code, "{init}: {p:?}");
        assert!(p.message.contains(msg), "{init}: {}", p.message);
        assert!(
            p.message.to_lowercase().contains("initial value of `a`"),
            "{init}: {}",
            p.message
        );
        assert_eq!(under(&src, &p), culprit, "{init}");
    }
}

#[test]
fn non_finite_init_is_a_located_error_naming_the_element() {
    let src = "param C_1 = 1\nSf s = 1\nC a = C_1 init 3 / (C_1 - 1) * C_1\n0 j\ns -> j\nj -> a\n";
    let p = only_error(src);
    assert_eq!(p.code, "bgfdi::bad-value");
    assert_eq!(p.message, "initial value of `a` is infinite");
    assert_eq!(under(src, &p), "3 / (C_1 - 1) * C_1");
    // Through a let that is not finite, the let is the error (once, at the let).
    let src = "param C_1 = 1\nlet z = 2 / (C_1 - 1) * C_1\nSf s = 1\nC a = C_1 init 3 * z\n0 j\ns -> j\nj -> a\n";
    let p = only_error(src);
    assert_eq!(
        p.message,
        "let `z` is infinite at the nominal parameter values"
    );
    assert_eq!(under(src, &p), "2 / (C_1 - 1) * C_1");
    let src = "param C_1 = 1\nSf s = 1\nC a = C_1 init sqrt(0 - C_1)\n0 j\ns -> j\nj -> a\n";
    let p = only_error(src);
    assert_eq!(p.message, "initial value of `a` is NaN");
}

#[test]
fn init_through_a_time_varying_submodel_argument_is_refused() {
    let src = "
param k_1 = 4
signal on = step(0)
submodel Spring(k, x) {
  C s : e = k * q  init x
  0 n
  n -> s
  port a = n
}
Sf v = 1
use left = Spring(k = k_1, x = 2 * on)
v -> left.a
";
    let p = only_error(src);
    assert_eq!(p.code, "bgfdi::time-varying");
    assert_eq!(
        p.message,
        "The initial value of `left.s` uses the signal `on` through a submodel argument"
    );
    assert_eq!(under(src, &p), "x");
}

#[test]
fn a_bad_parameter_is_reported_once_not_again_by_the_init() {
    let src = "param C_1 = 1 / 0\nSf s = 1\nC a = C_1 init 2 * C_1\n0 j\ns -> j\nj -> a\n";
    let d = errors(src);
    let msgs: Vec<&str> = d.problems.iter().map(|p| p.message.as_str()).collect();
    assert!(
        !msgs.iter().any(|m| m.contains("initial value")),
        "{msgs:?}"
    );
}

#[test]
fn constant_only_help_no_longer_suggests_a_let_where_lets_are_refused() {
    // A fault value must be a number: a `let` would be refused there too, so the help does
    // not suggest one (it still does for parameter values, where a let is the answer).
    let src = "param R_1 = 1\nparam k = 2\nSe U = 1\nR r = R_1\n1 j\nU -> j\nj -> r\nfault f at 1 { R_1 *= k }\n";
    let p = only_error(src);
    assert_eq!(p.code, "bgfdi::not-constant");
    let help = p.help.unwrap();
    assert!(!help.contains("let"), "{help}");
    let src = "param R_1 = 1\nparam R_2 = 2 * R_1\nSe U = 1\nR r = R_2\n1 j\nU -> j\nj -> r\n";
    let p = only_error(src);
    assert!(p.help.unwrap().contains("let NAME = EXPR"));
}
