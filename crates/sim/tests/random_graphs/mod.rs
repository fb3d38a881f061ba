//! The random bond-graph generator of the property tests, shared by
//! `crates/sim/tests/properties.rs` and `crates/diagnosis/tests/properties.rs` (included
//! there by path): a random connected bond graph written as model TEXT, and the proptest
//! runner with its seed and tally. See the module docs of `properties.rs` for the shapes.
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
        let law = match (kind, e.form % forms) {
            (Kind::C, 0) | (Kind::I, 0) | (Kind::R, 0) => format!("= {coef}"),
            (Kind::C, 1) => format!(": e = q / {coef}"),
            (Kind::C, _) => format!(": e = q / {coef} + 0.1 * q^3"),
            (Kind::I, 1) => format!(": f = p / {coef}"),
            (Kind::I, _) => format!(": f = p / {coef} + 0.1 * tanh(p)"),
            (Kind::R, 1) => format!(": e = {coef} * f"),
            (Kind::R, 2) => format!(": f = e / {coef}"),
            (Kind::R, 3) => format!(": e = {coef} * f + 0.1 * f * abs(f)"),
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
    };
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
        w.element(kind, j, &e.spec);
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
    for j in 0..n {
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
    let result = runner.run(&graphs(families, max_junctions), |raw| {
        let g = render(&raw);
        property(&g, &raw, &tally)
    });
    match result {
        Ok(()) => eprintln!(
            "{name}: {cases} cases, {} checked, {} skipped, {} with a directly compared DBG sensor, worst error {:.2e}, {:.2} s",
            tally.checked.get(),
            tally.skipped.get(),
            tally.direct.get(),
            tally.worst.get(),
            start.elapsed().as_secs_f64()
        ),
        Err(TestError::Fail(why, raw)) => {
            let g = render(&raw);
            panic!(
                "{name}: property violated: {why}\nminimal model ({:?}):\n{}",
                g.family, g.text
            )
        }
        Err(TestError::Abort(why)) => panic!("{name}: aborted: {why}"),
    }
    tally.checked.get()
}

pub fn cases_10k() -> u32 {
    std::env::var("BGFDI_PROPTEST_CASES")
        .ok()
        .and_then(|s| s.trim().parse().ok())
        .unwrap_or(10_000)
}
