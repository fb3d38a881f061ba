//! Multiport fields: parsing into port elements, the port laws' reads of the other ports,
//! and the Maxwell reciprocity check of C- and I-fields.

use bgfdi_model::{parse_model, Kind, Model, Severity, Sym};

const SPRINGS: &str = "param k_1 = 100\nparam k_2 = 200\nparam k_c = 50\nSe F = 1\nI m1 = 1\nI m2 = 2\n\
field C springs (a, b) : e_a = k_1 * q_a + k_c * (q_a - q_b), e_b = k_2 * q_b + COUPLING init q_a = 0.01\n\
1 v1\n1 v2\nF -> v1\nv1 -> m1, springs.a\nv2 -> m2, springs.b\n";

fn springs(coupling: &str) -> Model {
    let src = SPRINGS.replace("COUPLING", coupling);
    parse_model("springs.bg", &src).unwrap_or_else(|d| panic!("{}", d.render_plain()))
}

fn reciprocity_warnings(m: &Model) -> Vec<String> {
    m.warnings
        .problems
        .iter()
        .filter(|p| p.code == "bgfdi::field-reciprocity" && p.severity == Severity::Warning)
        .map(|p| p.message.clone())
        .collect()
}

#[test]
fn a_field_is_one_port_element_per_port_reading_the_other_ports() {
    let m = springs("k_c * (q_b - q_a)");
    let a = m
        .elements
        .iter()
        .position(|e| e.name == "springs.a")
        .unwrap();
    let b = m
        .elements
        .iter()
        .position(|e| e.name == "springs.b")
        .unwrap();
    for &p in &[a, b] {
        assert_eq!(m.elements[p].kind, Kind::C);
        assert_eq!(m.elements[p].field.as_deref(), Some("springs"));
    }
    assert_eq!(m.elements[a].state.as_deref(), Some("springs.q_a"));
    assert_eq!(m.elements[a].initial, 0.01);
    assert_eq!(m.elements[b].initial, 0.0);
    // Port a's law reads port b's state (and its own as the local `q`).
    let law_a = m.elements[a].law.as_ref().unwrap().expr;
    let reads: Vec<Sym> = m
        .pool
        .vars(law_a)
        .into_iter()
        .map(|v| m.syms[v as usize])
        .collect();
    assert!(reads.contains(&Sym::State(b)), "{reads:?}");
    assert!(
        !reads.contains(&Sym::State(a)),
        "its own state is a local: {reads:?}"
    );
    assert!(reciprocity_warnings(&m).is_empty());
}

#[test]
fn a_non_reciprocal_c_field_is_reported() {
    let m = springs("2 * k_c * (q_b - q_a)");
    let w = reciprocity_warnings(&m);
    assert_eq!(w.len(), 1, "{w:?}");
    assert!(w[0].contains("-50") && w[0].contains("-100"), "{}", w[0]);
}

#[test]
fn an_r_field_flow_read_uses_the_ports_power_in_convention() {
    // Port c's bond points out of the field: its power-in flow is minus the bond's flow.
    let src = "param s = 1\nSf heat = 1\nC b1 = 1\nC b2 = 1\n\
field R rad (h, c) : f_h = s * (e_h - e_c), f_c = -f_h\n0 T1\n0 T2\n\
heat -> T1\nT1 -> b1, rad.h\nT2 -> b2\nrad.c -> T2\n";
    let m = parse_model("rad.bg", src).unwrap_or_else(|d| panic!("{}", d.render_plain()));
    let c = m.elements.iter().position(|e| e.name == "rad.c").unwrap();
    let h = m.elements.iter().position(|e| e.name == "rad.h").unwrap();
    let hb = m.elements[h].bonds[0];
    let law_c = m.elements[c].law.as_ref().unwrap().expr;
    // f_c = -f_h where f_h, the bond of h points into the field: + flow(bond of h).
    let val = m.pool.eval(law_c, &|v| match m.syms[v as usize] {
        Sym::Flow(b) if b == hb => 3.0,
        _ => f64::NAN,
    });
    assert_eq!(val, -3.0);
}
