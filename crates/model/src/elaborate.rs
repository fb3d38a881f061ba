//! Elaboration: from the syntax tree to a flat, validated [`Model`].
//!
//! Submodel instances are flattened (their names qualified by the instance path), names in
//! expressions are resolved to parameters, lets, signals, sensors and element-local
//! variables, and the bond graph is checked (bond counts, junction sizes, power direction
//! through two-ports, sensor placement, parameter values, fault modes). Every problem is
//! pushed to the list; elaboration carries on so that one run reports them all.

use crate::ast::{self, BinOp, FaultStmt, LawAst, Name, SigArg, Stmt};
use crate::diag::Problem;
use crate::model::*;
use bgfdi_expr::{FastHashMap as HashMap, FastHashSet as HashSet};
use bgfdi_expr::{Func, Id, Pool};
use std::collections::BTreeMap;
use std::ops::Range;

const RESERVED: [&str; 2] = ["t", "pi"];

/// Help of a graph read (a state, `effort(X)`, `flow(X)`) where it is not allowed.
const GRAPH_READ_HELP: &str = "the graph's own variables (states by name, `effort(X)`, `flow(X)`) are read by the moduli of MTF and MGY and the laws of MSe and MSf; an R, C or I law reads its own element's variables";

/// Deepest submodel nesting accepted (instantiation recurses once per level).
const MAX_NESTING: usize = 200;

/// Most elements, junctions, bonds and sensors a model may have once its submodel
/// instances are expanded (documented in docs/model-format.md). The expansion is counted
/// before anything is instantiated: a few lines of submodels that each use the previous
/// one twice would otherwise expand to millions of elements (gigabytes) before any other
/// check.
pub const MAX_ELEMENTS: u64 = 1_000_000;

/// What a value of an element must be where it is a number.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Need {
    /// A C or I coefficient: positive and finite.
    Positive,
    /// A resistance: non-negative and finite.
    NonNegative,
    /// A two-port modulus: finite and non-zero.
    NonZero,
}

impl Need {
    fn holds(self, v: f64) -> bool {
        v.is_finite()
            && match self {
                Need::Positive => v > 0.0,
                Need::NonNegative => v >= 0.0,
                Need::NonZero => v != 0.0,
            }
    }
    fn text(self) -> &'static str {
        match self {
            Need::Positive => "positive and finite",
            Need::NonNegative => "non-negative and finite",
            Need::NonZero => "finite and non-zero",
        }
    }
    fn help(self) -> &'static str {
        match self {
            Need::Positive => "a storage element with a zero or negative coefficient has no meaningful energy; check the parameter's value",
            Need::NonNegative => "a negative resistance would create energy; check the parameter's value",
            Need::NonZero => "a zero modulus disconnects the two ports and cannot be inverted",
        }
    }
}

/// A value checked at the nominal parameters, checked again with each fault's parameters.
#[derive(Clone, Debug)]
struct ValueCheck {
    element: ElementId,
    /// The coefficient or modulus expression.
    expr: Id,
    /// `resistance`, `capacitance`, `inertance`, `modulus`.
    what: &'static str,
    need: Need,
}

struct Pending<'a> {
    element: ElementId,
    law: &'a LawAst,
    env: HashMap<String, Id>,
    prefix: String,
}

#[derive(Default)]
struct Scope {
    /// Local node names (elements and junctions) of this scope.
    nodes: HashMap<String, ElementId>,
    /// Instances declared in this scope: name -> (ports, span).
    instances: HashMap<String, (BTreeMap<String, ElementId>, Range<usize>)>,
    /// Ports of this scope (when it is a submodel body).
    ports: BTreeMap<String, ElementId>,
    /// Local sensor names and where they were declared.
    sensors: HashMap<String, Range<usize>>,
    /// Names whose declaration failed (already reported): references to them are silent.
    failed: HashSet<String>,
}

struct Cx<'a> {
    src: &'a str,
    problems: &'a mut Vec<Problem>,
    pool: Pool,
    syms: Vec<Sym>,
    sym_index: HashMap<Sym, u32>,
    params: Vec<Parameter>,
    param_index: HashMap<String, ParamId>,
    lets: Vec<Let>,
    let_index: HashMap<String, LetId>,
    let_values: Vec<f64>,
    signals: Vec<Signal>,
    signal_index: HashMap<String, SignalId>,
    submodels: HashMap<String, &'a Stmt>,
    elements: Vec<Element>,
    element_index: HashMap<String, ElementId>,
    bonds: Vec<Bond>,
    sensors: Vec<Sensor>,
    sensor_index: HashMap<String, SensorId>,
    pending: Vec<Pending<'a>>,
    pending_modulus: Vec<(ElementId, &'a ast::Expr, HashMap<String, Id>)>,
    pending_init: Vec<(ElementId, &'a ast::Expr, HashMap<String, Id>)>,
    /// Storage elements by qualified state name (several when a name is used twice), filled
    /// as elements are declared (complete when laws and moduli are converted).
    state_index: HashMap<String, Vec<ElementId>>,
    /// Where each qualified state name was declared (its `state NAME`, else the element's
    /// name) and what it is, for clashes with later declarations.
    state_decls: HashMap<String, (Range<usize>, String)>,
    /// Qualified state names already refused as a clash: reads of them are follow-ons.
    clashed_states: HashSet<String>,
    /// The coefficients and moduli of the elements, checked again for each fault.
    value_checks: Vec<ValueCheck>,
    /// Elements that lost a bond to an earlier error: no "not connected" follow-on.
    tainted: HashSet<ElementId>,
    /// A bond named an unknown node: an unconnected element is then most likely the one
    /// that bond meant, so "not connected" is not reported on top.
    dropped_bond: bool,
}

/// Locals allowed in a law, by element kind, as (name, variable).
fn locals_of(kind: Kind) -> &'static [(&'static str, PortVar)] {
    match kind {
        Kind::R => &[("e", PortVar::Effort), ("f", PortVar::Flow)],
        Kind::C => &[
            ("q", PortVar::State),
            ("f", PortVar::Flow),
            ("e", PortVar::Effort),
        ],
        Kind::I => &[
            ("p", PortVar::State),
            ("e", PortVar::Effort),
            ("f", PortVar::Flow),
        ],
        _ => &[],
    }
}

/// Expression context.
struct Ctx<'e> {
    locals: &'static [(&'static str, PortVar)],
    /// The local that may not appear (the law's own output).
    output: Option<PortVar>,
    env: Option<&'e HashMap<String, Id>>,
    prefix: &'e str,
    time: bool,
    sensors: bool,
    /// May read the graph's own variables: storage states by name, `effort(X)`, `flow(X)`.
    graph: bool,
    what: &'e str,
}

pub fn elaborate(
    file_name: &str,
    src: &str,
    file: &ast::File,
    problems: &mut Vec<Problem>,
) -> Option<Model> {
    let mut cx = Cx {
        src,
        problems,
        pool: Pool::new(),
        syms: Vec::new(),
        sym_index: HashMap::default(),
        params: Vec::new(),
        param_index: HashMap::default(),
        lets: Vec::new(),
        let_index: HashMap::default(),
        let_values: Vec::new(),
        signals: Vec::new(),
        signal_index: HashMap::default(),
        submodels: HashMap::default(),
        elements: Vec::new(),
        element_index: HashMap::default(),
        bonds: Vec::new(),
        sensors: Vec::new(),
        sensor_index: HashMap::default(),
        pending: Vec::new(),
        pending_modulus: Vec::new(),
        pending_init: Vec::new(),
        state_index: HashMap::default(),
        state_decls: HashMap::default(),
        clashed_states: HashSet::default(),
        value_checks: Vec::new(),
        tainted: HashSet::default(),
        dropped_bond: false,
    };
    let _ = cx.src;
    let mut model_name: Option<(String, Option<String>, Range<usize>)> = None;
    let mut globals_seen: HashMap<String, Range<usize>> = HashMap::default();
    let mut body: Vec<&Stmt> = Vec::new();
    let mut faults: Vec<&Stmt> = Vec::new();

    // Pass 1: top-level declarations.
    for s in &file.stmts {
        match s {
            Stmt::Model { name, description } => {
                if let Some((_, _, first)) = &model_name {
                    let p = Problem::error(
                        "bgfdi::duplicate",
                        name.span.clone(),
                        "the model is named twice",
                    )
                    .label("second `model` line")
                    .also(first.clone(), "first named here")
                    .help("keep one `model NAME` line per file");
                    cx.problems.push(p);
                } else {
                    model_name = Some((name.text.clone(), description.clone(), name.span.clone()));
                }
            }
            Stmt::Param {
                name,
                value,
                unit,
                uncertainty,
                description,
            } => cx.declare_param(
                &mut globals_seen,
                name,
                value,
                unit,
                uncertainty,
                description,
            ),
            Stmt::Let { name, expr } => cx.declare_let(&mut globals_seen, name, expr),
            Stmt::Signal {
                name,
                kind,
                args,
                span,
            } => cx.declare_signal(&mut globals_seen, name, kind, args, span),
            Stmt::Submodel { name, .. } => cx.define_submodel(s, name),
            Stmt::Fault { .. } => faults.push(s),
            other => body.push(other),
        }
    }

    // The size of the expansion, before instantiating anything.
    if !cx.within_budget(&body) {
        return None;
    }

    // Pass 2: the top-level bond graph, instantiating submodels.
    let mut stack = Vec::new();
    let body_owned: Vec<Stmt> = Vec::new();
    let _ = body_owned;
    cx.instantiate(&body, "", &HashMap::default(), &mut stack, true);

    // Laws, moduli and initial values, now that every sensor, element and bond is known.
    cx.convert_pending();

    cx.check_graph();
    cx.check_field_reciprocity();

    // Faults.
    let mut fault_list = Vec::new();
    let mut fault_names: HashMap<String, Range<usize>> = HashMap::default();
    for s in faults {
        if let Some(f) = cx.fault(s, &mut fault_names) {
            fault_list.push(f);
        }
    }

    if cx.elements.is_empty()
        && !cx
            .problems
            .iter()
            .any(|p| p.severity == crate::Severity::Error)
    {
        cx.problems.push(
            Problem::error("bgfdi::empty-model", 0..0, "the model has no elements")
                .label("nothing to analyse")
                .help(
                    "declare elements (e.g. `R r1 = R_1`), junctions (`1 j`) and bonds (`a -> b`)",
                ),
        );
    }

    if !cx
        .problems
        .iter()
        .any(|p| p.severity == crate::Severity::Error)
    {
        cx.warn_unused(&fault_list);
    }

    let (name, description) = match model_name {
        Some((n, d, _)) => (n, d),
        None => (
            std::path::Path::new(file_name)
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_else(|| "model".into()),
            None,
        ),
    };
    Some(Model {
        name,
        description,
        pool: cx.pool,
        syms: cx.syms,
        params: cx.params,
        lets: cx.lets,
        signals: cx.signals,
        elements: cx.elements,
        bonds: cx.bonds,
        sensors: cx.sensors,
        faults: fault_list,
        warnings: crate::Diagnostics::empty(file_name, src),
    })
}

fn describe_nonfinite(v: f64) -> &'static str {
    if v.is_nan() {
        "NaN"
    } else {
        "infinite"
    }
}

/// Levenshtein distance, for "did you mean" hints.
fn distance(a: &str, b: &str) -> usize {
    let a: Vec<char> = a.chars().collect();
    let b: Vec<char> = b.chars().collect();
    let mut prev: Vec<usize> = (0..=b.len()).collect();
    for i in 1..=a.len() {
        let mut cur = vec![i; b.len() + 1];
        for j in 1..=b.len() {
            let c = if a[i - 1].eq_ignore_ascii_case(&b[j - 1]) {
                0
            } else {
                1
            };
            cur[j] = (prev[j] + 1).min(cur[j - 1] + 1).min(prev[j - 1] + c);
        }
        prev = cur;
    }
    prev[b.len()]
}

/// The closest candidate to `name`, if it is close enough to be a likely typo.
fn suggest<'a>(name: &str, candidates: impl Iterator<Item = &'a str>) -> Option<String> {
    let mut best: Option<(usize, &str)> = None;
    for c in candidates {
        let d = distance(name, c);
        if best.map(|(bd, _)| d < bd).unwrap_or(true) {
            best = Some((d, c));
        }
    }
    match best {
        Some((d, c)) if d <= 2.max(name.len() / 3) && d < name.len().max(1) => Some(c.to_string()),
        _ => None,
    }
}

fn list(names: impl Iterator<Item = String>) -> String {
    let mut v: Vec<String> = names.collect();
    v.sort();
    if v.is_empty() {
        "none".into()
    } else {
        v.join(", ")
    }
}

impl<'a> Cx<'a> {
    fn sym(&mut self, s: Sym) -> Id {
        let k = match self.sym_index.get(&s) {
            Some(&k) => k,
            None => {
                let k = self.syms.len() as u32;
                self.syms.push(s);
                self.sym_index.insert(s, k);
                k
            }
        };
        self.pool.var(k)
    }

    /// Declare top-level parameter `name` with its nominal value and uncertainty (both
    /// constant expressions). A value that is not a finite number is reported, and the
    /// parameter still declared (as NaN), so that its uses are follow-ons.
    fn declare_param(
        &mut self,
        globals_seen: &mut HashMap<String, Range<usize>>,
        name: &Name,
        value: &ast::Expr,
        unit: &Option<String>,
        uncertainty: &Option<(ast::Expr, bool)>,
        description: &Option<String>,
    ) {
        if !self.declare_global(globals_seen, name, "parameter") {
            return;
        }
        let v = self.const_value(value, "a parameter value");
        if let Some(v) = v {
            if !v.is_finite() {
                self.problems.push(
                    Problem::error(
                        "bgfdi::bad-value",
                        value.span(),
                        format!("parameter `{}` is {}", name.text, describe_nonfinite(v)),
                    )
                    .label("this value is not a finite number")
                    .help("give a finite nominal value"),
                );
            }
        }
        let unc = uncertainty.as_ref().and_then(|(e, relative)| {
                    let d = self.const_value(e, "an uncertainty")?;
                    if !(d.is_finite() && d >= 0.0) || (*relative && d >= 100.0) {
                        self.problems.push(
                            Problem::error(
                                "bgfdi::bad-value",
                                e.span(),
                                format!("the uncertainty of parameter `{}` is {d}", name.text),
                            )
                            .label("not a valid uncertainty")
                            .help("write `+- 15%` (a percentage from 0 to below 100) or `+- 0.2` (a finite half-width >= 0, in the parameter's unit)"),
                        );
                        return None;
                    }
                    Some(if *relative {
                        Uncertainty::Relative(d / 100.0)
                    } else {
                        Uncertainty::Absolute(d)
                    })
                });
        let id = ParamId(self.params.len());
        self.param_index.insert(name.text.clone(), id);
        self.params.push(Parameter {
            name: name.text.clone(),
            value: v.unwrap_or(f64::NAN),
            unit: unit.clone(),
            uncertainty: unc,
            description: description.clone(),
            span: name.span.clone(),
        });
    }

    /// Declare top-level let `name`, converted and evaluated at the nominal parameters: a
    /// let whose value is not finite is reported (unless its expression was refused, or it
    /// reads a parameter or let already reported).
    fn declare_let(
        &mut self,
        globals_seen: &mut HashMap<String, Range<usize>>,
        name: &Name,
        expr: &ast::Expr,
    ) {
        if !self.declare_global(globals_seen, name, "name") {
            return;
        }
        let ctx = Ctx {
            locals: &[],
            output: None,
            env: None,
            prefix: "",
            time: false,
            sensors: false,
            graph: false,
            what: "a `let` definition",
        };
        let before = self.problems.len();
        let converted = self.convert(expr, &ctx);
        let reported = self.problems.len() > before;
        let id = converted.unwrap_or_else(|| self.pool.num(f64::NAN));
        let value = self.nominal(id).unwrap_or(f64::NAN);
        // Every let has a finite value at the nominal parameters, as every
        // parameter does (one whose expression was refused, or that reads a
        // parameter or let already reported, is silent).
        if !value.is_finite() && !reported && !self.uses_bad_param(id) && !self.uses_bad_let(id) {
            self.problems.push(
                        Problem::error(
                            "bgfdi::bad-value",
                            expr.span(),
                            format!(
                                "let `{}` is {} at the nominal parameter values",
                                name.text,
                                describe_nonfinite(value)
                            ),
                        )
                        .label("not a finite number")
                        .help("a let is a derived quantity of the parameters: check for a division by zero, or a function outside its domain (sqrt or log of a negative number)"),
                    );
        }
        let lid = LetId(self.lets.len());
        self.let_index.insert(name.text.clone(), lid);
        self.let_values.push(value);
        self.lets.push(Let {
            name: name.text.clone(),
            expr: id,
            span: name.span.clone(),
        });
    }

    /// Declare top-level signal `name` (a signal whose kind or arguments are refused is
    /// still declared, as a constant 0, so that its uses are follow-ons).
    fn declare_signal(
        &mut self,
        globals_seen: &mut HashMap<String, Range<usize>>,
        name: &Name,
        kind: &Name,
        args: &[SigArg],
        span: &Range<usize>,
    ) {
        if !self.declare_global(globals_seen, name, "signal") {
            return;
        }
        let k = self.signal_kind(kind, args, span);
        let sid = SignalId(self.signals.len());
        self.signal_index.insert(name.text.clone(), sid);
        self.signals.push(Signal {
            name: name.text.clone(),
            kind: k.unwrap_or(SignalKind::Constant(0.0)),
            span: name.span.clone(),
        });
    }

    /// Record the definition `s` of submodel `name` (instantiated by `use`), and check its
    /// formal arguments; a second definition of the name is reported.
    fn define_submodel(&mut self, s: &'a Stmt, name: &Name) {
        if let Some(prev) = self.submodels.get(&name.text) {
            let first = match prev {
                Stmt::Submodel { name, .. } => name.span.clone(),
                _ => 0..0,
            };
            self.problems.push(
                Problem::error(
                    "bgfdi::duplicate",
                    name.span.clone(),
                    format!("submodel `{}` is defined twice", name.text),
                )
                .label("second definition")
                .also(first, "first defined here"),
            );
        } else {
            self.submodels.insert(name.text.clone(), s);
            self.check_formals(s);
        }
    }

    /// Convert the laws, moduli and initial values queued while instantiating, now that
    /// every sensor, element and bond is known.
    fn convert_pending(&mut self) {
        let pending = std::mem::take(&mut self.pending);
        for p in pending {
            self.convert_law(p.element, p.law, Some(&p.env), &p.prefix, false);
        }
        let pm = std::mem::take(&mut self.pending_modulus);
        for (el, expr, env) in pm {
            self.convert_modulus(el, expr, &env);
        }
        let pi = std::mem::take(&mut self.pending_init);
        for (el, expr, env) in pi {
            self.convert_init(el, expr, &env);
        }
    }

    fn declare_global(
        &mut self,
        seen: &mut HashMap<String, Range<usize>>,
        name: &Name,
        what: &str,
    ) -> bool {
        if RESERVED.contains(&name.text.as_str()) {
            self.problems.push(
                Problem::error(
                    "bgfdi::reserved",
                    name.span.clone(),
                    format!("`{}` is a reserved name", name.text),
                )
                .label("reserved")
                .help("`t` is time and `pi` the constant; choose another name"),
            );
            return false;
        }
        if Func::from_name(&name.text).is_some() {
            self.problems.push(
                Problem::error(
                    "bgfdi::reserved",
                    name.span.clone(),
                    format!("`{}` is the name of a built-in function", name.text),
                )
                .label("reserved")
                .help("choose another name"),
            );
            return false;
        }
        if let Some(first) = seen.get(&name.text) {
            self.problems.push(
                Problem::error(
                    "bgfdi::duplicate",
                    name.span.clone(),
                    format!("`{}` is declared twice", name.text),
                )
                .label(format!("second declaration of this {what}"))
                .also(first.clone(), "first declared here")
                .help("parameters, lets and signals share one namespace; rename one of them"),
            );
            return false;
        }
        seen.insert(name.text.clone(), name.span.clone());
        true
    }

    /// Number of elements, junctions, bonds and sensors `body` expands to (saturating),
    /// with the submodel sizes memoized; a recursive or unknown submodel counts 0 (it is
    /// reported when instantiated).
    fn expansion_size(
        &self,
        body: &[&Stmt],
        memo: &mut HashMap<String, u64>,
        stack: &mut Vec<String>,
    ) -> u64 {
        let mut n: u64 = 0;
        for s in body {
            n = n.saturating_add(match s {
                Stmt::Element { .. } | Stmt::Junction { .. } | Stmt::Sensor { .. } => 1,
                Stmt::Bonds { to, .. } => to.len() as u64,
                Stmt::Use { submodel, .. } => self.submodel_size(&submodel.text, memo, stack),
                _ => 0,
            });
        }
        n
    }

    fn submodel_size(
        &self,
        name: &str,
        memo: &mut HashMap<String, u64>,
        stack: &mut Vec<String>,
    ) -> u64 {
        if let Some(&n) = memo.get(name) {
            return n;
        }
        let Some(Stmt::Submodel { body, .. }) = self.submodels.get(name).copied() else {
            return 0;
        };
        if stack.iter().any(|s| s == name) || stack.len() >= MAX_NESTING {
            return 0;
        }
        stack.push(name.to_string());
        let refs: Vec<&Stmt> = body.iter().collect();
        let n = self.expansion_size(&refs, memo, stack);
        stack.pop();
        memo.insert(name.to_string(), n);
        n
    }

    /// Refuse a model that expands past [`MAX_ELEMENTS`], at the top-level instance that
    /// contributes most, naming the chain of instantiations that makes it so large.
    fn within_budget(&mut self, body: &[&'a Stmt]) -> bool {
        let mut memo = HashMap::default();
        let total = self.expansion_size(body, &mut memo, &mut Vec::new());
        if total <= MAX_ELEMENTS {
            return true;
        }
        // The biggest contributor at each level, and how many times it is used there.
        let biggest = |stmts: &[Stmt], memo: &HashMap<String, u64>| -> Option<(String, u64, u64)> {
            let mut uses: BTreeMap<&str, u64> = BTreeMap::new();
            for s in stmts {
                if let Stmt::Use { submodel, .. } = s {
                    *uses.entry(submodel.text.as_str()).or_default() += 1;
                }
            }
            uses.into_iter()
                .map(|(n, k)| (n.to_string(), k, memo.get(n).copied().unwrap_or(0)))
                .max_by_key(|(_, k, each)| k.saturating_mul(*each))
        };
        let top = body
            .iter()
            .filter_map(|s| match s {
                Stmt::Use { name, submodel, .. } => Some((
                    name,
                    submodel,
                    memo.get(&submodel.text).copied().unwrap_or(0),
                )),
                _ => None,
            })
            .max_by_key(|x| x.2);
        let (span, mut chain) = match top {
            Some((inst, sub, each)) => (
                inst.span.clone(),
                vec![format!("`use {} = {}` ({each})", inst.text, sub.text)],
            ),
            None => (0..0, vec![]),
        };
        let mut cur = top.map(|t| t.1.text.clone());
        let mut seen = HashSet::default();
        while let Some(name) = cur.take() {
            if !seen.insert(name.clone()) {
                break;
            }
            let Some(Stmt::Submodel { body, .. }) = self.submodels.get(&name).copied() else {
                break;
            };
            if let Some((child, k, each)) = biggest(body, &memo) {
                let times = match k {
                    1 => "once".to_string(),
                    2 => "twice".to_string(),
                    k => format!("{k} times"),
                };
                chain.push(format!("{name} uses {child} {times} ({each} each)"));
                cur = Some(child);
            }
        }
        let chain = if chain.is_empty() {
            "the file itself".to_string()
        } else {
            chain.join(" -> ")
        };
        self.problems.push(
            Problem::error(
                "bgfdi::too-large",
                span,
                format!(
                    "the model expands to {} elements, junctions, bonds and sensors, more than the {MAX_ELEMENTS} allowed",
                    if total == u64::MAX { "more than 18446744073709551615".to_string() } else { total.to_string() }
                ),
            )
            .label("this instance expands to most of them")
            .help(format!(
                "instantiation chain: {chain}; each submodel that uses the previous one several times multiplies the size: a model this large is most likely generated by mistake (the limit is in docs/model-format.md)"
            )),
        );
        false
    }

    /// A submodel's argument named like one of its own sensors or states: inside, a law
    /// reading the name would read the argument.
    fn check_formals(&mut self, def: &Stmt) {
        let Stmt::Submodel { formals, body, .. } = def else {
            return;
        };
        for s in body {
            let (what, n) = match s {
                Stmt::Sensor { name, .. } => ("a sensor".to_string(), name),
                Stmt::Element {
                    name,
                    state: Some(st),
                    field: None,
                    ..
                } => (format!("the state of `{}`", name.text), st),
                _ => continue,
            };
            if let Some(f) = formals.iter().find(|f| f.text == n.text) {
                let t = n.text.clone();
                self.clash(
                    &t,
                    (what, n.span.clone()),
                    ("an argument of the submodel".into(), f.span.clone()),
                );
            }
        }
    }

    /// The top-level parameter, let or signal named `name`: what it is and where.
    fn global_decl(&self, name: &str) -> Option<(String, Range<usize>)> {
        if let Some(&i) = self.param_index.get(name) {
            return Some(("a parameter".into(), self.params[i].span.clone()));
        }
        if let Some(&i) = self.let_index.get(name) {
            return Some(("a let".into(), self.lets[i].span.clone()));
        }
        if let Some(&i) = self.signal_index.get(name) {
            return Some(("a signal".into(), self.signals[i].span.clone()));
        }
        None
    }

    /// Report that `name` is declared twice in the namespace that expressions read and
    /// that names output columns: `a` is the new declaration, `b` the earlier one (each as
    /// what it is and where); the message points at the later of the two in the file and
    /// shows the other.
    fn clash(&mut self, name: &str, a: (String, Range<usize>), b: (String, Range<usize>)) {
        let (first, second) = if b.1.start <= a.1.start {
            (b, a)
        } else {
            (a, b)
        };
        self.problems.push(
            Problem::error(
                "bgfdi::duplicate",
                second.1.clone(),
                format!(
                    "`{name}` is declared twice: as {} and as {}",
                    first.0, second.0
                ),
            )
            .label(format!("declared again here, as {}", second.0))
            .also(first.1.clone(), format!("first declared here, as {}", first.0))
            .help("parameters, lets, signals, sensors and states share one namespace: laws read them by name, and sensors and states also name the columns of the simulation output and the rows of the fault tables; rename one of them"),
        );
    }

    /// A reserved name (`t`, `pi`, a built-in function) used for a sensor or a state.
    fn reserved_name(&mut self, name: &Name, what: &str) -> bool {
        let builtin = Func::from_name(&name.text).is_some();
        if !RESERVED.contains(&name.text.as_str()) && !builtin {
            return false;
        }
        let why = match name.text.as_str() {
            "t" => {
                "`t` is time: laws read it, and it is the first column of every simulation output"
                    .to_string()
            }
            "pi" => "`pi` is the constant".to_string(),
            other => format!("`{other}` is a built-in function"),
        };
        self.problems.push(
            Problem::error(
                "bgfdi::reserved",
                name.span.clone(),
                format!(
                    "`{}` is a reserved name and cannot name a {what}",
                    name.text
                ),
            )
            .label("reserved")
            .help(format!("{why}; choose another name")),
        );
        true
    }

    /// Checks of a storage element's state name `qualified` (declared at `span`, written
    /// `local` when given with `state NAME`): not reserved, not a second state of that
    /// name, not also a parameter, let or signal. Records it.
    fn declare_state(
        &mut self,
        qualified: &str,
        local: Option<&Name>,
        span: Range<usize>,
        element: &str,
    ) {
        let what = format!("the state of `{element}`");
        if let Some(l) = local {
            if self.reserved_name(l, "state") {
                return;
            }
            if let Some(g) = self.global_decl(&l.text) {
                let t = l.text.clone();
                self.clash(&t, (what.clone(), span.clone()), g);
                self.clashed_states.insert(qualified.to_string());
            }
        }
        if let Some(first) = self.state_decls.get(qualified).cloned() {
            self.clash(qualified, (what, span), (first.1, first.0));
            self.clashed_states.insert(qualified.to_string());
            return;
        }
        self.state_decls.insert(qualified.to_string(), (span, what));
    }

    /// Value of a constant expression: numbers, `pi`, arithmetic and functions.
    fn const_value(&mut self, e: &ast::Expr, what: &str) -> Option<f64> {
        let ctx = Ctx {
            locals: &[],
            output: None,
            env: None,
            prefix: "",
            time: false,
            sensors: false,
            graph: false,
            what,
        };
        let before = self.problems.len();
        let id = self.convert_const(e, &ctx)?;
        if self.problems.len() > before {
            return None;
        }
        self.nominal(id)
    }

    fn convert_const(&mut self, e: &ast::Expr, ctx: &Ctx) -> Option<Id> {
        // A constant may only use numbers and pi: check names first.
        let mut ok = true;
        walk_names(e, &mut |n: &Name| {
            if n.text != "pi" {
                ok = false;
                let help = if n.text == "t" {
                    "write a number here; a time-varying input is a signal (`signal s = ramp(0, 1)`) that drives a source".to_string()
                } else if ctx.what == "a parameter value" && self.let_index.contains_key(&n.text) {
                    // The name is a let already: the hint is about this declaration.
                    format!("`{}` is a `let`: a parameter is a number (a component faults may change), so a quantity derived from `{}` is not a parameter; declare this one with `let` instead of `param` (or give it a number)", n.text, n.text)
                } else if ctx.what == "a parameter value" {
                    "write a number here (arithmetic and `pi` are allowed); quantities derived from parameters go in `let NAME = EXPR`".to_string()
                } else {
                    "write a number here (arithmetic and `pi` are allowed)".to_string()
                };
                self.problems.push(
                    Problem::error(
                        "bgfdi::not-constant",
                        n.span.clone(),
                        format!(
                            "{} must be a number, but it uses `{}`",
                            capitalize(ctx.what),
                            n.text
                        ),
                    )
                    .label("not a constant")
                    .help(help),
                );
            }
        });
        if !ok {
            return None;
        }
        self.convert(e, ctx)
    }

    /// Nominal value of a pool expression, if it has no time-varying part.
    fn nominal(&self, id: Id) -> Option<f64> {
        let vars = self.pool.vars(id);
        for v in &vars {
            match self.syms[*v as usize] {
                // A parameter already reported as bad gives no value here, so that nothing
                // downstream reports it a second time.
                Sym::Param(i) if !self.params[i].value.is_finite() => return None,
                Sym::Let(i) if !self.let_values[i.index()].is_finite() => return None,
                Sym::Param(_) | Sym::Let(_) | Sym::Pi => {}
                _ => return None,
            }
        }
        Some(self.pool.eval(id, &|v| match self.syms[v as usize] {
            Sym::Param(i) => self.params[i].value,
            Sym::Let(i) => self.let_values[i.index()],
            Sym::Pi => std::f64::consts::PI,
            _ => f64::NAN,
        }))
    }

    /// Convert an expression into the pool, resolving names. `None` after reporting.
    fn convert(&mut self, e: &ast::Expr, ctx: &Ctx) -> Option<Id> {
        match e {
            ast::Expr::Num(v, _) => Some(self.pool.num(*v)),
            ast::Expr::Neg(a, _) => {
                let a = self.convert(a, ctx)?;
                Some(self.pool.neg(a))
            }
            ast::Expr::Bin(op, a, b) => {
                let a = self.convert(a, ctx);
                let b = self.convert(b, ctx);
                let (a, b) = (a?, b?);
                Some(match op {
                    BinOp::Add => self.pool.add(a, b),
                    BinOp::Sub => self.pool.sub(a, b),
                    BinOp::Mul => self.pool.mul(a, b),
                    BinOp::Div => self.pool.div(a, b),
                    BinOp::Pow => self.pool.call(Func::Pow, &[a, b]),
                })
            }
            ast::Expr::Cmp(op, a, b) => {
                let a = self.convert(a, ctx);
                let b = self.convert(b, ctx);
                let (a, b) = (a?, b?);
                Some(self.pool.cmp(*op, a, b))
            }
            ast::Expr::Call(name, args, span)
                if matches!(
                    name.text.as_str(),
                    "effort" | "flow" | crate::parser::FIELD_FLOW
                ) && Func::from_name(&name.text).is_none() =>
            {
                self.graph_read(name, args, span, ctx)
            }
            ast::Expr::Call(name, args, span) => {
                let conv: Vec<Option<Id>> = args.iter().map(|a| self.convert(a, ctx)).collect();
                let Some(f) = Func::from_name(&name.text) else {
                    let signal_shape =
                        ["step", "ramp", "sine", "table", "constant"].contains(&name.text.as_str());
                    let help = if signal_shape {
                        format!("`{}` is a signal shape: declare `signal s = {}(...)` at top level and use `s` here", name.text, name.text)
                    } else {
                        let sug = suggest(&name.text, Func::ALL.iter().map(|f| f.name()));
                        match sug {
                            Some(s) => format!(
                                "did you mean `{s}`? Built-in functions: {}",
                                Func::ALL.map(|f| f.name()).join(", ")
                            ),
                            None => format!(
                                "built-in functions: {}",
                                Func::ALL.map(|f| f.name()).join(", ")
                            ),
                        }
                    };
                    self.problems.push(
                        Problem::error(
                            "bgfdi::unknown-function",
                            name.span.clone(),
                            format!("unknown function `{}`", name.text),
                        )
                        .label("not a built-in function")
                        .help(help),
                    );
                    return None;
                };
                if args.len() != f.arity() {
                    self.problems.push(
                        Problem::error(
                            "bgfdi::arity",
                            span.clone(),
                            format!(
                                "`{}` takes {} argument(s), {} given",
                                f.name(),
                                f.arity(),
                                args.len()
                            ),
                        )
                        .label("wrong number of arguments")
                        .help(arity_help(f)),
                    );
                    return None;
                }
                let ids: Option<Vec<Id>> = conv.into_iter().collect();
                Some(self.pool.call(f, &ids?))
            }
            ast::Expr::Name(n) => self.resolve(n, ctx),
        }
    }

    fn resolve(&mut self, n: &Name, ctx: &Ctx) -> Option<Id> {
        let text = n.text.as_str();
        if let Some((_, v)) = ctx.locals.iter().find(|(l, _)| *l == text) {
            if Some(*v) == ctx.output {
                self.problems.push(
                    Problem::error("bgfdi::bad-law", n.span.clone(), format!("the law gives `{text}` and cannot use it on its right-hand side"))
                        .label("the law's own output")
                        .help("write the law in explicit form `e = g(f)` (or `f = g(e)`): an implicit law needs an algebraic solve bgfdi does not do"),
                );
                return None;
            }
            return Some(self.sym(Sym::Local(*v)));
        }
        if let Some(env) = ctx.env {
            if let Some(&id) = env.get(text) {
                return Some(id);
            }
        }
        let qualified = format!("{}{}", ctx.prefix, text);
        let state_els = self
            .state_index
            .get(&qualified)
            .or_else(|| self.state_index.get(text))
            .cloned();
        // A state name refused where it was declared (a clash): its reads are follow-ons.
        if state_els.is_some()
            && (self.clashed_states.contains(&qualified) || self.clashed_states.contains(text))
        {
            return None;
        }
        if let (true, Some(els)) = (ctx.graph, &state_els) {
            if self.ambiguous_state_name(n, ctx, &qualified, els) {
                return None;
            }
        }
        if let Some(&i) = self.param_index.get(text) {
            return Some(self.sym(Sym::Param(i)));
        }
        if let Some(&i) = self.let_index.get(text) {
            return Some(self.sym(Sym::Let(i)));
        }
        if text == "pi" {
            return Some(self.sym(Sym::Pi));
        }
        if let Some(&i) = self.signal_index.get(text) {
            if !ctx.time {
                self.problems.push(
                    Problem::error("bgfdi::time-varying", n.span.clone(), format!("{} cannot use the signal `{text}`", capitalize(ctx.what)))
                        .label("a time signal")
                        .help("signals drive sources and modulated elements (Se, Sf, MSe, MSf, MTF, MGY, and laws of R, C, I)"),
                );
                return None;
            }
            return Some(self.sym(Sym::Signal(i)));
        }
        if text == "t" {
            if !ctx.time {
                self.problems.push(
                    Problem::error(
                        "bgfdi::time-varying",
                        n.span.clone(),
                        format!("{} cannot depend on time", capitalize(ctx.what)),
                    )
                    .label("time `t`")
                    .help("use a modulated element (MTF, MGY, MSe, MSf) for time-varying values"),
                );
                return None;
            }
            return Some(self.sym(Sym::Time));
        }
        let sensor = self
            .sensor_index
            .get(&qualified)
            .or_else(|| self.sensor_index.get(text))
            .copied();
        if let Some(i) = sensor {
            if !ctx.sensors {
                self.problems.push(
                    Problem::error("bgfdi::sensor-in-law", n.span.clone(), format!("{} cannot read the sensor `{text}`", capitalize(ctx.what)))
                        .label("a measured signal")
                        .help("only modulated sources (MSe, MSf) take measured signals, e.g. for a feedback loop"),
                );
                return None;
            }
            return Some(self.sym(Sym::Sensor(i)));
        }
        if let Some(els) = state_els {
            return self.read_state(n, ctx, els);
        }
        if self.report_stateless_read(n, ctx) {
            return None;
        }
        self.report_unknown_name(n, ctx);
        None
    }

    /// Where a state could be read, a state name that is also something else (a
    /// parameter, let, signal or sensor) is ambiguous: refused rather than silently one of
    /// the two. Whether it was (and reported).
    fn ambiguous_state_name(
        &mut self,
        n: &Name,
        ctx: &Ctx,
        qualified: &str,
        els: &[ElementId],
    ) -> bool {
        let text = n.text.as_str();
        let other = if self.param_index.contains_key(text) {
            Some("parameter")
        } else if self.let_index.contains_key(text) {
            Some("let")
        } else if self.signal_index.contains_key(text) {
            Some("signal")
        } else if self.sensor_index.contains_key(qualified) || self.sensor_index.contains_key(text)
        {
            Some("sensor")
        } else {
            None
        };
        if let Some(o) = other {
            self.problems.push(
                Problem::error(
                    "bgfdi::ambiguous-name",
                    n.span.clone(),
                    format!(
                        "`{text}` in {} is both a {o} and the state of `{}`",
                        ctx.what, self.elements[els[0]].name
                    ),
                )
                .label("ambiguous name")
                .also(self.elements[els[0]].span.clone(), "the storage element")
                .help(format!("rename the state (`state NAME`) or the {o}")),
            );
            return true;
        }
        false
    }

    /// A read of the state of storage element(s) `els`, where the graph may be read and
    /// the state name names one element.
    fn read_state(&mut self, n: &Name, ctx: &Ctx, els: Vec<ElementId>) -> Option<Id> {
        let text = n.text.as_str();
        let owner = self.elements[els[0]].name.clone();
        if !ctx.graph {
            self.problems.push(
                Problem::error(
                    "bgfdi::graph-read",
                    n.span.clone(),
                    format!(
                        "{} cannot read the state `{text}` (of `{owner}`)",
                        capitalize(ctx.what)
                    ),
                )
                .label("a state of the bond graph")
                .help(GRAPH_READ_HELP),
            );
            return None;
        }
        if els.len() > 1 {
            let mut p = Problem::error(
                "bgfdi::ambiguous-name",
                n.span.clone(),
                format!("state name `{text}` in {} names several elements", ctx.what),
            )
            .label("ambiguous state");
            for &e in &els {
                p = p.also(
                    self.elements[e].span.clone(),
                    format!("`{}` has this state name", self.elements[e].name),
                );
            }
            self.problems
                .push(p.help("give each storage element its own state name (`state NAME`)"));
            return None;
        }
        Some(self.sym(Sym::State(els[0])))
    }

    /// `ELEMENT.q` / `ELEMENT.p` of an element that has no such state: reported (the state's
    /// real name, or how to read a junction or a bond). Whether it was.
    fn report_stateless_read(&mut self, n: &Name, ctx: &Ctx) -> bool {
        let text = n.text.as_str();
        if let Some((stem, suffix)) = text.rsplit_once('.') {
            let el = self
                .element_index
                .get(&format!("{}{stem}", ctx.prefix))
                .or_else(|| self.element_index.get(stem))
                .copied();
            if let (Some(el), true) = (el, suffix == "q" || suffix == "p") {
                let e = &self.elements[el];
                let (code, msg, label, help) = if e.kind.is_storage() {
                    (
                        "bgfdi::unknown-name",
                        format!("unknown name `{text}` in {}", ctx.what),
                        "not the name of this element's state".to_string(),
                        format!(
                            "the state of `{}` is named `{}`",
                            e.name,
                            e.state.as_deref().unwrap_or("?")
                        ),
                    )
                } else {
                    let read = match e.kind {
                        Kind::Zero => format!("read its common effort with `effort({stem})`"),
                        Kind::One => format!("read its common flow with `flow({stem})`"),
                        k if k.is_one_port() => format!(
                            "read its bond's variables with `effort({stem})` or `flow({stem})`"
                        ),
                        _ => "read the junction on the side you mean".to_string(),
                    };
                    (
                        "bgfdi::graph-read",
                        format!(
                            "`{stem}` is {} and has no state",
                            if e.kind.is_junction() {
                                format!("a {}", describe_kind(e.kind))
                            } else {
                                with_article(e.kind)
                            }
                        ),
                        "no state to read".to_string(),
                        format!("only C and I elements have states; {read}"),
                    )
                };
                self.problems.push(
                    Problem::error(code, n.span.clone(), msg)
                        .label(label)
                        .help(help),
                );
                return true;
            }
        }
        false
    }

    /// Report an unknown name, suggesting the nearest name this expression may read.
    fn report_unknown_name(&mut self, n: &Name, ctx: &Ctx) {
        let text = n.text.as_str();
        let mut cands: Vec<&str> = self.param_index.keys().map(|s| s.as_str()).collect();
        cands.extend(self.let_index.keys().map(|s| s.as_str()));
        if ctx.time {
            cands.extend(self.signal_index.keys().map(|s| s.as_str()));
        }
        if ctx.graph {
            cands.extend(self.state_index.keys().map(|s| s.as_str()));
            cands.extend(
                self.state_index
                    .keys()
                    .filter_map(|s| s.strip_prefix(ctx.prefix))
                    .filter(|_| !ctx.prefix.is_empty()),
            );
        }
        cands.extend(ctx.locals.iter().map(|(l, _)| *l));
        if let Some(env) = ctx.env {
            cands.extend(env.keys().map(|s| s.as_str()));
        }
        let sug = suggest(text, cands.into_iter());
        let local_hint = if ctx.locals.is_empty() {
            String::new()
        } else {
            format!(
                " (this law may also use its element's {})",
                ctx.locals
                    .iter()
                    .filter(|(_, v)| Some(*v) != ctx.output)
                    .map(|(l, _)| format!("`{l}`"))
                    .collect::<Vec<_>>()
                    .join(", ")
            )
        };
        let help = match sug {
            Some(s) => format!("did you mean `{s}`?{local_hint}"),
            None => format!("declare it with `param {text} = VALUE [unit]`{local_hint}"),
        };
        self.problems.push(
            Problem::error(
                "bgfdi::unknown-name",
                n.span.clone(),
                format!("unknown name `{text}` in {}", ctx.what),
            )
            .label("not a parameter, let, signal or local variable")
            .help(help),
        );
    }

    /// `effort(X)` / `flow(X)`: the effort or flow of the bond of one-port element `X`
    /// (positive along the bond's half-arrow), or the common effort of a 0-junction / the
    /// common flow of a 1-junction `X`.
    fn graph_read(
        &mut self,
        name: &Name,
        args: &[ast::Expr],
        span: &Range<usize>,
        ctx: &Ctx,
    ) -> Option<Id> {
        let which = if name.text == crate::parser::FIELD_FLOW {
            "flow"
        } else {
            name.text.as_str()
        };
        let effort = which == "effort";
        let common = if effort { "effort" } else { "flow" };
        let target = match args {
            [ast::Expr::Name(t)] => t,
            _ => {
                self.problems.push(
                    Problem::error(
                        "bgfdi::arity",
                        span.clone(),
                        format!("`{which}` takes the name of one element or junction"),
                    )
                    .label("not a single name")
                    .help(format!(
                        "write `{which}(j)` for the common {common} of a {}-junction `j`, or `{which}(ELEMENT)` for the {common} on a one-port element's bond",
                        if effort { 0 } else { 1 }
                    )),
                );
                return None;
            }
        };
        let t = target.text.as_str();
        if !ctx.graph {
            self.problems.push(
                Problem::error(
                    "bgfdi::graph-read",
                    span.clone(),
                    format!("{} cannot read `{which}({t})`", capitalize(ctx.what)),
                )
                .label("a variable of the bond graph")
                .help(GRAPH_READ_HELP),
            );
            return None;
        }
        let found = self
            .element_index
            .get(&format!("{}{t}", ctx.prefix))
            .or_else(|| self.element_index.get(t))
            .copied();
        let Some(el) = found else {
            let sug = suggest(
                t,
                self.element_index
                    .keys()
                    .map(|s| s.strip_prefix(ctx.prefix).unwrap_or(s)),
            );
            self.problems.push(
                Problem::error(
                    "bgfdi::unknown-node",
                    target.span.clone(),
                    format!("unknown element or junction `{t}` in `{which}(...)`, in {}", ctx.what),
                )
                .label("no element or junction of this name")
                .help(match sug {
                    Some(s) => format!("did you mean `{s}`? (elements inside instances are named `instance.element`)"),
                    None => "name a one-port element or a junction; elements inside instances are named `instance.element`".into(),
                }),
            );
            return None;
        };
        let kind = self.elements[el].kind;
        let refuse = |cx: &mut Cx, msg: String, label: &str, help: String| {
            cx.problems.push(
                Problem::error("bgfdi::graph-read", target.span.clone(), msg)
                    .label(label.to_string())
                    .help(help),
            );
            None
        };
        match kind {
            Kind::Zero if !effort => {
                return refuse(
                    self,
                    format!("`flow({t})` reads a 0-junction, whose bonds share their effort, not their flow"),
                    "a 0-junction",
                    format!("read `effort({t})`, or the flow on one of its elements' bonds with `flow(ELEMENT)`"),
                )
            }
            Kind::One if effort => {
                return refuse(
                    self,
                    format!("`effort({t})` reads a 1-junction, whose bonds share their flow, not their effort"),
                    "a 1-junction",
                    format!("read `flow({t})`, or the effort on one of its elements' bonds with `effort(ELEMENT)`"),
                )
            }
            k if k.is_two_port() => {
                return refuse(
                    self,
                    format!("`{which}({t})` reads {}, which has two bonds", with_article(k)),
                    "a two-port",
                    format!("read the junction or the element on the side you mean (`{which}(j)`)"),
                )
            }
            _ => {}
        }
        // No bond: the element is reported as unconnected by the graph check.
        let b = *self.elements[el].bonds.first()?;
        let v = self.sym(if effort { Sym::Effort(b) } else { Sym::Flow(b) });
        // A field port's flow, in the port's power-in convention.
        if name.text == crate::parser::FIELD_FLOW && self.bonds[b].from == el {
            return Some(self.pool.neg(v));
        }
        Some(v)
    }

    /// The `init` expression of a storage element: parameters, lets, `pi` and numbers,
    /// evaluated at the nominal parameter values.
    fn convert_init(&mut self, el: ElementId, expr: &ast::Expr, env: &HashMap<String, Id>) {
        let what = format!("the initial value of `{}`", self.elements[el].name);
        let prefix = instance_prefix(&self.elements[el].subsystem);
        let ctx = Ctx {
            locals: &[],
            output: None,
            env: Some(env),
            prefix: &prefix,
            time: false,
            sensors: false,
            graph: false,
            what: &what,
        };
        let before = self.problems.len();
        let Some(id) = self.convert(expr, &ctx) else {
            return;
        };
        if self.problems.len() > before {
            return;
        }
        // A submodel argument may carry a signal or time.
        let syms: Vec<Sym> = self
            .pool
            .vars(id)
            .into_iter()
            .map(|v| self.syms[v as usize])
            .collect();
        if let Some(s) = syms
            .iter()
            .find(|s| !matches!(s, Sym::Param(_) | Sym::Let(_) | Sym::Pi))
        {
            let name = match *s {
                Sym::Signal(i) => format!("the signal `{}`", self.signals[i].name),
                Sym::Time => "time `t`".to_string(),
                _ => "a variable".to_string(),
            };
            self.problems.push(
                Problem::error(
                    "bgfdi::time-varying",
                    expr.span(),
                    format!(
                        "{} uses {name} through a submodel argument",
                        capitalize(&what)
                    ),
                )
                .label("not a constant expression")
                .help("an initial value is evaluated once, at the nominal parameter values: pass a parameter expression for this argument"),
            );
            return;
        }
        self.elements[el].initial_expr = Some(id);
        // A parameter or let already reported as not finite gives no second message here.
        if self.uses_bad_param(id) || self.uses_bad_let(id) {
            return;
        }
        let v = self.pool.eval(id, &|v| match self.syms[v as usize] {
            Sym::Param(i) => self.params[i].value,
            Sym::Let(i) => self.let_values[i.index()],
            Sym::Pi => std::f64::consts::PI,
            _ => f64::NAN,
        });
        if v.is_finite() {
            self.elements[el].initial = v;
        } else {
            self.problems.push(
                Problem::error(
                    "bgfdi::bad-value",
                    expr.span(),
                    format!(
                        "initial value of `{}` is {}",
                        self.elements[el].name,
                        describe_nonfinite(v)
                    ),
                )
                .label("not a finite number at the nominal parameter values"),
            );
        }
    }

    /// Whether `id` reads a let whose value is not finite (reported, or following from a
    /// reported parameter).
    fn uses_bad_let(&self, id: Id) -> bool {
        self.pool.vars(id).into_iter().any(
            |v| matches!(self.syms[v as usize], Sym::Let(i) if !self.let_values[i.index()].is_finite()),
        )
    }

    /// Whether `id` reads (through lets) a parameter whose value is not finite (reported).
    fn uses_bad_param(&self, id: Id) -> bool {
        let mut stack = vec![id];
        let mut seen = HashSet::default();
        while let Some(e) = stack.pop() {
            for v in self.pool.vars(e) {
                match self.syms[v as usize] {
                    Sym::Param(i) if !self.params[i].value.is_finite() => return true,
                    Sym::Let(i) if seen.insert(i) => stack.push(self.lets[i].expr),
                    _ => {}
                }
            }
        }
        false
    }

    fn signal_kind(
        &mut self,
        kind: &Name,
        args: &[SigArg],
        span: &Range<usize>,
    ) -> Option<SignalKind> {
        let mut nums = Vec::new();
        let mut strs = Vec::new();
        let mut pairs = Vec::new();
        for a in args {
            match a {
                SigArg::Expr(e) => nums.push((self.const_value(e, "a signal argument")?, e.span())),
                SigArg::Str(s, sp) => strs.push((s.clone(), sp.clone())),
                SigArg::Pair(a, b) => {
                    let va = self.const_value(a, "a table time")?;
                    let vb = self.const_value(b, "a table value")?;
                    pairs.push(((va, vb), a.span().start..b.span().end));
                }
            }
        }
        for (v, sp) in &nums {
            if !v.is_finite() {
                self.problems.push(
                    Problem::error(
                        "bgfdi::bad-value",
                        sp.clone(),
                        format!("signal argument is {}", describe_nonfinite(*v)),
                    )
                    .label("not a finite number"),
                );
                return None;
            }
        }
        let n: Vec<f64> = nums.iter().map(|x| x.0).collect();
        let usage = |k: &str| -> &'static str {
            match k {
                "constant" => "constant(value)",
                "step" => "step(t0) or step(t0, height) or step(t0, height, initial)",
                "ramp" => "ramp(t0, slope)",
                "sine" => "sine(amplitude, freq_hz) or sine(amplitude, freq_hz, phase) or sine(amplitude, freq_hz, phase, offset)",
                "table" => "table(t0: v0, t1: v1, ...) with increasing times",
                _ => "",
            }
        };
        let wrong = |cx: &mut Cx| {
            cx.problems.push(
                Problem::error(
                    "bgfdi::signal",
                    span.clone(),
                    format!("wrong arguments for signal shape `{}`", kind.text),
                )
                .label("these arguments")
                .help(format!("write {}", usage(&kind.text))),
            );
            None
        };
        let only_nums = strs.is_empty() && pairs.is_empty();
        match kind.text.as_str() {
            "constant" if only_nums && n.len() == 1 => Some(SignalKind::Constant(n[0])),
            "step" if only_nums && (1..=3).contains(&n.len()) => Some(SignalKind::Step {
                t0: n[0],
                height: n.get(1).copied().unwrap_or(1.0),
                initial: n.get(2).copied().unwrap_or(0.0),
            }),
            "ramp" if only_nums && n.len() == 2 => Some(SignalKind::Ramp {
                t0: n[0],
                slope: n[1],
            }),
            "sine" if only_nums && (2..=4).contains(&n.len()) => Some(SignalKind::Sine {
                amplitude: n[0],
                freq: n[1],
                phase: n.get(2).copied().unwrap_or(0.0),
                offset: n.get(3).copied().unwrap_or(0.0),
            }),
            "table" if nums.is_empty() && strs.is_empty() && !pairs.is_empty() => {
                for w in pairs.windows(2) {
                    if w[1].0 .0.partial_cmp(&w[0].0 .0) != Some(std::cmp::Ordering::Greater) {
                        self.problems.push(
                            Problem::error(
                                "bgfdi::signal",
                                w[1].1.clone(),
                                "table times must increase strictly",
                            )
                            .label(format!("time {} after {}", w[1].0 .0, w[0].0 .0))
                            .also(w[0].1.clone(), "previous point"),
                        );
                        return None;
                    }
                }
                if let Some((_, sp)) = pairs
                    .iter()
                    .find(|((a, b), _)| !a.is_finite() || !b.is_finite())
                {
                    self.problems.push(
                        Problem::error("bgfdi::bad-value", sp.clone(), "table point is not finite")
                            .label("not a finite number"),
                    );
                    return None;
                }
                Some(SignalKind::Table(pairs.iter().map(|p| p.0).collect()))
            }
            // Recorded inputs need the file, which the model layer does not read, and the
            // simulator has no interpolating reader for them: refused where written rather
            // than accepted by `check` and failing (or giving NaN residuals) later.
            "csv" => {
                self.problems.push(
                    Problem::error(
                        "bgfdi::unsupported",
                        kind.span.start..span.end.max(kind.span.end),
                        "recorded inputs via csv() are not supported",
                    )
                    .label("a CSV signal")
                    .help("write the recorded input as a piecewise-linear `table(t0: v0, t1: v1, ...)` signal; to diagnose recorded measurements, give them to the diagnosis as a measurement record (a CSV or Parquet table of `t` and the sensors)"),
                );
                None
            }
            "constant" | "step" | "ramp" | "sine" | "table" => wrong(self),
            other => {
                let sug = suggest(
                    other,
                    ["constant", "step", "ramp", "sine", "table"].into_iter(),
                );
                self.problems.push(
                    Problem::error(
                        "bgfdi::signal",
                        kind.span.clone(),
                        format!("unknown signal shape `{other}`"),
                    )
                    .label("not a signal shape")
                    .help(match sug {
                        Some(s) => {
                            format!("did you mean `{s}`? Shapes: constant, step, ramp, sine, table")
                        }
                        None => "shapes: constant, step, ramp, sine, table".into(),
                    }),
                );
                None
            }
        }
    }

    fn add_node(
        &mut self,
        scope: &mut Scope,
        prefix: &str,
        name: &Name,
        el: Element,
    ) -> Option<ElementId> {
        if let Some(&prev) = scope.nodes.get(&name.text) {
            let first = self.elements[prev].span.clone();
            self.problems.push(
                Problem::error("bgfdi::duplicate", name.span.clone(), format!("`{}` is declared twice", name.text))
                    .label("second declaration")
                    .also(first, "first declared here")
                    .help("element, junction and instance names must be unique within a model or submodel"),
            );
            return None;
        }
        if let Some((_, sp)) = scope.instances.get(&name.text) {
            self.problems.push(
                Problem::error(
                    "bgfdi::duplicate",
                    name.span.clone(),
                    format!("`{}` is already an instance name", name.text),
                )
                .label("second declaration")
                .also(sp.clone(), "instance declared here"),
            );
            return None;
        }
        let id = self.elements.len();
        self.element_index
            .insert(format!("{prefix}{}", name.text), id);
        if let Some(st) = &el.state {
            self.state_index.entry(st.clone()).or_default().push(id);
        }
        self.elements.push(el);
        scope.nodes.insert(name.text.clone(), id);
        Some(id)
    }

    /// Instantiate statements with the given name prefix (`""` or `"inst."`).
    fn instantiate(
        &mut self,
        body: &[&'a Stmt],
        prefix: &str,
        env: &HashMap<String, Id>,
        stack: &mut Vec<String>,
        top: bool,
    ) -> Scope {
        let mut scope = Scope::default();
        let subsystem = prefix.trim_end_matches('.').to_string();
        // Declarations first, so that bonds may name nodes declared later.
        for s in body {
            match s {
                Stmt::Element {
                    kind,
                    name,
                    law,
                    state,
                    initial,
                    field,
                } => self.declare_element(
                    &mut scope, prefix, &subsystem, env, kind, name, law, state, initial, field,
                ),
                Stmt::Junction { one, name, span } => {
                    self.declare_junction(&mut scope, prefix, &subsystem, *one, name, span)
                }
                Stmt::Use {
                    name,
                    submodel,
                    args,
                } => self.instantiate_use(&mut scope, prefix, env, stack, name, submodel, args),
                Stmt::Param { name, .. } | Stmt::Let { name, .. } | Stmt::Signal { name, .. } => {
                    self.refuse_nested_global(name)
                }
                Stmt::Submodel { name, .. } => self.refuse_nested_submodel(name),
                _ => {}
            }
        }
        // Ports, sensors and bonds.
        for s in body {
            match s {
                Stmt::Port { name, target } => {
                    self.declare_port(&mut scope, prefix, top, name, target)
                }
                Stmt::Sensor {
                    kind,
                    name,
                    target,
                    noise,
                } => self.declare_sensor(&mut scope, prefix, &subsystem, kind, name, target, noise),
                Stmt::Bonds { from, to } => self.connect_bonds(&scope, prefix, from, to),
                _ => {}
            }
        }
        scope
    }

    /// Declare an element of this scope (its node, its state name) and queue its law or
    /// modulus and its initial value for conversion once every node and sensor is known.
    /// An unknown kind is reported and its name marked failed, so that bonds naming it are
    /// follow-ons.
    #[allow(clippy::too_many_arguments)]
    fn declare_element(
        &mut self,
        scope: &mut Scope,
        prefix: &str,
        subsystem: &str,
        env: &HashMap<String, Id>,
        kind: &Name,
        name: &Name,
        law: &'a Option<LawAst>,
        state: &Option<Name>,
        initial: &'a Option<ast::Expr>,
        field: &Option<Name>,
    ) {
        let Some(k) = Kind::from_keyword(&kind.text) else {
            self.report_unknown_kind(scope, kind, name);
            return;
        };
        if !k.is_storage() {
            if let Some(st) = state {
                self.problems.push(
                    Problem::error(
                        "bgfdi::bad-attribute",
                        st.span.clone(),
                        format!("`{}` is {} and has no state", name.text, with_article(k)),
                    )
                    .label("`state` is only for C and I elements"),
                );
            }
            if let Some(i) = initial {
                self.problems.push(
                    Problem::error(
                        "bgfdi::bad-attribute",
                        i.span(),
                        format!(
                            "`{}` is {} and has no initial value",
                            name.text,
                            with_article(k)
                        ),
                    )
                    .label("`init` is only for C and I elements"),
                );
            }
        }
        let el = Element {
            name: format!("{prefix}{}", name.text),
            kind: k,
            law: None,
            modulus: None,
            state: if k.is_storage() {
                Some(match state {
                    Some(s) => format!("{prefix}{}", s.text),
                    None => format!(
                        "{prefix}{}.{}",
                        name.text,
                        if k == Kind::C { "q" } else { "p" }
                    ),
                })
            } else {
                None
            },
            initial: 0.0,
            initial_expr: None,
            field: field.as_ref().map(|f| format!("{prefix}{}", f.text)),
            bonds: Vec::new(),
            subsystem: subsystem.to_string(),
            span: name.span.clone(),
        };
        if let Some(st) = el.state.clone() {
            let span = state.as_ref().map_or(name.span.clone(), |s| s.span.clone());
            // A field port's state (`NAME.q_a`) is named by the parser.
            let local = state.as_ref().filter(|_| field.is_none());
            let ename = el.name.clone();
            self.declare_state(&st, local, span, &ename);
        }
        let Some(id) = self.add_node(scope, prefix, name, el) else {
            return;
        };
        self.queue_law(id, k, name, law, env, prefix);
        if let Some(i) = initial {
            if k.is_storage() {
                self.pending_init.push((id, i, env.clone()));
            }
        }
    }

    /// Report an element kind that is not one (suggesting the nearest kind, or the keyword
    /// the line most likely meant), and mark the element's name failed.
    fn report_unknown_kind(&mut self, scope: &mut Scope, kind: &Name, name: &Name) {
        let kw = [
            "Se", "Sf", "MSe", "MSf", "R", "C", "I", "TF", "MTF", "GY", "MGY", "De", "Df",
        ];
        let sug = suggest(&kind.text, kw.into_iter());
        let kws = [
            "param", "let", "signal", "submodel", "fault", "port", "use", "model",
        ];
        let kw_sug = suggest(&kind.text, kws.into_iter());
        let dist = |o: &Option<String>| {
            o.as_deref()
                .map(|x| distance(&kind.text, x))
                .unwrap_or(usize::MAX)
        };
        scope.failed.insert(name.text.clone());
        let help = if let (Some(k), true) = (&kw_sug, dist(&kw_sug) < dist(&sug)) {
            format!("did you mean the keyword `{k}`?")
        } else if let Some(s) = sug {
            format!(
                "did you mean `{s}`? Element kinds: {}",
                Kind::ELEMENT_KEYWORDS
            )
        } else {
            format!("element kinds: {}; sensors: De, Df", Kind::ELEMENT_KEYWORDS)
        };
        self.problems.push(
            Problem::error(
                "bgfdi::unknown-element",
                kind.span.clone(),
                format!("unknown element kind `{}`", kind.text),
            )
            .label("not an element kind")
            .help(help),
        );
    }

    /// Queue an element's law (a one-port) or modulus (a two-port) for conversion once
    /// every node and sensor is known; a missing law, or a law written on a two-port, is
    /// reported instead.
    fn queue_law(
        &mut self,
        id: ElementId,
        k: Kind,
        name: &Name,
        law: &'a Option<LawAst>,
        env: &HashMap<String, Id>,
        prefix: &str,
    ) {
        match (k.is_two_port(), law) {
            (_, None) => {
                let example = match k {
                    Kind::Se | Kind::MSe => "`Se U = U_0 * on` (or `Se U : e = U_0 * on`)",
                    Kind::Sf | Kind::MSf => "`Sf Q = Q_0 * on` (or `Sf Q : f = Q_0 * on`)",
                    Kind::R => "`R r1 = R_1` (linear, e = R_1 f) or `R r1 : e = R_1 * f^3`",
                    Kind::C => "`C c1 = C_1` (linear, e = q / C_1) or `C c1 : e = k * q`",
                    Kind::I => "`I m1 = M_1` (linear, f = p / M_1) or `I m1 : f = p / M_1`",
                    _ => "`TF screw = n` (the modulus)",
                };
                self.problems.push(
                    Problem::error(
                        "bgfdi::missing-law",
                        name.span.clone(),
                        format!(
                            "{} `{}` needs a {}",
                            k.keyword(),
                            name.text,
                            if k.is_two_port() {
                                "modulus"
                            } else {
                                "constitutive law"
                            }
                        ),
                    )
                    .label("no law given")
                    .help(format!("for example {example}")),
                );
            }
            (true, Some(l)) => {
                if let Some(o) = &l.output {
                    self.problems.push(
                        Problem::error(
                            "bgfdi::bad-law",
                            o.span.clone(),
                            format!("{} `{}` takes a modulus, not a law", k.keyword(), name.text),
                        )
                        .label("explicit law on a two-port")
                        .help(format!(
                            "write `{} {} = MODULUS`",
                            k.keyword(),
                            name.text
                        )),
                    );
                } else {
                    self.pending_modulus.push((id, &l.expr, env.clone()));
                }
            }
            (false, Some(l)) => self.pending.push(Pending {
                element: id,
                law: l,
                env: env.clone(),
                prefix: prefix.to_string(),
            }),
        }
    }

    /// Declare a 0- or 1-junction of this scope.
    fn declare_junction(
        &mut self,
        scope: &mut Scope,
        prefix: &str,
        subsystem: &str,
        one: bool,
        name: &Name,
        span: &Range<usize>,
    ) {
        let el = Element {
            name: format!("{prefix}{}", name.text),
            kind: if one { Kind::One } else { Kind::Zero },
            law: None,
            modulus: None,
            state: None,
            initial: 0.0,
            initial_expr: None,
            field: None,
            bonds: Vec::new(),
            subsystem: subsystem.to_string(),
            span: span.clone(),
        };
        self.add_node(scope, prefix, name, el);
    }

    /// Instantiate submodel `use NAME = SUBMODEL(ARGS)` in this scope: its body is
    /// instantiated (recursively) under the prefix `NAME.`, and its ports become the
    /// instance's. A duplicate name, an unknown submodel, too deep or recursive nesting and
    /// wrong arguments are reported, and the instance then stays failed (references to it
    /// are follow-ons).
    #[allow(clippy::too_many_arguments)]
    fn instantiate_use(
        &mut self,
        scope: &mut Scope,
        prefix: &str,
        env: &HashMap<String, Id>,
        stack: &mut Vec<String>,
        name: &Name,
        submodel: &Name,
        args: &[(Name, ast::Expr)],
    ) {
        if scope.nodes.contains_key(&name.text) || scope.instances.contains_key(&name.text) {
            self.problems.push(
                Problem::error(
                    "bgfdi::duplicate",
                    name.span.clone(),
                    format!("`{}` is declared twice", name.text),
                )
                .label("second declaration")
                .help("instance names must be unique within a model or submodel"),
            );
            return;
        }
        // Until it is instantiated, references to it are follow-ons.
        scope.failed.insert(name.text.clone());
        let Some(def) = self.submodels.get(&submodel.text).copied() else {
            let sug = suggest(&submodel.text, self.submodels.keys().map(|s| s.as_str()));
            self.problems.push(
                Problem::error(
                    "bgfdi::unknown-submodel",
                    submodel.span.clone(),
                    format!("unknown submodel `{}`", submodel.text),
                )
                .label("no submodel of this name")
                .help(match sug {
                    Some(s) => format!("did you mean `{s}`?"),
                    None => format!(
                        "defined submodels: {}",
                        list(self.submodels.keys().cloned())
                    ),
                }),
            );
            return;
        };
        let Stmt::Submodel {
            formals,
            body: sbody,
            ..
        } = def
        else {
            return;
        };
        if stack.len() >= MAX_NESTING {
            self.problems.push(
                Problem::error(
                    "bgfdi::nesting",
                    submodel.span.clone(),
                    format!("submodels nested more than {MAX_NESTING} levels deep"),
                )
                .label("too deep")
                .help(
                    "flatten the hierarchy: a model this deep is most likely generated by mistake",
                ),
            );
            return;
        }
        if stack.contains(&submodel.text) {
            self.problems.push(
                Problem::error(
                    "bgfdi::recursive-submodel",
                    submodel.span.clone(),
                    format!("submodel `{}` contains itself", submodel.text),
                )
                .label("recursive use")
                .help(format!(
                    "instantiation chain: {} -> {}",
                    stack.join(" -> "),
                    submodel.text
                )),
            );
            return;
        }
        let Some(new_env) = self.submodel_arguments(name, submodel, formals, args, env, prefix)
        else {
            return;
        };
        let refs: Vec<&'a Stmt> = sbody.iter().collect();
        stack.push(submodel.text.clone());
        let inner = self.instantiate(
            &refs,
            &format!("{prefix}{}.", name.text),
            &new_env,
            stack,
            false,
        );
        stack.pop();
        scope.failed.remove(&name.text);
        scope
            .instances
            .insert(name.text.clone(), (inner.ports, name.span.clone()));
    }

    /// The arguments of instance `name` of `submodel`, evaluated in the current scope:
    /// formal name -> expression. Unknown and repeated arguments are reported and skipped;
    /// with a formal left without a value, the instance is refused (`None`).
    fn submodel_arguments(
        &mut self,
        name: &Name,
        submodel: &Name,
        formals: &[Name],
        args: &[(Name, ast::Expr)],
        env: &HashMap<String, Id>,
        prefix: &str,
    ) -> Option<HashMap<String, Id>> {
        let mut new_env = HashMap::default();
        let mut seen_args = HashSet::default();
        for (an, ae) in args {
            if !formals.iter().any(|f| f.text == an.text) {
                self.problems.push(
                    Problem::error(
                        "bgfdi::port-mismatch",
                        an.span.clone(),
                        format!("submodel `{}` has no argument `{}`", submodel.text, an.text),
                    )
                    .label("unknown argument")
                    .help(format!(
                        "its arguments are: {}",
                        list(formals.iter().map(|f| f.text.clone()))
                    )),
                );
                continue;
            }
            if !seen_args.insert(an.text.clone()) {
                self.problems.push(
                    Problem::error(
                        "bgfdi::duplicate",
                        an.span.clone(),
                        format!("argument `{}` given twice", an.text),
                    )
                    .label("second value"),
                );
                continue;
            }
            let ctx = Ctx {
                locals: &[],
                output: None,
                env: Some(env),
                prefix,
                time: true,
                sensors: false,
                graph: false,
                what: "a submodel argument",
            };
            if let Some(id) = self.convert(ae, &ctx) {
                new_env.insert(an.text.clone(), id);
            }
        }
        let missing: Vec<String> = formals
            .iter()
            .filter(|f| !seen_args.contains(&f.text))
            .map(|f| f.text.clone())
            .collect();
        if !missing.is_empty() {
            self.problems.push(
                Problem::error(
                    "bgfdi::port-mismatch",
                    name.span.clone(),
                    format!(
                        "instance `{}` of `{}` lacks argument(s) {}",
                        name.text,
                        submodel.text,
                        missing.join(", ")
                    ),
                )
                .label("missing arguments")
                .help(format!(
                    "write `use {} = {}({})`",
                    name.text,
                    submodel.text,
                    formals
                        .iter()
                        .map(|f| format!("{} = ...", f.text))
                        .collect::<Vec<_>>()
                        .join(", ")
                )),
            );
            return None;
        }
        Some(new_env)
    }

    /// Refuse a parameter, let or signal declared inside a submodel body.
    fn refuse_nested_global(&mut self, name: &Name) {
        self.problems.push(
                        Problem::error("bgfdi::misplaced", name.span.clone(), format!("`{}` is declared inside a submodel", name.text))
                            .label("only allowed at top level")
                            .help("declare parameters, lets and signals at top level, or pass them as submodel arguments"),
                    );
    }

    /// Refuse a submodel defined inside a submodel body.
    fn refuse_nested_submodel(&mut self, name: &Name) {
        self.problems.push(
            Problem::error(
                "bgfdi::misplaced",
                name.span.clone(),
                "submodels cannot be defined inside submodels",
            )
            .label("nested definition")
            .help("define every submodel at top level; use it inside another with `use`"),
        );
    }

    /// Declare port `name` of this submodel scope as its node `target` (ports are refused
    /// at top level).
    fn declare_port(
        &mut self,
        scope: &mut Scope,
        prefix: &str,
        top: bool,
        name: &Name,
        target: &Name,
    ) {
        if top {
            self.problems.push(
                            Problem::error("bgfdi::misplaced", name.span.clone(), "ports belong in submodels")
                                .label("`port` at top level")
                                .help("a port names the inner node an instance connects through; the top level has none"),
                        );
            return;
        }
        if let Some(id) = self.resolve_node(scope, target, prefix, false) {
            if scope.ports.insert(name.text.clone(), id).is_some() {
                self.problems.push(
                    Problem::error(
                        "bgfdi::duplicate",
                        name.span.clone(),
                        format!("port `{}` is declared twice", name.text),
                    )
                    .label("second declaration"),
                );
            }
        }
    }

    /// Declare sensor `name` (De on a 0-junction, Df on a 1-junction) with its noise
    /// level. Its name must be unique, and neither a global name nor a state name: it is
    /// read by laws (feedback) and names an output column and a row of the fault tables.
    #[allow(clippy::too_many_arguments)]
    fn declare_sensor(
        &mut self,
        scope: &mut Scope,
        prefix: &str,
        subsystem: &str,
        kind: &Name,
        name: &Name,
        target: &Name,
        noise: &Option<ast::Expr>,
    ) {
        let qualified = format!("{prefix}{}", name.text);
        if let Some(first) = scope.sensors.get(&name.text) {
            self.problems.push(
                            Problem::error("bgfdi::duplicate", name.span.clone(), format!("sensor `{}` is declared twice", name.text))
                                .label("second declaration")
                                .also(first.clone(), "first declared here")
                                .help("every sensor needs its own name: it names the measured signal and its residual"),
                        );
            return;
        }
        if let Some(&first) = self.sensor_index.get(&qualified) {
            let first = self.sensors[first].span.clone();
            self.problems.push(
                            Problem::error("bgfdi::duplicate", name.span.clone(), format!("sensor `{qualified}` is declared twice"))
                                .label("second declaration")
                                .also(first, "first declared here")
                                .help("every sensor needs its own name: it names the measured signal and its residual"),
                        );
            return;
        }
        scope.sensors.insert(name.text.clone(), name.span.clone());
        // The sensor's name is read by laws (feedback) and names an output
        // column and a row of the fault tables: it may be nothing else.
        if !self.reserved_name(name, "sensor") {
            let what = "a sensor".to_string();
            if let Some(g) = self.global_decl(&name.text) {
                self.clash(&name.text, (what.clone(), name.span.clone()), g);
            }
            if let Some((sp, w)) = self.state_decls.get(&qualified).cloned() {
                self.clash(&qualified, (what, name.span.clone()), (w, sp));
                self.clashed_states.insert(qualified.clone());
            }
        }
        let sk = if kind.text == "De" {
            SensorKind::De
        } else {
            SensorKind::Df
        };
        let Some(j) = self.resolve_node(scope, target, prefix, true) else {
            return;
        };
        let jk = self.elements[j].kind;
        let ok = matches!(
            (sk, jk),
            (SensorKind::De, Kind::Zero) | (SensorKind::Df, Kind::One)
        );
        if !ok {
            let (want, reads) = match sk {
                SensorKind::De => ("a 0-junction", "the common effort"),
                SensorKind::Df => ("a 1-junction", "the common flow"),
            };
            self.problems.push(
                            Problem::error("bgfdi::sensor-placement", target.span.clone(), format!("{} sensor `{}` must sit on {want}, but `{}` is a {}", kind.text, name.text, target.text, describe_kind(jk)))
                                .label("wrong place for this sensor")
                                .help(format!("a {} reads {reads} of {want}; insert such a junction where the variable is measured", kind.text)),
                        );
            return;
        }
        let sid = SensorId(self.sensors.len());
        self.sensor_index.insert(qualified.clone(), sid);
        let noise = match noise {
            None => None,
            Some(e) => {
                let v = self.const_value(e, "a sensor noise level");
                match v {
                    Some(v) if v.is_finite() && v >= 0.0 => Some(v),
                    Some(v) => {
                        self.problems.push(
                                        Problem::error("bgfdi::bad-value", e.span(), format!("the noise of sensor `{}` is {v}", name.text))
                                            .label("not a valid standard deviation")
                                            .help("give the noise's standard deviation in the sensor's unit: a finite number >= 0"),
                                    );
                        return;
                    }
                    None => return,
                }
            }
        };
        self.sensors.push(Sensor {
            name: qualified,
            kind: sk,
            junction: j,
            noise,
            subsystem: subsystem.to_string(),
            span: name.span.clone(),
        });
    }

    /// Add the bonds `from -> to...` between nodes of this scope. A bond with an unknown
    /// end is dropped, and its known end is tainted so that it is not also reported as
    /// unconnected; a bond from a node to itself is refused.
    fn connect_bonds(&mut self, scope: &Scope, prefix: &str, from: &Name, to: &[Name]) {
        let a = self.resolve_node(scope, from, prefix, false);
        for t in to {
            let b = self.resolve_node(scope, t, prefix, false);
            let (Some(a), Some(b)) = (a, b) else {
                // The bond is dropped: its other end is not also reported as
                // unconnected.
                for e in [a, b].into_iter().flatten() {
                    self.tainted.insert(e);
                }
                self.dropped_bond = true;
                continue;
            };
            if a == b {
                self.problems.push(
                    Problem::error(
                        "bgfdi::bad-bond",
                        from.span.start..t.span.end,
                        format!("bond from `{}` to itself", from.text),
                    )
                    .label("both ends are the same node"),
                );
                continue;
            }
            let bid = self.bonds.len();
            self.bonds.push(Bond {
                from: a,
                to: b,
                span: from.span.start..t.span.end,
            });
            self.elements[a].bonds.push(bid);
            self.elements[b].bonds.push(bid);
        }
    }

    /// Resolve a node path in a scope: a local node, or `instance.port`. With `deep`, also a
    /// qualified inner name (`instance.node`), as sensors and faults may use.
    fn resolve_node(
        &mut self,
        scope: &Scope,
        path: &Name,
        prefix: &str,
        deep: bool,
    ) -> Option<ElementId> {
        if let Some(&id) = scope.nodes.get(&path.text) {
            return Some(id);
        }
        let head = path.text.split('.').next().unwrap_or("");
        if scope.failed.contains(head) {
            return None;
        }
        if let Some((inst, port)) = path.text.split_once('.') {
            if let Some((ports, _)) = scope.instances.get(inst) {
                if !port.contains('.') {
                    if let Some(&id) = ports.get(port) {
                        return Some(id);
                    }
                }
                if deep {
                    if let Some(&id) = self.element_index.get(&format!("{prefix}{}", path.text)) {
                        return Some(id);
                    }
                }
                let inner = self
                    .element_index
                    .contains_key(&format!("{prefix}{}", path.text));
                self.problems.push(
                    Problem::error(
                        "bgfdi::port-mismatch",
                        path.span.clone(),
                        format!("instance `{inst}` has no port `{port}`"),
                    )
                    .label(if inner {
                        "an inner node, not a port"
                    } else {
                        "no such port"
                    })
                    .help(format!(
                        "ports of `{inst}`: {}",
                        list(ports.keys().cloned())
                    )),
                );
                return None;
            }
        }
        let sug = suggest(&path.text, scope.nodes.keys().map(|s| s.as_str()));
        self.problems.push(
            Problem::error(
                "bgfdi::unknown-node",
                path.span.clone(),
                format!("unknown node `{}`", path.text),
            )
            .label("no element, junction or port of this name here")
            .help(match sug {
                Some(s) => format!("did you mean `{s}`?"),
                None => {
                    "declare it first, e.g. `1 j` for a junction or `R r1 = R_1` for an element"
                        .into()
                }
            }),
        );
        None
    }

    fn law_ctx_parts(kind: Kind) -> (&'static [(&'static str, PortVar)], bool) {
        (locals_of(kind), !matches!(kind, Kind::TF | Kind::GY))
    }

    /// Convert and attach (or, with `replace`, return) the law of a 1-port element.
    fn convert_law(
        &mut self,
        el: ElementId,
        law: &LawAst,
        env: Option<&HashMap<String, Id>>,
        prefix: &str,
        replace: bool,
    ) -> Option<Law> {
        let kind = self.elements[el].kind;
        let ename = self.elements[el].name.clone();
        let (locals, time) = Self::law_ctx_parts(kind);
        let default_out = match kind {
            Kind::Se | Kind::MSe | Kind::R | Kind::C => PortVar::Effort,
            _ => PortVar::Flow,
        };
        let output = match &law.output {
            None => default_out,
            Some(o) => {
                let allowed: &[(&str, PortVar)] = match kind {
                    Kind::Se | Kind::MSe | Kind::C => &[("e", PortVar::Effort)],
                    Kind::Sf | Kind::MSf | Kind::I => &[("f", PortVar::Flow)],
                    Kind::R => &[("e", PortVar::Effort), ("f", PortVar::Flow)],
                    _ => &[],
                };
                match allowed.iter().find(|(n, _)| *n == o.text) {
                    Some((_, v)) => *v,
                    None => {
                        let want = allowed
                            .iter()
                            .map(|(n, _)| format!("`{n} = ...`"))
                            .collect::<Vec<_>>()
                            .join(" or ");
                        let why = match kind {
                            Kind::C => " (a C gives its effort from its displacement q)",
                            Kind::I => " (an I gives its flow from its momentum p)",
                            _ => "",
                        };
                        self.problems.push(
                            Problem::error(
                                "bgfdi::bad-law",
                                o.span.clone(),
                                format!(
                                    "the law of {} `{ename}` cannot give `{}`",
                                    kind.keyword(),
                                    o.text
                                ),
                            )
                            .label("wrong output variable")
                            .help(format!("write {want}{why}")),
                        );
                        return None;
                    }
                }
            }
        };
        let what = format!("the law of `{ename}`");
        // The shorthand `= X` gives a coefficient: it cannot use the port variables.
        let locals = if law.output.is_none() && !kind.is_source() {
            &[][..]
        } else {
            locals
        };
        let ctx = Ctx {
            locals,
            output: Some(output),
            env,
            prefix,
            time,
            sensors: matches!(kind, Kind::MSe | Kind::MSf),
            // Modulated sources, and field ports (their laws read the other ports).
            graph: matches!(kind, Kind::MSe | Kind::MSf) || self.elements[el].field.is_some(),
            what: &what,
        };
        let rhs = self.convert(&law.expr, &ctx)?;
        // Linear shorthand.
        let expr = if law.output.is_none() {
            match kind {
                Kind::R => {
                    self.check_coefficient(el, rhs, &law.expr, &ename, "resistance", false);
                    let f = self.sym(Sym::Local(PortVar::Flow));
                    self.pool.mul(rhs, f)
                }
                Kind::C => {
                    self.check_coefficient(el, rhs, &law.expr, &ename, "capacitance", true);
                    let q = self.sym(Sym::Local(PortVar::State));
                    self.pool.div(q, rhs)
                }
                Kind::I => {
                    self.check_coefficient(el, rhs, &law.expr, &ename, "inertance", true);
                    let p = self.sym(Sym::Local(PortVar::State));
                    self.pool.div(p, rhs)
                }
                _ => rhs,
            }
        } else {
            rhs
        };
        let l = Law {
            output,
            expr,
            span: law.span.clone(),
        };
        if !replace {
            self.elements[el].law = Some(l.clone());
        }
        Some(l)
    }

    fn check_coefficient(
        &mut self,
        el: ElementId,
        id: Id,
        e: &ast::Expr,
        ename: &str,
        what: &'static str,
        strict: bool,
    ) {
        let need = if strict {
            Need::Positive
        } else {
            Need::NonNegative
        };
        self.value_checks.push(ValueCheck {
            element: el,
            expr: id,
            what,
            need,
        });
        if let Some(v) = self.nominal(id) {
            if !need.holds(v) {
                let need_text = if strict { "positive" } else { "non-negative" };
                self.problems.push(
                    Problem::error(
                        "bgfdi::bad-value",
                        e.span(),
                        format!(
                            "the {what} of `{ename}` is {v}, it must be {need_text} and finite"
                        ),
                    )
                    .label(format!("evaluates to {v}"))
                    .help(need.help()),
                );
            }
        }
    }

    fn convert_modulus(&mut self, el: ElementId, expr: &ast::Expr, env: &HashMap<String, Id>) {
        let kind = self.elements[el].kind;
        let what = format!("the modulus of `{}`", self.elements[el].name);
        let modulated = matches!(kind, Kind::MTF | Kind::MGY);
        let prefix = instance_prefix(&self.elements[el].subsystem);
        let ctx = Ctx {
            locals: &[],
            output: None,
            env: Some(env),
            prefix: &prefix,
            time: modulated,
            sensors: false,
            graph: modulated,
            what: &what,
        };
        let Some(id) = self.convert(expr, &ctx) else {
            return;
        };
        self.value_checks.push(ValueCheck {
            element: el,
            expr: id,
            what: "modulus",
            need: Need::NonZero,
        });
        if let Some(v) = self.nominal(id) {
            if !v.is_finite() || v == 0.0 {
                self.problems.push(
                    Problem::error(
                        "bgfdi::bad-value",
                        expr.span(),
                        format!("{} is {v}", capitalize(&what)),
                    )
                    .label("must be finite and non-zero")
                    .help("a zero modulus disconnects the two ports and cannot be inverted"),
                );
            }
        }
        self.elements[el].modulus = Some(id);
    }

    /// Maxwell reciprocity of C- and I-fields: a conservative field has a symmetric
    /// Jacobian, `∂e_i/∂q_j = ∂e_j/∂q_i` (`∂f_i/∂p_j = ∂f_j/∂p_i`). Checked at the nominal
    /// parameter values at a few states; a field that breaks it creates or destroys energy
    /// in a closed cycle, so it is reported (a warning: it may be meant, e.g. a gyroscopic
    /// or active coupling).
    fn check_field_reciprocity(&mut self) {
        let mut fields: Vec<(String, Vec<ElementId>)> = Vec::new();
        for (id, el) in self.elements.iter().enumerate() {
            let Some(f) = &el.field else { continue };
            if !el.kind.is_storage() {
                continue;
            }
            match fields.iter_mut().find(|(n, _)| n == f) {
                Some((_, v)) => v.push(id),
                None => fields.push((f.clone(), vec![id])),
            }
        }
        let Some(own) = self
            .syms
            .iter()
            .position(|s| *s == Sym::Local(PortVar::State))
        else {
            return;
        };
        let own = own as u32;
        for (fname, ports) in fields {
            let var_of = |cx: &Self, e: ElementId| {
                cx.syms
                    .iter()
                    .position(|s| *s == Sym::State(e))
                    .map(|v| v as u32)
            };
            let points: [f64; 3] = [0.37, -1.3e-3, 2.1];
            'pairs: for (a, &pi) in ports.iter().enumerate() {
                for &pj in &ports[a + 1..] {
                    let (Some(li), Some(lj)) = (
                        self.elements[pi].law.as_ref().map(|l| l.expr),
                        self.elements[pj].law.as_ref().map(|l| l.expr),
                    ) else {
                        continue;
                    };
                    let (vj, vi) = (var_of(self, pj), var_of(self, pi));
                    let dij = match vj {
                        Some(v) => self.pool.diff(li, v),
                        None => self.pool.num(0.0),
                    };
                    let dji = match vi {
                        Some(v) => self.pool.diff(lj, v),
                        None => self.pool.num(0.0),
                    };
                    for (k, &base) in points.iter().enumerate() {
                        // State values: each port a different multiple of the base.
                        let state =
                            |e: ElementId| base * (1.0 + 0.5 * (e % 7) as f64 + 0.1 * k as f64);
                        let at = |cx: &Self, root: Id, me: ElementId| {
                            cx.pool.eval(root, &|v| {
                                if v == own {
                                    return state(me);
                                }
                                match cx.syms[v as usize] {
                                    Sym::Param(i) => cx.params[i].value,
                                    Sym::Let(i) => {
                                        cx.let_values.get(i.index()).copied().unwrap_or(f64::NAN)
                                    }
                                    Sym::Pi => std::f64::consts::PI,
                                    Sym::State(e) => state(e),
                                    _ => 0.0,
                                }
                            })
                        };
                        let x = at(self, dij, pi);
                        let y = at(self, dji, pj);
                        if !x.is_finite() || !y.is_finite() {
                            continue;
                        }
                        if (x - y).abs() > 1e-9 * (x.abs() + y.abs()) + 1e-300 {
                            let (ni, nj) = (
                                self.elements[pi].name.clone(),
                                self.elements[pj].name.clone(),
                            );
                            let (w, v) = if self.elements[pi].kind == Kind::C {
                                ("e", "q")
                            } else {
                                ("f", "p")
                            };
                            self.problems.push(
                                Problem::warning(
                                    "bgfdi::field-reciprocity",
                                    self.elements[pi].span.clone(),
                                    format!(
                                        "field `{fname}` is not reciprocal: ∂{w}(`{ni}`)/∂{v}(`{nj}`) = {x} but ∂{w}(`{nj}`)/∂{v}(`{ni}`) = {y} (nominal parameters)"
                                    ),
                                )
                                .label("coupling term differs from its mirror")
                                .also(self.elements[pj].span.clone(), "the other port")
                                .help("a conservative (energy-storing) field has symmetric cross terms (Maxwell reciprocity); check the signs and coefficients of the coupling terms"),
                            );
                            break 'pairs;
                        }
                    }
                }
            }
        }
    }

    fn check_graph(&mut self) {
        for (id, el) in self.elements.iter().enumerate() {
            if self.tainted.contains(&id) || (self.dropped_bond && el.bonds.is_empty()) {
                continue;
            }
            let n = el.bonds.len();
            let name = &el.name;
            if el.kind.is_one_port() {
                if n == 0 {
                    self.problems.push(
                        Problem::error(
                            "bgfdi::dangling",
                            el.span.clone(),
                            format!("{} `{name}` is not connected", el.kind.keyword()),
                        )
                        .label("no bond")
                        .help(format!(
                            "connect it with a bond, e.g. `j -> {}`",
                            short(name)
                        )),
                    );
                } else if n > 1 {
                    let mut p = Problem::error(
                        "bgfdi::bad-bond",
                        el.span.clone(),
                        format!(
                            "{} `{name}` has {n} bonds, a one-port element takes exactly one",
                            el.kind.keyword()
                        ),
                    )
                    .label("one-port element")
                    .help("connect several bonds through a junction (`0 j` or `1 j`)");
                    for b in &el.bonds {
                        p = p.also(self.bonds[*b].span.clone(), "bond here");
                    }
                    self.problems.push(p);
                }
            } else if el.kind.is_two_port() {
                let ins = el.bonds.iter().filter(|b| self.bonds[**b].to == id).count();
                let outs = n - ins;
                if n != 2 || ins != 1 || outs != 1 {
                    let mut p = Problem::error(
                        "bgfdi::bad-bond",
                        el.span.clone(),
                        format!("{} `{name}` needs one bond in and one bond out, it has {ins} in and {outs} out", el.kind.keyword()),
                    )
                    .label("two-port element")
                    .help("a TF or GY passes power through: `a -> tf` then `tf -> b`");
                    for b in &el.bonds {
                        p = p.also(self.bonds[*b].span.clone(), "bond here");
                    }
                    self.problems.push(p);
                }
            } else if el.kind.is_junction() {
                if n == 0 {
                    self.problems.push(
                        Problem::error("bgfdi::dangling", el.span.clone(), format!("junction `{name}` is not connected"))
                            .label("no bond")
                            .help("remove it, or bond it to the elements that share its effort (0) or flow (1)"),
                    );
                } else if n == 1 {
                    self.problems.push(
                        Problem::error("bgfdi::dangling", el.span.clone(), format!("junction `{name}` has only one bond"))
                            .label("a junction needs at least two bonds")
                            .also(self.bonds[el.bonds[0]].span.clone(), "its only bond")
                            .help("bond the element directly, or connect the junction to the rest of the graph"),
                    );
                }
            }
        }
        // Order two-port bonds as [in, out].
        for id in 0..self.elements.len() {
            if self.elements[id].kind.is_two_port() && self.elements[id].bonds.len() == 2 {
                let b0 = self.elements[id].bonds[0];
                if self.bonds[b0].to != id {
                    self.elements[id].bonds.swap(0, 1);
                }
            }
        }
    }

    fn fault(&mut self, s: &'a Stmt, names: &mut HashMap<String, Range<usize>>) -> Option<Fault> {
        let Stmt::Fault {
            name,
            time,
            description,
            keep,
            changes,
        } = s
        else {
            return None;
        };
        if let Some(first) = names.get(&name.text) {
            self.problems.push(
                Problem::error(
                    "bgfdi::duplicate",
                    name.span.clone(),
                    format!("fault `{}` is declared twice", name.text),
                )
                .label("second declaration")
                .also(first.clone(), "first declared here"),
            );
            return None;
        }
        names.insert(name.text.clone(), name.span.clone());
        if name.text == "normal" {
            self.problems.push(
                Problem::error(
                    "bgfdi::reserved",
                    name.span.clone(),
                    "`normal` is a reserved name and cannot name a fault mode",
                )
                .label("reserved")
                .help("`normal` is normal operation in the results of `diagnose`, `campaign` and `demo`, beside the fault modes; choose another name"),
            );
            return None;
        }
        let t = self.const_value(time, "a fault time")?;
        if !t.is_finite() || t < 0.0 {
            self.problems.push(
                Problem::error(
                    "bgfdi::bad-value",
                    time.span(),
                    format!("fault `{}` starts at {t} s", name.text),
                )
                .label("must be a finite time >= 0")
                .help("faults are steps in time: `fault NAME at 1.0 { ... }`"),
            );
            return None;
        }
        let mut out = Vec::new();
        let mut spans: Vec<Range<usize>> = Vec::new();
        let mut law_checks: Vec<ValueCheck> = Vec::new();
        let span_of = |c: &FaultStmt| -> Range<usize> {
            match c {
                FaultStmt::Set { param, value } => param.span.start..value.span().end,
                FaultStmt::Scale { param, factor } => param.span.start..factor.span().end,
                FaultStmt::Law { element, law } => element.span.start..law.span.end,
                FaultStmt::Sensor {
                    sensor,
                    kind,
                    value,
                } => sensor.span.start..value.as_ref().map_or(kind.span.end, |v| v.span().end),
            }
        };
        for c in changes {
            let change = match c {
                FaultStmt::Set { param, value }
                | FaultStmt::Scale {
                    param,
                    factor: value,
                } => {
                    let scale = matches!(c, FaultStmt::Scale { .. });
                    self.fault_param_change(name, param, value, scale)
                }
                FaultStmt::Law { element, law } => {
                    self.fault_law_change(name, element, law, &mut law_checks)
                }
                FaultStmt::Sensor {
                    sensor,
                    kind,
                    value,
                } => self.fault_sensor_change(sensor, kind, value),
            };
            if let Some(change) = change {
                spans.push(span_of(c));
                out.push(change);
            }
        }
        if changes.is_empty() {
            self.problems.push(
                Problem::warning("bgfdi::empty-fault", name.span.clone(), format!("fault `{}` changes nothing", name.text))
                    .label("empty fault")
                    .help("add a change: `PARAM *= FACTOR`, `PARAM = VALUE`, `law ELEMENT : e = ...` or `sensor NAME bias B`"),
            );
        }
        let keep = match keep.as_ref().map(|k| k.text.as_str()) {
            None | Some("energy") => Keep::Energy,
            Some("coenergy") => Keep::Coenergy,
            Some(other) => {
                let k = keep.as_ref().expect("matched Some");
                self.problems.push(
                    Problem::error(
                        "bgfdi::syntax",
                        k.span.clone(),
                        format!("fault `{}`: `keep {other}` is not a choice", name.text),
                    )
                    .label("`energy` or `coenergy`")
                    .help("`keep energy` (the default: q of a C and p of an I are unchanged at the fault) or `keep coenergy` (the effort of a C and the flow of an I are unchanged)"),
                );
                return None;
            }
        };
        self.check_fault_values(&name.text, &out, &spans, &law_checks);
        Some(Fault {
            name: name.text.clone(),
            time: t,
            description: description.clone(),
            changes: out,
            change_spans: spans,
            keep,
            span: name.span.clone(),
        })
    }

    /// The change `PARAM = VALUE` (or, with `scale`, `PARAM *= FACTOR`) of fault `name`: the
    /// parameter must be declared, the value a finite constant.
    fn fault_param_change(
        &mut self,
        name: &Name,
        param: &Name,
        value: &ast::Expr,
        scale: bool,
    ) -> Option<FaultChange> {
        let Some(&pid) = self.param_index.get(&param.text) else {
            let sug = suggest(&param.text, self.param_index.keys().map(|s| s.as_str()));
            self.problems.push(
                            Problem::error("bgfdi::unknown-name", param.span.clone(), format!("fault `{}` changes unknown parameter `{}`", name.text, param.text))
                                .label("not a parameter")
                                .help(match sug {
                                    Some(s) => format!("did you mean `{s}`?"),
                                    None => "faults change declared parameters (`param`), replace a law (`law ELEMENT : e = ...`) or fault a sensor (`sensor NAME bias 0.1`)".into(),
                                }),
                        );
            return None;
        };
        let v = self.const_value(value, "a fault value")?;
        if !v.is_finite() {
            self.problems.push(
                Problem::error(
                    "bgfdi::bad-value",
                    value.span(),
                    format!("fault value is {}", describe_nonfinite(v)),
                )
                .label("not a finite number"),
            );
            return None;
        }
        Some(if scale {
            FaultChange::ScaleParam {
                param: pid,
                factor: v,
            }
        } else {
            FaultChange::SetParam {
                param: pid,
                value: v,
            }
        })
    }

    /// The change `law ELEMENT : ...` of fault `name`: the law of a one-port element,
    /// converted as a replacement. The checks of its coefficient go to `law_checks` (to be
    /// applied at the fault's values) even when the law is refused.
    fn fault_law_change(
        &mut self,
        name: &Name,
        element: &Name,
        law: &LawAst,
        law_checks: &mut Vec<ValueCheck>,
    ) -> Option<FaultChange> {
        let Some(&el) = self.element_index.get(&element.text) else {
            let sug = suggest(&element.text, self.element_index.keys().map(|s| s.as_str()));
            self.problems.push(
                            Problem::error("bgfdi::unknown-node", element.span.clone(), format!("fault `{}` replaces the law of unknown element `{}`", name.text, element.text))
                                .label("no such element")
                                .help(match sug {
                                    Some(s) => format!("did you mean `{s}`? (elements inside instances are named `instance.element`)"),
                                    None => "elements inside instances are named `instance.element`".into(),
                                }),
                        );
            return None;
        };
        if !self.elements[el].kind.is_one_port() {
            self.problems.push(
                            Problem::error("bgfdi::bad-law", element.span.clone(), format!("`{}` is a {} and has no law to replace", element.text, describe_kind(self.elements[el].kind)))
                                .label("not a one-port element")
                                .help("to change a modulus, make it a parameter and change the parameter in the fault"),
                        );
            return None;
        }
        let before = self.value_checks.len();
        let converted = self.convert_law(el, law, None, "", true);
        law_checks.extend(self.value_checks.drain(before..));
        Some(FaultChange::ReplaceLaw {
            element: el,
            law: converted?,
        })
    }

    /// The change `sensor NAME KIND [VALUE]` of a fault: a bias, gain, drift, stuck value or
    /// noise of a declared sensor.
    fn fault_sensor_change(
        &mut self,
        sensor: &Name,
        kind: &Name,
        value: &Option<ast::Expr>,
    ) -> Option<FaultChange> {
        let Some(&sid) = self.sensor_index.get(&sensor.text) else {
            let sug = suggest(&sensor.text, self.sensor_index.keys().map(|s| s.as_str()));
            self.problems.push(
                Problem::error(
                    "bgfdi::unknown-name",
                    sensor.span.clone(),
                    format!("unknown sensor `{}`", sensor.text),
                )
                .label("no sensor of this name")
                .help(match sug {
                    Some(s) => format!("did you mean `{s}`?"),
                    None => {
                        format!("sensors: {}", list(self.sensor_index.keys().cloned()))
                    }
                }),
            );
            return None;
        };
        let v = match value {
            Some(e) => match self.const_value(e, "a sensor fault value") {
                Some(v) if v.is_finite() => Some(v),
                Some(v) => {
                    self.problems.push(
                        Problem::error(
                            "bgfdi::bad-value",
                            e.span(),
                            format!("sensor fault value is {}", describe_nonfinite(v)),
                        )
                        .label("not a finite number"),
                    );
                    return None;
                }
                None => return None,
            },
            None => None,
        };
        let need = |cx: &mut Cx, v: Option<f64>| -> Option<f64> {
            if v.is_none() {
                cx.problems.push(
                    Problem::error(
                        "bgfdi::bad-fault",
                        kind.span.clone(),
                        format!("sensor fault `{}` needs a value", kind.text),
                    )
                    .label("value missing")
                    .help(format!("e.g. `sensor {} {} 0.05`", sensor.text, kind.text)),
                );
            }
            v
        };
        let f = match kind.text.as_str() {
            "bias" => need(self, v).map(SensorFault::Bias),
            "gain" => need(self, v).map(SensorFault::Gain),
            "drift" => need(self, v).map(SensorFault::Drift),
            "stuck" => Some(SensorFault::Stuck(v)),
            "noise" => match need(self, v) {
                Some(s) if s >= 0.0 => Some(SensorFault::Noise(s)),
                Some(s) => {
                    self.problems.push(
                        Problem::error(
                            "bgfdi::bad-value",
                            kind.span.clone(),
                            format!("noise standard deviation {s} is negative"),
                        )
                        .label("must be >= 0"),
                    );
                    None
                }
                None => None,
            },
            other => {
                self.problems.push(
                    Problem::error(
                        "bgfdi::bad-fault",
                        kind.span.clone(),
                        format!("unknown sensor fault `{other}`"),
                    )
                    .label("not a sensor fault")
                    .help("sensor faults: bias B, gain G, drift RATE, stuck [VALUE], noise SIGMA"),
                );
                None
            }
        };
        Some(FaultChange::Sensor {
            sensor: sid,
            fault: f?,
        })
    }

    /// The checks of the nominal values, applied to a fault's: every parameter it changes
    /// stays finite, and every coefficient and modulus that reads one (through lets) — and
    /// those of the laws it replaces — keeps the sign it needs. Each problem is located at
    /// the fault's edit and names the element.
    fn check_fault_values(
        &mut self,
        fault: &str,
        changes: &[FaultChange],
        spans: &[Range<usize>],
        law_checks: &[ValueCheck],
    ) {
        let mut values: Vec<f64> = self.params.iter().map(|p| p.value).collect();
        // Parameters already reported as not finite give no second message.
        if values.iter().any(|v| !v.is_finite()) {
            return;
        }
        let mut edited: BTreeMap<ParamId, Range<usize>> = BTreeMap::new();
        let mut replaced: HashSet<ElementId> = HashSet::default();
        for (c, sp) in changes.iter().zip(spans) {
            match c {
                FaultChange::SetParam { param, value } => {
                    values[param.index()] = *value;
                    edited.insert(*param, sp.clone());
                }
                FaultChange::ScaleParam { param, factor } => {
                    values[param.index()] *= *factor;
                    edited.insert(*param, sp.clone());
                }
                FaultChange::ReplaceLaw { element, .. } => {
                    replaced.insert(*element);
                }
                FaultChange::Sensor { .. } => {}
            }
        }
        let mut bad_param = false;
        for (&p, sp) in &edited {
            let v = values[p.index()];
            if !v.is_finite() {
                bad_param = true;
                let nominal = self.params[p].value;
                self.problems.push(
                    Problem::error(
                        "bgfdi::bad-value",
                        sp.clone(),
                        format!(
                            "fault `{fault}` makes parameter `{}` {} (nominal {nominal})",
                            self.params[p].name,
                            describe_nonfinite(v)
                        ),
                    )
                    .label("the value after this change is not a finite number")
                    .also(self.params[p].span.clone(), "the parameter")
                    .help("give a factor or a value that keeps the parameter a finite number (a floating-point number overflows past about 1.8e308)"),
                );
            }
        }
        if bad_param || (edited.is_empty() && law_checks.is_empty()) {
            return;
        }
        // Lets at the fault's parameter values (a let reads earlier lets only).
        let mut lets: Vec<f64> = Vec::with_capacity(self.lets.len());
        for l in &self.lets {
            let v = self.value_at(l.expr, &values, &lets).unwrap_or(f64::NAN);
            lets.push(v);
        }
        let nominal_checks = self
            .value_checks
            .iter()
            .filter(|c| !(replaced.contains(&c.element) && c.what != "modulus"));
        let checks: Vec<(ValueCheck, bool)> = nominal_checks
            .map(|c| (c.clone(), false))
            .chain(law_checks.iter().map(|c| (c.clone(), true)))
            .collect();
        for (c, from_law) in checks {
            let deps = self.param_deps(c.expr);
            let edit = deps
                .iter()
                .filter_map(|p| edited.get(p).map(|s| (*p, s)))
                .max_by_key(|(_, s)| s.start);
            // Unchanged by this fault: checked with the nominal values already.
            if edit.is_none() && !from_law {
                continue;
            }
            // A replaced law's own check at the nominal values was made at the law.
            let Some((p, sp)) = edit else { continue };
            let Some(v) = self.value_at(c.expr, &values, &lets) else {
                continue;
            };
            if c.need.holds(v) {
                continue;
            }
            let el = &self.elements[c.element];
            let (pname, pval) = (self.params[p].name.clone(), values[p.index()]);
            self.problems.push(
                Problem::error(
                    "bgfdi::bad-value",
                    sp.clone(),
                    format!(
                        "fault `{fault}` makes the {} of `{}` {v}, it must be {}",
                        c.what,
                        el.name,
                        c.need.text()
                    ),
                )
                .label(format!("`{pname}` becomes {pval}"))
                .also(el.span.clone(), format!("`{}` uses `{pname}`", el.name))
                .help(c.need.help()),
            );
        }
    }

    /// The parameters `id` reads, directly or through lets.
    fn param_deps(&self, id: Id) -> Vec<ParamId> {
        let mut out = Vec::new();
        let mut stack = vec![id];
        let mut seen = HashSet::default();
        while let Some(e) = stack.pop() {
            for v in self.pool.vars(e) {
                match self.syms[v as usize] {
                    Sym::Param(i) => out.push(i),
                    Sym::Let(i) if seen.insert(i) => stack.push(self.lets[i].expr),
                    _ => {}
                }
            }
        }
        out.sort_unstable();
        out.dedup();
        out
    }

    /// Value of a constant expression at parameter values `params` and let values `lets`
    /// (`None` where it reads anything else: a signal, time, a state).
    fn value_at(&self, id: Id, params: &[f64], lets: &[f64]) -> Option<f64> {
        for v in self.pool.vars(id) {
            match self.syms[v as usize] {
                Sym::Param(_) | Sym::Pi => {}
                Sym::Let(i) if i.index() < lets.len() => {}
                _ => return None,
            }
        }
        Some(self.pool.eval(id, &|v| match self.syms[v as usize] {
            Sym::Param(i) => params[i.index()],
            Sym::Let(i) => lets[i.index()],
            Sym::Pi => std::f64::consts::PI,
            _ => f64::NAN,
        }))
    }

    fn warn_unused(&mut self, faults: &[Fault]) {
        let mut roots: Vec<Id> = Vec::new();
        for el in &self.elements {
            if let Some(l) = &el.law {
                roots.push(l.expr);
            }
            if let Some(m) = el.modulus {
                roots.push(m);
            }
            if let Some(i) = el.initial_expr {
                roots.push(i);
            }
        }
        for f in faults {
            for c in &f.changes {
                if let FaultChange::ReplaceLaw { law, .. } = c {
                    roots.push(law.expr);
                }
            }
        }
        let mut used: HashSet<Sym> = HashSet::default();
        let mut frontier: Vec<Id> = roots;
        let mut seen_lets = HashSet::default();
        while !frontier.is_empty() {
            let vars: Vec<u32> = frontier.iter().flat_map(|r| self.pool.vars(*r)).collect();
            frontier.clear();
            for v in vars {
                let s = self.syms[v as usize];
                used.insert(s);
                if let Sym::Let(i) = s {
                    if seen_lets.insert(i) {
                        frontier.push(self.lets[i].expr);
                    }
                }
            }
        }
        let faulted: HashSet<ParamId> = faults
            .iter()
            .flat_map(|f| f.changes.iter())
            .filter_map(|c| match c {
                FaultChange::SetParam { param, .. } | FaultChange::ScaleParam { param, .. } => {
                    Some(*param)
                }
                _ => None,
            })
            .collect();
        for (i, p) in self.params.iter().enumerate() {
            if !used.contains(&Sym::Param(ParamId(i))) && !faulted.contains(&ParamId(i)) {
                self.problems.push(
                    Problem::warning(
                        "bgfdi::unused",
                        p.span.clone(),
                        format!("parameter `{}` is never used", p.name),
                    )
                    .label("unused")
                    .help("remove it, or use it in a law"),
                );
            }
        }
        for (i, s) in self.signals.iter().enumerate() {
            if !used.contains(&Sym::Signal(SignalId(i))) {
                self.problems.push(
                    Problem::warning(
                        "bgfdi::unused",
                        s.span.clone(),
                        format!("signal `{}` is never used", s.name),
                    )
                    .label("unused"),
                );
            }
        }
    }
}

fn walk_names(e: &ast::Expr, f: &mut dyn FnMut(&Name)) {
    match e {
        ast::Expr::Num(..) => {}
        ast::Expr::Name(n) => f(n),
        ast::Expr::Neg(a, _) => walk_names(a, f),
        ast::Expr::Bin(_, a, b) | ast::Expr::Cmp(_, a, b) => {
            walk_names(a, f);
            walk_names(b, f);
        }
        ast::Expr::Call(_, args, _) => {
            for a in args {
                walk_names(a, f);
            }
        }
    }
}

/// The name prefix of an instance path (`"front"` -> `"front."`, `""` -> `""`).
fn instance_prefix(subsystem: &str) -> String {
    if subsystem.is_empty() {
        String::new()
    } else {
        format!("{subsystem}.")
    }
}

fn capitalize(s: &str) -> String {
    let mut c = s.chars();
    match c.next() {
        Some(f) => f.to_uppercase().collect::<String>() + c.as_str(),
        None => String::new(),
    }
}

fn short(name: &str) -> &str {
    name.rsplit('.').next().unwrap_or(name)
}

/// `an R element`, `a C element`.
fn with_article(k: Kind) -> String {
    let an = matches!(
        k,
        Kind::R | Kind::I | Kind::Se | Kind::Sf | Kind::MSe | Kind::MSf | Kind::MTF | Kind::MGY
    );
    format!("{} {} element", if an { "an" } else { "a" }, k.keyword())
}

fn describe_kind(k: Kind) -> String {
    match k {
        Kind::Zero => "0-junction".into(),
        Kind::One => "1-junction".into(),
        other => format!("{} element", other.keyword()),
    }
}

fn arity_help(f: Func) -> String {
    match f {
        Func::Sat => "sat(x, lo, hi) clips x to [lo, hi]".into(),
        Func::Deadzone => "deadzone(x, h) is x - h above h, x + h below -h, 0 in between".into(),
        Func::If => "if(condition, value_if_true, value_if_false)".into(),
        Func::Min | Func::Max | Func::Atan2 | Func::Pow => format!("{}(a, b)", f.name()),
        _ => format!("{}(x)", f.name()),
    }
}
