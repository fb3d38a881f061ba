//! Property tests of the Diagnostic Bond Graph on random bond graphs (the generator of
//! `crates/sim/tests/properties.rs`, shared by path).
//!
//! For every random graph with sensors whose behavioural equations are explicit:
//!
//! * (g) the DBG is derived or refused with one of the documented problems, never a panic;
//!   every sensor is inverted or compared directly;
//! * (h) **the relations vanish on the behavioural model.** At random states `x` and times
//!   `t`, with the measured values `y = g(t, x)`, their time derivatives along the
//!   trajectory (`dy/dt = ∂g/∂t + ∂g/∂x f`, by a 4-point difference along `(1, f)`), the
//!   signals and their derivatives, and each integrated DBG state set to the behavioural
//!   state of the same element, every residual is zero to 1e-6 of the sum of the absolute
//!   values of its terms. This checks the whole derivation — inversion, derivative
//!   causality, the chain rule, integrated states, direct sensors, signs — against the
//!   independently derived behavioural equations;
//! * (i) the Fault Signature Matrix covers what the relations read: a parameter or sensor
//!   that a residual's expression uses (through lets and integrated states' rates) is in
//!   that residual's signature.
//!
//! The normal suite runs 256 cases; the `#[ignore]`d `dbg_properties_10k` runs 10,000
//! (`BGFDI_PROPTEST_CASES` overrides):
//!
//! ```text
//! cargo test -p bgfdi-diagnosis --release --test properties -- --ignored --nocapture
//! ```
//!
//! `BGFDI_PROPTEST_WHY=1` prints why each skipped case was skipped, and
//! `BGFDI_PROPTEST_SHOW=<problem code>` prints the models refused with that problem.
//! A graph without sensors gets one on its root junction.

#[path = "../../sim/tests/random_graphs/mod.rs"]
mod random_graphs;

use bgfdi_diagnosis::{ComponentKind, DiagnosticBondGraph};
use bgfdi_expr::{Id, Node, Pool};
use bgfdi_model::{Model, Sym};
use proptest::prelude::*;
use proptest::test_runner::TestCaseError;
use rand::{Rng, SeedableRng};
use random_graphs::*;
use std::collections::BTreeSet;

/// Problems a DBG may legitimately be refused with.
const REFUSALS: [&str; 6] = [
    "bgfdi::dbg-conflict",
    "bgfdi::non-invertible",
    "bgfdi::dbg-loop",
    "bgfdi::dbg-derivative",
    "bgfdi::differential-loop",
    "bgfdi::no-sensors",
];

/// Value of every variable of the DBG pool at one point.
struct Point {
    t: f64,
    theta: Vec<f64>,
    lets: Vec<f64>,
    y: Vec<f64>,
    dy: Vec<f64>,
    q: Vec<f64>,
    u: Vec<f64>,
    du: Vec<f64>,
    /// The DBG's numeric unknowns, solved at the point by its compiled block.
    w: Vec<f64>,
}

fn var_value(m: &Model, dbg: &DiagnosticBondGraph, p: &Point, v: u32) -> f64 {
    let v = v as usize;
    let (ns, nq) = (dbg.n_sensors, dbg.integral.len());
    if v < dbg.n_syms {
        return match m.syms[v] {
            Sym::Param(j) => p.theta[j],
            Sym::Let(i) => p.lets[i],
            Sym::Signal(j) => p.u[j],
            Sym::Time => p.t,
            Sym::Pi => std::f64::consts::PI,
            Sym::Sensor(k) => p.y[k],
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
fn terms(pool: &Pool, id: Id) -> Vec<(f64, Id)> {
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
fn reads(m: &Model, dbg: &DiagnosticBondGraph, root: Id) -> (BTreeSet<usize>, BTreeSet<usize>) {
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
                        params.insert(j);
                    }
                    Sym::Let(i) => stack.push(m.lets[i].expr),
                    Sym::Sensor(k) => {
                        sensors.insert(k);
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

/// Count why cases were skipped (printed by `BGFDI_PROPTEST_WHY=1`).
fn why(reason: &str) {
    if std::env::var_os("BGFDI_PROPTEST_WHY").is_some() {
        eprintln!("skip: {reason}");
    }
}

fn dbg_property(g: &Graph, raw: &Raw, tally: &Tally) -> Result<(), TestCaseError> {
    let parse = |text: &str| {
        bgfdi_model::parse_model("random.bg", text)
            .map_err(|d| TestCaseError::fail(format!("does not parse:\n{}", d.render_plain())))
    };
    let mut m = parse(&g.text)?;
    let mut text = g.text.clone();
    if m.sensors.is_empty() {
        // A graph without sensors gets one on its root junction.
        let kw = if raw.junctions[0].one { "Df" } else { "De" };
        text.push_str(&format!("{kw} y_root on j0\n"));
        m = parse(&text)?;
    }
    let Ok(eqs) = bgfdi_equations::derive_equations(&m) else {
        why("no explicit equations");
        tally.skip();
        return Ok(());
    };
    // (g)
    let dbg = match DiagnosticBondGraph::derive(&m) {
        Ok(d) => d,
        Err(e) => {
            for p in &e.problems {
                prop_assert!(
                    REFUSALS.contains(&p.code),
                    "DBG refused with an undocumented problem {}: {}",
                    p.code,
                    p.message
                );
            }
            why(e.problems[0].code);
            if std::env::var_os("BGFDI_PROPTEST_SHOW").is_some_and(|c| c == e.problems[0].code) {
                eprintln!("{text}\n{e}");
            }
            tally.skip();
            return Ok(());
        }
    };
    let c = &dbg.causality;
    let n_inv: usize = c.inverted.values().map(|v| v.len()).sum();
    let n_dir: usize = c.direct.values().map(|v| v.len()).sum();
    prop_assert_eq!(n_inv + n_dir, m.sensors.len());
    if n_dir > 0 {
        tally.direct.set(tally.direct.get() + 1);
    }
    // Integrated DBG states must be behavioural states to be given a value.
    let q_index: Vec<usize> = match dbg
        .integral
        .iter()
        .map(|q| eqs.states.iter().position(|s| s.element == q.element))
        .collect::<Option<Vec<_>>>()
    {
        Some(v) => v,
        None => {
            why("integrated DBG state not a behavioural state");
            tally.skip();
            return Ok(());
        }
    };
    let compiled = eqs.compile();
    let cdbg = dbg.compile(&m);
    let mut ws = compiled.workspace();
    let theta = m.nominal_values();
    let lets: Vec<f64> = {
        let mut vals: Vec<f64> = Vec::new();
        for l in &m.lets {
            let v = m.pool.eval(l.expr, &|v| match m.syms[v as usize] {
                Sym::Param(j) => theta[j],
                Sym::Let(i) => vals[i],
                Sym::Pi => std::f64::consts::PI,
                _ => f64::NAN,
            });
            vals.push(v);
        }
        vals
    };
    let (n, ns, nsig) = (eqs.states.len(), m.sensors.len(), m.signals.len());
    let signals = |t: f64| -> Vec<f64> { m.signals.iter().map(|s| s.kind.value(t)).collect() };
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(raw.points);
    // No relation or rate may hold a NaN constant (an undefined variable the expander met).
    for root in dbg
        .residuals
        .iter()
        .map(|r| r.expr)
        .chain(dbg.integral.iter().map(|q| q.rate))
    {
        // (A NaN branch of an `if` is a law's domain guard, e.g. the inverse of `sqrt`
        // below 0, not an undefined variable.)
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
                prop_assert!(
                    !f64::from_bits(bits).is_nan(),
                    "a NaN in the DBG's relations"
                );
            }
        }
    }
    let mut worst: f64 = 0.0;
    let mut evaluated = 0;
    for _ in 0..4 {
        let t = rng.gen_range(0.1..5.0);
        let x: Vec<f64> = (0..n).map(|_| rng.gen_range(-1.0..1.0)).collect();
        let u = signals(t);
        let mut f = vec![0.0; n];
        compiled.rhs(t, &x, &theta, &u, &mut f, &mut ws);
        let mut y = vec![0.0; ns];
        compiled.outputs(t, &x, &theta, &u, &mut y, &mut ws);
        if !f.iter().chain(&y).all(|v| v.is_finite()) {
            continue;
        }
        // 4-point difference along the trajectory's tangent (1, f) at (t, x).
        let h = 1e-4 / (1.0 + f.iter().fold(0.0_f64, |a, v| a.max(v.abs())));
        let at = |s: f64, ws: &mut bgfdi_equations::Workspace| -> (Vec<f64>, Vec<f64>) {
            let xs: Vec<f64> = x.iter().zip(&f).map(|(a, b)| a + s * b).collect();
            let us = signals(t + s);
            let mut ys = vec![0.0; ns];
            compiled.outputs(t + s, &xs, &theta, &us, &mut ys, ws);
            (ys, us)
        };
        let (y2, u2) = at(2.0 * h, &mut ws);
        let (y1, u1) = at(h, &mut ws);
        let (ym1, um1) = at(-h, &mut ws);
        let (ym2, um2) = at(-2.0 * h, &mut ws);
        let d4 = |a2: f64, a1: f64, m1: f64, m2: f64| (-a2 + 8.0 * a1 - 8.0 * m1 + m2) / (12.0 * h);
        let dy: Vec<f64> = (0..ns).map(|k| d4(y2[k], y1[k], ym1[k], ym2[k])).collect();
        let du: Vec<f64> = (0..nsig)
            .map(|j| d4(u2[j], u1[j], um1[j], um2[j]))
            .collect();
        let q: Vec<f64> = q_index.iter().map(|&i| x[i]).collect();
        if !dy.iter().chain(&du).chain(&u).all(|v| v.is_finite()) {
            continue;
        }
        // The DBG's numeric unknowns at this point, by its compiled Newton block.
        let w: Vec<f64> = match &cdbg.block {
            None => Vec::new(),
            Some(b) => {
                let mut inp: Vec<f64> = vec![t];
                inp.extend(&y);
                inp.extend(&dy);
                inp.extend(&q);
                inp.extend(&theta);
                inp.extend(&u);
                inp.extend(&du);
                inp.extend(std::iter::repeat_n(0.0, b.len()));
                let mut scratch = b.scratch();
                if !b.solve(&mut inp, &mut scratch) {
                    continue;
                }
                inp[inp.len() - b.len()..].to_vec()
            }
        };
        evaluated += 1;
        let p = Point {
            t,
            theta: theta.clone(),
            lets: lets.clone(),
            y,
            dy,
            q,
            u,
            du,
            w,
        };
        // (h)
        for (k, r) in dbg.residuals.iter().enumerate() {
            let val = |id: Id| dbg.pool.eval(id, &|v| var_value(&m, &dbg, &p, v));
            let value = val(r.expr);
            let scale: f64 = terms(&dbg.pool, r.expr)
                .iter()
                .map(|&(_, id)| val(id).abs())
                .sum();
            // Every input is finite here: a NaN is the relation's fault.
            prop_assert!(
                !value.is_nan() && !scale.is_nan(),
                "{} is NaN at t = {t}, x = {x:?}\n{}",
                r.name,
                dbg.arr_text(k)
            );
            if !scale.is_finite() || scale > 1e12 {
                continue;
            }
            let rel = value.abs() / scale.max(1e-12);
            worst = worst.max(if scale > 1e-12 { rel } else { 0.0 });
            prop_assert!(
                value.abs() <= 1e-6 * scale + 1e-12,
                "{} = {value:e} (terms {scale:e}) at t = {t}, x = {x:?}\n{}",
                r.name,
                dbg.arr_text(k)
            );
        }
    }
    if evaluated == 0 {
        why("no finite evaluation point");
        tally.skip();
        return Ok(());
    }
    tally.note(worst);
    // (i)
    for (k, r) in dbg.residuals.iter().enumerate() {
        let (params, sensors) = reads(&m, &dbg, r.expr);
        for comp in &dbg_fsm_components(&m, &dbg) {
            let (name, kind, sig) = comp;
            let read = match kind {
                ComponentKind::Parameter => m.param(name).is_some_and(|j| params.contains(&j)),
                ComponentKind::Sensor => m.sensor(name).is_some_and(|s| sensors.contains(&s)),
            };
            prop_assert!(
                !read || sig[k] == 1,
                "{} reads `{}` but the FSM says {:?}\n{}",
                r.name,
                name,
                sig,
                dbg.arr_text(k)
            );
        }
    }
    tally.check();
    Ok(())
}

fn dbg_fsm_components(
    m: &Model,
    dbg: &DiagnosticBondGraph,
) -> Vec<(String, ComponentKind, Vec<u8>)> {
    bgfdi_diagnosis::FaultSignatureMatrix::derive(m, dbg)
        .components
        .into_iter()
        .map(|c| (c.name, c.kind, c.signature))
        .collect()
}

#[test]
fn dbg_relations_vanish_on_the_behavioural_model() {
    let checked = check("dbg", 256, vec![ANY, INTEGRAL, DERIVATIVE], 6, dbg_property);
    // About 27 % of the cases have explicit behavioural equations and a DBG; a change that
    // makes nearly everything skip must not pass unnoticed.
    assert!(checked >= 40, "only {checked} of 256 cases checked");
}

#[test]
#[ignore]
fn dbg_properties_10k() {
    let cases = cases_10k();
    let checked = check(
        "dbg",
        cases,
        vec![ANY, INTEGRAL, DERIVATIVE],
        8,
        dbg_property,
    );
    assert!(
        checked as u32 >= cases / 10,
        "only {checked} of {cases} cases checked"
    );
}
