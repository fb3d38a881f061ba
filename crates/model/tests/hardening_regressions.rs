//! Regression tests of the model layer for the defect classes a hostile test of the
//! `bgfdi` binary found (name collisions, fault values, submodel expansion, panics, CSV
//! signals, messages). Each test is named after the bug it pins; each failed on the
//! commit before the fix. Errors must be located (line, column, and the other place where
//! there is one) and name the element.

use bgfdi_model::{line_col, parse_model, Diagnostics, Problem, SignalKind};

/// The errors of a file that must be refused.
fn refused(src: &str) -> Diagnostics {
    match parse_model("m.bg", src) {
        Ok(_) => panic!("accepted:\n{src}"),
        Err(d) => {
            // Rendering never panics.
            let _ = d.render_plain();
            d
        }
    }
}

/// The one error with `code` whose message contains `msg`.
fn the<'d>(d: &'d Diagnostics, code: &str, msg: &str) -> &'d Problem {
    let found: Vec<&Problem> = d
        .problems
        .iter()
        .filter(|p| p.code == code && p.message.contains(msg))
        .collect();
    assert_eq!(
        found.len(),
        1,
        "expected one {code} containing {msg:?}:\n{}",
        d.render_short()
    );
    found[0]
}

/// (line, column) of the primary span, and the lines of the related spans.
fn at(src: &str, p: &Problem) -> ((usize, usize), Vec<usize>) {
    (
        p.line_col(src),
        p.related
            .iter()
            .map(|(s, _)| line_col(src, s.start).0)
            .collect(),
    )
}

const RC: &str = "param R = 1e3
param C = 1e-6
signal on = step(0)
Se U = 5 * on
R R1 = R
C C1 = C state q
1 loop
U -> loop
loop -> R1, C1
";

// ---- 1. Name collisions ----

#[test]
fn bug_sensor_and_parameter_both_named_y_accepted() {
    // A modulated source silently read the parameter, and the fault table had two `y` rows.
    let src = "param R = 1e3
param C = 1e-6
param y = 2
MSe U : e = y
R R1 = R
C C1 = C state q
1 loop
U -> loop
loop -> R1, C1
Df y on loop
";
    let d = refused(src);
    let p = the(
        &d,
        "bgfdi::duplicate",
        "`y` is declared twice: as a parameter and as a sensor",
    );
    assert_eq!(at(src, p), ((10, 4), vec![3]));
    assert_eq!(p.label, "declared again here, as a sensor");
    assert_eq!(p.related[0].1, "first declared here, as a parameter");
}

#[test]
fn bug_sensor_declared_before_the_parameter_it_clashes_with() {
    // The clash is shown at the later of the two in the file, whichever was read first.
    let src = format!("{RC}Df i on loop\nlet i = 2 * R\n");
    let d = refused(&src);
    let p = the(
        &d,
        "bgfdi::duplicate",
        "`i` is declared twice: as a sensor and as a let",
    );
    assert_eq!(at(&src, p), ((11, 5), vec![10]));
}

#[test]
fn bug_two_states_named_x_give_a_csv_header_x_x() {
    let src = "param R = 1e3
param C = 1e-6
Se U = 1
R R1 = R
C C1 = C state x
C C2 = C state x
1 loop
U -> loop
loop -> R1, C1, C2
";
    let d = refused(src);
    let p = the(
        &d,
        "bgfdi::duplicate",
        "`x` is declared twice: as the state of `C1` and as the state of `C2`",
    );
    assert_eq!(at(src, p), ((6, 16), vec![5]));
}

#[test]
fn bug_sensor_named_t_gives_a_second_t_column() {
    let src = format!("{RC}Df t on loop\n");
    let d = refused(&src);
    let p = the(
        &d,
        "bgfdi::reserved",
        "`t` is a reserved name and cannot name a sensor",
    );
    assert_eq!(p.line_col(&src), (10, 4));
    assert!(p
        .help
        .as_deref()
        .unwrap()
        .contains("first column of every simulation output"));
}

#[test]
fn bug_state_named_t_gives_a_second_t_column() {
    let src = RC.replace("state q", "state t");
    let d = refused(&src);
    let p = the(
        &d,
        "bgfdi::reserved",
        "`t` is a reserved name and cannot name a state",
    );
    assert_eq!(p.line_col(&src), (6, 16));
    // `pi` and built-in functions too.
    let d = refused(&RC.replace("state q", "state pi"));
    the(
        &d,
        "bgfdi::reserved",
        "`pi` is a reserved name and cannot name a state",
    );
    let d = refused(&format!("{RC}Df sin on loop\n"));
    the(
        &d,
        "bgfdi::reserved",
        "`sin` is a reserved name and cannot name a sensor",
    );
}

#[test]
fn bug_sensor_and_state_share_a_name() {
    let src = format!("{RC}Df q on loop\n");
    let d = refused(&src);
    let p = the(
        &d,
        "bgfdi::duplicate",
        "`q` is declared twice: as the state of `C1` and as a sensor",
    );
    assert_eq!(at(&src, p), ((10, 4), vec![6]));
}

#[test]
fn bug_state_named_like_a_signal() {
    let src = RC.replace("state q", "state on");
    let d = refused(&src);
    let p = the(
        &d,
        "bgfdi::duplicate",
        "`on` is declared twice: as a signal and as the state of `C1`",
    );
    assert_eq!(at(&src, p), ((6, 16), vec![3]));
}

#[test]
fn bug_submodel_sensor_shadowed_by_a_parameter() {
    // Inside the submodel a law reading `v` read the top-level parameter, not the sensor.
    let src = "param R = 1
param v = 3
submodel Leg {
  1 j
  R r = R
  MSe m : e = -v
  m -> j
  j -> r
  Df v on j
  port a = j
}
use leg = Leg
Se U = 1
0 top
U -> top
top -> leg.a
";
    let d = refused(src);
    let p = the(
        &d,
        "bgfdi::duplicate",
        "`v` is declared twice: as a parameter and as a sensor",
    );
    assert_eq!(at(src, p), ((9, 6), vec![2]));
}

#[test]
fn bug_second_sensor_of_an_instance_name_shows_the_first() {
    let src = format!("{RC}Df i on loop\nDf i on loop\n");
    let d = refused(&src);
    let p = the(&d, "bgfdi::duplicate", "sensor `i` is declared twice");
    assert_eq!(at(&src, p), ((11, 4), vec![10]));
}

#[test]
fn bug_fault_named_normal_is_read_as_normal_operation() {
    let src = format!("{RC}Df i on loop\nfault normal at 1 {{ R *= 2 }}\n");
    let d = refused(&src);
    let p = the(
        &d,
        "bgfdi::reserved",
        "`normal` is a reserved name and cannot name a fault mode",
    );
    assert_eq!(p.line_col(&src), (11, 7));
}

#[test]
fn distinct_names_in_instances_are_accepted() {
    // The same local names in two instances are different qualified names.
    let src = "param k = 1
submodel Spring {
  0 j
  C c = k state x
  De f on j
  j -> c
  port a = j
}
use s1 = Spring
use s2 = Spring
Se U = 1
1 top
U -> top
top -> s1.a, s2.a
";
    let m = parse_model("m.bg", src).unwrap_or_else(|d| panic!("{}", d.render_plain()));
    let states: Vec<_> = m.elements.iter().filter_map(|e| e.state.clone()).collect();
    assert_eq!(states, ["s1.x", "s2.x"]);
}

// ---- 2. Fault values ----

fn fault_error(change: &str, code_msg: &str) -> ((usize, usize), String) {
    let src = format!("{RC}Df i on loop\nfault f at 0.5 {{ {change} }}\n");
    let d = refused(&src);
    let p = the(&d, "bgfdi::bad-value", code_msg);
    (p.line_col(&src), p.label.clone())
}

#[test]
fn bug_fault_makes_capacitance_negative() {
    let (lc, label) = fault_error(
        "C = -1e-6",
        "fault `f` makes the capacitance of `C1` -0.000001, it must be positive and finite",
    );
    assert_eq!(lc, (11, 18));
    assert_eq!(label, "`C` becomes -0.000001");
}

#[test]
fn bug_fault_makes_capacitance_zero() {
    let (lc, _) = fault_error(
        "C = 0",
        "fault `f` makes the capacitance of `C1` 0, it must be positive and finite",
    );
    assert_eq!(lc, (11, 18));
    // A factor too.
    fault_error(
        "C *= 0",
        "fault `f` makes the capacitance of `C1` 0, it must be positive and finite",
    );
}

#[test]
fn bug_fault_makes_resistance_negative() {
    let (lc, _) = fault_error(
        "R = -1000",
        "fault `f` makes the resistance of `R1` -1000, it must be non-negative and finite",
    );
    assert_eq!(lc, (11, 18));
}

#[test]
fn bug_fault_scale_makes_resistance_infinite() {
    let (lc, label) = fault_error(
        "R *= 1e306",
        "fault `f` makes parameter `R` infinite (nominal 1000)",
    );
    assert_eq!(lc, (11, 18));
    assert_eq!(label, "the value after this change is not a finite number");
}

#[test]
fn bug_fault_through_a_let_makes_a_modulus_zero() {
    let src = "param n = 2
param R = 1
let g = n - 2 * n / 2 + n
Se U = 1
TF tf = g
R r = R
U -> tf
tf -> r
fault f at 1 { n = 0 }
";
    let d = refused(src);
    let p = the(
        &d,
        "bgfdi::bad-value",
        "fault `f` makes the modulus of `tf` 0, it must be finite and non-zero",
    );
    assert_eq!(at(src, p), ((9, 16), vec![5]));
}

#[test]
fn fault_values_within_range_are_accepted() {
    let src = format!("{RC}Df i on loop\nfault f at 0.5 {{ C *= 2; R = 0 }}\n");
    // R = 0 is a valid resistance (the causality check decides whether it is usable).
    parse_model("m.bg", &src).unwrap_or_else(|d| panic!("{}", d.render_plain()));
}

#[test]
fn bug_infinite_let_accepted_as_a_resistance() {
    let src = "let a = 1 / 0
Se U = 1
R r = a
U -> r
";
    let d = refused(src);
    let p = the(
        &d,
        "bgfdi::bad-value",
        "let `a` is infinite at the nominal parameter values",
    );
    assert_eq!(p.line_col(src), (1, 9));
}

// ---- 3. Submodel expansion ----

/// Submodels `L1..L{depth}` each using the previous one twice: about 8 × 2^depth elements.
fn doubling(depth: usize) -> String {
    let mut s = String::from(
        "param R = 1\nparam C = 1\nSe U = 1\nsubmodel L0 {\n  1 j\n  R r = R\n  C c = C\n  j -> r, c\n  port a = j\n}\n",
    );
    for k in 1..=depth {
        s.push_str(&format!(
            "submodel L{k} {{\n  0 j\n  use x = L{}\n  use y = L{}\n  j -> x.a, y.a\n  port a = j\n}}\n",
            k - 1,
            k - 1
        ));
    }
    s.push_str(&format!("use top = L{depth}\nU -> top.a\n"));
    s
}

#[test]
fn bug_doubling_submodels_twenty_deep_take_gigabytes() {
    // 152 lines; it expanded to 8 million elements (4.9 GB, then an allocation failure).
    let src = doubling(20);
    let started = std::time::Instant::now();
    let d = refused(&src);
    assert!(
        started.elapsed().as_secs_f64() < 5.0,
        "counted, not expanded"
    );
    assert_eq!(d.problems.len(), 1, "{}", d.render_short());
    let p = the(
        &d,
        "bgfdi::too-large",
        "the model expands to 8388607 elements, junctions, bonds and sensors, more than the 1000000 allowed",
    );
    assert_eq!(p.line_col(&src), (151, 5));
    let help = p.help.as_deref().unwrap();
    assert!(
        help.starts_with("instantiation chain: `use top = L20` (8388605) -> L20 uses L19 twice (4194301 each) -> L19 uses L18 twice"),
        "{help}"
    );
    assert!(help.contains("L1 uses L0 twice (5 each)"), "{help}");
}

#[test]
fn doubling_submodels_within_the_budget_are_expanded() {
    let m = parse_model("m.bg", &doubling(6)).unwrap_or_else(|d| panic!("{}", d.render_plain()));
    assert_eq!(m.elements.len(), 1 + 3 * 64 + 63);
}

// ---- 5. Panics ----

#[test]
fn bug_table_signal_at_nan_time_panics() {
    let table = SignalKind::Table(vec![(0.0, 1.0), (1.0, 2.0), (2.0, 0.0)]);
    assert!(table.value(f64::NAN).is_nan());
    assert!(bgfdi_model::table_value(&[(0.0, 1.0), (1.0, 2.0)], f64::NAN).is_nan());
    assert_eq!(table.value(0.5), 1.5);
    let held = SignalKind::Held(vec![(0.0, 1.0), (1.0, 2.0)]);
    assert!(held.value(f64::NAN).is_nan());
    let step = SignalKind::Step {
        t0: 1.0,
        height: 1.0,
        initial: 0.0,
    };
    assert!(step.value(f64::NAN).is_nan());
}

#[test]
fn bug_error_past_column_65535_panics_in_the_renderer() {
    let src = format!("param R = 1\nR r = R{} + zz\n", " ".repeat(70_000));
    let d = refused(&src);
    let p = the(
        &d,
        "bgfdi::unknown-name",
        "unknown name `zz` in the law of `r`",
    );
    assert_eq!(p.line_col(&src), (2, 70_011));
    let text = d.render_plain();
    assert!(text.contains("m.bg:2:70011"), "{text}");
    assert!(
        text.contains("…                                      + zz"),
        "{text}"
    );
}

#[test]
#[allow(clippy::reversed_empty_ranges)] // a reversed span on purpose
fn bug_out_of_range_spans_panic_in_the_renderer() {
    // Spans past the end or reversed, as a caller may build them.
    let src = "Se U = 1\n";
    let (start, end) = (5, 2);
    let problems = vec![
        Problem::error("bgfdi::test", start..end, "reversed"),
        Problem::error("bgfdi::test", 100..200, "past the end").also(50..60, "also past"),
    ];
    let d = Diagnostics::new("m.bg", src, problems);
    let text = d.render_plain();
    assert!(
        text.contains("reversed") && text.contains("past the end"),
        "{text}"
    );
    assert!(d
        .render_short()
        .contains("m.bg:2:1: error[bgfdi::test]: past the end"));
}

// ---- 7. CSV signals ----

#[test]
fn bug_csv_signal_passes_check_and_gives_nan() {
    let src = RC.replace("step(0)", "csv(\"missing.csv\", \"u\")");
    let d = refused(&src);
    let p = the(
        &d,
        "bgfdi::unsupported",
        "recorded inputs via csv() are not supported",
    );
    assert_eq!(p.line_col(&src), (3, 13));
    assert!(p
        .help
        .as_deref()
        .unwrap()
        .contains("table(t0: v0, t1: v1, ...)"));
}

// ---- 8. Messages ----

#[test]
fn bug_let_hint_given_when_a_let_was_used() {
    let src = "let a = 2\nparam b = a * 3\nSe U = b\nR r = 1\nU -> r\n";
    let d = refused(src);
    let p = the(
        &d,
        "bgfdi::not-constant",
        "A parameter value must be a number, but it uses `a`",
    );
    assert_eq!(p.line_col(src), (2, 11));
    assert_eq!(
        p.help.as_deref(),
        Some("`a` is a `let`: a parameter is a number (a component faults may change), so a quantity derived from `a` is not a parameter; declare this one with `let` instead of `param` (or give it a number)")
    );
}

#[test]
fn bug_nesting_hint_inside_a_let_says_use_let() {
    let src = format!("let a = {}1{}\n", "(".repeat(300), ")".repeat(300));
    let d = refused(&src);
    let p = &d.problems[0];
    assert_eq!(
        p.help.as_deref(),
        Some("split this `let` into several, each using the one before (`let a1 = ...`, `let a2 = a1 * ...`)")
    );
}

#[test]
fn bug_cr_only_line_ends_read_as_no_elements_at_line_0() {
    let src = "# rc\rparam R = 1\rSe U = 1\rR r = R\rU -> r\r";
    let m = parse_model("cr.bg", src).unwrap_or_else(|d| panic!("{}", d.render_plain()));
    assert_eq!(m.elements.len(), 2);
    // Errors are located on the right line.
    let d = refused("# rc\rparam R = 1\rSe U = 1\rR r = RR\rU -> r\r");
    let p = the(&d, "bgfdi::unknown-name", "unknown name `RR`");
    assert_eq!(
        p.line_col("# rc\rparam R = 1\rSe U = 1\rR r = RR\rU -> r\r"),
        (4, 7)
    );
    assert!(
        d.render_short().starts_with("m.bg:4:7: error"),
        "{}",
        d.render_short()
    );
    let text = d.render_plain();
    assert!(
        text.contains("m.bg:4:7") && text.contains(" 4 │ R r = RR"),
        "{text}"
    );
    // CR LF files are unchanged.
    let crlf = "param R = 1\r\nSe U = 1\r\nR r = RR\r\nU -> r\r\n";
    let d = refused(crlf);
    assert!(
        d.render_short().starts_with("m.bg:3:7: error"),
        "{}",
        d.render_short()
    );
}

#[test]
fn bug_error_on_a_ten_megabyte_line_prints_the_line() {
    let src = format!("param R = 1\nR r = zz{} + R\n", " ".repeat(10_000_000));
    let d = refused(&src);
    let plain = d.render_plain();
    let short = d.render_short();
    assert!(plain.len() < 3_000, "{} bytes", plain.len());
    assert!(short.len() < 500, "{} bytes", short.len());
    assert!(
        plain.contains("m.bg:2:7") && plain.contains(" 2 │ R r = zz "),
        "{plain}"
    );
    // A long name in a message is clipped too.
    let src = format!("Se U = 1\nR r = {}\nU -> r\n", "x".repeat(1_000_000));
    let d = refused(&src);
    assert!(d.render_plain().len() < 4_000, "{}", d.render_plain().len());
}

#[test]
fn bug_thousands_of_errors_on_one_line_print_gigabytes() {
    // 20,000 unknown nodes on one 60 kB line printed 2.4 GB.
    let src = format!(
        "param R = 1\nR r = R\n1 j\nj -> {}\n",
        vec!["a"; 20_000].join(", ")
    );
    let d = refused(&src);
    assert_eq!(d.problems.len(), bgfdi_model::MAX_PROBLEMS);
    let last = d.problems.last().unwrap();
    assert_eq!(last.code, "bgfdi::too-many-problems");
    assert_eq!(
        last.message,
        "19001 more problem(s) (19001 error(s)) from here on are not shown"
    );
    assert!(d.render_plain().len() < 1_000_000);
}

#[test]
fn far_apart_places_of_one_problem_are_shown_apart() {
    // A duplicate 2,000 lines after the first: two excerpts, not 2,000 lines.
    let src = format!(
        "param y = 1\n{}Se U = y\nR r = 1\n1 j\nU -> j\nj -> r\nDf y on j\n",
        "# filler\n".repeat(2_000)
    );
    let d = refused(&src);
    let text = d.render_plain();
    assert!(text.lines().count() < 40, "{text}");
    assert!(
        text.contains("m.bg:2007:4") && text.contains("first declared here, as a parameter"),
        "{text}"
    );
}
