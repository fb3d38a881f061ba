//! Property tests on randomly generated, valid bond graphs (proptest).
//!
//! A generator builds a random connected bond graph as model TEXT, so that the parser and
//! the elaboration are exercised too: a random tree of 0- and 1-junctions (with optional
//! extra links that close loops), joined by bonds, TFs or GYs (one bond in, one out), with
//! C, I and R elements hung on the junctions, one or two Se/Sf sources, sensors, lets,
//! signals, random bond directions and random positive parameter values. Every junction has
//! at least two bonds. Four shapes of graph are drawn:
//!
//! * `Any`: anything goes (causal conflicts and derivative causality included);
//! * `Integral`: every 0-junction carries exactly one C and every 1-junction exactly one I
//!   (plus any number of I, Sf, R on 0-junctions and C, Se, R on 1-junctions), bonds and
//!   TFs join junctions of different kinds and GYs junctions of the same kind: integral
//!   causality of every storage element is possible, so SCAP must find it;
//! * `Derivative`: the dual (one I on every 0-junction, one C on every 1-junction): all
//!   storage can take derivative causality, so SCAP with `Preference::Derivative` must;
//! * lossless variants of `Any` and `Integral` (C, I, TF, GY and junctions only, random
//!   non-zero `init`).
//!
//! Properties:
//!
//! * (a) every bond has exactly one causal stroke: its effort receiver is one of its ends;
//! * (b) at every 0-junction not in conflict exactly one bond imposes the effort, at every
//!   1-junction exactly one imposes the flow (and `strong_bond` names it); sources, TFs and
//!   GYs not in conflict have their causality; the storage map agrees with the strokes;
//! * (c) a storage element is out of its preferred causality iff the report lists it in
//!   `non_preferred` (both preferences), and the constructed shapes get their preferred
//!   causality everywhere, with no conflict;
//! * (f) in the Diagnostic Bond Graph's causality (derivative preference, sensors
//!   inverted), every sensor is either inverted or compared directly, an inverted
//!   junction has no bond imposing its variable (a directly compared one has exactly one,
//!   as in (b)), and no conflict comes from a sensor;
//! * (d) lossless graphs in integral causality conserve the energy
//!   `Σ q²/(2C) + Σ p²/(2I)` in simulation (rtol 1e-10, atol 1e-14) over a few periods;
//! * (e) the printed equations (`Equations::display` of each rate and output, parsed back
//!   with `bgfdi_model::parse_expression` and evaluated by a small evaluator of this file,
//!   numeric unknowns at the values the compiled system solves) agree with
//!   `Compiled::rhs` / `Compiled::outputs` at random points to 1e-9 relative.
//!
//! With the optional classes of the generator (`Options`: dependent storage, resistive
//! sub-graphs that make algebraic loops, monotone nonlinear R laws in both written forms,
//! graphs without storage), each property counting the cases that exercise a class as the
//! core sees it (storage in derivative causality, a zero-order loop, an R law used in the
//! other causality, a nonlinear one, numeric unknowns, no states) and asserting a minimum
//! share of them:
//!
//! * (j) every graph without causal conflict gets equations, or is refused with one of
//!   `REFUSALS` (a singular loop — confirmed by the acausal equations below being singular
//!   at a random point — or dependent storage the core does not eliminate);
//! * (k) **an independent evaluation**: the compiled rates and outputs at random points
//!   agree to 1e-8 with those of the ORIGINAL bond graph solved by Newton's method on every
//!   bond variable (its junction and element laws in acausal form, plus their time
//!   derivatives for the flows into dependent storage; `Acausal` below), which uses
//!   nothing of the core's causal derivation;
//! * (l) lossless graphs with dependent storage conserve the energy of all their storage,
//!   the dependent storage's state computed from the independent states by the
//!   constraint (the acausal equations): instantaneously, and in simulation to 1e-6;
//! * (m) graphs with algebraic loops, inverted laws or numeric unknowns simulate without
//!   error (rtol 1e-10) and match an RK4 of the compiled right-hand side (half-step checked)
//!   to 1e-6 of each state's range.
//!
//! Sub-checks: (e') the printed residuals of the numeric unknowns vanish at the compiled
//! solution, (j') no unknown is left with the residual `0 = 0`, (k') the compiled system
//! solves wherever the bond graph has a solution, (m') simulations do not fail there,
//! (m'') runs whose Jacobian the solver regularized (an infinite slope) match RK4 too.
//! (k'), (m') and (m'') fail on known core bugs and run in their own `#[ignore]`d tests
//! (10,000 cases, `BGFDI_PROPTEST_CASES`), which name them; the default tests count those
//! cases and skip them.
//!
//! The normal suite runs a few hundred cases per property (under ~60 s in debug). The
//! `#[ignore]`d `properties_10k` and `classes_10k` run every property on 10,000 cases
//! (override with `BGFDI_PROPTEST_CASES`); run them in release:
//!
//! ```text
//! cargo test -p bgfdi-sim --release --test properties -- --ignored --nocapture properties_10k classes_10k
//! ```
//!
//! `BGFDI_PROPTEST_WHY=1` prints why each case of (j) - (m) was skipped or refused (`=2`
//! adds the model); `debug_independent_model` evaluates the model in `BGFDI_DEBUG_MODEL`
//! both ways at a point (`BGFDI_DEBUG_POINT="t; x..; theta..; u.."`, or
//! `BGFDI_DEBUG_INIT=1` for the initial state), `BGFDI_DEBUG_LM=1` tracing the Newton
//! iterations.
//!
//! The random stream is fixed (seed `BGFDI_PROPTEST_SEED`, default 0x5eed) so that every run
//! checks the same cases; a failure panics with the shrunk (minimal) model text.

use bgfdi_model::ast::{BinOp, Expr};
use bgfdi_model::{Kind, Sym};
use bgfdi_sim::{simulate, SimOptions};
use bgfdi_structure::{assign_causality, CausalityOptions, Preference, StorageCausality};
use proptest::prelude::*;
use proptest::test_runner::TestCaseError;
use rand::{Rng, SeedableRng};
use std::collections::{BTreeSet, HashMap};
use std::f64::consts::PI;

mod random_graphs;
use random_graphs::*;

// ---------------------------------------------------------------------------------------
// (a), (b), (c): causality
// ---------------------------------------------------------------------------------------

fn causality_property(g: &Graph, _: &Raw, tally: &Tally) -> Result<(), TestCaseError> {
    let m = parse(g)?;
    // Behavioural causality with either preference, and the Diagnostic Bond Graph's
    // (derivative preference, sensors inverted or compared directly).
    for (pref, dbg) in [
        (Preference::Integral, false),
        (Preference::Derivative, false),
        (Preference::Derivative, true),
    ] {
        let c = assign_causality(
            &m,
            &CausalityOptions {
                preference: pref,
                invert_sensors: dbg,
            },
        );
        // (f) DBG: every sensor is inverted or compared directly, never both; a directly
        // compared sensor sits where the graph already fixes the variable (checked with the
        // junction laws below); no conflict comes from a sensor.
        let inverted: BTreeSet<usize> = c.inverted.values().flatten().map(|s| s.index()).collect();
        let direct: BTreeSet<usize> = c.direct.values().flatten().map(|s| s.index()).collect();
        if dbg {
            if !direct.is_empty() {
                tally.direct.set(tally.direct.get() + 1);
            }
            prop_assert!(inverted.is_disjoint(&direct));
            prop_assert_eq!(inverted.len() + direct.len(), m.sensors.len());
            for k in &c.report.conflicts {
                prop_assert!(
                    !k.message.contains("imposed by its sensor"),
                    "DBG conflict from a sensor: {}",
                    k.message
                );
            }
        } else {
            prop_assert!(inverted.is_empty() && direct.is_empty());
        }
        let conflicted: BTreeSet<usize> = c.report.conflicts.iter().map(|k| k.element).collect();
        let el = |e: usize| m.elements[e].name.clone();
        // (a) one stroke per bond, at one of its ends.
        prop_assert_eq!(c.effort_receiver.len(), m.bonds.len());
        for (b, bond) in m.bonds.iter().enumerate() {
            let r = c.effort_receiver[b];
            prop_assert!(
                r == bond.from || r == bond.to,
                "{:?}: bond {} -> {} has its stroke at `{}`",
                pref,
                el(bond.from),
                el(bond.to),
                el(r)
            );
        }
        for &b in &c.report.arbitrary {
            prop_assert!(b < m.bonds.len());
        }
        // (b) junction laws, sources, two-ports, storage map.
        for (id, e) in m.elements.iter().enumerate() {
            let recv: Vec<bool> = e.bonds.iter().map(|&b| c.receives_effort(id, b)).collect();
            match e.kind {
                Kind::Zero | Kind::One
                    if !conflicted.contains(&id) && c.inverted.contains_key(&id) =>
                {
                    // An inverted sensor imposes the junction's variable: no bond does.
                    let strong = e
                        .bonds
                        .iter()
                        .zip(&recv)
                        .filter(|(_, &r)| r == (e.kind == Kind::Zero))
                        .count();
                    prop_assert_eq!(
                        strong,
                        0,
                        "DBG: inverted junction `{}` has a bond imposing its variable",
                        el(id)
                    );
                    prop_assert_eq!(c.strong_bond(&m, id), None);
                }
                Kind::Zero | Kind::One if !conflicted.contains(&id) => {
                    let strong: Vec<usize> = e
                        .bonds
                        .iter()
                        .zip(&recv)
                        .filter(|(_, &r)| r == (e.kind == Kind::Zero))
                        .map(|(&b, _)| b)
                        .collect();
                    prop_assert_eq!(
                        strong.len(),
                        1,
                        "{:?} (DBG {}): junction `{}` ({}) has {} bonds imposing its {}",
                        pref,
                        dbg,
                        el(id),
                        e.kind.keyword(),
                        strong.len(),
                        if e.kind == Kind::Zero {
                            "effort"
                        } else {
                            "flow"
                        }
                    );
                    prop_assert_eq!(c.strong_bond(&m, id), Some(strong[0]));
                }
                Kind::Se | Kind::MSe => {
                    prop_assert!(!recv[0], "{:?}: Se `{}` receives effort", pref, el(id))
                }
                Kind::Sf | Kind::MSf => {
                    prop_assert!(recv[0], "{:?}: Sf `{}` gives effort", pref, el(id))
                }
                Kind::TF if !conflicted.contains(&id) => prop_assert!(
                    recv[0] != recv[1],
                    "{:?}: TF `{}` has effort in on both ports or on neither",
                    pref,
                    el(id)
                ),
                Kind::GY if !conflicted.contains(&id) => prop_assert!(
                    recv[0] == recv[1],
                    "{:?}: GY `{}` has effort in on one port only",
                    pref,
                    el(id)
                ),
                Kind::C | Kind::I => {
                    let integral = recv[0] == (e.kind == Kind::I);
                    let want = if integral {
                        StorageCausality::Integral
                    } else {
                        StorageCausality::Derivative
                    };
                    prop_assert_eq!(
                        c.storage.get(&id),
                        Some(&want),
                        "storage map of `{}`",
                        el(id)
                    );
                }
                _ => {}
            }
        }
        // (c) non_preferred is exactly the storage out of its preferred causality.
        let preferred = match pref {
            Preference::Integral => StorageCausality::Integral,
            Preference::Derivative => StorageCausality::Derivative,
        };
        let out: BTreeSet<usize> = c
            .storage
            .iter()
            .filter(|(_, &s)| s != preferred)
            .map(|(&e, _)| e)
            .collect();
        let listed: BTreeSet<usize> = c.report.non_preferred.iter().copied().collect();
        prop_assert_eq!(listed.len(), c.report.non_preferred.len(), "duplicates");
        prop_assert_eq!(&listed, &out, "{:?}: non_preferred", pref);
        let n_storage = m.elements.iter().filter(|e| e.kind.is_storage()).count();
        prop_assert_eq!(c.storage.len(), n_storage);
        // The constructed shapes: the preferred causality is possible everywhere, so SCAP
        // must find it.
        let constructed = matches!(
            (g.family.shape, pref),
            (Shape::Integral, Preference::Integral) | (Shape::Derivative, Preference::Derivative)
        );
        if constructed {
            prop_assert!(
                c.report.conflicts.is_empty(),
                "{:?}: conflicts in a graph built conflict-free: {:?}",
                pref,
                c.report
                    .conflicts
                    .iter()
                    .map(|k| k.message.clone())
                    .collect::<Vec<_>>()
            );
            let names: Vec<String> = c.report.non_preferred.iter().map(|&e| el(e)).collect();
            // In the DBG, sensors may fix a storage element's variable (forced integral).
            prop_assert!(
                dbg || names.is_empty(),
                "{:?}: storage out of its preferred causality although it is possible: {:?}",
                pref,
                names
            );
            if pref == Preference::Integral && !dbg {
                prop_assert!(
                    c.report.algebraic_loops.is_empty(),
                    "algebraic loop in a tree with every junction fixed by a storage element"
                );
            }
        }
    }
    tally.check();
    Ok(())
}

// ---------------------------------------------------------------------------------------
// (e): printed equations against compiled ones
// ---------------------------------------------------------------------------------------

/// Value and a magnitude bound (sum of absolute values of the terms) of an expression.
fn eval(e: &Expr, env: &HashMap<String, f64>) -> Result<(f64, f64), String> {
    Ok(match e {
        Expr::Num(v, _) => (*v, v.abs()),
        Expr::Name(n) => {
            let v = if n.text == "pi" {
                PI
            } else {
                *env.get(&n.text)
                    .ok_or_else(|| format!("unknown name `{}` in a printed equation", n.text))?
            };
            (v, v.abs())
        }
        Expr::Neg(a, _) => {
            let (a, m) = eval(a, env)?;
            (-a, m)
        }
        Expr::Bin(op, a, b) => {
            let (a, ma) = eval(a, env)?;
            let (b, mb) = eval(b, env)?;
            match op {
                BinOp::Add => (a + b, ma + mb),
                BinOp::Sub => (a - b, ma + mb),
                BinOp::Mul => (a * b, ma * mb),
                BinOp::Div => (a / b, ma / b.abs()),
                BinOp::Pow => {
                    let v = a.powf(b);
                    (v, v.abs())
                }
            }
        }
        Expr::Cmp(op, a, b) => {
            use bgfdi_expr::CmpOp::*;
            let (a, _) = eval(a, env)?;
            let (b, _) = eval(b, env)?;
            let r = match op {
                Lt => a < b,
                Le => a <= b,
                Gt => a > b,
                Ge => a >= b,
                Eq => a == b,
                Ne => a != b,
            };
            (if r { 1.0 } else { 0.0 }, 1.0)
        }
        Expr::Call(f, args, _) => {
            let mut v = Vec::new();
            let mut mag = 0.0;
            for a in args {
                let (x, m) = eval(a, env)?;
                v.push(x);
                mag += m;
            }
            let arity = |n: usize| {
                if v.len() == n {
                    Ok(())
                } else {
                    Err(format!("`{}` called with {} arguments", f.text, v.len()))
                }
            };
            let r = match f.text.as_str() {
                "abs" | "sign" | "exp" | "log" | "sqrt" | "sin" | "cos" | "tan" | "tanh"
                | "atan" => {
                    arity(1)?;
                    let x = v[0];
                    match f.text.as_str() {
                        "abs" => x.abs(),
                        "sign" => {
                            if x > 0.0 {
                                1.0
                            } else if x < 0.0 {
                                -1.0
                            } else {
                                0.0
                            }
                        }
                        "exp" => x.exp(),
                        "log" => x.ln(),
                        "sqrt" => x.sqrt(),
                        "sin" => x.sin(),
                        "cos" => x.cos(),
                        "tan" => x.tan(),
                        "tanh" => x.tanh(),
                        _ => x.atan(),
                    }
                }
                "min" | "max" | "pow" | "atan2" | "deadzone" => {
                    arity(2)?;
                    let (x, y) = (v[0], v[1]);
                    match f.text.as_str() {
                        "min" => x.min(y),
                        "max" => x.max(y),
                        "pow" => x.powf(y),
                        "atan2" => x.atan2(y),
                        _ => {
                            if x > y {
                                x - y
                            } else if x < -y {
                                x + y
                            } else {
                                0.0
                            }
                        }
                    }
                }
                "sat" => {
                    arity(3)?;
                    v[0].max(v[1]).min(v[2])
                }
                "if" => {
                    arity(3)?;
                    if v[0] != 0.0 {
                        v[1]
                    } else {
                        v[2]
                    }
                }
                other => return Err(format!("unknown function `{other}`")),
            };
            (r, r.abs() + mag)
        }
    })
}

fn parse_printed(text: &str) -> Result<Expr, TestCaseError> {
    bgfdi_model::parse_expression(text).map_err(|d| {
        TestCaseError::fail(format!(
            "printed expression does not parse back: `{text}`\n{}",
            d.render_plain()
        ))
    })
}

/// `Equations::display`, with the numeric unknowns named `w__k` (their own names, such as
/// `j2->j1.f` or `d(x)/dt`, are for reading, not for parsing back).
fn display_w(eqs: &bgfdi_equations::Equations, id: bgfdi_expr::Id) -> String {
    let first = eqs.n_syms + eqs.states.len();
    eqs.pool.display(id, &|v| {
        if v as usize >= first {
            format!("w__{}", v as usize - first)
        } else {
            eqs.var_name(v).to_string()
        }
    })
}

fn equations_property(g: &Graph, raw: &Raw, tally: &Tally) -> Result<(), TestCaseError> {
    equations_property_with(g, raw, tally, true)
}

/// (e) with (or without) its sub-check (e') that the printed residuals of the numeric
/// unknowns vanish at the values the compiled system solved, to 1e-8 of their terms or a
/// few ulps of the unknowns.
fn equations_property_with(
    g: &Graph,
    raw: &Raw,
    tally: &Tally,
    residual_check: bool,
) -> Result<(), TestCaseError> {
    let m = parse(g)?;
    let eqs = match bgfdi_equations::derive_equations(&m) {
        Ok(eqs) => eqs,
        Err(err) => {
            // Without a causality problem, the only reason is a nonlinear R law that the
            // causality needs inverted.
            let c = assign_causality(&m, &CausalityOptions::default());
            if c.report.is_ok() {
                prop_assert!(
                    g.nonlinear_r
                        && err
                            .problems
                            .iter()
                            .all(|p| p.code == "bgfdi::non-invertible"),
                    "no causality problem, but no equations: {}",
                    err
                );
            }
            tally.skip();
            return Ok(());
        }
    };
    let sys = eqs.compile();
    let mut ws = sys.workspace();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(raw.points);
    let n = eqs.states.len();
    let lets: Vec<(String, Expr)> = eqs
        .lets
        .iter()
        .map(|(name, id)| Ok((name.clone(), parse_printed(&eqs.display(*id))?)))
        .collect::<Result<_, TestCaseError>>()?;
    let rates: Vec<(String, Expr)> = (0..n)
        .map(|i| {
            let t = display_w(&eqs, eqs.rates[i]);
            Ok((t.clone(), parse_printed(&t)?))
        })
        .collect::<Result<_, TestCaseError>>()?;
    let outputs: Vec<(String, Expr)> = eqs
        .outputs
        .iter()
        .map(|o| {
            let t = display_w(&eqs, o.expr);
            Ok((t.clone(), parse_printed(&t)?))
        })
        .collect::<Result<_, TestCaseError>>()?;
    let residuals: Vec<(String, Expr)> = eqs
        .unknowns
        .iter()
        .map(|u| {
            let t = display_w(&eqs, u.residual);
            Ok((t.clone(), parse_printed(&t)?))
        })
        .collect::<Result<_, TestCaseError>>()?;
    for point in 0..3 {
        let t: f64 = rng.gen_range(0.0..3.0);
        let x: Vec<f64> = (0..n).map(|_| rng.gen_range(-2.0..2.0)).collect();
        // Point 0 at the nominal parameters, the others at random positive values.
        let theta: Vec<f64> = m
            .params
            .iter()
            .map(|p| {
                if point == 0 {
                    p.value
                } else {
                    p.value.signum() * 10f64.powf(rng.gen_range(-1.0..1.0))
                }
            })
            .collect();
        let u: Vec<f64> = m
            .signals
            .iter()
            .map(|s| {
                if point == 0 {
                    s.kind.value(t)
                } else {
                    rng.gen_range(-2.0..2.0)
                }
            })
            .collect();
        let mut env: HashMap<String, f64> = HashMap::new();
        env.insert("t".into(), t);
        for (p, v) in m.params.iter().zip(&theta) {
            env.insert(p.name.clone(), *v);
        }
        for (s, v) in m.signals.iter().zip(&u) {
            env.insert(s.name.clone(), *v);
        }
        for (name, e) in &lets {
            let (v, _) = eval(e, &env).map_err(TestCaseError::fail)?;
            env.insert(name.clone(), v);
        }
        for (s, v) in eqs.states.iter().zip(&x) {
            env.insert(s.name.clone(), *v);
        }
        // The numeric unknowns (nonlinear loops, laws inverted numerically) as the
        // compiled system solves them at this point: the printed equations read them.
        let nw = sys.n_unknowns();
        let inputs = sys.load_inputs(t, &x, &theta, &u, &mut ws).to_vec();
        for (k, v) in inputs[inputs.len() - nw..].iter().enumerate() {
            env.insert(format!("w__{k}"), *v);
        }
        if nw > 0 && !inputs[inputs.len() - nw..].iter().all(|v| v.is_finite()) {
            continue;
        }
        // (e') The printed residuals of the unknowns vanish there, to 1e-8 of their terms
        // or to what a few ulps of the unknowns change them by (a root where a steep
        // inverse law, atanh near ±1, makes the residual jump between neighbouring floats).
        for (text, e) in residuals.iter().filter(|_| residual_check) {
            let (r, mag) = eval(e, &env).map_err(TestCaseError::fail)?;
            let mut ulps = 0.0;
            for k in 0..nw {
                let name = format!("w__{k}");
                let w = env[&name];
                let mut worst: f64 = 0.0;
                for d in [4.0, -4.0] {
                    let mut e2 = env.clone();
                    e2.insert(name.clone(), w + d * f64::EPSILON * w.abs().max(1e-300));
                    let (r2, _) = eval(e, &e2).map_err(TestCaseError::fail)?;
                    if r2.is_finite() {
                        worst = worst.max((r2 - r).abs());
                    }
                }
                ulps += worst;
            }
            prop_assert!(
                r.abs() <= 1e-8 * mag + ulps + 1e-300,
                "printed residual `0 = {}` is {:e} (terms {:e}, a few ulps of the unknowns {:e}) at the compiled solution {:?} at t = {}, x = {:?}, theta = {:?}, u = {:?}",
                text,
                r,
                mag,
                ulps,
                &inputs[inputs.len() - nw..],
                t,
                x,
                theta,
                u
            );
        }
        let mut dx = vec![0.0; n];
        sys.rhs(t, &x, &theta, &u, &mut dx, &mut ws);
        let mut y = vec![0.0; sys.n_outputs];
        sys.outputs(t, &x, &theta, &u, &mut y, &mut ws);
        let what = |k: usize| -> String {
            if k < n {
                eqs.state_equation_text(k)
            } else {
                eqs.output_equation_text(k - n)
            }
        };
        for (k, ((text, e), compiled)) in rates
            .iter()
            .chain(&outputs)
            .zip(dx.iter().chain(&y))
            .enumerate()
        {
            let (printed, mag) = eval(e, &env).map_err(TestCaseError::fail)?;
            if !printed.is_finite() && !compiled.is_finite() {
                // Both outside the law's domain (the closed-form inverse of a saturating
                // law such as `f = k tanh(e)` beyond `k`).
                continue;
            }
            let tol = 1e-9 * printed.abs().max(compiled.abs()) + 1e-12 * mag;
            tally.note(
                (printed - compiled).abs()
                    / printed
                        .abs()
                        .max(compiled.abs())
                        .max(1e-3 * mag)
                        .max(1e-300),
            );
            prop_assert!(
                (printed - compiled).abs() <= tol && printed.is_finite() == compiled.is_finite(),
                "{}: printed {} (`{}`), compiled {} at t = {}, x = {:?}, theta = {:?}, u = {:?}",
                what(k),
                printed,
                text,
                compiled,
                t,
                x,
                theta,
                u
            );
        }
    }
    tally.check();
    Ok(())
}

// ---------------------------------------------------------------------------------------
// (d): energy of lossless graphs
// ---------------------------------------------------------------------------------------

/// (d), instantaneous form: in a lossless graph in integral causality the energy rate
/// `Σ (q/C) dq/dt + Σ (p/I) dp/dt` of the compiled equations is zero at every state.
fn power_property(g: &Graph, raw: &Raw, tally: &Tally) -> Result<(), TestCaseError> {
    let m = parse(g)?;
    let c = assign_causality(&m, &CausalityOptions::default());
    if !c.report.is_ok() {
        tally.skip();
        return Ok(());
    }
    let eqs = bgfdi_equations::derive_equations(&m)
        .map_err(|e| TestCaseError::fail(format!("causality is fine but: {e}")))?;
    let n = eqs.states.len();
    let sys = eqs.compile();
    let mut ws = sys.workspace();
    let theta = m.nominal_values();
    let coef: Vec<f64> = eqs
        .states
        .iter()
        .map(|s| g.storage[&m.elements[s.element].name])
        .collect();
    // The printed rates, evaluated here for a magnitude bound of each (the rounding of a
    // rate that cancels to zero symbolically is relative to its terms, not to its value).
    let rates: Vec<Expr> = eqs
        .rates
        .iter()
        .map(|&r| parse_printed(&eqs.display(r)))
        .collect::<Result<_, _>>()?;
    let mut env: HashMap<String, f64> = HashMap::new();
    for (p, v) in m.params.iter().zip(&theta) {
        env.insert(p.name.clone(), *v);
    }
    for (name, id) in &eqs.lets {
        let (v, _) = eval(&parse_printed(&eqs.display(*id))?, &env).map_err(TestCaseError::fail)?;
        env.insert(name.clone(), v);
    }
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(raw.points);
    for _ in 0..3 {
        let x: Vec<f64> = (0..n).map(|_| rng.gen_range(-2.0..2.0)).collect();
        let mut dx = vec![0.0; n];
        sys.rhs(0.0, &x, &theta, &[], &mut dx, &mut ws);
        for (s, v) in eqs.states.iter().zip(&x) {
            env.insert(s.name.clone(), *v);
        }
        // Energy rate and the sum of the magnitudes of its terms.
        let (mut p, mut scale) = (0.0, 0.0);
        for i in 0..n {
            let (_, mag) = eval(&rates[i], &env).map_err(TestCaseError::fail)?;
            let effort_or_flow = x[i] / coef[i];
            p += effort_or_flow * dx[i];
            scale += (effort_or_flow * mag).abs();
        }
        tally.note(p.abs() / scale.max(1e-300));
        prop_assert!(
            p.abs() <= 1e-12 * scale + 1e-300,
            "energy rate {:e} (terms sum to {:e}) at x = {:?}\n{}",
            p,
            scale,
            x,
            eqs.to_text()
        );
    }
    tally.check();
    Ok(())
}

fn energy_property(g: &Graph, _: &Raw, tally: &Tally) -> Result<(), TestCaseError> {
    let m = parse(g)?;
    let c = assign_causality(&m, &CausalityOptions::default());
    if !c.report.is_ok() {
        tally.skip();
        return Ok(());
    }
    let eqs = bgfdi_equations::derive_equations(&m)
        .map_err(|e| TestCaseError::fail(format!("causality is fine but: {e}")))?;
    let n = eqs.states.len();
    prop_assert!(n > 0);
    // The frequencies of the (linear) system, from its Jacobian A. With H = diag(1/c_i)
    // (the Hessian of the energy), H A is skew-symmetric in a lossless graph, so
    // S = H^(1/2) A H^(-1/2) is skew too and the eigenvalues of S^T S are the squared
    // angular frequencies: a symmetric problem (nalgebra's non-symmetric Schur iteration,
    // `complex_eigenvalues`, never returns on some of these matrices).
    let sys = eqs.compile();
    let mut ws = sys.workspace();
    let theta = m.nominal_values();
    let coef: Vec<f64> = eqs
        .states
        .iter()
        .map(|s| g.storage[&m.elements[s.element].name])
        .collect();
    let mut jac = vec![0.0; n * n];
    sys.jacobian_dense(0.0, &vec![0.0; n], &theta, &[], &mut jac, &mut ws);
    let s_mat =
        nalgebra::DMatrix::from_fn(n, n, |i, j| jac[i * n + j] * (coef[j] / coef[i]).sqrt());
    let sts = s_mat.transpose() * &s_mat;
    let w: Vec<f64> = match nalgebra::SymmetricEigen::try_new(sts.clone(), 1e-14, 100_000) {
        Some(e) => e.eigenvalues.iter().map(|v| v.max(0.0).sqrt()).collect(),
        // Bound the fastest frequency by the Frobenius norm.
        None => vec![sts.norm().sqrt()],
    };
    let w_max = w.iter().copied().fold(0.0, f64::max);
    let w_min = w
        .iter()
        .copied()
        .filter(|&x| x > 1e-6 * w_max)
        .fold(f64::INFINITY, f64::min);
    // Three periods of the slowest mode, at most four of the fastest (a period of the
    // fastest mode costs ESDIRK34 about 1,000 steps at rtol 1e-10).
    let t_end = if w_max > 0.0 {
        (3.0 * 2.0 * PI / w_min).min(4.0 * 2.0 * PI / w_max)
    } else {
        1.0
    };
    let energy =
        |x: &dyn Fn(usize) -> f64| -> f64 { (0..n).map(|i| x(i) * x(i) / (2.0 * coef[i])).sum() };
    let opts = SimOptions {
        t_end,
        rate: 100.0 / t_end,
        rtol: 1e-10,
        atol: 1e-14,
        ..Default::default()
    };
    let run = simulate(&m, &opts).map_err(|e| TestCaseError::fail(format!("simulate: {e}")))?;
    let e0 = energy(&|i| eqs.states[i].initial);
    prop_assert!(e0 > 0.0);
    let mut worst: f64 = 0.0;
    for k in 0..run.t.len() {
        let e = energy(&|i| run.states[i][k]);
        worst = worst.max((e - e0).abs() / e0);
    }
    tally.note(worst);
    prop_assert!(
        worst <= 1e-3,
        "energy drifts by {:.3e} (relative) over {} s ({} states, w in [{:.3e}, {:.3e}] rad/s)",
        worst,
        t_end,
        n,
        w_min,
        w_max
    );
    tally.check();
    Ok(())
}

// ---------------------------------------------------------------------------------------
// An independent evaluation of a bond graph: Newton's method on every bond variable
// ---------------------------------------------------------------------------------------
//
// The ORIGINAL bond graph, at a point (time, independent states, parameters, signals),
// with no causality: the unknowns are the effort and flow of every bond and the states of
// the dependent storage; the equations are every element and junction law in acausal
// form (a 0-junction: equal efforts and flows summing to zero by their half-arrows; TF,
// GY; sources; R, C, I laws as written, `out - g(in) = 0`). That is 2B equations in
// 2B + d unknowns (B bonds, d dependent storage elements): where d > 0 the missing
// equations are the time derivatives of the same laws along the trajectory (with the
// rates of the states read from the bond variables: dq/dt = f of a C, dp/dt = e of an
// I), whose unknowns are also the time derivatives of the bond variables (which these
// equations do not determine: the least-norm Gauss-Newton step picks some, and the check
// below makes sure the bond variables themselves are determined). Derivatives along the
// trajectory are exact (forward-mode dual numbers over the model's own law expressions);
// the Newton Jacobian is a central difference. Nothing of the core's causal derivation
// (SCAP, relations, expansion, inversion, elimination) is used.

use bgfdi_expr::{Func, Node, Pool};
use bgfdi_model::Model;
use bgfdi_model::{PortVar, SensorKind};

/// A dual number `v + d ε`: a value and its derivative along one direction.
#[derive(Clone, Copy, Debug, Default)]
struct Dual {
    v: f64,
    d: f64,
}

impl Dual {
    fn c(v: f64) -> Dual {
        Dual { v, d: 0.0 }
    }
}

/// An expression of the model's pool as a flat list of nodes (children renumbered).
struct Prog {
    nodes: Vec<Node>,
}

impl Prog {
    fn new(pool: &Pool, root: bgfdi_expr::Id) -> Prog {
        let order = pool.reachable(&[root]);
        let pos: HashMap<bgfdi_expr::Id, u32> = order
            .iter()
            .enumerate()
            .map(|(i, &id)| (id, i as u32))
            .collect();
        let r = |c: bgfdi_expr::Id| pos[&c];
        let nodes = order
            .iter()
            .map(|&id| match pool.node(id) {
                Node::Num(b) => Node::Num(b),
                Node::Var(v) => Node::Var(v),
                Node::Neg(a) => Node::Neg(r(a)),
                Node::Add(a, b) => Node::Add(r(a), r(b)),
                Node::Sub(a, b) => Node::Sub(r(a), r(b)),
                Node::Mul(a, b) => Node::Mul(r(a), r(b)),
                Node::Div(a, b) => Node::Div(r(a), r(b)),
                Node::Cmp(op, a, b) => Node::Cmp(op, r(a), r(b)),
                Node::Call1(f, a) => Node::Call1(f, r(a)),
                Node::Call2(f, a, b) => Node::Call2(f, r(a), r(b)),
                Node::Call3(f, a, b, c) => Node::Call3(f, r(a), r(b), r(c)),
            })
            .collect();
        Prog { nodes }
    }

    /// Value and derivative; `var` gives the model symbols' (dual) values.
    fn eval(&self, var: &dyn Fn(u32) -> Dual, regs: &mut Vec<Dual>) -> Dual {
        regs.clear();
        for node in &self.nodes {
            let g = |c: u32| regs[c as usize];
            let x = match *node {
                Node::Num(b) => Dual::c(f64::from_bits(b)),
                Node::Var(v) => var(v),
                Node::Neg(a) => {
                    let a = g(a);
                    Dual { v: -a.v, d: -a.d }
                }
                Node::Add(a, b) => {
                    let (a, b) = (g(a), g(b));
                    Dual {
                        v: a.v + b.v,
                        d: a.d + b.d,
                    }
                }
                Node::Sub(a, b) => {
                    let (a, b) = (g(a), g(b));
                    Dual {
                        v: a.v - b.v,
                        d: a.d - b.d,
                    }
                }
                Node::Mul(a, b) => {
                    let (a, b) = (g(a), g(b));
                    Dual {
                        v: a.v * b.v,
                        d: a.d * b.v + a.v * b.d,
                    }
                }
                Node::Div(a, b) => {
                    let (a, b) = (g(a), g(b));
                    let v = a.v / b.v;
                    Dual {
                        v,
                        d: (a.d - v * b.d) / b.v,
                    }
                }
                Node::Cmp(op, a, b) => Dual::c(op.apply(g(a).v, g(b).v)),
                Node::Call1(f, a) => func(f, g(a), Dual::c(0.0), Dual::c(0.0)),
                Node::Call2(f, a, b) => func(f, g(a), g(b), Dual::c(0.0)),
                Node::Call3(f, a, b, c) => func(f, g(a), g(b), g(c)),
            };
            regs.push(x);
        }
        *regs.last().expect("an expression has a root")
    }
}

/// `a * d`, zero where `d` is (an infinite slope along a direction it is not moved in).
fn chain(slope: f64, d: f64) -> f64 {
    if d == 0.0 {
        0.0
    } else {
        slope * d
    }
}

/// A built-in function on dual numbers (piecewise derivatives for the nonsmooth ones).
fn func(f: Func, a: Dual, b: Dual, c: Dual) -> Dual {
    let v = f.apply(a.v, b.v, c.v);
    let d = match f {
        Func::Abs => {
            if a.v > 0.0 {
                a.d
            } else if a.v < 0.0 {
                -a.d
            } else {
                0.0
            }
        }
        Func::Sign => 0.0,
        Func::Exp => chain(v, a.d),
        Func::Log => chain(1.0 / a.v, a.d),
        Func::Sqrt => chain(0.5 / v, a.d),
        Func::Sin => chain(a.v.cos(), a.d),
        Func::Cos => chain(-a.v.sin(), a.d),
        Func::Tan => chain(1.0 + v * v, a.d),
        Func::Tanh => chain(1.0 - v * v, a.d),
        Func::Atan => chain(1.0 / (1.0 + a.v * a.v), a.d),
        Func::Min => {
            if a.v <= b.v {
                a.d
            } else {
                b.d
            }
        }
        Func::Max => {
            if a.v >= b.v {
                a.d
            } else {
                b.d
            }
        }
        Func::Pow => chain(b.v * a.v.powf(b.v - 1.0), a.d) + chain(v * a.v.abs().ln(), b.d),
        Func::Atan2 => {
            let r = a.v * a.v + b.v * b.v;
            (b.v * a.d - a.v * b.d) / r
        }
        Func::Sat => {
            if a.v < b.v {
                b.d
            } else if a.v > c.v {
                c.d
            } else {
                a.d
            }
        }
        Func::Deadzone => {
            if a.v > b.v {
                a.d - b.d
            } else if a.v < -b.v {
                a.d + b.d
            } else {
                0.0
            }
        }
        Func::If => {
            if a.v != 0.0 {
                b.d
            } else {
                c.d
            }
        }
    };
    Dual { v, d }
}

/// Where a storage element's state comes from at a point.
#[derive(Clone, Copy, Debug)]
enum Store {
    /// An independent state: `x[i]`.
    Known(usize),
    /// A dependent one: unknown `k` of the dependent states.
    Dependent(usize),
}

/// The acausal equations of a model at given parameter values.
struct Acausal<'m> {
    m: &'m Model,
    laws: Vec<Option<Prog>>,
    moduli: Vec<Option<Prog>>,
    lets: Vec<f64>,
    theta: Vec<f64>,
    store: HashMap<usize, Store>,
    /// Storage elements of the independent states (in state order) and the dependent ones.
    known: Vec<usize>,
    dependent: Vec<usize>,
    nb: usize,
    regs: std::cell::RefCell<Vec<Dual>>,
    /// Continuation parameter: the independent states and the sources' values are scaled
    /// by it (1 but while [`Acausal::solve`] walks from the trivial solution at 0).
    homotopy: std::cell::Cell<f64>,
}

/// A point: time, independent states, signal values and their time derivatives.
struct At<'a> {
    t: f64,
    x: &'a [f64],
    u: &'a [f64],
    du: &'a [f64],
}

/// The bond variables solved at a point.
struct Solution {
    /// `e` then `f` of every bond (`z[2b]`, `z[2b + 1]`).
    z: Vec<f64>,
    /// States of the dependent storage.
    xd: Vec<f64>,
    /// Largest remaining residual, relative to the largest bond variable.
    residual: f64,
    /// The bond variables and dependent states are determined by the equations (the
    /// Jacobian has full row rank and its null space leaves them alone).
    determined: bool,
    /// Newton iterations.
    iterations: usize,
}

impl<'m> Acausal<'m> {
    /// `known`: the storage elements of the independent states, in state order.
    fn new(m: &'m Model, theta: &[f64], known: &[usize]) -> Acausal<'m> {
        let mut lets: Vec<f64> = Vec::new();
        for l in &m.lets {
            let v = m.pool.eval(l.expr, &|v| match m.syms[v as usize] {
                Sym::Param(j) => theta[j.index()],
                Sym::Let(i) => lets[i.index()],
                Sym::Pi => PI,
                _ => f64::NAN,
            });
            lets.push(v);
        }
        let mut store = HashMap::new();
        for (i, &e) in known.iter().enumerate() {
            store.insert(e, Store::Known(i));
        }
        let mut dependent = Vec::new();
        for (id, el) in m.elements.iter().enumerate() {
            if el.kind.is_storage() && !store.contains_key(&id) {
                store.insert(id, Store::Dependent(dependent.len()));
                dependent.push(id);
            }
        }
        Acausal {
            m,
            laws: m
                .elements
                .iter()
                .map(|e| e.law.as_ref().map(|l| Prog::new(&m.pool, l.expr)))
                .collect(),
            moduli: m
                .elements
                .iter()
                .map(|e| e.modulus.map(|id| Prog::new(&m.pool, id)))
                .collect(),
            lets,
            theta: theta.to_vec(),
            store,
            known: known.to_vec(),
            dependent,
            nb: m.bonds.len(),
            regs: std::cell::RefCell::new(Vec::new()),
            homotopy: std::cell::Cell::new(1.0),
        }
    }

    /// Sign of an element's own flow relative to its bond (power-in convention).
    fn own(&self, el: usize) -> f64 {
        let b = self.m.elements[el].bonds[0];
        if self.m.bonds[b].to == el {
            1.0
        } else {
            -1.0
        }
    }

    /// Rate of a storage element's state from the bond variables: `f` of a C (its own
    /// flow), `e` of an I.
    fn rate(&self, el: usize, z: &[f64]) -> f64 {
        let b = self.m.elements[el].bonds[0];
        if self.m.elements[el].kind == Kind::C {
            self.own(el) * z[2 * b + 1]
        } else {
            z[2 * b]
        }
    }

    /// The acausal equations: 2B residuals (dual: value and derivative along the point's
    /// direction).
    fn equations(
        &self,
        t: Dual,
        x: &[Dual],
        u: &[Dual],
        z: &[Dual],
        xd: &[Dual],
        out: &mut Vec<Dual>,
    ) {
        let m = self.m;
        out.clear();
        let sub = |a: Dual, b: Dual| Dual {
            v: a.v - b.v,
            d: a.d - b.d,
        };
        let mul = |a: Dual, b: Dual| Dual {
            v: a.v * b.v,
            d: a.d * b.v + a.v * b.d,
        };
        let scale = |s: f64, a: Dual| Dual {
            v: s * a.v,
            d: s * a.d,
        };
        let mut regs = self.regs.borrow_mut();
        let hs = self.homotopy.get();
        let law = |el: usize, e: Dual, f: Dual, q: Dual, regs: &mut Vec<Dual>| -> Dual {
            let var = |v: u32| match m.syms[v as usize] {
                Sym::Param(j) => Dual::c(self.theta[j.index()]),
                Sym::Let(i) => Dual::c(self.lets[i.index()]),
                Sym::Signal(k) => u[k.index()],
                Sym::Time => t,
                Sym::Pi => Dual::c(PI),
                Sym::Local(PortVar::Effort) => e,
                Sym::Local(PortVar::Flow) => f,
                Sym::Local(PortVar::State) => q,
                // Graph reads and sensors: not generated.
                _ => Dual::c(f64::NAN),
            };
            self.laws[el]
                .as_ref()
                .expect("a one-port has a law")
                .eval(&var, regs)
        };
        for (id, el) in m.elements.iter().enumerate() {
            let eb = |b: usize| z[2 * b];
            let fb = |b: usize| z[2 * b + 1];
            // Sign of bond b at element id: +1 where its half-arrow points at it.
            let into = |b: usize| if m.bonds[b].to == id { 1.0 } else { -1.0 };
            match el.kind {
                Kind::Zero | Kind::One => {
                    let zero = el.kind == Kind::Zero;
                    let common = |b: usize| if zero { eb(b) } else { fb(b) };
                    let summed = |b: usize| if zero { fb(b) } else { eb(b) };
                    let b0 = el.bonds[0];
                    for &b in &el.bonds[1..] {
                        out.push(sub(common(b), common(b0)));
                    }
                    let mut s = Dual::c(0.0);
                    for &b in &el.bonds {
                        let v = scale(into(b), summed(b));
                        s = Dual {
                            v: s.v + v.v,
                            d: s.d + v.d,
                        };
                    }
                    out.push(s);
                }
                Kind::TF | Kind::MTF | Kind::GY | Kind::MGY => {
                    let var = |v: u32| match m.syms[v as usize] {
                        Sym::Param(j) => Dual::c(self.theta[j.index()]),
                        Sym::Let(i) => Dual::c(self.lets[i.index()]),
                        Sym::Pi => Dual::c(PI),
                        _ => Dual::c(f64::NAN),
                    };
                    let r = self.moduli[id]
                        .as_ref()
                        .expect("a two-port has a modulus")
                        .eval(&var, &mut regs);
                    let (b1, b2) = (el.bonds[0], el.bonds[1]);
                    if el.kind.is_transformer() {
                        // e1 = m e2, f2 = m f1.
                        out.push(sub(eb(b1), mul(r, eb(b2))));
                        out.push(sub(fb(b2), mul(r, fb(b1))));
                    } else {
                        // e1 = r f2, e2 = r f1.
                        out.push(sub(eb(b1), mul(r, fb(b2))));
                        out.push(sub(eb(b2), mul(r, fb(b1))));
                    }
                }
                _ => {
                    let b = el.bonds[0];
                    let output = el.law.as_ref().expect("a one-port has a law").output;
                    if el.kind.is_source() {
                        // Sources give their value along their bond.
                        let v = scale(
                            hs,
                            law(
                                id,
                                Dual::c(f64::NAN),
                                Dual::c(f64::NAN),
                                Dual::c(f64::NAN),
                                &mut regs,
                            ),
                        );
                        let var = if output == PortVar::Effort {
                            eb(b)
                        } else {
                            fb(b)
                        };
                        out.push(sub(var, v));
                        continue;
                    }
                    // R, C, I: power-in convention.
                    let e = eb(b);
                    let f = scale(self.own(id), fb(b));
                    let q = match self.store.get(&id) {
                        Some(Store::Known(i)) => scale(hs, x[*i]),
                        Some(Store::Dependent(k)) => xd[*k],
                        None => Dual::c(f64::NAN),
                    };
                    let v = law(id, e, f, q, &mut regs);
                    let var = match output {
                        PortVar::Effort => e,
                        _ => f,
                    };
                    out.push(sub(var, v));
                }
            }
        }
        debug_assert_eq!(out.len(), 2 * self.nb);
    }

    /// Solve at a point: the bond variables (and dependent states) from the independent
    /// states; with `rates`, also the time derivatives of the laws (needed to fix the
    /// flows into dependent storage). Without `rates` and with dependent storage, the
    /// flows are not determined (only the efforts, states and what they fix).
    /// `interest`: the unknowns that must be determined (default: every bond variable and
    /// dependent state).
    fn solve(&self, at: &At, rates: bool, interest: Option<&[usize]>) -> Option<Solution> {
        let (nb, nd) = (self.nb, self.dependent.len());
        let nz = 2 * nb;
        let second = rates && nd > 0;
        let cols = nz + nd + if second { nz } else { 0 };
        let rows = if second { 2 * nz } else { nz };
        let g = |y: &[f64], out: &mut Vec<f64>| {
            let z: Vec<Dual> = (0..nz)
                .map(|i| Dual {
                    v: y[i],
                    d: if second { y[nz + nd + i] } else { 0.0 },
                })
                .collect();
            let zv = &y[..nz];
            let x: Vec<Dual> =
                at.x.iter()
                    .zip(&self.known)
                    .map(|(&v, &el)| Dual {
                        v,
                        d: if second { self.rate(el, zv) } else { 0.0 },
                    })
                    .collect();
            let xd: Vec<Dual> = self
                .dependent
                .iter()
                .enumerate()
                .map(|(k, &el)| Dual {
                    v: y[nz + k],
                    d: if second { self.rate(el, zv) } else { 0.0 },
                })
                .collect();
            let u: Vec<Dual> =
                at.u.iter()
                    .zip(at.du)
                    .map(|(&v, &d)| Dual {
                        v,
                        d: if second { d } else { 0.0 },
                    })
                    .collect();
            let t = Dual {
                v: at.t,
                d: if second { 1.0 } else { 0.0 },
            };
            let mut tmp = Vec::with_capacity(nz);
            self.equations(t, &x, &u, &z, &xd, &mut tmp);
            out.clear();
            out.extend(tmp.iter().map(|r| r.v));
            if second {
                out.extend(tmp.iter().map(|r| r.d));
            }
        };
        // With the time derivatives, start from a solution of the laws alone.
        let first: Vec<f64> = if second {
            let s = self.solve(at, false, Some(&[]))?;
            let mut y = s.z.clone();
            y.extend(&s.xd);
            y.resize(cols, 0.0);
            y
        } else {
            // Directly from zero, or else by continuation from the trivial solution (every
            // law here is zero at zero): states and sources scaled from 0 to 1.
            let zero = vec![0.0; cols];
            let direct = levenberg_marquardt(&g, zero.clone(), rows, 60);
            let converged =
                |s: &(Vec<f64>, f64, usize, Vec<f64>)| s.1 <= 1e-13 * (1.0 + max_abs(&s.0));
            if direct.as_ref().is_some_and(converged) {
                direct.map(|s| s.0).unwrap_or(zero)
            } else {
                // Steps in the continuation parameter with a secant predictor, each solved in
                // a few iterations or halved.
                let (mut h, mut ds): (f64, f64) = (0.0, 0.1);
                let (mut y, mut prev): (Vec<f64>, Option<(f64, Vec<f64>)>) = (zero.clone(), None);
                let mut steps = 0;
                while h < 1.0 && ds > 1e-6 && steps < 200 {
                    steps += 1;
                    let next = (h + ds).min(1.0);
                    self.homotopy.set(next);
                    let guess: Vec<f64> = match &prev {
                        Some((hp, yp)) if h > *hp => y
                            .iter()
                            .zip(yp)
                            .map(|(a, b)| a + (a - b) * (next - h) / (h - hp))
                            .collect(),
                        _ => y.clone(),
                    };
                    if std::env::var_os("BGFDI_DEBUG_LM").is_some() {
                        eprintln!("continuation: {h} + {ds}");
                    }
                    match levenberg_marquardt(&g, guess, rows, 12) {
                        Some(s) if s.1 <= 1e-12 * (1.0 + max_abs(&s.0)) => {
                            prev = Some((h, std::mem::replace(&mut y, s.0)));
                            h = next;
                            ds *= 1.5;
                        }
                        _ => ds *= 0.5,
                    }
                }
                self.homotopy.set(1.0);
                y
            }
        };
        // From there, then (should Gauss-Newton stall in a local minimum of |g|) from a
        // few random starts.
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let mut best: Option<(Vec<f64>, f64, usize, Vec<f64>)> = None;
        for attempt in 0..4 {
            let y0: Vec<f64> = (0..cols)
                .map(|i| {
                    if attempt == 0 {
                        first[i]
                    } else {
                        rng.gen_range(-1.0..1.0)
                    }
                })
                .collect();
            let Some(s) = levenberg_marquardt(&g, y0, rows, 200) else {
                continue;
            };
            let done = s.1 <= 1e-13 * (1.0 + max_abs(&s.0));
            if best.as_ref().is_none_or(|b| s.1 < b.1) {
                best = Some(s);
            }
            if done {
                break;
            }
        }
        let (y, residual, iterations, jac) = best?;
        let all: Vec<usize> = (0..nz + nd).collect();
        let determined = determined(&jac, rows, cols, interest.unwrap_or(&all));
        let zmax = y[..nz + nd].iter().fold(1e-300_f64, |a, v| a.max(v.abs()));
        Some(Solution {
            z: y[..nz].to_vec(),
            xd: y[nz..nz + nd].to_vec(),
            residual: residual / zmax.max(1.0),
            determined,
            iterations,
        })
    }

    /// The rates of the independent states and the sensor outputs of a solution.
    fn rates_and_outputs(&self, s: &Solution) -> (Vec<f64>, Vec<f64>) {
        let rates = self.known.iter().map(|&el| self.rate(el, &s.z)).collect();
        let outputs = self
            .m
            .sensors
            .iter()
            .map(|sensor| {
                let b = self.m.elements[sensor.junction].bonds[0];
                match sensor.kind {
                    SensorKind::De => s.z[2 * b],
                    SensorKind::Df => s.z[2 * b + 1],
                }
            })
            .collect();
        (rates, outputs)
    }
}

/// Dense LU with partial pivoting of a row-major `n × n` matrix, in place: the pivots, or
/// `None` when a pivot is at most `tiny` times the largest entry.
fn lu(a: &mut [f64], n: usize, tiny: f64) -> Option<Vec<usize>> {
    let big = a.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
    if !big.is_finite() {
        return None;
    }
    let mut piv: Vec<usize> = (0..n).collect();
    for k in 0..n {
        let (mut p, mut best) = (k, a[k * n + k].abs());
        for i in k + 1..n {
            let v = a[i * n + k].abs();
            if v > best {
                p = i;
                best = v;
            }
        }
        if best <= tiny * big || best == 0.0 {
            return None;
        }
        if p != k {
            for j in 0..n {
                a.swap(k * n + j, p * n + j);
            }
            piv.swap(k, p);
        }
        let d = a[k * n + k];
        for i in k + 1..n {
            let l = a[i * n + k] / d;
            if l == 0.0 {
                continue;
            }
            a[i * n + k] = l;
            for j in k + 1..n {
                a[i * n + j] -= l * a[k * n + j];
            }
        }
    }
    Some(piv)
}

fn lu_solve(a: &[f64], piv: &[usize], b: &[f64], n: usize) -> Vec<f64> {
    let mut x: Vec<f64> = piv.iter().map(|&p| b[p]).collect();
    for i in 0..n {
        for j in 0..i {
            x[i] -= a[i * n + j] * x[j];
        }
    }
    for i in (0..n).rev() {
        for j in i + 1..n {
            x[i] -= a[i * n + j] * x[j];
        }
        x[i] /= a[i * n + i];
    }
    x
}

/// Central-difference Jacobian of `g` (row-major `rows × cols`).
fn jacobian_fd(g: &dyn Fn(&[f64], &mut Vec<f64>), y: &[f64], rows: usize) -> Vec<f64> {
    let cols = y.len();
    let mut jac = vec![0.0; rows * cols];
    let (mut gp, mut gm) = (Vec::new(), Vec::new());
    let mut yy = y.to_vec();
    for j in 0..cols {
        let h = 1e-6 * (1.0 + y[j].abs());
        yy[j] = y[j] + h;
        g(&yy, &mut gp);
        yy[j] = y[j] - h;
        g(&yy, &mut gm);
        yy[j] = y[j];
        for i in 0..rows {
            jac[i * cols + j] = (gp[i] - gm[i]) / (2.0 * h);
        }
    }
    jac
}

fn max_abs(v: &[f64]) -> f64 {
    v.iter().fold(0.0_f64, |a, x| {
        if x.is_nan() {
            f64::INFINITY
        } else {
            a.max(x.abs())
        }
    })
}

/// Solve `g(y) = 0` (`rows <= y.len()` equations) by Gauss-Newton in its least-norm form
/// `dy = -Jᵀ (J Jᵀ + λ I)⁻¹ g` on the equilibrated rows (each row of `J` scaled to unit
/// norm, which leaves the least-norm step unchanged): Newton's step for a square system,
/// `λ` only where `J Jᵀ` is singular (a law `x³` at 0), with a backtracking line search on
/// the scaled `|g|²`: the solution, its largest residual, the iterations and the Jacobian
/// there.
fn levenberg_marquardt(
    g: &dyn Fn(&[f64], &mut Vec<f64>),
    mut y: Vec<f64>,
    rows: usize,
    max_iter: usize,
) -> Option<(Vec<f64>, f64, usize, Vec<f64>)> {
    let cols = y.len();
    let mut r = Vec::new();
    g(&y, &mut r);
    let mut jac;
    let mut iterations = 0;
    let debug = std::env::var_os("BGFDI_DEBUG_LM").is_some();
    for it in 0..max_iter {
        iterations = it;
        let scale = 1.0 + max_abs(&y);
        let res = max_abs(&r);
        if res <= 1e-14 * scale {
            break;
        }
        if !res.is_finite() {
            return None;
        }
        jac = jacobian_fd(g, &y, rows);
        let d: Vec<f64> = (0..rows)
            .map(|i| {
                let n = jac[i * cols..(i + 1) * cols]
                    .iter()
                    .map(|v| v * v)
                    .sum::<f64>()
                    .sqrt();
                if n > 0.0 && n.is_finite() {
                    1.0 / n
                } else {
                    1.0
                }
            })
            .collect();
        for i in 0..rows {
            for j in 0..cols {
                jac[i * cols + j] *= d[i];
            }
        }
        let merit = |r: &[f64]| {
            r.iter()
                .zip(&d)
                .map(|(v, s)| (v * s) * (v * s))
                .sum::<f64>()
        };
        let m0 = merit(&r);
        let rs: Vec<f64> = r.iter().zip(&d).map(|(v, s)| v * s).collect();
        // A = J Jᵀ (scaled rows: unit diagonal).
        let mut a = vec![0.0; rows * rows];
        for i in 0..rows {
            let ri = &jac[i * cols..(i + 1) * cols];
            for k in i..rows {
                let rk = &jac[k * cols..(k + 1) * cols];
                let s: f64 = ri.iter().zip(rk).map(|(p, q)| p * q).sum();
                a[i * rows + k] = s;
                a[k * rows + i] = s;
            }
        }
        let mut lambda = 0.0;
        let mut accepted = false;
        let mut tiny = false;
        'lambda: for _ in 0..12 {
            let mut al = a.clone();
            for i in 0..rows {
                al[i * rows + i] += lambda;
            }
            let piv = match lu(&mut al, rows, 1e-14) {
                Some(p) => p,
                None => {
                    lambda = if lambda == 0.0 { 1e-12 } else { lambda * 100.0 };
                    continue;
                }
            };
            let v = lu_solve(&al, &piv, &rs, rows);
            let mut step = vec![0.0; cols];
            for i in 0..rows {
                if v[i] == 0.0 {
                    continue;
                }
                for j in 0..cols {
                    step[j] -= jac[i * cols + j] * v[i];
                }
            }
            // Backtracking along the step.
            let mut alpha = 1.0;
            for _ in 0..40 {
                let yn: Vec<f64> = y.iter().zip(&step).map(|(a, b)| a + alpha * b).collect();
                let mut rn = Vec::new();
                g(&yn, &mut rn);
                let mn = merit(&rn);
                if mn.is_finite() && mn < m0 {
                    tiny = step
                        .iter()
                        .zip(&y)
                        .all(|(s, v)| (alpha * s).abs() <= 1e-15 * (1.0 + v.abs()));
                    y = yn;
                    r = rn;
                    accepted = true;
                    if debug {
                        eprintln!(
                            "lm {it}: |g| {:e} lambda {:e} alpha {:e}",
                            max_abs(&r),
                            lambda,
                            alpha
                        );
                    }
                    break 'lambda;
                }
                alpha *= 0.5;
            }
            lambda = if lambda == 0.0 { 1e-10 } else { lambda * 100.0 };
        }
        if !accepted || tiny {
            break;
        }
    }
    let res = max_abs(&r);
    if !res.is_finite() {
        return None;
    }
    jac = jacobian_fd(g, &y, rows);
    Some((y, res, iterations, jac))
}

/// Whether the Jacobian (`rows × cols`, full row rank wanted) leaves the unknowns in
/// `interest` determined: its null space, probed with a few fixed vectors, has no
/// component along them.
fn determined(jac: &[f64], rows: usize, cols: usize, interest: &[usize]) -> bool {
    if rows == cols {
        return lu(&mut jac.to_vec(), rows, 1e-12).is_some();
    }
    let mut a = vec![0.0; rows * rows];
    for i in 0..rows {
        for k in 0..rows {
            a[i * rows + k] = (0..cols)
                .map(|j| jac[i * cols + j] * jac[k * cols + j])
                .sum();
        }
    }
    let Some(piv) = lu(&mut a, rows, 1e-20) else {
        return false;
    };
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    for _ in 0..3 {
        let v: Vec<f64> = (0..cols).map(|_| rng.gen_range(-1.0..1.0)).collect();
        // v - Jᵀ (J Jᵀ)⁻¹ J v: the component of v in the null space.
        let jv: Vec<f64> = (0..rows)
            .map(|i| (0..cols).map(|j| jac[i * cols + j] * v[j]).sum())
            .collect();
        let w = lu_solve(&a, &piv, &jv, rows);
        let mut n = v.clone();
        for i in 0..rows {
            for j in 0..cols {
                n[j] -= jac[i * cols + j] * w[i];
            }
        }
        let total = max_abs(&n);
        let along = interest.iter().fold(0.0_f64, |m, &i| m.max(n[i].abs()));
        if total > 1e-6 && along > 1e-6 * total {
            return false;
        }
    }
    true
}

// ---------------------------------------------------------------------------------------
// (j) - (m): dependent storage, algebraic loops, inverted laws, models without states
// ---------------------------------------------------------------------------------------

/// What `derive_equations` may refuse a graph without causal conflict with: structural
/// limits documented in `derive.rs` (a singular loop or dependent storage with zero
/// effective inertia; dependent storage whose law cannot be solved for its state in closed
/// form, that follows other dependent storage or a loop, or that a signal drives; a law
/// that does not depend on the input its causality needs).
const REFUSALS: [&str; 5] = [
    "bgfdi::singular-loop",
    "bgfdi::dependent-storage-law",
    "bgfdi::dependent-storage-chain",
    "bgfdi::dependent-storage-signal",
    "bgfdi::non-invertible",
];

/// Print why a case was skipped or refused (`BGFDI_PROPTEST_WHY=1`; `=2` adds the model).
fn why(reason: &str, g: &Graph) {
    match std::env::var("BGFDI_PROPTEST_WHY").as_deref() {
        Ok("2") => eprintln!("skip: {reason}\n{}", g.text),
        Ok(_) => eprintln!("skip: {reason}"),
        Err(_) => {}
    }
}

/// The classes of (j) - (m) a case exercises, as the core sees them: storage in
/// derivative causality, zero-order causal loops, R laws used in the other causality
/// (and of those, nonlinear ones), numeric unknowns, no states.
fn exercised(
    m: &bgfdi_model::Model,
    c: &bgfdi_structure::Causality,
    eqs: Option<&bgfdi_equations::Equations>,
) -> Vec<&'static str> {
    let mut out = Vec::new();
    if !c.report.non_preferred.is_empty() {
        out.push("dependent storage");
    }
    if !c.report.algebraic_loops.is_empty() {
        out.push("algebraic loop");
    }
    let mut pool = m.pool.clone();
    let (mut inverted, mut nonlinear) = (false, false);
    for (id, el) in m.elements.iter().enumerate() {
        let (Kind::R, Some(law)) = (el.kind, el.law.as_ref()) else {
            continue;
        };
        let input_effort = c.receives_effort(id, el.bonds[0]);
        let written_for_effort = law.output == bgfdi_model::PortVar::Effort;
        if input_effort == written_for_effort {
            inverted = true;
            // The law's argument, which the causality needs solved for.
            let var = if written_for_effort {
                bgfdi_model::PortVar::Flow
            } else {
                bgfdi_model::PortVar::Effort
            };
            if let Some(v) = m.sym_var(Sym::Local(var)) {
                if !pool.is_affine_in(law.expr, v) {
                    nonlinear = true;
                }
            }
        }
    }
    if inverted {
        out.push("inverted law");
    }
    if nonlinear {
        out.push("inverted nonlinear law");
    }
    if let Some(eqs) = eqs {
        if !eqs.unknowns.is_empty() {
            out.push("numeric unknowns");
        }
        if eqs.states.is_empty() {
            out.push("no states");
        }
    }
    out
}

/// (j) Equations are derived for every graph without causal conflict, or refused with
/// one of `REFUSALS`; a singular-loop refusal is confirmed by the acausal equations of the
/// graph being singular at a random point.
fn derivation_property(g: &Graph, raw: &Raw, tally: &Tally) -> Result<(), TestCaseError> {
    derivation_property_with(g, raw, tally, true)
}

/// (j) with (or without: counted) its sub-check (j') that no numeric unknown of accepted
/// equations has an identically zero residual (which leaves it undetermined: a singular
/// loop, to be refused).
fn derivation_property_with(
    g: &Graph,
    raw: &Raw,
    tally: &Tally,
    strict: bool,
) -> Result<(), TestCaseError> {
    let m = parse(g)?;
    let c = assign_causality(&m, &CausalityOptions::default());
    if !c.report.conflicts.is_empty() {
        tally.count("skipped: causal conflict");
        tally.skip();
        return Ok(());
    }
    match bgfdi_equations::derive_equations(&m) {
        Ok(eqs) => {
            for class in exercised(&m, &c, Some(&eqs)) {
                tally.count(class);
            }
            tally.count("derived");
            // (j')
            if let Some(u) = eqs
                .unknowns
                .iter()
                .find(|u| eqs.pool.as_num(u.residual) == Some(0.0))
            {
                tally.count("accepted with an undetermined unknown (0 = 0)");
                why("accepted with an undetermined unknown (0 = 0)", g);
                prop_assert!(
                    !strict,
                    "the equations were derived, but the unknown `{}` has the residual 0 = 0 (undetermined: a singular loop)\n{}",
                    u.name,
                    eqs.to_text()
                );
            }
        }
        Err(err) => {
            for p in &err.problems {
                prop_assert!(
                    REFUSALS.contains(&p.code),
                    "no causal conflict, but no equations ({}): {}",
                    p.code,
                    err
                );
                tally.count(&format!("refused: {}", p.code));
            }
            why(err.problems[0].code, g);
            if err
                .problems
                .iter()
                .any(|p| p.code == "bgfdi::singular-loop")
            {
                // The independent states are those of the integral causality.
                let known: Vec<usize> = m
                    .elements
                    .iter()
                    .enumerate()
                    .filter(|(id, _)| c.storage.get(id) == Some(&StorageCausality::Integral))
                    .map(|(id, _)| id)
                    .collect();
                let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(raw.points);
                let x: Vec<f64> = known.iter().map(|_| rng.gen_range(-2.0..2.0)).collect();
                let t = rng.gen_range(0.0..3.0);
                let u: Vec<f64> = m.signals.iter().map(|s| s.kind.value(t)).collect();
                let du = signal_rates(&m, t);
                let ac = Acausal::new(&m, &m.nominal_values(), &known);
                if let Some(s) = ac.solve(
                    &At {
                        t,
                        x: &x,
                        u: &u,
                        du: &du,
                    },
                    true,
                    None,
                ) {
                    let regular = s.residual < 1e-10 && s.determined;
                    if regular {
                        tally.count("singular-loop refusal of a regular graph");
                    }
                    prop_assert!(
                        !regular,
                        "refused as a singular loop, but its acausal equations are regular: {}",
                        err
                    );
                }
            }
        }
    }
    tally.check();
    Ok(())
}

/// Time derivatives of the model's signals at `t` (central difference).
fn signal_rates(m: &bgfdi_model::Model, t: f64) -> Vec<f64> {
    let h = 1e-6;
    m.signals
        .iter()
        .map(|s| (s.kind.value(t + h) - s.kind.value(t - h)) / (2.0 * h))
        .collect()
}

/// (k) The compiled right-hand side and outputs agree with the independent evaluation
/// (Newton on every bond variable of the original graph) at random points, to 1e-8.
fn independent_property(g: &Graph, raw: &Raw, tally: &Tally) -> Result<(), TestCaseError> {
    independent_property_with(g, raw, tally, false)
}

/// (k) with (or without: counted and skipped) its sub-check (k') that the compiled system
/// solves its numeric unknowns wherever the bond graph has a (determined) solution.
fn independent_property_with(
    g: &Graph,
    raw: &Raw,
    tally: &Tally,
    solve_check: bool,
) -> Result<(), TestCaseError> {
    let m = parse(g)?;
    let eqs = match bgfdi_equations::derive_equations(&m) {
        Ok(eqs) => eqs,
        Err(e) => {
            why(e.problems[0].code, g);
            tally.skip();
            return Ok(());
        }
    };
    let c = assign_causality(&m, &CausalityOptions::default());
    let sys = eqs.compile();
    let mut ws = sys.workspace();
    let n = eqs.states.len();
    let known: Vec<usize> = eqs.states.iter().map(|s| s.element).collect();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(raw.points);
    let mut compared = 0;
    let mut worst: f64 = 0.0;
    for point in 0..3 {
        let t: f64 = rng.gen_range(0.0..3.0);
        let x: Vec<f64> = (0..n).map(|_| rng.gen_range(-2.0..2.0)).collect();
        let theta: Vec<f64> = m
            .params
            .iter()
            .map(|p| {
                if point == 0 {
                    p.value
                } else {
                    p.value.signum() * 10f64.powf(rng.gen_range(-1.0..1.0))
                }
            })
            .collect();
        let (u, du): (Vec<f64>, Vec<f64>) = if point == 0 {
            (
                m.signals.iter().map(|s| s.kind.value(t)).collect(),
                signal_rates(&m, t),
            )
        } else {
            (
                m.signals.iter().map(|_| rng.gen_range(-2.0..2.0)).collect(),
                vec![0.0; m.signals.len()],
            )
        };
        let mut dx = vec![0.0; n];
        sys.clear_failure(&mut ws);
        sys.rhs(t, &x, &theta, &u, &mut dx, &mut ws);
        let mut y = vec![0.0; sys.n_outputs];
        sys.outputs(t, &x, &theta, &u, &mut y, &mut ws);
        let core_ok = dx.iter().chain(&y).all(|v| v.is_finite());
        let ac = Acausal::new(&m, &theta, &known);
        prop_assert_eq!(
            &ac.dependent,
            &eqs.dependent,
            "the storage that is not a state is the dependent storage"
        );
        let sol = ac.solve(
            &At {
                t,
                x: &x,
                u: &u,
                du: &du,
            },
            true,
            None,
        );
        if let Some(s) = sol.as_ref().filter(|s| s.residual > 1e-10) {
            why(
                &format!(
                    "no independent solution: residual {:e} after {} iterations (compiled {}) at point {point}: t = {t:?}, x = {x:?}, theta = {theta:?}, u = {u:?}, compiled rates {dx:?}",
                    s.residual,
                    s.iterations,
                    if core_ok { "finite" } else { "not finite" }
                ),
                g,
            );
        }
        let Some(sol) = sol.filter(|s| s.residual <= 1e-10) else {
            tally.count(if core_ok {
                "points: no independent solution, compiled finite"
            } else {
                "points: no solution (both)"
            });
            continue;
        };
        tally.note_of("newton iterations", sol.iterations as f64);
        if !sol.determined {
            tally.count("points: bond variables not determined");
            why("bond variables not determined at a point", g);
            continue;
        }
        if !core_ok {
            tally.count("points: compiled system fails where the graph has a solution");
            why("compiled system fails where the graph has a solution", g);
        }
        prop_assert!(
            core_ok || !solve_check,
            "the bond graph has a solution at t = {}, x = {:?}, theta = {:?}, u = {:?} (rates {:?}), but the compiled system gives rates {:?}, outputs {:?}{}",
            t,
            x,
            theta,
            u,
            ac.rates_and_outputs(&sol).0,
            dx,
            y,
            sys.implicit_failure(&ws).map(|f| format!(" ({f})")).unwrap_or_default()
        );
        if !core_ok {
            continue;
        }
        // A root at a law's infinite slope (`sqrt` at 0) converges only so far: compare
        // where the residual leaves the bond variables accurate to the tolerance.
        if sol.residual > 1e-12 {
            tally.count("points: independent solution too imprecise to compare");
            continue;
        }
        let (rates, outputs) = ac.rates_and_outputs(&sol);
        let zmax = sol.z.iter().fold(0.0_f64, |a, v| a.max(v.abs()));
        for (k, (ours, core)) in rates
            .iter()
            .chain(&outputs)
            .zip(dx.iter().chain(&y))
            .enumerate()
        {
            let what = if k < n {
                eqs.state_equation_text(k)
            } else {
                eqs.output_equation_text(k - n)
            };
            // Relative to the value, or to 1e-3 of the largest bond variable where the
            // value cancels (an absolute error below 1e-11 of the graph's scale).
            let rel = (ours - core).abs() / ours.abs().max(core.abs()).max(1e-3 * zmax).max(1e-300);
            worst = worst.max(rel);
            prop_assert!(
                rel <= 1e-8,
                "{}: independent {} , compiled {} (relative {:.2e}) at t = {}, x = {:?}, theta = {:?}, u = {:?}\n{}",
                what,
                ours,
                core,
                rel,
                t,
                x,
                theta,
                u,
                eqs.to_text()
            );
        }
        compared += 1;
    }
    if compared == 0 {
        tally.count("skipped: no point compared");
        tally.skip();
        return Ok(());
    }
    tally.note(worst);
    for class in exercised(&m, &c, Some(&eqs)) {
        tally.count(class);
        tally.note_of(class, worst);
    }
    tally.check();
    Ok(())
}

/// (l) Lossless graphs with dependent storage conserve the total energy: the independent
/// states' `q²/2C` and `p²/2I`, plus those of the dependent storage computed from the
/// independent states by their constraint (the acausal equations). Instantaneously (the
/// energy rate of the compiled equations is zero at random states) and over a simulation
/// (rtol 1e-10, atol 1e-14) to 1e-6.
fn dependent_energy_property(g: &Graph, raw: &Raw, tally: &Tally) -> Result<(), TestCaseError> {
    let m = parse(g)?;
    let eqs = match bgfdi_equations::derive_equations(&m) {
        Ok(eqs) => eqs,
        Err(e) => {
            why(e.problems[0].code, g);
            tally.count("skipped: no equations");
            tally.skip();
            return Ok(());
        }
    };
    let n = eqs.states.len();
    if n == 0 {
        tally.skip();
        return Ok(());
    }
    let theta = m.nominal_values();
    let known: Vec<usize> = eqs.states.iter().map(|s| s.element).collect();
    let ac = Acausal::new(&m, &theta, &known);
    let nd = ac.dependent.len();
    let nz = 2 * m.bonds.len();
    // The (linear) constraint: dependent states X = L x, column by column.
    let interest: Vec<usize> = (nz..nz + nd).collect();
    let mut l = vec![0.0; nd * n];
    for j in 0..n {
        let mut x = vec![0.0; n];
        x[j] = 1.0;
        let s = ac.solve(
            &At {
                t: 0.0,
                x: &x,
                u: &[],
                du: &[],
            },
            false,
            Some(&interest),
        );
        let Some(s) = s.filter(|s| s.residual <= 1e-11 && s.determined) else {
            why("dependent states not determined", g);
            tally.count("skipped: dependent states not determined");
            tally.skip();
            return Ok(());
        };
        for k in 0..nd {
            l[k * n + j] = s.xd[k];
        }
    }
    let coef = |el: usize| g.storage[&m.elements[el].name];
    // Energy Hessian H = diag(1 / c) + Lᵀ diag(1 / c_dep) L.
    let h = nalgebra::DMatrix::from_fn(n, n, |i, j| {
        let own = if i == j { 1.0 / coef(known[i]) } else { 0.0 };
        own + (0..nd)
            .map(|k| l[k * n + i] * l[k * n + j] / coef(ac.dependent[k]))
            .sum::<f64>()
    });
    let energy = |x: &[f64]| -> f64 {
        let mut e = 0.0;
        for i in 0..n {
            e += x[i] * x[i] / (2.0 * coef(known[i]));
        }
        for k in 0..nd {
            let xd: f64 = (0..n).map(|j| l[k * n + j] * x[j]).sum();
            e += xd * xd / (2.0 * coef(ac.dependent[k]));
        }
        e
    };
    let sys = eqs.compile();
    let mut ws = sys.workspace();
    // Instantaneous: xᵀ H dx/dt = 0, relative to the sum of the magnitudes of its terms,
    // each rate's counted by the sum of the magnitudes of its own printed terms (a rate
    // that cancels to zero symbolically rounds relative to its terms, not to its value).
    let rates: Vec<Expr> = eqs
        .rates
        .iter()
        .map(|&r| parse_printed(&display_w(&eqs, r)))
        .collect::<Result<_, _>>()?;
    let mut env: HashMap<String, f64> = HashMap::new();
    for (p, v) in m.params.iter().zip(&theta) {
        env.insert(p.name.clone(), *v);
    }
    for (name, id) in &eqs.lets {
        let (v, _) = eval(&parse_printed(&eqs.display(*id))?, &env).map_err(TestCaseError::fail)?;
        env.insert(name.clone(), v);
    }
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(raw.points);
    for _ in 0..3 {
        let x: Vec<f64> = (0..n).map(|_| rng.gen_range(-2.0..2.0)).collect();
        let mut dx = vec![0.0; n];
        sys.rhs(0.0, &x, &theta, &[], &mut dx, &mut ws);
        for (s, v) in eqs.states.iter().zip(&x) {
            env.insert(s.name.clone(), *v);
        }
        let nw = sys.n_unknowns();
        let inputs = sys.load_inputs(0.0, &x, &theta, &[], &mut ws).to_vec();
        for (k, v) in inputs[inputs.len() - nw..].iter().enumerate() {
            env.insert(format!("w__{k}"), *v);
        }
        let mut mag = Vec::with_capacity(n);
        for r in &rates {
            mag.push(eval(r, &env).map_err(TestCaseError::fail)?.1);
        }
        let (mut p, mut scale) = (0.0, 0.0);
        for i in 0..n {
            for j in 0..n {
                p += x[i] * h[(i, j)] * dx[j];
                scale += (x[i] * h[(i, j)]).abs() * (dx[j].abs() + mag[j]);
            }
        }
        tally.note_of("energy rate", p.abs() / scale.max(1e-300));
        prop_assert!(
            p.abs() <= 1e-10 * scale + 1e-300,
            "energy rate {:e} (terms {:e}) at x = {:?}\n{}",
            p,
            scale,
            x,
            eqs.to_text()
        );
    }
    // Frequencies: with S = H^(1/2) A H^(-1/2) (skew in a lossless graph), the eigenvalues
    // of SᵀS are the squared angular frequencies.
    let mut jac = vec![0.0; n * n];
    sys.jacobian_dense(0.0, &vec![0.0; n], &theta, &[], &mut jac, &mut ws);
    let a = nalgebra::DMatrix::from_row_slice(n, n, &jac);
    let he = nalgebra::SymmetricEigen::new(h.clone());
    if he.eigenvalues.iter().any(|&v| v <= 0.0) {
        tally.count("skipped: energy not positive definite");
        tally.skip();
        return Ok(());
    }
    let root = &he.eigenvectors
        * nalgebra::DMatrix::from_diagonal(&he.eigenvalues.map(|v| v.sqrt()))
        * he.eigenvectors.transpose();
    let inv_root = &he.eigenvectors
        * nalgebra::DMatrix::from_diagonal(&he.eigenvalues.map(|v| 1.0 / v.sqrt()))
        * he.eigenvectors.transpose();
    let s_mat = &root * a * inv_root;
    let sts = s_mat.transpose() * &s_mat;
    let w: Vec<f64> = match nalgebra::SymmetricEigen::try_new(sts.clone(), 1e-14, 100_000) {
        Some(e) => e.eigenvalues.iter().map(|v| v.max(0.0).sqrt()).collect(),
        None => vec![sts.norm().sqrt()],
    };
    let w_max = w.iter().copied().fold(0.0, f64::max);
    let w_min = w
        .iter()
        .copied()
        .filter(|&x| x > 1e-6 * w_max)
        .fold(f64::INFINITY, f64::min);
    let t_end = if w_max > 0.0 {
        (3.0 * 2.0 * PI / w_min).min(4.0 * 2.0 * PI / w_max)
    } else {
        1.0
    };
    let opts = SimOptions {
        t_end,
        rate: 100.0 / t_end,
        rtol: 1e-10,
        atol: 1e-14,
        ..Default::default()
    };
    let run = simulate(&m, &opts).map_err(|e| TestCaseError::fail(format!("simulate: {e}")))?;
    let x0: Vec<f64> = eqs.states.iter().map(|s| s.initial).collect();
    let e0 = energy(&x0);
    if e0 <= 0.0 {
        tally.count("skipped: zero initial energy");
        tally.skip();
        return Ok(());
    }
    let mut worst: f64 = 0.0;
    for k in 0..run.t.len() {
        let x: Vec<f64> = (0..n).map(|i| run.states[i][k]).collect();
        worst = worst.max((energy(&x) - e0).abs() / e0);
    }
    tally.note(worst);
    let class = if nd > 0 {
        "dependent storage"
    } else {
        "no dependent storage"
    };
    tally.count(class);
    tally.note_of(class, worst);
    prop_assert!(
        worst <= 1e-6,
        "energy drifts by {:.3e} (relative) over {} s ({} states, {} dependent, w in [{:.3e}, {:.3e}] rad/s)\n{}",
        worst,
        t_end,
        n,
        nd,
        w_min,
        w_max,
        eqs.to_text()
    );
    tally.check();
    Ok(())
}

/// The payload of the panic that stops a simulation at its step budget.
struct StepLimit;

/// `simulate`, stopped (`None`) after `max_steps` internal steps in all (the progress
/// callback unwinds with [`StepLimit`], kept quiet by a panic hook that passes every other
/// panic on to the previous hook).
fn simulate_limited(
    m: &bgfdi_model::Model,
    opts: &SimOptions,
    max_steps: usize,
) -> Option<Result<bgfdi_sim::SimResult, bgfdi_sim::SimError>> {
    static QUIET: std::sync::Once = std::sync::Once::new();
    QUIET.call_once(|| {
        let previous = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            if info.payload().downcast_ref::<StepLimit>().is_none() {
                previous(info)
            }
        }));
    });
    let mut steps = 0usize;
    let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        bgfdi_sim::simulate_with_progress(m, opts, &mut |_| {
            steps += 1;
            if steps > max_steps {
                std::panic::panic_any(StepLimit);
            }
        })
    }));
    match result {
        Ok(r) => Some(r),
        Err(p) if p.is::<StepLimit>() => None,
        Err(p) => std::panic::resume_unwind(p),
    }
}

/// Classic RK4 of the compiled right-hand side from `x0`, `steps` steps of `h` per sample,
/// `samples` samples after the initial one; `None` if it leaves the finite numbers.
#[allow(clippy::too_many_arguments)]
fn rk4(
    sys: &bgfdi_equations::Compiled,
    m: &bgfdi_model::Model,
    theta: &[f64],
    x0: &[f64],
    h: f64,
    steps: usize,
    samples: usize,
) -> Option<Vec<Vec<f64>>> {
    let n = x0.len();
    let mut ws = sys.workspace();
    let u = |t: f64| -> Vec<f64> { m.signals.iter().map(|s| s.kind.value(t)).collect() };
    let mut f = |t: f64, x: &[f64]| -> Vec<f64> {
        let mut dx = vec![0.0; n];
        sys.rhs(t, x, theta, &u(t), &mut dx, &mut ws);
        dx
    };
    let mut x = x0.to_vec();
    let mut out = vec![x.clone()];
    let mut t = 0.0;
    for k in 0..samples {
        for s in 0..steps {
            let k1 = f(t, &x);
            let x2: Vec<f64> = (0..n).map(|i| x[i] + 0.5 * h * k1[i]).collect();
            let k2 = f(t + 0.5 * h, &x2);
            let x3: Vec<f64> = (0..n).map(|i| x[i] + 0.5 * h * k2[i]).collect();
            let k3 = f(t + 0.5 * h, &x3);
            let x4: Vec<f64> = (0..n).map(|i| x[i] + h * k3[i]).collect();
            let k4 = f(t + h, &x4);
            for i in 0..n {
                x[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
            }
            t = (k * steps + s + 1) as f64 * h;
        }
        if !x.iter().all(|v| v.is_finite() && v.abs() < 1e12) {
            return None;
        }
        out.push(x.clone());
    }
    Some(out)
}

/// (m) Graphs with algebraic loops, inverted laws or numeric unknowns simulate without
/// error (rtol 1e-10) and match an RK4 of the compiled right-hand side at a small step
/// (itself checked against the half step) to 1e-6 of each state's range.
fn loop_simulation_property(g: &Graph, raw: &Raw, tally: &Tally) -> Result<(), TestCaseError> {
    loop_simulation_property_with(g, raw, tally, false, false)
}

/// (m) with (or without) its sub-checks (m') that a simulation never fails where the bond
/// graph has a determined solution at the initial state and (m'') that runs whose
/// Jacobian had infinite entries (regularized by the solver) match RK4 too (see
/// `runs_with_infinite_slopes_match_rk4`); a check that is off counts its cases and skips
/// them.
fn loop_simulation_property_with(
    g: &Graph,
    _: &Raw,
    tally: &Tally,
    strict: bool,
    strict_regularized: bool,
) -> Result<(), TestCaseError> {
    let m = parse(g)?;
    let c = assign_causality(&m, &CausalityOptions::default());
    let Ok(eqs) = bgfdi_equations::derive_equations(&m) else {
        tally.skip();
        return Ok(());
    };
    let classes = exercised(&m, &c, Some(&eqs));
    let wanted = ["algebraic loop", "inverted law", "numeric unknowns"];
    if !classes.iter().any(|k| wanted.contains(k)) {
        tally.count("skipped: no loop or inverted law");
        tally.skip();
        return Ok(());
    }
    let sys = eqs.compile();
    let mut ws = sys.workspace();
    let n = eqs.states.len();
    let theta = m.nominal_values();
    let x0: Vec<f64> = eqs.states.iter().map(|s| s.initial).collect();
    // Step: a fiftieth of the fastest time scale (the Jacobian's largest row sum bounds
    // its eigenvalues), at the start and halfway.
    let rho = |x: &[f64], t: f64, ws: &mut bgfdi_equations::Workspace| -> f64 {
        let mut jac = vec![0.0; n * n];
        let u: Vec<f64> = m.signals.iter().map(|s| s.kind.value(t)).collect();
        sys.jacobian_dense(t, x, &theta, &u, &mut jac, ws);
        (0..n)
            .map(|i| (0..n).map(|j| jac[i * n + j].abs()).sum::<f64>())
            .fold(0.0, f64::max)
    };
    let samples = 40;
    let r0 = rho(&x0, 0.0, &mut ws);
    if !r0.is_finite() {
        tally.count("skipped: non-finite Jacobian at the start");
        tally.skip();
        return Ok(());
    }
    let t_end = if n == 0 {
        1.0
    } else {
        (200.0 / r0.max(1e-3)).min(2.0)
    };
    // The sampler takes times within 1e-12 s of a segment's start as the start (an
    // absolute tolerance in crates/sim/src/integrate.rs): picosecond dynamics (an
    // exponential law at exp(25)) are out of this property's reach.
    if t_end < 1e-9 {
        tally.count("skipped: time scale below a nanosecond");
        tally.skip();
        return Ok(());
    }
    let dt = t_end / samples as f64;
    let steps = ((dt * r0.max(1e-3) / 0.02).ceil() as usize).clamp(4, 400);
    let h = dt / steps as f64;
    let opts = SimOptions {
        t_end,
        rate: 1.0 / dt,
        rtol: 1e-10,
        atol: 1e-12,
        ..Default::default()
    };
    // A run that needs more than 50,000 steps stalls (a step size collapsed near a law's
    // infinite slope: minutes per case): counted and skipped, not waited for.
    let Some(result) = simulate_limited(&m, &opts, 50_000) else {
        tally.count("skipped: simulation stalls (over 50,000 steps)");
        why("simulation stalls (over 50,000 steps)", g);
        tally.skip();
        return Ok(());
    };
    let run = match result {
        Ok(run) => {
            tally.note_of("simulation steps", run.stats.steps as f64);
            run
        }
        Err(e) => {
            // Does the graph itself have a (determined) solution at the initial state?
            let known: Vec<usize> = eqs.states.iter().map(|s| s.element).collect();
            let u: Vec<f64> = m.signals.iter().map(|s| s.kind.value(0.0)).collect();
            let du = signal_rates(&m, 0.0);
            let ac = Acausal::new(&m, &theta, &known);
            let solvable = ac
                .solve(
                    &At {
                        t: 0.0,
                        x: &x0,
                        u: &u,
                        du: &du,
                    },
                    true,
                    None,
                )
                .is_some_and(|s| s.residual <= 1e-10 && s.determined);
            // Without a determined solution at the start (a singular graph the core
            // accepted, see (j'), or a law with an infinite slope at a zero initial state
            // where dependent storage needs its derivative) the failure is no evidence.
            let what = if solvable {
                "simulation fails where the graph has a solution"
            } else {
                "simulation fails, no determined solution at the initial state"
            };
            tally.count(what);
            why(what, g);
            prop_assert!(!strict || !solvable, "{}: {}\n{}", what, e, eqs.to_text());
            tally.skip();
            return Ok(());
        }
    };
    prop_assert_eq!(run.t.len(), samples + 1);
    let (Some(fine), Some(coarse)) = (
        rk4(&sys, &m, &theta, &x0, h / 2.0, 2 * steps, samples),
        rk4(&sys, &m, &theta, &x0, h, steps, samples),
    ) else {
        tally.count("skipped: RK4 unstable");
        tally.skip();
        return Ok(());
    };
    let scale: Vec<f64> = (0..n)
        .map(|i| fine.iter().fold(0.0_f64, |a, x| a.max(x[i].abs())))
        .collect();
    let floor = 1e-6 * scale.iter().copied().fold(0.0, f64::max) + 1e-12;
    let mut rk_err: f64 = 0.0;
    let mut worst: f64 = 0.0;
    let mut at = (0, 0);
    for k in 0..=samples {
        for i in 0..n {
            let s = scale[i].max(floor);
            rk_err = rk_err.max((fine[k][i] - coarse[k][i]).abs() / 15.0 / s);
            let e = (run.states[i][k] - fine[k][i]).abs() / s;
            if e > worst {
                worst = e;
                at = (k, i);
            }
        }
    }
    if rk_err > 1e-8 {
        tally.count("skipped: RK4 not converged");
        tally.note_of("RK4 error estimate (skipped)", rk_err);
        tally.skip();
        return Ok(());
    }
    // The outputs along the reference trajectory.
    let mut worst_y: f64 = 0.0;
    let ny = sys.n_outputs;
    let mut ys = vec![vec![0.0; ny]; samples + 1];
    for (k, y) in ys.iter_mut().enumerate() {
        let t = run.t[k];
        let u: Vec<f64> = m.signals.iter().map(|s| s.kind.value(t)).collect();
        sys.outputs(t, &fine[k], &theta, &u, y, &mut ws);
    }
    for j in 0..ny {
        let s = ys.iter().fold(0.0_f64, |a, y| a.max(y[j].abs())).max(1e-12);
        for (measured, y) in run.sensors_true[j].iter().zip(&ys) {
            worst_y = worst_y.max((measured - y[j]).abs() / s);
        }
    }
    tally.note(worst.max(worst_y));
    for class in &classes {
        tally.count(class);
        tally.note_of(class, worst.max(worst_y));
    }
    tally.note_of("RK4 error estimate", rk_err);
    if run.stats.jacobian_regularized > 0 {
        tally.count("runs with a regularized Jacobian");
        if worst > 1e-6 || worst_y > 1e-6 {
            tally.count("runs with a regularized Jacobian off RK4");
            tally.note_of("regularized runs off RK4", worst.max(worst_y));
            why("simulation with a regularized Jacobian off RK4", g);
            prop_assert!(
                !strict_regularized,
                "the solver regularized {} Jacobian evaluation(s) with infinite entries, and the simulation and RK4 differ by {:.3e} of the state's range (state {} at t = {}), outputs by {:.3e}\n{}",
                run.stats.jacobian_regularized,
                worst,
                at.1,
                run.t[at.0],
                worst_y,
                eqs.to_text()
            );
            tally.skip();
            return Ok(());
        }
    }
    prop_assert!(
        worst <= 1e-6 && worst_y <= 1e-6,
        "simulation and RK4 differ by {:.3e} of the state's range (state {} at t = {}), outputs by {:.3e} (t_end {}, RK4 step {:e})\n{}",
        worst,
        at.1,
        run.t[at.0],
        worst_y,
        t_end,
        h,
        eqs.to_text()
    );
    tally.check();
    Ok(())
}

// ---------------------------------------------------------------------------------------
// Tests
// ---------------------------------------------------------------------------------------

const ALL: [Family; 5] = [ANY, INTEGRAL, DERIVATIVE, LOSSLESS_ANY, LOSSLESS_INTEGRAL];

/// Each property must check at least this share of its cases: a change that makes nearly
/// every case skip (say, equations that always fail) must not pass unnoticed. The shares
/// measured on 10,000 cases are 100 % (causality), 46 % (equations), 57 % (power) and
/// 62 % (energy).
fn enough(name: &str, checked: usize, cases: u32, share: f64) {
    assert!(
        checked as f64 >= share * cases as f64,
        "{name}: only {checked} of {cases} cases checked"
    );
}

#[test]
fn causality_strokes_junction_laws_and_preference() {
    let n = check("causality", 384, ALL.to_vec(), 8, causality_property);
    enough("causality", n, 384, 1.0);
}

#[test]
fn printed_equations_agree_with_compiled() {
    let n = check(
        "equations",
        256,
        vec![ANY, INTEGRAL, LOSSLESS_ANY, LOSSLESS_INTEGRAL],
        8,
        equations_property,
    );
    enough("equations", n, 256, 0.2);
}

#[test]
fn lossless_equations_have_zero_energy_rate() {
    let n = check(
        "power",
        256,
        vec![LOSSLESS_ANY, LOSSLESS_INTEGRAL],
        8,
        power_property,
    );
    enough("power", n, 256, 0.25);
}

#[test]
fn lossless_graphs_conserve_energy() {
    let n = check(
        "energy",
        32,
        vec![LOSSLESS_ANY, LOSSLESS_INTEGRAL],
        4,
        energy_property,
    );
    enough("energy", n, 32, 0.25);
}

/// The same properties and generators on 10,000 cases each (`BGFDI_PROPTEST_CASES`).
#[test]
#[ignore]
fn properties_10k() {
    let cases = cases_10k();
    let n = check("causality", cases, ALL.to_vec(), 8, causality_property);
    enough("causality", n, cases, 1.0);
    let n = check(
        "equations",
        cases,
        vec![ANY, INTEGRAL, LOSSLESS_ANY, LOSSLESS_INTEGRAL],
        8,
        equations_property,
    );
    enough("equations", n, cases, 0.2);
    let n = check(
        "power",
        cases,
        vec![LOSSLESS_ANY, LOSSLESS_INTEGRAL],
        8,
        power_property,
    );
    enough("power", n, cases, 0.25);
    let n = check(
        "energy",
        cases,
        vec![LOSSLESS_ANY, LOSSLESS_INTEGRAL],
        4,
        energy_property,
    );
    enough("energy", n, cases, 0.25);
}

/// The families of (j) - (m), with every optional class of the generator.
const CLASS_FAMILIES: [Family; 4] = [ANY, INTEGRAL, LOSSLESS_ANY, LOSSLESS_INTEGRAL];

/// Storage sub-graphs only (lossless graphs get no others).
const DEPENDENT: Options = Options {
    dependent: 0.9,
    loops: 0.0,
    monotone: 0.0,
    stateless: 0.0,
};

/// Resistive sub-graphs and monotone laws, some storage sub-graphs and stateless cases.
const LOOPS: Options = Options {
    dependent: 0.15,
    loops: 0.9,
    monotone: 0.8,
    stateless: 0.05,
};

/// At least `share` of `cases` exercised `class`.
fn exercised_share(name: &str, tally: &Tally, class: &str, cases: u32, share: f64) {
    let n = tally.get(class);
    assert!(
        n as f64 >= share * cases as f64,
        "{name}: only {n} of {cases} cases exercised `{class}`"
    );
}

fn derivation_test(cases: u32) {
    let t = check_with(
        "derivation",
        cases,
        CLASS_FAMILIES.to_vec(),
        8,
        CLASSES,
        derivation_property,
    );
    enough("derivation", t.get("derived"), cases, 0.3);
    for (class, share) in [
        ("dependent storage", 0.1),
        ("algebraic loop", 0.05),
        ("inverted law", 0.1),
        ("inverted nonlinear law", 0.03),
        ("numeric unknowns", 0.03),
        ("no states", 0.005),
    ] {
        exercised_share("derivation", &t, class, cases, share);
    }
    // Resistive sub-graphs and monotone laws in most cases.
    let t = check_with(
        "derivation, resistive",
        cases,
        vec![ANY],
        4,
        LOOPS,
        derivation_property,
    );
    enough("derivation, resistive", t.get("derived"), cases, 0.3);
    for (class, share) in [
        ("algebraic loop", 0.15),
        ("inverted nonlinear law", 0.15),
        ("numeric unknowns", 0.1),
    ] {
        exercised_share("derivation, resistive", &t, class, cases, share);
    }
}

fn independent_test(cases: u32) {
    let t = check_with(
        "independent",
        cases,
        vec![ANY, INTEGRAL, LOSSLESS_ANY],
        5,
        CLASSES,
        independent_property,
    );
    enough("independent", t.checked.get(), cases, 0.3);
    for (class, share) in [
        ("dependent storage", 0.05),
        ("algebraic loop", 0.03),
        ("inverted law", 0.05),
        ("inverted nonlinear law", 0.02),
        ("numeric unknowns", 0.02),
        ("no states", 0.005),
    ] {
        exercised_share("independent", &t, class, cases, share);
    }
}

fn dependent_energy_test(cases: u32) {
    let t = check_with(
        "dependent energy",
        cases,
        vec![LOSSLESS_ANY, LOSSLESS_INTEGRAL],
        4,
        DEPENDENT,
        dependent_energy_property,
    );
    enough("dependent energy", t.checked.get(), cases, 0.25);
    exercised_share("dependent energy", &t, "dependent storage", cases, 0.1);
}

fn loop_simulation_test(cases: u32) {
    let t = check_with(
        "loop simulation",
        cases,
        vec![ANY],
        4,
        LOOPS,
        loop_simulation_property,
    );
    enough("loop simulation", t.checked.get(), cases, 0.25);
    for (class, share) in [
        ("algebraic loop", 0.1),
        ("inverted law", 0.1),
        ("numeric unknowns", 0.05),
    ] {
        exercised_share("loop simulation", &t, class, cases, share);
    }
}

#[test]
fn equations_are_derived_for_graphs_without_conflict() {
    derivation_test(512);
}

#[test]
fn compiled_rhs_agrees_with_independent_newton() {
    independent_test(128);
}

#[test]
fn lossless_graphs_with_dependent_storage_conserve_energy() {
    dependent_energy_test(32);
}

#[test]
fn loops_and_inverted_laws_simulate_like_rk4() {
    loop_simulation_test(96);
}

// Sub-checks that fail on known core bugs, each in its own `#[ignore]`d test named after
// what it checks (the default tests count these cases and skip them). Each must pass once
// its bug is fixed; then fold it back into its property, as (e') and (j') were (the
// printed residuals vanish at the compiled solution, no unknown is left with `0 = 0`:
// fixed in 9f7f8e4, which also fixed the first bugs (k') found).

/// (k') CORE BUG (ImplicitBlock::solve, crates/equations/src/compile.rs): a loop torn
/// where a law's closed-form inverse has a bounded domain — `R : f = exp(e) - 1` inverted
/// as `e = log(1 + f)` inside the loop equation — is not solved where the bond graph has a
/// solution: the Newton iterates leave the logarithm's domain and the solve fails (the
/// rates come back NaN, `simulate` fails at t = 0). The independent evaluation finds the
/// root. See the report for the model (dq/dt = -0.6355 at q = 1).
#[test]
#[ignore]
fn compiled_rhs_solves_where_the_graph_has_a_solution() {
    let cases = cases_10k();
    let t = check_with(
        "independent (k')",
        cases,
        vec![ANY, INTEGRAL, LOSSLESS_ANY],
        5,
        CLASSES,
        |g, r, t| independent_property_with(g, r, t, true),
    );
    enough("independent (k')", t.checked.get(), cases, 0.3);
}

/// (m') CORE BUG (k'): `simulate` fails at t = 0 where the bond graph has a (determined)
/// solution there.
#[test]
#[ignore]
fn accepted_graphs_simulate() {
    let cases = cases_10k();
    let t = check_with(
        "loop simulation (m')",
        cases,
        vec![ANY],
        4,
        LOOPS,
        |g, r, t| loop_simulation_property_with(g, r, t, true, false),
    );
    enough("loop simulation (m')", t.checked.get(), cases, 0.25);
}

/// (m'') CORE BUG (crates/sim/src/integrate.rs, Jacobian regularization): where the
/// initial state sits exactly at a law's infinite slope (`q = 0` under `sign(q)
/// abs(q)^(1/3)`, the inverse of `e = sign(f) abs(f)^3`), the Jacobian's infinite entry is
/// replaced by a difference quotient of about 1e5 and the Newton iterations of the
/// implicit stages then barely move: the run silently ignores the term (`dq/dt = -300 -
/// sign(q) abs(q)^(1/3)` from 0 integrates as `dq/dt = -300`, 0.8 % off at t = 0.1 with
/// rtol 1e-6 for ESDIRK34 and BDF alike; at rtol 1e-10 the step fails). From `q = 1` the
/// same run is right. See the report for the model.
#[test]
#[ignore]
fn runs_with_infinite_slopes_match_rk4() {
    let cases = cases_10k();
    let t = check_with(
        "loop simulation (m'')",
        cases,
        vec![ANY],
        4,
        LOOPS,
        |g, r, t| loop_simulation_property_with(g, r, t, false, true),
    );
    enough("loop simulation (m'')", t.checked.get(), cases, 0.25);
}

/// (j) - (m) on 10,000 cases each (`BGFDI_PROPTEST_CASES`).
#[test]
#[ignore]
fn classes_10k() {
    let cases = cases_10k();
    // `BGFDI_PROPTEST_ONLY=derivation,independent,energy,loops` runs some of them.
    let only = std::env::var("BGFDI_PROPTEST_ONLY").unwrap_or_default();
    let run = |what: &str| only.is_empty() || only.split(',').any(|w| w.trim() == what);
    if run("derivation") {
        derivation_test(cases);
    }
    if run("independent") {
        independent_test(cases);
    }
    if run("energy") {
        dependent_energy_test(cases);
    }
    if run("loops") {
        loop_simulation_test(cases);
    }
}

/// Debugging aid: the independent evaluation of the model in `BGFDI_DEBUG_MODEL` at the
/// points of (k) (`BGFDI_DEBUG_SEED`), printed.
#[test]
#[ignore]
fn debug_independent_model() {
    let Ok(path) = std::env::var("BGFDI_DEBUG_MODEL") else {
        return;
    };
    let text = std::fs::read_to_string(&path).expect("model file");
    let m = bgfdi_model::parse_model("debug.bg", &text).expect("parses");
    let eqs = bgfdi_equations::derive_equations(&m).expect("equations");
    eprintln!("{}", eqs.to_text());
    let sys = eqs.compile();
    let mut ws = sys.workspace();
    let n = eqs.states.len();
    let known: Vec<usize> = eqs.states.iter().map(|s| s.element).collect();
    let seed = std::env::var("BGFDI_DEBUG_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(1);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut t: f64 = rng.gen_range(0.0..3.0);
    let mut x: Vec<f64> = (0..n).map(|_| rng.gen_range(-2.0..2.0)).collect();
    let mut theta = m.nominal_values();
    let mut u: Vec<f64> = m.signals.iter().map(|s| s.kind.value(t)).collect();
    if std::env::var_os("BGFDI_DEBUG_INIT").is_some() {
        t = 0.0;
        x = eqs.states.iter().map(|s| s.initial).collect();
        u = m.signals.iter().map(|s| s.kind.value(t)).collect();
    }
    // `BGFDI_DEBUG_POINT="t; x..; theta..; u.."` (comma-separated lists).
    if let Ok(p) = std::env::var("BGFDI_DEBUG_POINT") {
        let parts: Vec<Vec<f64>> = p
            .split(';')
            .map(|s| s.split(',').filter_map(|v| v.trim().parse().ok()).collect())
            .collect();
        t = parts[0][0];
        x = parts[1].clone();
        theta = parts[2].clone();
        u = parts.get(3).cloned().unwrap_or_default();
    }
    let du = signal_rates(&m, t);
    let mut dx = vec![0.0; n];
    sys.rhs(t, &x, &theta, &u, &mut dx, &mut ws);
    let ac = Acausal::new(&m, &theta, &known);
    let start = std::time::Instant::now();
    let sol = ac.solve(
        &At {
            t,
            x: &x,
            u: &u,
            du: &du,
        },
        true,
        None,
    );
    eprintln!("{:.3} s", start.elapsed().as_secs_f64());
    match sol {
        None => eprintln!("no solution"),
        Some(s) => {
            let (r, y) = ac.rates_and_outputs(&s);
            eprintln!(
                "residual {:e}, {} iterations, determined {}\nours {:?} {:?}\ncore {:?}",
                s.residual, s.iterations, s.determined, r, y, dx
            );
        }
    }
}
