//! Derivation of explicit state and output equations from the causal relations.

use bgfdi_expr::{FastHashMap as HashMap, FastHashSet as HashSet};
use bgfdi_expr::{Id, Pool};
use bgfdi_model::{ElementId, Kind, Model, PortVar, Problem, SensorId, Sym};
use bgfdi_structure::{
    assign_causality, CausalGraph, Causality, CausalityOptions, Rule, StorageCausality, Var,
};

/// A state variable: the energy variable of a storage element in integral causality.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct State {
    pub name: String,
    pub element: ElementId,
    pub initial: f64,
    /// The `init` expression (in [`Equations::pool`], of parameters, lets and `pi`), when
    /// one was written; `initial` is its value at the nominal parameters.
    pub initial_expr: Option<Id>,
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

/// Reported with `miette`, the error renders each problem located in the model's file
/// (the public functions attach the model's source, [`bgfdi_model::Model::locate`]).
impl miette::Diagnostic for EquationError {
    fn code<'a>(&'a self) -> Option<Box<dyn std::fmt::Display + 'a>> {
        Some(Box::new("bgfdi::equations"))
    }
    fn related<'a>(&'a self) -> Option<Box<dyn Iterator<Item = &'a dyn miette::Diagnostic> + 'a>> {
        bgfdi_model::related_problems(&self.problems)
    }
}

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
    /// Unknowns solved numerically at every evaluation (nonlinear algebraic loops, laws
    /// without a closed-form inverse, dependent storage with nonlinear coupling); their
    /// pool variables are `n_syms + states.len() + k`.
    pub unknowns: Vec<Unknown>,
    /// `coenergy[i]`: the co-energy variable of state `i`'s element (the effort of a C,
    /// the flow of an I, on its bond), what a fault with `keep coenergy` holds continuous.
    pub coenergy: Vec<Id>,
    /// For printing: `Some((m, rhs))` where state `i`'s equation reads `m * dx_i/dt = rhs`
    /// (the effective inertia or capacitance of eliminated dependent storage).
    pub mass: Vec<Option<(Id, Id)>>,
    /// Storage elements in derivative causality, eliminated symbolically or numerically.
    pub dependent: Vec<ElementId>,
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

/// What `bgfdi check` reports about a model: its causality and the problems found in it.
#[derive(Clone, Debug)]
pub struct ModelCheck {
    /// The causality assigned with the preference asked for.
    pub causality: Causality,
    /// Causal conflicts, storage out of the preferred causality, algebraic loops and, with
    /// the integral preference, what only the derivation shows (a singular loop, a law that
    /// cannot be solved for a dependent state, coupled dependent storage).
    pub problems: Vec<Problem>,
}

impl ModelCheck {
    /// True when no problem is an error (warnings allowed).
    pub fn ok(&self) -> bool {
        self.problems
            .iter()
            .all(|p| p.severity == bgfdi_model::Severity::Warning)
    }
}

/// Check a model: assign causality with `preference` and collect its problems. With the
/// derivative preference (the DBG's), storage in derivative causality is what is asked for
/// and is not reported; with the integral preference, a model whose causality shows only
/// warnings is derived too, to find what the causality cannot show.
///
/// ```
/// let src = "Se U = 1\nSe V = 2\n0 n\nU -> n\nV -> n\n";
/// let model = bgfdi_model::parse_model("two.bg", src).unwrap();
/// let check = bgfdi_equations::check_model(&model, bgfdi_structure::Preference::Integral);
/// assert!(!check.ok());
/// assert_eq!(check.problems[0].code, "bgfdi::causal-conflict");
/// ```
pub fn check_model(model: &Model, preference: bgfdi_structure::Preference) -> ModelCheck {
    let causality = bgfdi_structure::assign_causality(
        model,
        &bgfdi_structure::CausalityOptions {
            preference,
            invert_sensors: false,
        },
    );
    let mut problems = causality_problems(model, &causality);
    if preference == bgfdi_structure::Preference::Derivative {
        problems.retain(|p| p.code != "bgfdi::derivative-causality");
    }
    let mut check = ModelCheck {
        causality,
        problems,
    };
    if preference == bgfdi_structure::Preference::Integral && check.ok() {
        if let Err(e) = derive_located(model, &check.causality) {
            check.problems.extend(e.problems);
        }
    }
    check.problems = model.locate(check.problems);
    check
}

/// What a causality report says about a model: causal conflicts (errors: no equations
/// exist), and, as warnings, storage in derivative causality (dependent storage, which
/// the equations eliminate) and zero-order causal loops (which the equations solve).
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
        let graph = c.graph();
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
            out.push(
                Problem::warning(
                    "bgfdi::derivative-causality",
                    el.span.clone(),
                    format!("{} `{}` is in derivative causality (dependent storage): its state is fixed by {what}", el.kind.keyword(), el.name),
                )
                .label("dependent storage")
                .help(format!(
                    "bgfdi eliminates it: `equations` shows the effective inertia or capacitance it adds to {by}; to make it an independent state, add a compliance or resistance between `{}` and {by}",
                    el.name
                )),
            );
        }
    }
    out.extend(zero_slope_problems(model, c));
    for l in &c.report.algebraic_loops {
        let names: Vec<String> = l
            .elements
            .iter()
            .map(|&e| format!("`{}`", model.elements[e].name))
            .collect();
        let first = l.elements.first().copied().unwrap_or(0);
        let mut p = Problem::warning(
            "bgfdi::algebraic-loop",
            model.elements[first].span.clone(),
            format!("algebraic loop (zero-order causal loop) through {}", names.join(", ")),
        )
        .label("part of the loop")
        .help("bgfdi solves it: in closed form where the loop is linear (see `equations`), by Newton's method at every evaluation otherwise");
        for &b in l.bonds.iter().take(8) {
            p = p.also(model.bonds[b].span.clone(), "bond in the loop");
        }
        out.push(p);
    }
    out
}

/// R elements whose law this causality uses inverted (`e = R f` solved for `f` in
/// conductance causality, `f = G e` for `e` in resistance causality) while the law's
/// slope is zero — at the nominal parameter values, or at a fault mode's — so that the
/// inverse divides by zero. Only affine laws are checked: their slope is one number. The
/// problem names the element (and the fault mode), at the fault's edit when one causes it.
fn zero_slope_problems(model: &Model, c: &Causality) -> Vec<Problem> {
    let mut out = Vec::new();
    let mut pool: Option<Pool> = None;
    // Parameter and let values of every scenario: the nominal model, then each fault mode.
    let mut values: Option<Vec<(Vec<f64>, Vec<f64>)>> = None;
    for (id, el) in model.elements.iter().enumerate() {
        if el.kind != Kind::R || el.bonds.len() != 1 {
            continue;
        }
        let Some(law) = &el.law else { continue };
        let b = el.bonds[0];
        if b >= c.effort_receiver.len() {
            continue;
        }
        let conductance = c.receives_effort(id, b);
        // The input of a law this causality uses inverted.
        let inverted_input = |l: &bgfdi_model::Law| match l.output {
            PortVar::Effort if conductance => Some(PortVar::Flow),
            PortVar::Flow if !conductance => Some(PortVar::Effort),
            _ => None,
        };
        let replaced = model.faults.iter().flat_map(|f| &f.changes).any(|ch| {
            matches!(ch, bgfdi_model::FaultChange::ReplaceLaw { element, .. } if *element == id)
        });
        if inverted_input(law).is_none() && !replaced {
            continue;
        }
        let pool = pool.get_or_insert_with(|| model.pool.clone());
        let values = values.get_or_insert_with(|| {
            let nominal = model.nominal_values();
            std::iter::once(nominal.clone())
                .chain(model.faults.iter().map(|f| {
                    let mut theta = nominal.clone();
                    model.apply_fault_params(f, &mut theta);
                    theta
                }))
                .map(|theta| {
                    let lets = let_values(model, pool, &theta);
                    (theta, lets)
                })
                .collect()
        });
        // Every scenario (the nominal model, then each fault mode: its parameter values, and
        // its law if it replaces this one).
        let mut scenarios: Vec<(Option<usize>, &bgfdi_model::Law)> = vec![(None, law)];
        for (k, f) in model.faults.iter().enumerate() {
            let l = f
                .changes
                .iter()
                .find_map(|ch| match ch {
                    bgfdi_model::FaultChange::ReplaceLaw { element, law } if *element == id => {
                        Some(law)
                    }
                    _ => None,
                })
                .unwrap_or(law);
            scenarios.push((Some(k), l));
        }
        for (k, (fault, l)) in scenarios.into_iter().enumerate() {
            let Some(input) = inverted_input(l) else {
                continue;
            };
            let Some(v) = model.sym_var(Sym::Local(input)) else {
                continue;
            };
            let (theta, lets) = &values[k];
            if !pool.vars(l.expr).contains(&v) || !pool.is_affine_in(l.expr, v) {
                continue;
            }
            let d = pool.diff(l.expr, v);
            let Some(slope) = constant_value(model, pool, d, theta, lets) else {
                continue;
            };
            if slope != 0.0 {
                continue;
            }
            let (causality, given, wanted, coef) = match l.output {
                PortVar::Effort => ("conductance", "e", "f", "resistance"),
                _ => ("resistance", "f", "e", "conductance"),
            };
            let base = format!(
                "`{}` is in {causality} causality: its law `{given} = ...` is solved for `{wanted}`, which divides by its {coef}",
                el.name
            );
            let p = match fault {
                None => Problem::error(
                    "bgfdi::bad-value",
                    l.span.clone(),
                    format!("the {coef} of `{}` is 0, and {base}", el.name),
                )
                .label(format!("{coef} 0"))
                .help(format!("give `{}` a non-zero {coef}, or remove it and join its junction to the rest directly", el.name)),
                Some(k) => {
                    let f = &model.faults[k];
                    // The edit that zeroes it: the last change of a parameter the slope reads.
                    let reads = params_read(model, pool, d);
                    let at = f
                        .changes
                        .iter()
                        .zip(&f.change_spans)
                        .filter(|(ch, _)| match ch {
                            bgfdi_model::FaultChange::SetParam { param, .. }
                            | bgfdi_model::FaultChange::ScaleParam { param, .. } => {
                                reads.contains(param)
                            }
                            bgfdi_model::FaultChange::ReplaceLaw { element, .. } => *element == id,
                            _ => false,
                        })
                        .map(|(_, sp)| sp.clone())
                        .next_back()
                        .unwrap_or(f.span.clone());
                    Problem::error(
                        "bgfdi::bad-value",
                        at,
                        format!("fault `{}` makes the {coef} of `{}` 0, and {base}", f.name, el.name),
                    )
                    .label(format!("{coef} 0 from here"))
                    .also(el.span.clone(), format!("`{}`", el.name))
                    .help(format!("model the fault with a small non-zero {coef} (e.g. `R *= 1e-6` for a short circuit), not 0"))
                }
            };
            out.push(p);
        }
    }
    out
}

/// The parameters `id` reads, directly or through lets.
fn params_read(model: &Model, pool: &Pool, id: Id) -> Vec<bgfdi_model::ParamId> {
    let mut out = Vec::new();
    let mut stack = vec![id];
    let mut seen = HashSet::default();
    while let Some(e) = stack.pop() {
        for v in pool.vars(e) {
            match model.syms.get(v as usize) {
                Some(Sym::Param(i)) => out.push(*i),
                Some(Sym::Let(i)) if seen.insert(*i) => stack.push(model.lets[*i].expr),
                _ => {}
            }
        }
    }
    out
}

/// Values of the model's lets at parameter values `theta` (NaN where one cannot be formed).
fn let_values(model: &Model, pool: &Pool, theta: &[f64]) -> Vec<f64> {
    let mut lets: Vec<f64> = Vec::with_capacity(model.lets.len());
    for l in &model.lets {
        let v = constant_value(model, pool, l.expr, theta, &lets).unwrap_or(f64::NAN);
        lets.push(v);
    }
    lets
}

/// Value of `id` (of parameters, lets and `pi` only) at parameter values `theta` and let
/// values `lets`; `None` where it reads anything else.
fn constant_value(model: &Model, pool: &Pool, id: Id, theta: &[f64], lets: &[f64]) -> Option<f64> {
    for v in pool.vars(id) {
        match model.syms.get(v as usize)? {
            Sym::Param(_) | Sym::Pi => {}
            Sym::Let(i) if i.index() < lets.len() => {}
            _ => return None,
        }
    }
    Some(pool.eval(id, &|v| match model.syms[v as usize] {
        Sym::Param(i) => theta[i.index()],
        Sym::Let(i) => lets[i.index()],
        Sym::Pi => std::f64::consts::PI,
        _ => f64::NAN,
    }))
}

/// Derive equations for a given causality (integral preference; no causal conflict).
///
/// Storage in derivative causality (dependent storage) and zero-order causal loops are
/// eliminated here, in three steps:
///
/// 1. every relation is expanded into an expression of the states, symbols and a few
///    *unknowns*: the rate `ẋ_i` of a state wherever a dependent storage's derivative law
///    reads it (chain rule: `d/dt Φ⁻¹(g(x)) = Σ ∂/∂x_i · ẋ_i`), a torn variable where the
///    expansion meets a variable being expanded (an algebraic loop), and the input of a
///    law used in the other causality with no closed-form inverse;
/// 2. each unknown has one equation (`ẋ_i = rate_i`, `w = h(w)`, `g(w) = y`); where they
///    are all affine in the unknowns (always for linear storage and resistors), the
///    system is solved symbolically and substituted: the printed equations show the
///    effective inertia or the series resistance;
/// 3. otherwise the unknowns stay in [`Equations::unknowns`], and the compiled system
///    solves them by Newton's method at every evaluation ([`crate::Compiled`]).
pub fn derive_with_causality(model: &Model, c: &Causality) -> Result<Equations, EquationError> {
    derive_located(model, c).map_err(|e| EquationError {
        problems: model.locate(e.problems),
    })
}

/// [`derive_with_causality`] with problems not yet located (the caller attaches the
/// source once, over all its problems).
fn derive_located(model: &Model, c: &Causality) -> Result<Equations, EquationError> {
    let problems: Vec<Problem> = causality_problems(model, c)
        .into_iter()
        .filter(|p| p.severity == bgfdi_model::Severity::Error)
        .collect();
    if !problems.is_empty() {
        return Err(EquationError { problems });
    }
    let graph = c.graph();
    let n_syms = model.syms.len();
    let pool = model.pool.clone();

    let mut states = Vec::new();
    let mut state_of: HashMap<ElementId, usize> = HashMap::default();
    let mut dependent: Vec<ElementId> = Vec::new();
    for (id, el) in model.elements.iter().enumerate() {
        if !el.kind.is_storage() {
            continue;
        }
        match c.storage.get(&id) {
            Some(StorageCausality::Integral) => {
                state_of.insert(id, states.len());
                states.push(State {
                    name: el.state.clone().unwrap_or_else(|| el.name.clone()),
                    element: id,
                    initial: el.initial,
                    initial_expr: el.initial_expr,
                });
            }
            Some(_) => dependent.push(id),
            None => {}
        }
    }
    let n = states.len();
    let layout = Layout {
        n_syms,
        n_states: n,
        rate_base: (n_syms + n) as u32,
    };
    let tear_base = layout.rate_base + n as u32;
    let law_base = tear_base + graph.relations.len() as u32 + 1;

    let mut ex = Expander::new(model, graph, pool).tearing(tear_base);
    let mut implicit = ImplicitLaws {
        next: law_base,
        laws: Vec::new(),
        unknown_min: layout.rate_base,
    };
    let leaf = |v: Var, pool: &mut Pool| match v {
        Var::State(el) => state_of.get(&el).map(|&i| pool.var((n_syms + i) as u32)),
        Var::Sym(k) => Some(pool.var(k)),
        _ => None,
    };
    {
        let mut rule =
            |pool: &mut Pool, rel: &bgfdi_structure::Relation, memo: &HashMap<Var, Id>| {
                if rel.rule == Rule::DerivativeLaw {
                    dependent_rate(model, pool, rel, memo, &layout)
                } else {
                    relation_expr_with(model, pool, rel, memo, Some(&mut implicit))
                }
            };
        // Dependent storage whose states read each other would need a joint solve:
        // refused up front, naming them. (Otherwise each state is the `StateOfLaw`
        // relation of the causal graph, expanded where a law reads it.)
        dependent_order(model, graph, &dependent)?;
        let mut roots: Vec<Var> = states.iter().map(|s| Var::Rate(s.element)).collect();
        roots.extend(model.sensor_ids().map(|(k, _)| Var::Measured(k)));
        roots.extend(states.iter().map(|s| coenergy_var(model, s.element)));
        for root in roots {
            ex.expand(root, &leaf, &mut rule);
        }
    }
    for v in ex.undefined().to_vec() {
        if let Var::State(e) = v {
            let el = &model.elements[e];
            ex.push_error(el_problem(
                model,
                e,
                "bgfdi::undefined-state",
                format!("the state of `{}` is read by another law, but nothing defines it in this causality", el.name),
                "state read here",
                "this happens when storage in derivative causality is read through a coupling that itself needs its state; make the storage independent (a compliance or resistance next to it)",
            ));
        }
    }
    let Expanded {
        mut pool,
        memo,
        mut errors,
        tears,
    } = ex.finish();
    if !errors.is_empty() {
        errors.dedup_by(|a, b| a.code == b.code && a.span == b.span);
        return Err(EquationError { problems: errors });
    }
    let mut rates: Vec<Id> = states.iter().map(|s| memo[&Var::Rate(s.element)]).collect();
    let mut out_exprs: Vec<Id> = model
        .sensor_ids()
        .map(|(k, _)| memo[&Var::Measured(k)])
        .collect();

    // The equations of the unknowns, in residual form `G(w) = 0`.
    let mut eqs: Vec<UnknownEq> = Vec::new();
    for (i, st) in states.iter().enumerate() {
        let w = layout.rate_base + i as u32;
        let wv = pool.var(w);
        let g = pool.sub(wv, rates[i]);
        eqs.push(UnknownEq {
            var: w,
            residual: g,
            what: format!("d{}/dt", st.name),
            elements: dependent.clone(),
        });
    }
    for (v, w, h) in &tears {
        let wv = pool.var(*w);
        let g = pool.sub(wv, *h);
        let rel = graph.definition(*v);
        eqs.push(UnknownEq {
            var: *w,
            residual: g,
            what: var_name(model, *v),
            elements: loop_elements(c, rel.and_then(|r| r.element)),
        });
    }
    for (w, g, e) in &implicit.laws {
        let el = &model.elements[*e];
        let input = match el.law.as_ref().map(|l| l.output) {
            Some(PortVar::Effort) => "f",
            _ => "e",
        };
        eqs.push(UnknownEq {
            var: *w,
            residual: *g,
            what: format!("{}.{input}", el.name),
            elements: vec![*e],
        });
    }
    let ns = out_exprs.len();
    let mut roots: Vec<Id> = rates.clone();
    roots.extend(out_exprs.iter().copied());
    roots.extend(states.iter().map(|s| memo[&coenergy_var(model, s.element)]));
    let mut mass: Vec<Option<(Id, Id)>> = vec![None; n];
    let mut unknowns: Vec<Unknown> = Vec::new();
    let coenergy: Vec<Id>;
    match eliminate(&mut pool, &eqs, &mut roots, layout.rate_base) {
        Elimination::Solved { solution, single } => {
            rates = roots[..n].to_vec();
            out_exprs = roots[n..n + ns].to_vec();
            coenergy = roots[n + ns..].to_vec();
            // A rate that is itself an unknown reads best as its solution; one alone with
            // its own coefficient prints as `m dx/dt = rhs`.
            for (i, r) in rates.iter_mut().enumerate() {
                let w = layout.rate_base + i as u32;
                if let Some(&s) = solution.get(&w) {
                    *r = s;
                }
                if let Some((v, m, rhs)) = single {
                    if v == w && pool.as_num(m) != Some(1.0) {
                        mass[i] = Some((m, rhs));
                    }
                }
            }
        }
        Elimination::Numeric { unknowns: list } => {
            // Renumber the unknowns after the states.
            let ids: HashMap<u32, Id> = list
                .iter()
                .enumerate()
                .map(|(k, u)| (u.var, pool.var((n_syms + n + k) as u32)))
                .collect();
            let mut all = roots.clone();
            all.extend(list.iter().map(|u| u.residual));
            let subst = pool.substitute(&all, |v| ids.get(&v).copied());
            rates = subst[..n].to_vec();
            out_exprs = subst[n..n + ns].to_vec();
            coenergy = subst[n + ns..roots.len()].to_vec();
            for (k, u) in list.into_iter().enumerate() {
                unknowns.push(Unknown {
                    name: u.what,
                    residual: subst[roots.len() + k],
                    elements: u.elements,
                });
            }
        }
        Elimination::Singular { elements } => {
            return Err(EquationError {
                problems: vec![singular_problem(model, &elements)],
            });
        }
    }
    // Dependent storage driven by a signal would need the signal's derivative.
    let outputs = model
        .sensor_ids()
        .map(|(k, s)| Output {
            sensor: k,
            name: s.name.clone(),
            expr: out_exprs[k.index()],
        })
        .collect();
    let mut names: Vec<String> = model
        .syms
        .iter()
        .map(|s| model.sym_name(*s, None))
        .collect();
    names.extend(states.iter().map(|s| s.name.clone()));
    names.extend(unknowns.iter().map(|u| u.name.clone()));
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
        unknowns,
        coenergy,
        mass,
        dependent,
        names,
    })
}

/// The co-energy variable of a storage element: the effort of a C, the flow of an I.
fn coenergy_var(model: &Model, e: ElementId) -> Var {
    let b = model.elements[e].bonds[0];
    if model.elements[e].kind == Kind::C {
        Var::Effort(b)
    } else {
        Var::Flow(b)
    }
}

/// Whether every row (equation) can be matched to a distinct column (unknown) it depends
/// on: augmenting paths found breadth-first (no recursion).
fn perfect_matching(deps: &[Vec<usize>], n: usize) -> bool {
    if deps.len() != n {
        return false;
    }
    let mut owner: Vec<Option<usize>> = vec![None; n];
    let mut match_row: Vec<Option<usize>> = vec![None; n];
    for start in 0..n {
        let mut visited = vec![false; n];
        let mut prev = vec![usize::MAX; n];
        let mut queue = std::collections::VecDeque::from([start]);
        let mut free: Option<usize> = None;
        'search: while let Some(r) = queue.pop_front() {
            for &c in &deps[r] {
                if visited[c] {
                    continue;
                }
                visited[c] = true;
                prev[c] = r;
                match owner[c] {
                    None => {
                        free = Some(c);
                        break 'search;
                    }
                    Some(r2) => queue.push_back(r2),
                }
            }
        }
        let Some(mut c) = free else { return false };
        // Augment along the alternating path back to `start`.
        loop {
            let r = prev[c];
            let next = match_row[r];
            owner[c] = Some(r);
            match_row[r] = Some(c);
            match next {
                None => break,
                Some(c2) => c = c2,
            }
        }
    }
    true
}

#[cfg(test)]
mod matching_tests {
    use super::perfect_matching;

    #[test]
    fn matchings_are_found_and_missing_ones_reported() {
        assert!(perfect_matching(&[vec![0, 1], vec![0]], 2));
        assert!(perfect_matching(&[vec![0], vec![0, 1], vec![1, 2]], 3));
        assert!(!perfect_matching(&[vec![0], vec![0]], 2));
        assert!(!perfect_matching(&[vec![0, 1], vec![]], 2));
    }
}

/// Most unknowns solved symbolically; larger linear systems are solved numerically
/// (symbolic elimination grows quickly and prints unreadably).
const MAX_SYMBOLIC: usize = 6;

/// Pool variable numbering during derivation.
struct Layout {
    n_syms: usize,
    n_states: usize,
    /// `rate_base + i` is the unknown `ẋ_i`.
    rate_base: u32,
}

/// One equation of an unknown, in residual form `residual = 0`.
#[derive(Clone, Debug)]
pub struct UnknownEq {
    /// The unknown's pool variable.
    pub var: u32,
    pub residual: Id,
    /// What it stands for, for printing and messages.
    pub what: String,
    /// The elements it comes from.
    pub elements: Vec<ElementId>,
}

/// What [`eliminate`] did with the unknowns.
#[derive(Debug)]
pub enum Elimination {
    /// Solved in closed form and substituted into the roots. `single` is `(w, a, b)` when
    /// one unknown was solved alone from `a w = b`.
    Solved {
        solution: HashMap<u32, Id>,
        single: Option<(u32, Id, Id)>,
    },
    /// Not affine in the unknowns (or too many): these must be solved numerically.
    Numeric { unknowns: Vec<UnknownEq> },
    /// The unknowns' equations are structurally singular.
    Singular { elements: Vec<ElementId> },
}

/// Eliminate the unknowns (pool variables `>= first`, each with one equation in `eqs`)
/// from `roots`: find those the roots need (closed over their equations), and where those
/// equations are all affine in them solve the linear system symbolically and substitute
/// it into `roots` in place. Otherwise return the needed equations for a numeric solve.
pub fn eliminate(pool: &mut Pool, eqs: &[UnknownEq], roots: &mut [Id], first: u32) -> Elimination {
    let by_var: HashMap<u32, usize> = eqs.iter().enumerate().map(|(k, e)| (e.var, k)).collect();
    let mut needed: Vec<usize> = Vec::new();
    let mut seen: HashSet<u32> = HashSet::default();
    let mut stack: Vec<u32> = Vec::new();
    for &r in roots.iter() {
        stack.extend(pool.vars(r).into_iter().filter(|&v| v >= first));
    }
    while let Some(v) = stack.pop() {
        if !seen.insert(v) {
            continue;
        }
        let Some(&k) = by_var.get(&v) else { continue };
        needed.push(k);
        stack.extend(
            pool.vars(eqs[k].residual)
                .into_iter()
                .filter(|&u| u >= first),
        );
    }
    needed.sort_unstable();
    if needed.is_empty() {
        return Elimination::Solved {
            solution: HashMap::default(),
            single: None,
        };
    }
    // Definitions first: an unknown whose equation is `w = expression of no other
    // unknown` (the rate of a state that a dependent storage's chain rule reads, such as
    // a crank angle) is substituted before the system is solved, which keeps the system
    // small and its printed form readable.
    let mut eqs: Vec<UnknownEq> = needed.iter().map(|&k| eqs[k].clone()).collect();
    let mut defined: HashMap<u32, Id> = HashMap::default();
    let zero = pool.num(0.0);
    loop {
        let vars: HashSet<u32> = eqs.iter().map(|e| e.var).collect();
        let found = eqs.iter().position(|e| {
            let d = pool.diff(e.residual, e.var);
            pool.as_num(d) == Some(1.0)
                && pool
                    .vars(e.residual)
                    .into_iter()
                    .all(|v| v == e.var || !vars.contains(&v))
        });
        let Some(k) = found else { break };
        let e = eqs.remove(k);
        let g0 = pool.substitute(&[e.residual], |v| (v == e.var).then_some(zero))[0];
        let sol = pool.neg(g0);
        defined.insert(e.var, sol);
        for q in eqs.iter_mut() {
            q.residual = pool.substitute(&[q.residual], |v| (v == e.var).then_some(sol))[0];
        }
        for d in defined.values_mut() {
            *d = pool.substitute(&[*d], |v| (v == e.var).then_some(sol))[0];
        }
    }
    if !defined.is_empty() {
        let new = pool.substitute(roots, |v| defined.get(&v).copied());
        roots.copy_from_slice(&new);
    }
    if eqs.is_empty() {
        return Elimination::Solved {
            solution: defined,
            single: None,
        };
    }
    let needed: Vec<usize> = (0..eqs.len()).collect();
    let vars: Vec<u32> = eqs.iter().map(|e| e.var).collect();
    let linear = needed.len() <= MAX_SYMBOLIC
        && needed
            .iter()
            .all(|&k| vars.iter().all(|&w| pool.is_affine_in(eqs[k].residual, w)));
    if !linear {
        // Each unknown must be determined by its own equation: a structural matching of
        // equations to the unknowns they depend on. Without one (a loop through junctions
        // alone, whose equation reads `0 = 0`), every solve would fail: refused here.
        let deps: Vec<Vec<usize>> = eqs
            .iter()
            .map(|e| {
                (0..vars.len())
                    .filter(|&j| {
                        let d = pool.diff(e.residual, vars[j]);
                        pool.as_num(d) != Some(0.0)
                    })
                    .collect()
            })
            .collect();
        if !perfect_matching(&deps, vars.len()) {
            let mut elements: Vec<ElementId> =
                eqs.iter().flat_map(|e| e.elements.clone()).collect();
            elements.sort_unstable();
            elements.dedup();
            return Elimination::Singular { elements };
        }
        return Elimination::Numeric { unknowns: eqs };
    }
    // G(w) = A w - b with A = ∂G/∂w, b = -G(0).
    let zero = pool.num(0.0);
    let mut a: Vec<Vec<Id>> = Vec::with_capacity(vars.len());
    let mut rhs: Vec<Id> = Vec::with_capacity(vars.len());
    for &k in &needed {
        let g = eqs[k].residual;
        a.push(vars.iter().map(|&w| pool.diff(g, w)).collect());
        let g0 = pool.substitute(&[g], |v| vars.contains(&v).then_some(zero))[0];
        rhs.push(pool.neg(g0));
    }
    let Some(sol) = pool.solve_linear(&a, &rhs) else {
        let mut elements: Vec<ElementId> = needed
            .iter()
            .flat_map(|&k| eqs[k].elements.clone())
            .collect();
        elements.sort_unstable();
        elements.dedup();
        return Elimination::Singular { elements };
    };
    let single = (vars.len() == 1).then(|| (vars[0], a[0][0], rhs[0]));
    let mut solution: HashMap<u32, Id> = vars.iter().copied().zip(sol).collect();
    let new = pool.substitute(roots, |v| solution.get(&v).copied());
    roots.copy_from_slice(&new);
    // The definitions may read the unknowns solved after them.
    for (w, d) in defined {
        let d = pool.substitute(&[d], |v| solution.get(&v).copied())[0];
        solution.insert(w, d);
    }
    Elimination::Solved { solution, single }
}

/// An unknown solved numerically: the compiled system finds `w` with `residual(w) = 0` by
/// Newton's method at every evaluation. Its pool variable is `n_syms + n_states + k`.
#[derive(Clone, Debug)]
pub struct Unknown {
    /// What it stands for (`r_2.f`, `dp_1/dt`).
    pub name: String,
    pub residual: Id,
    /// The elements of the loop or law it comes from (for messages).
    pub elements: Vec<ElementId>,
}

/// A readable name of a causal-graph variable: `r1.e`, `tank.f`, `d(m)/dt`.
pub fn var_name(model: &Model, v: Var) -> String {
    let bond_end = |b: usize| {
        let bond = &model.bonds[b];
        let (a, z) = (&model.elements[bond.from], &model.elements[bond.to]);
        if z.kind.is_one_port() {
            z.name.clone()
        } else if a.kind.is_one_port() {
            a.name.clone()
        } else {
            format!("{}->{}", a.name, z.name)
        }
    };
    match v {
        Var::Effort(b) => format!("{}.e", bond_end(b)),
        Var::Flow(b) => format!("{}.f", bond_end(b)),
        Var::State(e) => model.elements[e].name.clone(),
        Var::Rate(e) => format!("d({})/dt", model.elements[e].name),
        Var::Sym(k) => model.sym_name(model.syms[k as usize], None),
        Var::Measured(k) | Var::Residual(k) => model.sensors[k].name.clone(),
    }
}

/// The elements of the algebraic loop that `element` is on (or that element alone).
fn loop_elements(c: &Causality, element: Option<ElementId>) -> Vec<ElementId> {
    let Some(e) = element else { return Vec::new() };
    c.report
        .algebraic_loops
        .iter()
        .find(|l| l.elements.contains(&e))
        .map(|l| l.elements.clone())
        .unwrap_or_else(|| vec![e])
}

fn singular_problem(model: &Model, els: &[ElementId]) -> Problem {
    let names: Vec<String> = els
        .iter()
        .map(|&e| format!("`{}`", model.elements[e].name))
        .collect();
    let first = els.first().copied().unwrap_or(0);
    let mut p = el_problem(
        model,
        first,
        "bgfdi::singular-loop",
        format!(
            "the algebraic loop (or dependent storage) through {} is singular: its equations do not determine its variables",
            names.join(", ")
        ),
        "on the singular loop",
        "the loop's variables cancel out (e.g. two effort sources in parallel through ideal elements, or storage whose effective inertia is zero); check the graph and the signs of the elements on it",
    );
    for &e in els.iter().skip(1).take(8) {
        p = p.also(model.elements[e].span.clone(), "on the loop");
    }
    p
}

/// Dependent storage in an order where each comes after the dependent storage whose
/// states its input or law reads (a field with several dependent ports, storage coupled
/// through a modulus). Coupled both ways, the states would have to be solved jointly:
/// refused, with both named.
pub fn dependent_order(
    model: &Model,
    graph: &CausalGraph,
    dependent: &[ElementId],
) -> Result<Vec<ElementId>, EquationError> {
    let rel_of = |e: ElementId| {
        graph
            .relations
            .iter()
            .find(|r| r.element == Some(e) && r.rule == Rule::DerivativeLaw)
    };
    let reads: Vec<Vec<ElementId>> = dependent
        .iter()
        .map(|&e| {
            let Some(rel) = rel_of(e) else {
                return Vec::new();
            };
            let anc = graph.ancestors(&rel.inputs);
            dependent
                .iter()
                .copied()
                .filter(|&d| d != e && anc.contains(&Var::State(d)))
                .collect()
        })
        .collect();
    let mut done: Vec<ElementId> = Vec::new();
    let mut left: Vec<usize> = (0..dependent.len()).collect();
    while !left.is_empty() {
        let before = left.len();
        left.retain(|&i| {
            if reads[i].iter().all(|d| done.contains(d)) {
                done.push(dependent[i]);
                false
            } else {
                true
            }
        });
        if left.len() == before {
            let els: Vec<ElementId> = left.iter().map(|&i| dependent[i]).collect();
            let names: Vec<String> = els
                .iter()
                .map(|&e| format!("`{}`", model.elements[e].name))
                .collect();
            return Err(EquationError {
                problems: vec![el_problem(
                    model,
                    els[0],
                    "bgfdi::dependent-storage-coupled",
                    format!("dependent storage {} read each other's states (e.g. several ports of a field in derivative causality): their states would have to be solved jointly", names.join(", ")),
                    "coupled dependent storage",
                    "give the field (or the coupled storage) integral causality on all but one port: add a compliance or resistance at the ports that are driven rigidly",
                )],
            });
        }
    }
    Ok(done)
}

/// The state of a storage element in derivative causality, from its law solved for the
/// state: `q = Φ⁻¹(e)` of a C, `p = Φ⁻¹(f)` of an I.
fn dependent_state(
    model: &Model,
    pool: &mut Pool,
    rel: &bgfdi_structure::Relation,
    memo: &HashMap<Var, Id>,
) -> Result<Id, Box<Problem>> {
    let e = rel.element.expect("derivative law belongs to an element");
    let el = &model.elements[e];
    let law = el.law.as_ref().expect("validated storage has a law");
    let b = el.bonds[0];
    let gives = memo[&rel.inputs[0]];
    // The law's output in the element's power-in convention.
    let target = if el.kind == Kind::I && own_sign(model, e, b) < 0.0 {
        pool.neg(gives)
    } else {
        gives
    };
    let expr = substitute_graph_reads(model, pool, law.expr, memo);
    let other = if el.kind == Kind::C {
        PortVar::Flow
    } else {
        PortVar::Effort
    };
    let reads = |pv: PortVar, pool: &Pool| {
        model
            .sym_var(Sym::Local(pv))
            .is_some_and(|v| pool.vars(expr).contains(&v))
    };
    if reads(other, pool) {
        return Err(Box::new(el_problem(
            model,
            e,
            "bgfdi::dependent-storage-law",
            format!(
                "`{}` is dependent storage (derivative causality) and its law reads its own {}, which would then be the derivative of its own input",
                el.name,
                if other == PortVar::Flow { "flow" } else { "effort" }
            ),
            "dependent storage with a law of its rate",
            "split the law: keep the storage law a function of the state alone and put the rate-dependent part in an R element on the same junction",
        )));
    }
    let sv = model.sym_var(Sym::Local(PortVar::State));
    let solved = sv.and_then(|sv| pool.solve_for(expr, sv, target));
    solved.ok_or_else(|| {
        Box::new(el_problem(
            model,
            e,
            "bgfdi::dependent-storage-law",
            format!(
                "`{}` is dependent storage (derivative causality): its state must be computed from its {} by inverting its law, and the law has no closed-form inverse in its state",
                el.name,
                if el.kind == Kind::C { "effort" } else { "flow" }
            ),
            "law not invertible in its state",
            "write the law so that it can be solved for the state (affine, a power, sqrt, exp/log, an odd power law), or add a compliance or resistance so that the element keeps integral causality",
        ))
    })
}

/// The input of a dependent storage element: `f = ± d/dt q(…)` of a C, `e = d/dt p(…)` of
/// an I, by the chain rule over the independent states (whose rates are unknowns) and time.
fn dependent_rate(
    model: &Model,
    pool: &mut Pool,
    rel: &bgfdi_structure::Relation,
    memo: &HashMap<Var, Id>,
    layout: &Layout,
) -> Result<Id, Box<Problem>> {
    let e = rel.element.expect("derivative law belongs to an element");
    let el = &model.elements[e];
    let s = match memo.get(&Var::State(e)) {
        Some(&s) => s,
        None => dependent_state(model, pool, rel, memo)?,
    };
    let mut d = pool.num(0.0);
    for v in pool.vars(s) {
        let vi = v as usize;
        let term = if vi >= layout.n_syms && vi < layout.n_syms + layout.n_states {
            let dv = pool.diff(s, v);
            let r = pool.var(layout.rate_base + (vi - layout.n_syms) as u32);
            pool.mul(dv, r)
        } else if vi >= layout.n_syms {
            return Err(Box::new(el_problem(
                model,
                e,
                "bgfdi::dependent-storage-chain",
                format!("`{}` is dependent storage whose state follows another dependent storage element or an algebraic loop: its derivative would need a second derivative", el.name),
                "dependent on dependent storage",
                "merge the rigidly coupled storage elements into one, or add a compliance or resistance between them",
            )));
        } else {
            match model.syms[vi] {
                Sym::Time => pool.diff(s, v),
                Sym::Signal(k) => {
                    return Err(Box::new(el_problem(
                        model,
                        e,
                        "bgfdi::dependent-storage-signal",
                        format!("`{}` is dependent storage driven by the signal `{}`: its input is the signal's time derivative, which bgfdi does not form", el.name, model.signals[k].name),
                        "storage fixed by a source signal",
                        "write the source as an expression of `t` (its derivative is then exact), or add a resistance between the source and the storage",
                    )));
                }
                _ => continue,
            }
        };
        d = pool.add(d, term);
    }
    let b = el.bonds[0];
    Ok(if el.kind == Kind::C && own_sign(model, e, b) < 0.0 {
        pool.neg(d)
    } else {
        d
    })
}

/// Sign of an element's own flow relative to its bond: +1 when the half-arrow points into
/// the element (power-in convention of R, C, I laws).
fn own_sign(model: &Model, el: ElementId, bond: usize) -> f64 {
    model.bonds[bond].sign_at(el)
}

/// Expands causal relations into expressions: a memoized, iterative (explicit stack)
/// substitution of every relation's inputs, from the roots asked for down to the leaves.
///
/// With tearing on ([`Expander::tearing`]), a variable met again while its own expansion
/// is in progress (a zero-order causal loop) is *torn*: it reads as a fresh unknown `w` (a
/// pool variable numbered from the one given), and once its relation is built the loop
/// equation `w = h(w, ...)` is recorded for the caller to solve ([`Expander::take_tears`]).
/// What it found is read through its methods, and [`Expander::finish`] hands it over.
pub struct Expander<'g> {
    model: &'g Model,
    graph: &'g CausalGraph,
    defs: HashMap<Var, usize>,
    pool: Pool,
    /// Expression of every variable expanded so far.
    memo: HashMap<Var, Id>,
    /// Problems met (one per element).
    errors: Vec<Problem>,
    reported: HashSet<ElementId>,
    /// Tear algebraic loops instead of reporting them.
    tearing: bool,
    /// Next free pool variable for unknowns.
    next_unknown: u32,
    /// Torn variables: `(variable, unknown, h)` with the loop equation `unknown = h`.
    tears: Vec<(Var, u32, Id)>,
    torn: HashMap<Var, u32>,
    /// Variables met that no relation defines (they read as NaN).
    undefined: Vec<Var>,
}

/// What an [`Expander`] built: the pool with every expression, the expression of each
/// variable expanded, the problems met, and the torn loops' equations not yet taken.
pub struct Expanded {
    pub pool: Pool,
    pub memo: HashMap<Var, Id>,
    pub errors: Vec<Problem>,
    /// `(variable, unknown, h)`: the loop equation `unknown = h` of each torn variable.
    pub tears: Vec<(Var, u32, Id)>,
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
            memo: HashMap::default(),
            errors: Vec::new(),
            reported: HashSet::default(),
            tearing: false,
            next_unknown: u32::MAX,
            tears: Vec::new(),
            torn: HashMap::default(),
            undefined: Vec::new(),
        }
    }

    /// Tear zero-order causal loops instead of reporting them, numbering the unknowns
    /// from pool variable `first_unknown`.
    pub fn tearing(mut self, first_unknown: u32) -> Expander<'g> {
        self.tearing = true;
        self.next_unknown = first_unknown;
        self
    }

    /// The pool the expressions are built in.
    pub fn pool(&self) -> &Pool {
        &self.pool
    }

    /// The pool, to build more expressions in it.
    pub fn pool_mut(&mut self) -> &mut Pool {
        &mut self.pool
    }

    /// The problems met so far (one per element).
    pub fn errors(&self) -> &[Problem] {
        &self.errors
    }

    /// Report one more problem with what was expanded.
    pub fn push_error(&mut self, p: Problem) {
        self.errors.push(p);
    }

    /// The variables met that no relation defines (they read as NaN), in the order met.
    pub fn undefined(&self) -> &[Var] {
        &self.undefined
    }

    /// The loop equations of the variables torn so far, taken (later tears start a new
    /// list).
    pub fn take_tears(&mut self) -> Vec<(Var, u32, Id)> {
        std::mem::take(&mut self.tears)
    }

    /// Hand over what was built.
    pub fn finish(self) -> Expanded {
        Expanded {
            pool: self.pool,
            memo: self.memo,
            errors: self.errors,
            tears: self.tears,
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
        let mut in_progress: HashSet<Var> = HashSet::default();
        while let Some((v, expanded)) = stack.pop() {
            if expanded {
                let ri = self.defs[&v];
                let rel = &self.graph.relations[ri];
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
                match self.torn.get(&v) {
                    Some(&w) => self.tears.push((v, w, id)),
                    None => {
                        self.memo.insert(v, id);
                    }
                }
                continue;
            }
            if self.memo.contains_key(&v) {
                continue;
            }
            if let Some(id) = leaf(v, &mut self.pool) {
                self.memo.insert(v, id);
                continue;
            }
            let Some(&ri) = self.defs.get(&v) else {
                // Undefined variable: an inconsistent graph (already reported by the
                // causality report), or a law reading the state of storage in derivative
                // causality that nothing defines: recorded for the caller to report.
                self.undefined.push(v);
                let z = self.pool.num(f64::NAN);
                self.memo.insert(v, z);
                continue;
            };
            let rel = &self.graph.relations[ri];
            if !in_progress.insert(v) {
                if self.tearing && rel.algebraic {
                    let w = self.next_unknown;
                    self.next_unknown += 1;
                    self.torn.insert(v, w);
                    let id = self.pool.var(w);
                    self.memo.insert(v, id);
                    continue;
                }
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
    relation_expr_with(model, pool, rel, memo, None)
}

/// Unknowns introduced for laws used in the causality they are not written in and that
/// have no closed-form inverse: `(unknown, residual, element)` with `residual = 0`.
#[derive(Debug)]
pub struct ImplicitLaws {
    pub next: u32,
    pub laws: Vec<(u32, Id, ElementId)>,
    /// The first pool variable that is an unknown (torn loop variables and these laws'
    /// inputs): an inverse whose input reads one is inside a loop.
    pub unknown_min: u32,
}

impl ImplicitLaws {
    fn alloc(&mut self) -> u32 {
        let w = self.next;
        self.next += 1;
        w
    }
}

/// [`relation_expr`], with laws that cannot be inverted in closed form turned into
/// unknowns of `implicit` (solved numerically later) instead of errors.
pub fn relation_expr_with(
    model: &Model,
    pool: &mut Pool,
    rel: &bgfdi_structure::Relation,
    memo: &HashMap<Var, Id>,
    implicit: Option<&mut ImplicitLaws>,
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
            let m = substitute_graph_reads(model, pool, m, memo);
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
            let expr = substitute_graph_reads(model, pool, law.expr, memo);
            if rel.rule == Rule::Law {
                let val = subst_locals(model, pool, expr, e_known, f_in, state);
                // Output of the law is in element convention; flows go back to the bond's.
                return Ok(if law.output == PortVar::Flow && !el.kind.is_source() {
                    sign(pool, val)
                } else {
                    val
                });
            }
            // Inverse: solve `out = g(in)` for `in`: affine laws and the closed forms of
            // `Pool::solve_for` symbolically, others numerically (an implicit unknown).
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
            if !pool.vars(expr).contains(&uv) {
                return Err(Box::new(el_problem(
                    model,
                    e,
                    "bgfdi::non-invertible",
                    format!("the law of `{}` does not depend on its {}, so the assigned causality cannot use it", el.name, if unknown == PortVar::Flow { "flow" } else { "effort" }),
                    "law cannot be inverted",
                    "the graph gives this element its output as an input here: a law that ignores it cannot be solved for it; check the law or the graph",
                )));
            }
            let zero = pool.num(0.0);
            let y = known.unwrap_or(zero);
            // Affine laws first (`(y - g(0)) / g'`), then the closed forms: the one
            // inversion rule of `Pool::solve_for`, shared with the DBG.
            let solved = if let Some(s) = {
                // Inside a torn loop (its input reads an unknown) a law whose inverse
                // saturates or has a bounded domain (atanh, log, the square of sqrt) is
                // solved numerically: Newton iterates stay defined and well conditioned.
                let in_loop = implicit
                    .as_ref()
                    .is_some_and(|imp| pool.vars(y).into_iter().any(|v| v >= imp.unknown_min));
                pool.solve_for_with(expr, uv, y, !in_loop)
            } {
                s
            } else if let Some(imp) = implicit {
                // No closed-form inverse: the input becomes an unknown `w` with the
                // residual `g(w) - y = 0`, solved numerically where the equations are
                // evaluated.
                let w = imp.alloc();
                let wv = pool.var(w);
                let g = pool.substitute(&[expr], |v| if v == uv { Some(wv) } else { None })[0];
                let res = pool.sub(g, y);
                let res = subst_locals(model, pool, res, e_known, f_in, state);
                imp.laws.push((w, res, e));
                wv
            } else {
                return Err(Box::new(el_problem(
                    model,
                    e,
                    "bgfdi::non-invertible",
                    format!("the law of `{}` must be inverted for its causality, and it has no closed-form inverse (it is not affine, sqrt, a power, exp/log or an odd power law in its input)", el.name),
                    "law used in the other causality",
                    "here the law is used the other way round from how it is written, and this stage cannot solve it numerically; write it solved for the other variable if you can",
                )));
            };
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
        // The state of derivative-causality storage: the law solved for it.
        Rule::StateOfLaw => dependent_state(model, pool, rel, memo),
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

/// Substitute what a law or modulus reads from outside its element: sensors (feedback) and
/// the graph's own variables (states by name, `effort(X)`, `flow(X)`), by their expressions.
/// Replace a law's reads of sensors and of the graph's own variables (states, efforts,
/// flows) by their expressions in `memo`.
pub fn substitute_graph_reads(
    model: &Model,
    pool: &mut Pool,
    expr: Id,
    memo: &HashMap<Var, Id>,
) -> Id {
    pool.substitute(&[expr], |v| match model.syms.get(v as usize) {
        Some(Sym::Sensor(k)) => memo.get(&Var::Measured(*k)).copied(),
        Some(Sym::State(el)) => memo.get(&Var::State(*el)).copied(),
        Some(Sym::Effort(b)) => memo.get(&Var::Effort(*b)).copied(),
        Some(Sym::Flow(b)) => memo.get(&Var::Flow(*b)).copied(),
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

    /// `d<state>/dt = ...` for state `i` (self-contained: with a `where` clause when it
    /// shares large subexpressions, see [`bgfdi_expr::Pool::display`]).
    pub fn state_equation_text(&self, i: usize) -> String {
        let mut roots = vec![self.rates[i]];
        if let Some((m, rhs)) = self.mass.get(i).copied().flatten() {
            roots = vec![m, rhs];
        }
        let shared = self.pool.share(&roots, &|v| self.names[v as usize].clone());
        let mut s = self.state_equation_with(i, &shared);
        self.push_where(&mut s, &shared);
        s
    }

    fn state_equation_with(&self, i: usize, shared: &bgfdi_expr::Shared) -> String {
        let n = &self.states[i].name;
        let lhs = if n.contains('.') {
            format!("d({n})/dt")
        } else {
            format!("d{n}/dt")
        };
        match self.mass.get(i).copied().flatten() {
            Some((m, rhs)) => format!(
                "({}) * {lhs} = {}",
                self.display_with(m, shared),
                self.display_with(rhs, shared)
            ),
            None => format!("{lhs} = {}", self.display_with(self.rates[i], shared)),
        }
    }

    /// `<sensor> = ...` for output `k` (self-contained, as [`Equations::state_equation_text`]).
    pub fn output_equation_text(&self, k: usize) -> String {
        format!(
            "{} = {}",
            self.outputs[k].name,
            self.display(self.outputs[k].expr)
        )
    }

    fn display_with(&self, id: Id, shared: &bgfdi_expr::Shared) -> String {
        self.pool
            .display_shared(id, &|v| self.names[v as usize].clone(), shared)
    }

    fn push_where(&self, s: &mut String, shared: &bgfdi_expr::Shared) {
        if shared.is_empty() {
            return;
        }
        s.push_str(" where ");
        let defs = shared.definitions(&self.pool, &|v| self.names[v as usize].clone());
        for (k, (n, d)) in defs.into_iter().enumerate() {
            if k > 0 {
                s.push_str("; ");
            }
            s.push_str(&format!("{n} = {d}"));
        }
    }

    /// The whole system as text: lets, shared subexpressions, state equations, unknowns,
    /// outputs, initial values. Subexpressions that the equations share and that are large
    /// are printed once, under a name (`_s1 = ...`), and used by name, so that the text
    /// stays linear in the size of the equations' DAG (see [`bgfdi_expr::Pool::share`]).
    pub fn to_text(&self) -> String {
        let mut s = String::new();
        if !self.lets.is_empty() {
            s.push_str("where\n");
            for (n, e) in &self.lets {
                s.push_str(&format!("  {n} = {}\n", self.display(*e)));
            }
            s.push('\n');
        }
        let mut roots: Vec<Id> = Vec::new();
        for i in 0..self.states.len() {
            match self.mass.get(i).copied().flatten() {
                Some((m, rhs)) => roots.extend([m, rhs]),
                None => roots.push(self.rates[i]),
            }
        }
        roots.extend(self.unknowns.iter().map(|u| u.residual));
        roots.extend(self.outputs.iter().map(|o| o.expr));
        let shared = self.pool.share(&roots, &|v| self.names[v as usize].clone());
        if !shared.is_empty() {
            s.push_str(&format!(
                "shared subexpressions ({}), each printed once\n",
                shared.len()
            ));
            for (n, d) in shared.definitions(&self.pool, &|v| self.names[v as usize].clone()) {
                s.push_str(&format!("  {n} = {d}\n"));
            }
            s.push('\n');
        }
        s.push_str(&format!("state equations ({})\n", self.states.len()));
        for i in 0..self.states.len() {
            s.push_str(&format!("  {}\n", self.state_equation_with(i, &shared)));
        }
        if !self.unknowns.is_empty() {
            s.push_str(&format!(
                "\nalgebraic unknowns ({}), solved by Newton's method at every evaluation\n",
                self.unknowns.len()
            ));
            for u in &self.unknowns {
                s.push_str(&format!(
                    "  0 = {}    ({})\n",
                    self.display_with(u.residual, &shared),
                    u.name
                ));
            }
        }
        if !self.outputs.is_empty() {
            s.push_str(&format!("\noutputs ({})\n", self.outputs.len()));
            for o in &self.outputs {
                s.push_str(&format!(
                    "  {} = {}\n",
                    o.name,
                    self.display_with(o.expr, &shared)
                ));
            }
        }
        // Initial values written as expressions (plain numbers are not repeated here).
        let inits: Vec<String> = self
            .states
            .iter()
            .filter_map(|st| {
                let e = st.initial_expr?;
                self.pool.as_num(e).is_none().then(|| {
                    format!(
                        "  {}(0) = {} = {}\n",
                        st.name,
                        self.display(e),
                        bgfdi_expr::fmt_num(st.initial)
                    )
                })
            })
            .collect();
        if !inits.is_empty() {
            s.push_str(&format!("\ninitial values ({})\n", inits.len()));
            s.extend(inits);
        }
        s
    }
}
