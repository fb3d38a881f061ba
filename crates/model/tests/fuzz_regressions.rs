//! Regression tests from fuzzing the model parser and validator (`fuzz/`, target
//! `parse_model`; see docs/reliability.md, "Fuzzing"). Each test pins one input class:
//! `parse_model` must return (a model, or located errors that render) and must never
//! panic, abort or overflow the stack, whatever the file holds.
//!
//! A stack overflow aborts the whole process, so every case runs in a child process (this
//! test binary, re-run on that one test) and the parent checks how the child ended: a
//! failing case fails its own test instead of killing the others. In the child the parse
//! runs on a thread with an 8 MiB stack, the size of a program's main thread, where the
//! CLI parses (test threads have 2 MiB).

use std::process::Command;
use std::thread;

const CHILD: &str = "BGFDI_FUZZ_REGRESSION_CHILD";

/// Run `make_src`'s file through `parse_model` (and render its diagnostics) in a child
/// process; fail unless the child ends normally. `check` sees the result there.
fn isolated(test_name: &str, make_src: fn() -> String, check: fn(&Result<usize, String>)) {
    if std::env::var_os(CHILD).is_some() {
        let r = thread::Builder::new()
            .stack_size(8 << 20)
            .spawn(move || {
                let src = make_src();
                match bgfdi_model::parse_model("fuzz.bg", &src) {
                    Ok(m) => {
                        let _ = m.warnings.render_plain();
                        Ok(m.elements.len())
                    }
                    Err(d) => {
                        let _ = d.render_plain();
                        Err(d.render_short())
                    }
                }
            })
            .expect("spawn")
            .join()
            .expect("parse_model panicked");
        check(&r);
        return;
    }
    let out = Command::new(std::env::current_exe().expect("test binary"))
        .args([
            test_name,
            "--exact",
            "--include-ignored",
            "--nocapture",
            "--test-threads=1",
        ])
        .env(CHILD, "1")
        .output()
        .expect("run the test binary");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    let tail: String = stderr
        .lines()
        .rev()
        .take(12)
        .collect::<Vec<_>>()
        .join("\n  ");
    assert!(
        out.status.success() && stdout.contains("1 passed"),
        "`{test_name}`: the child ended with {} (a stack overflow aborts with SIGABRT)\n  {tail}",
        out.status
    );
}

fn repeat(prefix: &str, unit: &str, n: usize, suffix: &str) -> String {
    let mut s = String::with_capacity(prefix.len() + unit.len() * n + suffix.len());
    s.push_str(prefix);
    for _ in 0..n {
        s.push_str(unit);
    }
    s.push_str(suffix);
    s
}

fn nested_too_deeply(r: &Result<usize, String>) {
    let e = r.as_ref().expect_err("a located error");
    assert!(e.contains("nested too deeply"), "{e}");
}

// ---- guarded nesting (the parser's MAX_DEPTH): located errors, no crash ----------------

#[test]
fn deep_parentheses_are_a_located_error() {
    isolated(
        "deep_parentheses_are_a_located_error",
        || repeat("param x = ", "(", 100_000, "1\n"),
        nested_too_deeply,
    );
}

#[test]
fn deep_unary_minus_is_a_located_error() {
    isolated(
        "deep_unary_minus_is_a_located_error",
        || repeat("param x = ", "-", 100_000, "1\n"),
        nested_too_deeply,
    );
}

#[test]
fn deep_call_nesting_is_a_located_error() {
    isolated(
        "deep_call_nesting_is_a_located_error",
        || repeat("param x = ", "abs(", 100_000, "1\n"),
        nested_too_deeply,
    );
}

#[test]
fn long_unary_plus_run_does_not_overflow_the_stack() {
    isolated(
        "long_unary_plus_run_does_not_overflow_the_stack",
        || repeat("param x = ", "+", 1_000_000, "1\n"),
        too_long,
    );
}

#[test]
fn unclosed_nested_submodel_braces_are_a_located_error() {
    isolated(
        "unclosed_nested_submodel_braces_are_a_located_error",
        || repeat("submodel S ", "{", 100_000, "\n"),
        |r| {
            let e = r.as_ref().expect_err("a located error");
            assert!(e.contains("never closed"), "{e}");
        },
    );
}

// ---- long operator chains and instance chains ----------------------------------------
//
// Before d3542e2 these recursed without a bound and aborted with a stack overflow on an
// 8 MiB stack: `Parser::add_expr` / `mul_expr` built left-deep trees in a loop and `^` and
// unary `+` recursed through `Parser::unary` without counting depth, so MAX_DEPTH never
// fired, and the recursive `elaborate::Cx::convert` (elaborate.rs:539-548) overflowed at
// about 9,300 levels in a release build (a 40 KB parameter `1 + 1 + ... + 1`) and 2,500 in
// a debug build (10 KB); unary `+` overflowed `Parser::unary` at about 4,000 in a debug
// build; `elaborate::Cx::instantiate` (elaborate.rs:1245) overflowed at about 3,600
// nested `use` levels in a release build and 420 in a debug build. The parser now counts
// every further term of a chain as a level (limit 400) and submodel nesting is limited to
// 200 levels: each case is a located error.

fn too_long(r: &Result<usize, String>) {
    let e = r.as_ref().expect_err("a located error");
    assert!(
        e.contains("expression too long or nested too deeply"),
        "{e}"
    );
}

#[test]
fn long_sum_chain_in_a_param_does_not_overflow_the_stack() {
    isolated(
        "long_sum_chain_in_a_param_does_not_overflow_the_stack",
        || repeat("param x = ", "1 + ", 20_000, "1\nSe U = x\n1 j\nU -> j\n"),
        too_long,
    );
}

#[test]
fn long_sum_chain_in_a_law_does_not_overflow_the_stack() {
    isolated(
        "long_sum_chain_in_a_law_does_not_overflow_the_stack",
        || {
            repeat(
                "param R = 1\nSe U = 1\nR r : e = ",
                "R * f + ",
                20_000,
                "f\n1 j\nU -> j\nj -> r\n",
            )
        },
        too_long,
    );
}

#[test]
fn long_power_chain_does_not_overflow_the_stack() {
    isolated(
        "long_power_chain_does_not_overflow_the_stack",
        || repeat("param x = ", "1 ^ ", 20_000, "1\nSe U = x\n1 j\nU -> j\n"),
        too_long,
    );
}

fn instance_chain(n: usize) -> String {
    let mut s = String::from("submodel S0 {\n  1 j\n  R r = 1\n  j -> r\n  port a = j\n}\n");
    for i in 1..n {
        s.push_str(&format!(
            "submodel S{i} {{\n  use s = S{}\n  port a = s.a\n}}\n",
            i - 1
        ));
    }
    s.push_str(&format!("Se U = 1\nuse top = S{}\nU -> top.a\n", n - 1));
    s
}

#[test]
fn a_hundred_nested_submodel_instances_elaborate() {
    isolated(
        "a_hundred_nested_submodel_instances_elaborate",
        || instance_chain(100),
        |r| assert!(r.is_ok(), "{r:?}"),
    );
}

#[test]
fn deeply_nested_submodel_instances_do_not_overflow_the_stack() {
    isolated(
        "deeply_nested_submodel_instances_do_not_overflow_the_stack",
        || instance_chain(10_000),
        |r| {
            let e = r.as_ref().expect_err("a located error");
            assert!(
                e.contains("submodels nested more than 200 levels deep"),
                "{e}"
            );
        },
    );
}
