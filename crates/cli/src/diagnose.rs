//! Diagnosis commands: `dbg`, `fsm`, `residuals`, `calibrate`, `diagnose`, `campaign`.

use crate::files;
use crate::report::{load, print_diagnostics, Loaded};
use anyhow::{bail, Result};
use bgfdi_diagnosis::{
    calibrate, campaign, parse_record, CalibrationOptions, CampaignOptions, Decision,
    DecisionSettings, Diagnoser, ResidualSettings, RunOutcome, ScenarioMetrics, Thresholds,
};
use bgfdi_plot::{render, Figure, Format, Panel, Series};
use serde_json::json;
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

/// Residual settings given on the command line.
#[derive(Clone, Copy, Debug, clap::Args)]
pub struct ResidualArgs {
    /// Cut-off of the residual filter [Hz] (every signal of a relation passes through it).
    #[arg(long, default_value_t = 100.0)]
    pub filter_hz: f64,
    /// Time constant of the observer that keeps integrated states (a compliance between two
    /// measured velocities) from drifting [s]. Longer: faults stay visible longer and slow
    /// faults show more, but integrated sensor noise grows as its square root.
    #[arg(long, default_value_t = 1.0)]
    pub observer_tau: f64,
    /// Estimate the integrated states at the start of each record (a 2 ms observer during
    /// the warm-up) instead of starting them at rest: for recordings taken mid-run. A fault
    /// already present at the start is then partly absorbed.
    #[arg(long)]
    pub estimate_initial_state: bool,
    /// Use the extended residual set (`bgfdi fsm --extended`): the DBG's residuals plus
    /// relations that combine junctions or leave a sensor out, the fewest that reach the
    /// best isolability the model allows. Thresholds must be calibrated with it too.
    #[arg(long)]
    pub extended: bool,
}

impl ResidualArgs {
    pub fn settings(&self) -> Result<ResidualSettings> {
        if !(self.filter_hz > 0.0 && self.filter_hz.is_finite()) {
            crate::usage!("--filter-hz must be positive, got {}", self.filter_hz);
        }
        if !(self.observer_tau > 0.0 && self.observer_tau.is_finite()) {
            crate::usage!("--observer-tau must be positive, got {}", self.observer_tau);
        }
        Ok(ResidualSettings {
            filter_hz: self.filter_hz,
            observer_tau_s: self.observer_tau,
            estimate_initial_state: self.estimate_initial_state,
            ..Default::default()
        })
    }
}

/// Load a model and derive its diagnoser; `Ok(None)` after printing problems.
pub fn diagnoser(
    path: &Path,
    settings: ResidualSettings,
    extended: bool,
) -> Result<Option<(Loaded, Diagnoser)>> {
    diagnoser_with_faults(path, settings, extended, &[]).map(|o| o.map(|(l, d, _)| (l, d)))
}

/// [`diagnoser`], with the fault modes `faults` (several: injected together) added to the
/// model as one mode, whose name is returned (none for no fault).
pub fn diagnoser_with_faults(
    path: &Path,
    settings: ResidualSettings,
    extended: bool,
    faults: &[String],
) -> Result<Option<(Loaded, Diagnoser, Option<String>)>> {
    let Some(mut l) = load(path)? else {
        return Ok(None);
    };
    let fault = l.inject(faults)?;
    let d = if extended {
        Diagnoser::extended(&l.model, settings)
    } else {
        Diagnoser::from_model(&l.model, settings)
    };
    match d {
        Ok(d) => {
            if !d.dbg.warnings.is_empty() {
                print_diagnostics(&l.model.diagnostics(d.dbg.warnings.clone()));
            }
            Ok(Some((l, d, fault)))
        }
        Err(e) => {
            print_diagnostics(&l.model.diagnostics(e.problems));
            Ok(None)
        }
    }
}

/// `bgfdi dbg`.
pub fn dbg(path: &Path, json_out: bool, extended: bool) -> Result<ExitCode> {
    let Some((l, d)) = diagnoser(path, ResidualSettings::default(), extended)? else {
        return Ok(ExitCode::from(1));
    };
    let m = &l.model;
    let c = &d.dbg.causality;
    // Whether sensor `k` is compared directly, and the residual sink of its junction (in
    // the extended set, when it was selected).
    let direct = |k: usize| c.direct.contains_key(&m.sensors[k].junction);
    let sink_of = |k: usize| {
        d.dbg
            .residuals
            .iter()
            .find(|r| r.origin.parts == [bgfdi_model::SensorId(k)] && r.origin.unused.is_empty())
    };
    let origin_json = |r: &bgfdi_diagnosis::Residual| {
        json!({
            "parts": r.origin.parts.iter().map(|&k| m.sensors[k].name.clone()).collect::<Vec<_>>(),
            "cut": r.origin.cut,
            "unused": r.origin.unused.iter().map(|&k| m.sensors[k].name.clone()).collect::<Vec<_>>(),
        })
    };
    if json_out {
        let mut v = crate::report::causality_json(m, c);
        v["model"] = json!(m.name);
        v["inverted_sensors"] = json!(m
            .sensors
            .iter()
            .map(|s| json!({
                "sensor": s.name,
                "source": if s.kind == bgfdi_model::SensorKind::Df { "SSf" } else { "SSe" },
                "junction": m.elements[s.junction].name,
            }))
            .enumerate()
            .filter(|(k, _)| !direct(*k))
            .map(|(_, v)| v)
            .collect::<Vec<_>>());
        v["direct_sensors"] = json!(m
            .sensors
            .iter()
            .enumerate()
            .filter(|(k, _)| direct(*k))
            .map(|(_, s)| json!({"sensor": s.name, "junction": m.elements[s.junction].name}))
            .collect::<Vec<_>>());
        v["kept_integral"] = json!(d
            .dbg
            .kept_integral
            .iter()
            .map(|(&e, why)| json!({
                "element": m.elements[e].name,
                "why": match why {
                    bgfdi_diagnosis::KeptWhy::Loop => "differential-loop",
                    bgfdi_diagnosis::KeptWhy::NoDerivativeLaw => "no-derivative-law",
                },
            }))
            .collect::<Vec<_>>());
        v["integral_states"] = json!(d.dbg.integral.iter().map(|q| json!({"state": q.name, "element": m.elements[q.element].name, "rate": d.dbg.display(q.rate)})).collect::<Vec<_>>());
        v["residuals"] = json!(d.dbg.residuals.iter().enumerate().map(|(k, r)| {
            let mut e = json!({
                "name": r.name, "sink": r.sink, "direct": r.direct, "junction": m.elements[r.junction].name,
                "arr": d.dbg.display(r.expr), "observer": r.uses_integral, "text": d.dbg.arr_text(k),
            });
            if extended {
                e["origin"] = origin_json(r);
            }
            e
        }).collect::<Vec<_>>());
        if let Some(x) = &d.extension {
            v["extension"] = json!({
                "candidates": x.candidates, "exact": x.exact, "classes": x.classes, "notes": x.notes,
            });
        }
        println!("{}", serde_json::to_string_pretty(&v)?);
        return Ok(ExitCode::SUCCESS);
    }
    println!("Diagnostic Bond Graph of {}: sensors inverted into sources, storage in preferred derivative causality", m.name);
    println!();
    println!("inverted sensors (each a signal source imposing its measured variable, with a residual sink):");
    let sink_text = |k: usize| match sink_of(k) {
        Some(r) => format!("residual sink {} {}", r.sink, r.name),
        None => "residual sink not in the extended set".to_string(),
    };
    for (k, s) in m.sensors.iter().enumerate() {
        if direct(k) {
            continue;
        }
        let src = if s.kind == bgfdi_model::SensorKind::Df {
            "SSf"
        } else {
            "SSe"
        };
        println!(
            "  {:<10} {src} on {:<18} {}",
            s.name,
            m.elements[s.junction].name,
            sink_text(k)
        );
    }
    if (0..m.sensors.len()).any(direct) {
        println!();
        println!("sensors compared directly (the DBG already fixes their variable; residual = measured - computed):");
        for (k, s) in m.sensors.iter().enumerate() {
            if direct(k) {
                println!(
                    "  {:<10} {} on {:<19} {}",
                    s.name,
                    if s.kind == bgfdi_model::SensorKind::Df {
                        "Df"
                    } else {
                        "De"
                    },
                    m.elements[s.junction].name,
                    sink_text(k)
                );
            }
        }
    }
    println!();
    println!("storage causality:");
    for (&e, sc) in &c.storage {
        let el = &m.elements[e];
        let how = match sc {
            bgfdi_structure::StorageCausality::Integral => match d.dbg.kept_integral.get(&e) {
                Some(bgfdi_diagnosis::KeptWhy::Loop) => "integral (kept: derivative causality would put it on a differential loop; its state is integrated)",
                Some(bgfdi_diagnosis::KeptWhy::NoDerivativeLaw) => "integral (kept: its law cannot be inverted for derivative causality; its state is integrated)",
                None if el.kind == bgfdi_model::Kind::I => "integral (forced: its effort is fixed by measured signals; its state is integrated)",
                None => "integral (forced: its flow is fixed by measured signals; its state is integrated)",
            },
            bgfdi_structure::StorageCausality::Derivative => "derivative",
        };
        println!("  {:<3} {:<20} {how}", el.kind.keyword(), el.name);
    }
    if !d.dbg.integral.is_empty() {
        println!();
        println!("integrated states:");
        for i in 0..d.dbg.integral.len() {
            println!("  {}", d.dbg.rate_text(i));
        }
    }
    println!();
    println!("analytical redundancy relations (evaluated numerically from measured signals):");
    for (k, r) in d.dbg.residuals.iter().enumerate() {
        let form = if r.uses_integral {
            "   [observer-corrected integrated states]"
        } else {
            ""
        };
        println!("  {}{form}", d.dbg.arr_text(k));
    }
    if let Some(x) = &d.extension {
        println!();
        println!(
            "extended set: {} residuals chosen from {} candidates with distinct signatures ({}), {} classes of components",
            d.dbg.residuals.len(),
            x.candidates,
            if x.exact { "a smallest set" } else { "greedy, not proven smallest" },
            x.classes
        );
        for r in &d.dbg.residuals {
            let names = |ks: &[bgfdi_model::SensorId]| {
                ks.iter()
                    .map(|&k| m.sensors[k].name.as_str())
                    .collect::<Vec<_>>()
                    .join(", ")
            };
            let mut how = if r.origin.parts.len() > 1 {
                format!(
                    "combines the junctions of {} (eliminating {})",
                    names(&r.origin.parts),
                    r.origin.cut.join(", ")
                )
            } else {
                format!("the residual sink of {}", names(&r.origin.parts))
            };
            if !r.origin.unused.is_empty() {
                how.push_str(&format!(
                    ", in the DBG with {} left out of the inversion (computed from the other sensors)",
                    names(&r.origin.unused)
                ));
            }
            println!("  {:<24} {how}", r.name);
        }
        for n in &x.notes {
            println!("  note: {n}");
        }
    }
    if !d.dbg.unknowns.is_empty() {
        println!();
        println!("algebraic unknowns (solved by Newton's method with every sample):");
        for u in &d.dbg.unknowns {
            println!("  0 = {}    ({})", d.dbg.display(u.residual), u.name);
        }
    }
    Ok(ExitCode::SUCCESS)
}

/// FSM output formats.
#[derive(Copy, Clone, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum FsmFormat {
    Table,
    Markdown,
    Csv,
    Json,
}

/// `bgfdi fsm`.
pub fn fsm(
    path: &Path,
    format: FsmFormat,
    thresholds: Option<&Path>,
    extended: bool,
) -> Result<ExitCode> {
    let Some((_, mut d)) = diagnoser(path, ResidualSettings::default(), extended)? else {
        return Ok(ExitCode::from(1));
    };
    let th = thresholds.map(|p| read_thresholds(p, &d)).transpose()?;
    if let Some(th) = &th {
        d.adopt(th)?;
    }
    let f = &d.fsm;
    match format {
        FsmFormat::Table => print!("{}", f.to_table()),
        FsmFormat::Markdown => print!("{}", f.to_markdown()),
        FsmFormat::Csv => print!("{}", f.to_csv()),
        FsmFormat::Json => {
            if th.is_some() {
                let mut v: serde_json::Value = serde_json::from_str(&f.to_json())?;
                v["numerical"] = numerical_detectability(&d, th.as_ref())?;
                println!("{}", serde_json::to_string_pretty(&v)?);
            } else {
                println!("{}", f.to_json());
            }
        }
    }
    Ok(ExitCode::SUCCESS)
}

/// Per component and residual: RMS sensitivity over a nominal run and, with thresholds,
/// the smallest change that brings the residual's RMS to its threshold.
pub fn numerical_detectability(
    d: &Diagnoser,
    th: Option<&Thresholds>,
) -> Result<serde_json::Value> {
    let (sens, source) = match th {
        Some(th) if !th.sensitivity.is_empty() => (
            th.sensitivity.clone(),
            format!(
                "the thresholds file: a nominal noise-free run of {} s at {} Hz with its designs",
                th.t_end, th.rate
            ),
        ),
        _ => {
            let run = d.simulate(None, 0.0, 0, 2.0, 10_000.0).map_err(|e| {
                anyhow::anyhow!("the nominal run for the sensitivities failed: {e}")
            })?;
            let s = d.sensitivity_rms(&run.t, &run.sensors)?;
            (
                s,
                "a nominal noise-free run of 2 s at 10 kHz, default designs".to_string(),
            )
        }
    };
    let names: Vec<String> = d
        .model
        .params
        .iter()
        .map(|p| p.name.clone())
        .chain(d.model.sensors.iter().map(|s| s.name.clone()))
        .collect();
    let comps: Vec<serde_json::Value> = d
        .fsm
        .components
        .iter()
        .filter_map(|c| {
            let j = names.iter().position(|n| *n == c.name)?;
            let s: Vec<f64> = sens.iter().map(|row| row[j]).collect();
            let smallest: Option<Vec<Option<f64>>> = th.map(|th| {
                s.iter()
                    .zip(&th.residuals)
                    .map(|(sk, r)| (*sk > 0.0).then(|| r.threshold / sk))
                    .collect()
            });
            let any = smallest
                .as_ref()
                .and_then(|v| v.iter().flatten().copied().reduce(f64::min));
            Some(json!({
                "name": c.name,
                "sensitivity_rms": s,
                "smallest_detectable_change": smallest,
                "smallest_detectable_change_any_residual": any,
            }))
        })
        .collect();
    Ok(json!({
        "source": source,
        "unit": "sensitivity: residual unit per parameter unit (a sensor: per unit of a constant bias); change: parameter unit",
        "rule": "smallest detectable change = threshold / RMS sensitivity (first order)",
        "residuals": d.fsm.residuals,
        "components": comps,
    }))
}

pub fn read_thresholds(path: &Path, d: &Diagnoser) -> Result<Thresholds> {
    let text = files::read_text_of(path, "thresholds files")?;
    let parsed = Thresholds::from_json(&text);
    // Thresholds of the other residual set (extended or not) get a hint that says so.
    let other_set = parsed.as_ref().is_ok_and(|th| {
        let mine: Vec<&str> = d.dbg.residuals.iter().map(|r| r.name.as_str()).collect();
        let theirs: Vec<&str> = th.residuals.iter().map(|r| r.name.as_str()).collect();
        theirs != mine && (theirs.starts_with(&mine) || mine.starts_with(&theirs))
    });
    let th = parsed
        .and_then(|th| th.check(d).map(|_| th))
        .map_err(|e| {
            let hint = if other_set && d.extension.is_none() {
                "these thresholds are of the extended residual set: add `--extended`"
            } else if other_set {
                "these thresholds are of the DBG's own residuals: drop `--extended`, or calibrate with it"
            } else {
                "`bgfdi calibrate MODEL --out FILE` writes thresholds for a model"
            };
            anyhow::anyhow!("`{}`: {e}\n  hint: {hint}", path.display())
        })?;
    Ok(th)
}

/// `--goal` of `bgfdi sensors`.
#[derive(Copy, Clone, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum GoalArg {
    Detectable,
    Isolable,
}

/// `bgfdi sensors`.
pub fn sensors(
    path: &Path,
    names: &[String],
    goal: GoalArg,
    extended: bool,
    json_out: bool,
) -> Result<ExitCode> {
    use bgfdi_diagnosis::{candidate_sensors, place_sensors_with, PlacementGoal};
    let Some(l) = load(path)? else {
        return Ok(ExitCode::from(1));
    };
    let m = &l.model;
    let all = candidate_sensors(m);
    let candidates = if names.is_empty() {
        all
    } else {
        let mut v = Vec::new();
        for n in names {
            match all.iter().find(|c| &c.on == n) {
                Some(c) => v.push(c.clone()),
                None => {
                    let junction = m.elements.iter().position(|e| &e.name == n);
                    match junction {
                        Some(j) if matches!(m.elements[j].kind, bgfdi_model::Kind::Zero | bgfdi_model::Kind::One) => {
                            crate::usage!("--candidates: junction `{n}` already has the sensor it could get")
                        }
                        Some(_) => crate::usage!("--candidates: `{n}` is not a 0- or 1-junction (a De goes on a 0-junction, a Df on a 1-junction)"),
                        None => crate::usage!(
                            "--candidates: no junction `{n}` in the model (junctions without a sensor: {})",
                            all.iter().map(|c| c.on.as_str()).collect::<Vec<_>>().join(", ")
                        ),
                    }
                }
            }
        }
        v
    };
    let g = match goal {
        GoalArg::Detectable => PlacementGoal::Detectable,
        GoalArg::Isolable => PlacementGoal::Isolable,
    };
    let pb = progress_bar(bgfdi_diagnosis::MAX_EVALUATIONS, "sensor sets");
    let tick = || {
        if let Some(pb) = &pb {
            pb.inc(1);
        }
    };
    let p = match place_sensors_with(m, &candidates, g, extended, &tick) {
        Ok(p) => p,
        Err(e) => {
            print_diagnostics(&m.diagnostics(e.problems));
            return Ok(ExitCode::from(1));
        }
    };
    if let Some(pb) = pb {
        pb.finish_and_clear();
    }
    if json_out {
        println!(
            "{}",
            serde_json::to_string_pretty(&json!({
                "model": m.name,
                "goal": match goal { GoalArg::Detectable => "detectable", GoalArg::Isolable => "isolable" },
                "residuals": if extended { "extended" } else { "dbg" },
                "candidates": candidates,
                "added": p.added,
                "before": p.before,
                "after": p.after,
                "all_candidates": p.all,
                "exact": p.exact,
                "evaluated": p.evaluated,
            }))?
        );
        return Ok(ExitCode::SUCCESS);
    }
    let list = |v: &[String]| {
        if v.is_empty() {
            "none".to_string()
        } else {
            v.join(", ")
        }
    };
    println!(
        "sensor placement for {} ({} candidates, judged by the {} residuals, goal: {})",
        m.name,
        candidates.len(),
        if extended {
            "extended set of"
        } else {
            "DBG's own"
        },
        match goal {
            GoalArg::Detectable => "every component detectable",
            GoalArg::Isolable => "isolable as far as the candidates allow",
        },
    );
    println!();
    if p.added.is_empty() {
        println!("add nothing: the model's sensors already reach it");
    } else {
        println!(
            "add {} sensor{}:",
            p.added.len(),
            if p.added.len() == 1 { "" } else { "s" }
        );
        for c in &p.added {
            let kind = match c.kind {
                bgfdi_model::SensorKind::De => "De",
                bgfdi_model::SensorKind::Df => "Df",
            };
            println!("  {kind} {} on {}", c.name, c.on);
        }
    }
    println!();
    for (what, s) in [
        ("now", &p.before),
        ("with them", &p.after),
        ("with every candidate", &p.all),
    ] {
        println!(
            "{what:<21} {} classes; isolable: {}; undetectable: {}",
            s.classes,
            list(&s.isolable),
            list(&s.undetectable)
        );
    }
    println!();
    println!(
        "{} ({} sensor sets evaluated)",
        if p.exact {
            "a smallest set: exhaustive search"
        } else {
            "greedy search (more than 1,024 sets): not proven smallest"
        },
        p.evaluated
    );
    Ok(ExitCode::SUCCESS)
}

fn progress_bar(n: usize, what: &str) -> Option<indicatif::ProgressBar> {
    if !std::io::stderr().is_terminal() {
        return None;
    }
    let pb = indicatif::ProgressBar::new(n as u64);
    pb.set_style(
        indicatif::ProgressStyle::with_template(&format!(
            "{{spinner}} {what} [{{bar:40}}] {{pos}}/{{len}} ({{elapsed}}, eta {{eta}})"
        ))
        .expect("valid template")
        .progress_chars("=> "),
    );
    Some(pb)
}

/// Calibrate thresholds (shared by `calibrate`, `diagnose` and `campaign` when no file is
/// given).
pub fn calibrate_thresholds(d: &Diagnoser, o: &CalibrationOptions) -> Result<Thresholds> {
    let pb = progress_bar(o.runs, "calibrating");
    let tick = || {
        if let Some(p) = &pb {
            p.inc(1);
        }
    };
    let th = calibrate(d, o, &tick).map_err(|e| anyhow::anyhow!("calibration failed: {e}"))?;
    if let Some(p) = pb {
        p.finish_and_clear();
    }
    Ok(th)
}

/// Options shared by the calibration paths.
#[derive(Clone, Debug, clap::Args)]
pub struct CalArgs {
    /// Number of fault-free noisy runs for the calibration (when no --thresholds file is
    /// given; `bgfdi calibrate` takes --runs).
    /// [default: 20]
    #[arg(long = "cal-runs", id = "cal_runs")]
    pub runs: Option<usize>,
    /// Threshold = margin × largest fault-free excursion [default: 1.5]. A calibration
    /// setting: refused with --thresholds, whose file fixes it.
    #[arg(long)]
    pub margin: Option<f64>,
    /// A residual must stay above its threshold this long to alarm [s] [default: 0.002].
    /// A calibration setting: refused with --thresholds, whose file fixes it.
    #[arg(long)]
    pub persistence: Option<f64>,
    /// How each residual's filter cut-off and observer time constant are chosen: `auto`
    /// tries cut-offs f, f/4, f/20 (f = --filter-hz) and time constants τ, τ/4, τ/20 and
    /// keeps, per residual, the fastest design whose weakest expected fault mode reaches 4
    /// times the threshold without a fault mode outside its signature reaching a quarter of it
    /// (else the best ratio); it simulates one noise-free run per fault mode. `default`
    /// uses --filter-hz and --observer-tau for every residual.
    /// [default: auto]
    #[arg(long, value_enum)]
    pub design: Option<DesignArg>,
    /// Fix one residual's design, `NAME=FILTER_HZ:TAU_S`, e.g. `r_i_m=5:1` (repeatable;
    /// not searched).
    #[arg(long = "residual-design", value_name = "NAME=HZ:S")]
    pub residual_design: Vec<String>,
}

impl CalArgs {
    /// The number of calibration runs (`--cal-runs`, or `calibrate --runs`; default 20).
    pub fn runs(&self) -> usize {
        self.runs.unwrap_or(bgfdi_diagnosis::DEFAULT_CAL_RUNS)
    }

    /// With a thresholds file, the calibration settings are the file's: an option that
    /// would change them is refused rather than silently ignored.
    pub fn refuse_with_thresholds(&self) -> Result<()> {
        for (flag, given) in [
            ("--margin", self.margin.is_some()),
            ("--persistence", self.persistence.is_some()),
            ("--residual-design", !self.residual_design.is_empty()),
            ("--cal-runs", self.runs.is_some()),
            ("--design", self.design.is_some()),
        ] {
            if given {
                crate::usage!("{flag} is a calibration setting, and --thresholds gives a calibrated file that fixes it: drop {flag}, or recalibrate with it (`bgfdi calibrate ... {flag} ...`)");
            }
        }
        Ok(())
    }
}

/// How residual designs are chosen at calibration.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum DesignArg {
    Auto,
    Default,
}

/// A library option refused, as a usage error naming the flag that set it.
fn option_usage(e: bgfdi_diagnosis::OptionError) -> anyhow::Error {
    let flag = match e.field {
        "runs" => "--runs",
        "margin" => "--margin",
        "persistence_s" => "--persistence",
        "noise" => "--noise",
        "fixed" => "--residual-design",
        "scenarios" => "--fault",
        other => other,
    };
    anyhow::Error::new(crate::UsageError(format!("{flag} {}", e.message)))
}

/// The calibration options of the flags (the library's defaults where a flag is not
/// given), checked by the library ([`CalibrationOptions::validate`]).
fn cal_options(c: &CalArgs, noise: f64, t_end: f64, rate: f64) -> Result<CalibrationOptions> {
    let defaults = CalibrationOptions::default();
    let o = CalibrationOptions {
        runs: c.runs(),
        noise,
        t_end,
        rate,
        margin: c.margin.unwrap_or(defaults.margin),
        decision: DecisionSettings {
            persistence_s: c.persistence.unwrap_or(defaults.decision.persistence_s),
        },
        auto_design: c.design.unwrap_or(DesignArg::Auto) == DesignArg::Auto,
        fixed: c
            .residual_design
            .iter()
            .map(|s| parse_design(s))
            .collect::<Result<_>>()?,
        ..defaults
    };
    o.validate().map_err(option_usage)?;
    Ok(o)
}

/// `NAME=FILTER_HZ:TAU_S`.
fn parse_design(s: &str) -> Result<(String, f64, f64)> {
    let bad = || {
        anyhow::anyhow!(
            "--residual-design `{s}`: write NAME=FILTER_HZ:TAU_S with a positive cut-off and time constant, e.g. r_i_m=5:1"
        )
    };
    let (name, rest) = s.split_once('=').ok_or_else(bad)?;
    let (f, tau) = rest.split_once(':').ok_or_else(bad)?;
    let f: f64 = f.trim().parse().map_err(|_| bad())?;
    let tau: f64 = tau.trim().parse().map_err(|_| bad())?;
    if !(f > 0.0 && f.is_finite() && tau > 0.0 && tau.is_finite()) || name.trim().is_empty() {
        return Err(bad());
    }
    Ok((name.trim().to_string(), f, tau))
}

/// `bgfdi calibrate`.
#[allow(clippy::too_many_arguments)]
pub fn calibrate_cmd(
    path: &Path,
    ra: &ResidualArgs,
    ca: &CalArgs,
    noise: f64,
    t_end: f64,
    rate: f64,
    out: &Path,
    force: bool,
) -> Result<ExitCode> {
    files::check_output(out, force)?;
    files::check_distinct(&[("the model", path), ("--out", out)])?;
    let Some((l, d)) = diagnoser(path, ra.settings()?, ra.extended)? else {
        return Ok(ExitCode::from(1));
    };
    crate::check_run_size(
        "calibration",
        ca.runs() + d.model.faults.len(),
        t_end,
        rate,
        crate::sample_columns(&l.model),
        1.0,
        crate::allow_large(),
    )?;
    let th = calibrate_thresholds(&d, &cal_options(ca, noise, t_end, rate)?)?;
    files::write_atomic(out, serde_json::to_string_pretty(&th)?.as_bytes(), force)?;
    if th.sensitivity.is_empty() {
        eprintln!(
            "  sensitivities: not available (the DBG solves numeric unknowns): graded isolation uses the signatures alone, and adaptive thresholds are refused"
        );
    }
    for g in &th.designs {
        eprintln!(
            "  design {:<12} filter {} Hz, observer {} s  ({})",
            g.residual, g.filter_hz, g.observer_tau_s, g.chosen
        );
    }
    for n in &th.sensor_noise {
        eprintln!(
            "  sensor {:<12} noise sigma {:.4e} ({})",
            n.sensor, n.sigma, n.source
        );
    }
    for r in &th.residuals {
        eprintln!(
            "  {:<12} threshold {:.4e} (largest fault-free |r| {:.4e})",
            r.name, r.threshold, r.max_excursion
        );
    }
    eprintln!("wrote {} ({})", out.display(), th.rule);
    Ok(ExitCode::SUCCESS)
}

/// Residual plot: one panel per residual with its thresholds, the fault time marked.
/// `adaptive`, when not empty, holds `±(threshold + band)` per residual and sample (the
/// adaptive thresholds of declared parameter uncertainty), drawn as two curves.
pub fn residual_figure<'a>(
    title: String,
    t: &'a [f64],
    names: &[String],
    r: &'a [Vec<f64>],
    thresholds: Option<&Thresholds>,
    adaptive: &'a [(Vec<f64>, Vec<f64>)],
    fault_time: Option<f64>,
) -> Figure<'a> {
    let panels = names
        .iter()
        .enumerate()
        .map(|(k, n)| {
            let mut series = vec![Series::new(n.clone(), &r[k])];
            if let Some((up, down)) = adaptive.get(k) {
                series.push(Series::new("adaptive threshold", up));
                series.push(Series::new("-adaptive threshold", down));
            }
            Panel {
                title: n.clone(),
                series,
                hlines: thresholds
                    .map(|th| vec![(th.residuals[k].threshold, "threshold".to_string())])
                    .unwrap_or_default(),
            }
        })
        .collect();
    Figure {
        title,
        t,
        panels,
        vlines: fault_time
            .map(|t| vec![(t, format!("fault at {t} s"))])
            .unwrap_or_default(),
    }
}

fn plot_format(path: &Path) -> Result<Format> {
    let ext = path.extension().and_then(|e| e.to_str()).unwrap_or("");
    match Format::from_extension(ext) {
        Some(f) => Ok(f),
        None => bail!(
            "cannot tell the plot format from `{}`: use .svg or .png",
            path.display()
        ),
    }
}

fn write_plot(path: &Path, fig: &Figure, force: bool) -> Result<()> {
    files::write_atomic(path, &render(fig, plot_format(path)?)?, force)
}

/// A measurement record: Parquet for a `.parquet` file, CSV otherwise.
pub fn load_record(path: &Path, d: &Diagnoser) -> Result<bgfdi_diagnosis::Record> {
    let names: Vec<String> = d.model.sensors.iter().map(|s| s.name.clone()).collect();
    let (lo, hi) = (d.settings.min_rate_hz(), d.settings.max_rate_hz());
    let record = if bgfdi_sim::table::is_parquet(path) {
        bgfdi_diagnosis::parse_record_parquet(files::read_bytes(path)?, &names, lo, hi)
    } else {
        parse_record(
            &files::read_text_of(path, "measurement files")?,
            &names,
            lo,
            hi,
        )
    };
    record.map_err(|e| anyhow::anyhow!("`{}`: {e}", path.display()))
}

/// `bgfdi residuals`.
pub fn residuals_cmd(
    path: &Path,
    ra: &ResidualArgs,
    measurements: &Path,
    out: &Path,
    plot: Option<&Path>,
    thresholds: Option<&Path>,
    force: bool,
) -> Result<ExitCode> {
    for p in std::iter::once(out).chain(plot) {
        files::check_output(p, force)?;
    }
    let mut paths = vec![
        ("the model", path),
        ("--measurements", measurements),
        ("--out", out),
    ];
    paths.extend(plot.map(|p| ("--plot", p)));
    paths.extend(thresholds.map(|p| ("--thresholds", p)));
    files::check_distinct(&paths)?;
    if let Some(p) = plot {
        plot_format(p)?;
    }
    let Some((l, d)) = diagnoser(path, ra.settings()?, ra.extended)? else {
        return Ok(ExitCode::from(1));
    };
    let rec = load_record(measurements, &d)?;
    let th = thresholds.map(|p| read_thresholds(p, &d)).transpose()?;
    let mut d = d;
    if let Some(th) = &th {
        th.check_rate(1.0 / rec.h)
            .map_err(|e| anyhow::anyhow!("`{}`: {e}", measurements.display()))?;
        d.adopt(th)?;
    }
    let (r, bands) = d.residuals_and_bands(&rec.t, &rec.y)?;
    let adaptive = adaptive_curves(&d, th.as_ref(), &bands);
    let names: Vec<String> = d.dbg.residuals.iter().map(|x| x.name.clone()).collect();
    crate::check_finite_table(
        &format!("the residuals of `{}`", measurements.display()),
        &rec.t,
        names
            .iter()
            .map(String::as_str)
            .zip(r.iter().map(Vec::as_slice)),
    )?;
    let header: Vec<&str> = names.iter().map(String::as_str).collect();
    let cols: Vec<&[f64]> = r.iter().map(Vec::as_slice).collect();
    files::write_atomic_with(out, force, &mut |w| {
        bgfdi_sim::table::write_for_path(out, w, &header, &rec.t, &cols)
    })?;
    eprintln!(
        "wrote {} ({} samples, filter {} Hz, delay {:.1} ms, warm-up {:.1} ms)",
        out.display(),
        rec.t.len(),
        d.settings.filter_hz,
        1e3 * d.settings.filter_delay_s(),
        1e3 * d.settings.warmup_s()
    );
    if let Some(p) = plot {
        let fig = residual_figure(
            format!("{}: residuals of {}", l.model.name, measurements.display()),
            &rec.t,
            &names,
            &r,
            th.as_ref(),
            &adaptive,
            None,
        );
        write_plot(p, &fig, force)?;
        eprintln!("wrote {}", p.display());
    }
    Ok(ExitCode::SUCCESS)
}

/// `±(threshold + band)` per residual when uncertainties are declared and thresholds are
/// known; empty otherwise.
fn adaptive_curves(
    d: &Diagnoser,
    th: Option<&Thresholds>,
    bands: &[Vec<f64>],
) -> Vec<(Vec<f64>, Vec<f64>)> {
    let Some(th) = th else {
        return Vec::new();
    };
    if !d.uncertain() {
        return Vec::new();
    }
    bands
        .iter()
        .zip(&th.residuals)
        .map(|(b, r)| {
            let up: Vec<f64> = b.iter().map(|v| r.threshold + v).collect();
            let down = up.iter().map(|v| -v).collect();
            (up, down)
        })
        .collect()
}

/// Output formats of `diagnose`.
#[derive(Copy, Clone, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum DiagFormat {
    Text,
    Json,
}

/// `bgfdi diagnose`.
#[allow(clippy::too_many_arguments)]
pub fn diagnose_cmd(
    path: &Path,
    ra: &ResidualArgs,
    ca: &CalArgs,
    faults: &[String],
    noise: Option<f64>,
    seed: Option<u64>,
    t_end: Option<f64>,
    rate: Option<f64>,
    thresholds: Option<&Path>,
    measurements: Option<&Path>,
    format: DiagFormat,
    plot: Option<&Path>,
    force: bool,
) -> Result<ExitCode> {
    if let Some(p) = plot {
        files::check_output(p, force)?;
        plot_format(p)?;
        let mut paths = vec![("the model", path), ("--plot", p)];
        paths.extend(measurements.map(|m| ("--measurements", m)));
        paths.extend(thresholds.map(|m| ("--thresholds", m)));
        files::check_distinct(&paths)?;
    }
    if measurements.is_some() && !faults.is_empty() {
        crate::usage!(
            "--fault simulates a fault; --measurements diagnoses a recorded file: give one of them"
        );
    }
    if thresholds.is_some() {
        ca.refuse_with_thresholds()?;
    }
    // Options that would be silently ignored are refused: a record has its own noise, and
    // with a thresholds file nothing is simulated at all.
    if measurements.is_some() {
        if seed.is_some() {
            crate::usage!("--seed draws the noise of a simulated run; --measurements diagnoses a recorded file, which has its own: drop --seed");
        }
        if thresholds.is_some() {
            for (flag, given) in [
                ("--noise", noise.is_some()),
                ("--t-end", t_end.is_some()),
                ("--rate", rate.is_some()),
            ] {
                if given {
                    crate::usage!("{flag} sets the simulated and calibration runs, and with --measurements and --thresholds there are none: drop {flag}");
                }
            }
        }
    }
    let Some((l, d, fault)) = diagnoser_with_faults(path, ra.settings()?, ra.extended, faults)?
    else {
        return Ok(ExitCode::from(1));
    };
    let fault = fault.as_deref();
    if let Some(f) = fault {
        if d.model.fault(f).is_none() {
            let known: Vec<&str> = d.model.faults.iter().map(|f| f.name.as_str()).collect();
            crate::usage!(
                "unknown fault mode `{f}`; the model's fault modes are: {}",
                known.join(", ")
            );
        }
    }
    // A recorded file is read (and refused if bad) before any calibration work.
    let record = measurements.map(|p| load_record(p, &d)).transpose()?;
    if let (Some(rec), Some(p)) = (&record, measurements) {
        d.check_length(&rec.t)
            .map_err(|e| anyhow::anyhow!("`{}`: {e}", p.display()))?;
    }
    // A record sets the rate and length of the calibration runs unless they are given.
    let rate = rate.unwrap_or_else(|| record.as_ref().map_or(10_000.0, |rec| 1.0 / rec.h));
    let t_end = t_end.unwrap_or_else(|| {
        record
            .as_ref()
            .map_or(2.0, |rec| rec.t[rec.t.len() - 1] - rec.t[0])
    });
    let noise = noise.unwrap_or(0.01);
    let seed = seed.unwrap_or(0);
    let rate_of_data = record.as_ref().map_or(rate, |rec| 1.0 / rec.h);
    let runs_held = if thresholds.is_some() {
        1
    } else {
        ca.runs() + 1 + d.model.faults.len()
    };
    crate::check_run_size(
        "diagnose",
        runs_held,
        t_end,
        rate,
        crate::sample_columns(&l.model),
        1.0,
        crate::allow_large(),
    )?;
    let th = match thresholds {
        Some(p) => read_thresholds(p, &d)?,
        None => {
            eprintln!(
                "no --thresholds given: calibrating from {} fault-free runs at {} noise",
                ca.runs(),
                noise.max(0.01)
            );
            calibrate_thresholds(&d, &cal_options(ca, noise.max(0.01), t_end, rate)?)?
        }
    };
    let (t, y, fault_time) = match record {
        Some(rec) => (rec.t, rec.y, None),
        None => {
            let run = d
                .simulate(fault, noise, seed, t_end, rate)
                .map_err(|e| anyhow::anyhow!("simulation failed: {e}"))?;
            (run.t, run.sensors, run.fault_time)
        }
    };
    // Thresholds hold for the sample rate they were calibrated at.
    th.check_rate(rate_of_data)
        .map_err(|e| match (measurements, thresholds) {
            (Some(m), _) => anyhow::anyhow!("`{}`: {e}", m.display()),
            (None, Some(p)) => anyhow::anyhow!("`{}`: {e}", p.display()),
            (None, None) => anyhow::anyhow!("{e}"),
        })?;
    if measurements.is_none() {
        d.check_length(&t)
            .map_err(|e| anyhow::anyhow!("--t-end {t_end}: {e}"))?;
    }
    warn_if_noisier(&d, &th, &y);
    let mut d = d;
    d.adopt(&th)?;
    let (r, bands, dec) = d.evaluate_with_bands(&t, &y, &th)?;
    print_decision(
        &d,
        fault.unwrap_or(if measurements.is_some() {
            "recorded"
        } else {
            "normal"
        }),
        &dec,
        fault_time,
        format,
    )?;
    if let Some(p) = plot {
        let names: Vec<String> = d.dbg.residuals.iter().map(|x| x.name.clone()).collect();
        let title = format!(
            "{}: residuals, {}",
            l.model.name,
            fault.unwrap_or("normal operation")
        );
        let adaptive = adaptive_curves(&d, Some(&th), &bands);
        let fig = residual_figure(title, &t, &names, &r, Some(&th), &adaptive, fault_time);
        write_plot(p, &fig, force)?;
        eprintln!("wrote {}", p.display());
    }
    Ok(ExitCode::SUCCESS)
}

/// Warn about each sensor whose record is noisier than in calibration (white-noise level
/// estimated from second differences, [`bgfdi_diagnosis::estimate_noise`]): the thresholds
/// were not calibrated for it and may raise false alarms.
fn warn_if_noisier(d: &Diagnoser, th: &Thresholds, y: &[Vec<f64>]) {
    for (k, s) in d.model.sensors.iter().enumerate() {
        let Some(cal) = th.sensor_noise.iter().find(|n| n.sensor == s.name) else {
            continue;
        };
        let Some(est) = bgfdi_diagnosis::estimate_noise(&y[k]) else {
            continue;
        };
        if est > 1.5 * cal.sigma && est > 0.0 {
            eprintln!(
                "warning: sensor `{}` is noisier in this record (sigma about {est:.3e}, from its second differences) than in calibration ({:.3e}, {}): the thresholds may give false alarms; recalibrate at this noise (declare `noise {est:.3e}` on the sensor, or raise --noise)",
                s.name, cal.sigma, cal.source
            );
        }
    }
}

fn print_decision(
    d: &Diagnoser,
    fault: &str,
    dec: &Decision,
    fault_time: Option<f64>,
    format: DiagFormat,
) -> Result<()> {
    match format {
        DiagFormat::Json => {
            let v = json!({
                "fault": fault,
                "coherence": dec.coherence,
                "candidates": dec.candidates,
                "detection_time": dec.detection_time,
                "isolation_time": dec.isolation_time,
                "ranking": dec.ranking.iter().map(|r| json!({"name": r.name, "score": r.score, "consistent": r.consistent, "confidence": r.confidence})).collect::<Vec<_>>(),
                "unknown": dec.unknown,
                "pairs": dec.pairs,
                "fault_time": fault_time,
                "residuals": d.dbg.residuals.iter().map(|r| r.name.clone()).collect::<Vec<_>>(),
                "alarm_times": dec.alarm_times,
            });
            println!("{}", serde_json::to_string_pretty(&v)?);
        }
        DiagFormat::Text => {
            println!("scenario:          {fault}");
            let names: Vec<&str> = d.dbg.residuals.iter().map(|r| r.name.as_str()).collect();
            println!("residuals:         [{}]", names.join(", "));
            println!("coherence vector:  {:?}", dec.coherence);
            if dec.candidates.is_empty() {
                println!(
                    "fault candidates:  {}",
                    if dec.coherence.iter().all(|&c| c == 0) {
                        "none (no alarm)"
                    } else {
                        "none (no component has this signature)"
                    }
                );
            } else {
                println!("fault candidates:  {}", dec.candidates.join(", "));
            }
            if !dec.pairs.is_empty() {
                let shown: Vec<String> = dec
                    .pairs
                    .iter()
                    .take(8)
                    .map(|p| format!("{} + {}", p[0], p[1]))
                    .collect();
                let more = dec.pairs.len().saturating_sub(8);
                println!(
                    "double faults:     {}{}",
                    shown.join(", "),
                    if more > 0 {
                        format!(" (and {more} more)")
                    } else {
                        String::new()
                    }
                );
            }
            match dec.detection_time {
                Some(td) => {
                    let delay = fault_time
                        .map(|tf| format!(" ({:+.1} ms after the fault)", 1e3 * (td - tf)))
                        .unwrap_or_default();
                    println!("detected at:       {td:.4} s{delay}");
                }
                None => println!("detected at:       never"),
            }
            match dec.isolation_time {
                Some(ti) if !dec.candidates.is_empty() => {
                    println!("isolated at:       {ti:.4} s")
                }
                Some(ti) => println!("last alarm at:     {ti:.4} s (not isolated: no candidate)"),
                None => {}
            }
            if dec.unknown {
                println!("ranking:           unknown: no single fault fits these alarms");
            } else if !dec.ranking.is_empty() {
                let top: Vec<String> = dec
                    .ranking
                    .iter()
                    .filter(|r| r.consistent)
                    .take(6)
                    .map(|r| format!("{} {:.2} ({:.0} %)", r.name, r.score, 100.0 * r.confidence))
                    .collect();
                println!("ranking:           {}", top.join(", "));
            }
        }
    }
    Ok(())
}

/// Run a campaign over the model's faults (or the given ones) plus normal operation.
pub fn run_campaign(
    d: &Diagnoser,
    th: &Thresholds,
    faults: &[String],
    o: &CampaignOptions,
) -> Result<(Vec<ScenarioMetrics>, Vec<RunOutcome>)> {
    o.validate().map_err(option_usage)?;
    let scenarios = bgfdi_diagnosis::scenarios(&d.model, faults).map_err(option_usage)?;
    let pb = progress_bar(scenarios.len() * o.runs, "campaign");
    let tick = || {
        if let Some(p) = &pb {
            p.inc(1);
        }
    };
    let (metrics, runs) = campaign(d, th, &scenarios, o, &tick)
        .map_err(|e| anyhow::anyhow!("campaign failed: {e}"))?;
    if let Some(p) = pb {
        p.finish_and_clear();
    }
    Ok((metrics, runs))
}

/// `bgfdi campaign`.
#[allow(clippy::too_many_arguments)]
pub fn campaign_cmd(
    path: &Path,
    ra: &ResidualArgs,
    ca: &CalArgs,
    runs: usize,
    noise: f64,
    t_end: f64,
    rate: f64,
    faults: &[String],
    thresholds: Option<&Path>,
    out: Option<&PathBuf>,
    mismatch: bool,
    force: bool,
) -> Result<ExitCode> {
    let options = CampaignOptions {
        runs,
        noise,
        t_end,
        rate,
        mismatch,
        ..Default::default()
    };
    options.validate().map_err(option_usage)?;
    if thresholds.is_some() {
        ca.refuse_with_thresholds()?;
    }
    const OUTPUTS: [&str; 3] = ["campaign.md", "campaign.csv", "runs.csv"];
    let names: Vec<String> = OUTPUTS.iter().map(|s| s.to_string()).collect();
    // Staged before any work: refused here if a file exists without --force.
    let staged = out
        .map(|dir| files::StagedFolder::new(dir, &names, force))
        .transpose()?;
    let Some((l, d)) = diagnoser(path, ra.settings()?, ra.extended)? else {
        return Ok(ExitCode::from(1));
    };
    // Runs in flight at once (one per worker thread), plus the calibration's.
    let held = std::thread::available_parallelism().map_or(1, |n| n.get())
        + if thresholds.is_some() {
            0
        } else {
            ca.runs() + d.model.faults.len()
        };
    crate::check_run_size(
        "the campaign",
        held,
        t_end,
        rate,
        crate::sample_columns(&l.model),
        1.0,
        crate::allow_large(),
    )?;
    bgfdi_diagnosis::scenarios(&d.model, faults).map_err(option_usage)?;
    if mismatch && !d.uncertain() {
        bail!("--mismatch draws each plant's parameters within their declared uncertainty, and `{}` declares none: add `+- 5%` (or an absolute `+- 0.2`) after a parameter's value and unit", path.display());
    }
    if d.uncertain() {
        let declared: Vec<String> = d
            .model
            .params
            .iter()
            .filter(|p| p.delta() > 0.0)
            .map(|p| format!("{} ± {:.3e}", p.name, p.delta()))
            .collect();
        eprintln!(
            "adaptive thresholds from {} declared uncertainties: {}",
            declared.len(),
            declared.join(", ")
        );
    }
    let th = match thresholds {
        Some(p) => read_thresholds(p, &d)?,
        None => calibrate_thresholds(&d, &cal_options(ca, noise, t_end, rate)?)?,
    };
    let started = std::time::Instant::now();
    let (metrics, run_rows) = run_campaign(&d, &th, faults, &options)?;
    let bgfdi_diagnosis::CampaignTables { markdown: md, csv } =
        bgfdi_diagnosis::campaign_tables(&metrics);
    print!("{md}");
    eprintln!(
        "{} runs in {:.2} s",
        runs * (1 + metrics.len() - 1),
        started.elapsed().as_secs_f64()
    );
    if let (Some(dir), Some(staged)) = (out, staged) {
        staged.write("campaign.md", md.as_bytes())?;
        staged.write("campaign.csv", csv.as_bytes())?;
        staged.write(
            "runs.csv",
            bgfdi_diagnosis::runs_csv(&metrics, &run_rows).as_bytes(),
        )?;
        staged.commit()?;
        eprintln!(
            "wrote {0}/campaign.md, {0}/campaign.csv and {0}/runs.csv (one row per run)",
            dir.display()
        );
    }
    Ok(ExitCode::SUCCESS)
}
