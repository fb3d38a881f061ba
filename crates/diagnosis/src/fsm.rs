//! The Fault Signature Matrix, from causal paths in the Diagnostic Bond Graph.
//!
//! Component `j` is in residual `i`'s signature iff `j`'s node reaches residual `i`'s node in
//! the DBG's signal-flow graph: one backward traversal per residual, O(V + E) each — paths
//! are never listed. Components are the parameters the nominal model's laws use (directly
//! or through lets) and the sensors (a sensor fault corrupts the value it imposes).

use crate::dbg::DiagnosticBondGraph;
use bgfdi_expr::{FastHashMap as HashMap, FastHashSet as HashSet};
use bgfdi_model::{Model, Sym};
use bgfdi_structure::Var;

/// What kind of component a row is.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum ComponentKind {
    Parameter,
    Sensor,
}

/// One row of the FSM.
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize)]
pub struct Component {
    pub name: String,
    pub subsystem: String,
    #[serde(skip)]
    pub kind: ComponentKind,
    /// 0/1 per residual.
    pub signature: Vec<u8>,
    /// At least one residual is sensitive (the paper's D, monitorability M).
    pub detectable: bool,
    /// No other component has the same signature (the paper's I).
    pub isolable: bool,
}

/// The Fault Signature Matrix.
#[derive(Clone, Debug, PartialEq, Eq, serde::Serialize)]
pub struct FaultSignatureMatrix {
    /// Residual names, in sensor order.
    pub residuals: Vec<String>,
    pub components: Vec<Component>,
}

impl FaultSignatureMatrix {
    /// Derive the FSM of a model from its DBG.
    pub fn derive(model: &Model, dbg: &DiagnosticBondGraph) -> FaultSignatureMatrix {
        let g = dbg.graph();
        // A residual sink of this DBG: reachability in its graph; an extended residual
        // carries what it reads through the graph it was derived on.
        let defs = g.definitions();
        let ancestors: Vec<HashSet<Var>> = dbg
            .residuals
            .iter()
            .map(|r| match &r.sources {
                Some(s) => s.iter().copied().collect(),
                None => cone(model, g, &defs, Var::Residual(r.sensor), &[]),
            })
            .collect();
        let users = Users::new(dbg);
        let mut components = Vec::new();
        for (node, param) in component_nodes(model, g) {
            let signature = ancestors.iter().map(|a| a.contains(&node) as u8).collect();
            let (name, subsystem, kind) = match (node, param) {
                (_, Some(i)) => (
                    model.params[i].name.clone(),
                    users.subsystem(model, node),
                    ComponentKind::Parameter,
                ),
                (Var::Measured(k), None) => (
                    model.sensors[k].name.clone(),
                    "sensors".to_string(),
                    ComponentKind::Sensor,
                ),
                _ => unreachable!("component nodes are parameters or measured values"),
            };
            components.push(Component {
                name,
                subsystem,
                kind,
                signature,
                detectable: false,
                isolable: false,
            });
        }
        let sigs: Vec<Vec<u8>> = components.iter().map(|c| c.signature.clone()).collect();
        for (j, c) in components.iter_mut().enumerate() {
            c.detectable = c.signature.contains(&1);
            c.isolable = c.detectable
                && sigs
                    .iter()
                    .enumerate()
                    .all(|(o, s)| o == j || *s != c.signature);
        }
        FaultSignatureMatrix {
            residuals: dbg.residuals.iter().map(|r| r.name.clone()).collect(),
            components,
        }
    }

    /// Components whose signature equals the coherence vector (none for an all-zero one).
    pub fn candidates(&self, coherence: &[u8]) -> Vec<String> {
        if coherence.iter().all(|&c| c == 0) {
            return Vec::new();
        }
        self.components
            .iter()
            .filter(|c| c.signature == coherence)
            .map(|c| c.name.clone())
            .collect()
    }

    /// Pairs of components whose signatures together (OR) equal the coherence vector, where
    /// neither alone does: the double faults that explain it. Ordered by the sum of the two
    /// components' graded scores in `ranking` (best first), then by name.
    pub fn pairs(&self, coherence: &[u8], ranking: &[crate::Ranked]) -> Vec<[String; 2]> {
        if coherence.iter().all(|&c| c == 0) {
            return Vec::new();
        }
        let score = |n: &str| {
            ranking
                .iter()
                .find(|r| r.name == n)
                .map_or(0.0, |r| r.score)
        };
        // Only components whose signature lies inside the coherence vector can take part.
        let inside: Vec<&Component> = self
            .components
            .iter()
            .filter(|c| c.detectable && c.signature.iter().zip(coherence).all(|(s, k)| s <= k))
            .collect();
        let mut out: Vec<(f64, [String; 2])> = Vec::new();
        for (i, a) in inside.iter().enumerate() {
            for b in &inside[i + 1..] {
                let union: Vec<u8> = a
                    .signature
                    .iter()
                    .zip(&b.signature)
                    .map(|(x, y)| x | y)
                    .collect();
                if union == coherence && a.signature != coherence && b.signature != coherence {
                    out.push((
                        score(&a.name) + score(&b.name),
                        [a.name.clone(), b.name.clone()],
                    ));
                }
            }
        }
        out.sort_by(|x, y| y.0.total_cmp(&x.0).then_with(|| x.1.cmp(&y.1)));
        out.into_iter().map(|(_, p)| p).collect()
    }

    /// The signature predicted for a set of faulty components: the union (OR) of theirs.
    pub fn predicted(&self, components: &[String]) -> Vec<u8> {
        let mut s = vec![0u8; self.residuals.len()];
        for c in &self.components {
            if components.contains(&c.name) {
                for (a, b) in s.iter_mut().zip(&c.signature) {
                    *a |= *b;
                }
            }
        }
        s
    }

    /// A component by name.
    pub fn component(&self, name: &str) -> Option<&Component> {
        self.components.iter().find(|c| c.name == name)
    }

    /// Aligned text table.
    pub fn to_table(&self) -> String {
        let wn = self
            .components
            .iter()
            .map(|c| c.name.len())
            .max()
            .unwrap_or(9)
            .max(9);
        let ws = self
            .components
            .iter()
            .map(|c| c.subsystem.len())
            .max()
            .unwrap_or(9)
            .max(9);
        let wr: Vec<usize> = self.residuals.iter().map(|r| r.len().max(3)).collect();
        let mut s = format!("{:<ws$}  {:<wn$}", "subsystem", "component");
        for (r, w) in self.residuals.iter().zip(&wr) {
            s.push_str(&format!("  {r:>w$}"));
        }
        s.push_str("  D  I\n");
        let mut last = String::new();
        for c in &self.components {
            let sub = if c.subsystem == last {
                String::new()
            } else {
                c.subsystem.clone()
            };
            last = c.subsystem.clone();
            s.push_str(&format!("{:<ws$}  {:<wn$}", sub, c.name));
            for (v, w) in c.signature.iter().zip(&wr) {
                s.push_str(&format!("  {v:>w$}"));
            }
            s.push_str(&format!("  {}  {}\n", c.detectable as u8, c.isolable as u8));
        }
        s
    }

    /// Markdown table.
    pub fn to_markdown(&self) -> String {
        let mut s = String::from("| subsystem | component |");
        for r in &self.residuals {
            s.push_str(&format!(" {r} |"));
        }
        s.push_str(" D | I |\n|---|---|");
        for _ in &self.residuals {
            s.push_str("---|");
        }
        s.push_str("---|---|\n");
        for c in &self.components {
            s.push_str(&format!("| {} | {} |", c.subsystem, c.name));
            for v in &c.signature {
                s.push_str(&format!(" {v} |"));
            }
            s.push_str(&format!(
                " {} | {} |\n",
                c.detectable as u8, c.isolable as u8
            ));
        }
        s
    }

    /// CSV: `subsystem,component,<residuals>,D,I`.
    pub fn to_csv(&self) -> String {
        let mut s = format!("subsystem,component,{},D,I\n", self.residuals.join(","));
        for c in &self.components {
            let sig: Vec<String> = c.signature.iter().map(|v| v.to_string()).collect();
            s.push_str(&format!(
                "{},{},{},{},{}\n",
                c.subsystem,
                c.name,
                sig.join(","),
                c.detectable as u8,
                c.isolable as u8
            ));
        }
        s
    }

    /// JSON: `{"residuals": [...], "components": [{"name", "subsystem", "signature",
    /// "detectable", "isolable"}]}`.
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).expect("FSM serialises")
    }
}

/// Backward reachability from `root` over the relations of `graph`, not going through the
/// variables in `blocked` (the cut of a combined relation): what a residual reads, for its
/// signature.
///
/// One exception to plain reachability: a controller's law (an `MSe` or `MSf` that reads
/// sensors by name) does not pass on the measured values it reads. In the plant the
/// controller read the same measured values, faults included, and the DBG recomputes
/// exactly what it applied, so a sensor fault cannot show through that path. A relation
/// that only checks a controller's output against its measured value (`r_d = law(y) - d`)
/// is blind to the faults of the sensors the law reads; the sensor still reaches every
/// residual that reads it elsewhere (a junction law, an integrated state).
pub(crate) fn cone(
    model: &Model,
    graph: &bgfdi_structure::CausalGraph,
    defs: &HashMap<Var, usize>,
    root: Var,
    blocked: &[Var],
) -> HashSet<Var> {
    let mut seen: HashSet<Var> = HashSet::default();
    let mut stack = vec![root];
    while let Some(v) = stack.pop() {
        if !seen.insert(v) || (v != root && blocked.contains(&v)) {
            continue;
        }
        // A measured value is a leaf of the DBG (the expander reads it as `y_k`), also
        // where the graph defines it (a sensor left out of the inversion).
        if matches!(v, Var::Measured(_)) {
            continue;
        }
        if let Some(&r) = defs.get(&v) {
            let rel = &graph.relations[r];
            let controller = rel.element.is_some_and(|e| {
                matches!(
                    model.elements[e].kind,
                    bgfdi_model::Kind::MSe | bgfdi_model::Kind::MSf
                )
            });
            stack.extend(
                rel.inputs
                    .iter()
                    .copied()
                    .filter(|i| !(controller && matches!(i, Var::Measured(_)))),
            );
        }
    }
    seen
}

/// The nodes of the FSM's rows, in row order: the parameters the nominal model's laws use
/// (a parameter used only by a fault law is not part of the nominal model), then every
/// sensor's measured value.
/// Each with the parameter's index (`None` for a sensor).
pub(crate) fn component_nodes(
    model: &Model,
    graph: &bgfdi_structure::CausalGraph,
) -> Vec<(Var, Option<bgfdi_model::ParamId>)> {
    let used: HashSet<Var> = graph.vars().iter().copied().collect();
    let mut nodes: Vec<(Var, Option<bgfdi_model::ParamId>)> = (0..model.params.len())
        .map(bgfdi_model::ParamId)
        .filter_map(|i| model.sym_var(Sym::Param(i)).map(|v| (Var::Sym(v), Some(i))))
        .filter(|(n, _)| used.contains(n))
        .collect();
    nodes.extend(model.sensor_ids().map(|(k, _)| (Var::Measured(k), None)));
    nodes
}

/// For each variable, the first element (in model order) whose relation reads it, and the
/// lets that read it: one pass over the relations.
struct Users {
    element: HashMap<Var, usize>,
    lets: HashMap<Var, Vec<Var>>,
}

impl Users {
    fn new(dbg: &DiagnosticBondGraph) -> Users {
        let mut element: HashMap<Var, usize> = HashMap::default();
        let mut lets: HashMap<Var, Vec<Var>> = HashMap::default();
        for r in &dbg.graph().relations {
            for &v in &r.inputs {
                match r.element {
                    Some(e) => {
                        let x = element.entry(v).or_insert(e);
                        *x = (*x).min(e);
                    }
                    None => lets.entry(v).or_default().push(r.output),
                }
            }
        }
        Users { element, lets }
    }

    /// The subsystem of a parameter: the instance of the first element whose relation uses
    /// it, directly or through lets (the element's name for top-level elements).
    fn subsystem(&self, model: &Model, node: Var) -> String {
        let mut frontier = vec![node];
        let mut seen: HashSet<Var> = HashSet::default();
        let mut best: Option<usize> = None;
        while let Some(v) = frontier.pop() {
            if !seen.insert(v) {
                continue;
            }
            if let Some(&e) = self.element.get(&v) {
                best = Some(best.map_or(e, |b| b.min(e)));
            }
            if let Some(ls) = self.lets.get(&v) {
                frontier.extend(ls.iter().copied());
            }
        }
        match best {
            Some(e) => {
                let el = &model.elements[e];
                if el.subsystem.is_empty() {
                    el.name.clone()
                } else {
                    el.subsystem.clone()
                }
            }
            None => String::new(),
        }
    }
}
