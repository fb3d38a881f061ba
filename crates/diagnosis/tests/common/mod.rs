//! Helpers shared by the diagnosis integration tests: reading repository files, building a
//! diagnoser, and reading residual traces.
#![allow(dead_code)]

pub mod relations;

use bgfdi_diagnosis::Diagnoser;

/// A file of the repository, by its path from the repository root.
pub fn read(rel: &str) -> String {
    std::fs::read_to_string(format!("{}/../../{rel}", env!("CARGO_MANIFEST_DIR")))
        .unwrap_or_else(|e| panic!("{rel}: {e}"))
}

/// The diagnoser of model text `src` with the default residual settings.
pub fn diagnoser(name: &str, src: &str) -> Diagnoser {
    let model = bgfdi_model::parse_model(name, src).expect("the model parses");
    Diagnoser::new(&model, src, Default::default()).expect("a DBG")
}

/// Index of the residual called `name`.
pub fn residual_index(d: &Diagnoser, name: &str) -> usize {
    d.dbg
        .residuals
        .iter()
        .position(|r| r.name == name)
        .unwrap_or_else(|| panic!("no residual {name}"))
}

/// `r` at the first sample at or after `when`.
pub fn at(t: &[f64], r: &[f64], when: f64) -> f64 {
    let i = t
        .iter()
        .position(|&x| x >= when)
        .expect("time inside the run");
    r[i]
}

/// Peak of `r` (signed, largest magnitude) over samples with `from <= t < to`.
pub fn peak(t: &[f64], r: &[f64], from: f64, to: f64) -> f64 {
    t.iter()
        .zip(r)
        .filter(|(x, _)| **x >= from && **x < to)
        .map(|(_, v)| *v)
        .fold(0.0, |a: f64, v| if v.abs() > a.abs() { v } else { a })
}

/// Largest `|r|` over samples with `from <= t < to`.
pub fn max_abs(t: &[f64], r: &[f64], from: f64, to: f64) -> f64 {
    peak(t, r, from, to).abs()
}
