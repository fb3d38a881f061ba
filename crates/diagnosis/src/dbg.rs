//! The Diagnostic Bond Graph: derived from the behavioural model by inverting every sensor
//! into a source of its measured variable and putting storage elements in preferred
//! derivative causality; one virtual residual sink per sensor evaluates the junction law
//! the inverted sensor over-determines — an analytical redundancy relation (ARR),
//! obtained here numerically-ready as an expression, never typed by hand.
//!
//! A sensor whose variable the causality already imposes — a flow meter on a flow source,
//! a voltmeter across a voltage source, or a sensor whose variable other inverted sensors
//! fix through the graph — is not inverted (that would be a causal conflict): it stays a
//! detector, and its residual is the measured value minus the value the DBG computes. The
//! derivation says so with a warning ([`DiagnosticBondGraph::warnings`]).

use bgfdi_equations::{
    eliminate, relation_expr_with, substitute_graph_reads, var_name, Elimination, Expander,
    ImplicitBlock, ImplicitLaws, Unknown, UnknownEq,
};
use bgfdi_expr::FastHashMap as HashMap;
use bgfdi_expr::{Id, Pool, Tape};
use bgfdi_model::{ElementId, Kind, Model, PortVar, Problem, Sensor, SensorId, Sym};
use bgfdi_structure::{
    assign_causality_with, assign_causality_without, CausalGraph, Causality, CausalityOptions,
    Preference, Relation, Rule, StorageCausality, Var,
};
use std::collections::{BTreeMap, BTreeSet};

mod extended;
pub use extended::Extension;

/// A storage element that stays in integral causality in the DBG (e.g. a compliance
/// between two measured velocities): its state is integrated from measured signals.
#[derive(Clone, Debug)]
pub struct IntegralState {
    pub element: ElementId,
    pub name: String,
    /// `d state / dt`, an expression of the DBG pool.
    pub rate: Id,
}

/// The analytical redundancy relation a residual sink evaluates.
#[derive(Clone, Debug)]
pub struct Residual {
    pub sensor: SensorId,
    /// `r_<sensor>`.
    pub name: String,
    /// The sensor's junction.
    pub junction: ElementId,
    /// The virtual detector, as the paper names them: `Df*` reads the flow balance of a
    /// 0-junction with an inverted `De`, `De*` the effort balance of a 1-junction with an
    /// inverted `Df`. A sensor compared directly gives an effort (`De*`, on a 0-junction) or
    /// flow (`Df*`, on a 1-junction) difference.
    pub sink: &'static str,
    /// The sensor is compared directly (`measured − computed`) rather than inverted: the
    /// causality already imposes its variable (see [`Causality::direct`]).
    pub direct: bool,
    pub expr: Id,
    /// The relation uses an integrated state: it is evaluated with its own
    /// observer-corrected copy of the integrated states (see `ResidualGenerator`).
    pub uses_integral: bool,
    /// How the relation was derived: the sink of one sensor's junction (the DBG's own),
    /// or one of the extended set ([`DiagnosticBondGraph::extended`]).
    pub origin: Origin,
    /// For an extended residual, the model symbols and measured values its relation reads
    /// through the causal graph it came from (what the Fault Signature Matrix's reachability
    /// gives for it); `None` for a sink of this DBG, whose reachability is read in
    /// [`DiagnosticBondGraph::graph`].
    pub sources: Option<Vec<Var>>,
}

/// How a residual's relation was derived.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Origin {
    /// The sensors whose junction laws it combines: one for a residual sink; several when
    /// the junction variables they share were eliminated between them (`cut`).
    pub parts: Vec<SensorId>,
    /// The junction variables eliminated (as named by `var_name`), one fewer than `parts`.
    pub cut: Vec<String>,
    /// Sensors left out of the inversion: the DBG it comes from computes their variable
    /// from the others (an alternative sensor inversion).
    pub unused: Vec<SensorId>,
}

/// The Diagnostic Bond Graph of a model, with its residual relations.
///
/// Variables of [`DiagnosticBondGraph::pool`]: `v < n_syms` are the model's symbols
/// (parameters, lets, signals, time, pi); then, for `k` over sensors, the measured value
/// `y_k`, its derivative `dy_k`; then the integrated states `q_i`; then, for `j` over
/// signals, the signal derivatives `du_j`.
#[derive(Clone, Debug)]
pub struct DiagnosticBondGraph {
    pub causality: Causality,
    /// What the derivation did that the user should know: sensors compared directly,
    /// storage kept integral.
    pub warnings: Vec<Problem>,
    /// Storage kept in integral causality although derivative causality is preferred, and
    /// why.
    pub kept_integral: BTreeMap<ElementId, KeptWhy>,
    pub pool: Pool,
    pub n_syms: usize,
    pub n_sensors: usize,
    pub integral: Vec<IntegralState>,
    pub residuals: Vec<Residual>,
    /// Unknowns solved numerically with every sample (nonlinear algebraic loops and laws
    /// used in the other causality with no closed-form inverse); pool variables
    /// `Layout::du(0) + n_signals + k`, the last inputs of the compiled tapes.
    pub unknowns: Vec<Unknown>,
    names: Vec<String>,
}

/// Why the DBG cannot give numerical residuals.
#[derive(Clone, Debug)]
pub struct DbgError {
    pub problems: Vec<Problem>,
}

impl std::fmt::Display for DbgError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let m: Vec<&str> = self.problems.iter().map(|p| p.message.as_str()).collect();
        write!(f, "cannot derive the residuals: {}", m.join("; "))
    }
}

impl std::error::Error for DbgError {}

/// Reported with `miette`, the error renders each problem located in the model's file
/// ([`DiagnosticBondGraph::derive`] attaches the model's source).
impl miette::Diagnostic for DbgError {
    fn code<'a>(&'a self) -> Option<Box<dyn std::fmt::Display + 'a>> {
        Some(Box::new("bgfdi::dbg"))
    }
    fn related<'a>(&'a self) -> Option<Box<dyn Iterator<Item = &'a dyn miette::Diagnostic> + 'a>> {
        bgfdi_model::related_problems(&self.problems)
    }
}

/// Index helpers for the DBG pool's variables.
#[derive(Clone, Copy, Debug)]
pub struct Layout {
    pub n_syms: usize,
    pub n_sensors: usize,
    pub n_integral: usize,
}

impl Layout {
    pub fn y(&self, k: usize) -> u32 {
        (self.n_syms + k) as u32
    }
    pub fn dy(&self, k: usize) -> u32 {
        (self.n_syms + self.n_sensors + k) as u32
    }
    pub fn q(&self, i: usize) -> u32 {
        (self.n_syms + 2 * self.n_sensors + i) as u32
    }
    pub fn du(&self, j: usize) -> u32 {
        (self.n_syms + 2 * self.n_sensors + self.n_integral + j) as u32
    }
}

/// Why a storage element was kept in integral causality in the DBG.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum KeptWhy {
    /// Derivative causality would put it on a differential loop.
    Loop,
    /// Its derivative law cannot be formed (law not affine in the state, or it would need
    /// a second derivative of a measured signal).
    NoDerivativeLaw,
}

/// The outcome of one attempt at the DBG.
enum Attempt {
    Done(Box<DiagnosticBondGraph>),
    Refused(DbgError),
    /// Derivative laws that cannot be formed: keep these integral and try again.
    KeepIntegral(Vec<ElementId>),
}

impl DiagnosticBondGraph {
    /// The DBG's causal graph (its causality's, built once by the assignment).
    pub fn graph(&self) -> &CausalGraph {
        self.causality.graph()
    }

    /// Derive the DBG of `model`.
    ///
    /// Storage elements prefer derivative causality; one whose derivative law cannot be
    /// formed (a law not affine in its state, or one that would need a second derivative
    /// of a measured signal) or that would sit on a differential loop is kept integral, and
    /// the derivation starts again, until it succeeds or nothing is left to keep.
    pub fn derive(model: &Model) -> Result<DiagnosticBondGraph, DbgError> {
        Self::derive_without(model, &BTreeSet::new())
    }

    /// The DBG of `model` with the sensors in `unused` left out of the inversion (see
    /// [`bgfdi_structure::assign_causality_without`]): no residual for them, their
    /// variables computed from the other sensors.
    pub fn derive_without(
        model: &Model,
        unused: &BTreeSet<SensorId>,
    ) -> Result<DiagnosticBondGraph, DbgError> {
        let mut kept: BTreeMap<ElementId, KeptWhy> = BTreeMap::new();
        loop {
            match Self::attempt(model, &mut kept, unused) {
                Attempt::Done(d) => return Ok(*d),
                Attempt::Refused(e) => {
                    return Err(DbgError {
                        problems: model.locate(e.problems),
                    })
                }
                Attempt::KeepIntegral(list) => {
                    for e in list {
                        kept.entry(e).or_insert(KeptWhy::NoDerivativeLaw);
                    }
                }
            }
        }
    }

    /// The causality of the DBG of `model`, for drawing: the derived one, or — when the DBG
    /// is refused — the first assignment (sensors inverted, derivative preference), whose
    /// report shows what went wrong.
    pub fn causality_of(model: &Model) -> Causality {
        match Self::derive(model) {
            Ok(d) => d.causality,
            Err(_) => assign_causality_with(
                model,
                &CausalityOptions {
                    preference: Preference::Derivative,
                    invert_sensors: true,
                },
                &BTreeSet::new(),
            ),
        }
    }

    /// One attempt at the DBG, with the storage in `kept` kept integral; storage found on a
    /// differential loop is added to `kept`. The steps: assign the causality, refuse it
    /// when it gives no residual, expand the rates of the integrated states and the
    /// residuals, resolve the rates the derivative laws read, eliminate the unknowns of
    /// torn loops and implicit laws, then gather the DBG and what to warn about.
    fn attempt(
        model: &Model,
        kept: &mut BTreeMap<ElementId, KeptWhy>,
        unused: &BTreeSet<SensorId>,
    ) -> Attempt {
        let (causality, kept_integral) = assign_without_loops(model, kept, unused);
        let graph = causality.graph();
        let problems = causal_problems(model, &causality);
        if !problems.is_empty() {
            return Attempt::Refused(DbgError { problems });
        }
        let slots = Slots::new(model, &causality);
        let mut exp = expand(model, graph, &slots, kept, unused);
        if !exp.no_law.is_empty() {
            return Attempt::KeepIntegral(exp.no_law);
        }
        if !exp.ex.errors().is_empty() {
            return Attempt::Refused(DbgError {
                problems: exp.ex.errors().to_vec(),
            });
        }
        if let Err(e) = exp.resolve_rates(model, &slots) {
            return Attempt::Refused(e);
        }
        let eqs = exp.unknown_eqs(model, graph, &causality, &slots);
        let unknowns = match exp.solve_unknowns(model, &eqs, &slots) {
            Ok(unknowns) => unknowns,
            Err(e) => return Attempt::Refused(e),
        };
        let integral = integral_states(model, &slots.integral, &exp.rates);
        let kept_integral: BTreeMap<ElementId, KeptWhy> = kept_integral
            .iter()
            .map(|&e| (e, kept.get(&e).copied().unwrap_or(KeptWhy::Loop)))
            .collect();
        let mut warnings = kept_integral_warnings(model, &kept_integral);
        warnings.extend(direct_sensor_warnings(model, &causality));
        let pool = exp.ex.finish().pool;
        let residuals = residual_relations(model, &causality, &pool, &slots.layout, exp.residuals);
        let names = pool_names(model, &integral, &unknowns);
        Attempt::Done(Box::new(DiagnosticBondGraph {
            causality,
            warnings,
            kept_integral,
            pool,
            n_syms: slots.layout.n_syms,
            n_sensors: slots.layout.n_sensors,
            integral,
            residuals,
            unknowns,
            names,
        }))
    }

    /// The variable layout of [`DiagnosticBondGraph::pool`].
    pub fn layout(&self) -> Layout {
        Layout {
            n_syms: self.n_syms,
            n_sensors: self.n_sensors,
            n_integral: self.integral.len(),
        }
    }

    /// Print an expression of the DBG pool.
    pub fn display(&self, id: Id) -> String {
        self.pool.display(id, &|v| self.names[v as usize].clone())
    }

    /// The rate of integrated state `i` as text: `d(mpt.x_cr)/dt = ...`.
    pub fn rate_text(&self, i: usize) -> String {
        let q = &self.integral[i];
        format!("d({})/dt = {}", q.name, self.display(q.rate))
    }

    /// The ARR of residual `k` as text: `r_i_m = ...`.
    pub fn arr_text(&self, k: usize) -> String {
        format!(
            "{} = {}",
            self.residuals[k].name,
            self.display(self.residuals[k].expr)
        )
    }

    /// Storage elements forced to stay integral (reported: their states integrate measured
    /// signals).
    pub fn forced_integral(&self) -> Vec<ElementId> {
        self.integral.iter().map(|q| q.element).collect()
    }

    /// Compile the residuals and integrated-state rates into tapes. Input layout:
    /// `[t, y (ns), dy (ns), q (nq), θ (np), u (nsig), du (nsig)]`.
    pub fn compile(&self, model: &Model) -> CompiledDbg {
        let lay = self.layout();
        let ns = self.n_sensors;
        let nq = self.integral.len();
        let np = model.params.len();
        let nsig = model.signals.len();
        let base_theta = 1 + 2 * ns + nq;
        let base_u = base_theta + np;
        let base_du = base_u + nsig;
        let mut target = Pool::new();
        // Past the symbols: y, dy and q in that order right after t; the signal
        // derivatives at the end.
        let other = |t: &mut Pool, r: usize| -> Id {
            if r < 2 * ns + nq {
                t.var((1 + r) as u32)
            } else {
                t.var((base_du + (r - 2 * ns - nq)) as u32)
            }
        };
        debug_assert_eq!(model.syms.len(), lay.n_syms);
        let mut inputs = bgfdi_equations::TapeInputs::new(
            &model.syms,
            0,
            base_theta as u32,
            base_u as u32,
            &other,
        );
        let lets: Vec<Id> = model.lets.iter().map(|l| l.expr).collect();
        inputs.export_lets(&model.pool, &lets, &mut target);
        let res: Vec<Id> = self.residuals.iter().map(|r| r.expr).collect();
        let rates: Vec<Id> = self.integral.iter().map(|q| q.rate).collect();
        let res_t = inputs.export(&self.pool, &res, &mut target);
        let rate_t = inputs.export(&self.pool, &rates, &mut target);
        let m = self.unknowns.len();
        let block = (m > 0).then(|| {
            let g: Vec<Id> = self.unknowns.iter().map(|u| u.residual).collect();
            let g_t = inputs.export(&self.pool, &g, &mut target);
            let w0 = (base_du + nsig) as u32;
            ImplicitBlock::new(
                &mut target,
                &g_t,
                w0,
                self.unknowns.iter().map(|u| u.name.clone()).collect(),
            )
        });
        // Exact Jacobians in the integrated states for the implicit trapezoid (∂rate/∂q,
        // row-major, then ∂r/∂q per residual), unless numeric unknowns stand between the
        // states and the tapes (their dependence on q is then taken by difference quotients).
        let jac = (m == 0 && nq > 0).then(|| {
            let q_vars: Vec<u32> = (0..nq).map(|j| (1 + 2 * ns + j) as u32).collect();
            derivative_tape(&mut target, &rate_t, &res_t, &q_vars)
        });
        // Sensitivities to the parameters and to a constant bias of each measured signal:
        // `[∂rate_i/∂c_j (nq × nc), ∂r_k/∂c_j (nr × nc)]`, row-major, columns `c` the
        // parameters then the sensors (a bias moves the filtered `y`, not its derivative),
        // for the adaptive thresholds, graded isolation and the numerical detectability
        // (the path through the integrated states is propagated by the generator).
        let sens = (m == 0).then(|| {
            let cols: Vec<u32> = (0..np)
                .map(|j| (base_theta + j) as u32)
                .chain((0..ns).map(|k| (1 + k) as u32))
                .collect();
            derivative_tape(&mut target, &rate_t, &res_t, &cols)
        });
        CompiledDbg {
            residuals: Tape::compile(&target, &res_t),
            rates: Tape::compile(&target, &rate_t),
            jac,
            sens,
            block,
            n_sensors: ns,
            n_residuals: res_t.len(),
            n_integral: nq,
            n_params: np,
            n_signals: nsig,
            integrates: self.residuals.iter().map(|r| r.uses_integral).collect(),
        }
    }
}

/// One tape of the derivatives of `rates` then `residuals` with respect to the input
/// variables `vars`: `[∂rate_i/∂v_j (row-major), ∂r_k/∂v_j (row-major)]`.
fn derivative_tape(pool: &mut Pool, rates: &[Id], residuals: &[Id], vars: &[u32]) -> Tape {
    let by_var: Vec<(Vec<Id>, Vec<Id>)> = vars
        .iter()
        .map(|&v| (pool.diff_many(rates, v), pool.diff_many(residuals, v)))
        .collect();
    let mut roots: Vec<Id> = Vec::with_capacity(vars.len() * (rates.len() + residuals.len()));
    for i in 0..rates.len() {
        roots.extend(by_var.iter().map(|d| d.0[i]));
    }
    for k in 0..residuals.len() {
        roots.extend(by_var.iter().map(|d| d.1[k]));
    }
    Tape::compile(pool, &roots)
}

/// Tapes of the residuals and of the integrated states' rates.
#[derive(Clone, Debug)]
pub struct CompiledDbg {
    pub residuals: Tape,
    pub rates: Tape,
    /// `[∂rate_i/∂q_j (row-major), ∂r_k/∂q_j (row-major)]`, when no numeric unknown sits
    /// between the integrated states and the tapes.
    pub jac: Option<Tape>,
    /// `[∂rate_i/∂θ_j (row-major, nq × np), ∂r_k/∂θ_j (nr × np)]`, when no numeric unknown
    /// sits between the parameters and the tapes.
    pub sens: Option<Tape>,
    /// Unknowns solved before the tapes are evaluated (the last inputs), if any.
    pub block: Option<ImplicitBlock>,
    pub n_sensors: usize,
    /// The residuals: one per sensor, more in the extended set.
    pub n_residuals: usize,
    pub n_integral: usize,
    pub n_params: usize,
    pub n_signals: usize,
    /// Residuals whose relation reads an integrated state.
    pub integrates: Vec<bool>,
}

impl CompiledDbg {
    /// Columns of the sensitivity tape: the parameters, then a bias of each sensor.
    pub fn n_sens_cols(&self) -> usize {
        self.n_params + self.n_sensors
    }

    /// Length of the tapes' input vector.
    pub fn n_inputs(&self) -> usize {
        1 + 2 * self.n_sensors
            + self.n_integral
            + self.n_params
            + 2 * self.n_signals
            + self.block.as_ref().map_or(0, |b| b.len())
    }
}

/// The causality of the DBG and its causal graph: sensors inverted, storage in preferred
/// derivative causality but kept integral where `kept` says so or where derivative
/// causality would put it on a differential loop (its derivative law would need its own
/// derivative); the latter is added to `kept` as [`KeptWhy::Loop`]. Also gives the kept
/// storage that the final causality leaves in integral causality.
fn assign_without_loops(
    model: &Model,
    kept: &mut BTreeMap<ElementId, KeptWhy>,
    unused: &BTreeSet<SensorId>,
) -> (Causality, BTreeSet<ElementId>) {
    let options = CausalityOptions {
        preference: Preference::Derivative,
        invert_sensors: true,
    };
    // Assign again with the storage of each differential loop kept integral, one element
    // per loop at a time, until no loop is left or none can move. The first passes keep
    // one element per loop (the fewest integrated states); later passes keep every
    // derivative-law element of each remaining loop, so that a long unmeasured chain — one
    // loop that loses one element per pass — does not cost a pass per element.
    let mut kept_integral: BTreeSet<ElementId> = kept.keys().copied().collect();
    let mut pass = 0;
    let causality = loop {
        let causality = assign_causality_without(model, &options, &kept_integral, unused);
        let mut moved = false;
        for storage in causality.graph().differential_loops() {
            let fresh = storage
                .iter()
                .copied()
                .filter(|e| !kept_integral.contains(e));
            let take: Vec<ElementId> = if pass < 3 {
                fresh.take(1).collect()
            } else {
                fresh.collect()
            };
            for e in take {
                kept_integral.insert(e);
                kept.entry(e).or_insert(KeptWhy::Loop);
                moved = true;
            }
        }
        pass += 1;
        if !moved {
            break causality;
        }
    };
    kept_integral.retain(|e| causality.storage.get(e) == Some(&StorageCausality::Integral));
    (causality, kept_integral)
}

/// Why the DBG's causality gives no residuals: a model without sensors, or causal
/// conflicts with the inverted sensors (one problem per conflict, in the report's order).
/// Empty when the derivation can go on.
fn causal_problems(model: &Model, causality: &Causality) -> Vec<Problem> {
    let mut problems = Vec::new();
    if model.sensors.is_empty() {
        problems.push(
            Problem::error(
                "bgfdi::no-sensors",
                0..0,
                "the model has no sensors, so there is no residual",
            )
            .label("no De or Df")
            .help("add sensors: `Df v on some_1_junction`, `De p on some_0_junction`"),
        );
    }
    for k in &causality.report.conflicts {
        problems.push(
            Problem::error(
                "bgfdi::dbg-conflict",
                model.elements[k.element].span.clone(),
                format!("causal conflict in the Diagnostic Bond Graph at `{}`: {}", model.elements[k.element].name, k.message),
            )
            .label("conflict with the inverted sensors")
            .help("the sensors over-determine this part of the graph in a way the DBG cannot read as one residual per sensor: move or remove one of the sensors here"),
        );
    }
    problems
}

/// Where one attempt's pool variables sit: the [`Layout`] (symbols, measured values and
/// their derivatives, integrated states, signal derivatives), then the placeholders `dq_i`
/// of the integrated states' rates, then the unknowns of torn loops and implicit laws.
struct Slots {
    /// The storage in integral causality, in the order of their states `q_i`.
    integral: Vec<ElementId>,
    /// The index `i` of each integrated state `q_i`.
    q_index: HashMap<ElementId, usize>,
    layout: Layout,
    /// The placeholder `dq_0`. The chain rule of a derivative law needs the rates of the
    /// integrated states its input reads; they are written as placeholder variables `dq_i`
    /// (after every variable of the layout) and replaced by the rates once all are known,
    /// so that the order in which rates are expanded cannot matter.
    dq_base: u32,
    /// The first unknown (torn loop variables, then the inputs of implicit laws).
    tear_base: u32,
}

impl Slots {
    /// The slots of the DBG of `model` with `causality`.
    fn new(model: &Model, causality: &Causality) -> Slots {
        let integral: Vec<ElementId> = causality
            .storage
            .iter()
            .filter(|(_, c)| **c == StorageCausality::Integral)
            .map(|(e, _)| *e)
            .collect();
        let layout = Layout {
            n_syms: model.syms.len(),
            n_sensors: model.sensors.len(),
            n_integral: integral.len(),
        };
        let q_index: HashMap<ElementId, usize> =
            integral.iter().enumerate().map(|(i, e)| (*e, i)).collect();
        let dq_base = (layout.du(0) as usize + model.signals.len()) as u32;
        let tear_base = dq_base + integral.len() as u32;
        Slots {
            integral,
            q_index,
            layout,
            dq_base,
            tear_base,
        }
    }

    /// The expression of a variable no relation defines: a measured value `y_k`, an
    /// integrated state `q_i` or a symbol; `None` for any other.
    fn leaf(&self, v: Var, pool: &mut Pool) -> Option<Id> {
        match v {
            Var::Measured(k) => Some(pool.var(self.layout.y(k.index()))),
            Var::State(el) => self.q_index.get(&el).map(|&i| pool.var(self.layout.q(i))),
            Var::Sym(s) => Some(pool.var(s)),
            _ => None,
        }
    }

    /// Whether pool variable `v` is a placeholder `dq_i`.
    fn is_dq(&self, v: u32) -> bool {
        v >= self.dq_base && v < self.dq_base + self.integral.len() as u32
    }

    /// `roots` with every placeholder `dq_i` replaced by `rates[i]`.
    fn put_rates(&self, pool: &mut Pool, roots: &[Id], rates: &[Id]) -> Vec<Id> {
        pool.substitute(roots, |v| {
            self.is_dq(v).then(|| rates[(v - self.dq_base) as usize])
        })
    }
}

/// What [`expand`] gives: the expander (its pool, problems, torn loops and undefined
/// variables), the implicit laws met, the rates of the integrated states and the residual
/// of every sensor (both still reading the placeholders `dq_i`), and the storage to keep
/// integral in a new attempt.
struct Expansion<'g> {
    ex: Expander<'g>,
    implicit: ImplicitLaws,
    rates: Vec<Id>,
    residuals: Vec<(SensorId, &'g Sensor, Id)>,
    no_law: Vec<ElementId>,
}

/// Expand the rate of every integrated state, then the residual of every sensor, over the
/// DBG's causal graph. Algebraic loops are torn and laws used in their other causality
/// without a closed-form inverse become unknowns: both solved after the expansion (in
/// closed form when affine, by Newton's method in the residual generator otherwise).
fn expand<'g>(
    model: &'g Model,
    graph: &'g CausalGraph,
    slots: &Slots,
    kept: &BTreeMap<ElementId, KeptWhy>,
    unused: &BTreeSet<SensorId>,
) -> Expansion<'g> {
    let mut ex = Expander::new(model, graph, model.pool.clone()).tearing(slots.tear_base);
    let mut rules = Rules {
        model,
        slots,
        already: kept.keys().copied().collect(),
        implicit: ImplicitLaws {
            next: slots.tear_base + graph.relations.len() as u32 + 1,
            laws: Vec::new(),
            unknown_min: slots.tear_base,
        },
        no_law: Vec::new(),
        kept_coupled: false,
    };
    let leaf = |v: Var, pool: &mut Pool| slots.leaf(v, pool);
    let mut rule = |pool: &mut Pool,
                    rel: &Relation,
                    memo: &HashMap<Var, Id>|
     -> Result<Id, Box<Problem>> { rules.relation(pool, rel, memo) };
    let rates: Vec<Id> = slots
        .integral
        .iter()
        .map(|&e| ex.expand(Var::Rate(e), &leaf, &mut rule))
        .collect();
    let mut residuals = Vec::new();
    for (k, s) in model.sensor_ids().filter(|(k, _)| !unused.contains(k)) {
        let expr = ex.expand(Var::Residual(k), &leaf, &mut rule);
        residuals.push((k, s, expr));
    }
    // A law reading the state of storage in derivative causality (a field port, a
    // modulus): nothing defines that state here, so that storage is kept integral. One per
    // attempt: keeping one port of a field integral may let the others take derivative
    // causality.
    if rules.no_law.is_empty() {
        let first = ex.undefined().iter().find_map(|v| match *v {
            Var::State(e) if !rules.already.contains(&e) => Some(e),
            _ => None,
        });
        rules.no_law.extend(first);
    }
    Expansion {
        ex,
        implicit: rules.implicit,
        rates,
        residuals,
        no_law: rules.no_law,
    }
}

/// How [`expand`] builds the relations of the DBG, and what it notes on the way: the
/// storage whose derivative law cannot be formed, and that could be kept integral (one
/// already kept whose causality its neighbours fix is refused instead, so that every new
/// attempt keeps one more element: the retries end), and the implicit laws.
struct Rules<'a> {
    model: &'a Model,
    slots: &'a Slots,
    /// The storage kept integral before this attempt.
    already: BTreeSet<ElementId>,
    implicit: ImplicitLaws,
    no_law: Vec<ElementId>,
    /// Whether `no_law` already holds storage coupled to other storage through a torn loop.
    kept_coupled: bool,
}

impl Rules<'_> {
    /// The expression of `rel`'s output: the derivative law or the state of storage in
    /// derivative causality (see [`derivative_law`]), or the standard rule with laws that
    /// have no closed-form inverse turned into unknowns. Storage whose derivative law fails
    /// is noted in `no_law` (the failure is still returned, for the expander to record).
    fn relation(
        &mut self,
        pool: &mut Pool,
        rel: &Relation,
        memo: &HashMap<Var, Id>,
    ) -> Result<Id, Box<Problem>> {
        let model = self.model;
        if rel.rule == Rule::DerivativeLaw {
            let r = derivative_law(
                model,
                pool,
                rel,
                memo,
                &self.slots.layout,
                self.slots.dq_base,
            );
            if r.is_err() {
                if let Some(e) = rel.element {
                    // Storage whose state is coupled to other derivative-causality
                    // storage through a torn loop (the ports of a field): keep one of
                    // the coupled set integral per attempt, so that the others may
                    // still take derivative causality once it is.
                    let tear_base = self.slots.tear_base;
                    let coupled = memo
                        .get(&Var::State(e))
                        .is_some_and(|&st| pool.vars(st).iter().any(|&v| v >= tear_base));
                    let skip = self.already.contains(&e) || (coupled && self.kept_coupled);
                    if !skip {
                        self.no_law.push(e);
                        self.kept_coupled |= coupled;
                    }
                }
            }
            r
        } else if rel.rule == Rule::StateOfLaw {
            let r = derivative_state(model, pool, rel, memo);
            if r.is_err() {
                if let Some(e) = rel.element {
                    if !self.already.contains(&e) {
                        self.no_law.push(e);
                    }
                }
            }
            r
        } else {
            relation_expr_with(model, pool, rel, memo, Some(&mut self.implicit))
        }
    }
}

impl Expansion<'_> {
    /// Replace the placeholders `dq_i` by the rates they stand for: in the rates first,
    /// resolved in topological order (Kahn), then in the residuals. A rate left over is on
    /// a cycle: it depends on its own derivative, and the DBG is refused.
    fn resolve_rates(&mut self, model: &Model, slots: &Slots) -> Result<(), DbgError> {
        let pool = self.ex.pool_mut();
        let rates = &mut self.rates;
        // Which rates each rate reads through placeholders.
        let deps: Vec<Vec<usize>> = rates
            .iter()
            .map(|&r| {
                pool.vars(r)
                    .into_iter()
                    .filter(|&v| slots.is_dq(v))
                    .map(|v| (v - slots.dq_base) as usize)
                    .collect()
            })
            .collect();
        let mut users: Vec<Vec<usize>> = vec![Vec::new(); rates.len()];
        let mut waiting: Vec<usize> = deps.iter().map(|d| d.len()).collect();
        for (i, d) in deps.iter().enumerate() {
            for &j in d {
                users[j].push(i);
            }
        }
        let mut ready: Vec<usize> = (0..rates.len()).filter(|&i| waiting[i] == 0).collect();
        let mut resolved = vec![false; rates.len()];
        while let Some(i) = ready.pop() {
            if !deps[i].is_empty() {
                let r = slots.put_rates(pool, &[rates[i]], rates)[0];
                rates[i] = r;
            }
            resolved[i] = true;
            for &u in &users[i] {
                waiting[u] -= 1;
                if waiting[u] == 0 {
                    ready.push(u);
                }
            }
        }
        if let Some(i) = resolved.iter().position(|r| !r) {
            let el = &model.elements[slots.integral[i]];
            return Err(DbgError {
                problems: vec![Problem::error(
                    "bgfdi::differential-loop",
                    el.span.clone(),
                    format!("the rate of `{}` depends on its own time derivative through derivative-causality elements", el.name),
                )
                .label("integrated in the DBG")
                .help("storage elements on this loop share a flow or effort that only their sum fixes, an implicit relation bgfdi does not solve: a sensor of that flow or effort resolves it")],
            });
        }
        let roots: Vec<Id> = self.residuals.iter().map(|r| r.2).collect();
        let resolved = slots.put_rates(pool, &roots, rates);
        for (r, id) in self.residuals.iter_mut().zip(resolved) {
            r.2 = id;
        }
        Ok(())
    }

    /// The unknowns of torn loops (taken from the expander) and of implicit laws, in
    /// residual form with the placeholders `dq_i` replaced by the rates: each names what it
    /// stands for and the elements it comes from (a torn variable's whole algebraic loop,
    /// when the causality report has it).
    fn unknown_eqs(
        &mut self,
        model: &Model,
        graph: &CausalGraph,
        causality: &Causality,
        slots: &Slots,
    ) -> Vec<UnknownEq> {
        let ex = &mut self.ex;
        let mut eqs: Vec<UnknownEq> = Vec::new();
        for (v, w, h) in ex.take_tears() {
            let wv = ex.pool_mut().var(w);
            let g = ex.pool_mut().sub(wv, h);
            let element = graph.definition(v).and_then(|r| r.element);
            let elements = causality
                .report
                .algebraic_loops
                .iter()
                .find(|l| element.is_some_and(|e| l.elements.contains(&e)))
                .map(|l| l.elements.clone())
                .unwrap_or_else(|| element.into_iter().collect());
            eqs.push(UnknownEq {
                var: w,
                residual: g,
                what: var_name(model, v),
                elements,
            });
        }
        for (w, g, e) in &self.implicit.laws {
            eqs.push(UnknownEq {
                var: *w,
                residual: *g,
                what: format!(
                    "{}.{}",
                    model.elements[*e].name,
                    match model.elements[*e].law.as_ref().map(|l| l.output) {
                        Some(PortVar::Effort) => "f",
                        _ => "e",
                    }
                ),
                elements: vec![*e],
            });
        }
        for q in eqs.iter_mut() {
            q.residual = slots.put_rates(ex.pool_mut(), &[q.residual], &self.rates)[0];
        }
        eqs
    }

    /// Eliminate the unknowns `eqs` from the rates and the residuals: in closed form when
    /// affine; otherwise they stay unknowns solved numerically with every sample, returned
    /// in residual form. A singular algebraic loop refuses the DBG.
    fn solve_unknowns(
        &mut self,
        model: &Model,
        eqs: &[UnknownEq],
        slots: &Slots,
    ) -> Result<Vec<Unknown>, DbgError> {
        let pool = self.ex.pool_mut();
        let (rates, residuals) = (&mut self.rates, &mut self.residuals);
        let mut roots: Vec<Id> = rates.clone();
        roots.extend(residuals.iter().map(|r| r.2));
        let nr = rates.len();
        let mut unknowns: Vec<Unknown> = Vec::new();
        match eliminate(pool, eqs, &mut roots, slots.tear_base) {
            Elimination::Solved { .. } => {}
            Elimination::Numeric { unknowns: list } => {
                // Numbered after the signal derivatives: the last slots of the tapes.
                let ids: HashMap<u32, Id> = list
                    .iter()
                    .enumerate()
                    .map(|(k, u)| (u.var, pool.var(slots.dq_base + k as u32)))
                    .collect();
                let mut all = roots.clone();
                all.extend(list.iter().map(|u| u.residual));
                let subst = pool.substitute(&all, |v| ids.get(&v).copied());
                roots = subst[..nr + residuals.len()].to_vec();
                for (k, u) in list.into_iter().enumerate() {
                    unknowns.push(Unknown {
                        name: u.what,
                        residual: subst[nr + residuals.len() + k],
                        elements: u.elements,
                    });
                }
            }
            Elimination::Singular { elements } => {
                let e = elements.first().copied().unwrap_or(0);
                return Err(DbgError {
                    problems: vec![Problem::error(
                        "bgfdi::dbg-singular-loop",
                        model.elements[e].span.clone(),
                        format!(
                            "the algebraic loop through {} in the Diagnostic Bond Graph is singular: its equations do not determine its variables",
                            elements.iter().map(|&e| format!("`{}`", model.elements[e].name)).collect::<Vec<_>>().join(", ")
                        ),
                    )
                    .label("on the singular loop")
                    .help("with the sensors inverted, the loop's variables cancel out; move a sensor off the loop")],
                });
            }
        }
        rates.copy_from_slice(&roots[..nr]);
        for (r, id) in residuals.iter_mut().zip(&roots[nr..]) {
            r.2 = *id;
        }
        Ok(unknowns)
    }
}

/// The integrated states: each storage element in integral causality, named after its
/// state (or itself when the state has no name), with its rate.
fn integral_states(model: &Model, elements: &[ElementId], rates: &[Id]) -> Vec<IntegralState> {
    elements
        .iter()
        .zip(rates)
        .map(|(&e, &rate)| {
            let el = &model.elements[e];
            IntegralState {
                element: e,
                name: el.state.clone().unwrap_or_else(|| el.name.clone()),
                rate,
            }
        })
        .collect()
}

/// One warning per storage element kept integral although derivative causality is
/// preferred, saying why and what would let it take derivative causality.
fn kept_integral_warnings(
    model: &Model,
    kept_integral: &BTreeMap<ElementId, KeptWhy>,
) -> Vec<Problem> {
    let mut warnings = Vec::new();
    for (&e, &reason) in kept_integral {
        let el = &model.elements[e];
        let measure = if el.kind == Kind::I { "flow" } else { "effort" };
        let (why, hint) = match reason {
            KeptWhy::NoDerivativeLaw => (
                "its derivative law cannot be formed (its law is not affine in its state, or it would need a second derivative of a measured signal)".to_string(),
                "derivative causality would have to invert its law".to_string(),
            ),
            KeptWhy::Loop => (
                "in derivative causality it would be on a differential loop (its derivative law would need its own derivative)".to_string(),
                format!("a sensor of its {measure} would let it take derivative causality"),
            ),
        };
        warnings.push(
            Problem::warning(
                "bgfdi::dbg-integral-storage",
                el.span.clone(),
                format!(
                    "`{}` stays in integral causality in the Diagnostic Bond Graph: {why}",
                    el.name
                ),
            )
            .label("kept integral")
            .help(format!(
                "its state is integrated from measured signals (implicit trapezoid, observer-corrected per residual); {hint}"
            )),
        );
    }
    warnings
}

/// One warning per sensor compared directly rather than inverted (the causality already
/// imposes its variable), junction by junction.
fn direct_sensor_warnings(model: &Model, causality: &Causality) -> Vec<Problem> {
    let mut warnings = Vec::new();
    for (&j, sensors) in &causality.direct {
        let junction = &model.elements[j];
        let var = if junction.kind == Kind::Zero {
            "effort"
        } else {
            "flow"
        };
        for &k in sensors {
            let s = &model.sensors[k];
            warnings.push(
                Problem::warning(
                    "bgfdi::dbg-direct-sensor",
                    s.span.clone(),
                    format!(
                        "sensor `{}` is not inverted: the Diagnostic Bond Graph fixes the {var} of junction `{}` without it",
                        s.name, junction.name
                    ),
                )
                .label("compared directly")
                .help(format!(
                    "its residual r_{} is the measured {var} minus the computed one (a check of the sensor and of what imposes the {var}); the DBG's relations show it",
                    s.name
                )),
            );
        }
    }
    warnings
}

/// The residual relations, one per sensor in order: its virtual detector (see
/// [`Residual::sink`]), whether it is compared directly, and whether it reads an
/// integrated state.
fn residual_relations(
    model: &Model,
    causality: &Causality,
    pool: &Pool,
    layout: &Layout,
    residuals: Vec<(SensorId, &Sensor, Id)>,
) -> Vec<Residual> {
    let q_vars: Vec<u32> = (0..layout.n_integral).map(|i| layout.q(i)).collect();
    residuals
        .into_iter()
        .map(|(k, s, expr)| {
            let vars = pool.vars(expr);
            let direct = causality.direct.contains_key(&s.junction);
            let one = model.elements[s.junction].kind == Kind::One;
            Residual {
                sensor: k,
                name: format!("r_{}", s.name),
                junction: s.junction,
                sink: if one != direct { "De*" } else { "Df*" },
                direct,
                expr,
                uses_integral: vars.iter().any(|v| q_vars.contains(v)),
                origin: Origin {
                    parts: vec![k],
                    cut: Vec::new(),
                    unused: Vec::new(),
                },
                sources: None,
            }
        })
        .collect()
}

/// The names of the DBG pool's variables, for printing: the symbols, the measured values,
/// their derivatives, the integrated states, the signal derivatives, then the unknowns.
fn pool_names(model: &Model, integral: &[IntegralState], unknowns: &[Unknown]) -> Vec<String> {
    let mut names: Vec<String> = model
        .syms
        .iter()
        .map(|s| model.sym_name(*s, None))
        .collect();
    names.extend(model.sensors.iter().map(|s| s.name.clone()));
    names.extend(model.sensors.iter().map(|s| format!("d({})/dt", s.name)));
    names.extend(integral.iter().map(|q| q.name.clone()));
    names.extend(model.signals.iter().map(|s| format!("d({})/dt", s.name)));
    names.extend(unknowns.iter().map(|u| u.name.clone()));
    names
}

/// `d/dt` of a storage element's state in derivative causality: the law inverted for the
/// state (it must be affine in it), then differentiated along time by the chain rule over
/// measured signals (→ their filtered derivatives), integrated states (→ their rates, as
/// the placeholder variables `dq_base + i`) and signals (→ their derivatives).
fn derivative_law(
    model: &Model,
    pool: &mut Pool,
    rel: &Relation,
    memo: &HashMap<Var, Id>,
    lay: &Layout,
    dq_base: u32,
) -> Result<Id, Box<Problem>> {
    let e = rel.element.expect("derivative law belongs to an element");
    let el = &model.elements[e];
    let law = el.law.as_ref().expect("validated storage has a law");
    let s = model.bonds[el.bonds[0]].sign_at(e);
    let fail = |msg: String, help: &str| {
        Box::new(
            Problem::error("bgfdi::dbg-derivative", el.span.clone(), msg)
                .label("derivative causality in the DBG")
                .help(help.to_string()),
        )
    };
    let state = match memo.get(&Var::State(e)) {
        Some(&st) => st,
        None => derivative_state(model, pool, rel, memo)?,
    };
    chain_rule(
        model, pool, state, law.output, s, lay, dq_base, &el.name, &fail,
    )
}

/// The state of a storage element in derivative causality in the DBG: its law (with the
/// reads of other graph variables substituted) solved for the state, given what the
/// junction imposes.
fn derivative_state(
    model: &Model,
    pool: &mut Pool,
    rel: &Relation,
    memo: &HashMap<Var, Id>,
) -> Result<Id, Box<Problem>> {
    let e = rel.element.expect("derivative law belongs to an element");
    let el = &model.elements[e];
    let law = el.law.as_ref().expect("validated storage has a law");
    let b = el.bonds[0];
    let s = model.bonds[b].sign_at(e);
    let fail = |msg: String, help: &str| {
        Box::new(
            Problem::error("bgfdi::dbg-derivative", el.span.clone(), msg)
                .label("derivative causality in the DBG")
                .help(help.to_string()),
        )
    };
    let Some(qv) = model.sym_var(Sym::Local(PortVar::State)) else {
        return Err(fail(
            format!("the law of `{}` does not use its state", el.name),
            "a storage law gives e = Φ(q) or f = Φ(p)",
        ));
    };
    let other_local = match law.output {
        PortVar::Effort => PortVar::Flow,
        _ => PortVar::Effort,
    };
    // Reads of sensors and of other graph variables (a field's other ports, a modulus)
    // take their expressions in the DBG first, so that the chain rule sees them.
    let law_expr = substitute_graph_reads(model, pool, law.expr, memo);
    let law_vars = pool.vars(law_expr);
    if model
        .sym_var(Sym::Local(other_local))
        .map(|v| law_vars.contains(&v))
        .unwrap_or(false)
    {
        return Err(fail(
            format!("the law of `{}` uses its port flow/effort besides its state, so it cannot be inverted for derivative causality", el.name),
            "write the nominal law as a function of the state only",
        ));
    }
    // The known port variable (what the junction imposes), in element convention.
    let known = memo[&rel.inputs[0]];
    let y = if law.output == PortVar::Flow && s < 0.0 {
        pool.neg(known)
    } else {
        known
    };
    if !pool.vars(law_expr).contains(&qv) {
        return Err(fail(
            format!("the law of `{}` does not depend on its state", el.name),
            "check the law",
        ));
    }
    // The state from the law: affine laws and the closed forms of `Pool::solve_for`.
    let Some(state) = pool.solve_for(law_expr, qv, y) else {
        return Err(fail(
            format!("the law of `{}` has no closed-form inverse in its state, so derivative causality cannot invert it", el.name),
            "the element stays in integral causality (its state is integrated from measured signals)",
        ));
    };
    Ok(state)
}

/// `d/dt state` by the chain rule over measured signals, integrated states and signals,
/// back in the bond's convention (an I gives its effort, a C its flow, signed).
#[allow(clippy::too_many_arguments)]
fn chain_rule(
    model: &Model,
    pool: &mut Pool,
    state: Id,
    output: PortVar,
    s: f64,
    lay: &Layout,
    dq_base: u32,
    name: &str,
    fail: &dyn Fn(String, &str) -> Box<Problem>,
) -> Result<Id, Box<Problem>> {
    // Time derivative by the chain rule.
    let vars = pool.vars(state);
    let mut acc = pool.num(0.0);
    for v in vars {
        let vu = v as usize;
        let factor = if vu >= lay.n_syms && vu < lay.n_syms + lay.n_sensors {
            let k = vu - lay.n_syms;
            Some(pool.var(lay.dy(k)))
        } else if vu >= lay.n_syms + 2 * lay.n_sensors
            && vu < lay.n_syms + 2 * lay.n_sensors + lay.n_integral
        {
            let i = vu - lay.n_syms - 2 * lay.n_sensors;
            Some(pool.var(dq_base + i as u32))
        } else if vu < lay.n_syms {
            match model.syms[vu] {
                Sym::Signal(j) => Some(pool.var(lay.du(j.index()))),
                Sym::Time => Some(pool.num(1.0)),
                Sym::Param(_) | Sym::Let(_) | Sym::Pi => None,
                // A read not substituted would be taken for a constant: refuse instead.
                _ => {
                    return Err(fail(
                        format!("the law of `{name}` reads a variable the Diagnostic Bond Graph does not define here"),
                        "the element stays in integral causality",
                    ))
                }
            }
        } else {
            return Err(fail(
                format!("`{name}` in derivative causality needs a second derivative of a measured signal"),
                "a chain of storage elements in derivative causality is not supported: place a sensor closer to it",
            ));
        };
        if let Some(fct) = factor {
            let d = pool.diff(state, v);
            let term = pool.mul(d, fct);
            acc = pool.add(acc, term);
        }
    }
    // Back to the bond's convention: an I gives its effort, a C its flow (signed).
    Ok(if output == PortVar::Effort && s < 0.0 {
        pool.neg(acc)
    } else {
        acc
    })
}
