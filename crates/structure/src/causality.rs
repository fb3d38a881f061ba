//! The Sequential Causality Assignment Procedure (SCAP) and its report.
//!
//! Causality is recorded per bond as the element that *receives effort* on it: the end that
//! carries the causal stroke. Constraints:
//!
//! * Se gives effort, Sf gives flow;
//! * a C in integral causality gives effort (`e = Φ(q)`), an I gives flow (`f = Φ(p)`);
//!   derivative causality is the reverse;
//! * at a 0-junction exactly one bond imposes the effort (the junction receives effort on
//!   exactly one bond); at a 1-junction exactly one bond imposes the flow (the junction
//!   gives effort on exactly one bond). An inverted sensor (Diagnostic Bond Graph) imposes
//!   the junction's variable itself, so no power bond does;
//! * a TF passes the kind through (effort in on one port, effort out on the other); a GY
//!   swaps it (both ports take flow in, or both take effort in).
//!
//! Steps: (1) sources, propagate, then the sensors (DBG): a sensor whose junction variable
//! the causality already imposes (a source next to it, or other sensors through the graph)
//! is compared directly, any other is inverted, one junction at a time with propagation in
//! between; (2) each storage element in its
//! preferred causality, propagate; (3) remaining R elements in the causality of their law,
//! propagate — in (2), (3) and (4) a choice whose propagation ends in a conflict that the other
//! causality avoids is taken back and the other one used (the element is then reported as
//! out of its preference); (4) any bond still free is chosen arbitrarily (a zero-order loop
//! of junctions and two-ports), propagate. Propagation is a work list over nodes with
//! per-node counters, and take-backs share a budget of four times the bonds, so the
//! procedure stays linear in the number of bonds (once the budget is spent, choices are
//! kept as first made, as in the plain procedure).

use crate::graph::CausalGraph;
use bgfdi_model::{BondId, ElementId, Kind, Model, PortVar, SensorId};
use std::collections::{BTreeMap, BTreeSet, VecDeque};

/// Which causality storage elements prefer.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub enum Preference {
    /// Behavioural models: states integrate (`q̇ = f`, `ṗ = e`).
    #[default]
    Integral,
    /// Diagnostic Bond Graph: storage elements differentiate measured signals.
    Derivative,
}

/// Options of the assignment.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct CausalityOptions {
    pub preference: Preference,
    /// Invert every sensor into a source imposing its measured variable (DBG).
    pub invert_sensors: bool,
}

/// Causality taken by a storage element.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
pub enum StorageCausality {
    Integral,
    Derivative,
}

/// A causal conflict: a constraint of `element` that the assignment could not meet.
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize)]
pub struct Conflict {
    pub element: ElementId,
    pub bonds: Vec<BondId>,
    pub message: String,
}

/// A zero-order causal loop: a cycle of algebraic relations through these bonds.
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize)]
pub struct AlgebraicLoop {
    pub bonds: Vec<BondId>,
    pub elements: Vec<ElementId>,
}

/// What the assignment found, as data.
#[derive(Clone, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct CausalityReport {
    pub conflicts: Vec<Conflict>,
    /// Storage elements that could not take the preferred causality (with integral
    /// preference: dependent storage in derivative causality).
    pub non_preferred: Vec<ElementId>,
    pub algebraic_loops: Vec<AlgebraicLoop>,
    /// Bonds whose causality was chosen arbitrarily in step 4 (a loop of junctions).
    pub arbitrary: Vec<BondId>,
}

impl CausalityReport {
    /// No conflict, no non-preferred storage, no algebraic loop: explicit state equations
    /// exist (for integral preference).
    pub fn is_ok(&self) -> bool {
        self.conflicts.is_empty()
            && self.non_preferred.is_empty()
            && self.algebraic_loops.is_empty()
    }
}

/// An assigned causality.
#[derive(Clone, Debug)]
pub struct Causality {
    /// Per bond: the element that receives effort (where the causal stroke is drawn).
    pub effort_receiver: Vec<ElementId>,
    /// Causality of each C and I.
    pub storage: BTreeMap<ElementId, StorageCausality>,
    /// Junctions with inverted sensors (DBG), and the sensors on each.
    pub inverted: BTreeMap<ElementId, Vec<SensorId>>,
    /// Junctions whose sensors are compared directly (DBG): the causality already imposes
    /// the junction's variable (a flow meter on a flow source, or a sensor whose variable
    /// other inverted sensors fix), or inverting the sensor would make a causal conflict;
    /// the sensor is not inverted and its residual is the measured value minus the value
    /// the graph computes.
    pub direct: BTreeMap<ElementId, Vec<SensorId>>,
    pub options: CausalityOptions,
    pub report: CausalityReport,
    /// The signal-flow graph of this causality, built once by the assignment (it also
    /// finds the algebraic loops of the report) and shared by every stage that follows:
    /// the equations, their checks, the DBG. Clones share it.
    graph: std::sync::Arc<CausalGraph>,
}

impl Causality {
    /// The causal graph of this causality as assigned ([`CausalGraph::new`] of it, built
    /// once). A caller that edits the public fields afterwards builds its own.
    pub fn graph(&self) -> &CausalGraph {
        &self.graph
    }

    /// True when `element` receives effort on `bond`.
    pub fn receives_effort(&self, element: ElementId, bond: BondId) -> bool {
        self.effort_receiver[bond] == element
    }

    /// The bond of a 0-junction that imposes its effort, or of a 1-junction that imposes its
    /// flow (`None` for a junction whose variable an inverted sensor imposes, or in conflict).
    pub fn strong_bond(&self, model: &Model, junction: ElementId) -> Option<BondId> {
        let el = &model.elements[junction];
        if self.inverted.contains_key(&junction) {
            return None;
        }
        match el.kind {
            Kind::Zero => el
                .bonds
                .iter()
                .copied()
                .find(|&b| self.effort_receiver[b] == junction),
            Kind::One => el
                .bonds
                .iter()
                .copied()
                .find(|&b| self.effort_receiver[b] != junction),
            _ => None,
        }
    }
}

struct Scap<'m> {
    model: &'m Model,
    recv: Vec<Option<ElementId>>,
    recv_here: Vec<usize>,
    assigned: Vec<usize>,
    queue: VecDeque<ElementId>,
    inverted: BTreeMap<ElementId, Vec<SensorId>>,
    /// Sensor junctions not yet decided (inverted or direct): they wait in step 1.
    pending: BTreeSet<ElementId>,
    /// Waiting junctions whose variable an assignment has imposed (may repeat).
    imposed: VecDeque<ElementId>,
    conflicts: Vec<Conflict>,
    conflicted: BTreeSet<ElementId>,
    /// Bonds in the order they were assigned, and elements in the order they were first
    /// found in conflict: what [`Scap::undo`] takes back.
    log: Vec<BondId>,
    conflict_log: Vec<ElementId>,
    /// Bond assignments taken back so far, and how many may be: once spent, choices are
    /// no longer tried (the assignment stays linear in the bonds).
    undone: usize,
    budget: usize,
}

impl<'m> Scap<'m> {
    fn name(&self, e: ElementId) -> &str {
        &self.model.elements[e].name
    }

    fn conflict(&mut self, element: ElementId, bonds: Vec<BondId>, message: String) {
        if self.conflicted.insert(element) {
            self.conflict_log.push(element);
            self.conflicts.push(Conflict {
                element,
                bonds,
                message,
            });
        }
    }

    /// Set the effort receiver of bond `b`. A contradiction is a conflict blamed on `by`.
    fn set(&mut self, b: BondId, receiver: ElementId, by: ElementId) {
        match self.recv[b] {
            Some(r) if r == receiver => {}
            Some(_) => {
                let bond = &self.model.bonds[b];
                let msg = format!(
                    "`{}` needs the bond {} -> {} the other way round: its causality is already fixed",
                    self.name(by),
                    self.name(bond.from),
                    self.name(bond.to)
                );
                self.conflict(by, vec![b], msg);
            }
            None => {
                self.recv[b] = Some(receiver);
                self.log.push(b);
                let bond = &self.model.bonds[b];
                for end in [bond.from, bond.to] {
                    self.assigned[end] += 1;
                    if end == receiver {
                        self.recv_here[end] += 1;
                    }
                    if self.pending.contains(&end) && self.strong(end) > 0 {
                        self.imposed.push_back(end);
                    }
                    self.queue.push_back(end);
                }
            }
        }
    }

    fn run(&mut self) {
        while let Some(n) = self.queue.pop_front() {
            self.process(n);
        }
    }

    /// Whether the take-back budget allows another trial.
    fn may_take_back(&self) -> bool {
        self.undone < self.budget
    }

    /// A point to [`Scap::undo`] back to (after a completed [`Scap::run`]).
    fn mark(&self) -> (usize, usize, usize) {
        (
            self.log.len(),
            self.conflicts.len(),
            self.conflict_log.len(),
        )
    }

    /// Take back every assignment and conflict since `mark`.
    fn undo(&mut self, mark: (usize, usize, usize)) {
        let (bonds, conflicts, conflicted) = mark;
        while self.log.len() > bonds {
            let b = self.log.pop().expect("log longer than the mark");
            let receiver = self.recv[b].take().expect("logged bonds are assigned");
            self.undone += 1;
            let bond = &self.model.bonds[b];
            for end in [bond.from, bond.to] {
                self.assigned[end] -= 1;
                if end == receiver {
                    self.recv_here[end] -= 1;
                }
            }
        }
        self.conflicts.truncate(conflicts);
        for e in self.conflict_log.drain(conflicted..) {
            self.conflicted.remove(&e);
        }
        self.queue.clear();
    }

    /// Give `by`'s bond `b` the receiver `preferred` and propagate; if that makes a causal
    /// conflict the other causality does not, take it back and use `other` (the element
    /// then ends up out of its preference, which the report says). Standard SCAP: a
    /// preference is honoured where the structure allows it, never at the price of a
    /// conflict.
    fn try_set(&mut self, b: BondId, preferred: ElementId, other: ElementId, by: ElementId) {
        if !self.may_take_back() {
            self.set(b, preferred, by);
            self.run();
            return;
        }
        let m = self.mark();
        self.set(b, preferred, by);
        self.run();
        if self.conflicts.len() == m.1 {
            return;
        }
        self.undo(m);
        self.set(b, other, by);
        self.run();
        if self.conflicts.len() == m.1 {
            return;
        }
        // Both conflict: keep the preferred one, whose conflict is the one to report.
        self.undo(m);
        self.set(b, preferred, by);
        self.run();
    }

    fn unassigned(&self, n: ElementId) -> Vec<BondId> {
        self.model.elements[n]
            .bonds
            .iter()
            .copied()
            .filter(|&b| self.recv[b].is_none())
            .collect()
    }

    /// Assigned bonds that impose the junction's variable: at a 0-junction those on which it
    /// receives effort, at a 1-junction those on which it gives effort.
    fn strong(&self, n: ElementId) -> usize {
        if self.model.elements[n].kind == Kind::Zero {
            self.recv_here[n]
        } else {
            self.assigned[n] - self.recv_here[n]
        }
    }

    fn process(&mut self, n: ElementId) {
        let el = &self.model.elements[n];
        let deg = el.bonds.len();
        match el.kind {
            Kind::Zero | Kind::One => {
                if self.conflicted.contains(&n) || self.pending.contains(&n) {
                    return;
                }
                let k = if self.inverted.contains_key(&n) { 0 } else { 1 };
                let u = deg - self.assigned[n];
                let strong = self.strong(n);
                let (var, verb) = if el.kind == Kind::Zero {
                    ("effort", "impose")
                } else {
                    ("flow", "impose")
                };
                if strong > k {
                    let bonds: Vec<BondId> = el
                        .bonds
                        .iter()
                        .copied()
                        .filter(|&b| match self.recv[b] {
                            Some(r) => (r == n) == (el.kind == Kind::Zero),
                            None => false,
                        })
                        .collect();
                    let who: Vec<String> = bonds
                        .iter()
                        .map(|&b| format!("`{}`", self.name(self.model.bonds[b].other(n))))
                        .collect();
                    let msg = if k == 0 {
                        format!(
                            "the {var} of junction `{}` is imposed by its sensor and also by {}",
                            self.name(n),
                            who.join(" and ")
                        )
                    } else {
                        format!(
                            "{} both {verb} the {var} of junction `{}`",
                            who.join(" and "),
                            self.name(n)
                        )
                    };
                    self.conflict(n, bonds, msg);
                    return;
                }
                let j_side = |strong_side: bool| -> bool {
                    // Returns whether the junction is the effort receiver for a bond that is
                    // (strong_side = true) or is not the strong bond.
                    if el.kind == Kind::Zero {
                        strong_side
                    } else {
                        !strong_side
                    }
                };
                if strong == k && u > 0 {
                    for b in self.unassigned(n) {
                        let other = self.model.bonds[b].other(n);
                        let r = if j_side(false) { n } else { other };
                        self.set(b, r, n);
                    }
                } else if strong < k && u == k - strong {
                    for b in self.unassigned(n) {
                        let other = self.model.bonds[b].other(n);
                        let r = if j_side(true) { n } else { other };
                        self.set(b, r, n);
                    }
                } else if strong < k && u == 0 {
                    let msg = format!("no bond imposes the {var} of junction `{}`: every neighbour expects to receive it", self.name(n));
                    self.conflict(n, el.bonds.clone(), msg);
                }
            }
            Kind::TF | Kind::MTF | Kind::GY | Kind::MGY => {
                if deg != 2 {
                    return;
                }
                let (a, b) = (el.bonds[0], el.bonds[1]);
                let gy = el.kind.is_gyrator();
                let at = |x: Option<ElementId>| x.map(|r| r == n);
                match (at(self.recv[a]), at(self.recv[b])) {
                    (Some(ra), None) => {
                        let rb = if gy { ra } else { !ra };
                        let other = self.model.bonds[b].other(n);
                        self.set(b, if rb { n } else { other }, n);
                    }
                    (None, Some(rb)) => {
                        let ra = if gy { rb } else { !rb };
                        let other = self.model.bonds[a].other(n);
                        self.set(a, if ra { n } else { other }, n);
                    }
                    (Some(ra), Some(rb)) => {
                        let ok = if gy { ra == rb } else { ra != rb };
                        if !ok {
                            let msg = if gy {
                                format!("gyrator `{}` needs flow in on both ports or effort in on both ports", self.name(n))
                            } else {
                                format!("transformer `{}` needs effort in on one port and out on the other", self.name(n))
                            };
                            self.conflict(n, vec![a, b], msg);
                        }
                    }
                    (None, None) => {}
                }
            }
            _ => {}
        }
    }
}

/// Assign causality to every bond of `model` (see the module docs). Always returns a
/// complete assignment; what went wrong is in [`Causality::report`].
pub fn assign_causality(model: &Model, options: &CausalityOptions) -> Causality {
    assign_causality_with(model, options, &BTreeSet::new())
}

/// [`assign_causality`] with the storage elements in `integral` placed in integral
/// causality whatever the preference, right after the sources (before the sensors, so
/// that a sensor on such an element's junction is compared with it rather than imposing
/// on it). The Diagnostic Bond Graph uses it for storage that derivative causality would
/// put on a differential loop ([`CausalGraph::differential_loops`]) or whose derivative
/// law cannot be formed. A listed element whose bond the sources already fixed keeps that
/// causality.
pub fn assign_causality_with(
    model: &Model,
    options: &CausalityOptions,
    integral: &BTreeSet<ElementId>,
) -> Causality {
    assign_causality_without(model, options, integral, &BTreeSet::new())
}

/// [`assign_causality_with`], with the sensors in `unused` left out of the inversion: they
/// stay outputs of the graph (as in the behavioural model), so the Diagnostic Bond Graph
/// computes their variable from the other sensors and gives them no residual. The extended
/// residual set of the diagnosis derives one DBG per such choice (an alternative sensor
/// inversion). A law that reads an unused sensor (a controller) still reads its measured
/// value.
pub fn assign_causality_without(
    model: &Model,
    options: &CausalityOptions,
    integral: &BTreeSet<ElementId>,
    unused: &BTreeSet<SensorId>,
) -> Causality {
    let nb = model.bonds.len();
    let ne = model.elements.len();
    let mut sensors_at: BTreeMap<ElementId, Vec<SensorId>> = BTreeMap::new();
    if options.invert_sensors {
        for (k, s) in model.sensor_ids() {
            if !unused.contains(&k) {
                sensors_at.entry(s.junction).or_default().push(k);
            }
        }
    }
    let mut s = Scap {
        model,
        recv: vec![None; nb],
        recv_here: vec![0; ne],
        assigned: vec![0; ne],
        queue: VecDeque::new(),
        inverted: BTreeMap::new(),
        pending: sensors_at.keys().copied().collect(),
        imposed: VecDeque::new(),
        conflicts: Vec::new(),
        conflicted: BTreeSet::new(),
        log: Vec::new(),
        conflict_log: Vec::new(),
        undone: 0,
        // Four times the bonds: room for every choice in a graph of local conflicts, and
        // a bound on graphs where each trial would travel far (a ring of compliances).
        budget: 4 * nb + 64,
    };
    let mut direct: BTreeMap<ElementId, Vec<SensorId>> = BTreeMap::new();
    let one_bond = |e: ElementId| model.elements[e].bonds.first().copied();

    // (1) sources, then the sensors.
    for (id, el) in model.elements.iter().enumerate() {
        if el.kind.is_source() {
            if let Some(b) = one_bond(id) {
                let other = model.bonds[b].other(id);
                let r = if el.kind.is_effort_source() {
                    other
                } else {
                    id
                };
                s.set(b, r, id);
            }
        }
    }
    s.run();
    // Storage asked to be integral comes next, before the sensors: a sensor on its junction
    // is then compared with it rather than imposing its variable on it.
    for &id in integral {
        let Some(el) = model.elements.get(id) else {
            continue;
        };
        if !el.kind.is_storage() {
            continue;
        }
        if let Some(b) = one_bond(id) {
            if s.recv[b].is_none() {
                let other = model.bonds[b].other(id);
                let (r, alt) = if el.kind == Kind::C {
                    (other, id)
                } else {
                    (id, other)
                };
                s.try_set(b, r, alt, id);
            }
        }
    }
    // A sensor junction whose variable is already imposed keeps its sensor as a detector
    // (residual = measured − computed); otherwise the first waiting junction is inverted
    // (or kept as a detector if inverting it makes a conflict).
    // Direct ones first, so that what a source fixes is never claimed by a sensor.
    loop {
        let mut imposed = None;
        while let Some(j) = s.imposed.pop_front() {
            if s.pending.contains(&j) && s.strong(j) > 0 {
                imposed = Some(j);
                break;
            }
        }
        let j = match imposed {
            Some(j) => {
                direct.insert(j, sensors_at[&j].clone());
                j
            }
            None => match s.pending.first().copied() {
                Some(j) => {
                    // Inverted, unless that makes a causal conflict: then the sensor is
                    // compared directly with what the rest of the graph computes.
                    s.pending.remove(&j);
                    let m = s.mark();
                    s.inverted.insert(j, sensors_at[&j].clone());
                    s.queue.push_back(j);
                    s.run();
                    if s.conflicts.len() > m.1 && s.may_take_back() {
                        s.undo(m);
                        s.inverted.remove(&j);
                        direct.insert(j, sensors_at[&j].clone());
                        s.queue.push_back(j);
                        s.run();
                    }
                    continue;
                }
                None => break,
            },
        };
        s.pending.remove(&j);
        s.queue.push_back(j);
        s.run();
    }

    // (2) storage in preferred causality (the ones asked to be integral first).
    let prefer_integral = options.preference == Preference::Integral;
    let storage_order = integral
        .iter()
        .copied()
        .filter(|&e| e < model.elements.len())
        .chain((0..model.elements.len()).filter(|e| !integral.contains(e)));
    for id in storage_order {
        let el = &model.elements[id];
        if !el.kind.is_storage() {
            continue;
        }
        if let Some(b) = one_bond(id) {
            if s.recv[b].is_none() {
                let other = model.bonds[b].other(id);
                // Integral: C gives effort (other receives), I receives effort.
                let c_gives_effort = prefer_integral || integral.contains(&id);
                let r = match (el.kind, c_gives_effort) {
                    (Kind::C, true) | (Kind::I, false) => other,
                    _ => id,
                };
                let alt = if r == id { other } else { id };
                s.try_set(b, r, alt, id);
            }
        }
    }

    // (3) resistors, in the causality their law is written in.
    for (id, el) in model.elements.iter().enumerate() {
        if el.kind != Kind::R {
            continue;
        }
        if let Some(b) = one_bond(id) {
            if s.recv[b].is_none() {
                let other = model.bonds[b].other(id);
                let gives_effort = el
                    .law
                    .as_ref()
                    .map(|l| l.output == PortVar::Effort)
                    .unwrap_or(true);
                let (r, alt) = if gives_effort {
                    (other, id)
                } else {
                    (id, other)
                };
                s.try_set(b, r, alt, id);
            }
        }
    }

    // (4) what is left: loops of junctions and two-ports.
    let mut arbitrary = Vec::new();
    for b in 0..nb {
        if s.recv[b].is_none() {
            arbitrary.push(b);
            let (from, to) = (model.bonds[b].from, model.bonds[b].to);
            s.try_set(b, to, from, to);
        }
    }

    let effort_receiver: Vec<ElementId> = s
        .recv
        .iter()
        .enumerate()
        .map(|(b, r)| r.unwrap_or(model.bonds[b].to))
        .collect();
    let mut storage = BTreeMap::new();
    let mut non_preferred = Vec::new();
    for (id, el) in model.elements.iter().enumerate() {
        if !el.kind.is_storage() {
            continue;
        }
        let Some(b) = one_bond(id) else { continue };
        let recv_here = effort_receiver[b] == id;
        let integral = match el.kind {
            Kind::C => !recv_here,
            _ => recv_here,
        };
        let c = if integral {
            StorageCausality::Integral
        } else {
            StorageCausality::Derivative
        };
        if integral != prefer_integral {
            non_preferred.push(id);
        }
        storage.insert(id, c);
    }
    let mut conflicts = s.conflicts;
    conflicts.sort_by_key(|c| c.element);
    let inverted = s.inverted;
    let mut causality = Causality {
        effort_receiver,
        storage,
        inverted,
        direct,
        options: *options,
        report: CausalityReport {
            conflicts,
            non_preferred,
            algebraic_loops: Vec::new(),
            arbitrary,
        },
        graph: std::sync::Arc::new(CausalGraph::empty()),
    };
    let graph = CausalGraph::new(model, &causality);
    causality.report.algebraic_loops = graph.algebraic_loops(model);
    causality.graph = std::sync::Arc::new(graph);
    causality
}
