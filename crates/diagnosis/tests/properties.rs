//! Property tests of the Diagnostic Bond Graph on random bond graphs (the generator of
//! `crates/sim/tests/properties.rs`, shared by path).
//!
//! For every random graph with sensors whose behavioural equations are explicit:
//!
//! * (g) the DBG is derived or refused with one of the documented problems, never a panic;
//!   every sensor is inverted or compared directly;
//! * (h) **the relations vanish on the behavioural model.** At random states `x` and times
//!   `t`, with the measured values `y = g(t, x)`, their time derivatives along the
//!   trajectory (`dy/dt = ∂g/∂t + ∂g/∂x f`, by a 4-point difference along `(1, f)`), the
//!   signals and their derivatives, and each integrated DBG state set to the behavioural
//!   state of the same element, every residual is zero to 1e-6 of the sum of the absolute
//!   values of its terms. This checks the whole derivation — inversion, derivative
//!   causality, the chain rule, integrated states, direct sensors, signs — against the
//!   independently derived behavioural equations;
//! * (i) the Fault Signature Matrix covers what the relations read: a parameter or sensor
//!   that a residual's expression uses (through lets and integrated states' rates) is in
//!   that residual's signature.
//!
//! * (j) **residuals stay bounded** (`dbg_residuals_stay_bounded`, graphs whose DBG
//!   integrates states): a fault-free, noise-free 100 s run at 500 Hz, residuals with a
//!   10 Hz filter, never non-finite by a failed trapezoid step, and no growth from 40–60 s
//!   to 90–100 s beyond a factor 10 above the simulation's error level (1e-6 of the largest
//!   sensor value). Runs the solver cannot finish within 50,000 steps per segment are skipped.
//!
//! The normal suite runs 256 cases; the `#[ignore]`d `dbg_properties_10k` runs 10,000
//! (`BGFDI_PROPTEST_CASES` overrides):
//!
//! ```text
//! cargo test -p bgfdi-diagnosis --release --test properties -- --ignored --nocapture
//! ```
//!
//! `BGFDI_PROPTEST_WHY=1` prints why each skipped case was skipped, and
//! `BGFDI_PROPTEST_SHOW=<problem code>` prints the models refused with that problem.
//! A graph without sensors gets one on its root junction.

#[path = "../../sim/tests/random_graphs/mod.rs"]
mod random_graphs;

mod common;

use bgfdi_diagnosis::DiagnosticBondGraph;
use common::relations::{fsm_misses, has_nan_constant, Evaluator};
use proptest::prelude::*;
use proptest::test_runner::TestCaseError;
use rand::{Rng, SeedableRng};
use random_graphs::*;

/// Problems a DBG may legitimately be refused with.
const REFUSALS: [&str; 6] = [
    "bgfdi::dbg-conflict",
    "bgfdi::non-invertible",
    "bgfdi::dbg-loop",
    "bgfdi::dbg-derivative",
    "bgfdi::differential-loop",
    "bgfdi::no-sensors",
];

/// Count why cases were skipped (printed by `BGFDI_PROPTEST_WHY=1`).
fn why(reason: &str) {
    if std::env::var_os("BGFDI_PROPTEST_WHY").is_some() {
        eprintln!("skip: {reason}");
    }
}

fn dbg_property(g: &Graph, raw: &Raw, tally: &Tally) -> Result<(), TestCaseError> {
    let parse = |text: &str| {
        bgfdi_model::parse_model("random.bg", text)
            .map_err(|d| TestCaseError::fail(format!("does not parse:\n{}", d.render_plain())))
    };
    let mut m = parse(&g.text)?;
    let mut text = g.text.clone();
    if m.sensors.is_empty() {
        // A graph without sensors gets one on its root junction.
        let kw = if raw.junctions[0].one { "Df" } else { "De" };
        text.push_str(&format!("{kw} y_root on j0\n"));
        m = parse(&text)?;
    }
    let Ok(eqs) = bgfdi_equations::derive_equations(&m) else {
        why("no explicit equations");
        tally.skip();
        return Ok(());
    };
    // (g)
    let dbg = match DiagnosticBondGraph::derive(&m) {
        Ok(d) => d,
        Err(e) => {
            for p in &e.problems {
                prop_assert!(
                    REFUSALS.contains(&p.code),
                    "DBG refused with an undocumented problem {}: {}",
                    p.code,
                    p.message
                );
            }
            why(e.problems[0].code);
            if std::env::var_os("BGFDI_PROPTEST_SHOW").is_some_and(|c| c == e.problems[0].code) {
                eprintln!("{text}\n{e}");
            }
            tally.skip();
            return Ok(());
        }
    };
    let c = &dbg.causality;
    let n_inv: usize = c.inverted.values().map(|v| v.len()).sum();
    let n_dir: usize = c.direct.values().map(|v| v.len()).sum();
    prop_assert_eq!(n_inv + n_dir, m.sensors.len());
    if n_dir > 0 {
        tally.direct.set(tally.direct.get() + 1);
    }
    // Integrated DBG states must be behavioural states to be given a value.
    let mut ev = match Evaluator::new(&m, &eqs, &dbg) {
        Ok(ev) => ev,
        Err(reason) => {
            why(reason);
            tally.skip();
            return Ok(());
        }
    };
    let n = eqs.states.len();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(raw.points);
    // No relation or rate may hold a NaN constant (an undefined variable the expander met).
    prop_assert!(!has_nan_constant(&dbg), "a NaN in the DBG's relations");
    let mut worst: f64 = 0.0;
    let mut evaluated = 0;
    for _ in 0..4 {
        let t = rng.gen_range(0.1..5.0);
        let x: Vec<f64> = (0..n).map(|_| rng.gen_range(-1.0..1.0)).collect();
        let Some(p) = ev.point(t, &x) else {
            continue;
        };
        evaluated += 1;
        // (h)
        for (k, r) in dbg.residuals.iter().enumerate() {
            let (value, scale) = ev.residual(k, &p);
            // Every input is finite here: a NaN is the relation's fault.
            prop_assert!(
                !value.is_nan() && !scale.is_nan(),
                "{} is NaN at t = {t}, x = {x:?}\n{}",
                r.name,
                dbg.arr_text(k)
            );
            if !scale.is_finite() || scale > 1e12 {
                continue;
            }
            let rel = value.abs() / scale.max(1e-12);
            worst = worst.max(if scale > 1e-12 { rel } else { 0.0 });
            prop_assert!(
                value.abs() <= 1e-6 * scale + 1e-12,
                "{} = {value:e} (terms {scale:e}) at t = {t}, x = {x:?}\n{}",
                r.name,
                dbg.arr_text(k)
            );
        }
    }
    if evaluated == 0 {
        why("no finite evaluation point");
        tally.skip();
        return Ok(());
    }
    tally.note(worst);
    // (i)
    let misses = fsm_misses(&m, &dbg);
    prop_assert!(misses.is_empty(), "{}", misses[0]);
    tally.check();
    Ok(())
}

/// (j): see the module documentation.
fn bounded_property(g: &Graph, raw: &Raw, tally: &Tally) -> Result<(), TestCaseError> {
    let _ = raw;
    let Ok(mut m) = bgfdi_model::parse_model("random.bg", &g.text) else {
        tally.skip();
        return Ok(());
    };
    if m.sensors.is_empty() {
        let kw = if raw.junctions[0].one { "Df" } else { "De" };
        let text = format!("{}{kw} y_root on j0\n", g.text);
        let Ok(m2) = bgfdi_model::parse_model("random.bg", &text) else {
            tally.skip();
            return Ok(());
        };
        m = m2;
    }
    let settings = bgfdi_diagnosis::ResidualSettings {
        filter_hz: 10.0,
        ..Default::default()
    };
    let src = g.text.clone();
    let Ok(d) = bgfdi_diagnosis::Diagnoser::new(&m, &src, settings) else {
        why("no DBG");
        tally.skip();
        return Ok(());
    };
    if d.dbg.integral.is_empty() {
        why("nothing integrated");
        tally.skip();
        return Ok(());
    }
    let opts = bgfdi_sim::SimOptions {
        t_end: 100.0,
        rate: 500.0,
        max_steps: 50_000,
        ..Default::default()
    };
    let Ok(run) = bgfdi_sim::simulate(&m, &opts) else {
        why("does not simulate");
        tally.skip();
        return Ok(());
    };
    let r = match d.residuals(&run.t, &run.sensors) {
        Ok(r) => r,
        Err(e) => {
            prop_assert!(
                !e.cause.contains("trapezoid"),
                "the generator failed: {e}\n{}",
                g.text
            );
            why("a relation leaves its domain");
            tally.skip();
            return Ok(());
        }
    };
    if let Some(why) = common::growing_residual(&d, &run, &r) {
        return Err(TestCaseError::fail(format!("{why}\n{}", g.text)));
    }
    tally.check();
    Ok(())
}

#[test]
fn dbg_residuals_stay_bounded() {
    let checked = check(
        "bounded",
        128,
        vec![ANY, INTEGRAL, DERIVATIVE],
        6,
        bounded_property,
    );
    assert!(checked >= 20, "only {checked} of 128 cases checked");
}

#[test]
fn dbg_relations_vanish_on_the_behavioural_model() {
    let checked = check("dbg", 256, vec![ANY, INTEGRAL, DERIVATIVE], 6, dbg_property);
    // About 27 % of the cases have explicit behavioural equations and a DBG; a change that
    // makes nearly everything skip must not pass unnoticed.
    assert!(checked >= 40, "only {checked} of 256 cases checked");
}

#[test]
#[ignore]
fn dbg_properties_10k() {
    let cases = cases_10k();
    let checked = check(
        "dbg",
        cases,
        vec![ANY, INTEGRAL, DERIVATIVE],
        8,
        dbg_property,
    );
    assert!(
        checked as u32 >= cases / 10,
        "only {checked} of {cases} cases checked"
    );
}
