//! Diagnosis at scale (criterion groups):
//!
//! * `residuals`: a recorded 60-second, 10 kHz EMA file (600,001 samples, noise 0.01, made
//!   once by the simulator and written to a temporary CSV file): parsing the text
//!   (`parse_record`) and computing the residuals (`ResidualGenerator::push` over every
//!   sample, inputs evaluated beforehand), separately, and the whole-record call
//!   `Diagnoser::residuals` for reference. Throughput in samples (time rows) per second, on
//!   one thread.
//! * `dbg_fsm`: DBG derivation (`DiagnosticBondGraph::derive`), FSM derivation
//!   (`FaultSignatureMatrix::derive`) and the whole `Diagnoser::new` (DBG, compiled tapes,
//!   FSM, hash) on generated shaft chains of about 1,000, 10,000 and 100,000 elements with
//!   three sensors (see [`shaft`]).
//! * `campaign`: the 100-seed campaign of the EMA (normal operation and the five Table 3
//!   faults, 600 simulated and diagnosed runs of 2 s at 10 kHz, noise 0.01) on rayon's global
//!   pool, with thresholds calibrated beforehand (20 runs).
//!
//! Run with `cargo bench -p bgfdi-diagnosis --bench diagnosis`; figures are in
//! docs/benchmarks.md ("Diagnosis"). Select a group with a filter, e.g.
//! `cargo bench -p bgfdi-diagnosis --bench diagnosis -- residuals`.

use bgfdi_diagnosis::{
    calibrate, campaign, parse_record, CalibrationOptions, CampaignOptions, Diagnoser,
    DiagnosticBondGraph, FaultSignatureMatrix,
};
use bgfdi_model::Model;
use criterion::{black_box, BenchmarkId, Criterion, SamplingMode, Throughput};
use std::fmt::Write as _;
use std::time::{Duration, Instant};

fn ema() -> (Model, String) {
    let src = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../../models/ema.bg"))
        .expect("models/ema.bg");
    let model = bgfdi_model::parse_model("ema.bg", &src)
        .unwrap_or_else(|d| panic!("models/ema.bg:\n{}", d.render_plain()));
    (model, src)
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

/// On-CPU time of the calling thread (Linux `schedstat`), or none elsewhere. The machine
/// these figures come from was shared, so next to criterion's wall-clock times the bench
/// prints on-CPU rates, which time-sharing with other processes does not inflate.
fn thread_cpu() -> Option<Duration> {
    let s = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    Some(Duration::from_nanos(
        s.split_whitespace().next()?.parse().ok()?,
    ))
}

/// On-CPU time of all the threads of this process (rayon's workers included).
fn process_cpu() -> Option<Duration> {
    let mut total = 0u64;
    for e in std::fs::read_dir("/proc/self/task").ok()? {
        let p = e.ok()?.path().join("schedstat");
        let s = std::fs::read_to_string(p).ok()?;
        total += s.split_whitespace().next()?.parse::<u64>().ok()?;
    }
    Some(Duration::from_nanos(total))
}

/// Run `f` `reps` times; print the best wall time and the best on-CPU time (`cpu` clock) of
/// a repetition, and `items` per second of each. The scheduler's clock only advances at
/// context switches and ticks, so a repetition calls `f` as many times as fill 0.25 s.
fn cpu_report(
    what: &str,
    items: f64,
    reps: usize,
    cpu: fn() -> Option<Duration>,
    mut f: impl FnMut(),
) {
    let w = Instant::now();
    f();
    let once = w.elapsed().as_secs_f64();
    let k = ((0.25 / once).ceil() as usize).max(1);
    let mut best_wall = f64::INFINITY;
    let mut best_cpu = f64::INFINITY;
    for _ in 0..reps {
        let (w, c) = (Instant::now(), cpu());
        for _ in 0..k {
            f();
        }
        best_wall = best_wall.min(w.elapsed().as_secs_f64() / k as f64);
        if let (Some(a), Some(b)) = (c, cpu()) {
            best_cpu = best_cpu.min((b - a).as_secs_f64() / k as f64);
        }
    }
    eprintln!(
        "{what}: best of {reps} x {k}: wall {:.4e} s ({:.3e}/s), on-CPU {:.4e} s ({:.3e}/s)",
        best_wall,
        items / best_wall,
        best_cpu,
        items / best_cpu
    );
}

/// Whether the command line's filter (the first argument that is not an option) selects
/// `group`: a group's setup (a 60-second simulation, a calibration, 100,000-element chains)
/// and its on-CPU report only run when it does.
fn selected(group: &str) -> bool {
    match std::env::args().skip(1).find(|a| !a.starts_with('-')) {
        None => true,
        Some(f) => group.contains(f.as_str()) || f.split('/').next() == Some(group),
    }
}

// ---- (a) residual evaluation throughput ------------------------------------------------------

fn residuals(c: &mut Criterion) {
    if !selected("residuals") {
        return;
    }
    let (model, src) = ema();
    let d = Diagnoser::new(&model, &src, Default::default()).expect("DBG");
    let started = Instant::now();
    let run = d
        .simulate(None, 0.01, 1, 60.0, 10_000.0)
        .expect("60 s simulation");
    let n = run.t.len();
    assert_eq!(n, 600_001);
    let path = std::env::temp_dir().join(format!("bgfdi-bench-ema-60s-{}.csv", std::process::id()));
    run.write_csv(&mut std::fs::File::create(&path).expect("create the record"))
        .expect("write the record");
    let text = std::fs::read_to_string(&path).expect("read the record");
    let _ = std::fs::remove_file(&path);
    eprintln!(
        "recorded {n} samples ({:.1} MB of CSV, {} columns) in {:.1} s",
        text.len() as f64 / 1e6,
        text.lines().next().unwrap().split(',').count(),
        started.elapsed().as_secs_f64()
    );
    let sensors: Vec<String> = model.sensors.iter().map(|s| s.name.clone()).collect();
    let rec = parse_record(
        &text,
        &sensors,
        d.settings.min_rate_hz(),
        d.settings.max_rate_hz(),
    )
    .expect("parse");
    assert_eq!(rec.t.len(), n);
    // Inputs per sample as `Diagnoser::residuals` evaluates them, outside the timer.
    let first = rec.t[0];
    let u: Vec<f64> = rec
        .t
        .iter()
        .map(|&t| {
            let at = if t == first { t.next_down() } else { t };
            model.signals[0].kind.value(at)
        })
        .collect();
    assert_eq!(model.signals.len(), 1);
    let ns = sensors.len();
    let y: Vec<f64> = (0..n)
        .flat_map(|i| (0..ns).map(move |k| (i, k)))
        .map(|(i, k)| rec.y[k][i])
        .collect();
    // `Diagnoser::residuals` discretises with the first interval, `t[1] - t[0]` (not the
    // median `rec.h`, which differs from it in the last bits here).
    let mut gen = d.generator(rec.t[1] - rec.t[0]);
    // The streamed residuals are those of the whole-record call.
    let reference = d.residuals(&rec.t, &rec.y).unwrap();
    let mut out = [0.0; 4];
    for i in 0..n {
        gen.push(rec.t[i], &y[i * ns..(i + 1) * ns], &u[i..i + 1], &mut out);
        for k in 0..ns {
            assert_eq!(out[k].to_bits(), reference[k][i].to_bits());
        }
    }

    let mut g = c.benchmark_group("residuals");
    g.sample_size(10);
    g.sampling_mode(SamplingMode::Flat);
    g.warm_up_time(Duration::from_millis(500));
    g.measurement_time(Duration::from_secs(5));
    g.throughput(Throughput::Elements(n as u64));
    g.bench_function("parse_record_600k", |b| {
        b.iter_custom(|iters| {
            timed(iters, || {
                parse_record(
                    &text,
                    &sensors,
                    d.settings.min_rate_hz(),
                    d.settings.max_rate_hz(),
                )
                .expect("parse")
            })
        })
    });
    g.bench_function("push_600k", |b| {
        b.iter_custom(|iters| {
            let mut total = Duration::ZERO;
            for _ in 0..iters {
                gen.reset();
                let mut acc = 0.0;
                let t0 = Instant::now();
                for i in 0..n {
                    gen.push(rec.t[i], &y[i * ns..(i + 1) * ns], &u[i..i + 1], &mut out);
                    acc += out[3];
                }
                total += t0.elapsed();
                black_box(acc);
            }
            total
        })
    });
    g.bench_function("diagnoser_residuals_600k", |b| {
        b.iter_custom(|iters| timed(iters, || d.residuals(&rec.t, &rec.y).unwrap()))
    });
    g.finish();
    eprintln!(
        "residual tape {} instructions, rate tape {} ({} integrated states)",
        d.compiled().residuals.len(),
        d.compiled().rates.len(),
        d.compiled().n_integral
    );
    let samples = n as f64;
    cpu_report("parse_record", samples, 5, thread_cpu, || {
        black_box(
            parse_record(
                &text,
                &sensors,
                d.settings.min_rate_hz(),
                d.settings.max_rate_hz(),
            )
            .unwrap(),
        );
    });
    cpu_report("push", samples, 5, thread_cpu, || {
        gen.reset();
        for i in 0..n {
            gen.push(rec.t[i], &y[i * ns..(i + 1) * ns], &u[i..i + 1], &mut out);
        }
        black_box(out);
    });
    cpu_report("Diagnoser::residuals", samples, 5, thread_cpu, || {
        black_box(d.residuals(&rec.t, &rec.y).unwrap());
    });
}

// ---- (b) DBG and FSM at scale ----------------------------------------------------------------

const SIZES: [usize; 3] = [1_000, 10_000, 100_000];
/// Elements outside the cells: supply, elec, copper, winding, motor, rotor; gen, gelec,
/// load, gcoil.
const FIXED: usize = 10;
/// Elements per cell: `1 jK`, `R rK`, `C cK`.
const CELL: usize = 3;

fn cells(n: usize) -> usize {
    (n.saturating_sub(FIXED) / CELL).max(1)
}

/// A shaft of about `n` elements between a DC motor and a DC generator:
///
/// ```text
/// Se supply -> elec (copper R, winding I, Df i_m);  elec -> GY motor -> j1 (rotor I, Df omega)
/// jK -> rK (R), cK (C);  jK -> j(K+1)          # K = 1 .. m: one rigid shaft, m series
///                                              # compliances and frictions
/// jm -> GY gen -> gelec (load R, gcoil I, Df i_g)
/// ```
///
/// Three sensors whatever the size. In the DBG every flow of the shaft is the measured
/// `omega`, so each `cK` stays integral (its state integrates `omega`: `m` integrated states)
/// and the efforts propagate from the generator back to `j1`: `r_omega` has `3m` terms,
/// `r_i_m` and `r_i_g` a handful. 4 of the 11 parameters are shared by all the cells. (The
/// RLC line of `crates/equations/benches/pipeline.rs` cannot be used: with sensors at a few
/// nodes its inductors take derivative causality through their own series resistor and the
/// DBG's relations read `NaN`; see docs/benchmarks.md.)
fn shaft(n: usize) -> String {
    let m = cells(n);
    let mut s = String::with_capacity(m * 80 + 2048);
    let _ = writeln!(
        s,
        "model shaft{m} \"DC motor, {m}-cell shaft, DC generator\"\n"
    );
    for (name, v) in [
        ("U_s", "10"),
        ("R_w", "1"),
        ("L_w", "1e-3"),
        ("K_m", "0.5"),
        ("J_m", "1e-4"),
        ("R_s", "1e-3"),
        ("C_s", "1e-3"),
        ("R_g", "2"),
        ("L_g", "1e-3"),
        ("K_g", "0.3"),
    ] {
        let _ = writeln!(s, "param {name} = {v}");
    }
    s.push_str("signal on = step(0)\n\n");
    s.push_str("Se supply = U_s * on\n1 elec\nR copper = R_w\nI winding = L_w\nGY motor = K_m\nI rotor = J_m\n");
    s.push_str("supply -> elec\nelec -> copper, winding, motor\nmotor -> j1\nj1 -> rotor\n");
    for k in 1..=m {
        let _ = writeln!(s, "1 j{k}\nR r{k} = R_s\nC c{k} = C_s\nj{k} -> r{k}, c{k}");
        if k < m {
            let _ = writeln!(s, "j{k} -> j{}", k + 1);
        }
    }
    let _ = writeln!(
        s,
        "GY gen = K_g\nj{m} -> gen\n1 gelec\nR load = R_g\nI gcoil = L_g"
    );
    s.push_str("gen -> gelec\ngelec -> load, gcoil\n\n");
    s.push_str("Df i_m on elec\nDf omega on j1\nDf i_g on gelec\n");
    s
}

struct Prepared {
    n: usize,
    src: String,
    model: Model,
    dbg: DiagnosticBondGraph,
}

fn prepare(n: usize) -> Prepared {
    let src = shaft(n);
    let model = bgfdi_model::parse_model("shaft.bg", &src)
        .unwrap_or_else(|d| panic!("generated shaft does not check:\n{}", d.render_plain()));
    let m = cells(n);
    assert_eq!(model.elements.len(), FIXED + CELL * m);
    let dbg = DiagnosticBondGraph::derive(&model).expect("the shaft has a DBG");
    assert_eq!(dbg.residuals.len(), 3);
    assert_eq!(dbg.integral.len(), m, "one integrated state per compliance");
    assert!(dbg
        .residuals
        .iter()
        .all(|r| r.uses_integral == (r.name == "r_omega")));
    if m < 1000 {
        for k in 0..3 {
            let arr = dbg.arr_text(k);
            assert!(!arr.contains("NaN"), "{arr}");
        }
    }
    let fsm = FaultSignatureMatrix::derive(&model, &dbg);
    assert_eq!(fsm.components.len(), 10 + 3);
    assert_eq!(fsm.component("R_s").unwrap().signature, [0, 1, 0]);
    assert_eq!(fsm.component("omega").unwrap().signature, [1, 1, 1]);
    Prepared { n, src, model, dbg }
}

fn dbg_fsm(c: &mut Criterion) {
    if !selected("dbg_fsm") {
        return;
    }
    let prepared: Vec<Prepared> = SIZES.iter().map(|&n| prepare(n)).collect();
    let mut g = c.benchmark_group("dbg_fsm");
    g.sample_size(10);
    g.sampling_mode(SamplingMode::Flat);
    for p in &prepared {
        let (warm, measure) = if p.n >= 100_000 {
            (Duration::from_millis(1), Duration::from_secs(2))
        } else {
            (Duration::from_millis(300), Duration::from_secs(1))
        };
        g.warm_up_time(warm);
        g.measurement_time(measure);
        g.throughput(Throughput::Elements(p.model.elements.len() as u64));
        g.bench_with_input(BenchmarkId::new("a_dbg", p.n), p, |b, p| {
            b.iter_custom(|iters| {
                timed(iters, || {
                    DiagnosticBondGraph::derive(&p.model).expect("DBG")
                })
            })
        });
        g.bench_with_input(BenchmarkId::new("b_fsm", p.n), p, |b, p| {
            b.iter_custom(|iters| timed(iters, || FaultSignatureMatrix::derive(&p.model, &p.dbg)))
        });
        g.bench_with_input(BenchmarkId::new("c_compile", p.n), p, |b, p| {
            b.iter_custom(|iters| timed(iters, || p.dbg.compile(&p.model)))
        });
        g.bench_with_input(BenchmarkId::new("d_diagnoser_new", p.n), p, |b, p| {
            b.iter_custom(|iters| {
                timed(iters, || {
                    Diagnoser::new(&p.model, &p.src, Default::default()).expect("diagnoser")
                })
            })
        });
    }
    g.finish();
    for p in &prepared {
        let e = p.model.elements.len() as f64;
        let reps = if p.n >= 100_000 { 3 } else { 5 };
        cpu_report(&format!("a_dbg/{}", p.n), e, reps, thread_cpu, || {
            black_box(DiagnosticBondGraph::derive(&p.model).unwrap());
        });
        cpu_report(&format!("b_fsm/{}", p.n), e, reps, thread_cpu, || {
            black_box(FaultSignatureMatrix::derive(&p.model, &p.dbg));
        });
        cpu_report(&format!("c_compile/{}", p.n), e, reps, thread_cpu, || {
            black_box(p.dbg.compile(&p.model));
        });
        cpu_report(
            &format!("d_diagnoser_new/{}", p.n),
            e,
            reps,
            thread_cpu,
            || {
                black_box(Diagnoser::new(&p.model, &p.src, Default::default()).unwrap());
            },
        );
    }
}

// ---- (b') `bgfdi check` and `bgfdi fsm` at scale ---------------------------------------------

/// Sizes of the `scale` group, in elements. The last is the largest shaft a model file may
/// describe: 499,990 elements and 499,989 bonds, plus 3 sensors, are 999,982 of the
/// 1,000,000 elements, bonds and sensors allowed (`bgfdi_model::MAX_ELEMENTS`).
const SCALE_SIZES: [usize; 3] = [10_000, 100_000, 499_990];

/// What `bgfdi check` computes on a model file's text: parse and validate, causality, its
/// problems, and the derivation of the equations (which finds what causality cannot show).
fn check_text(src: &str) -> bgfdi_equations::ModelCheck {
    let model = bgfdi_model::parse_model("shaft.bg", src).expect("model");
    bgfdi_equations::check_model(&model, bgfdi_structure::Preference::Integral)
}

/// What `bgfdi fsm` computes on a model file's text: parse and validate, then the
/// diagnoser (DBG, its compiled relations, the FSM, the model hash).
fn fsm_text(src: &str) -> Diagnoser {
    let model = bgfdi_model::parse_model("shaft.bg", src).expect("model");
    Diagnoser::from_model(&model, Default::default()).expect("diagnoser")
}

fn scale(c: &mut Criterion) {
    if !selected("scale") {
        return;
    }
    let texts: Vec<(usize, String)> = SCALE_SIZES.iter().map(|&n| (n, shaft(n))).collect();
    for (n, src) in &texts {
        let check = check_text(src);
        assert!(check.ok(), "{:?}", check.problems);
        let d = fsm_text(src);
        assert_eq!(d.model.elements.len(), FIXED + CELL * cells(*n));
        assert_eq!(d.dbg.residuals.len(), 3);
        assert_eq!(d.fsm.component("R_s").unwrap().signature, [0, 1, 0]);
        assert_eq!(d.fsm.component("omega").unwrap().signature, [1, 1, 1]);
    }
    let mut g = c.benchmark_group("scale");
    g.sample_size(10);
    g.sampling_mode(SamplingMode::Flat);
    for (n, src) in &texts {
        let (warm, measure) = if *n >= 100_000 {
            (Duration::from_millis(1), Duration::from_secs(1))
        } else {
            (Duration::from_millis(300), Duration::from_secs(1))
        };
        g.warm_up_time(warm);
        g.measurement_time(measure);
        g.throughput(Throughput::Elements(*n as u64));
        g.bench_with_input(BenchmarkId::new("check", n), src, |b, src| {
            b.iter_custom(|iters| timed(iters, || check_text(src)))
        });
        g.bench_with_input(BenchmarkId::new("fsm", n), src, |b, src| {
            b.iter_custom(|iters| timed(iters, || fsm_text(src)))
        });
    }
    g.finish();
    // On-CPU figures for the smaller sizes (at the largest one call is many seconds, and
    // the criterion samples above are the figure).
    for (n, src) in texts.iter().filter(|(n, _)| *n < 200_000) {
        let reps = 3;
        cpu_report(&format!("check/{n}"), *n as f64, reps, thread_cpu, || {
            black_box(check_text(src));
        });
        cpu_report(&format!("fsm/{n}"), *n as f64, reps, thread_cpu, || {
            black_box(fsm_text(src));
        });
    }
}

// ---- (c) the 100-seed campaign ----------------------------------------------------------------

fn campaign_100(c: &mut Criterion) {
    if !selected("campaign") {
        return;
    }
    let (model, src) = ema();
    let d = Diagnoser::new(&model, &src, Default::default()).expect("DBG");
    let th = calibrate(&d, &CalibrationOptions::default(), &|| {}).expect("calibration");
    let scenarios: Vec<Option<String>> = std::iter::once(None)
        .chain(
            [
                "open_circuit",
                "short_circuit",
                "backlash",
                "jamming",
                "disconnection",
            ]
            .iter()
            .map(|f| Some(f.to_string())),
        )
        .collect();
    let o = CampaignOptions::default();
    assert_eq!((o.runs, o.noise, o.t_end), (100, 0.01, 2.0));
    let mut g = c.benchmark_group("campaign");
    g.sample_size(10);
    g.sampling_mode(SamplingMode::Flat);
    g.warm_up_time(Duration::from_millis(1));
    g.measurement_time(Duration::from_secs(10));
    g.throughput(Throughput::Elements((scenarios.len() * o.runs) as u64));
    g.bench_function(
        format!("ema_6x100_{}_threads", rayon::current_num_threads()),
        |b| {
            b.iter_custom(|iters| {
                timed(iters, || {
                    let (m, _) = campaign(&d, &th, &scenarios, &o, &|| {}).expect("campaign");
                    assert!(m.iter().all(|x| x.correct_isolation_rate >= 0.99));
                    m
                })
            })
        },
    );
    g.finish();
    cpu_report(
        "campaign 6 x 100 (on-CPU: all threads; ideal wall on 2 cores = half of it)",
        600.0,
        2,
        process_cpu,
        || {
            black_box(campaign(&d, &th, &scenarios, &o, &|| {}).unwrap());
        },
    );
}

fn main() {
    // The DBG of a 100,000-element chain has relations tens of thousands of terms deep, and
    // the expression code recurses: run on a large stack, as the CLI does.
    std::thread::Builder::new()
        .stack_size(512 * 1024 * 1024)
        .spawn(|| {
            let mut c = Criterion::default().configure_from_args();
            residuals(&mut c);
            dbg_fsm(&mut c);
            scale(&mut c);
            campaign_100(&mut c);
            c.final_summary();
        })
        .expect("spawn the bench thread")
        .join()
        .expect("bench thread");
}
