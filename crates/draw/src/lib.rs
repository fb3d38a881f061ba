//! Drawings of bond graphs: Graphviz DOT text and standalone SVG.
//!
//! The principal functions are [`dot`] and [`svg`]. Both draw every bond with its power
//! half-arrow (at the end the power flows to) and its causal stroke (at the end that
//! receives effort), and the sensors hanging off their junctions by signal bonds.
//!
//! ```
//! let src = "param R = 1\nparam C = 1\nSe U = 1\nR r = R\nC c = C\n1 j\nU -> j\nj -> r, c\nDf i on j\n";
//! let model = bgfdi_model::parse_model("rc.bg", src).unwrap();
//! let c = bgfdi_structure::assign_causality(&model, &Default::default());
//! let text = bgfdi_draw::dot(&model, &c);
//! assert!(text.starts_with("digraph"));
//! ```

mod svg;

pub use svg::svg;

use bgfdi_model::{Kind, Model};
use bgfdi_structure::Causality;

/// Label of a node as drawn: `kind:name`, junctions as `0`/`1` with their name.
pub fn node_label(model: &Model, id: usize) -> String {
    let el = &model.elements[id];
    let short = el.name.rsplit('.').next().unwrap_or(&el.name);
    match el.kind {
        Kind::Zero | Kind::One => el.kind.keyword().to_string(),
        k => format!("{}:{}", k.keyword(), short),
    }
}

fn esc(s: &str) -> String {
    s.replace('\\', "\\\\").replace('"', "\\\"")
}

/// Graphviz DOT of the causal bond graph. Render with `dot -Tsvg`. Subsystems (submodel
/// instances) are clusters.
///
/// Each bond is an edge from `from` to `to` with a half-arrow head (`arrowhead=lnormal`);
/// the causal stroke is a `tee` at the end that receives effort (`arrowtail=tee` when the
/// stroke is at the `from` end, `arrowhead=teelnormal` when at the `to` end).
pub fn dot(model: &Model, c: &Causality) -> String {
    let mut s = String::new();
    s.push_str(&format!("digraph \"{}\" {{\n", esc(&model.name)));
    s.push_str("  graph [rankdir=LR, fontname=\"Helvetica\", nodesep=0.35, ranksep=0.5];\n");
    s.push_str("  node [shape=plaintext, fontname=\"Helvetica\", fontsize=12];\n");
    s.push_str(
        "  edge [dir=both, arrowtail=none, arrowsize=0.8, fontname=\"Helvetica\", fontsize=9];\n",
    );
    let mut subsystems: Vec<&str> = model
        .elements
        .iter()
        .map(|e| e.subsystem.as_str())
        .collect();
    subsystems.sort();
    subsystems.dedup();
    for sub in subsystems {
        let indent = if sub.is_empty() { "  " } else { "    " };
        if !sub.is_empty() {
            s.push_str(&format!(
                "  subgraph \"cluster_{}\" {{\n    label=\"{}\"; style=rounded; color=\"#9aa5b1\"; fontcolor=\"#52606d\";\n",
                esc(sub),
                esc(sub)
            ));
        }
        for (id, el) in model.elements.iter().enumerate() {
            if el.subsystem != sub {
                continue;
            }
            s.push_str(&format!(
                "{indent}n{id} [label=\"{}\", tooltip=\"{}\"];\n",
                esc(&node_label(model, id)),
                esc(&el.name)
            ));
        }
        for (k, sen) in model.sensors.iter().enumerate() {
            if sen.subsystem != sub {
                continue;
            }
            let kind = match sen.kind {
                bgfdi_model::SensorKind::De => "De",
                bgfdi_model::SensorKind::Df => "Df",
            };
            let dbg = c
                .inverted
                .values()
                .any(|v| v.contains(&bgfdi_model::SensorId(k)));
            let label = if dbg {
                format!(
                    "{}:{}  ({}*)",
                    if kind == "De" { "SSe" } else { "SSf" },
                    sen.name,
                    if kind == "De" { "Df" } else { "De" }
                )
            } else {
                format!("{kind}:{}", sen.name)
            };
            s.push_str(&format!(
                "{indent}s{k} [label=\"{}\", fontcolor=\"#1f6feb\"];\n",
                esc(&label)
            ));
        }
        if !sub.is_empty() {
            s.push_str("  }\n");
        }
    }
    for (b, bond) in model.bonds.iter().enumerate() {
        let stroke_at_to = c.effort_receiver[b] == bond.to;
        let (head, tail) = if stroke_at_to {
            ("teelnormal", "none")
        } else {
            ("lnormal", "tee")
        };
        s.push_str(&format!(
            "  n{} -> n{} [arrowhead={head}, arrowtail={tail}, label=\"{b}\"];\n",
            bond.from, bond.to
        ));
    }
    for (k, sen) in model.sensors.iter().enumerate() {
        let dbg = c
            .inverted
            .values()
            .any(|v| v.contains(&bgfdi_model::SensorId(k)));
        if dbg {
            s.push_str(&format!(
                "  s{k} -> n{} [dir=forward, arrowhead=normal, style=dashed, color=\"#1f6feb\"];\n",
                sen.junction
            ));
        } else {
            s.push_str(&format!(
                "  n{} -> s{k} [dir=forward, arrowhead=normal, style=dashed, color=\"#1f6feb\"];\n",
                sen.junction
            ));
        }
    }
    s.push_str("}\n");
    s
}
