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

/// The first residual of a 100 s fault-free run that grows from the middle of the run
/// (40–60 s) to its end (90–100 s) by more than a factor 10, above the simulation's own
/// error level (its rtol, 1e-6, of the largest sensor value): its name and the two peaks.
pub fn growing_residual(
    d: &Diagnoser,
    run: &bgfdi_sim::SimResult,
    r: &[Vec<f64>],
) -> Option<String> {
    let b = d.blanking(0.0);
    let scale = run
        .sensors
        .iter()
        .flatten()
        .fold(0.0f64, |m, v| m.max(v.abs()))
        .max(1.0);
    r.iter().enumerate().find_map(|(k, rk)| {
        let peak = |from: f64, to: f64| {
            run.t
                .iter()
                .zip(rk)
                .filter(|(t, _)| **t >= from && **t < to && !b.blanked(**t))
                .map(|(_, v)| v.abs())
                .fold(0.0, f64::max)
        };
        let (mid, late) = (peak(40.0, 60.0), peak(90.0, 100.1));
        (late > 10.0 * mid + 1e-6 * scale).then(|| {
            format!(
                "{} grows from {mid:e} (40-60 s) to {late:e} (90-100 s)",
                d.dbg.residuals[k].name
            )
        })
    })
}

/// The pairs of components (by name, each pair sorted) whose signatures differ, and the
/// detectable components: what a Fault Signature Matrix tells apart.
pub fn told_apart(
    components: &[&bgfdi_diagnosis::Component],
) -> (
    std::collections::BTreeSet<(String, String)>,
    std::collections::BTreeSet<String>,
) {
    let mut c: Vec<&bgfdi_diagnosis::Component> = components.to_vec();
    c.sort_by(|a, b| a.name.cmp(&b.name));
    let mut apart = std::collections::BTreeSet::new();
    for (i, x) in c.iter().enumerate() {
        for y in &c[i + 1..] {
            if x.signature != y.signature {
                apart.insert((x.name.clone(), y.name.clone()));
            }
        }
    }
    let det = c
        .iter()
        .filter(|x| x.detectable)
        .map(|x| x.name.clone())
        .collect();
    (apart, det)
}
