//! Causality and causal paths of the EMA.

use bgfdi_model::{Model, Sym};
use bgfdi_structure::{
    assign_causality, CausalGraph, CausalityOptions, Preference, StorageCausality, Var,
};

fn ema() -> Model {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../models/ema.bg");
    let src = std::fs::read_to_string(path).unwrap();
    bgfdi_model::parse_model("models/ema.bg", &src).unwrap()
}

fn param_var(m: &Model, name: &str) -> Var {
    let p = m.param(name).unwrap();
    Var::Sym(m.sym_var(Sym::Param(p)).unwrap())
}

#[test]
fn integral_causality_is_complete_and_conflict_free() {
    let m = ema();
    let c = assign_causality(&m, &CausalityOptions::default());
    assert!(c.report.is_ok(), "{:?}", c.report);
    assert!(c.report.arbitrary.is_empty());
    assert_eq!(c.storage.len(), 6);
    assert!(c.storage.values().all(|s| *s == StorageCausality::Integral));
    // Every junction has exactly one strong bond.
    for (id, el) in m.elements.iter().enumerate() {
        if el.kind.is_junction() {
            let strong = c.strong_bond(&m, id);
            assert!(strong.is_some(), "junction {}", el.name);
        }
    }
}

#[test]
fn causal_paths_by_reachability() {
    let m = ema();
    let c = assign_causality(&m, &CausalityOptions::default());
    let g = CausalGraph::new(&m, &c);
    let i_m = m.sensor("i_m").unwrap();
    let winding = m.element("em.winding").unwrap();
    // The current sensor reads the winding's flow, computed from its state through L_w.
    let anc = g.ancestors(&[Var::Measured(i_m)]);
    assert!(anc.contains(&Var::State(winding)));
    assert!(anc.contains(&param_var(&m, "L_w")));
    assert!(
        !anc.contains(&param_var(&m, "R_w")),
        "i = lambda / L_w does not involve R_w"
    );
    // The rate of the load momentum depends on F_aer and on the coupling, not on the motor.
    let load = m.element("load.mass").unwrap();
    let anc = g.ancestors(&[Var::Rate(load)]);
    assert!(anc.contains(&param_var(&m, "F_aer")));
    assert!(anc.contains(&param_var(&m, "k_cL")));
    assert!(!anc.contains(&param_var(&m, "K_m")));
    // The lead p reaches the motor's rate through the let n = p / (2 pi).
    let rotor = m.element("em.rotor").unwrap();
    assert!(g.reaches(param_var(&m, "p"), Var::Rate(rotor)));
    assert!(!g.reaches(param_var(&m, "M_L"), Var::Rate(rotor)));
}

#[test]
fn diagnostic_causality_keeps_the_compliances_integral() {
    // Preferred derivative causality with the four sensors inverted into sources: the
    // inertias take derivative causality; the two compliances sit between two measured
    // velocities and must stay integral (the Diagnostic Bond Graph of the paper).
    let m = ema();
    let c = assign_causality(
        &m,
        &CausalityOptions {
            preference: Preference::Derivative,
            invert_sensors: true,
        },
    );
    assert!(c.report.conflicts.is_empty(), "{:?}", c.report.conflicts);
    let names = |v: &[usize]| {
        v.iter()
            .map(|&e| m.elements[e].name.clone())
            .collect::<Vec<_>>()
    };
    assert_eq!(
        names(&c.report.non_preferred),
        ["mpt.spring", "coupling.spring"]
    );
    for (&e, sc) in &c.storage {
        let expect = if m.elements[e].kind == bgfdi_model::Kind::C {
            StorageCausality::Integral
        } else {
            StorageCausality::Derivative
        };
        assert_eq!(*sc, expect, "{}", m.elements[e].name);
    }
    assert_eq!(c.inverted.len(), 4);
    // Each inverted sensor gives a residual node.
    let g = CausalGraph::new(&m, &c);
    for k in 0..4 {
        assert!(g
            .definition(Var::Residual(bgfdi_model::SensorId(k)))
            .is_some());
    }
}
