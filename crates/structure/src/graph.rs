//! Relations in causal form and the signal-flow (causal) graph built from them.
//!
//! Each constitutive law and junction law, read in its assigned causality, is a
//! [`Relation`]: one output variable computed from input variables by a [`Rule`]. The
//! relations are the single source of truth for both the equations (which turn each rule
//! into an expression) and the causal graph (one edge per input -> output), so the two can
//! never disagree.

use crate::causality::{AlgebraicLoop, Causality, StorageCausality};
use bgfdi_expr::FastHashMap as HashMap;
use bgfdi_model::{BondId, ElementId, Kind, Model, PortVar, SensorId, Sym};
use std::collections::BTreeSet;

/// A variable of the signal-flow graph.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize)]
pub enum Var {
    Effort(BondId),
    Flow(BondId),
    /// Energy state (q of a C, p of an I) of an element.
    State(ElementId),
    /// Its time derivative.
    Rate(ElementId),
    /// A model symbol (parameter, let, signal, time): index into `Model::syms`.
    Sym(u32),
    /// A sensor's measured value: an output in the behavioural model, an imposed input in
    /// the Diagnostic Bond Graph.
    Measured(SensorId),
    /// The residual of a sensor's junction in the Diagnostic Bond Graph.
    Residual(SensorId),
}

/// How a relation computes its output.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub enum Rule {
    /// The element's law as written (`e = Φ(...)` or `f = Φ(...)`).
    Law,
    /// The element's law solved for its other port variable (R in the other causality).
    InverseLaw,
    /// Derivative causality of a storage element: the time derivative of the state
    /// obtained by inverting the law (`f = d/dt Φ⁻¹(e)` for a C).
    DerivativeLaw,
    /// The state of a storage element in derivative causality: its law solved for the
    /// state given the port variable the junction imposes (`q = Φ⁻¹(e)` of a C). What
    /// other laws read when they read that state; algebraic.
    StateOfLaw,
    /// `d(state)/dt = ± input` (the sign from the power direction).
    Integrate,
    /// Diagnostic Bond Graph only: the state of a storage element in integral causality is
    /// the time integral of its rate, computed from measured signals — so whatever its rate
    /// reads reaches whatever reads the state (and the derivative of the state is the
    /// rate, which the chain rule of derivative laws uses). Not algebraic; a leaf for the
    /// expander, an edge for reachability and for the differential-loop search. (In the
    /// behavioural model states are independent: no such relation.)
    StateIntegral,
    /// Two-port: `output = input * modulus` (`multiply`) or `input / modulus`.
    Scale { multiply: bool },
    /// Junction: output equals the common variable.
    Equal,
    /// Junction balance: `output = Σ signs[k] * inputs[k]`.
    Sum { signs: Vec<f64> },
    /// A derived quantity `let`.
    Let,
}

/// One relation in causal form.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct Relation {
    pub output: Var,
    /// Inputs; for `Sum`, in the order of its signs. Symbols of laws and moduli are listed
    /// too (after the power variables), so that parameters are nodes of the causal graph.
    pub inputs: Vec<Var>,
    pub rule: Rule,
    /// The element or junction the relation belongs to.
    pub element: Option<ElementId>,
    /// False for relations through a time derivative (they break algebraic loops).
    pub algebraic: bool,
}

/// The signal-flow graph of a causal bond graph, with reachability queries.
#[derive(Clone, Debug)]
pub struct CausalGraph {
    pub relations: Vec<Relation>,
    nodes: Vec<Var>,
    index: HashMap<Var, usize>,
    /// Adjacency (input -> outputs) and reverse, with the relation index of each edge.
    succ: Vec<Vec<(usize, usize)>>,
    pred: Vec<Vec<(usize, usize)>>,
}

/// Sign of a bond at a junction: +1 when the half-arrow points into it.
pub fn sign_at(model: &Model, junction: ElementId, bond: BondId) -> f64 {
    model.bonds[bond].sign_at(junction)
}

fn law_inputs(model: &Model, expr: bgfdi_expr::Id, bond: BondId, el: ElementId) -> Vec<Var> {
    model
        .pool
        .vars(expr)
        .into_iter()
        .map(|v| match model.syms[v as usize] {
            Sym::Local(PortVar::Effort) => Var::Effort(bond),
            Sym::Local(PortVar::Flow) => Var::Flow(bond),
            Sym::Local(PortVar::State) => Var::State(el),
            Sym::Sensor(k) => Var::Measured(k),
            Sym::State(e) => Var::State(e),
            Sym::Effort(b) => Var::Effort(b),
            Sym::Flow(b) => Var::Flow(b),
            _ => Var::Sym(v),
        })
        .collect()
}

fn sym_inputs(model: &Model, expr: bgfdi_expr::Id) -> Vec<Var> {
    model
        .pool
        .vars(expr)
        .into_iter()
        .map(|v| match model.syms[v as usize] {
            Sym::Sensor(k) => Var::Measured(k),
            // Modulation by the graph's own variables: signal links of the causal graph.
            Sym::State(e) => Var::State(e),
            Sym::Effort(b) => Var::Effort(b),
            Sym::Flow(b) => Var::Flow(b),
            _ => Var::Sym(v),
        })
        .collect()
}

impl CausalGraph {
    /// Read every relation of `model` in the causality `c`.
    /// A graph with no relation (a placeholder while a causality is assigned).
    pub(crate) fn empty() -> CausalGraph {
        CausalGraph {
            relations: Vec::new(),
            nodes: Vec::new(),
            index: HashMap::default(),
            succ: Vec::new(),
            pred: Vec::new(),
        }
    }

    pub fn new(model: &Model, c: &Causality) -> CausalGraph {
        let mut rel: Vec<Relation> = Vec::new();
        let mut push = |output: Var,
                        inputs: Vec<Var>,
                        rule: Rule,
                        element: Option<ElementId>,
                        algebraic: bool| {
            rel.push(Relation {
                output,
                inputs,
                rule,
                element,
                algebraic,
            })
        };
        for (i, l) in model.lets.iter().enumerate() {
            if let Some(v) = model.sym_var(Sym::Let(bgfdi_model::LetId(i))) {
                push(
                    Var::Sym(v),
                    sym_inputs(model, l.expr),
                    Rule::Let,
                    None,
                    true,
                );
            }
        }
        for (id, el) in model.elements.iter().enumerate() {
            let Some(&b) = el.bonds.first() else { continue };
            let recv_here = c.effort_receiver[b] == id;
            match el.kind {
                Kind::Se | Kind::MSe | Kind::Sf | Kind::MSf => {
                    let Some(law) = &el.law else { continue };
                    let out = if el.kind.is_effort_source() {
                        Var::Effort(b)
                    } else {
                        Var::Flow(b)
                    };
                    push(
                        out,
                        law_inputs(model, law.expr, b, id),
                        Rule::Law,
                        Some(id),
                        true,
                    );
                }
                Kind::R => {
                    let Some(law) = &el.law else { continue };
                    let out = if recv_here {
                        PortVar::Flow
                    } else {
                        PortVar::Effort
                    };
                    let (ov, iv) = match out {
                        PortVar::Effort => (Var::Effort(b), Var::Flow(b)),
                        _ => (Var::Flow(b), Var::Effort(b)),
                    };
                    let mut inputs = vec![iv];
                    inputs.extend(
                        law_inputs(model, law.expr, b, id)
                            .into_iter()
                            .filter(|v| *v != iv && *v != ov),
                    );
                    let rule = if out == law.output {
                        Rule::Law
                    } else {
                        Rule::InverseLaw
                    };
                    push(ov, inputs, rule, Some(id), true);
                }
                Kind::C | Kind::I => {
                    let Some(law) = &el.law else { continue };
                    let is_c = el.kind == Kind::C;
                    // Integral: C gives e (input f), I gives f (input e).
                    let (e_var, f_var) = (Var::Effort(b), Var::Flow(b));
                    let (gives, takes) = if is_c { (e_var, f_var) } else { (f_var, e_var) };
                    match c.storage.get(&id) {
                        Some(StorageCausality::Integral) => {
                            let mut inputs = vec![Var::State(id)];
                            inputs.extend(
                                law_inputs(model, law.expr, b, id)
                                    .into_iter()
                                    .filter(|v| *v != Var::State(id) && *v != gives),
                            );
                            push(gives, inputs, Rule::Law, Some(id), true);
                            push(Var::Rate(id), vec![takes], Rule::Integrate, Some(id), true);
                            if c.options.invert_sensors {
                                push(
                                    Var::State(id),
                                    vec![Var::Rate(id)],
                                    Rule::StateIntegral,
                                    Some(id),
                                    false,
                                );
                            }
                        }
                        _ => {
                            let mut inputs = vec![gives];
                            inputs.extend(
                                law_inputs(model, law.expr, b, id)
                                    .into_iter()
                                    .filter(|v| *v != Var::State(id) && *v != gives && *v != takes),
                            );
                            // Its state, the law solved for it: other laws (a field's
                            // other ports, a modulus) may read it.
                            push(
                                Var::State(id),
                                inputs.clone(),
                                Rule::StateOfLaw,
                                Some(id),
                                true,
                            );
                            push(takes, inputs, Rule::DerivativeLaw, Some(id), false);
                        }
                    }
                }
                Kind::TF | Kind::MTF | Kind::GY | Kind::MGY => {
                    if el.bonds.len() != 2 {
                        continue;
                    }
                    let (a, b2) = (el.bonds[0], el.bonds[1]);
                    let m = el.modulus.map(|m| sym_inputs(model, m)).unwrap_or_default();
                    let with = |v: Var| {
                        let mut x = vec![v];
                        x.extend(m.iter().copied());
                        x
                    };
                    if el.kind.is_transformer() {
                        // e1 = m e2, f2 = m f1.
                        if c.effort_receiver[b2] == id {
                            push(
                                Var::Effort(a),
                                with(Var::Effort(b2)),
                                Rule::Scale { multiply: true },
                                Some(id),
                                true,
                            );
                            push(
                                Var::Flow(b2),
                                with(Var::Flow(a)),
                                Rule::Scale { multiply: true },
                                Some(id),
                                true,
                            );
                        } else {
                            push(
                                Var::Effort(b2),
                                with(Var::Effort(a)),
                                Rule::Scale { multiply: false },
                                Some(id),
                                true,
                            );
                            push(
                                Var::Flow(a),
                                with(Var::Flow(b2)),
                                Rule::Scale { multiply: false },
                                Some(id),
                                true,
                            );
                        }
                    } else {
                        // e1 = r f2, e2 = r f1.
                        if c.effort_receiver[a] != id {
                            push(
                                Var::Effort(a),
                                with(Var::Flow(b2)),
                                Rule::Scale { multiply: true },
                                Some(id),
                                true,
                            );
                            push(
                                Var::Effort(b2),
                                with(Var::Flow(a)),
                                Rule::Scale { multiply: true },
                                Some(id),
                                true,
                            );
                        } else {
                            push(
                                Var::Flow(b2),
                                with(Var::Effort(a)),
                                Rule::Scale { multiply: false },
                                Some(id),
                                true,
                            );
                            push(
                                Var::Flow(a),
                                with(Var::Effort(b2)),
                                Rule::Scale { multiply: false },
                                Some(id),
                                true,
                            );
                        }
                    }
                }
                Kind::Zero | Kind::One => {
                    let zero = el.kind == Kind::Zero;
                    let common = |bb: BondId| if zero { Var::Effort(bb) } else { Var::Flow(bb) };
                    let other_var = |bb: BondId| if zero { Var::Flow(bb) } else { Var::Effort(bb) };
                    if let Some(sensors) = c.inverted.get(&id) {
                        let first = sensors[0];
                        for &bb in &el.bonds {
                            push(
                                common(bb),
                                vec![Var::Measured(first)],
                                Rule::Equal,
                                Some(id),
                                true,
                            );
                        }
                        let signs = el.bonds.iter().map(|&bb| sign_at(model, id, bb)).collect();
                        push(
                            Var::Residual(first),
                            el.bonds.iter().map(|&bb| other_var(bb)).collect(),
                            Rule::Sum { signs },
                            Some(id),
                            true,
                        );
                        for &k in &sensors[1..] {
                            push(
                                Var::Residual(k),
                                vec![Var::Measured(k), Var::Measured(first)],
                                Rule::Sum {
                                    signs: vec![1.0, -1.0],
                                },
                                Some(id),
                                true,
                            );
                        }
                        continue;
                    }
                    let Some(s) = c.strong_bond(model, id) else {
                        continue;
                    };
                    for &bb in &el.bonds {
                        if bb != s {
                            push(common(bb), vec![common(s)], Rule::Equal, Some(id), true);
                        }
                    }
                    let sigma_s = sign_at(model, id, s);
                    let others: Vec<BondId> =
                        el.bonds.iter().copied().filter(|&bb| bb != s).collect();
                    let signs = others
                        .iter()
                        .map(|&bb| -sigma_s * sign_at(model, id, bb))
                        .collect();
                    push(
                        other_var(s),
                        others.iter().map(|&bb| other_var(bb)).collect(),
                        Rule::Sum { signs },
                        Some(id),
                        true,
                    );
                }
            }
        }
        // Behavioural sensors read their junction's common variable; in the DBG a sensor
        // compared directly gives the residual `measured − common variable`.
        for (k, s) in model.sensor_ids() {
            if c.inverted.values().any(|v| v.contains(&k)) {
                continue;
            }
            let j = &model.elements[s.junction];
            if let Some(&b) = j.bonds.first() {
                let v = if j.kind == Kind::Zero {
                    Var::Effort(b)
                } else {
                    Var::Flow(b)
                };
                if c.direct.contains_key(&s.junction) {
                    push(
                        Var::Residual(k),
                        vec![Var::Measured(k), v],
                        Rule::Sum {
                            signs: vec![1.0, -1.0],
                        },
                        Some(s.junction),
                        true,
                    );
                } else {
                    push(
                        Var::Measured(k),
                        vec![v],
                        Rule::Equal,
                        Some(s.junction),
                        true,
                    );
                }
            }
        }
        CausalGraph::from_relations(rel)
    }

    fn from_relations(relations: Vec<Relation>) -> CausalGraph {
        let mut g = CausalGraph {
            relations,
            nodes: Vec::new(),
            index: HashMap::default(),
            succ: Vec::new(),
            pred: Vec::new(),
        };
        for r in 0..g.relations.len() {
            let o = g.intern(g.relations[r].output);
            let ins = g.relations[r].inputs.clone();
            for i in ins {
                let iv = g.intern(i);
                g.succ[iv].push((o, r));
                g.pred[o].push((iv, r));
            }
        }
        g
    }

    fn intern(&mut self, v: Var) -> usize {
        if let Some(&i) = self.index.get(&v) {
            return i;
        }
        let i = self.nodes.len();
        self.nodes.push(v);
        self.index.insert(v, i);
        self.succ.push(Vec::new());
        self.pred.push(Vec::new());
        i
    }

    /// Every variable of the graph.
    pub fn vars(&self) -> &[Var] {
        &self.nodes
    }

    /// The relation computing `v`, if any (inputs such as states and parameters have none).
    pub fn definition(&self, v: Var) -> Option<&Relation> {
        self.relations.iter().find(|r| r.output == v)
    }

    /// Map from output variable to relation index (build once for repeated look-ups).
    pub fn definitions(&self) -> HashMap<Var, usize> {
        let mut m = HashMap::with_capacity_and_hasher(self.relations.len(), Default::default());
        for (i, r) in self.relations.iter().enumerate() {
            m.entry(r.output).or_insert(i);
        }
        m
    }

    fn walk(&self, start: &[Var], forward: bool) -> BTreeSet<Var> {
        let mut seen = vec![false; self.nodes.len()];
        let mut stack: Vec<usize> = start
            .iter()
            .filter_map(|v| self.index.get(v).copied())
            .collect();
        for &s in &stack {
            seen[s] = true;
        }
        while let Some(n) = stack.pop() {
            let adj = if forward {
                &self.succ[n]
            } else {
                &self.pred[n]
            };
            for &(m, _) in adj {
                if !seen[m] {
                    seen[m] = true;
                    stack.push(m);
                }
            }
        }
        seen.iter()
            .enumerate()
            .filter(|(_, s)| **s)
            .map(|(i, _)| self.nodes[i])
            .collect()
    }

    /// Every variable on a causal path into any of `targets` (targets included): one
    /// backward traversal, O(V + E).
    pub fn ancestors(&self, targets: &[Var]) -> BTreeSet<Var> {
        self.walk(targets, false)
    }

    /// Every variable a causal path from any of `sources` reaches (sources included).
    pub fn descendants(&self, sources: &[Var]) -> BTreeSet<Var> {
        self.walk(sources, true)
    }

    /// Is there a causal path from `from` to `to`?
    pub fn reaches(&self, from: Var, to: Var) -> bool {
        self.descendants(&[from]).contains(&to)
    }

    /// Strongly connected components of the graph restricted to the edges whose relation
    /// `keep` accepts, that hold a cycle (more than one node, or a self-loop). Tarjan's
    /// algorithm, iterative so that long chains cannot overflow the stack.
    fn cycles(&self, keep: &dyn Fn(usize) -> bool) -> Vec<Vec<usize>> {
        let n = self.nodes.len();
        let mut index = vec![usize::MAX; n];
        let mut low = vec![0usize; n];
        let mut on_stack = vec![false; n];
        let mut stack: Vec<usize> = Vec::new();
        let mut next = 0usize;
        let mut out = Vec::new();
        for root in 0..n {
            if index[root] != usize::MAX {
                continue;
            }
            // Frames: (node, next edge position).
            let mut call: Vec<(usize, usize)> = vec![(root, 0)];
            index[root] = next;
            low[root] = next;
            next += 1;
            stack.push(root);
            on_stack[root] = true;
            while let Some(&mut (v, ref mut pos)) = call.last_mut() {
                if *pos < self.succ[v].len() {
                    let (w, r) = self.succ[v][*pos];
                    *pos += 1;
                    if !keep(r) {
                        continue;
                    }
                    if index[w] == usize::MAX {
                        index[w] = next;
                        low[w] = next;
                        next += 1;
                        stack.push(w);
                        on_stack[w] = true;
                        call.push((w, 0));
                    } else if on_stack[w] {
                        low[v] = low[v].min(index[w]);
                    }
                } else {
                    call.pop();
                    if let Some(&(u, _)) = call.last() {
                        low[u] = low[u].min(low[v]);
                    }
                    if low[v] == index[v] {
                        let mut comp = Vec::new();
                        loop {
                            let w = stack.pop().expect("Tarjan stack holds the component");
                            on_stack[w] = false;
                            comp.push(w);
                            if w == v {
                                break;
                            }
                        }
                        let self_loop =
                            comp.len() == 1 && self.succ[v].iter().any(|&(w, r)| w == v && keep(r));
                        if comp.len() > 1 || self_loop {
                            out.push(comp);
                        }
                    }
                }
            }
        }
        out
    }

    /// The relations with both ends inside the component `comp` (accepted by `keep`).
    fn inner_relations(&self, comp: &[usize], keep: &dyn Fn(usize) -> bool) -> BTreeSet<usize> {
        let inside: BTreeSet<usize> = comp.iter().copied().collect();
        let mut rels = BTreeSet::new();
        // Only the edges inside the component: O(edges of the loop).
        for &w in comp {
            for &(from, r) in &self.pred[w] {
                if keep(r) && inside.contains(&from) {
                    rels.insert(r);
                }
            }
        }
        rels
    }

    /// Zero-order causal loops: strongly connected components of the algebraic edges.
    pub fn algebraic_loops(&self, model: &Model) -> Vec<AlgebraicLoop> {
        let alg = |r: usize| self.relations[r].algebraic;
        let mut loops: Vec<AlgebraicLoop> = self
            .cycles(&alg)
            .into_iter()
            .map(|comp| {
                let mut bonds = BTreeSet::new();
                let mut elements = BTreeSet::new();
                for &w in &comp {
                    if let Var::Effort(b) | Var::Flow(b) = self.nodes[w] {
                        bonds.insert(b);
                        elements.insert(model.bonds[b].from);
                        elements.insert(model.bonds[b].to);
                    }
                }
                // Keep only elements whose relations are in the loop.
                let involved: BTreeSet<ElementId> = self
                    .inner_relations(&comp, &alg)
                    .into_iter()
                    .filter_map(|r| self.relations[r].element)
                    .collect();
                let elements: Vec<ElementId> = if involved.is_empty() {
                    elements.into_iter().collect()
                } else {
                    involved.into_iter().collect()
                };
                AlgebraicLoop {
                    bonds: bonds.into_iter().collect(),
                    elements,
                }
            })
            .collect();
        loops.sort_by(|a, b| a.bonds.cmp(&b.bonds));
        loops
    }

    /// Differential loops: causal cycles through at least one storage element in derivative
    /// causality (a variable that depends on its own time derivative, as when an inductor's
    /// current is given only by its own series resistor). Each loop lists the storage
    /// elements whose derivative laws are on it, in element order; the algebraic loops
    /// are not included.
    pub fn differential_loops(&self) -> Vec<Vec<ElementId>> {
        let all = |_: usize| true;
        let mut loops: Vec<Vec<ElementId>> = self
            .cycles(&all)
            .into_iter()
            .filter_map(|comp| {
                let storage: BTreeSet<ElementId> = self
                    .inner_relations(&comp, &all)
                    .into_iter()
                    .filter(|&r| self.relations[r].rule == Rule::DerivativeLaw)
                    .filter_map(|r| self.relations[r].element)
                    .collect();
                (!storage.is_empty()).then(|| storage.into_iter().collect())
            })
            .collect();
        loops.sort();
        loops
    }
}
