//! Integration over segments between events, with root-located switching of nonsmooth laws
//! and dense output at the sample times.

use crate::sparse_ode::{SparseM, SparseOde, StateFn};
use crate::{Phase, Prepared, SimError, SimOptions, SimStats};
use bgfdi_expr::{Func, Id, Node, Pool, Tape};
use bgfdi_model::SignalKind;
use diffsol::error::DiffsolError;
use diffsol::{
    FaerSparseLU, NalgebraLU, NalgebraMat, OdeBuilder, OdeEquations, OdeSolverMethod,
    OdeSolverStopReason, Vector,
};
use std::cell::RefCell;

/// Systems with at least this many states are integrated with sparse Jacobians and faer's
/// sparse LU; smaller ones with a dense Jacobian and nalgebra's LU, which is faster while
/// the dense factorization costs less than the sparse one's symbolic bookkeeping. The
/// crossover was measured on the RLC line of `crates/sim/benches/rlc_line.rs`: equal at 32
/// states, sparse 1.2x faster at 48 (docs/benchmarks.md, "Large models: sparse LU").
pub const SPARSE_FROM_STATES: usize = 48;

/// Most switching events located in one run before it is stopped as chattering.
pub const MAX_SWITCHES: usize = 100_000;

/// Integration method.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Method {
    /// ESDIRK34: L-stable, stiffly accurate, 4 stages, order 3 with an embedded order-2
    /// error estimate.
    Esdirk34,
    /// TR-BDF2: trapezoidal stage then BDF2, order 2, L-stable.
    TrBdf2,
    /// Variable-order BDF (orders 1-5). The default, chosen by a work-precision study
    /// (docs/numerics.md): on the EMA it reaches a given error in about half the time of
    /// ESDIRK34.
    #[default]
    Bdf,
}

impl Method {
    /// Parse a method name as written on the command line.
    pub fn from_name(s: &str) -> Option<Method> {
        Some(match s.to_ascii_lowercase().as_str() {
            "esdirk34" => Method::Esdirk34,
            "trbdf2" | "tr-bdf2" | "tr_bdf2" => Method::TrBdf2,
            "bdf" => Method::Bdf,
            _ => return None,
        })
    }

    /// The method's name.
    pub fn name(self) -> &'static str {
        match self {
            Method::Esdirk34 => "esdirk34",
            Method::TrBdf2 => "trbdf2",
            Method::Bdf => "bdf",
        }
    }
}

/// Result of the integration: samples of outputs and states.
/// Receives each sample of a run in time order: `(t, true outputs, states)`.
pub(crate) type SampleSink<'a> = dyn FnMut(f64, &[f64], &[f64]) -> Result<(), SimError> + 'a;

/// Switching functions of a system's nonsmooth laws: where one crosses zero, a law changes
/// branch and the integration restarts.
#[derive(Clone)]
pub(crate) struct Switching {
    tape: Tape,
    n: usize,
}

/// The switching functions of the compiled right-hand side: `a - b` of every comparison
/// and `min`/`max`, the argument of `abs`/`sign`, `x - lo`, `x - hi` of `sat`, `x - h`,
/// `x + h` of `deadzone`, and an `if` condition that is not itself a comparison.
///
/// `abs(w)` and `sign(w)` inside an odd or even power law that vanishes at `w = 0`
/// (`sign(e) * sqrt(abs(e))`, `e * abs(e)`, `sign(w) * abs(w)^1.5`) are left out: the law is
/// continuous there, so a restart gains nothing, and where the solution comes to rest at
/// `w = 0` (two tanks equalizing through an orifice, in finite time) every step would
/// cross it again: the run would stop as chattering.
pub(crate) fn switching(sys: &bgfdi_equations::Compiled) -> Option<Switching> {
    let mut pool: Pool = sys.pool.clone();
    let order = pool.reachable(&sys.rate_roots);
    let continuous = continuous_power_factors(&pool, &order, &sys.rate_roots);
    let mut roots: Vec<Id> = Vec::new();
    for id in order {
        if continuous.contains(&id) {
            continue;
        }
        match pool.node(id) {
            Node::Cmp(_, a, b) => roots.push(pool.sub(a, b)),
            Node::Call1(Func::Abs | Func::Sign, a) => roots.push(a),
            Node::Call2(Func::Min | Func::Max, a, b) => roots.push(pool.sub(a, b)),
            Node::Call2(Func::Deadzone, a, h) => {
                roots.push(pool.sub(a, h));
                roots.push(pool.add(a, h));
            }
            Node::Call3(Func::Sat, x, lo, hi) => {
                roots.push(pool.sub(x, lo));
                roots.push(pool.sub(x, hi));
            }
            Node::Call3(Func::If, c, _, _) if !matches!(pool.node(c), Node::Cmp(..)) => {
                roots.push(c)
            }
            _ => {}
        }
    }
    // Constant switching functions never cross.
    roots.retain(|&r| pool.as_num(r).is_none());
    roots.sort_unstable();
    roots.dedup();
    if roots.is_empty() {
        return None;
    }
    Some(Switching {
        n: roots.len(),
        tape: Tape::compile(&pool, &roots),
    })
}

/// The `abs(w)`/`sign(w)` nodes (and the `sqrt`/`pow` of `abs(w)` between them and a
/// product) whose every use is as a factor of a product that vanishes at `w = 0`: a
/// product of factors `sign(w)`, `abs(w)`, `sqrt(abs(w))`, `abs(w)^c`, `w` (and factors
/// free of `w`) with a positive total power of `|w|`.
fn continuous_power_factors(
    pool: &Pool,
    order: &[Id],
    roots: &[Id],
) -> std::collections::HashSet<Id> {
    use std::collections::{HashMap, HashSet};
    // The inner `w` of a power-law factor, and whether it adds to the power of |w|.
    let factor = |id: Id| -> Option<(Id, f64)> {
        match pool.node(id) {
            Node::Call1(Func::Sign, w) => Some((w, 0.0)),
            Node::Call1(Func::Abs, w) => Some((w, 1.0)),
            Node::Call1(Func::Sqrt, a) => match pool.node(a) {
                Node::Call1(Func::Abs, w) => Some((w, 0.5)),
                _ => None,
            },
            Node::Call2(Func::Pow, a, c) => match (pool.node(a), pool.as_num(c)) {
                (Node::Call1(Func::Abs, w), Some(c)) if c > 0.0 => Some((w, c)),
                _ => None,
            },
            _ => None,
        }
    };
    // Top-level products (a product whose parent is not a product) and their factors.
    let mut parents: HashMap<Id, Vec<Id>> = HashMap::new();
    for &id in order {
        for c in pool.node(id).children() {
            parents.entry(c).or_default().push(id);
        }
    }
    let is_prod = |id: Id| matches!(pool.node(id), Node::Mul(..) | Node::Div(..));
    let mut covered: HashSet<Id> = HashSet::new();
    for &id in order {
        if !is_prod(id)
            || parents
                .get(&id)
                .is_some_and(|ps| ps.iter().all(|&p| is_prod(p)))
        {
            continue;
        }
        // Flatten (numerator factors only count towards the power).
        let mut stack = vec![(id, true)];
        let mut facs: Vec<(Id, bool)> = Vec::new();
        while let Some((n, num)) = stack.pop() {
            match pool.node(n) {
                Node::Mul(a, b) => {
                    stack.push((a, num));
                    stack.push((b, num));
                }
                Node::Div(a, b) => {
                    stack.push((a, num));
                    stack.push((b, !num));
                }
                _ => facs.push((n, num)),
            }
        }
        let mut power: HashMap<Id, f64> = HashMap::new();
        for &(f, num) in &facs {
            if let Some((w, p)) = factor(f) {
                *power.entry(w).or_default() += if num { p } else { -p };
            }
        }
        for &(f, num) in &facs {
            let Some((w, _)) = factor(f) else { continue };
            let positive = power.get(&w).is_some_and(|&p| p > 0.0);
            // A bare `w` factor also vanishes at 0, so it adds to the power.
            let bare = facs.iter().any(|&(g, n)| g == w && n);
            if num && (positive || bare) {
                covered.insert(f);
                if let Node::Call1(Func::Sqrt, a) | Node::Call2(Func::Pow, a, _) = pool.node(f) {
                    covered.insert(a);
                }
            }
        }
    }
    // Keep only nodes whose every use is covered (or is a covered sqrt/pow of them).
    let mut out = HashSet::new();
    for &id in &covered {
        if roots.contains(&id) {
            continue;
        }
        let ok = parents.get(&id).is_some_and(|ps| {
            ps.iter().all(|&p| {
                is_prod(p)
                    || (covered.contains(&p)
                        && matches!(
                            pool.node(p),
                            Node::Call1(Func::Sqrt, _) | Node::Call2(Func::Pow, ..)
                        ))
            })
        });
        if ok {
            out.insert(id);
        }
    }
    out
}

pub(crate) fn eval_signals(signals: &[SignalKind], t: f64, u: &mut [f64]) {
    for (v, s) in u.iter_mut().zip(signals) {
        *v = s.value(t);
    }
}

fn state_text(names: &[String], x: &[f64]) -> String {
    names
        .iter()
        .zip(x)
        .map(|(n, v)| format!("{n} = {v:.6e}"))
        .collect::<Vec<_>>()
        .join(", ")
}

/// Evaluation of the outputs at each sample time, handed to the run's sample sink.
struct Sink<'p, 's> {
    times: crate::SampleGrid,
    next: usize,
    out: &'p mut SampleSink<'s>,
}

impl Sink<'_, '_> {
    #[allow(clippy::too_many_arguments)]
    fn emit(
        &mut self,
        phase: &Phase,
        signals: &[SignalKind],
        t_sig: f64,
        x: &[f64],
        y: &mut [f64],
        u: &mut [f64],
        ws: &mut bgfdi_equations::Workspace,
    ) -> Result<(), SimError> {
        let t = self.times.at(self.next);
        eval_signals(signals, t_sig, u);
        phase.sys.outputs(t, x, &phase.theta, u, y, ws);
        self.next += 1;
        (self.out)(t, y, x)
    }
}

/// Integrate over every segment between events, handing each sample to `out`.
#[allow(clippy::too_many_arguments)]
pub(crate) fn run(
    prep: &Prepared,
    faulty: Option<&(f64, Phase, bgfdi_model::Fault)>,
    events: &[f64],
    x0: &[f64],
    times: crate::SampleGrid,
    opts: &SimOptions,
    progress: &mut dyn FnMut(f64),
    out: &mut SampleSink,
) -> Result<SimStats, SimError> {
    let n = x0.len();
    let n_out = prep.nominal.sys.n_outputs;
    let names: Vec<String> = prep.eqs.states.iter().map(|s| s.name.clone()).collect();
    let mut sink = Sink {
        times,
        next: 0,
        out,
    };
    let mut stats = SimStats::default();
    let mut bounds = vec![0.0];
    bounds.extend(events.iter().copied());
    bounds.push(opts.t_end);
    let mut x = x0.to_vec();
    let mut y = vec![0.0; n_out];
    let mut u = vec![0.0; prep.signals.len()];
    // What is left of a segment after a located switch may be a sliver shorter than the
    // solver can step (it refuses a stop time at its current time): skipped, as events
    // that close are merged (`EVENT_MERGE_TOL`).
    let sliver = crate::EVENT_MERGE_TOL * opts.t_end.abs();
    let mut fault_applied = false;
    for w in bounds.windows(2) {
        let (a, b) = (w[0], w[1]);
        if b <= a {
            continue;
        }
        let phase = match faulty {
            Some((tf, p, _)) if a >= *tf => p,
            _ => &prep.nominal,
        };
        let sw = phase.switching.as_ref();
        if let Some((tf, p, fault)) = faulty {
            // The first segment of the faulty phase (its start may be a merged event just
            // after the fault time).
            if a >= *tf && !fault_applied {
                fault_applied = true;
                if fault.keep == bgfdi_model::Keep::Coenergy && n > 0 {
                    x = keep_coenergy(prep, p, *tf, &x, &names)?;
                }
            }
        }
        stats.segments += 1;
        let mut ws = phase.sys.workspace();
        // The sample at the segment start (only the very first one is not yet emitted).
        while sink.next < times.len()
            && times.at(sink.next) <= a + 1e-12 * (1.0 + a.abs())
            && times.at(sink.next) < b
        {
            sink.emit(phase, &prep.signals, a, &x, &mut y, &mut u, &mut ws)?;
        }
        let mut t = a;
        while t < b {
            if t > a && b - t <= sliver {
                break;
            }
            let (t_new, x_new) = segment(
                phase,
                sw,
                &prep.signals,
                t,
                b,
                &x,
                opts,
                &mut sink,
                &names,
                &mut stats,
                progress,
            )?;
            t = t_new;
            x = x_new;
            if t < b {
                stats.switches += 1;
                if stats.switches > MAX_SWITCHES {
                    return Err(SimError::Solver {
                        time: t,
                        message: format!("more than {MAX_SWITCHES} switching events of nonsmooth laws (chattering, Zeno behaviour)"),
                        state: state_text(&names, &x),
                        hint: "a law switches back and forth without end (e.g. dry friction `sign(f)` with nothing to hold the element at rest): smooth it (`tanh(f / v0)`), add damping, or add a stiction model".into(),
                    });
                }
            }
        }
    }
    // The last sample (t_end) if rounding left it out.
    if sink.next < times.len() {
        let phase = match faulty {
            Some((tf, p, _)) if opts.t_end >= *tf => p,
            _ => &prep.nominal,
        };
        let mut ws = phase.sys.workspace();
        while sink.next < times.len() {
            sink.emit(
                phase,
                &prep.signals,
                opts.t_end,
                &x,
                &mut y,
                &mut u,
                &mut ws,
            )?;
        }
    }
    Ok(stats)
}

/// The state after a fault that keeps co-energy: each state whose element's effort (C)
/// or flow (I) the fault changes is solved again so that the co-energy variables after
/// the fault equal those before, `c_after(x⁺) = c_before(x⁻)` (Newton's method on the
/// changed states, with a difference Jacobian; exact in one step for linear laws).
fn keep_coenergy(
    prep: &Prepared,
    after: &Phase,
    tf: f64,
    x: &[f64],
    names: &[String],
) -> Result<Vec<f64>, SimError> {
    let n = x.len();
    let mut u = vec![0.0; prep.signals.len()];
    eval_signals(&prep.signals, tf, &mut u);
    let before = &prep.nominal;
    let mut wb = before.sys.workspace();
    let mut wa = after.sys.workspace();
    let mut target = vec![0.0; n];
    before
        .sys
        .coenergy(tf, x, &before.theta, &u, &mut target, &mut wb);
    let mut c = vec![0.0; n];
    let eval = |xx: &[f64], c: &mut [f64], wa: &mut bgfdi_equations::Workspace| {
        after.sys.coenergy(tf, xx, &after.theta, &u, c, wa);
    };
    eval(x, &mut c, &mut wa);
    let changed: Vec<usize> = (0..n)
        .filter(|&i| (c[i] - target[i]).abs() > 1e-15 * (c[i].abs() + target[i].abs()))
        .collect();
    if changed.is_empty() {
        return Ok(x.to_vec());
    }
    let m = changed.len();
    let mut xn = x.to_vec();
    let fail = |why: &str| {
        SimError::Solver {
        time: tf,
        message: format!("the fault keeps co-energy, and the states {} could not be solved for it: {why}", changed.iter().map(|&i| format!("`{}`", names[i])).collect::<Vec<_>>().join(", ")),
        state: state_text(names, x),
        hint: "the faulty law must reach the effort (C) or flow (I) the element had before the fault; use `keep energy` if the state itself should be kept".into(),
    }
    };
    for _ in 0..50 {
        eval(&xn, &mut c, &mut wa);
        let r: Vec<f64> = changed.iter().map(|&i| c[i] - target[i]).collect();
        let scale = changed
            .iter()
            .map(|&i| target[i].abs())
            .fold(0.0f64, f64::max);
        if r.iter().all(|v| v.abs() <= 1e-13 * scale.max(1e-300)) {
            return Ok(xn);
        }
        // Difference Jacobian of the changed co-energies in the changed states.
        let mut jac = nalgebra::DMatrix::zeros(m, m);
        let mut cp = vec![0.0; n];
        for (col, &j) in changed.iter().enumerate() {
            let h = 1e-7 * xn[j].abs().max(1e-7 * scale.max(1e-300)).max(1e-300);
            let mut xp = xn.clone();
            xp[j] += h;
            eval(&xp, &mut cp, &mut wa);
            for (row, &i) in changed.iter().enumerate() {
                jac[(row, col)] = (cp[i] - c[i]) / h;
            }
        }
        let Some(d) = jac.lu().solve(&nalgebra::DVector::from_vec(r)) else {
            return Err(fail(
                "the co-energy does not depend on the state after the fault",
            ));
        };
        for (k, &j) in changed.iter().enumerate() {
            xn[j] -= d[k];
        }
        if xn.iter().any(|v| !v.is_finite()) {
            return Err(fail("Newton's method diverged"));
        }
    }
    Err(fail("Newton's method did not converge in 50 iterations"))
}

/// Integrate from `a` towards `b`; returns early (time past a located switching point, and
/// the state there) when a switching function crosses zero.
#[allow(clippy::too_many_arguments)]
fn segment(
    phase: &Phase,
    sw: Option<&Switching>,
    signals: &[SignalKind],
    a: f64,
    b: f64,
    x0: &[f64],
    opts: &SimOptions,
    sink: &mut Sink,
    names: &[String],
    stats: &mut SimStats,
    progress: &mut dyn FnMut(f64),
) -> Result<(f64, Vec<f64>), SimError> {
    let n = x0.len();
    let sys = &phase.sys;
    // Signals are evaluated left-continuously at the segment end: a step at `b` belongs to
    // the next segment.
    let b_left = b.next_down();
    if n == 0 {
        // A purely algebraic model: nothing to integrate, the outputs are evaluated at
        // each sample (the sample at the end of the run is emitted by `run`).
        let mut w = sys.workspace();
        let mut y = vec![0.0; sys.n_outputs];
        let mut u = vec![0.0; signals.len()];
        let failed = |w: &bgfdi_equations::Workspace| {
            sys.implicit_failure(w).map(|msg| SimError::Solver {
                time: sys.implicit_failure_time(w).unwrap_or(a),
                message: msg,
                state: "(none: the model has no storage)".into(),
                hint: "the unknowns named are solved at every sample (an algebraic loop, or a law used in the causality it is not written in); check that the law is monotone and defined over the range the inputs reach".into(),
            })
        };
        while sink.next < sink.times.len() && sink.times.at(sink.next) < b {
            let ts = sink.times.at(sink.next);
            let emitted = sink.emit(
                phase,
                signals,
                ts.clamp(a, b_left),
                x0,
                &mut y,
                &mut u,
                &mut w,
            );
            // A failed solve of the unknowns at this sample is the cause of whatever the
            // sample's outputs read.
            if let Some(e) = failed(&w) {
                return Err(e);
            }
            emitted?;
        }
        if let Some(e) = failed(&w) {
            return Err(e);
        }
        progress(b);
        return Ok((b, Vec::new()));
    }
    let theta = &phase.theta;
    let clamp = move |t: f64| t.clamp(a, b_left);
    let ws = RefCell::new(sys.workspace());
    let u = RefCell::new(vec![0.0; signals.len()]);
    let jvals = RefCell::new(vec![0.0; sys.jac_pattern.len()]);
    let pattern = sys.jac_pattern.clone();
    let rhs = |x: &[f64], t: f64, dx: &mut [f64]| {
        let mut u = u.borrow_mut();
        eval_signals(signals, clamp(t), &mut u);
        sys.rhs(t, x, theta, &u, dx, &mut ws.borrow_mut());
    };
    // The compiled Jacobian's values at `(x, t)`, evaluated once per point: diffsol's dense
    // path builds the matrix from n products with unit vectors at the same point.
    let jac_at = RefCell::new((f64::NAN, vec![f64::NAN; n]));
    let regularized = std::cell::Cell::new(0usize);
    let jac_values = |x: &[f64], t: f64, use_values: &mut dyn FnMut(&[f64])| {
        let mut vals = jvals.borrow_mut();
        let mut at = jac_at.borrow_mut();
        if at.0.to_bits() != t.to_bits()
            || at.1.iter().zip(x).any(|(a, b)| a.to_bits() != b.to_bits())
        {
            let mut u = u.borrow_mut();
            eval_signals(signals, clamp(t), &mut u);
            let mut w = ws.borrow_mut();
            sys.jacobian(t, x, theta, &u, &mut vals, &mut w);
            if vals.iter().any(|v| !v.is_finite()) {
                regularize(sys, &pattern, t, x, theta, &u, &mut vals, &mut w, false);
                regularized.set(regularized.get() + 1);
            }
            at.0 = t;
            at.1.copy_from_slice(x);
        }
        use_values(&vals);
    };
    let jac_mul = |x: &[f64], t: f64, v: &[f64], jv: &mut [f64]| {
        jac_values(x, t, &mut |vals| {
            jv.iter_mut().for_each(|e| *e = 0.0);
            for (k, &(i, j)) in pattern.iter().enumerate() {
                jv[i] += vals[k] * v[j];
            }
        })
    };
    let n_roots = sw.map(|s| s.n).unwrap_or(1);
    let root_regs = RefCell::new(sw.map(|s| s.tape.registers()).unwrap_or_default());
    let root = |x: &[f64], t: f64, g: &mut [f64]| match sw {
        None => g.iter_mut().for_each(|v| *v = 1.0),
        Some(s) => {
            let mut uu = u.borrow_mut();
            eval_signals(signals, clamp(t), &mut uu);
            let mut w = ws.borrow_mut();
            let inp = sys.load_inputs(t, x, theta, &uu, &mut w);
            s.tape.eval(inp, &mut root_regs.borrow_mut(), g);
        }
    };
    let built = |e: DiffsolError| solver_error(a, x0, names, &e);
    // The chosen method on a built problem, with linear solver `$ls`.
    macro_rules! solve {
        ($problem:expr, $ls:ty) => {{
            let problem = $problem;
            match opts.method {
                Method::Esdirk34 => {
                    let mut s = problem.esdirk34::<$ls>().map_err(built)?;
                    s.config_mut().maximum_number_timesteps = opts.max_steps;
                    drive(&mut s, phase, signals, a, b, sink, names, stats, progress)
                }
                Method::TrBdf2 => {
                    let mut s = problem.tr_bdf2::<$ls>().map_err(built)?;
                    s.config_mut().maximum_number_timesteps = opts.max_steps;
                    drive(&mut s, phase, signals, a, b, sink, names, stats, progress)
                }
                Method::Bdf => {
                    let mut s = problem.bdf::<$ls>().map_err(built)?;
                    s.config_mut().maximum_number_timesteps = opts.max_steps;
                    drive(&mut s, phase, signals, a, b, sink, names, stats, progress)
                }
            }
        }};
    }
    let outcome = if opts.linear_algebra.sparse_for(n) {
        let eqn = SparseOde::new(
            x0,
            &pattern,
            &rhs,
            &jac_mul,
            &jac_values,
            sw.map(|_| &root as StateFn),
            n_roots,
        )
        .map_err(|m| solver_failure(a, x0, names, m, HINT_OTHER))?;
        let problem = OdeBuilder::<SparseM>::new()
            .t0(a)
            .rtol(opts.rtol)
            .atol(vec![opts.atol; n])
            .build_from_eqn(eqn)
            .map_err(built)?;
        solve!(&problem, FaerSparseLU<f64>)
    } else {
        let x_init = x0.to_vec();
        let problem = OdeBuilder::<NalgebraMat<f64>>::new()
            .t0(a)
            .rtol(opts.rtol)
            .atol(vec![opts.atol; n])
            .rhs_implicit(
                |x: &[f64], _p: &[f64], t, dx: &mut [f64]| rhs(x, t, dx),
                |x: &[f64], _p: &[f64], t, v: &[f64], jv: &mut [f64]| jac_mul(x, t, v, jv),
            )
            .init(move |_p, _t, y| y.copy_from_slice(&x_init), n)
            .root(
                |x: &[f64], _p: &[f64], t, g: &mut [f64]| root(x, t, g),
                n_roots,
            )
            .build()
            .map_err(built)?;
        solve!(&problem, NalgebraLU<f64>)
    };
    stats.jacobian_regularized += regularized.get();
    match outcome {
        Err(e) => {
            let w = ws.borrow();
            match sys.implicit_failure(&w) {
                Some(msg) => Err(SimError::Solver {
                    time: sys.implicit_failure_time(&w).unwrap_or(a),
                    message: msg,
                    state: state_text(names, x0),
                    hint: "the unknowns named are solved at every step (an algebraic loop, or a law used in the causality it is not written in); check that the law is monotone and defined over the range the simulation reaches, or write it in the causality the graph needs".into(),
                }),
                None => Err(e),
            }
        }
        ok => ok,
    }
}

/// Replace the non-finite entries of a Jacobian (a law with an infinite slope where it is
/// evaluated: `sqrt` or `|x|^n` with n < 1 at 0).
///
/// Left infinite, they poison the Newton iteration of the implicit methods: the iteration
/// matrix has no usable LU, and ESDIRK34 was seen to step on with the law's term missing
/// (a tank filling past its equilibrium, exit 0). A difference quotient over a tiny step
/// is no better: it is huge, the iteration matrix (reused over several steps) is dominated
/// by it, and the Newton corrections barely move, which the solver takes for convergence
/// (`dq/dt = -300 - cbrt(q)` from 0 integrated as `dq/dt = -300`). For the integrator
/// (`secant == false`) the entry is therefore 0: the singular term is iterated as a fixed
/// point, which converges because its slope is infinite only at the point itself, and the
/// solver's next Jacobian, away from it, is exact. The steady-state solve (`secant`) takes
/// the one-sided difference quotient, towards where the law is defined.
#[allow(clippy::too_many_arguments)]
pub(crate) fn regularize(
    sys: &bgfdi_equations::Compiled,
    pattern: &[(usize, usize)],
    t: f64,
    x: &[f64],
    theta: &[f64],
    u: &[f64],
    vals: &mut [f64],
    ws: &mut bgfdi_equations::Workspace,
    secant: bool,
) {
    let n = x.len();
    let mut f0 = vec![0.0; n];
    sys.rhs(t, x, theta, u, &mut f0, ws);
    let mut cols: Vec<usize> = pattern
        .iter()
        .zip(vals.iter())
        .filter(|(_, v)| !v.is_finite())
        .map(|(&(_, j), _)| j)
        .collect();
    cols.sort_unstable();
    cols.dedup();
    let mut xp = x.to_vec();
    let mut f1 = vec![0.0; n];
    for j in cols {
        let h0 = f64::EPSILON.sqrt() * x[j].abs().max(1e-8);
        let mut col: Option<(f64, Vec<f64>)> = None;
        for h in [h0, -h0] {
            xp[j] = x[j] + h;
            sys.rhs(t, &xp, theta, u, &mut f1, ws);
            if f1.iter().all(|v| v.is_finite()) {
                col = Some((h, f1.clone()));
                break;
            }
        }
        xp[j] = x[j];
        for (k, &(i, jj)) in pattern.iter().enumerate() {
            if jj != j || vals[k].is_finite() {
                continue;
            }
            vals[k] = match &col {
                Some((h, f)) if secant && f0[i].is_finite() => (f[i] - f0[i]) / h,
                _ => 0.0,
            };
        }
    }
}

/// What a failure of the solver most likely means, by its kind (diffsol's typed error).
const HINT_NEWTON: &str = "Newton's method did not converge within a step: a law may have a jump or an infinite slope here (sign, abs, sqrt near 0), or a parameter makes the system very stiff; smooth the law, or check the fault's values";
const HINT_STEP: &str = "the step size collapsed: the model may be too stiff for the tolerances, have a discontinuity the solver cannot cross, or a parameter that makes it blow up; try another integration method or looser tolerances, or check the parameters of the fault";
const HINT_STEPS: &str = "the run needs more steps than the limit allows (`SimOptions::max_steps`): a fast oscillation or chattering law over a long run; raise the limit, shorten the run, or loosen the tolerances";
const HINT_OTHER: &str = "check the model's parameters and the solver tolerances";

/// The hint for a diffsol error, chosen by its variant (not by its text).
fn solver_hint(e: &DiffsolError) -> &'static str {
    use diffsol::error::{NonLinearSolverError as Nl, OdeSolverError as Ode};
    match e {
        DiffsolError::NonLinearSolverError(
            Nl::NewtonMaxIterations
            | Nl::NewtonDiverged
            | Nl::LinesearchFailedMaxIterations
            | Nl::LinesearchFailedMinStep
            | Nl::InitialConditionDidNotConverge
            | Nl::LuSolveFailed,
        )
        | DiffsolError::OdeSolverError(Ode::TooManyNonlinearSolverFailures { .. }) => HINT_NEWTON,
        DiffsolError::OdeSolverError(
            Ode::StepSizeTooSmall { .. } | Ode::TooManyErrorTestFailures { .. },
        ) => HINT_STEP,
        DiffsolError::OdeSolverError(Ode::TooManyTimesteps { .. }) => HINT_STEPS,
        _ => HINT_OTHER,
    }
}

fn solver_error(t: f64, x: &[f64], names: &[String], e: &DiffsolError) -> SimError {
    solver_failure(t, x, names, e.to_string(), solver_hint(e))
}

fn solver_failure(
    t: f64,
    x: &[f64],
    names: &[String],
    message: String,
    hint: &'static str,
) -> SimError {
    SimError::Solver {
        time: t,
        message,
        state: state_text(names, x),
        hint: hint.to_string(),
    }
}

#[allow(clippy::too_many_arguments)]
fn drive<'a, Eqn, S>(
    s: &mut S,
    phase: &Phase,
    signals: &[SignalKind],
    a: f64,
    b: f64,
    sink: &mut Sink,
    names: &[String],
    stats: &mut SimStats,
    progress: &mut dyn FnMut(f64),
) -> Result<(f64, Vec<f64>), SimError>
where
    Eqn: OdeEquations<T = f64> + 'a,
    S: OdeSolverMethod<'a, Eqn>,
{
    let n = names.len();
    let b_left = b.next_down();
    let mut ws = phase.sys.workspace();
    let mut y = vec![0.0; phase.sys.n_outputs];
    let mut u = vec![0.0; signals.len()];
    let mut xs = vec![0.0; n];
    let mut v = s.state().y.clone();
    let cur = |s: &S| -> Vec<f64> { (0..n).map(|i| s.state().y.get_index(i)).collect() };
    if let Err(e) = s.set_stop_time(b) {
        return Err(solver_error(a, &cur(s), names, &e));
    }
    let start_steps = s.get_statistics().number_of_steps;
    let start_fail = s.get_statistics().number_of_error_test_failures;
    let result = 'steps: loop {
        let reason = match s.step() {
            Ok(r) => r,
            Err(e) => {
                let t = s.state().t;
                break Err(solver_error(t, &cur(s), names, &e));
            }
        };
        let t_now = s.state().t;
        progress(t_now);
        let x_now = cur(s);
        if let Some(bad) = x_now.iter().position(|v| !v.is_finite()) {
            break Err(SimError::NonFinite {
                time: t_now,
                what: if x_now[bad].is_nan() { "a state became NaN" } else { "a state became infinite" },
                state: state_text(names, &x_now),
                hint: format!(
                    "state `{}` blew up first: check the parameters (a zero mass or compliance, a huge gain) and the fault's values",
                    names[bad]
                ),
            });
        }
        let until = match reason {
            OdeSolverStopReason::RootFound(tr, _) => tr,
            _ => t_now,
        };
        // Dense output for the samples up to `until` (inclusive at the segment end).
        while sink.next < sink.times.len() {
            let ts = sink.times.at(sink.next);
            let in_range = if matches!(reason, OdeSolverStopReason::TstopReached) {
                ts <= b + 1e-12 * (1.0 + b.abs())
            } else {
                ts <= until
            };
            if !in_range || ts > b + 1e-12 * (1.0 + b.abs()) {
                break;
            }
            if ts >= t_now {
                xs.copy_from_slice(&x_now);
            } else if s.interpolate_inplace(ts, &mut v).is_err() {
                break;
            } else {
                for (i, xv) in xs.iter_mut().enumerate() {
                    *xv = v.get_index(i);
                }
            }
            if let Err(e) = sink.emit(phase, signals, ts.min(b_left), &xs, &mut y, &mut u, &mut ws)
            {
                break 'steps Err(e);
            }
        }
        match reason {
            OdeSolverStopReason::TstopReached => break Ok((b, x_now)),
            OdeSolverStopReason::RootFound(tr, _) => {
                // Restart just past the switching point, from the interpolated state, so
                // that the next step starts on the law's new branch.
                let eps = 1e-12 * (1.0 + tr.abs());
                let t_restart = (tr + eps).min(t_now).min(b);
                let x_r = if t_restart >= t_now {
                    x_now
                } else {
                    match s.interpolate_inplace(t_restart, &mut v) {
                        Ok(()) => (0..n).map(|i| v.get_index(i)).collect(),
                        Err(_) => x_now,
                    }
                };
                break Ok((if t_restart >= b { b } else { t_restart }, x_r));
            }
            OdeSolverStopReason::InternalTimestep => {}
        }
    };
    let st = s.get_statistics();
    stats.steps += st.number_of_steps - start_steps;
    stats.error_test_failures += st.number_of_error_test_failures - start_fail;
    result
}
