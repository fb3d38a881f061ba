//! Point evaluation of a Diagnostic Bond Graph's relations on the behavioural model, shared
//! by `properties.rs` (property (h) and (i), at random states) and `textbook_dbg.rs` (at
//! simulated states of the textbook suite).
//!
//! At a time `t` and a behavioural state `x`:
//!
//! * the measured values are the compiled outputs `y = g(t, x)`;
//! * their time derivatives along the trajectory, `dy/dt = ∂g/∂t + ∂g/∂x f`, are a 4-point
//!   difference along the tangent `(1, f(t, x))`, with the step
//!   `h = min(1e-4 max(1, max |x|) / max(1, max |f|), 1e-3)`; the signal derivatives are the same difference of the
//!   signals;
//! * each integrated DBG state is the behavioural state of the same element;
//! * the DBG's numeric unknowns are solved by its compiled Newton block (zero start);
//!
//! and each residual is evaluated in the DBG pool with the size of its additive terms (the
//! scale its value is judged against).

use bgfdi_diagnosis::{CompiledDbg, ComponentKind, DiagnosticBondGraph, FaultSignatureMatrix};
use bgfdi_equations::{Compiled, Equations, Workspace};
use bgfdi_expr::{Id, Node, Pool};
use bgfdi_model::{Model, Sym};
use std::collections::BTreeSet;

/// Value of every variable of the DBG pool at one point.
pub struct Point {
    pub t: f64,
    pub theta: Vec<f64>,
    pub lets: Vec<f64>,
    pub y: Vec<f64>,
    pub dy: Vec<f64>,
    pub q: Vec<f64>,
    pub u: Vec<f64>,
    pub du: Vec<f64>,
    /// The DBG's numeric unknowns, solved at the point by its compiled block.
    pub w: Vec<f64>,
}

/// The value of DBG pool variable `v` at `p`.
pub fn var_value(m: &Model, dbg: &DiagnosticBondGraph, p: &Point, v: u32) -> f64 {
    let v = v as usize;
    let (ns, nq) = (dbg.n_sensors, dbg.integral.len());
    if v < dbg.n_syms {
        return match m.syms[v] {
            Sym::Param(j) => p.theta[j.index()],
            Sym::Let(i) => p.lets[i.index()],
            Sym::Signal(j) => p.u[j.index()],
            Sym::Time => p.t,
            Sym::Pi => std::f64::consts::PI,
            Sym::Sensor(k) => p.y[k.index()],
            Sym::Local(_) | Sym::State(_) | Sym::Effort(_) | Sym::Flow(_) => f64::NAN,
        };
    }
    let r = v - dbg.n_syms;
    if r < ns {
        p.y[r]
    } else if r < 2 * ns {
        p.dy[r - ns]
    } else if r < 2 * ns + nq {
        p.q[r - 2 * ns]
    } else if r < 2 * ns + nq + p.du.len() {
        p.du[r - 2 * ns - nq]
    } else {
        p.w[r - 2 * ns - nq - p.du.len()]
    }
}

/// The additive terms of `id` (through `+`, `-` and unary minus), with signs.
pub fn terms(pool: &Pool, id: Id) -> Vec<(f64, Id)> {
    let mut out = Vec::new();
    let mut stack = vec![(1.0, id)];
    while let Some((s, id)) = stack.pop() {
        match pool.node(id) {
            Node::Add(a, b) => {
                stack.push((s, a));
                stack.push((s, b));
            }
            Node::Sub(a, b) => {
                stack.push((s, a));
                stack.push((-s, b));
            }
            Node::Neg(a) => stack.push((-s, a)),
            _ => out.push((s, id)),
        }
    }
    out
}

/// Everything a residual reads: model symbols (lets expanded), sensor values and their
/// derivatives, and — through each integrated state — what its rate reads.
pub fn reads(m: &Model, dbg: &DiagnosticBondGraph, root: Id) -> (BTreeSet<usize>, BTreeSet<usize>) {
    let (ns, nq) = (dbg.n_sensors, dbg.integral.len());
    let mut params = BTreeSet::new();
    let mut sensors = BTreeSet::new();
    let mut seen = BTreeSet::new();
    let mut stack = vec![root];
    while let Some(id) = stack.pop() {
        for v in dbg.pool.vars(id) {
            if !seen.insert(v) {
                continue;
            }
            let v = v as usize;
            if v < dbg.n_syms {
                match m.syms[v] {
                    Sym::Param(j) => {
                        params.insert(j.index());
                    }
                    Sym::Let(i) => stack.push(m.lets[i].expr),
                    Sym::Sensor(k) => {
                        sensors.insert(k.index());
                    }
                    _ => {}
                }
                continue;
            }
            let r = v - dbg.n_syms;
            if r < 2 * ns {
                sensors.insert(r % ns);
            } else if r < 2 * ns + nq {
                stack.push(dbg.integral[r - 2 * ns].rate);
            }
        }
    }
    (params, sensors)
}

/// The components of the Fault Signature Matrix: name, kind, signature.
pub fn fsm_components(
    m: &Model,
    dbg: &DiagnosticBondGraph,
) -> Vec<(String, ComponentKind, Vec<u8>)> {
    FaultSignatureMatrix::derive(m, dbg)
        .components
        .into_iter()
        .map(|c| (c.name, c.kind, c.signature))
        .collect()
}

/// Where the Fault Signature Matrix misses what a relation reads: for each residual and
/// each component (parameter or sensor) its expression uses (through lets and integrated
/// states' rates) but whose signature has a 0 for that residual, a message. Empty when the
/// FSM covers every relation.
pub fn fsm_misses(m: &Model, dbg: &DiagnosticBondGraph) -> Vec<String> {
    let comps = fsm_components(m, dbg);
    let mut out = Vec::new();
    for (k, r) in dbg.residuals.iter().enumerate() {
        let (params, sensors) = reads(m, dbg, r.expr);
        for (name, kind, sig) in &comps {
            let read = match kind {
                ComponentKind::Parameter => {
                    m.param(name).is_some_and(|j| params.contains(&j.index()))
                }
                ComponentKind::Sensor => {
                    m.sensor(name).is_some_and(|s| sensors.contains(&s.index()))
                }
            };
            if read && sig[k] != 1 {
                out.push(format!(
                    "{} reads `{}` but the FSM says {:?}\n{}",
                    r.name,
                    name,
                    sig,
                    dbg.arr_text(k)
                ));
            }
        }
    }
    out
}

/// The values of the model's lets at parameter values `theta`.
pub fn let_values(m: &Model, theta: &[f64]) -> Vec<f64> {
    let mut vals: Vec<f64> = Vec::new();
    for l in &m.lets {
        let v = m.pool.eval(l.expr, &|v| match m.syms[v as usize] {
            Sym::Param(j) => theta[j.index()],
            Sym::Let(i) => vals[i.index()],
            Sym::Pi => std::f64::consts::PI,
            _ => f64::NAN,
        });
        vals.push(v);
    }
    vals
}

/// Whether a relation or an integrated state's rate holds a NaN constant (an undefined
/// variable the expander met). A NaN branch of an `if` is a law's domain guard (e.g. the
/// inverse of `sqrt` below 0), not an undefined variable, and does not count.
pub fn has_nan_constant(dbg: &DiagnosticBondGraph) -> bool {
    for root in dbg
        .residuals
        .iter()
        .map(|r| r.expr)
        .chain(dbg.integral.iter().map(|q| q.rate))
    {
        let guards: BTreeSet<Id> = dbg
            .pool
            .reachable(&[root])
            .into_iter()
            .filter_map(|id| match dbg.pool.node(id) {
                Node::Call3(bgfdi_expr::Func::If, _, _, b) => Some(b),
                _ => None,
            })
            .collect();
        for id in dbg.pool.reachable(&[root]) {
            if guards.contains(&id) {
                continue;
            }
            if let Node::Num(bits) = dbg.pool.node(id) {
                if f64::from_bits(bits).is_nan() {
                    return true;
                }
            }
        }
    }
    false
}

/// Why a DBG's relations cannot be evaluated on the behavioural model.
pub const NOT_A_BEHAVIOURAL_STATE: &str = "integrated DBG state not a behavioural state";

/// The behavioural model (compiled) and the DBG (compiled), ready to be evaluated at
/// points `(t, x)`.
pub struct Evaluator<'a> {
    pub m: &'a Model,
    pub dbg: &'a DiagnosticBondGraph,
    pub compiled: Compiled,
    pub cdbg: CompiledDbg,
    pub ws: Workspace,
    pub theta: Vec<f64>,
    pub lets: Vec<f64>,
    /// `q_index[i]`: the behavioural state of the element of integrated DBG state `i`.
    pub q_index: Vec<usize>,
}

impl<'a> Evaluator<'a> {
    /// Compile both at the nominal parameters; refused ([`NOT_A_BEHAVIOURAL_STATE`]) when
    /// an integrated DBG state is not a behavioural state (it could not be given a value).
    pub fn new(
        m: &'a Model,
        eqs: &Equations,
        dbg: &'a DiagnosticBondGraph,
    ) -> Result<Evaluator<'a>, &'static str> {
        let q_index: Vec<usize> = dbg
            .integral
            .iter()
            .map(|q| eqs.states.iter().position(|s| s.element == q.element))
            .collect::<Option<Vec<_>>>()
            .ok_or(NOT_A_BEHAVIOURAL_STATE)?;
        let compiled = eqs.compile();
        let cdbg = dbg.compile(m);
        let ws = compiled.workspace();
        let theta = m.nominal_values();
        let lets = let_values(m, &theta);
        Ok(Evaluator {
            m,
            dbg,
            compiled,
            cdbg,
            ws,
            theta,
            lets,
            q_index,
        })
    }

    /// The signal values at `t`.
    pub fn signals(&self, t: f64) -> Vec<f64> {
        self.m.signals.iter().map(|s| s.kind.value(t)).collect()
    }

    /// Every DBG pool variable at `(t, x)` (see the module documentation); `None` where
    /// `f`, `y`, `dy`, the signals or their derivatives are not finite, or where the
    /// DBG's Newton block fails.
    pub fn point(&mut self, t: f64, x: &[f64]) -> Option<Point> {
        let n = x.len();
        let ns = self.m.sensors.len();
        let nsig = self.m.signals.len();
        let u = self.signals(t);
        let theta = &self.theta;
        let compiled = &self.compiled;
        let ws = &mut self.ws;
        let mut f = vec![0.0; n];
        compiled.rhs(t, x, theta, &u, &mut f, ws);
        let mut y = vec![0.0; ns];
        compiled.outputs(t, x, theta, &u, &mut y, ws);
        if !f.iter().chain(&y).all(|v| v.is_finite()) {
            return None;
        }
        // 4-point difference along the trajectory's tangent (1, f) at (t, x). The step
        // scales with the states' magnitude over their rates' (a state of 1e5 moving at
        // 1e2 needs a longer step than one of 1 for the difference to keep its digits),
        // capped at 1 ms so that fast input signals stay resolved.
        let xmax = x.iter().fold(1.0_f64, |a, v| a.max(v.abs()));
        let fmax = f.iter().fold(1.0_f64, |a, v| a.max(v.abs()));
        let h = (1e-4 * xmax / fmax).min(1e-3);
        let m = self.m;
        let signals = |t: f64| -> Vec<f64> { m.signals.iter().map(|s| s.kind.value(t)).collect() };
        let mut at = |s: f64| -> (Vec<f64>, Vec<f64>) {
            let xs: Vec<f64> = x.iter().zip(&f).map(|(a, b)| a + s * b).collect();
            let us = signals(t + s);
            let mut ys = vec![0.0; ns];
            compiled.outputs(t + s, &xs, theta, &us, &mut ys, ws);
            (ys, us)
        };
        let (y2, u2) = at(2.0 * h);
        let (y1, u1) = at(h);
        let (ym1, um1) = at(-h);
        let (ym2, um2) = at(-2.0 * h);
        let d4 = |a2: f64, a1: f64, m1: f64, m2: f64| (-a2 + 8.0 * a1 - 8.0 * m1 + m2) / (12.0 * h);
        let dy: Vec<f64> = (0..ns).map(|k| d4(y2[k], y1[k], ym1[k], ym2[k])).collect();
        let du: Vec<f64> = (0..nsig)
            .map(|j| d4(u2[j], u1[j], um1[j], um2[j]))
            .collect();
        let q: Vec<f64> = self.q_index.iter().map(|&i| x[i]).collect();
        if !dy.iter().chain(&du).chain(&u).all(|v| v.is_finite()) {
            return None;
        }
        // The DBG's numeric unknowns at this point, by its compiled Newton block.
        let w: Vec<f64> = match &self.cdbg.block {
            None => Vec::new(),
            Some(b) => {
                let mut inp: Vec<f64> = vec![t];
                inp.extend(&y);
                inp.extend(&dy);
                inp.extend(&q);
                inp.extend(theta);
                inp.extend(&u);
                inp.extend(&du);
                inp.extend(std::iter::repeat_n(0.0, b.len()));
                let mut scratch = b.scratch();
                if !b.solve(&mut inp, &mut scratch) {
                    return None;
                }
                inp[inp.len() - b.len()..].to_vec()
            }
        };
        Some(Point {
            t,
            theta: theta.clone(),
            lets: self.lets.clone(),
            y,
            dy,
            q,
            u,
            du,
            w,
        })
    }

    /// Residual `k` at `p`: its value and the sum of the absolute values of its additive
    /// terms.
    pub fn residual(&self, k: usize, p: &Point) -> (f64, f64) {
        let (m, dbg) = (self.m, self.dbg);
        let val = |id: Id| dbg.pool.eval(id, &|v| var_value(m, dbg, p, v));
        let expr = dbg.residuals[k].expr;
        let value = val(expr);
        let scale: f64 = terms(&dbg.pool, expr)
            .iter()
            .map(|&(_, id)| val(id).abs())
            .sum();
        (value, scale)
    }
}
