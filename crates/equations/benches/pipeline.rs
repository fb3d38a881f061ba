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
use std::time::{Duration, Instant};

/// Sizes, in elements (approximately: the chain is a whole number of cells).
const SIZES: [usize; 3] = [1_000, 10_000, 100_000];

#[path = "../../../benches/common/rlc_line.rs"]
mod rlc_line;
use rlc_line::{cells_for_elements as cells, CELL};

/// The line of about `n` elements.
fn chain(n: usize) -> String {
    rlc_line::rlc_line(cells(n))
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
