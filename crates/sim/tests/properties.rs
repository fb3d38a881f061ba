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
//!   with `bgfdi_model::parse_expression` and evaluated by a small evaluator of this file)
//!   agree with `Compiled::rhs` / `Compiled::outputs` at random points to 1e-9 relative.
//!
//! The normal suite runs a few hundred cases per property (under ~20 s in debug). The
//! `#[ignore]`d `properties_10k` runs every property on 10,000 cases (override with
//! `BGFDI_PROPTEST_CASES`); run it in release:
//!
//! ```text
//! cargo test -p bgfdi-sim --release --test properties -- --ignored --nocapture
//! ```
//!
//! The random stream is fixed (seed `BGFDI_PROPTEST_SEED`, default 0x5eed) so that every run
//! checks the same cases; a failure panics with the shrunk (minimal) model text.

use bgfdi_model::ast::{BinOp, Expr};
use bgfdi_model::Kind;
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
        let inverted: BTreeSet<usize> = c.inverted.values().flatten().copied().collect();
        let direct: BTreeSet<usize> = c.direct.values().flatten().copied().collect();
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

fn equations_property(g: &Graph, raw: &Raw, tally: &Tally) -> Result<(), TestCaseError> {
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
            let t = eqs.display(eqs.rates[i]);
            Ok((t.clone(), parse_printed(&t)?))
        })
        .collect::<Result<_, TestCaseError>>()?;
    let outputs: Vec<(String, Expr)> = eqs
        .outputs
        .iter()
        .map(|o| {
            let t = eqs.display(o.expr);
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
