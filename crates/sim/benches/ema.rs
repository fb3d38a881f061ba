//! Simulation of the EMA (models/ema.bg): bgfdi's `simulate`, nominal and faulty, and the
//! cost of bgfdi's compiled equations against a hand-written right-hand side on the same
//! solver.
//!
//! Run with `cargo bench -p bgfdi-sim --bench ema`; figures are in `docs/benchmarks.md`
//! ("Simulation").
//!
//! Groups:
//!
//! * `ema_simulate`: `bgfdi_sim::simulate` over 2 s with 10 kHz output (20,001 samples),
//!   default options (ESDIRK34, rtol 1e-6, atol 1e-9), nominal with each method, then each
//!   fault mode of the model (injected at 1 s, so two segments). `backlash` also restarts the
//!   integration at every located contact switch. Each call includes the derivation and
//!   compilation of the equations (`prepare`, timed separately in `ema_prepare`).
//! * `ema_solver`: THE comparison. Two diffsol problems built directly with the same
//!   options (ESDIRK34, rtol 1e-6, atol 1e-9 on all six states, dense output at the 20,001
//!   sample times by `interpolate_inplace` after each step, as `integrate.rs` does). One calls
//!   the compiled tapes of bgfdi (signal evaluation, rhs tape, Jacobian-vector product from
//!   the sparse Jacobian tape and its pattern, the tape evaluated once per point, as
//!   `integrate.rs`), the other a hand-written right-hand side and analytic
//!   Jacobian-vector product in the same energy states `[lambda_w, h_m, x_cr, p_r, x_cL, p_L]`.
//! * `ema_dense_output`: a built `Simulator`'s 2 s nominal run with 20,001 and with 21
//!   output samples (the same steps); the difference is the cost of a sample.
//! * `ema_eval`: one right-hand side evaluation and one Jacobian-vector product (for the
//!   compiled one: a Jacobian tape evaluation and the sparse product), compiled and
//!   hand-written.
//!
//! Before it times anything, the bench prints (on stderr) an accuracy report: the maximum
//! relative error of each run against the exact (matrix-exponential) solution of the
//! linear EMA, with the metric of `benches/baselines/ema_scipy.py` (per state: max over the
//! samples of |y - y_exact| over max |y_exact|; then the max over the states), in the
//! physical states (i, w, x_cr, v_r, x_cL, v_L). It also checks that the compiled and the
//! hand-written runs agree, prints the solver's counters for each, and times the two in
//! 40 alternations (a paired ratio, robust to other load on the machine: criterion times
//! one after the other).

use bgfdi_equations::{derive_equations, Compiled};
use bgfdi_model::Model;
use bgfdi_sim::{simulate, Method, SimOptions};
use criterion::{black_box, criterion_group, criterion_main, Criterion};
use diffsol::{
    NalgebraLU, NalgebraMat, NalgebraVec, OdeBuilder, OdeSolverMethod, OdeSolverStopReason, Vector,
};
use nalgebra::{DMatrix, DVector};
use std::cell::{Cell, RefCell};
use std::time::Duration;

type M = NalgebraMat<f64>;
type LS = NalgebraLU<f64>;
type V = NalgebraVec<f64>;

const T_END: f64 = 2.0;
const RATE: f64 = 10_000.0;
const RTOL: f64 = 1e-6;
const ATOL: f64 = 1e-9;
const FAULTS: [&str; 5] = [
    "open_circuit",
    "short_circuit",
    "backlash",
    "jamming",
    "disconnection",
];

fn model() -> Model {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../models/ema.bg");
    let src = std::fs::read_to_string(path).expect("read models/ema.bg");
    bgfdi_model::parse_model("ema.bg", &src).expect("models/ema.bg parses")
}

fn times() -> Vec<f64> {
    let n = (T_END * RATE).round() as usize + 1;
    (0..n).map(|k| k as f64 / RATE).collect()
}

/// Parameters of the EMA, read from the model by name (so the hand-written system uses the
/// same values as the compiled one).
#[derive(Clone, Copy, Debug)]
struct Ema {
    u_s: f64,
    l_w: f64,
    r_w: f64,
    k_m: f64,
    j_m: f64,
    r_fm: f64,
    n: f64,
    r_cr: f64,
    k_cr: f64,
    m_r: f64,
    r_fr: f64,
    r_cl: f64,
    k_cl: f64,
    m_l: f64,
    f_aer: f64,
}

impl Ema {
    fn from_values(model: &Model, theta: &[f64]) -> Ema {
        let p = |name: &str| theta[model.param(name).expect(name).index()];
        Ema {
            u_s: p("U_s"),
            l_w: p("L_w"),
            r_w: p("R_w"),
            k_m: p("K_m"),
            j_m: p("J_m"),
            r_fm: p("R_fm"),
            n: p("p") / (2.0 * std::f64::consts::PI),
            r_cr: p("R_cr"),
            k_cr: p("k_cr"),
            m_r: p("M_r"),
            r_fr: p("R_fr"),
            r_cl: p("R_cL"),
            k_cl: p("k_cL"),
            m_l: p("M_L"),
            f_aer: p("F_aer"),
        }
    }

    /// Hand-written right-hand side in the energy states
    /// `[lambda_w, h_m, x_cr, p_r, x_cL, p_L]`.
    #[inline]
    fn rhs(&self, x: &[f64], dx: &mut [f64]) {
        let i = x[0] / self.l_w;
        let w = x[1] / self.j_m;
        let v_r = x[3] / self.m_r;
        let v_l = x[5] / self.m_l;
        let f_cr = self.k_cr * x[2] + self.r_cr * (self.n * w - v_r);
        let f_cl = self.k_cl * x[4] + self.r_cl * (v_r - v_l);
        dx[0] = self.u_s - self.r_w * i - self.k_m * w;
        dx[1] = self.k_m * i - self.r_fm * w - self.n * f_cr;
        dx[2] = self.n * w - v_r;
        dx[3] = f_cr - self.r_fr * v_r - f_cl;
        dx[4] = v_r - v_l;
        dx[5] = f_cl - self.f_aer;
    }

    /// Analytic Jacobian-vector product `J v` of [`Ema::rhs`] (the system is linear).
    #[inline]
    fn jvp(&self, v: &[f64], jv: &mut [f64]) {
        let di = v[0] / self.l_w;
        let dw = v[1] / self.j_m;
        let dv_r = v[3] / self.m_r;
        let dv_l = v[5] / self.m_l;
        let df_cr = self.k_cr * v[2] + self.r_cr * (self.n * dw - dv_r);
        let df_cl = self.k_cl * v[4] + self.r_cl * (dv_r - dv_l);
        jv[0] = -self.r_w * di - self.k_m * dw;
        jv[1] = self.k_m * di - self.r_fm * dw - self.n * df_cr;
        jv[2] = self.n * dw - dv_r;
        jv[3] = df_cr - self.r_fr * dv_r - df_cl;
        jv[4] = dv_r - dv_l;
        jv[5] = df_cl;
    }

    /// `x' = A x + B` in the physical states `(i, w, x_cr, v_r, x_cL, v_L)`, as
    /// the linear system of `benches/baselines/ema.py`, with the inputs applied.
    fn physical_ab(&self) -> (DMatrix<f64>, DVector<f64>) {
        let Ema {
            u_s,
            l_w,
            r_w,
            k_m,
            j_m,
            r_fm,
            n,
            r_cr,
            k_cr,
            m_r,
            r_fr,
            r_cl,
            k_cl,
            m_l,
            f_aer,
        } = *self;
        let mut a = DMatrix::zeros(6, 6);
        a[(0, 0)] = -r_w / l_w;
        a[(0, 1)] = -k_m / l_w;
        a[(1, 0)] = k_m / j_m;
        a[(1, 1)] = (-r_fm - n * r_cr * n) / j_m;
        a[(1, 2)] = -n * k_cr / j_m;
        a[(1, 3)] = n * r_cr / j_m;
        a[(2, 1)] = n;
        a[(2, 3)] = -1.0;
        a[(3, 1)] = r_cr * n / m_r;
        a[(3, 2)] = k_cr / m_r;
        a[(3, 3)] = (-r_cr - r_fr - r_cl) / m_r;
        a[(3, 4)] = -k_cl / m_r;
        a[(3, 5)] = r_cl / m_r;
        a[(4, 3)] = 1.0;
        a[(4, 5)] = -1.0;
        a[(5, 3)] = r_cl / m_l;
        a[(5, 4)] = k_cl / m_l;
        a[(5, 5)] = -r_cl / m_l;
        let mut b = DVector::zeros(6);
        b[0] = u_s / l_w;
        b[5] = -f_aer / m_l;
        (a, b)
    }

    /// Energy state `x_k` to the physical state `k`.
    fn to_physical(self, x: &[f64]) -> [f64; 6] {
        [
            x[0] / self.l_w,
            x[1] / self.j_m,
            x[2],
            x[3] / self.m_r,
            x[4],
            x[5] / self.m_l,
        ]
    }
}

/// Exact sampled solution in physical states, `y[k]` at `k / RATE`, from rest, with the
/// parameters `pieces[s].1` from sample `pieces[s].0` on (as `simulate_exact_lti`).
fn exact(pieces: &[(usize, Ema)], n_samples: usize) -> Vec<[f64; 6]> {
    let dt = 1.0 / RATE;
    let mut y = vec![[0.0; 6]; n_samples];
    for (s, &(k0, p)) in pieces.iter().enumerate() {
        let k1 = pieces.get(s + 1).map(|q| q.0).unwrap_or(n_samples - 1);
        let (a, b) = p.physical_ab();
        // exp([[A dt, B dt], [0, 0]]) = [[Ad, Bd], [0, 1]] (the input is held constant).
        let mut m = DMatrix::zeros(7, 7);
        m.view_mut((0, 0), (6, 6)).copy_from(&(&a * dt));
        m.view_mut((0, 6), (6, 1)).copy_from(&(&b * dt));
        let e = m.exp();
        let ad = e.view((0, 0), (6, 6)).into_owned();
        let bd = e.view((0, 6), (6, 1)).into_owned();
        for k in k0..k1 {
            let yk = DVector::from_column_slice(&y[k]);
            let next = &ad * yk + &bd;
            y[k + 1].copy_from_slice(next.as_slice());
        }
    }
    y
}

/// The metric of `ema_scipy.py --verbose`: per state, max over the samples of
/// `|y - ref|` divided by max `|ref|`; then the max over the states.
fn max_rel_err(y: &[[f64; 6]], r: &[[f64; 6]]) -> (f64, [f64; 6]) {
    let mut per = [0.0; 6];
    for j in 0..6 {
        let scale = r.iter().map(|v| v[j].abs()).fold(0.0, f64::max);
        let err = y
            .iter()
            .zip(r)
            .map(|(a, b)| (a[j] - b[j]).abs())
            .fold(0.0, f64::max);
        per[j] = err / scale;
    }
    (per.iter().cloned().fold(0.0, f64::max), per)
}

/// Counters of a direct solve.
#[derive(Clone, Debug, Default)]
struct Counters {
    steps: usize,
    error_test_failures: usize,
    newton_iterations: usize,
    lu_setups: usize,
}

impl std::fmt::Display for Counters {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "steps={} etf={} newton={} lu_setups={}",
            self.steps, self.error_test_failures, self.newton_iterations, self.lu_setups
        )
    }
}

/// Integrate `x' = rhs(t, x)` from `x0` over `[0, T_END]` with ESDIRK34 and dense output
/// at `times` (as `integrate.rs`: after each step, the samples up to the step's end by
/// `interpolate_inplace`, the one at the end copied). Returns the samples, `n` per time.
fn solve_direct<F, G>(rhs: F, jac: G, x0: &[f64], times: &[f64]) -> (Vec<f64>, Counters)
where
    F: Fn(&[f64], &[f64], f64, &mut [f64]),
    G: Fn(&[f64], &[f64], f64, &[f64], &mut [f64]),
{
    let n = x0.len();
    let x_init = x0.to_vec();
    let problem = OdeBuilder::<M>::new()
        .rtol(RTOL)
        .atol(vec![ATOL; n])
        .rhs_implicit(rhs, jac)
        .init(move |_p, _t, y| y.copy_from_slice(&x_init), n)
        .build()
        .expect("build the problem");
    let mut s = problem.esdirk34::<LS>().expect("esdirk34");
    s.config_mut().maximum_number_timesteps = 10_000_000;
    s.set_stop_time(T_END).expect("stop time");
    let mut out = vec![0.0; n * times.len()];
    out[..n].copy_from_slice(x0);
    let mut next = 1;
    let mut v: V = s.state().y.clone();
    loop {
        let reason = s.step().expect("step");
        let t_now = s.state().t;
        let tol = 1e-12 * (1.0 + T_END);
        while next < times.len() && times[next] <= t_now + tol {
            let ts = times[next];
            let row = &mut out[next * n..(next + 1) * n];
            if ts >= t_now {
                let y = s.state().y;
                for (i, r) in row.iter_mut().enumerate() {
                    *r = y.get_index(i);
                }
            } else {
                s.interpolate_inplace(ts, &mut v).expect("interpolate");
                for (i, r) in row.iter_mut().enumerate() {
                    *r = v.get_index(i);
                }
            }
            next += 1;
        }
        if matches!(reason, OdeSolverStopReason::TstopReached) {
            break;
        }
    }
    assert_eq!(next, times.len(), "every sample written");
    let st = s.get_statistics();
    let c = Counters {
        steps: st.number_of_steps,
        error_test_failures: st.number_of_error_test_failures,
        newton_iterations: st.number_of_nonlinear_solver_iterations,
        lu_setups: st.number_of_linear_solver_setups,
    };
    (out, c)
}

/// The nominal system compiled by bgfdi, with its parameter values.
struct Sys {
    model: Model,
    sys: Compiled,
    theta: Vec<f64>,
    x0: Vec<f64>,
}

fn compiled(model: &Model) -> Sys {
    let eqs = derive_equations(model).expect("derive");
    let names: Vec<&str> = eqs.states.iter().map(|s| s.name.as_str()).collect();
    assert_eq!(
        names,
        [
            "em.lambda_w",
            "em.h_m",
            "mpt.x_cr",
            "mpt.p_r",
            "coupling.x_cL",
            "load.p_L"
        ],
        "state order of the hand-written system"
    );
    Sys {
        model: model.clone(),
        sys: eqs.compile(),
        theta: model.nominal_values(),
        x0: eqs.states.iter().map(|s| s.initial).collect(),
    }
}

/// Solve with bgfdi's compiled equations, with the closures of `integrate.rs`: signals
/// evaluated at `t`, the rhs tape, and the Jacobian-vector product from the sparse Jacobian
/// tape and its pattern. `calls` counts (rhs, jvp) calls.
fn solve_compiled(s: &Sys, times: &[f64], calls: &Cell<(usize, usize)>) -> (Vec<f64>, Counters) {
    let sys = &s.sys;
    let theta = &s.theta;
    let signals: Vec<_> = s.model.signals.iter().map(|g| g.kind.clone()).collect();
    let ws = RefCell::new(sys.workspace());
    let u = RefCell::new(vec![0.0; signals.len()]);
    let jvals = RefCell::new(vec![0.0; sys.jac_pattern.len()]);
    let pattern = sys.jac_pattern.clone();
    let eval_signals = |t: f64, u: &mut [f64]| {
        for (v, g) in u.iter_mut().zip(&signals) {
            *v = g.value(t.clamp(0.0, T_END.next_down()));
        }
    };
    let rhs = |x: &[f64], _p: &[f64], t: f64, dx: &mut [f64]| {
        let c = calls.get();
        calls.set((c.0 + 1, c.1));
        let mut u = u.borrow_mut();
        eval_signals(t, &mut u);
        sys.rhs(t, x, theta, &u, dx, &mut ws.borrow_mut());
    };
    // As integrate.rs: diffsol builds the Jacobian from n products with unit vectors at the
    // same point, so the Jacobian tape is evaluated once per point and reused.
    let jac_at = RefCell::new((f64::NAN, vec![f64::NAN; s.x0.len()]));
    let jac = |x: &[f64], _p: &[f64], t: f64, v: &[f64], jv: &mut [f64]| {
        let c = calls.get();
        calls.set((c.0, c.1 + 1));
        let mut vals = jvals.borrow_mut();
        {
            let mut at = jac_at.borrow_mut();
            if at.0.to_bits() != t.to_bits()
                || at.1.iter().zip(x).any(|(a, b)| a.to_bits() != b.to_bits())
            {
                let mut u = u.borrow_mut();
                eval_signals(t, &mut u);
                sys.jacobian(t, x, theta, &u, &mut vals, &mut ws.borrow_mut());
                at.0 = t;
                at.1.copy_from_slice(x);
            }
        }
        jv.iter_mut().for_each(|e| *e = 0.0);
        for (k, &(i, j)) in pattern.iter().enumerate() {
            jv[i] += vals[k] * v[j];
        }
    };
    solve_direct(rhs, jac, &s.x0, times)
}

/// Solve with the hand-written right-hand side and Jacobian-vector product.
fn solve_hand(
    p: &Ema,
    x0: &[f64],
    times: &[f64],
    calls: &Cell<(usize, usize)>,
) -> (Vec<f64>, Counters) {
    let rhs = |x: &[f64], _p: &[f64], _t: f64, dx: &mut [f64]| {
        let c = calls.get();
        calls.set((c.0 + 1, c.1));
        p.rhs(x, dx);
    };
    let jac = |_x: &[f64], _p: &[f64], _t: f64, v: &[f64], jv: &mut [f64]| {
        let c = calls.get();
        calls.set((c.0, c.1 + 1));
        p.jvp(v, jv);
    };
    solve_direct(rhs, jac, x0, times)
}

fn physical_rows(p: &Ema, flat: &[f64]) -> Vec<[f64; 6]> {
    flat.chunks_exact(6).map(|x| p.to_physical(x)).collect()
}

/// The states of a `simulate` run in physical variables. The masses, inertia and inductance
/// are the same before and after every fault, so one conversion serves the whole run.
fn sim_physical(model: &Model, r: &bgfdi_sim::SimResult) -> Vec<[f64; 6]> {
    let nom = Ema::from_values(model, &model.nominal_values());
    (0..r.t.len())
        .map(|k| {
            let x: Vec<f64> = r.states.iter().map(|c| c[k]).collect();
            nom.to_physical(&x)
        })
        .collect()
}

fn fmt_per(per: &[f64; 6]) -> String {
    per.iter()
        .map(|e| format!("{e:.1e}"))
        .collect::<Vec<_>>()
        .join(" ")
}

/// Accuracy against the exact solution, and agreement of the compiled and hand-written
/// runs; printed on stderr.
fn accuracy_report() {
    let model = model();
    let t = times();
    let nom = Ema::from_values(&model, &model.nominal_values());
    let reference = exact(&[(0, nom)], t.len());
    eprintln!(
        "== EMA accuracy vs the exact solution (max rel. error, states i w x_cr v_r x_cL v_L)"
    );
    for method in [Method::Esdirk34, Method::TrBdf2, Method::Bdf] {
        let opts = SimOptions {
            method,
            ..Default::default()
        };
        let r = simulate(&model, &opts).expect("simulate");
        let (e, per) = max_rel_err(&sim_physical(&model, &r), &reference);
        eprintln!(
            "simulate nominal {:9} max_rel_err={e:.2e} [{}] steps={} etf={}",
            method.name(),
            fmt_per(&per),
            r.stats.steps,
            r.stats.error_test_failures
        );
    }
    for f in FAULTS {
        let opts = SimOptions {
            fault: Some(f.to_string()),
            ..Default::default()
        };
        let r = simulate(&model, &opts).expect("simulate");
        let stats = format!(
            "steps={} segments={} switches={} etf={}",
            r.stats.steps, r.stats.segments, r.stats.switches, r.stats.error_test_failures
        );
        if f == "backlash" {
            eprintln!("simulate {f:15} esdirk34 (nonlinear: no exact solution) {stats}");
            continue;
        }
        let mut th = model.nominal_values();
        model.apply_fault_params(model.fault(f).unwrap(), &mut th);
        let flt = Ema::from_values(&model, &th);
        let k_f = (model.fault(f).unwrap().time * RATE).round() as usize;
        let reference = exact(&[(0, nom), (k_f, flt)], t.len());
        let (e, per) = max_rel_err(&sim_physical(&model, &r), &reference);
        eprintln!(
            "simulate {f:15} esdirk34 max_rel_err={e:.2e} [{}] {stats}",
            fmt_per(&per)
        );
    }
    let s = compiled(&model);
    let calls = Cell::new((0, 0));
    let (yc, cc) = solve_compiled(&s, &t, &calls);
    let calls_c = calls.replace((0, 0));
    let (yh, ch) = solve_hand(&nom, &s.x0, &t, &calls);
    let calls_h = calls.get();
    let (ec, perc) = max_rel_err(&physical_rows(&nom, &yc), &reference);
    let (eh, perh) = max_rel_err(&physical_rows(&nom, &yh), &reference);
    let (d, _) = max_rel_err(&physical_rows(&nom, &yc), &physical_rows(&nom, &yh));
    eprintln!(
        "direct compiled  esdirk34 max_rel_err={ec:.2e} [{}] {cc} rhs_calls={} jvp_calls={}",
        fmt_per(&perc),
        calls_c.0,
        calls_c.1
    );
    eprintln!(
        "direct hand      esdirk34 max_rel_err={eh:.2e} [{}] {ch} rhs_calls={} jvp_calls={}",
        fmt_per(&perh),
        calls_h.0,
        calls_h.1
    );
    eprintln!("direct compiled vs hand: max rel. difference {d:.2e}");
    assert!(
        d < 1e-6,
        "the compiled and hand-written runs disagree: {d:e}"
    );
    // Paired timing, robust to a shared machine: the two solves alternate, and the fastest
    // of each is kept (interference only ever adds time).
    let (mut best_c, mut best_h) = (f64::INFINITY, f64::INFINITY);
    let (mut all_c, mut all_h) = (Vec::new(), Vec::new());
    for k in 0..45 {
        let t0 = std::time::Instant::now();
        black_box(solve_compiled(&s, &t, &calls));
        let dc = t0.elapsed().as_secs_f64();
        let t0 = std::time::Instant::now();
        black_box(solve_hand(&nom, &s.x0, &t, &calls));
        let dh = t0.elapsed().as_secs_f64();
        if k >= 5 {
            best_c = best_c.min(dc);
            best_h = best_h.min(dh);
            all_c.push(dc);
            all_h.push(dh);
        }
    }
    all_c.sort_by(f64::total_cmp);
    all_h.sort_by(f64::total_cmp);
    let (med_c, med_h) = (all_c[all_c.len() / 2], all_h[all_h.len() / 2]);
    eprintln!(
        "paired (40 alternations): compiled min {:.3} ms median {:.3} ms; hand min {:.3} ms median {:.3} ms; ratio compiled/hand: min {:.3}, median {:.3}",
        best_c * 1e3,
        med_c * 1e3,
        best_h * 1e3,
        med_h * 1e3,
        best_c / best_h,
        med_c / med_h
    );
    let (rhs_len, jac_len, out_len) = s.sys.tape_sizes();
    eprintln!(
        "compiled tapes: rhs {rhs_len} instructions, Jacobian {jac_len} ({} entries), outputs {out_len}",
        s.sys.jac_pattern.len()
    );
}

fn config() -> Criterion {
    Criterion::default()
        .sample_size(30)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(3))
}

fn bench_simulate(c: &mut Criterion) {
    accuracy_report();
    let model = model();
    let mut g = c.benchmark_group("ema_simulate");
    for method in [Method::Esdirk34, Method::TrBdf2, Method::Bdf] {
        let opts = SimOptions {
            method,
            ..Default::default()
        };
        g.bench_function(format!("nominal/{}", method.name()), |b| {
            b.iter(|| black_box(simulate(black_box(&model), &opts).unwrap()))
        });
    }
    for f in FAULTS {
        let opts = SimOptions {
            fault: Some(f.to_string()),
            ..Default::default()
        };
        g.bench_function(format!("fault/{f}"), |b| {
            b.iter(|| black_box(simulate(black_box(&model), &opts).unwrap()))
        });
    }
    g.finish();
    let mut g = c.benchmark_group("ema_prepare");
    g.bench_function("derive+compile", |b| {
        b.iter(|| black_box(derive_equations(black_box(&model)).unwrap().compile()))
    });
    g.finish();
}

fn bench_solver(c: &mut Criterion) {
    let model = model();
    let t = times();
    let s = compiled(&model);
    let nom = Ema::from_values(&model, &s.theta);
    let calls = Cell::new((0, 0));
    let mut g = c.benchmark_group("ema_solver");
    g.bench_function("compiled", |b| {
        b.iter(|| black_box(solve_compiled(&s, black_box(&t), &calls)))
    });
    g.bench_function("hand", |b| {
        b.iter(|| black_box(solve_hand(black_box(&nom), &s.x0, black_box(&t), &calls)))
    });
    g.finish();
}

fn bench_eval(c: &mut Criterion) {
    let model = model();
    let s = compiled(&model);
    let nom = Ema::from_values(&model, &s.theta);
    // A state on the trajectory (t = 0.5 s), so that no value is trivially zero.
    let x = [0.012, 0.3031, 1.33e-5, 0.0958, 1.0e-5, 57.48];
    let v = [0.3, -0.2, 1e-6, 0.01, -2e-6, 0.5];
    let u = [1.0];
    let mut ws = s.sys.workspace();
    let mut vals = vec![0.0; s.sys.jac_pattern.len()];
    let mut out = [0.0; 6];
    let mut g = c.benchmark_group("ema_eval");
    g.bench_function("rhs/compiled", |b| {
        b.iter(|| {
            s.sys.rhs(
                0.5,
                black_box(&x),
                black_box(&s.theta),
                black_box(&u),
                &mut out,
                &mut ws,
            );
            black_box(&out);
        })
    });
    g.bench_function("rhs/hand", |b| {
        b.iter(|| {
            black_box(&nom).rhs(black_box(&x), &mut out);
            black_box(&out);
        })
    });
    g.bench_function("jvp/compiled", |b| {
        b.iter(|| {
            s.sys.jacobian(
                0.5,
                black_box(&x),
                black_box(&s.theta),
                black_box(&u),
                &mut vals,
                &mut ws,
            );
            out.iter_mut().for_each(|e| *e = 0.0);
            let v = black_box(&v);
            for (k, &(i, j)) in s.sys.jac_pattern.iter().enumerate() {
                out[i] += vals[k] * v[j];
            }
            black_box(&out);
        })
    });
    g.bench_function("jvp/hand", |b| {
        b.iter(|| {
            black_box(&nom).jvp(black_box(&v), &mut out);
            black_box(&out);
        })
    });
    g.finish();
    // The compiled and hand-written evaluations agree at this point.
    let mut a = [0.0; 6];
    let mut h = [0.0; 6];
    s.sys.rhs(0.5, &x, &s.theta, &u, &mut a, &mut ws);
    nom.rhs(&x, &mut h);
    for k in 0..6 {
        assert!(
            (a[k] - h[k]).abs() <= 1e-9 * (1.0 + h[k].abs()),
            "rhs {k}: {} vs {}",
            a[k],
            h[k]
        );
    }
}

/// `ema_simulator`: what building the `Simulator` stage once saves a campaign. Short runs
/// (0.2 s at 2 kHz, ESDIRK34 defaults; fault-free, and with the `open_circuit` fault mode,
/// whose faulty equations are derived too although its time, 1 s, is past the run), each either by
/// `simulate` (derives and compiles the equations on every call, as every call did before
/// the stage existed) or by `Simulator::run` on a simulator built once outside the timer.
/// Also printed: the paired ratio over 200 alternations.
fn bench_simulator(c: &mut Criterion) {
    let model = model();
    let mut g = c.benchmark_group("ema_simulator");
    for fault in [None, Some("open_circuit")] {
        let opts = SimOptions {
            t_end: 0.2,
            rate: 2_000.0,
            fault: fault.map(str::to_string),
            ..Default::default()
        };
        let sim = bgfdi_sim::Simulator::new(&model, fault).expect("simulator");
        let label = fault.unwrap_or("nominal");
        g.bench_function(format!("{label}/simulate"), |b| {
            b.iter(|| black_box(simulate(black_box(&model), &opts).unwrap()))
        });
        g.bench_function(format!("{label}/simulator_run"), |b| {
            b.iter(|| black_box(sim.run(black_box(&opts)).unwrap()))
        });
        let (mut a, mut r) = (Duration::ZERO, Duration::ZERO);
        for _ in 0..200 {
            let t = std::time::Instant::now();
            black_box(simulate(&model, &opts).unwrap());
            a += t.elapsed();
            let t = std::time::Instant::now();
            black_box(sim.run(&opts).unwrap());
            r += t.elapsed();
        }
        eprintln!(
            "ema_simulator/{label}: simulate {:.1} us, Simulator::run {:.1} us per run (paired, 200 alternations): {:.2}x",
            a.as_secs_f64() / 200.0 * 1e6,
            r.as_secs_f64() / 200.0 * 1e6,
            a.as_secs_f64() / r.as_secs_f64()
        );
    }
    g.finish();
}

/// The cost of a dense-output sample: the same 2 s nominal run of a built `Simulator` with
/// 20,001 output samples (10 kHz) and with 21 (10 Hz). The samples do not steer the steps
/// (asserted: the same step count), so the difference over 19,980 samples is what one
/// sample costs: interpolation, the output tape, the measurement, the columns. Paired over
/// 100 alternations.
fn bench_dense_output(c: &mut Criterion) {
    let model = model();
    let sim = bgfdi_sim::Simulator::new(&model, None).expect("simulator");
    let opts = |rate| SimOptions {
        t_end: T_END,
        rate,
        ..Default::default()
    };
    let (dense, sparse) = (opts(RATE), opts(10.0));
    let a = sim.run(&dense).unwrap();
    let b = sim.run(&sparse).unwrap();
    assert_eq!(
        a.stats.steps, b.stats.steps,
        "the samples do not steer the steps"
    );
    assert_eq!((a.t.len(), b.t.len()), (20_001, 21));
    let mut g = c.benchmark_group("ema_dense_output");
    g.bench_function("run_20001_samples", |bch| {
        bch.iter(|| black_box(sim.run(black_box(&dense)).unwrap()))
    });
    g.bench_function("run_21_samples", |bch| {
        bch.iter(|| black_box(sim.run(black_box(&sparse)).unwrap()))
    });
    g.finish();
    let (mut ta, mut tb) = (f64::INFINITY, f64::INFINITY);
    for _ in 0..100 {
        let t = std::time::Instant::now();
        black_box(sim.run(&dense).unwrap());
        ta = ta.min(t.elapsed().as_secs_f64());
        let t = std::time::Instant::now();
        black_box(sim.run(&sparse).unwrap());
        tb = tb.min(t.elapsed().as_secs_f64());
    }
    eprintln!(
        "ema_dense_output: best of 100 paired runs: {:.3} ms with 20,001 samples, {:.3} ms with 21 ({} steps): {:.1} ns per sample",
        ta * 1e3,
        tb * 1e3,
        a.stats.steps,
        (ta - tb) / 19_980.0 * 1e9
    );
}

criterion_group! {
    name = benches;
    config = config();
    targets = bench_simulate, bench_simulator, bench_dense_output, bench_solver, bench_eval
}
criterion_main!(benches);
