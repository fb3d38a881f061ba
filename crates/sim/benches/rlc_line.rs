//! Large models: the per-step cost of integrating the RLC line of
//! `benches/common/rlc_line.rs` at 400, 1,600 and 6,400 states with sparse Jacobians and
//! faer's sparse LU, and the crossover against the dense path (nalgebra's LU) at small sizes.
//!
//! Run with `cargo bench -p bgfdi-sim --bench rlc_line`; figures are in docs/benchmarks.md
//! ("Large models: sparse LU").
//!
//! Each run is `Simulator::run` over the first 2 µs of the line's response to a 1 V source
//! (about 10 LC periods of one cell; the wave front crosses about 60 cells), 21 output
//! samples, BDF at the default tolerances. The simulator is built outside the timer. Before
//! timing, the bench checks that the dense and the sparse run of each size where both are
//! timed give the same samples (to 1e-6 of the largest value) and prints the step counts.
//! Criterion times whole runs; the per-step figure, run time over steps (the step count is
//! the same in every iteration), is printed on stderr after the group.

#[path = "../../../benches/common/rlc_line.rs"]
mod rlc_line;

use bgfdi_sim::{LinearAlgebra, SimOptions, Simulator};
use criterion::{black_box, BenchmarkId, Criterion, SamplingMode};
use std::time::{Duration, Instant};

/// States of the sizes timed: 2 per cell.
const STATES: [usize; 8] = [16, 32, 48, 64, 128, 400, 1_600, 6_400];
/// The dense path is timed up to this size (at 1,600 states one dense LU is about 1 s).
const DENSE_UP_TO: usize = 400;

fn options(la: LinearAlgebra) -> SimOptions {
    SimOptions {
        t_end: 2e-6,
        rate: 1e7,
        linear_algebra: la,
        ..Default::default()
    }
}

fn simulator(states: usize) -> Simulator {
    let src = rlc_line::rlc_line(states / 2);
    let model = bgfdi_model::parse_model("line.bg", &src)
        .unwrap_or_else(|d| panic!("generated line does not check:\n{}", d.render_plain()));
    let sim = Simulator::new(&model, None).expect("simulator");
    assert_eq!(sim.equations().states.len(), states);
    sim
}

fn main() {
    let mut c = Criterion::default().configure_from_args();
    let sims: Vec<(usize, Simulator)> = STATES.iter().map(|&n| (n, simulator(n))).collect();
    let mut steps = Vec::new();
    for (n, sim) in &sims {
        let sparse = sim
            .run(&options(LinearAlgebra::Sparse))
            .expect("sparse run");
        if *n <= DENSE_UP_TO {
            let dense = sim.run(&options(LinearAlgebra::Dense)).expect("dense run");
            let scale = dense
                .states
                .iter()
                .flatten()
                .fold(0.0f64, |m, v| m.max(v.abs()));
            let worst = dense
                .states
                .iter()
                .flatten()
                .zip(sparse.states.iter().flatten())
                .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
            assert!(
                worst <= 1e-6 * scale,
                "{n} states: dense and sparse differ by {worst:e}"
            );
            eprintln!(
                "{n} states: {} steps sparse, {} dense; largest difference {:.1e} of {:.1e}",
                sparse.stats.steps, dense.stats.steps, worst, scale
            );
            steps.push((*n, sparse.stats.steps, Some(dense.stats.steps)));
        } else {
            eprintln!("{n} states: {} steps sparse", sparse.stats.steps);
            steps.push((*n, sparse.stats.steps, None));
        }
    }
    let mut g = c.benchmark_group("rlc_line");
    g.sample_size(10);
    g.sampling_mode(SamplingMode::Flat);
    g.warm_up_time(Duration::from_millis(200));
    g.measurement_time(Duration::from_secs(2));
    for (n, sim) in &sims {
        g.bench_with_input(BenchmarkId::new("sparse", n), sim, |b, sim| {
            b.iter(|| black_box(sim.run(&options(LinearAlgebra::Sparse)).unwrap()))
        });
        if *n <= DENSE_UP_TO {
            g.bench_with_input(BenchmarkId::new("dense", n), sim, |b, sim| {
                b.iter(|| black_box(sim.run(&options(LinearAlgebra::Dense)).unwrap()))
            });
        }
    }
    g.finish();
    // Per step: the best of 5 timed runs over the step count.
    let best = |sim: &Simulator, la| {
        (0..5)
            .map(|_| {
                let t = Instant::now();
                black_box(sim.run(&options(la)).unwrap());
                t.elapsed().as_secs_f64()
            })
            .fold(f64::INFINITY, f64::min)
    };
    let mut first: Option<f64> = None;
    for ((n, sim), (_, s_steps, d_steps)) in sims.iter().zip(&steps) {
        let sp = best(sim, LinearAlgebra::Sparse) / *s_steps as f64;
        let base = *first.get_or_insert(sp / *n as f64);
        let dense = d_steps
            .map(|d| {
                format!(
                    ", dense {:.1} µs/step",
                    best(sim, LinearAlgebra::Dense) / d as f64 * 1e6
                )
            })
            .unwrap_or_default();
        eprintln!(
            "per step at {n} states: sparse {:.1} µs ({:.2} ns per state, {:.2}x the 16-state figure per state){dense}",
            sp * 1e6,
            sp / *n as f64 * 1e9,
            sp / *n as f64 / base
        );
    }
    c.final_summary();
}
