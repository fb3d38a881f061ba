//! Fuzz the model pipeline: parse + elaborate + validate (`bgfdi_model::parse_model`), and
//! on success everything `bgfdi check` / `bgfdi equations` / a simulation start do with the
//! model: causality (integral and derivative preference), causality problems, equations,
//! their text, compilation, and one evaluation of the right-hand side, Jacobian and
//! outputs, for the nominal model and for each of the first four fault modes. Diagnostics
//! are rendered, since every reported span must be printable: all of them in the short
//! `file:line:col` form, and in miette's graphical form the first and last four of each
//! set (graphical rendering of every problem would take most of the time of a run; a span
//! bug in a middle problem moves to the front under mutation).
//!
//! Any panic (index out of range, slicing off a char boundary, `expect`, overflow in debug
//! builds, stack overflow on deep nesting) is a finding. Error results are not.
#![no_main]

use bgfdi_model::{Diagnostics, Model};
use bgfdi_structure::{assign_causality, CausalityOptions, Preference};
use libfuzzer_sys::fuzz_target;

const NAME: &str = "fuzz.bg";

/// Render like the CLI: the short form of every problem, the graphical form of the first
/// and last four.
fn render(src: &str, d: &Diagnostics) {
    let _ = d.render_short();
    let mut ps = d.problems.clone();
    if ps.len() > 8 {
        let tail = ps.split_off(ps.len() - 4);
        ps.truncate(4);
        ps.extend(tail);
    }
    let _ = Diagnostics::new(NAME, src, ps).render_plain();
}

fn evaluate(src: &str, m: &Model, theta: &[f64]) {
    match bgfdi_equations::derive_equations(m) {
        Ok(eqs) => {
            let _ = eqs.to_text();
            let sys = eqs.compile();
            let mut ws = sys.workspace();
            let x: Vec<f64> = eqs.states.iter().map(|s| s.initial).collect();
            let u: Vec<f64> = m.signals.iter().map(|s| s.kind.value(0.0)).collect();
            let mut dx = vec![0.0; sys.n_states];
            sys.rhs(0.0, &x, theta, &u, &mut dx, &mut ws);
            let mut jac = vec![0.0; sys.jac_pattern.len()];
            sys.jacobian(0.0, &x, theta, &u, &mut jac, &mut ws);
            let mut y = vec![0.0; sys.n_outputs];
            sys.outputs(0.0, &x, theta, &u, &mut y, &mut ws);
        }
        Err(e) => {
            render(src, &Diagnostics::new(NAME, src, e.problems));
        }
    }
}

fuzz_target!(|data: &[u8]| {
    let Ok(src) = std::str::from_utf8(data) else {
        return;
    };
    match bgfdi_model::parse_model(NAME, src) {
        Err(d) => render(src, &d),
        Ok(m) => {
            render(src, &m.warnings);
            // The default options (what `derive_equations` uses), `check --derivative`,
            // and the Diagnostic Bond Graph's (derivative, sensors inverted into sources).
            for (preference, invert_sensors) in [
                (Preference::Integral, false),
                (Preference::Derivative, false),
                (Preference::Derivative, true),
            ] {
                let opts = CausalityOptions {
                    preference,
                    invert_sensors,
                };
                let c = assign_causality(&m, &opts);
                let problems = bgfdi_equations::causality_problems(&m, &c);
                render(src, &Diagnostics::new(NAME, src, problems));
            }
            let nominal = m.nominal_values();
            evaluate(src, &m, &nominal);
            for f in m.faults.iter().take(4) {
                let mf = m.with_fault_laws(f);
                let mut theta = nominal.clone();
                mf.apply_fault_params(f, &mut theta);
                evaluate(src, &mf, &theta);
            }
        }
    }
});
