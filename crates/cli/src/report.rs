//! The `check`, `equations` and `draw` commands: load, analyse, print.

use crate::files;
use anyhow::{bail, Result};
use bgfdi_model::{Diagnostics, Model, Problem};
use bgfdi_structure::{
    assign_causality, Causality, CausalityOptions, Preference, StorageCausality,
};
use serde_json::json;
use std::io::IsTerminal;
use std::path::Path;
use std::process::ExitCode;

/// Print diagnostics to stderr, in colour on a terminal (unless NO_COLOR is set).
pub fn print_diagnostics(d: &Diagnostics) {
    if d.problems.is_empty() {
        return;
    }
    let color = std::io::stderr().is_terminal() && std::env::var_os("NO_COLOR").is_none();
    let theme = if color {
        miette::GraphicalTheme::unicode()
    } else {
        miette::GraphicalTheme::unicode_nocolor()
    };
    let handler = miette::GraphicalReportHandler::new_themed(theme)
        .with_width(100)
        .with_links(false);
    let mut out = String::new();
    for p in &d.problems {
        let _ = handler.render_report(&mut out, p);
        out.push('\n');
    }
    eprint!("{out}");
    let errors = d.error_count();
    if errors > 0 {
        eprintln!(
            "error: {} could not be used: {} error(s)",
            d.file_name(),
            errors
        );
    }
}

/// A loaded model (it keeps its file name and source, for located messages).
pub struct Loaded {
    pub model: Model,
}

impl Loaded {
    /// The fault mode that `--fault` names (given more than once: the modes injected
    /// together, added to the model as one mode), or none. A combination the model
    /// cannot take is a command line that cannot run (exit 2); one name is checked where
    /// it is used, as before.
    pub fn inject(&mut self, faults: &[String]) -> anyhow::Result<Option<String>> {
        let names: Vec<&str> = faults.iter().map(String::as_str).collect();
        Ok(match names.as_slice() {
            [] => None,
            [one] => Some(one.to_string()),
            _ => {
                let (m, name) = self
                    .model
                    .with_combined_fault(&names)
                    .map_err(|e| anyhow::Error::new(crate::UsageError(e.to_string())))?;
                self.model = m;
                Some(name)
            }
        })
    }
}

/// Read and validate a model, printing its warnings; `Ok(None)` when it has errors (already
/// printed).
pub fn load(path: &Path) -> Result<Option<Loaded>> {
    let src = files::read_text(path)?;
    let name = path.display().to_string();
    match bgfdi_model::parse_model(&name, &src) {
        Ok(model) => {
            print_diagnostics(&model.warnings);
            Ok(Some(Loaded { model }))
        }
        Err(d) => {
            print_diagnostics(&d);
            Ok(None)
        }
    }
}

fn problems_of(l: &Loaded, problems: Vec<Problem>) -> Diagnostics {
    l.model.diagnostics(problems)
}

fn bond_text(m: &Model, b: usize) -> String {
    let bond = &m.bonds[b];
    format!(
        "{} -> {}",
        m.elements[bond.from].name, m.elements[bond.to].name
    )
}

/// JSON of a causality (per bond, per storage element, and the report).
pub fn causality_json(m: &Model, c: &Causality) -> serde_json::Value {
    let bonds: Vec<_> = m
        .bonds
        .iter()
        .enumerate()
        .map(|(b, bond)| {
            let r = c.effort_receiver[b];
            json!({
                "id": b,
                "from": m.elements[bond.from].name,
                "to": m.elements[bond.to].name,
                "effort_to": m.elements[r].name,
                "stroke": if r == bond.to { "to" } else { "from" },
            })
        })
        .collect();
    let storage: Vec<_> = c
        .storage
        .iter()
        .map(|(&e, sc)| {
            let el = &m.elements[e];
            json!({
                "element": el.name,
                "kind": el.kind.keyword(),
                "causality": match sc { StorageCausality::Integral => "integral", StorageCausality::Derivative => "derivative" },
                "state": el.state,
            })
        })
        .collect();
    let r = &c.report;
    json!({
        "preference": match c.options.preference { Preference::Integral => "integral", Preference::Derivative => "derivative" },
        "bonds": bonds,
        "storage": storage,
        "conflicts": r.conflicts.iter().map(|k| json!({
            "element": m.elements[k.element].name,
            "bonds": k.bonds.iter().map(|&b| bond_text(m, b)).collect::<Vec<_>>(),
            "message": k.message,
        })).collect::<Vec<_>>(),
        "non_preferred": r.non_preferred.iter().map(|&e| m.elements[e].name.clone()).collect::<Vec<_>>(),
        "algebraic_loops": r.algebraic_loops.iter().map(|l| json!({
            "elements": l.elements.iter().map(|&e| m.elements[e].name.clone()).collect::<Vec<_>>(),
            "bonds": l.bonds.iter().map(|&b| bond_text(m, b)).collect::<Vec<_>>(),
        })).collect::<Vec<_>>(),
        "arbitrary": r.arbitrary.iter().map(|&b| bond_text(m, b)).collect::<Vec<_>>(),
    })
}

/// `1 bond`, `2 bonds`.
pub fn plural(n: usize, what: &str) -> String {
    if n == 1 {
        format!("1 {what}")
    } else {
        format!("{n} {what}s")
    }
}

/// Text causality report.
pub fn causality_text(m: &Model, c: &Causality) -> String {
    let mut s = String::new();
    let n_j = m.elements.iter().filter(|e| e.kind.is_junction()).count();
    s.push_str(&format!(
        "model {}: {}, {}, {}, {}, {}\n",
        m.name,
        plural(m.elements.len() - n_j, "element"),
        plural(n_j, "junction"),
        plural(m.bonds.len(), "bond"),
        plural(m.sensors.len(), "sensor"),
        plural(m.faults.len(), "fault mode")
    ));
    let pref = match c.options.preference {
        Preference::Integral => "integral",
        Preference::Derivative => "derivative",
    };
    s.push_str(&format!("causality ({pref} preference)\n"));
    s.push_str("  storage:\n");
    for (&e, sc) in &c.storage {
        let el = &m.elements[e];
        let how = match sc {
            StorageCausality::Integral => "integral",
            StorageCausality::Derivative => "derivative",
        };
        let flag = if c.report.non_preferred.contains(&e) {
            "   <- not preferred"
        } else {
            ""
        };
        s.push_str(&format!(
            "    {:<3} {:<22} {:<10} state {}{}\n",
            el.kind.keyword(),
            el.name,
            how,
            el.state.as_deref().unwrap_or("-"),
            flag
        ));
    }
    s.push_str("  bonds (causal stroke at the end that receives effort):\n");
    for (b, bond) in m.bonds.iter().enumerate() {
        let r = c.effort_receiver[b];
        let arrow = if r == bond.to { "-->|" } else { "|-->" };
        s.push_str(&format!(
            "    {:>3}  {} {} {}\n",
            b, m.elements[bond.from].name, arrow, m.elements[bond.to].name
        ));
    }
    let r = &c.report;
    s.push_str(&format!(
        "summary: {} causal conflict(s), {} storage element(s) not in {pref} causality, {} algebraic loop(s)\n",
        r.conflicts.len(),
        r.non_preferred.len(),
        r.algebraic_loops.len()
    ));
    s
}

fn causality_for(m: &Model, derivative: bool) -> Causality {
    let opts = CausalityOptions {
        preference: if derivative {
            Preference::Derivative
        } else {
            Preference::Integral
        },
        invert_sensors: false,
    };
    assign_causality(m, &opts)
}

/// `bgfdi check`.
pub fn check(path: &Path, json_out: bool, derivative: bool) -> Result<ExitCode> {
    let Some(l) = load(path)? else {
        return Ok(ExitCode::from(1));
    };
    let m = &l.model;
    let preference = if derivative {
        Preference::Derivative
    } else {
        Preference::Integral
    };
    let check = bgfdi_equations::check_model(m, preference);
    let ok = check.ok();
    let (c, problems) = (check.causality, check.problems);
    if json_out {
        let mut v = causality_json(m, &c);
        v["model"] = json!(m.name);
        v["ok"] = json!(ok);
        v["sensors"] = json!(m.sensors.iter().map(|s| json!({"name": s.name, "kind": format!("{:?}", s.kind), "junction": m.elements[s.junction].name})).collect::<Vec<_>>());
        v["faults"] = json!(m
            .faults
            .iter()
            .map(|f| json!({"name": f.name, "time": f.time}))
            .collect::<Vec<_>>());
        v["warnings"] = json!(m
            .warnings
            .problems
            .iter()
            .map(|p| p.message.clone())
            .collect::<Vec<_>>());
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        print!("{}", causality_text(m, &c));
    }
    if !problems.is_empty() {
        print_diagnostics(&problems_of(&l, problems));
    }
    if !ok {
        return Ok(ExitCode::from(1));
    }
    Ok(ExitCode::SUCCESS)
}

/// `bgfdi equations`.
pub fn equations(path: &Path, json_out: bool) -> Result<ExitCode> {
    let Some(l) = load(path)? else {
        return Ok(ExitCode::from(1));
    };
    let m = &l.model;
    let eqs = match bgfdi_equations::derive_equations(m) {
        Ok(e) => e,
        Err(e) => {
            print_diagnostics(&problems_of(&l, e.problems));
            return Ok(ExitCode::from(1));
        }
    };
    if json_out {
        let c = causality_for(m, false);
        let v = json!({
            "model": m.name,
            "states": eqs.states.iter().map(|s| {
                let mut v = json!({"name": s.name, "element": m.elements[s.element].name, "initial": s.initial});
                // An `init` written as an expression (not a plain number) is shown too.
                if let Some(e) = s.initial_expr.filter(|e| eqs.pool.as_num(*e).is_none()) {
                    v["initial_expr"] = json!(eqs.display(e));
                }
                v
            }).collect::<Vec<_>>(),
            "lets": eqs.lets.iter().map(|(n, e)| json!({"name": n, "expr": eqs.display(*e)})).collect::<Vec<_>>(),
            "equations": (0..eqs.states.len()).map(|i| json!({"state": eqs.states[i].name, "rate": eqs.display(eqs.rates[i]), "text": eqs.state_equation_text(i)})).collect::<Vec<_>>(),
            "outputs": eqs.outputs.iter().map(|o| json!({"sensor": o.name, "expr": eqs.display(o.expr)})).collect::<Vec<_>>(),
            "dependent_storage": eqs.dependent.iter().map(|&e| m.elements[e].name.clone()).collect::<Vec<_>>(),
            "unknowns": eqs.unknowns.iter().map(|u| json!({"name": u.name, "residual": eqs.display(u.residual), "elements": u.elements.iter().map(|&e| m.elements[e].name.clone()).collect::<Vec<_>>()})).collect::<Vec<_>>(),
            "parameters": m.params.iter().map(|p| json!({"name": p.name, "value": p.value, "unit": p.unit})).collect::<Vec<_>>(),
            "causality": causality_json(m, &c),
        });
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        println!(
            "model {}: {}, {}, {}",
            m.name,
            plural(eqs.states.len(), "state"),
            plural(eqs.outputs.len(), "output"),
            plural(m.params.len(), "parameter")
        );
        println!();
        print!("{}", eqs.to_text());
    }
    Ok(ExitCode::SUCCESS)
}

/// `bgfdi draw`.
pub fn draw(path: &Path, out: &Path, force: bool, derivative: bool, dbg: bool) -> Result<ExitCode> {
    let ext = out
        .extension()
        .and_then(|e| e.to_str())
        .map(|e| e.to_ascii_lowercase());
    let ext = match ext.as_deref() {
        Some("svg") => "svg",
        Some("dot") | Some("gv") => "dot",
        _ => bail!(
            "cannot tell the drawing format from `{}`: use a .svg or .dot file name",
            out.display()
        ),
    };
    files::check_output(out, force)?;
    files::check_distinct(&[("the model", path), ("--out", out)])?;
    let Some(l) = load(path)? else {
        return Ok(ExitCode::from(1));
    };
    let c = if dbg {
        bgfdi_diagnosis::DiagnosticBondGraph::causality_of(&l.model)
    } else {
        causality_for(&l.model, derivative)
    };
    let text = if ext == "svg" {
        bgfdi_draw::svg(&l.model, &c)
    } else {
        bgfdi_draw::dot(&l.model, &c)
    };
    files::write_atomic(out, text.as_bytes(), force)?;
    eprintln!("wrote {}", out.display());
    Ok(ExitCode::SUCCESS)
}
