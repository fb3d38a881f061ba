//! The random bond-graph generator of the property tests, shared by
//! `crates/sim/tests/properties.rs` and `crates/diagnosis/tests/properties.rs` (included
//! there by path): a random connected bond graph written as model TEXT, and the proptest
//! runner with its seed and tally. See the module docs of `properties.rs` for the shapes.
//!
//! [`graphs`] / [`check`] draw the plain graphs; [`graphs_with`] / [`check_with`] add the
//! optional classes of [`Options`] (dependent storage, resistive sub-graphs, monotone
//! nonlinear R laws, no storage), recorded per case in [`Graph::classes`]. The plain
//! stream is unchanged by them: a property run with [`check`] sees the same cases as before.
#![allow(dead_code)]

use bgfdi_model::{Kind, Model};
use proptest::prelude::*;
use proptest::sample::Index;
use proptest::test_runner::{Config, RngSeed, TestCaseError, TestError, TestRunner};
use std::cell::Cell;
use std::collections::{BTreeSet, HashMap};
use std::f64::consts::PI;
use std::fmt::Write as _;

// ---------------------------------------------------------------------------------------
// Generator
// ---------------------------------------------------------------------------------------

/// Which structure the graph is drawn with (see the module docs).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Shape {
    Any,
    Integral,
    Derivative,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Family {
    pub shape: Shape,
    pub lossless: bool,
}

pub const ANY: Family = Family {
    shape: Shape::Any,
    lossless: false,
};
pub const INTEGRAL: Family = Family {
    shape: Shape::Integral,
    lossless: false,
};
pub const DERIVATIVE: Family = Family {
    shape: Shape::Derivative,
    lossless: false,
};
pub const LOSSLESS_ANY: Family = Family {
    shape: Shape::Any,
    lossless: true,
};
pub const LOSSLESS_INTEGRAL: Family = Family {
    shape: Shape::Integral,
    lossless: true,
};

/// A link between two junctions: 0, 1 a bond, 2 a TF, 3 a GY.
#[derive(Clone, Debug)]
pub struct RawLink {
    pub kind: u8,
    pub forward: bool,
    /// log10 of the modulus magnitude, in [-1, 1] (halved when rendered).
    pub modulus: f64,
    pub negative: bool,
}

#[derive(Clone, Debug)]
pub struct RawJunction {
    pub one: bool,
    /// The junction it hangs from in the tree (junction 0 is the root).
    pub parent: Index,
    pub link: RawLink,
    pub sensor: bool,
}

#[derive(Clone, Debug)]
pub struct RawElement {
    pub junction: Index,
    /// Mapped to C, I or R according to the family.
    pub kind: u8,
    pub spec: ElementSpec,
}

/// How an element is written.
#[derive(Clone, Debug)]
pub struct ElementSpec {
    /// Bond from the junction to the element (else from the element to the junction).
    pub toward: bool,
    /// Which way the law is written (shorthand, explicit, nonlinear).
    pub form: u8,
    /// log10 of the coefficient, in [-1, 1].
    pub value: f64,
    /// Initial state (storage only): sign and log10 magnitude.
    pub init: f64,
    pub init_negative: bool,
    pub named_state: bool,
    pub via_let: bool,
}

#[derive(Clone, Debug)]
pub struct RawSource {
    pub junction: Index,
    pub effort: bool,
    pub toward_junction: bool,
    pub form: u8,
    pub value: f64,
}

#[derive(Clone, Debug)]
pub struct Raw {
    pub family: Family,
    pub junctions: Vec<RawJunction>,
    pub extra: Vec<(Index, Index, RawLink)>,
    pub elements: Vec<RawElement>,
    pub sources: Vec<RawSource>,
    /// Seed of the random evaluation points of property (e).
    pub points: u64,
    /// The optional classes this case was drawn with ([`Options::default`]: none, and the
    /// fields below are empty / false).
    pub options: Options,
    /// Dependent-storage and resistive sub-graphs hung on the random graph.
    pub motifs: Vec<RawMotif>,
    /// Laws of the R elements, in the order they are written (cycled), where drawn from
    /// the monotone set.
    pub laws: Vec<RawLaw>,
    /// The case has no storage at all (non-lossless `Any` only): every C and I is an R.
    pub stateless: bool,
}

/// Optional classes of graph drawn by [`graphs_with`] / [`check_with`], each with a
/// probability per case; all 0 by default, which is the plain generator of [`graphs`]
/// (same random stream, same cases).
///
/// * `dependent`: storage sub-graphs that force storage into derivative causality in the
///   behavioural model: two storage elements of the same kind on one junction (two C on a
///   0-junction, two I on a 1-junction), a storage element on each side of a TF (same
///   junction kinds) or a GY (different kinds), or one more storage element of the
///   junction's own kind on an existing junction;
/// * `loops`: resistive sub-graphs, zero-order causal loops where no storage element fixes
///   the variables between the resistors: two R on one junction hung from the graph, a
///   chain of alternating junctions with one R on each (series R on a 0-junction behind a
///   1-junction R...), and the same chain closed back onto the graph (a resistive mesh);
/// * `monotone`: the share of R laws drawn from a set of strictly monotone laws that are
///   zero at zero (all odd but the last), in either written form (`e = g(f)` or
///   `f = g(e)`, so that the causality needs some of them inverted): `k x |x|`, `k sign(x) |x|^a` (a = 0.5, 1.5, 3), `k sign(x) sqrt(|x|)`,
///   `k x^3`, `k x + c x^3`, `k x + c x |x|`, `k (exp(x) - exp(-x))`, `k x |x| + c x`
///   (these four have no closed-form inverse: inverted numerically) and `k (exp(x) - 1)`
///   (inverted by a logarithm; bounded below);
///   The other R laws keep the plain generator's forms, but for its saturating
///   `f = k tanh(e)` (no solution beyond `k`), written `f = e / k` instead;
/// * `stateless`: no storage at all (non-lossless `Any` graphs; every C and I becomes an R).
///
/// Lossless families get only the storage sub-graphs, with linear laws.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Options {
    pub dependent: f64,
    pub loops: f64,
    pub monotone: f64,
    pub stateless: f64,
}

/// Every optional class, each in a good share of the cases.
pub const CLASSES: Options = Options {
    dependent: 0.5,
    loops: 0.5,
    monotone: 0.5,
    stateless: 0.08,
};

/// A sub-graph hung on the random graph (see [`Options`]).
#[derive(Clone, Debug)]
pub struct RawMotif {
    /// Resistive (algebraic loops) or storage (dependent storage).
    pub resistive: bool,
    /// Which sub-graph of its class.
    pub shape: u8,
    /// The junction of the random graph it hangs from, and how.
    pub at: Index,
    pub link: RawLink,
    /// The inner two-port of a storage pair across a TF or GY, or the link that closes a
    /// resistive chain back onto the graph.
    pub inner: RawLink,
    /// Kind of its first junction.
    pub one: bool,
    /// Length of a resistive chain (2 to 4 junctions).
    pub len: u8,
    /// Storage laws may be nonlinear (most are linear: a dependent storage law must be
    /// solved for its state in closed form).
    pub nonlinear: bool,
    pub specs: Vec<ElementSpec>,
}

/// A law of an R element from the monotone set (see [`Options`]).
#[derive(Clone, Debug)]
pub struct RawLaw {
    pub monotone: bool,
    pub law: u8,
    /// Written `e = g(f)` (else `f = g(e)`).
    pub effort_out: bool,
    /// log10 of the second coefficient, in [-1, 0.5].
    pub coef2: f64,
}

pub fn raw_link() -> impl Strategy<Value = RawLink> {
    (0u8..4, any::<bool>(), -1.0f64..1.0, any::<bool>()).prop_map(
        |(kind, forward, modulus, negative)| RawLink {
            kind,
            forward,
            modulus,
            negative,
        },
    )
}

pub fn raw_junction() -> impl Strategy<Value = RawJunction> {
    (
        any::<bool>(),
        any::<Index>(),
        raw_link(),
        prop::bool::weighted(0.2),
    )
        .prop_map(|(one, parent, link, sensor)| RawJunction {
            one,
            parent,
            link,
            sensor,
        })
}

pub fn raw_element() -> impl Strategy<Value = RawElement> {
    (
        any::<Index>(),
        0u8..6,
        any::<bool>(),
        0u8..5,
        -1.0f64..1.0,
        (-1.0f64..0.3, any::<bool>()),
        any::<bool>(),
        prop::bool::weighted(0.2),
    )
        .prop_map(
            |(junction, kind, toward, form, value, (init, init_negative), named_state, via_let)| {
                RawElement {
                    junction,
                    kind,
                    spec: ElementSpec {
                        toward,
                        form,
                        value,
                        init,
                        init_negative,
                        named_state,
                        via_let,
                    },
                }
            },
        )
}

pub fn raw_source() -> impl Strategy<Value = RawSource> {
    (
        any::<Index>(),
        any::<bool>(),
        prop::bool::weighted(0.8),
        0u8..4,
        -1.0f64..1.0,
    )
        .prop_map(
            |(junction, effort, toward_junction, form, value)| RawSource {
                junction,
                effort,
                toward_junction,
                form,
                value,
            },
        )
}

/// How an element is written, drawn alone.
pub fn element_spec() -> impl Strategy<Value = ElementSpec> {
    raw_element().prop_map(|e| e.spec)
}

pub fn raw_motif() -> impl Strategy<Value = RawMotif> {
    (
        any::<bool>(),
        0u8..6,
        any::<Index>(),
        raw_link(),
        raw_link(),
        any::<bool>(),
        2u8..=4,
        prop::bool::weighted(0.25),
        prop::collection::vec(element_spec(), 4),
    )
        .prop_map(
            |(resistive, shape, at, link, inner, one, len, nonlinear, specs)| RawMotif {
                resistive,
                shape,
                at,
                link,
                inner,
                one,
                len,
                nonlinear,
                specs,
            },
        )
}

pub fn raw_law(p: f64) -> impl Strategy<Value = RawLaw> {
    (
        prop::bool::weighted(p.clamp(0.0, 1.0)),
        0u8..11,
        any::<bool>(),
        -1.0f64..0.5,
    )
        .prop_map(|(monotone, law, effort_out, coef2)| RawLaw {
            monotone,
            law,
            effort_out,
            coef2,
        })
}

/// Random graphs of one of `families` with the optional classes of `options`.
pub fn graphs_with(
    families: Vec<Family>,
    max_junctions: usize,
    options: Options,
) -> impl Strategy<Value = Raw> {
    let w = |p: f64| prop::bool::weighted(p.clamp(0.0, 1.0));
    (
        graphs(families, max_junctions),
        (w(options.dependent), w(options.loops), w(options.stateless)),
        prop::collection::vec(raw_motif(), 1..=3),
        prop::collection::vec(raw_law(options.monotone), 1..=6),
    )
        .prop_map(
            move |(mut raw, (dependent, loops, stateless), motifs, laws)| {
                raw.options = options;
                raw.motifs = motifs
                    .into_iter()
                    .filter(|m| if m.resistive { loops } else { dependent })
                    .collect();
                raw.laws = if options.monotone > 0.0 {
                    laws
                } else {
                    Vec::new()
                };
                raw.stateless = stateless;
                raw
            },
        )
}

/// Random graphs of one of `families`, with up to `max_junctions` junctions.
pub fn graphs(families: Vec<Family>, max_junctions: usize) -> impl Strategy<Value = Raw> {
    (
        prop::sample::select(families),
        prop::collection::vec(raw_junction(), 1..=max_junctions),
        prop::collection::vec((any::<Index>(), any::<Index>(), raw_link()), 0..=2),
        prop::collection::vec(raw_element(), 0..=2 * max_junctions),
        prop::collection::vec(raw_source(), 1..=2),
        any::<u64>(),
    )
        .prop_map(
            |(family, junctions, extra, elements, sources, points)| Raw {
                family,
                junctions,
                extra,
                elements,
                sources,
                points,
                options: Options::default(),
                motifs: Vec::new(),
                laws: Vec::new(),
                stateless: false,
            },
        )
}

/// A rendered graph: the model text, and what the energy check needs.
#[derive(Clone, Debug)]
pub struct Graph {
    pub text: String,
    pub family: Family,
    /// Capacitance or inertance (effective value) of every C and I, by element name.
    pub storage: HashMap<String, f64>,
    /// Some R law is nonlinear (it cannot be inverted if the causality needs it).
    pub nonlinear_r: bool,
    /// What the case was built with (the optional classes of [`Options`]).
    pub classes: Classes,
}

/// The optional classes a rendered case contains, as built (whether the causality then
/// makes storage dependent or a loop algebraic is for the properties to measure).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Classes {
    /// Storage sub-graphs (dependent storage).
    pub storage_motifs: usize,
    /// Resistive sub-graphs (algebraic loops).
    pub resistive_motifs: usize,
    /// R laws from the monotone set, and how many of them have no closed-form inverse.
    pub monotone_laws: usize,
    pub implicit_laws: usize,
    /// No storage at all.
    pub stateless: bool,
}

struct Writer {
    family: Family,
    params: String,
    lets: String,
    signals: BTreeSet<&'static str>,
    decls: String,
    bonds: String,
    sensors: String,
    /// Bonds at each junction so far.
    degree: Vec<usize>,
    junction_one: Vec<bool>,
    count: usize,
    storage: HashMap<String, f64>,
    nonlinear_r: bool,
    laws: Vec<RawLaw>,
    r_count: usize,
    classes: Classes,
}

/// `10^x`, printed in shortest round-trip form.
pub fn num(x: f64) -> f64 {
    let v = 10f64.powf(x);
    // Keep the values short in minimal failing models.
    let r = (v * 1e4).round() / 1e4;
    if r > 0.0 {
        r
    } else {
        v
    }
}

impl Writer {
    fn name(&mut self, prefix: &str) -> String {
        self.count += 1;
        format!("{prefix}{}", self.count)
    }

    fn link(&mut self, a: usize, b: usize, l: &RawLink) {
        let (a_one, b_one) = (self.junction_one[a], self.junction_one[b]);
        let mut kind = match l.kind {
            0 | 1 => 0,
            2 => 1,
            _ => 2,
        };
        if self.family.shape != Shape::Any {
            // Bonds and TFs between junctions of different kinds, GYs between the same.
            if a_one == b_one {
                kind = 2;
            } else if kind == 2 {
                kind = 0;
            }
        }
        self.link_kind(a, b, kind, l);
    }

    /// A new junction (index returned).
    fn junction(&mut self, one: bool) -> usize {
        let j = self.junction_one.len();
        self.junction_one.push(one);
        self.degree.push(0);
        let _ = writeln!(self.decls, "{} j{j}", if one { 1 } else { 0 });
        j
    }

    /// A link of the given kind (0 a bond, 1 a TF, 2 a GY), whatever the shape.
    fn link_kind(&mut self, a: usize, b: usize, kind: u8, l: &RawLink) {
        let (x, y) = if l.forward { (a, b) } else { (b, a) };
        self.degree[a] += 1;
        self.degree[b] += 1;
        if kind == 0 {
            let _ = writeln!(self.bonds, "j{x} -> j{y}");
            return;
        }
        let kw = if kind == 1 { "TF" } else { "GY" };
        let n = self.name(kw);
        let m = num(0.5 * l.modulus) * if l.negative { -1.0 } else { 1.0 };
        let _ = writeln!(self.params, "param m_{n} = {m}");
        let _ = writeln!(self.decls, "{kw} {n} = m_{n}");
        let _ = writeln!(self.bonds, "j{x} -> {n}\n{n} -> j{y}");
    }

    /// Hang a C, I or R on junction `j`.
    fn element(&mut self, kind: Kind, j: usize, e: &ElementSpec) {
        let lossless = self.family.lossless;
        let n = self.name(kind.keyword());
        let scale = if lossless { 0.5 } else { 1.0 };
        let value = num(scale * e.value);
        let (coef, effective) = if e.via_let {
            // A let with `pi` (kept by name in printed equations, inlined when compiled).
            let p = value * 2.0;
            let _ = writeln!(self.params, "param k_{n} = {p}");
            let _ = writeln!(self.lets, "let l_{n} = k_{n} / (2 * pi)");
            (format!("l_{n}"), p / (2.0 * PI))
        } else {
            let _ = writeln!(self.params, "param k_{n} = {value}");
            (format!("k_{n}"), value)
        };
        if kind.is_storage() {
            self.storage.insert(n.clone(), effective);
        }
        // Linear forms only in lossless graphs (the energy formula is the linear one).
        let forms = match (kind, lossless) {
            (Kind::R, _) => 5,
            (_, true) => 2,
            _ => 3,
        };
        if kind == Kind::R && e.form % forms >= 3 {
            self.nonlinear_r = true;
        }
        let monotone = if kind == Kind::R && !self.laws.is_empty() {
            let l = self.laws[self.r_count % self.laws.len()].clone();
            self.r_count += 1;
            l.monotone.then_some(l)
        } else {
            None
        };
        let law = match (kind, e.form % forms) {
            (Kind::R, _) if monotone.is_some() => {
                let l = monotone.unwrap();
                self.nonlinear_r = true;
                self.classes.monotone_laws += 1;
                let (y, x) = if l.effort_out { ("e", "f") } else { ("f", "e") };
                let c2 = num(l.coef2);
                let g = match l.law {
                    0 => format!("{coef} * {x} * abs({x})"),
                    1 => format!("{coef} * sign({x}) * abs({x})^1.5"),
                    2 => format!("{coef} * sign({x}) * abs({x})^0.5"),
                    3 => format!("{coef} * sign({x}) * abs({x})^3"),
                    4 => format!("{coef} * sign({x}) * sqrt(abs({x}))"),
                    5 => format!("{coef} * {x}^3"),
                    6 => format!("{coef} * {x} + {c2} * {x}^3"),
                    7 => format!("{coef} * {x} + {c2} * {x} * abs({x})"),
                    8 => format!("{coef} * (exp({x}) - exp(-{x}))"),
                    9 => format!("{coef} * {x} * abs({x}) + {c2} * {x}"),
                    // Monotone but bounded below (no solution where the graph asks for
                    // less than -k): the closed-form inverse is a logarithm.
                    _ => format!("{coef} * (exp({x}) - 1)"),
                };
                if (6..=9).contains(&l.law) {
                    self.classes.implicit_laws += 1;
                }
                format!(": {y} = {g}")
            }
            (Kind::C, 0) | (Kind::I, 0) | (Kind::R, 0) => format!("= {coef}"),
            (Kind::C, 1) => format!(": e = q / {coef}"),
            (Kind::C, _) => format!(": e = q / {coef} + 0.1 * q^3"),
            (Kind::I, 1) => format!(": f = p / {coef}"),
            (Kind::I, _) => format!(": f = p / {coef} + 0.1 * tanh(p)"),
            (Kind::R, 1) => format!(": e = {coef} * f"),
            (Kind::R, 2) => format!(": f = e / {coef}"),
            (Kind::R, 3) => format!(": e = {coef} * f + 0.1 * f * abs(f)"),
            // A saturating law (no solution beyond its bound) only in the plain generator:
            // with the optional classes, where every law should have a solution, its
            // conductance form instead.
            (Kind::R, _) if !self.laws.is_empty() => format!(": f = e / {coef}"),
            (Kind::R, _) => format!(": f = {coef} * tanh(e)"),
            _ => unreachable!(),
        };
        let _ = write!(self.decls, "{} {n} {law}", kind.keyword());
        if kind.is_storage() {
            if e.named_state {
                let _ = write!(self.decls, " state x_{n}");
            }
            let v = num(e.init) * if e.init_negative { -1.0 } else { 1.0 };
            if lossless || e.form & 1 == 0 {
                let _ = write!(self.decls, " init {v}");
            }
        }
        self.decls.push('\n');
        self.degree[j] += 1;
        if e.toward {
            let _ = writeln!(self.bonds, "j{j} -> {n}");
        } else {
            let _ = writeln!(self.bonds, "{n} -> j{j}");
        }
    }

    fn source(&mut self, effort: bool, j: usize, s: &RawSource) {
        let kw = if effort { "Se" } else { "Sf" };
        let var = if effort { "e" } else { "f" };
        let n = self.name(kw);
        let v = num(s.value);
        let _ = writeln!(self.params, "param k_{n} = {v}");
        let law = match s.form {
            0 => format!("= k_{n}"),
            1 => {
                self.signals.insert("signal on = step(0)");
                format!("= k_{n} * on")
            }
            2 => format!(": {var} = k_{n} * sin(t)"),
            _ => {
                self.signals.insert("signal wave = sine(1, 0.5, 0.25)");
                format!("= k_{n} * wave")
            }
        };
        let _ = writeln!(self.decls, "{kw} {n} {law}");
        self.degree[j] += 1;
        if s.toward_junction {
            let _ = writeln!(self.bonds, "{n} -> j{j}");
        } else {
            let _ = writeln!(self.bonds, "j{j} -> {n}");
        }
    }
}

/// The storage element that takes its preferred causality on a junction of this kind
/// (`own`), and the one that hangs there as an extra (the other kind).
pub fn storage_kinds(shape: Shape, one: bool) -> (Kind, Kind) {
    let integral = match shape {
        Shape::Derivative => !one,
        _ => one,
    };
    if integral {
        (Kind::I, Kind::C)
    } else {
        (Kind::C, Kind::I)
    }
}

pub fn render(raw: &Raw) -> Graph {
    let fam = raw.family;
    let n = raw.junctions.len();
    let mut w = Writer {
        family: fam,
        params: String::new(),
        lets: String::new(),
        signals: BTreeSet::new(),
        decls: String::new(),
        bonds: String::new(),
        sensors: String::new(),
        degree: vec![0; n],
        junction_one: raw.junctions.iter().map(|j| j.one).collect(),
        count: 0,
        storage: HashMap::new(),
        nonlinear_r: false,
        laws: raw.laws.clone(),
        r_count: 0,
        classes: Classes::default(),
    };
    // No storage at all: only for non-lossless `Any` graphs (the constructed shapes are
    // built on storage).
    let stateless = raw.stateless && fam.shape == Shape::Any && !fam.lossless;
    w.classes.stateless = stateless;
    for (i, j) in raw.junctions.iter().enumerate() {
        let _ = writeln!(w.decls, "{} j{i}", if j.one { 1 } else { 0 });
        if j.sensor {
            let kw = if j.one { "Df" } else { "De" };
            let _ = writeln!(w.sensors, "{kw} y{i} on j{i}");
        }
    }
    for i in 1..n {
        let p = raw.junctions[i].parent.index(i);
        w.link(p, i, &raw.junctions[i].link.clone());
    }
    if fam.shape == Shape::Any {
        for (a, b, l) in &raw.extra {
            let (a, b) = (a.index(n), b.index(n));
            if a != b {
                w.link(a, b, l);
            }
        }
    }
    let blank = ElementSpec {
        toward: true,
        form: 0,
        value: 0.0,
        init: -0.3,
        init_negative: false,
        named_state: false,
        via_let: false,
    };
    // The storage that every junction of a constructed shape carries.
    if fam.shape != Shape::Any {
        for j in 0..n {
            let (own, _) = storage_kinds(fam.shape, w.junction_one[j]);
            let mut e = blank.clone();
            e.init = -0.3 + 0.1 * j as f64;
            e.value = 0.1 * (j % 5) as f64;
            w.element(own, j, &e);
        }
    }
    for e in &raw.elements {
        let j = e.junction.index(n);
        let one = w.junction_one[j];
        let kind = match fam.shape {
            Shape::Any => match (e.kind / 2, fam.lossless) {
                (0, _) => Kind::C,
                (1, _) => Kind::I,
                (_, true) => storage_kinds(Shape::Integral, one).1,
                _ => Kind::R,
            },
            shape => {
                if e.kind % 3 == 2 && !fam.lossless {
                    Kind::R
                } else {
                    storage_kinds(shape, one).1
                }
            }
        };
        let kind = if stateless { Kind::R } else { kind };
        w.element(kind, j, &e.spec);
    }
    for m in &raw.motifs {
        if m.resistive && fam.lossless || !m.resistive && stateless {
            continue;
        }
        motif(&mut w, m, n);
    }
    if !fam.lossless {
        for s in &raw.sources {
            let j = s.junction.index(n);
            let effort = match fam.shape {
                Shape::Any => s.effort,
                // Se on 1-junctions, Sf on 0-junctions: they never fight the storage.
                _ => w.junction_one[j],
            };
            w.source(effort, j, s);
        }
    }
    // Every junction needs two bonds.
    for j in 0..w.degree.len() {
        while w.degree[j] < 2 {
            let one = w.junction_one[j];
            let kind = match (fam.shape, fam.lossless) {
                (Shape::Any, false) => Kind::R,
                (Shape::Any, true) => storage_kinds(Shape::Integral, one).1,
                (shape, _) => storage_kinds(shape, one).1,
            };
            let mut e = blank.clone();
            e.init = 0.1;
            w.element(kind, j, &e);
        }
    }
    let mut text = String::from("model random\n");
    text.push_str(&w.params);
    text.push_str(&w.lets);
    for s in &w.signals {
        text.push_str(s);
        text.push('\n');
    }
    text.push_str(&w.decls);
    text.push_str(&w.bonds);
    text.push_str(&w.sensors);
    Graph {
        text,
        family: fam,
        storage: w.storage,
        nonlinear_r: w.nonlinear_r,
        classes: w.classes,
    }
}

/// Hang a sub-graph of [`Options`] on the first `n` junctions (those of the random tree).
fn motif(w: &mut Writer, m: &RawMotif, n: usize) {
    let at = m.at.index(n);
    let own = |one: bool| if one { Kind::I } else { Kind::C };
    let two_port = |l: &RawLink| if l.kind.is_multiple_of(2) { 1u8 } else { 2u8 };
    // Storage laws: linear unless the motif allows nonlinear ones (lossless graphs always
    // get linear ones from `element`).
    let spec = |k: usize| {
        let mut s = m.specs[k % m.specs.len()].clone();
        if !m.nonlinear {
            s.form %= 2;
        }
        s
    };
    if !m.resistive {
        w.classes.storage_motifs += 1;
        match m.shape % 3 {
            // Two storage elements of the junction's own kind on a new junction.
            0 => {
                let j = w.junction(m.one);
                w.link(at, j, &m.link);
                w.element(own(m.one), j, &spec(0));
                w.element(own(m.one), j, &spec(1));
            }
            // One on each side of a TF (same junction kinds) or GY (different kinds).
            1 => {
                let kind = two_port(&m.inner);
                let a = w.junction(m.one);
                let b = w.junction(if kind == 1 { m.one } else { !m.one });
                w.link(at, a, &m.link);
                w.element(own(m.one), a, &spec(0));
                w.link_kind(a, b, kind, &m.inner);
                let b_one = w.junction_one[b];
                w.element(own(b_one), b, &spec(1));
            }
            // One more storage element of its own kind on an existing junction.
            _ => {
                let one = w.junction_one[at];
                w.element(own(one), at, &spec(0));
            }
        }
        return;
    }
    w.classes.resistive_motifs += 1;
    match m.shape % 3 {
        // Two R on a new junction.
        0 => {
            let j = w.junction(m.one);
            w.link(at, j, &m.link);
            w.element(Kind::R, j, &m.specs[0]);
            w.element(Kind::R, j, &m.specs[1]);
        }
        // A chain of alternating junctions with one R each, open (1) or closed back onto
        // the graph (2): a resistive mesh.
        shape => {
            let mut prev = at;
            let mut one = m.one;
            for k in 0..m.len as usize {
                let j = w.junction(one);
                if k == 0 {
                    w.link(prev, j, &m.link);
                } else {
                    let l = RawLink {
                        forward: (m.specs[k % 4].init_negative) ^ (k % 2 == 0),
                        ..m.link.clone()
                    };
                    w.link_kind(prev, j, 0, &l);
                }
                w.element(Kind::R, j, &m.specs[k % 4]);
                prev = j;
                one = !one;
            }
            if shape == 2 {
                w.link(prev, (at + 1) % n, &m.inner);
            }
        }
    }
}

// ---------------------------------------------------------------------------------------
// Running properties
// ---------------------------------------------------------------------------------------

pub fn seed() -> u64 {
    std::env::var("BGFDI_PROPTEST_SEED")
        .ok()
        .and_then(|s| {
            let s = s.trim();
            s.strip_prefix("0x")
                .map(|h| u64::from_str_radix(h, 16).ok())
                .unwrap_or_else(|| s.parse().ok())
        })
        .unwrap_or(0x5eed)
}

/// Cases checked and skipped (filtered out) by a property.
#[derive(Default)]
pub struct Tally {
    pub checked: Cell<usize>,
    pub skipped: Cell<usize>,
    /// Largest error measure seen (relative energy drift, relative mismatch).
    pub worst: Cell<f64>,
    /// Cases with a sensor the DBG compares directly (causality property).
    pub direct: Cell<usize>,
    /// Named counters (cases exercising a class, refusals by code...), printed at the end.
    pub counts: std::cell::RefCell<std::collections::BTreeMap<String, usize>>,
    /// Named largest values (worst error per class), printed with the counters.
    pub worst_of: std::cell::RefCell<std::collections::BTreeMap<String, f64>>,
}

impl Tally {
    pub fn check(&self) {
        self.checked.set(self.checked.get() + 1);
    }
    pub fn skip(&self) {
        self.skipped.set(self.skipped.get() + 1);
    }
    pub fn note(&self, v: f64) {
        self.worst.set(self.worst.get().max(v));
    }
    /// Add one to the counter `what`.
    pub fn count(&self, what: &str) {
        *self
            .counts
            .borrow_mut()
            .entry(what.to_string())
            .or_default() += 1;
    }
    /// The counter `what`.
    pub fn get(&self, what: &str) -> usize {
        self.counts.borrow().get(what).copied().unwrap_or(0)
    }
    /// Record `v` as a candidate for the largest value of `what`.
    pub fn note_of(&self, what: &str, v: f64) {
        let mut m = self.worst_of.borrow_mut();
        let e = m.entry(what.to_string()).or_insert(0.0);
        *e = e.max(v);
    }
}

pub fn parse(g: &Graph) -> Result<Model, TestCaseError> {
    bgfdi_model::parse_model("random.bg", &g.text).map_err(|d| {
        TestCaseError::fail(format!(
            "the generated model does not parse:\n{}",
            d.render_plain()
        ))
    })
}

/// Run `property` on `cases` random graphs of `families`; panic with the minimal failing
/// model text. Returns the number of cases the property checked (not skipped).
pub fn check(
    name: &str,
    cases: u32,
    families: Vec<Family>,
    max_junctions: usize,
    property: impl Fn(&Graph, &Raw, &Tally) -> Result<(), TestCaseError>,
) -> usize {
    run(name, cases, graphs(families, max_junctions), property)
        .checked
        .get()
}

/// [`check`] on graphs with the optional classes of `options` ([`graphs_with`]); returns
/// the tally (its `classes` counts what the property saw exercised).
pub fn check_with(
    name: &str,
    cases: u32,
    families: Vec<Family>,
    max_junctions: usize,
    options: Options,
    property: impl Fn(&Graph, &Raw, &Tally) -> Result<(), TestCaseError>,
) -> Tally {
    run(
        name,
        cases,
        graphs_with(families, max_junctions, options),
        property,
    )
}

fn run(
    name: &str,
    cases: u32,
    strategy: impl Strategy<Value = Raw>,
    property: impl Fn(&Graph, &Raw, &Tally) -> Result<(), TestCaseError>,
) -> Tally {
    let config = Config {
        cases,
        failure_persistence: None,
        rng_seed: RngSeed::Fixed(seed()),
        max_shrink_iters: 4096,
        ..Config::default()
    };
    let mut runner = TestRunner::new(config);
    let tally = Tally::default();
    let start = std::time::Instant::now();
    // `BGFDI_PROPTEST_SLOW=<seconds>`: print the cases that take longer.
    let slow: Option<f64> = std::env::var("BGFDI_PROPTEST_SLOW")
        .ok()
        .and_then(|s| s.trim().parse().ok());
    let result = runner.run(&strategy, |raw| {
        let g = render(&raw);
        let t0 = std::time::Instant::now();
        let r = property(&g, &raw, &tally);
        if let Some(limit) = slow {
            let dt = t0.elapsed().as_secs_f64();
            if dt > limit {
                eprintln!("{name}: slow case ({dt:.1} s):\n{}", g.text);
            }
        }
        r
    });
    match result {
        Ok(()) => {
            eprintln!(
                "{name}: {cases} cases, {} checked, {} skipped, {} with a directly compared DBG sensor, worst error {:.2e}, {:.2} s",
                tally.checked.get(),
                tally.skipped.get(),
                tally.direct.get(),
                tally.worst.get(),
                start.elapsed().as_secs_f64()
            );
            let counts = tally.counts.borrow();
            if !counts.is_empty() {
                let list: Vec<String> = counts.iter().map(|(k, v)| format!("{k} {v}")).collect();
                eprintln!("{name}: {}", list.join(", "));
            }
            let worst = tally.worst_of.borrow();
            if !worst.is_empty() {
                let list: Vec<String> = worst.iter().map(|(k, v)| format!("{k} {v:.2e}")).collect();
                eprintln!("{name}: worst {}", list.join(", "));
            }
        }
        Err(TestError::Fail(why, raw)) => {
            let g = render(&raw);
            panic!(
                "{name}: property violated: {why}\nminimal model ({:?}):\n{}",
                g.family, g.text
            )
        }
        Err(TestError::Abort(why)) => panic!("{name}: aborted: {why}"),
    }
    tally
}

pub fn cases_10k() -> u32 {
    std::env::var("BGFDI_PROPTEST_CASES")
        .ok()
        .and_then(|s| s.trim().parse().ok())
        .unwrap_or(10_000)
}
