//! `bgfdi demo`: the EMA study of the paper, end to end, into a report folder.

use crate::diagnose::{calibrate_thresholds, residual_figure, run_campaign};
use crate::files;
use crate::simulate::sensor_figure;
use anyhow::Result;
use bgfdi_diagnosis::{
    CalibrationOptions, CampaignOptions, Diagnoser, FaultSignatureMatrix, ResidualSettings,
};
use bgfdi_plot::{render, Format};
use bgfdi_structure::{assign_causality, CausalityOptions};
use std::fmt::Write as _;
use std::path::Path;
use std::process::ExitCode;
use std::time::Instant;

/// The paper's Table 1 as shipped in docs/paper/table1.csv (reference data for comparison).
struct PaperRow {
    component: String,
    signature: Vec<u8>,
}

/// The paper's Table 1, if it describes this model: same residuals (by name) and every
/// component of the table present in the derived matrix.
fn read_paper_table(root: &Path, fsm: &FaultSignatureMatrix) -> Option<Vec<PaperRow>> {
    let text = std::fs::read_to_string(root.join("docs/paper/table1.csv")).ok()?;
    let mut lines = text.lines().filter(|l| !l.starts_with('#'));
    let header: Vec<&str> = lines.next()?.split(',').collect();
    if header.len() < 4
        || header[2..header.len() - 2]
            != fsm.residuals.iter().map(|s| s.as_str()).collect::<Vec<_>>()[..]
    {
        return None;
    }
    let mut rows = Vec::new();
    for line in lines {
        let c: Vec<&str> = line.split(',').collect();
        if c.len() < 8 {
            continue;
        }
        rows.push(PaperRow {
            component: c[1].to_string(),
            signature: c[2..6]
                .iter()
                .map(|v| v.trim().parse().unwrap_or(0))
                .collect(),
        });
    }
    Some(rows)
}

fn read_paper_table3(root: &Path) -> Vec<(String, String, String)> {
    let Ok(text) = std::fs::read_to_string(root.join("docs/paper/table3.csv")) else {
        return Vec::new();
    };
    text.lines()
        .filter(|l| !l.starts_with('#'))
        .skip(1)
        .filter_map(|l| {
            let c: Vec<&str> = l.split(',').collect();
            (c.len() == 3).then(|| (c[0].to_string(), c[1].to_string(), c[2].to_string()))
        })
        .collect()
}

fn sig(s: &[u8]) -> String {
    format!(
        "[{}]",
        s.iter()
            .map(|v| v.to_string())
            .collect::<Vec<_>>()
            .join(",")
    )
}

/// The numerical counterpart of the FSM: per component, the smallest change that brings
/// each residual's RMS to its threshold (first order, sensitivities of a nominal run).
fn detectability_table(d: &Diagnoser, th: &bgfdi_diagnosis::Thresholds) -> Result<String> {
    let v = crate::diagnose::numerical_detectability(d, Some(th))?;
    let mut s = String::from("\n### Numerical detectability\n\nStructural detectability is not numerical detectability: the smallest change of each component that brings a residual's RMS over a nominal run to its calibrated threshold (first order: threshold / RMS sensitivity; for a sensor, a constant bias; relative to the nominal value where there is one). A dash: the residual does not respond.\n\n| component | ");
    let res: Vec<String> = d.fsm.residuals.clone();
    s.push_str(&res.join(" | "));
    s.push_str(" |\n|---|");
    s.push_str(&"---|".repeat(res.len()));
    s.push('\n');
    for c in v["components"].as_array().into_iter().flatten() {
        let name = c["name"].as_str().unwrap_or_default();
        let nominal = d
            .model
            .params
            .iter()
            .find(|p| p.name == name)
            .map(|p| p.value.abs())
            .filter(|v| *v > 0.0);
        let _ = write!(s, "| {name} |");
        for x in c["smallest_detectable_change"]
            .as_array()
            .into_iter()
            .flatten()
        {
            match (x.as_f64(), nominal) {
                (Some(x), Some(n)) => {
                    let _ = write!(s, " {:.3} % |", 100.0 * x / n);
                }
                (Some(x), None) => {
                    let _ = write!(s, " {x:.3e} |");
                }
                _ => s.push_str(" – |"),
            }
        }
        s.push('\n');
    }
    Ok(s)
}

/// Markdown comparison of the derived FSM with the paper's, each differing entry with the
/// relation that proves the derived value.
/// The extended residual set's matrix and the relation of each residual it adds
/// (docs/diagnosis.md, section 8): structural, derived from the model like Table 1.
fn extended_section(m: &bgfdi_model::Model) -> String {
    let mut s = String::from("\n## Extended residual set: more residuals than sensors\n\n");
    let (dbg, ext) = match bgfdi_diagnosis::DiagnosticBondGraph::extended(m) {
        Ok(x) => x,
        Err(e) => {
            let _ = writeln!(s, "Not derived: {e}.");
            return s;
        }
    };
    let fsm = FaultSignatureMatrix::derive(m, &dbg);
    let _ = writeln!(
        s,
        "The DBG's residual sinks plus the fewest relations, combining junctions or leaving a sensor out of the inversion, that reach the isolability of all {} candidates, over all residuals and over those that read no integrated state (they see a fault's level as long as it lasts) ({}): {} classes of components. `bgfdi fsm --extended`, `bgfdi dbg --extended`.\n",
        ext.candidates,
        if ext.exact { "a smallest set" } else { "greedy" },
        ext.classes
    );
    for (k, r) in dbg.residuals.iter().enumerate() {
        if r.sources.is_some() {
            let _ = writeln!(s, "```text\n{}\n```\n", dbg.arr_text(k));
        }
    }
    s.push_str(&fsm.to_markdown());
    s
}

/// The closed-loop EMA (models/ema_closed_loop.bg beside the model, docs/diagnosis.md
/// section 10): its FSM, derived like Table 1, and one diagnosed run per fault mode with
/// thresholds calibrated as the open loop's. Empty when the repository has no such model.
fn closed_loop_section(root: &Path, noise: f64, seed: u64) -> Result<String> {
    let path = root.join("models/ema_closed_loop.bg");
    if !path.is_file() {
        return Ok(String::new());
    }
    let Some((l, d)) = crate::diagnose::diagnoser(&path, ResidualSettings::default(), false)?
    else {
        anyhow::bail!(
            "the closed-loop model `{}` does not derive a DBG",
            path.display()
        );
    };
    let m = &l.model;
    let mut s = format!(
        "\n## The closed-loop EMA (`{}`)\n\nThe same plant under position, speed and current control (PI loops reading the *measured* signals) through an averaged H-bridge, with a position sensor and the drive voltage measured (docs/diagnosis.md, section 10). The controller compensates: a fault that the open loop shows in the speed shows here in the control effort, and the matrix below is derived with the rule that a controller's law reads measured values (a leaf of the DBG).\n\n",
        path.display()
    );
    s.push_str(&d.fsm.to_markdown());
    // The default design for every residual: the design search simulates every fault mode
    // of this slower model once more, which would double the section's time.
    let cal = CalibrationOptions {
        noise,
        ..Default::default()
    };
    let th = calibrate_thresholds(&d, &cal)?;
    let _ = write!(
        s,
        "\nOne run per fault mode, noise {} %, seed {seed}, thresholds from {} fault-free runs (default residual design):\n\n| scenario | coherence vector | fault candidates | best ranked | detected after |\n|---|---|---|---|---|\n",
        100.0 * noise,
        cal.runs
    );
    let mut scenarios: Vec<Option<&str>> = vec![None];
    scenarios.extend(m.faults.iter().map(|f| Some(f.name.as_str())));
    for sc in scenarios {
        let run = d
            .simulate(sc, noise, seed, cal.t_end, cal.rate)
            .map_err(|e| anyhow::anyhow!("closed loop, {}: {e}", sc.unwrap_or("normal")))?;
        let (_, dec) = d.evaluate(&run.t, &run.sensors, &th)?;
        let delay = match (dec.detection_time, run.fault_time) {
            (Some(td), Some(tf)) => format!("{:.1} ms", 1e3 * (td - tf)),
            (Some(td), None) => format!("false alarm at {td:.3} s"),
            _ => "-".into(),
        };
        let top = bgfdi_diagnosis::top_candidates(&dec.ranking);
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {delay} |",
            sc.unwrap_or("normal"),
            sig(&dec.coherence),
            if dec.candidates.is_empty() {
                "-".into()
            } else {
                dec.candidates.join(", ")
            },
            if top.is_empty() {
                "-".into()
            } else {
                top.join(", ")
            },
        );
    }
    s.push_str("\nThe rates over 100 seeds per mode are in docs/diagnosis.md, section 10 (`bgfdi campaign models/ema_closed_loop.bg`).\n");
    Ok(s)
}

fn fsm_comparison(d: &Diagnoser, fsm: &FaultSignatureMatrix, paper: &[PaperRow]) -> String {
    let mut s = String::new();
    s.push_str("| component | derived | paper | |\n|---|---|---|---|\n");
    let mut diffs = Vec::new();
    for c in &fsm.components {
        let p = paper.iter().find(|r| r.component == c.name);
        let ps = p.map(|r| sig(&r.signature)).unwrap_or_else(|| "-".into());
        let same = p.map(|r| r.signature == c.signature).unwrap_or(false);
        s.push_str(&format!(
            "| {} | {} | {} | {} |\n",
            c.name,
            sig(&c.signature),
            ps,
            if same { "" } else { "**differs**" }
        ));
        if let Some(p) = p {
            for (k, (a, b)) in c.signature.iter().zip(&p.signature).enumerate() {
                if a != b {
                    diffs.push((c.name.clone(), k, *a, *b));
                }
            }
        }
    }
    let iso: Vec<&str> = fsm
        .components
        .iter()
        .filter(|c| c.isolable)
        .map(|c| c.name.as_str())
        .collect();
    s.push_str(&format!(
        "\nIsolable components (derived): {}.\n",
        if iso.is_empty() {
            "none".to_string()
        } else {
            iso.join(", ")
        }
    ));
    if diffs.is_empty() {
        s.push_str("\nThe derived matrix equals the paper's Table 1 entry by entry.\n");
    } else {
        s.push_str("\nWhere they differ, the derivation stands; the relation evaluated by the residual sink proves each entry:\n\n");
        for (name, k, a, b) in diffs {
            let r = &d.dbg.residuals[k];
            let verb = if a == 1 {
                "contains"
            } else {
                "does not contain"
            };
            s.push_str(&format!(
                "- `{name}` in `{}`: derived {a}, paper {b}. The relation {verb} `{name}`:\n\n  ```text\n  {}\n  ```\n",
                r.name,
                d.dbg.arr_text(k)
            ));
        }
    }
    s
}

/// `bgfdi demo`.
pub fn run(model_path: &Path, out: &Path, runs: usize, force: bool) -> Result<ExitCode> {
    let started = Instant::now();
    if runs > bgfdi_diagnosis::MAX_CAMPAIGN_RUNS {
        crate::usage!(
            "--runs {runs} is more than the {} runs per scenario a campaign allows",
            bgfdi_diagnosis::MAX_CAMPAIGN_RUNS
        );
    }
    let index = out.join("index.md");
    let Some((l, d)) = crate::diagnose::diagnoser(model_path, ResidualSettings::default(), false)?
    else {
        return Ok(ExitCode::from(1));
    };
    // Every file the report writes, checked before any work: none is replaced without
    // --force, and nothing else in the folder is touched.
    let mut outputs: Vec<String> = [
        "index.md",
        "index.html",
        "model.svg",
        "dbg.svg",
        "thresholds.json",
        "campaign.md",
        "campaign.csv",
        "fsm.md",
        "fsm.json",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    for name in std::iter::once("normal").chain(l.model.faults.iter().map(|f| f.name.as_str())) {
        outputs.push(format!("response_{name}.png"));
        outputs.push(format!("residuals_{name}.png"));
    }
    // Built in a staging folder and moved into place at the end: an interrupted or failed
    // run leaves neither a half-built report nor half-replaced files.
    let staged = files::StagedFolder::new(out, &outputs, force)?;
    let m = &l.model;
    let root = model_path
        .parent()
        .and_then(|p| p.parent())
        .unwrap_or(Path::new("."));
    let write = |name: &str, data: &[u8]| staged.write(name, data);
    eprintln!("bgfdi demo: {} -> {}", model_path.display(), out.display());

    // Drawings.
    let c = assign_causality(m, &CausalityOptions::default());
    write("model.svg", bgfdi_draw::svg(m, &c).as_bytes())?;
    write("dbg.svg", bgfdi_draw::svg(m, &d.dbg.causality).as_bytes())?;
    let eqs = bgfdi_equations::derive_equations(m).map_err(|e| anyhow::anyhow!("{e}"))?;

    // Thresholds.
    // As `bgfdi calibrate` does by default: each residual's design chosen by calibration.
    let cal = CalibrationOptions {
        auto_design: true,
        ..Default::default()
    };
    let th = calibrate_thresholds(&d, &cal)?;
    // Every scenario below is evaluated with the designs calibration chose.
    let mut d = d;
    d.adopt(&th)?;
    write(
        "thresholds.json",
        serde_json::to_string_pretty(&th)?.as_bytes(),
    )?;
    eprintln!(
        "  calibrated thresholds from {} runs ({:.1} s)",
        cal.runs,
        started.elapsed().as_secs_f64()
    );

    // Scenarios: responses and residuals.
    let mut scenarios: Vec<Option<String>> = vec![None];
    scenarios.extend(m.faults.iter().map(|f| Some(f.name.clone())));
    let mut table3 = String::from("| scenario | fault injection | coherence vector | fault candidates | detected after | paper: coherence | paper: candidates |\n|---|---|---|---|---|---|---|\n");
    let paper3 = if read_paper_table(root, &d.fsm).is_some() {
        read_paper_table3(root)
    } else {
        Vec::new()
    };
    let mut figures = String::new();
    let mut ident = String::from("| scenario | injected | hypotheses fitted | best | estimate (95 % interval) | onset | output error |\n|---|---|---|---|---|---|---|\n");
    let seed = 1;
    for sc in &scenarios {
        let name = sc.clone().unwrap_or_else(|| "normal".into());
        let run = d
            .simulate(sc.as_deref(), cal.noise, seed, cal.t_end, cal.rate)
            .map_err(|e| anyhow::anyhow!("simulation of {name} failed: {e}"))?;
        let (r, dec) = d.evaluate(&run.t, &run.sensors, &th)?;
        let fig = sensor_figure(&m.name, &run, sc.as_deref());
        write(&format!("response_{name}.png"), &render(&fig, Format::Png)?)?;
        let names: Vec<String> = d.dbg.residuals.iter().map(|x| x.name.clone()).collect();
        let rfig = residual_figure(
            format!("{}: residuals, {name}", m.name),
            &run.t,
            &names,
            &r,
            Some(&th),
            &[],
            run.fault_time,
        );
        write(
            &format!("residuals_{name}.png"),
            &render(&rfig, Format::Png)?,
        )?;
        let injected = sc
            .as_deref()
            .map(|f| d.fault_components(f))
            .unwrap_or_default();
        let delay = match (dec.detection_time, run.fault_time) {
            (Some(td), Some(tf)) => format!("{:.1} ms", 1e3 * (td - tf)),
            (Some(td), None) => format!("false alarm at {td:.3} s"),
            _ => "-".into(),
        };
        let p = paper3.iter().find(|(f, _, _)| *f == name);
        // Identification of every parameter or law fault from the same record (a sensor
        // fault is not a parameter), with the paper's EMA.
        if let Some(f) = sc.as_deref().and_then(|f| m.fault(f)) {
            let sensor = f
                .changes
                .iter()
                .any(|c| matches!(c, bgfdi_model::FaultChange::Sensor { .. }));
            if !sensor && !paper3.is_empty() {
                ident.push_str(&identification_row(&d, f, &run, &dec)?);
            }
        }
        table3.push_str(&format!(
            "| {name} | {} | {} | {} | {delay} | {} | {} |\n",
            if injected.is_empty() {
                "-".into()
            } else {
                injected.join(", ")
            },
            sig(&dec.coherence),
            if dec.candidates.is_empty() {
                "-".into()
            } else {
                dec.candidates.join(", ")
            },
            p.map(|x| format!(
                "[{}]",
                x.1.chars()
                    .map(|c| c.to_string())
                    .collect::<Vec<_>>()
                    .join(",")
            ))
            .unwrap_or_else(|| "-".into()),
            p.map(|x| if x.2.is_empty() {
                "-".to_string()
            } else {
                x.2.replace(' ', ", ")
            })
            .unwrap_or_else(|| "-".into()),
        ));
        let _ = write!(
            figures,
            "### {name}\n\n![response {name}](response_{name}.png)\n\n![residuals {name}](residuals_{name}.png)\n\n"
        );
    }
    eprintln!(
        "  simulated and diagnosed {} scenarios ({:.1} s)",
        scenarios.len(),
        started.elapsed().as_secs_f64()
    );

    // Campaign.
    let co = CampaignOptions {
        runs,
        noise: cal.noise,
        t_end: cal.t_end,
        rate: cal.rate,
        ..Default::default()
    };
    let metrics = if runs > 0 {
        run_campaign(&d, &th, &[], &co)?.0
    } else {
        Vec::new()
    };
    let bgfdi_diagnosis::CampaignTables {
        markdown: cmd,
        csv: ccsv,
    } = bgfdi_diagnosis::campaign_tables(&metrics);
    write("campaign.md", cmd.as_bytes())?;
    write("campaign.csv", ccsv.as_bytes())?;
    write("fsm.md", d.fsm.to_markdown().as_bytes())?;
    write("fsm.json", d.fsm.to_json().as_bytes())?;
    eprintln!(
        "  campaign of {} runs ({:.1} s)",
        runs * scenarios.len(),
        started.elapsed().as_secs_f64()
    );

    // The index.
    let paper = read_paper_table(root, &d.fsm)
        .filter(|p| p.iter().all(|r| d.fsm.component(&r.component).is_some()));
    let mut md = String::new();
    let _ = writeln!(md, "# bgfdi report: {}\n", m.name);
    if let Some(desc) = &m.description {
        let _ = writeln!(md, "{desc}\n");
    }
    let _ = writeln!(
        md,
        "Model `{}` ({} elements and junctions, {} bonds, {} sensors, {} fault modes). Everything below is derived from the model file: causality, equations, the Diagnostic Bond Graph, its relations and the Fault Signature Matrix.\n",
        model_path.display(),
        m.elements.len(),
        m.bonds.len(),
        m.sensors.len(),
        m.faults.len()
    );
    md.push_str(
        "## Behavioural bond graph (integral causality)\n\n![model](model.svg)\n\n```text\n",
    );
    md.push_str(&eqs.to_text());
    md.push_str("```\n\n## Diagnostic Bond Graph\n\nSensors inverted into sources, storage in preferred derivative causality; one residual sink per sensor.\n\n![dbg](dbg.svg)\n\n```text\n");
    for q in &d.dbg.integral {
        let _ = writeln!(
            md,
            "d({})/dt = {}   (stays integral: integrated from measured signals)",
            q.name,
            d.dbg.display(q.rate)
        );
    }
    for k in 0..d.dbg.residuals.len() {
        let _ = writeln!(md, "{}", d.dbg.arr_text(k));
    }
    md.push_str("```\n\n");
    let s = &d.settings;
    let _ = writeln!(
        md,
        "Residuals are evaluated from the measured samples through one shared state-variable filter (cut-off {} Hz, damping {:.3}; delay {:.1} ms), relations with integrated states through an observer-corrected implicit trapezoid (time constant {} s); alarms need {} ms above threshold and are blanked for {:.1} ms after the start and after input steps. Thresholds: {}.\n",
        s.filter_hz,
        s.damping,
        1e3 * s.filter_delay_s(),
        s.observer_tau_s,
        1e3 * th.decision.persistence_s,
        1e3 * s.warmup_s(),
        th.rule
    );
    md.push_str("Per-residual designs chosen by calibration (cut-off, observer time constant, and why):\n\n| residual | filter [Hz] | observer τ [s] | chosen |\n|---|---|---|---|\n");
    for g in &th.designs {
        let _ = writeln!(
            md,
            "| {} | {} | {} | {} |",
            g.residual, g.filter_hz, g.observer_tau_s, g.chosen
        );
    }
    md.push('\n');
    md.push_str("| residual | threshold | largest fault-free excursion |\n|---|---|---|\n");
    for r in &th.residuals {
        let _ = writeln!(
            md,
            "| {} | {:.4e} | {:.4e} |",
            r.name, r.threshold, r.max_excursion
        );
    }
    md.push_str("\n## Fault Signature Matrix (Table 1)\n\n");
    md.push_str(&d.fsm.to_markdown());
    if let Some(p) = &paper {
        md.push_str("\n### Derived against the paper's Table 1\n\n");
        md.push_str(&fsm_comparison(&d, &d.fsm, p));
    }
    md.push_str(&detectability_table(&d, &th)?);
    md.push_str(&extended_section(&l.model));
    let _ = write!(
        md,
        "\n## FDI results (Table 3), noise {} %, seed {seed}\n\n",
        100.0 * cal.noise
    );
    md.push_str(&table3);
    md.push_str("\n### Identification of each fault (`bgfdi identify`, same records)\n\nAfter isolation, each candidate parameter, and each fault mode touching the candidates with its own parameters free, is fitted to the record by output-error Levenberg–Marquardt (Jacobian from the forward sensitivity equations); the onset is fitted with it. Output error in noise units: about 1 when the fit explains the record, at most 2 counts as explained.\n\n");
    md.push_str(&ident);
    if runs > 0 {
        let _ = write!(
            md,
            "\n## Campaign: {runs} seeds per scenario, noise {} %\n\n",
            100.0 * cal.noise
        );
        md.push_str(&cmd);
    }
    // With the paper's EMA only (where its tables are read), as the comparisons above.
    let closed = if paper3.is_empty() {
        String::new()
    } else {
        closed_loop_section(root, cal.noise, seed)?
    };
    if !closed.is_empty() {
        eprintln!(
            "  closed-loop model diagnosed ({:.1} s)",
            started.elapsed().as_secs_f64()
        );
    }
    md.push_str(&closed);
    md.push_str("\n## Responses and residuals (figs 9 to 12 of the paper, for every scenario)\n\n");
    md.push_str(&figures);
    let _ = writeln!(
        md,
        "---\nGenerated by `bgfdi demo` in {:.1} s.",
        started.elapsed().as_secs_f64()
    );
    write("index.md", md.as_bytes())?;
    write("index.html", markdown_to_html(&md, &m.name).as_bytes())?;
    staged.commit()?;
    eprintln!(
        "wrote {} ({:.1} s)",
        index.display(),
        started.elapsed().as_secs_f64()
    );
    Ok(ExitCode::SUCCESS)
}

/// A number with 5 significant digits: plain between 10⁻³ and 10⁵, else in exponent form.
fn sig5(x: f64) -> String {
    if x == 0.0 || !x.is_finite() {
        return format!("{x}");
    }
    let e = x.abs().log10().floor() as i32;
    if (-3..5).contains(&e) {
        format!("{x:.*}", (4 - e).max(0) as usize)
    } else {
        format!("{x:.4e}")
    }
}

/// What a fault mode injects, as values: `R_w × 0.1 = 0.15`.
fn injected_values(m: &bgfdi_model::Model, f: &bgfdi_model::Fault) -> String {
    use bgfdi_model::FaultChange;
    let mut parts = Vec::new();
    for c in &f.changes {
        match c {
            FaultChange::ScaleParam { param, factor } => {
                let p = &m.params[*param];
                parts.push(format!(
                    "{} × {} = {}",
                    p.name,
                    factor,
                    sig5(p.value * factor)
                ));
            }
            FaultChange::SetParam { param, value } => {
                parts.push(format!("{} = {}", m.params[*param].name, sig5(*value)));
            }
            FaultChange::ReplaceLaw { element, .. } => {
                parts.push(format!("law of {}", m.elements[*element].name));
            }
            FaultChange::Sensor { sensor, .. } => {
                parts.push(format!("sensor {}", m.sensors[*sensor].name))
            }
        }
    }
    parts.join("; ")
}

/// One row of the identification table: the hypotheses isolation leaves, fitted to `run`.
fn identification_row(
    d: &bgfdi_diagnosis::Diagnoser,
    f: &bgfdi_model::Fault,
    run: &bgfdi_sim::SimResult,
    dec: &bgfdi_diagnosis::Decision,
) -> Result<String> {
    let (hyps, _) = bgfdi_diagnosis::hypotheses_after(d, dec);
    let injected = injected_values(&d.model, f);
    if hyps.is_empty() {
        return Ok(format!(
            "| {} | {injected} | none | - | - | - | - |\n",
            f.name
        ));
    }
    let names: Vec<String> = hyps.iter().map(|h| h.name()).collect();
    let id = bgfdi_diagnosis::identify(
        &d.model,
        &run.t,
        &run.sensors,
        &hyps,
        &bgfdi_diagnosis::IdentifyOptions::default(),
    )
    .map_err(|e| anyhow::anyhow!("identification of {} failed: {e}", f.name))?;
    let b = &id.fits[0];
    let est: Vec<String> = b
        .estimates
        .iter()
        .map(|e| {
            format!(
                "{} = {} [{}, {}]",
                e.parameter,
                sig5(e.value),
                sig5(e.ci95[0]),
                sig5(e.ci95[1])
            )
        })
        .collect();
    let best = id.verdict();
    Ok(format!(
        "| {} | {injected} | {} | {best} | {} | {:.4} s | {:.2} |\n",
        f.name,
        names.join(", "),
        est.join("; "),
        b.onset,
        b.residual_rms
    ))
}

/// Escape text for HTML element content and double-quoted attribute values.
fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
        .replace('\'', "&#39;")
}

/// A link or image target the report may carry: a relative path or an http(s) address.
/// Anything with another scheme (`javascript:`, `data:`) is dropped.
fn safe_url(url: &str) -> bool {
    match url.find(':') {
        None => true,
        Some(i) => {
            let scheme = url[..i].to_ascii_lowercase();
            url[..i].contains('/') || scheme == "http" || scheme == "https"
        }
    }
}

/// The report's Markdown as a standalone HTML page (pulldown-cmark, CommonMark with
/// tables), so it opens in a browser with no tool. The report quotes user text (the model's
/// description, names, paths), so raw HTML in the Markdown is shown as text, never
/// interpreted, and link and image targets other than relative paths and http(s) are
/// dropped; pulldown-cmark escapes text and attribute values.
fn markdown_to_html(md: &str, title: &str) -> String {
    use pulldown_cmark::{Event, Options, Parser, Tag};
    let events = Parser::new_ext(md, Options::ENABLE_TABLES).map(|ev| match ev {
        Event::Html(h) | Event::InlineHtml(h) => Event::Text(h),
        Event::Start(Tag::Link {
            link_type,
            dest_url,
            title,
            id,
        }) if !safe_url(&dest_url) => Event::Start(Tag::Link {
            link_type,
            dest_url: "".into(),
            title,
            id,
        }),
        Event::Start(Tag::Image {
            link_type,
            dest_url,
            title,
            id,
        }) if !safe_url(&dest_url) => Event::Start(Tag::Image {
            link_type,
            dest_url: "".into(),
            title,
            id,
        }),
        e => e,
    });
    let mut h = format!(
        "<!doctype html>\n<html><head><meta charset=\"utf-8\"><title>bgfdi report: {}</title><style>body{{font-family:sans-serif;max-width:1200px;margin:2em auto;padding:0 1em;color:#222}}table{{border-collapse:collapse;margin:1em 0}}td,th{{border:1px solid #ccc;padding:3px 8px;text-align:left}}pre{{background:#f6f8fa;padding:1em;overflow-x:auto}}img{{max-width:100%}}code{{background:#f3f3f3}}</style></head><body>\n",
        esc(title)
    );
    pulldown_cmark::html::push_html(&mut h, events);
    h.push_str("</body></html>\n");
    h
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A hostile model description must not become markup: found by the hostile pass
    /// (`"a" onerror="..."` in an image's alt text, and `![a)](b)`, which panicked the
    /// hand-written converter).
    #[test]
    fn hostile_descriptions_are_text_in_the_html_report() {
        for desc in [
            "![a\" onerror=\"alert(1)\" x=\"](x.png)",
            "![a)](b)",
            "<script>alert(1)</script>",
            "<img src=x onerror=alert(1)>",
            "[click](javascript:alert(1))",
            "![x](data:text/html,<script>alert(1)</script>)",
            "**`unclosed",
            "| a | b |\n|---|\n| <b onmouseover=alert(1)> |",
        ] {
            let h = markdown_to_html(&format!("# report\n\n{desc}\n"), desc);
            let lower = h.to_ascii_lowercase();
            assert!(!lower.contains("<script"), "{desc}: {h}");
            assert!(!lower.contains("onerror=\""), "{desc}: {h}");
            assert!(!lower.contains("<img src=x"), "{desc}: {h}");
            assert!(!lower.contains("<b onmouseover"), "{desc}: {h}");
            assert!(!lower.contains("href=\"javascript"), "{desc}: {h}");
            assert!(!lower.contains("src=\"data:"), "{desc}: {h}");
        }
    }

    #[test]
    fn report_markdown_keeps_its_tables_images_and_code() {
        let h = markdown_to_html(
            "# T\n\n| a | b |\n|---|---|\n| 1 | `x` |\n\n![m](model.svg)\n\n```text\nq < 1\n```\n",
            "T",
        );
        assert!(h.contains("<table>") && h.contains("<td>1</td>"), "{h}");
        assert!(h.contains("<img src=\"model.svg\" alt=\"m\""), "{h}");
        assert!(h.contains("q &lt; 1"), "{h}");
    }
}
