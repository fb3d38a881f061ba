//! Derivation of explicit state and output equations from the causal relations.

use bgfdi_expr::{Id, Pool};
use bgfdi_model::{ElementId, Kind, Model, PortVar, Problem, SensorId, Sym};
use bgfdi_structure::{
    assign_causality, CausalGraph, Causality, CausalityOptions, Rule, StorageCausality, Var,
};
use std::collections::{HashMap, HashSet};

/// A state variable: the energy variable of a storage element in integral causality.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct State {
    pub name: String,
    pub element: ElementId,
    pub initial: f64,
}

/// A sensor output equation.
#[derive(Clone, Debug, PartialEq)]
pub struct Output {
    pub sensor: SensorId,
    pub name: String,
    pub expr: Id,
}

/// Why equations could not be derived: located problems, one per cause.
#[derive(Clone, Debug)]
pub struct EquationError {
    pub problems: Vec<Problem>,
}

impl std::fmt::Display for EquationError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let msgs: Vec<&str> = self.problems.iter().map(|p| p.message.as_str()).collect();
        write!(
            f,
            "cannot derive explicit state equations: {}",
            msgs.join("; ")
        )
    }
}

impl std::error::Error for EquationError {}

/// Explicit state equations `dx/dt = f(x, u, θ)` and sensor outputs `y = g(x, u, θ)`.
///
/// Expressions live in [`Equations::pool`]: variable `v < n_syms` is the model symbol
/// `syms[v]` (parameter, let, signal, time, pi); variable `n_syms + i` is state `i`.
#[derive(Clone, Debug)]
pub struct Equations {
    pub pool: Pool,
    pub n_syms: usize,
    pub syms: Vec<Sym>,
    pub states: Vec<State>,
    /// `rates[i]` is `d states[i] / dt`.
    pub rates: Vec<Id>,
    pub outputs: Vec<Output>,
    /// Derived quantities, kept symbolic in printed equations: (name, expression).
    pub lets: Vec<(String, Id)>,
    pub n_params: usize,
    pub n_signals: usize,
    names: Vec<String>,
}

/// Derive the equations of a model in integral causality.
pub fn derive_equations(model: &Model) -> Result<Equations, EquationError> {
    let c = assign_causality(model, &CausalityOptions::default());
    derive_with_causality(model, &c)
}

fn el_problem(
    model: &Model,
    el: ElementId,
    code: &'static str,
    msg: String,
    label: &str,
    help: &str,
) -> Problem {
    Problem::error(code, model.elements[el].span.clone(), msg)
        .label(label)
        .help(help)
}

/// Problems that make explicit equations impossible, from a causality report.
pub fn causality_problems(model: &Model, c: &Causality) -> Vec<Problem> {
    let mut out = Vec::new();
    for k in &c.report.conflicts {
        let mut p = el_problem(
            model,
            k.element,
            "bgfdi::causal-conflict",
            format!("causal conflict at `{}`: {}", model.elements[k.element].name, k.message),
            "conflict here",
            "two sources (or a source and a sensor) impose the same variable: remove one, or put an R, C or I between them",
        );
        for &b in &k.bonds {
            p = p.also(model.bonds[b].span.clone(), "this bond");
        }
        out.push(p);
    }
    if c.options.preference == bgfdi_structure::Preference::Integral
        && !c.report.non_preferred.is_empty()
    {
        let graph = CausalGraph::new(model, c);
        for &e in &c.report.non_preferred {
            let el = &model.elements[e];
            // The storage elements whose states fix this one's input, by causal paths.
            let input = graph
                .relations
                .iter()
                .find(|r| r.element == Some(e) && r.rule == Rule::DerivativeLaw)
                .map(|r| r.inputs[0]);
            let mut on: Vec<String> = input
                .map(|v| graph.ancestors(&[v]))
                .unwrap_or_default()
                .into_iter()
                .filter_map(|v| match v {
                    Var::State(s) if s != e => Some(format!("`{}`", model.elements[s].name)),
                    _ => None,
                })
                .collect();
            on.sort();
            let (what, by) = if on.is_empty() {
                ("its sources".to_string(), "the sources".to_string())
            } else {
                (on.join(", "), on.join(", "))
            };
            out.push(el_problem(
                model,
                e,
                "bgfdi::derivative-causality",
                format!("{} `{}` is forced into derivative causality (dependent storage): its state is fixed by {what}", el.kind.keyword(), el.name),
                "not an independent state",
                &format!(
                    "add a compliance or resistance between `{}` and {by}, or merge it with the storage it depends on into one element",
                    el.name
                ),
            ));
        }
    }
    for l in &c.report.algebraic_loops {
        let names: Vec<String> = l
            .elements
            .iter()
            .map(|&e| format!("`{}`", model.elements[e].name))
            .collect();
        let first = l.elements.first().copied().unwrap_or(0);
        let mut p = el_problem(
            model,
            first,
            "bgfdi::algebraic-loop",
            format!("algebraic loop (zero-order causal loop) through {}", names.join(", ")),
            "part of the loop",
            "bgfdi does not solve algebraic loops; break it with a small storage element (an I in series with an R, or a C in parallel), or merge the resistors it runs through into one",
        );
        for &b in l.bonds.iter().take(8) {
            p = p.also(model.bonds[b].span.clone(), "bond in the loop");
        }
        out.push(p);
    }
    out
}

/// Derive equations for a given causality (integral, no conflict, no loop).
pub fn derive_with_causality(model: &Model, c: &Causality) -> Result<Equations, EquationError> {
    let problems = causality_problems(model, c);
    if !problems.is_empty() {
        return Err(EquationError { problems });
    }
    let graph = CausalGraph::new(model, c);
    let n_syms = model.syms.len();
    let pool = model.pool.clone();

    let mut states = Vec::new();
    let mut state_of: HashMap<ElementId, usize> = HashMap::new();
    for (id, el) in model.elements.iter().enumerate() {
        if el.kind.is_storage() && c.storage.get(&id) == Some(&StorageCausality::Integral) {
            state_of.insert(id, states.len());
            states.push(State {
                name: el.state.clone().unwrap_or_else(|| el.name.clone()),
                element: id,
                initial: el.initial,
            });
        }
    }

    let mut ex = Expander::new(model, &graph, pool);
    let mut roots: Vec<Var> = states.iter().map(|s| Var::Rate(s.element)).collect();
    roots.extend((0..model.sensors.len()).map(Var::Measured));
    let leaf = |v: Var, pool: &mut Pool| match v {
        Var::State(el) => Some(pool.var((n_syms + state_of.get(&el).copied().unwrap_or(0)) as u32)),
        Var::Sym(k) => Some(pool.var(k)),
        _ => None,
    };
    for root in roots {
        ex.expand(root, &leaf, &mut |pool, rel, memo| {
            relation_expr(model, pool, rel, memo)
        });
    }
    let Expander {
        pool, memo, errors, ..
    } = ex;
    if !errors.is_empty() {
        return Err(EquationError { problems: errors });
    }
    let rates = states.iter().map(|s| memo[&Var::Rate(s.element)]).collect();
    let outputs = model
        .sensors
        .iter()
        .enumerate()
        .map(|(k, s)| Output {
            sensor: k,
            name: s.name.clone(),
            expr: memo[&Var::Measured(k)],
        })
        .collect();
    let mut names: Vec<String> = model
        .syms
        .iter()
        .map(|s| model.sym_name(*s, None))
        .collect();
    names.extend(states.iter().map(|s| s.name.clone()));
    Ok(Equations {
        pool,
        n_syms,
        syms: model.syms.clone(),
        states,
        rates,
        outputs,
        lets: model
            .lets
            .iter()
            .map(|l| (l.name.clone(), l.expr))
            .collect(),
        n_params: model.params.len(),
        n_signals: model.signals.len(),
        names,
    })
}

/// Sign of an element's own flow relative to its bond: +1 when the half-arrow points into
/// the element (power-in convention of R, C, I laws).
fn own_sign(model: &Model, el: ElementId, bond: usize) -> f64 {
    if model.bonds[bond].to == el {
        1.0
    } else {
        -1.0
    }
}

/// Expands causal relations into expressions: a memoized, iterative (explicit stack)
/// substitution of every relation's inputs, from the roots asked for down to the leaves.
pub struct Expander<'g> {
    pub model: &'g Model,
    pub graph: &'g CausalGraph,
    defs: HashMap<Var, usize>,
    pub pool: Pool,
    /// Expression of every variable expanded so far.
    pub memo: HashMap<Var, Id>,
    /// Problems met (one per element).
    pub errors: Vec<Problem>,
    reported: HashSet<ElementId>,
}

/// How [`Expander::expand`] builds a relation's output from its inputs' expressions.
pub type RuleFn<'r> = dyn FnMut(&mut Pool, &bgfdi_structure::Relation, &HashMap<Var, Id>) -> Result<Id, Box<Problem>>
    + 'r;

impl<'g> Expander<'g> {
    /// An expander writing into `pool` (normally a clone of the model's pool, whose
    /// variables are the model's symbols).
    pub fn new(model: &'g Model, graph: &'g CausalGraph, pool: Pool) -> Expander<'g> {
        Expander {
            model,
            graph,
            defs: graph.definitions(),
            pool,
            memo: HashMap::new(),
            errors: Vec::new(),
            reported: HashSet::new(),
        }
    }

    /// Expand `root`. `leaf(v)` gives the expression of a variable with no relation (states,
    /// symbols, imposed measurements); `rule` builds a relation's output from its inputs'
    /// expressions ([`relation_expr`] for the standard rules).
    pub fn expand(
        &mut self,
        root: Var,
        leaf: &dyn Fn(Var, &mut Pool) -> Option<Id>,
        rule: &mut RuleFn,
    ) -> Id {
        let mut stack: Vec<(Var, bool)> = vec![(root, false)];
        let mut in_progress: HashSet<Var> = HashSet::new();
        while let Some((v, expanded)) = stack.pop() {
            if self.memo.contains_key(&v) {
                continue;
            }
            if let Some(id) = leaf(v, &mut self.pool) {
                self.memo.insert(v, id);
                continue;
            }
            let Some(&ri) = self.defs.get(&v) else {
                // Undefined variable: only possible in an inconsistent graph, already
                // reported by the causality report.
                let z = self.pool.num(f64::NAN);
                self.memo.insert(v, z);
                continue;
            };
            let rel = &self.graph.relations[ri];
            if !expanded {
                if !in_progress.insert(v) {
                    // A cycle the algebraic-loop search does not see: one through a
                    // derivative-causality relation (a storage element whose derivative
                    // depends on itself, a differential loop). Reported, never a NaN.
                    if let Some(e) = rel.element {
                        if self.reported.insert(e) {
                            let el = &self.model.elements[e];
                            self.errors.push(
                                Problem::error(
                                    "bgfdi::differential-loop",
                                    el.span.clone(),
                                    format!("`{}` is on a causal loop through a derivative: its variables depend on their own time derivative", el.name),
                                )
                                .label("on the loop")
                                .help("a storage element in derivative causality needs its input from measured signals; here it comes back through the element itself: measure its flow or effort directly, or keep that storage in integral causality"),
                            );
                        }
                    }
                    let z = self.pool.num(f64::NAN);
                    self.memo.insert(v, z);
                    continue;
                }
                stack.push((v, true));
                for i in &rel.inputs {
                    if !self.memo.contains_key(i) {
                        stack.push((*i, false));
                    }
                }
                continue;
            }
            let id = match rule(&mut self.pool, rel, &self.memo) {
                Ok(id) => id,
                Err(p) => {
                    if let Some(e) = rel.element {
                        if self.reported.insert(e) {
                            self.errors.push(*p);
                        }
                    }
                    self.pool.num(f64::NAN)
                }
            };
            self.memo.insert(v, id);
        }
        self.memo[&root]
    }
}

/// The expression of a relation's output from its inputs' expressions in `memo`, for every
/// rule but [`Rule::DerivativeLaw`] (which needs derivatives of signals: the diagnosis layer
/// handles it) and [`Rule::Let`] (lets stay symbolic).
pub fn relation_expr(
    model: &Model,
    pool: &mut Pool,
    rel: &bgfdi_structure::Relation,
    memo: &HashMap<Var, Id>,
) -> Result<Id, Box<Problem>> {
    let get = |v: &Var| memo[v];
    match &rel.rule {
        Rule::Equal => Ok(get(&rel.inputs[0])),
        Rule::Sum { signs } => {
            // Positive terms first, so that printed balances read `a + b - c`.
            let mut acc = pool.num(0.0);
            for (s, v) in signs.iter().zip(&rel.inputs) {
                if *s > 0.0 {
                    acc = pool.add(acc, get(v));
                }
            }
            for (s, v) in signs.iter().zip(&rel.inputs) {
                if *s <= 0.0 {
                    acc = pool.sub(acc, get(v));
                }
            }
            Ok(acc)
        }
        Rule::Scale { multiply } => {
            let el = &model.elements[rel.element.expect("two-port relation has an element")];
            let m = el.modulus.expect("validated two-port has a modulus");
            let m = substitute_sensors(model, pool, m, memo);
            let x = get(&rel.inputs[0]);
            Ok(if *multiply {
                pool.mul(m, x)
            } else {
                pool.div(x, m)
            })
        }
        Rule::Integrate => {
            let e = rel.element.expect("integration belongs to an element");
            let el = &model.elements[e];
            let b = el.bonds[0];
            let x = get(&rel.inputs[0]);
            Ok(if el.kind == Kind::C && own_sign(model, e, b) < 0.0 {
                pool.neg(x)
            } else {
                x
            })
        }
        Rule::Law | Rule::InverseLaw => {
            let e = rel.element.expect("law belongs to an element");
            let el = &model.elements[e];
            let law = el.law.as_ref().expect("validated element has a law");
            let b = el.bonds[0];
            let s = if el.kind.is_source() {
                1.0
            } else {
                own_sign(model, e, b)
            };
            let sign = |pool: &mut Pool, x: Id| if s < 0.0 { pool.neg(x) } else { x };
            let e_known = memo.get(&Var::Effort(b)).copied();
            let f_known = memo.get(&Var::Flow(b)).copied();
            let f_in = f_known.map(|f| sign(pool, f));
            let state = memo.get(&Var::State(e)).copied();
            let expr = substitute_sensors(model, pool, law.expr, memo);
            if rel.rule == Rule::Law {
                let val = subst_locals(model, pool, expr, e_known, f_in, state);
                // Output of the law is in element convention; flows go back to the bond's.
                return Ok(if law.output == PortVar::Flow && !el.kind.is_source() {
                    sign(pool, val)
                } else {
                    val
                });
            }
            // Inverse: solve `out = g(in)` for `in`, with `g` affine in `in`.
            let (unknown, known) = match law.output {
                PortVar::Effort => (PortVar::Flow, e_known),
                _ => (PortVar::Effort, f_in),
            };
            let Some(uv) = model.sym_var(Sym::Local(unknown)) else {
                return Err(Box::new(el_problem(
                    model,
                    e,
                    "bgfdi::non-invertible",
                    format!("the law of `{}` does not depend on its {}, so the assigned causality cannot use it", el.name, if unknown == PortVar::Flow { "flow" } else { "effort" }),
                    "law cannot be inverted",
                    "write the law in the causality the graph needs, e.g. `R r : f = e / R_1` for conductance causality",
                )));
            };
            let affine = pool.is_affine_in(expr, uv);
            let a = pool.diff(expr, uv);
            if !affine || pool.as_num(a) == Some(0.0) {
                return Err(Box::new(el_problem(
                    model,
                    e,
                    "bgfdi::non-invertible",
                    format!("the law of `{}` must be inverted for its causality, but it is not affine in its input", el.name),
                    "nonlinear law in the wrong causality",
                    "write the law in the form the causality needs (`f = g(e)` instead of `e = g(f)`), or change the graph so that the element takes its law's causality",
                )));
            }
            let zero = pool.num(0.0);
            let b0 = pool.substitute(&[expr], |v| if v == uv { Some(zero) } else { None })[0];
            let y = known.unwrap_or(zero);
            let num = pool.sub(y, b0);
            let solved = pool.div(num, a);
            let solved = subst_locals(model, pool, solved, e_known, f_in, state);
            Ok(if unknown == PortVar::Flow {
                sign(pool, solved)
            } else {
                solved
            })
        }
        Rule::DerivativeLaw => Err(Box::new(el_problem(
            model,
            rel.element.unwrap_or(0),
            "bgfdi::derivative-causality",
            "derivative causality in the behavioural equations".into(),
            "derivative causality",
            "explicit state equations need integral causality",
        ))),
        Rule::Let => Ok(pool.num(f64::NAN)),
        // States are leaves of every expansion; reaching this is a bug, reported not hidden.
        Rule::StateIntegral => Err(Box::new(el_problem(
            model,
            rel.element.unwrap_or(0),
            "bgfdi::internal",
            "a state was expanded instead of read".into(),
            "here",
            "please report this model",
        ))),
    }
}

fn subst_locals(
    model: &Model,
    pool: &mut Pool,
    expr: Id,
    e: Option<Id>,
    f: Option<Id>,
    q: Option<Id>,
) -> Id {
    pool.substitute(&[expr], |v| match model.syms.get(v as usize) {
        Some(Sym::Local(PortVar::Effort)) => e,
        Some(Sym::Local(PortVar::Flow)) => f,
        Some(Sym::Local(PortVar::State)) => q,
        _ => None,
    })[0]
}

fn substitute_sensors(model: &Model, pool: &mut Pool, expr: Id, memo: &HashMap<Var, Id>) -> Id {
    pool.substitute(&[expr], |v| match model.syms.get(v as usize) {
        Some(Sym::Sensor(k)) => memo.get(&Var::Measured(*k)).copied(),
        _ => None,
    })[0]
}

impl Equations {
    /// Name of a variable of [`Equations::pool`].
    pub fn var_name(&self, v: u32) -> &str {
        &self.names[v as usize]
    }

    /// Print an expression of the pool.
    pub fn display(&self, id: Id) -> String {
        self.pool.display(id, &|v| self.names[v as usize].clone())
    }

    /// `d<state>/dt = ...` for state `i`.
    pub fn state_equation_text(&self, i: usize) -> String {
        let n = &self.states[i].name;
        let lhs = if n.contains('.') {
            format!("d({n})/dt")
        } else {
            format!("d{n}/dt")
        };
        format!("{lhs} = {}", self.display(self.rates[i]))
    }

    /// `<sensor> = ...` for output `k`.
    pub fn output_equation_text(&self, k: usize) -> String {
        format!(
            "{} = {}",
            self.outputs[k].name,
            self.display(self.outputs[k].expr)
        )
    }

    /// The whole system as text: lets, state equations, outputs.
    pub fn to_text(&self) -> String {
        let mut s = String::new();
        if !self.lets.is_empty() {
            s.push_str("where\n");
            for (n, e) in &self.lets {
                s.push_str(&format!("  {n} = {}\n", self.display(*e)));
            }
            s.push('\n');
        }
        s.push_str(&format!("state equations ({})\n", self.states.len()));
        for i in 0..self.states.len() {
            s.push_str(&format!("  {}\n", self.state_equation_text(i)));
        }
        if !self.outputs.is_empty() {
            s.push_str(&format!("\noutputs ({})\n", self.outputs.len()));
            for k in 0..self.outputs.len() {
                s.push_str(&format!("  {}\n", self.output_equation_text(k)));
            }
        }
        s
    }
}
