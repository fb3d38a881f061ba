//! The model pipeline at scale: parse + validate, causality, derivation of the equations,
//! compilation (tapes + sparse Jacobian), and all of it in one go, on generated chains of
//! about 1,000, 10,000 and 100,000 elements.
//!
//! Run with `cargo bench -p bgfdi-equations --bench pipeline`; figures are in
//! `docs/benchmarks.md` ("Model pipeline at scale").
//!
//! Every measurement times only the stage itself: the inputs of a stage are built once
//! outside the timer, and the stage's output is dropped outside the timer (`iter_custom`).

use bgfdi_equations::{derive_with_causality, Equations};
use bgfdi_model::Model;
use bgfdi_structure::{assign_causality, Causality};
use criterion::{
    black_box, criterion_group, criterion_main, BenchmarkId, Criterion, SamplingMode, Throughput,
};
use std::fmt::Write as _;
use std::time::{Duration, Instant};

/// Sizes, in elements (approximately: the chain is a whole number of cells).
const SIZES: [usize; 3] = [1_000, 10_000, 100_000];

/// Elements per cell: `1 jK`, `R rK`, `I lK`, `0 kK`, `C cK`.
const CELL: usize = 5;

/// Number of cells of a chain of about `n` elements (source, cells, load).
fn cells(n: usize) -> usize {
    (n.saturating_sub(2) / CELL).max(1)
}

/// A lumped transmission line (or mechanical chain of masses, dampers and springs) of
/// about `n` elements:
///
/// ```text
/// Se U -> j1;  jK -> rK, lK, kK;  kK -> cK, j(K+1);  kN -> load
/// ```
///
/// `jK` is a 1-junction (series current: the inductor `lK` and resistor `rK`), `kK` a
/// 0-junction (node voltage: the shunt capacitor `cK`). Power flows from the source along
/// the chain into the resistive load. Every I and C is in integral causality, so there is
/// one state per storage element (2 per cell). Sensors: input current, a few node voltages
/// along the line, the load current.
fn chain(n: usize) -> String {
    let m = cells(n);
    let mut s = String::with_capacity(m * 120 + 1024);
    s.push_str(&format!(
        "model chain{m} \"Lumped transmission line, {m} RLC cells\"\n\n"
    ));
    s.push_str("param R_s = 0.01  [Ohm] \"Series resistance of a cell\"\n");
    s.push_str("param L_s = 1e-6  [H]   \"Series inductance of a cell\"\n");
    s.push_str("param C_s = 1e-9  [F]   \"Shunt capacitance of a cell\"\n");
    s.push_str("param R_L = 50    [Ohm] \"Load resistance\"\n\n");
    s.push_str("Se U = 1\n");
    s.push_str("R load = R_L\n");
    for k in 1..=m {
        let _ = writeln!(s, "1 j{k}");
        let _ = writeln!(s, "R r{k} = R_s");
        let _ = writeln!(s, "I l{k} = L_s");
        let _ = writeln!(s, "0 k{k}");
        let _ = writeln!(s, "C c{k} = C_s");
    }
    s.push('\n');
    s.push_str("U -> j1\n");
    for k in 1..=m {
        let _ = writeln!(s, "j{k} -> r{k}, l{k}, k{k}");
        if k < m {
            let _ = writeln!(s, "k{k} -> c{k}, j{}", k + 1);
        } else {
            let _ = writeln!(s, "k{k} -> c{k}, load");
        }
    }
    s.push('\n');
    s.push_str("Df i_in on j1\n");
    for q in 1..=4 {
        let k = (m * q / 4).max(1);
        let _ = writeln!(s, "De v_{q} on k{k}");
    }
    let _ = writeln!(s, "Df i_out on j{m}");
    s
}

/// Everything a stage needs, built once per size.
struct Prepared {
    n: usize,
    src: String,
    model: Model,
    causality: Causality,
    equations: Equations,
}

fn prepare(n: usize) -> Prepared {
    let src = chain(n);
    let model = bgfdi_model::parse_model("chain.bg", &src)
        .unwrap_or_else(|d| panic!("generated chain does not check:\n{}", d.render_plain()));
    let m = cells(n);
    assert_eq!(model.elements.len(), 2 + CELL * m, "elements of the chain");
    let causality = assign_causality(&model, &Default::default());
    assert!(
        causality.report.is_ok(),
        "generated chain has causal problems: {:?}",
        causality.report
    );
    let equations = derive_with_causality(&model, &causality).expect("equations");
    assert_eq!(
        equations.states.len(),
        2 * m,
        "one state per storage element"
    );
    let compiled = equations.compile();
    assert_eq!(compiled.n_states, 2 * m);
    assert_eq!(compiled.n_outputs, 6);
    // Each cell couples to itself and its neighbours: a banded Jacobian, a handful of
    // entries per row (not the n^2 of a dense one).
    assert!(compiled.jac_pattern.len() >= 2 * m && compiled.jac_pattern.len() <= 8 * m);
    Prepared {
        n,
        src,
        model,
        causality,
        equations,
    }
}

/// Time `f` alone, dropping its result outside the timer.
fn timed<T>(iters: u64, mut f: impl FnMut() -> T) -> Duration {
    let mut total = Duration::ZERO;
    for _ in 0..iters {
        let t = Instant::now();
        let out = black_box(f());
        total += t.elapsed();
        drop(out);
    }
    total
}

fn pipeline(c: &mut Criterion) {
    let prepared: Vec<Prepared> = SIZES.iter().map(|&n| prepare(n)).collect();

    let mut group = c.benchmark_group("pipeline");
    group.sample_size(10);
    group.sampling_mode(SamplingMode::Flat);
    for p in &prepared {
        // Small sizes: a short window gives plenty of iterations. 100k: one iteration per
        // sample, 10 samples; criterion warns that it overruns the target time, which is
        // expected.
        let (warm, measure) = if p.n >= 100_000 {
            (Duration::from_millis(1), Duration::from_secs(1))
        } else {
            (Duration::from_millis(300), Duration::from_secs(1))
        };
        group.warm_up_time(warm);
        group.measurement_time(measure);
        group.throughput(Throughput::Elements(p.model.elements.len() as u64));

        group.bench_with_input(BenchmarkId::new("a_parse_validate", p.n), p, |b, p| {
            b.iter_custom(|iters| {
                timed(iters, || {
                    bgfdi_model::parse_model("chain.bg", &p.src).expect("model")
                })
            })
        });
        group.bench_with_input(BenchmarkId::new("b_causality", p.n), p, |b, p| {
            b.iter_custom(|iters| timed(iters, || assign_causality(&p.model, &Default::default())))
        });
        group.bench_with_input(BenchmarkId::new("c_derive", p.n), p, |b, p| {
            b.iter_custom(|iters| {
                timed(iters, || {
                    derive_with_causality(&p.model, &p.causality).expect("equations")
                })
            })
        });
        group.bench_with_input(BenchmarkId::new("d_compile", p.n), p, |b, p| {
            b.iter_custom(|iters| timed(iters, || p.equations.compile()))
        });
        group.bench_with_input(BenchmarkId::new("e_total", p.n), p, |b, p| {
            b.iter_custom(|iters| {
                timed(iters, || {
                    let model = bgfdi_model::parse_model("chain.bg", &p.src).expect("model");
                    let causality = assign_causality(&model, &Default::default());
                    let eqs = derive_with_causality(&model, &causality).expect("equations");
                    let compiled = eqs.compile();
                    (model, causality, eqs, compiled)
                })
            })
        });
    }
    group.finish();
}

criterion_group!(benches, pipeline);
criterion_main!(benches);
