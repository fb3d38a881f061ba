//! The isolability limit of a model computed independently of the DBG: a structural
//! analysis of the bond graph's equations (junction laws, element laws, sensors) with a
//! Dulmage–Mendelsohn decomposition, as in Krysander and Frisk's structural analysis. No
//! causality, no DBG, no expression is used: only which variables each equation reads.
//!
//! Fault `f_i` is detectable iff one of its equations lies in the over-determined part
//! `M⁺` of the model; `f_i` is isolable from `f_j` iff one of its equations lies in
//! `(M \ eqs(f_j))⁺`. Two components can be told apart by some residual iff one is
//! isolable from the other. The extended residual set must tell apart exactly those.

mod common;

use bgfdi_diagnosis::{DiagnosticBondGraph, FaultSignatureMatrix};
use bgfdi_model::{Kind, Model, SensorKind, Sym};
use std::collections::{BTreeMap, BTreeSet};

fn load(path: &str) -> Model {
    let p = format!("{}/../../{path}", env!("CARGO_MANIFEST_DIR"));
    let src = std::fs::read_to_string(&p).unwrap();
    bgfdi_model::parse_model(path, &src).unwrap()
}

/// Unknowns: `e_b`, `f_b` per bond (ids `2b`, `2b+1`), and one per storage element (its
/// state and its derivative as one variable: mixed causality).
struct Structure {
    /// Each equation: the unknowns it reads.
    eqs: Vec<BTreeSet<usize>>,
    /// Each component: the equations it enters.
    faults: BTreeMap<String, BTreeSet<usize>>,
}

/// What an expression of the model's pool reads, through lets: the components (the
/// parameters, and the sensors whose measured value a controller reads) and the unknowns
/// of the graph (a state, a bond's effort or flow) read by name.
fn reads(
    m: &Model,
    id: bgfdi_expr::Id,
    x_of: &BTreeMap<usize, usize>,
    comps: &mut BTreeSet<String>,
    vars: &mut Vec<usize>,
) {
    for v in m.pool.vars(id) {
        match m.syms[v as usize] {
            Sym::Param(i) => {
                comps.insert(m.params[i].name.clone());
            }
            Sym::Sensor(k) => {
                comps.insert(m.sensors[k].name.clone());
            }
            Sym::Let(l) => reads(m, m.lets[l].expr, x_of, comps, vars),
            Sym::State(e) => vars.push(x_of[&e]),
            Sym::Effort(b) => vars.push(2 * b),
            Sym::Flow(b) => vars.push(2 * b + 1),
            _ => {}
        }
    }
}

fn structure(m: &Model) -> Structure {
    let nb = m.bonds.len();
    let e = |b: usize| 2 * b;
    let f = |b: usize| 2 * b + 1;
    let x_of: BTreeMap<usize, usize> = m
        .elements
        .iter()
        .enumerate()
        .filter(|(_, el)| el.kind.is_storage())
        .enumerate()
        .map(|(n, (id, _))| (id, 2 * nb + n))
        .collect();
    let mut eqs: Vec<BTreeSet<usize>> = Vec::new();
    let mut faults: BTreeMap<String, BTreeSet<usize>> = BTreeMap::new();
    let mut add = |eqs: &mut Vec<BTreeSet<usize>>, vars: &[usize], params: &BTreeSet<String>| {
        eqs.push(vars.iter().copied().collect());
        for p in params {
            faults.entry(p.clone()).or_default().insert(eqs.len() - 1);
        }
    };
    let none = BTreeSet::new();
    for (id, el) in m.elements.iter().enumerate() {
        let mut params = BTreeSet::new();
        let mut read: Vec<usize> = Vec::new();
        if let Some(l) = &el.law {
            reads(m, l.expr, &x_of, &mut params, &mut read);
        }
        if let Some(md) = el.modulus {
            reads(m, md, &x_of, &mut params, &mut read);
        }
        let with = |own: &[usize]| -> Vec<usize> { own.iter().chain(&read).copied().collect() };
        let b0 = el.bonds.first().copied();
        match el.kind {
            Kind::Zero | Kind::One => {
                let (common, other): (&dyn Fn(usize) -> usize, &dyn Fn(usize) -> usize) =
                    if el.kind == Kind::Zero {
                        (&e, &f)
                    } else {
                        (&f, &e)
                    };
                for w in el.bonds.windows(2) {
                    add(&mut eqs, &[common(w[0]), common(w[1])], &none);
                }
                let all: Vec<usize> = el.bonds.iter().map(|&b| other(b)).collect();
                add(&mut eqs, &all, &none);
            }
            Kind::Se | Kind::MSe => add(&mut eqs, &with(&[e(b0.unwrap())]), &params),
            Kind::Sf | Kind::MSf => add(&mut eqs, &with(&[f(b0.unwrap())]), &params),
            Kind::R => add(&mut eqs, &with(&[e(b0.unwrap()), f(b0.unwrap())]), &params),
            Kind::C | Kind::I => {
                let x = x_of[&id];
                let b = b0.unwrap();
                let (law, rate) = if el.kind == Kind::C {
                    (e(b), f(b))
                } else {
                    (f(b), e(b))
                };
                add(&mut eqs, &with(&[law, x]), &params);
                add(&mut eqs, &[rate, x], &none);
            }
            Kind::TF | Kind::MTF => {
                let (a, b) = (el.bonds[0], el.bonds[1]);
                add(&mut eqs, &with(&[e(a), e(b)]), &params);
                add(&mut eqs, &with(&[f(a), f(b)]), &params);
            }
            Kind::GY | Kind::MGY => {
                let (a, b) = (el.bonds[0], el.bonds[1]);
                add(&mut eqs, &with(&[e(a), f(b)]), &params);
                add(&mut eqs, &with(&[e(b), f(a)]), &params);
            }
        }
    }
    for s in &m.sensors {
        let b = m.elements[s.junction].bonds[0];
        let v = if s.kind == SensorKind::De { e(b) } else { f(b) };
        add(&mut eqs, &[v], &[s.name.clone()].into_iter().collect());
    }
    Structure { eqs, faults }
}

/// The over-determined part `M⁺` of the equations `keep`: the equations reachable by
/// alternating paths from those a maximum matching leaves unmatched.
fn overdetermined(eqs: &[BTreeSet<usize>], keep: &[bool]) -> BTreeSet<usize> {
    let n_var = eqs.iter().flatten().max().map_or(0, |v| v + 1);
    let mut var_eq: Vec<Option<usize>> = vec![None; n_var];
    let mut eq_var: Vec<Option<usize>> = vec![None; eqs.len()];
    fn augment(
        q: usize,
        eqs: &[BTreeSet<usize>],
        seen: &mut [bool],
        var_eq: &mut [Option<usize>],
        eq_var: &mut [Option<usize>],
    ) -> bool {
        for &v in &eqs[q] {
            if seen[v] {
                continue;
            }
            seen[v] = true;
            if var_eq[v].is_none() || augment(var_eq[v].unwrap(), eqs, seen, var_eq, eq_var) {
                var_eq[v] = Some(q);
                eq_var[q] = Some(v);
                return true;
            }
        }
        false
    }
    for q in (0..eqs.len()).filter(|&q| keep[q]) {
        let mut seen = vec![false; n_var];
        augment(q, eqs, &mut seen, &mut var_eq, &mut eq_var);
    }
    let mut plus = BTreeSet::new();
    let mut stack: Vec<usize> = (0..eqs.len())
        .filter(|&q| keep[q] && eq_var[q].is_none())
        .collect();
    while let Some(q) = stack.pop() {
        if !plus.insert(q) {
            continue;
        }
        for &v in &eqs[q] {
            if let Some(q2) = var_eq[v] {
                stack.push(q2);
            }
        }
    }
    plus
}

/// Pairs of components (by name, sorted) that some residual can tell apart, and the
/// detectable components: the structural limit.
fn limit(m: &Model, components: &[String]) -> (BTreeSet<(String, String)>, BTreeSet<String>) {
    let mut s = structure(m);
    // A component no equation reads (a parameter of an initial value only) is undetectable.
    for c in components {
        s.faults.entry(c.clone()).or_default();
    }
    let all = vec![true; s.eqs.len()];
    let plus = overdetermined(&s.eqs, &all);
    let detectable: BTreeSet<String> = s
        .faults
        .iter()
        .filter(|(_, q)| q.iter().any(|e| plus.contains(e)))
        .map(|(n, _)| n.clone())
        .collect();
    let isolable_from = |i: &str, j: &str| {
        let keep: Vec<bool> = (0..s.eqs.len())
            .map(|q| !s.faults[j].contains(&q))
            .collect();
        let p = overdetermined(&s.eqs, &keep);
        s.faults[i].iter().any(|q| p.contains(q))
    };
    let names: Vec<&String> = s.faults.keys().collect();
    let mut apart = BTreeSet::new();
    for (a, i) in names.iter().enumerate() {
        for j in &names[a + 1..] {
            if isolable_from(i, j) || isolable_from(j, i) {
                apart.insert(((*i).clone(), (*j).clone()));
            }
        }
    }
    (apart, detectable)
}

/// The same two sets read from a Fault Signature Matrix.
fn of_fsm(fsm: &FaultSignatureMatrix) -> (BTreeSet<(String, String)>, BTreeSet<String>) {
    common::told_apart(&fsm.components.iter().collect::<Vec<_>>())
}

/// Groups of components that nothing tells apart, as sorted name lists.
fn groups(names: &BTreeSet<String>, apart: &BTreeSet<(String, String)>) -> Vec<Vec<String>> {
    let mut left: Vec<String> = names.iter().cloned().collect();
    let mut out = Vec::new();
    while let Some(first) = left.first().cloned() {
        let (g, rest): (Vec<String>, Vec<String>) = left.into_iter().partition(|n| {
            *n == first || {
                let key = if *n < first {
                    (n.clone(), first.clone())
                } else {
                    (first.clone(), n.clone())
                };
                !apart.contains(&key)
            }
        });
        out.push(g);
        left = rest;
    }
    out
}

#[test]
fn the_extended_set_reaches_the_structural_limit_of_the_ema() {
    let m = load("models/ema.bg");
    let (dbg, ext) = DiagnosticBondGraph::extended(&m).unwrap();
    let fsm = FaultSignatureMatrix::derive(&m, &dbg);
    let names: Vec<String> = fsm.components.iter().map(|c| c.name.clone()).collect();
    let (apart, detectable) = limit(&m, &names);
    let names: BTreeSet<String> = detectable.clone();
    // The limit the issue states: K_m, p and the four sensors alone; the rest grouped only
    // where components share one equation.
    let g = groups(&names, &apart);
    let singles: BTreeSet<&str> = g
        .iter()
        .filter(|g| g.len() == 1)
        .map(|g| g[0].as_str())
        .collect();
    assert_eq!(
        singles,
        ["K_m", "i_m", "omega_m", "p", "v_L", "v_r"]
            .into_iter()
            .collect(),
        "{g:?}"
    );
    let mut multi: Vec<Vec<String>> = g.into_iter().filter(|g| g.len() > 1).collect();
    multi.sort();
    let expect: Vec<Vec<&str>> = vec![
        vec!["F_aer", "M_L"],
        vec!["J_m", "R_fm"],
        vec!["L_w", "R_w", "U_s"],
        vec!["M_r", "R_fr"],
        vec!["R_cL", "k_cL"],
        vec!["R_cr", "k_cr"],
    ];
    assert_eq!(multi, expect);

    // The DBG's own four residuals stay below it; the extended set meets it exactly.
    let base = FaultSignatureMatrix::derive(&m, &DiagnosticBondGraph::derive(&m).unwrap());
    let (b_apart, b_det) = of_fsm(&base);
    assert_eq!(b_det, detectable);
    assert!(b_apart.is_subset(&apart) && b_apart.len() < apart.len());
    let (x_apart, x_det) = of_fsm(&fsm);
    assert_eq!(x_det, detectable);
    assert_eq!(x_apart, apart);
    assert_eq!(ext.classes, 12);
    // Found by exact search: no four residuals reach it (log2 of 12 classes allows 4).
    // Six residuals: five can reach the structural limit, and six reach it while their
    // level-seeing residuals (the whole mechanical balance, no integrated state, among
    // them) separate what all level-seeing candidates can.
    assert!(ext.exact);
    assert_eq!(dbg.residuals.len(), 6);
    assert!(!dbg.residuals[4].uses_integral);
}

/// Every model of the repository with sensors and a DBG: the extended set tells apart
/// exactly the components the structural analysis can, and detects the same.
#[test]
fn the_extended_set_reaches_the_structural_limit_of_every_test_model() {
    let root = format!("{}/../..", env!("CARGO_MANIFEST_DIR"));
    let mut files: Vec<String> = Vec::new();
    for dir in [
        "models",
        "tests/models",
        "tests/models/textbook",
        "tests/models/fields",
        "tests/models/numerics",
    ] {
        for e in std::fs::read_dir(format!("{root}/{dir}")).unwrap() {
            let p = e.unwrap().path();
            if p.extension().is_some_and(|x| x == "bg") {
                files.push(format!(
                    "{dir}/{}",
                    p.file_name().unwrap().to_str().unwrap()
                ));
            }
        }
    }
    files.sort();
    let mut checked = 0;
    let mut grew = Vec::new();
    let mut short = Vec::new();
    for f in files {
        let src = std::fs::read_to_string(format!("{root}/{f}")).unwrap();
        let Ok(m) = bgfdi_model::parse_model(&f, &src) else {
            continue;
        };
        if m.sensors.is_empty() || m.elements.iter().any(|e| e.field.is_some()) {
            continue; // multiport fields couple ports through their laws: not modelled here
        }
        let Ok((dbg, ext)) = DiagnosticBondGraph::extended(&m) else {
            continue;
        };
        let fsm = FaultSignatureMatrix::derive(&m, &dbg);
        let names: Vec<String> = fsm.components.iter().map(|c| c.name.clone()).collect();
        let (apart, det) = limit(&m, &names);
        let (x_apart, x_det) = of_fsm(&fsm);
        assert_eq!(x_det, det, "{f}: detectable components");
        // Never more than the structure allows. Equal, unless relations that would be
        // singular somewhere (a division by a modulated modulus) were left out.
        assert!(
            x_apart.is_subset(&apart),
            "{f}: claims pairs the structure cannot tell apart"
        );
        if ext.notes.iter().any(|n| n.contains("singular")) {
            short.push(f.clone());
        } else {
            assert_eq!(x_apart, apart, "{f}: pairs told apart ({ext:?})");
        }
        let base = FaultSignatureMatrix::derive(&m, &DiagnosticBondGraph::derive(&m).unwrap());
        if of_fsm(&base).0.len() < apart.len() {
            grew.push(f.clone());
        }
        checked += 1;
    }
    // The models of the suite with sensors (fields excepted), and those where the DBG's
    // own residuals stay below the limit.
    assert!(checked >= 45, "checked {checked}");
    assert!(grew.len() >= 15, "{grew:?}");
    // The crank–slider and the pendulum (their other inversions divide by `sin θ`) and
    // the diode circuit (the diode's exponential law inverted is a log of a current).
    assert!(short.len() <= 3, "{short:?}");
}
