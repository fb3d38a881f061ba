//! Regression tests of the equations layer for defects a hostile test of the `bgfdi`
//! binary found, each named after its bug: the printer expanding the shared DAG into an
//! exponential tree, and a zero resistance in conductance causality passing `check`.

use bgfdi_equations::{causality_problems, derive_equations};
use bgfdi_model::{line_col, parse_model, Model, Severity};
use bgfdi_structure::{assign_causality, CausalityOptions};

fn model(src: &str) -> Model {
    parse_model("m.bg", src).unwrap_or_else(|d| panic!("{}", d.render_plain()))
}

/// A feed-forward chain: stage `k` is an MSe driven by `y_{k-1}^2 + y_{k-1}`, the sensor
/// of stage `k - 1`: each output reads the previous one three times.
fn chain(stages: usize) -> String {
    let mut s = String::from(
        "param R = 1\nparam C = 1\nsignal on = step(0)\nSe s_0 = on\n1 j_0\nR r_0 = R\nC c_0 = C\ns_0 -> j_0\nj_0 -> r_0, c_0\nDf y_0 on j_0\n",
    );
    for k in 1..=stages {
        let p = k - 1;
        s.push_str(&format!(
            "MSe s_{k} : e = y_{p}*y_{p} + y_{p}\n1 j_{k}\nR r_{k} = R\ns_{k} -> j_{k}\nj_{k} -> r_{k}\nDf y_{k} on j_{k}\n"
        ));
    }
    s
}

#[test]
fn bug_equations_of_a_feed_forward_chain_print_an_exponential_tree() {
    // 130 lines; `bgfdi equations` grew past 3.5 GB in 60 s (3^20 copies of y_0).
    let m = model(&chain(20));
    let eqs = derive_equations(&m).unwrap();
    let text = eqs.to_text();
    assert!(text.len() < 5_000, "{} bytes:\n{text}", text.len());
    assert!(
        text.contains("shared subexpressions (10), each printed once\n"),
        "{text}"
    );
    assert!(
        text.contains(
            "  _s1 = ((on - c_0.q / C) / R * ((on - c_0.q / C) / R) + (on - c_0.q / C) / R) / R\n"
        ),
        "{text}"
    );
    assert!(text.contains("  _s2 = ((_s1 * _s1 + _s1) / R * ((_s1 * _s1 + _s1) / R) + (_s1 * _s1 + _s1) / R) / R\n"), "{text}");
    assert!(text.contains("  y_2 = (_s1 * _s1 + _s1) / R\n"), "{text}");
    assert!(
        text.contains("  y_20 = (_s10 * _s10 + _s10) / R\n"),
        "{text}"
    );
    // Each expression on its own (what `equations --format json` prints) is self-contained
    // and bounded too.
    let y20 = eqs.output_equation_text(20);
    assert!(y20.len() < 2_000, "{y20}");
    assert!(
        y20.starts_with("y_20 = (_s10 * _s10 + _s10) / R where _s1 = ((on - c_0.q / C) / R"),
        "{y20}"
    );
    assert!(y20.ends_with("; _s10 = ((_s9 * _s9 + _s9) / R * ((_s9 * _s9 + _s9) / R) + (_s9 * _s9 + _s9) / R) / R"), "{y20}");
    let d = eqs.display(eqs.outputs[20].expr);
    assert_eq!(format!("y_20 = {d}"), y20);
}

/// Value of a parsed expression of `+ - * /`, numbers and named values.
fn eval(e: &bgfdi_model::ast::Expr, var: &dyn Fn(&str) -> f64) -> f64 {
    use bgfdi_model::ast::{BinOp, Expr};
    match e {
        Expr::Num(v, _) => *v,
        Expr::Name(n) => var(&n.text),
        Expr::Neg(a, _) => -eval(a, var),
        Expr::Bin(op, a, b) => {
            let (a, b) = (eval(a, var), eval(b, var));
            match op {
                BinOp::Add => a + b,
                BinOp::Sub => a - b,
                BinOp::Mul => a * b,
                BinOp::Div => a / b,
                BinOp::Pow => a.powf(b),
            }
        }
        other => panic!("unexpected {other:?}"),
    }
}

#[test]
fn shared_printing_means_the_same_as_the_tree() {
    // The `where` form, its names replaced by their definitions, is the expression: it
    // parses back and evaluates to what the compiled output gives.
    let m = model(&chain(9));
    let eqs = derive_equations(&m).unwrap();
    let text = eqs.display(eqs.outputs[9].expr);
    let (body, defs) = text.split_once(" where ").expect("shared");
    let defs: Vec<(String, String)> = defs
        .split("; ")
        .map(|d| {
            let (n, v) = d.split_once(" = ").unwrap();
            (n.to_string(), v.to_string())
        })
        .collect();
    let mut expanded = body.to_string();
    // Latest definitions first (they use the earlier ones); longer names first.
    for (n, d) in defs.iter().rev() {
        let pattern = regex_free_replace(&expanded, n, &format!("({d})"));
        expanded = pattern;
    }
    assert!(!expanded.contains("_s"), "{expanded}");
    let parsed = bgfdi_model::parse_expression(&expanded).expect("parses back");
    let (on, q, c, r) = (1.0, 0.4, 2.0, 1.5);
    let v = eval(&parsed, &|n| match n {
        "on" => on,
        "c_0.q" => q,
        "C" => c,
        "R" => r,
        other => panic!("unexpected name {other}"),
    });
    // The reference: the chain computed directly.
    let mut y = (on - q / c) / r;
    for _ in 0..9 {
        y = (y * y + y) / r;
    }
    assert!((v - y).abs() <= 1e-12 * y.abs(), "{v} vs {y}");
}

/// `s` with every whole-word occurrence of the name `n` replaced by `with` (a name is
/// followed by neither a digit nor a letter).
fn regex_free_replace(s: &str, n: &str, with: &str) -> String {
    let mut out = String::new();
    let mut rest = s;
    while let Some(k) = rest.find(n) {
        let after = rest[k + n.len()..].chars().next();
        out.push_str(&rest[..k]);
        if after.is_some_and(|c| c.is_ascii_alphanumeric() || c == '_') {
            out.push_str(n);
        } else {
            out.push_str(with);
        }
        rest = &rest[k + n.len()..];
    }
    out.push_str(rest);
    out
}

#[test]
fn small_models_print_as_before() {
    let src = "param R = 2\nparam C = 0.5\nSe U = 1\nR r = R\nC c = C state q\n1 j\nU -> j\nj -> r, c\nDf i on j\n";
    let eqs = derive_equations(&model(src)).unwrap();
    assert_eq!(
        eqs.to_text(),
        "state equations (1)\n  dq/dt = (1 - q / C) / R\n\noutputs (1)\n  i = (1 - q / C) / R\n"
    );
}

fn zero_slope(src: &str) -> Vec<(String, (usize, usize))> {
    let m = model(src);
    let c = assign_causality(&m, &CausalityOptions::default());
    causality_problems(&m, &c)
        .into_iter()
        .filter(|p| p.severity == Severity::Error)
        .map(|p| (p.message.clone(), line_col(src, p.span.start)))
        .collect()
}

const PARALLEL_RC: &str = "param R = 1e3
param C = 1e-6
signal on = step(0)
Sf U = 5 * on
R R1 = R
C C1 = C state q
0 n
U -> n
n -> R1, C1
De v on n
";

#[test]
fn bug_zero_resistance_in_conductance_causality_fails_only_in_simulate() {
    // `check` passed; `simulate --fault z` stopped with "Step size is too small".
    let src = format!("{PARALLEL_RC}fault z at 0.5 {{ R = 0 }}\n");
    assert_eq!(
        zero_slope(&src),
        [(
            "fault `z` makes the resistance of `R1` 0, and `R1` is in conductance causality: its law `e = ...` is solved for `f`, which divides by its resistance".to_string(),
            (11, 18)
        )]
    );
    let m = model(&src);
    let err = derive_equations(&m).unwrap_err();
    assert!(
        err.to_string()
            .contains("fault `z` makes the resistance of `R1` 0"),
        "{err}"
    );
    // Nominally zero: at the law.
    let src = PARALLEL_RC.replace("param R = 1e3", "param R = 0");
    assert_eq!(
        zero_slope(&src),
        [(
            "the resistance of `R1` is 0, and `R1` is in conductance causality: its law `e = ...` is solved for `f`, which divides by its resistance".to_string(),
            (5, 6)
        )]
    );
    // A replaced law with a zero slope, and a conductance law `f = G e` at G = 0 used in
    // resistance causality.
    let src = format!("{PARALLEL_RC}param Z = 0\nfault open at 1 {{ law R1 : e = Z * f }}\n");
    let errs = zero_slope(&src);
    assert_eq!(errs.len(), 1, "{errs:?}");
    assert!(
        errs[0]
            .0
            .starts_with("fault `open` makes the resistance of `R1` 0"),
        "{errs:?}"
    );
    assert_eq!(errs[0].1, (12, 23));
    let series = "param G = 0\nSf U = 1\nR r : f = G * e\nC c = 1\n1 j\nU -> j\nj -> r, c\n";
    assert_eq!(
        zero_slope(series),
        [(
            "the conductance of `r` is 0, and `r` is in resistance causality: its law `f = ...` is solved for `e`, which divides by its conductance".to_string(),
            (3, 5)
        )]
    );
}

#[test]
fn zero_resistance_where_it_is_not_divided_by_is_accepted() {
    // In resistance causality (a flow source in series) `e = 0 * f` is a short: fine.
    let src = "param R = 0\nparam C = 1\nSf U = 1\nR r = R\nC c = C\n1 j\nU -> j\nj -> r, c\n";
    assert!(zero_slope(src).is_empty());
    assert!(derive_equations(&model(src)).is_ok());
}
