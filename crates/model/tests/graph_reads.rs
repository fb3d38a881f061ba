//! Modulation by the graph's own variables: MTF/MGY moduli and MSe/MSf laws read storage
//! states by name, `effort(X)` and `flow(X)`; elsewhere such reads, unknown names, the
//! wrong variable of a junction, two-ports and non-storage states are located errors.

use bgfdi_model::{parse_model, Model, Problem, Severity, Sym};

fn ok(src: &str) -> Model {
    parse_model("reads.bg", src).unwrap_or_else(|d| panic!("{}", d.render_plain()))
}

/// The only error of a refused file.
fn only_error(src: &str) -> Problem {
    let d = match parse_model("reads.bg", src) {
        Ok(_) => panic!("expected an error for:\n{src}"),
        Err(d) => d,
    };
    let errs: Vec<&Problem> = d
        .problems
        .iter()
        .filter(|p| p.severity == Severity::Error)
        .collect();
    assert_eq!(errs.len(), 1, "{}", d.render_plain());
    errs[0].clone()
}

/// The symbols an expression reads.
fn syms(m: &Model, id: bgfdi_expr::Id) -> Vec<Sym> {
    m.pool
        .vars(id)
        .into_iter()
        .map(|v| m.syms[v as usize])
        .collect()
}

/// A flywheel on `shaft` driving a slider through a crank whose modulus is `MODULUS`; an
/// angle `theta` integrated from the shaft speed; a feedback force `FORCE` on the slider.
const BASE: &str = "
param J = 1
param r = 0.1
param c = 2
Se T = 1
1 shaft
I fly = J state p_w
MTF crank = MODULUS
1 slider
C spring = 1
R damper = 1
MSe push : e = FORCE
MSf w : f = flow(shaft)
0 ang
C angle = 1 state theta
T -> shaft
shaft -> fly, crank
crank -> slider
slider -> spring, damper
push -> slider
w -> ang
ang -> angle
";

fn base(modulus: &str, force: &str) -> String {
    BASE.replace("MODULUS", modulus).replace("FORCE", force)
}

fn bond_of(m: &Model, el: &str) -> usize {
    m.elements[m.element(el).unwrap()].bonds[0]
}

#[test]
fn moduli_and_source_laws_read_states_efforts_and_flows() {
    let m = ok(&base(
        "r * cos(theta)",
        "-c * flow(slider) + effort(ang) - spring.q",
    ));
    let angle = m.element("angle").unwrap();
    let spring = m.element("spring").unwrap();
    let crank = &m.elements[m.element("crank").unwrap()];
    let ms = syms(&m, crank.modulus.unwrap());
    assert!(ms.contains(&Sym::State(angle)), "{ms:?}");
    assert_eq!(
        m.display_expr(crank.modulus.unwrap(), None),
        "r * cos(theta)"
    );
    let push = &m.elements[m.element("push").unwrap()];
    let ls = syms(&m, push.law.as_ref().unwrap().expr);
    // flow(slider): the common flow of the 1-junction, its first bond; effort(ang): the
    // 0-junction's common effort; spring.q: the default state name.
    let slider = &m.elements[m.element("slider").unwrap()];
    let ang = &m.elements[m.element("ang").unwrap()];
    assert!(ls.contains(&Sym::Flow(slider.bonds[0])), "{ls:?}");
    assert!(ls.contains(&Sym::Effort(ang.bonds[0])), "{ls:?}");
    assert!(ls.contains(&Sym::State(spring)), "{ls:?}");
    let w = &m.elements[m.element("w").unwrap()];
    let shaft = &m.elements[m.element("shaft").unwrap()];
    assert_eq!(
        syms(&m, w.law.as_ref().unwrap().expr),
        [Sym::Flow(shaft.bonds[0])]
    );
    // Printed names of the new symbols.
    assert_eq!(m.sym_name(Sym::State(angle), None), "theta");
    assert_eq!(
        m.sym_name(Sym::Flow(shaft.bonds[0]), None),
        "flow(T->shaft)"
    );
}

#[test]
fn one_port_reads_use_the_element_bond() {
    let m = ok(&base("r * flow(fly)", "effort(damper) + flow(spring)"));
    let crank = &m.elements[m.element("crank").unwrap()];
    assert_eq!(
        syms(&m, crank.modulus.unwrap()),
        [
            Sym::Param(m.param("r").unwrap()),
            Sym::Flow(bond_of(&m, "fly"))
        ]
    );
    let push = &m.elements[m.element("push").unwrap()];
    let ls = syms(&m, push.law.as_ref().unwrap().expr);
    assert!(ls.contains(&Sym::Effort(bond_of(&m, "damper"))));
    assert!(ls.contains(&Sym::Flow(bond_of(&m, "spring"))));
}

#[test]
fn reads_inside_a_submodel_are_qualified_like_sensors() {
    let src = "
param J = 1
submodel Crank(k) {
  1 in
  MTF m = k * cos(theta)
  MSf w : f = flow(in)
  0 ang
  C angle = 1 state theta
  1 out
  in -> m
  m -> out
  w -> ang
  ang -> angle
  port a = in
  port b = out
}
Se T = 1
I fly = J
R load = 1
use cr = Crank(k = 2)
T -> cr.a
cr.b -> load
";
    // The flywheel and the crank share the speed of a 1-junction.
    let src = src.replace("T -> cr.a", "1 s\nT -> s\ns -> fly, cr.a");
    let m = ok(&src);
    let angle = m.element("cr.angle").unwrap();
    assert_eq!(m.elements[angle].state.as_deref(), Some("cr.theta"));
    let crank = &m.elements[m.element("cr.m").unwrap()];
    assert!(syms(&m, crank.modulus.unwrap()).contains(&Sym::State(angle)));
    let w = &m.elements[m.element("cr.w").unwrap()];
    let inner = &m.elements[m.element("cr.in").unwrap()];
    assert_eq!(
        syms(&m, w.law.as_ref().unwrap().expr),
        [Sym::Flow(inner.bonds[0])]
    );
    // From the top level, inner elements are named by their qualified name.
    let src2 = src.replace("R load = 1", "MSe load : e = flow(cr.in) + cr.theta");
    let m2 = ok(&src2);
    let load = &m2.elements[m2.element("load").unwrap()];
    let ls = syms(&m2, load.law.as_ref().unwrap().expr);
    assert!(ls.contains(&Sym::State(m2.element("cr.angle").unwrap())));
}

/// (modulus, force, culprit under the caret, code, message)
type Case = (
    &'static str,
    &'static str,
    &'static str,
    &'static str,
    &'static str,
);

#[test]
fn refused_reads_are_located_errors() {
    let cases: [Case; 9] = [
        (
            "r * flow(shaf)",
            "0",
            "shaf",
            "bgfdi::unknown-node",
            "unknown element or junction `shaf` in `flow(...)`, in the modulus of `crank`",
        ),
        (
            "r",
            "effort(slider)",
            "slider",
            "bgfdi::graph-read",
            "`effort(slider)` reads a 1-junction, whose bonds share their flow, not their effort",
        ),
        (
            "r",
            "flow(ang)",
            "ang",
            "bgfdi::graph-read",
            "`flow(ang)` reads a 0-junction, whose bonds share their effort, not their flow",
        ),
        (
            "r * damper.q",
            "0",
            "damper.q",
            "bgfdi::graph-read",
            "`damper` is an R element and has no state",
        ),
        (
            "r * shaft.p",
            "0",
            "shaft.p",
            "bgfdi::graph-read",
            "`shaft` is a 1-junction and has no state",
        ),
        (
            "r * angle.q",
            "0",
            "angle.q",
            "bgfdi::unknown-name",
            "unknown name `angle.q` in the modulus of `crank`",
        ),
        (
            "r",
            "flow(crank)",
            "crank",
            "bgfdi::graph-read",
            "`flow(crank)` reads an MTF element, which has two bonds",
        ),
        (
            "r",
            "effort(2 * ang)",
            "effort(2 * ang)",
            "bgfdi::arity",
            "`effort` takes the name of one element or junction",
        ),
        (
            "r",
            "thetta",
            "thetta",
            "bgfdi::unknown-name",
            "unknown name `thetta` in the law of `push`",
        ),
    ];
    for (modulus, force, culprit, code, msg) in cases {
        let src = base(modulus, force);
        let p = only_error(&src);
        assert_eq!(
            (p.code, p.message.as_str()),
            (code, msg),
            "{modulus} / {force}"
        );
        assert_eq!(&src[p.span.clone()], culprit, "{modulus} / {force}");
    }
    // Hints: the renamed state, the suggestion of a state name.
    let p = only_error(&base("r * angle.q", "0"));
    assert_eq!(
        p.help.as_deref(),
        Some("the state of `angle` is named `theta`")
    );
    let p = only_error(&base("r", "thetta"));
    assert!(p.help.unwrap().contains("did you mean `theta`?"));
    let p = only_error(&base("r", "effort(slider)"));
    assert!(p.help.unwrap().contains("`flow(slider)`"));
}

#[test]
fn graph_reads_are_refused_outside_moduli_and_modulated_sources() {
    let cases = [
        // An R law, a TF modulus, a plain Se, a let.
        (
            BASE.replace("R damper = 1", "R damper : e = theta * f"),
            "theta",
            "The law of `damper` cannot read the state `theta` (of `angle`)",
        ),
        (
            BASE.replace("MTF crank = MODULUS", "TF crank = r * cos(theta)"),
            "theta",
            "The modulus of `crank` cannot read the state `theta` (of `angle`)",
        ),
        (
            BASE.replace("Se T = 1", "Se T = flow(shaft)"),
            "flow(shaft)",
            "The law of `T` cannot read `flow(shaft)`",
        ),
    ];
    for (src, culprit, msg) in cases {
        let src = src.replace("MODULUS", "r").replace("FORCE", "0");
        let p = only_error(&src);
        assert_eq!(p.code, "bgfdi::graph-read", "{msg}");
        assert_eq!(p.message, msg);
        assert_eq!(&src[p.span.clone()], culprit);
        assert!(p
            .help
            .unwrap()
            .contains("MTF and MGY and the laws of MSe and MSf"));
    }
    // A submodel argument is evaluated where bonds are not known yet: refused too (the
    // state is declared before the instance, so it is known to be one).
    let src = "
submodel S(k) {
  1 j
  MSe s = k
  j -> s
  port a = j
}
Sf v = 1
C c = 1 state x
0 n
use inst = S(k = x)
v -> n
n -> c, inst.a
";
    let d = parse_model("reads.bg", src).expect_err("refused");
    let p = d
        .problems
        .iter()
        .find(|p| p.code == "bgfdi::graph-read")
        .unwrap_or_else(|| panic!("{}", d.render_plain()));
    assert_eq!(
        p.message,
        "A submodel argument cannot read the state `x` (of `c`)"
    );
    assert_eq!(&src[p.span.clone()], "x");
}

#[test]
fn ambiguous_state_names_are_refused_where_states_are_read() {
    // A state named like a parameter: refused where the state is declared (parameters,
    // lets, signals, sensors and states share one namespace), with both places; the read
    // is not reported again.
    let src = base("r * J", "0").replace("state theta", "state J");
    let p = only_error(&src);
    assert_eq!(p.code, "bgfdi::duplicate");
    assert_eq!(
        p.message,
        "`J` is declared twice: as a parameter and as the state of `angle`"
    );
    assert_eq!(p.related.len(), 1);
    // Two elements with one state name.
    let src = base("r * cos(theta)", "0").replace("C spring = 1", "C spring = 1 state theta");
    let p = only_error(&src);
    assert_eq!(p.code, "bgfdi::duplicate");
    assert_eq!(
        p.message,
        "`theta` is declared twice: as the state of `spring` and as the state of `angle`"
    );
    assert_eq!(p.related.len(), 1);
    // Where no state is read, a state named like a parameter is refused all the same (it
    // was accepted before: the names of states are also output columns).
    let p = only_error(&base("r", "0").replace("state theta", "state J"));
    assert_eq!(p.code, "bgfdi::duplicate");
}
