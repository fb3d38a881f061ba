//! `bgfdi identify`: after isolation, estimate the faulty parameters and the onset
//! (`bgfdi_diagnosis::identify`).

use crate::diagnose::{self, ResidualArgs};
use anyhow::{Context, Result};
use bgfdi_diagnosis::{hypotheses_after, identify, Hypothesis, IdentifyOptions};
use std::path::Path;
use std::process::ExitCode;

/// Options of `bgfdi identify`.
pub struct IdentifyArgs<'a> {
    pub model: &'a Path,
    pub measurements: &'a Path,
    pub thresholds: Option<&'a Path>,
    pub parameters: &'a [String],
    pub fault: Option<&'a str>,
    pub onset: Option<f64>,
    pub json: bool,
    pub residual: &'a ResidualArgs,
}

/// `bgfdi identify`.
pub fn run(a: IdentifyArgs) -> Result<ExitCode> {
    if a.parameters.is_empty() && a.thresholds.is_none() {
        crate::usage!("identify needs the candidates: give --thresholds (from `bgfdi calibrate`, to isolate first) or --parameters P1,P2 (to fit those jointly)");
    }
    if !a.parameters.is_empty() && a.thresholds.is_some() {
        crate::usage!("--parameters names the candidates and --thresholds isolates them from the record: give one of them");
    }
    if a.fault.is_some() && a.parameters.is_empty() {
        crate::usage!("--fault fits a fault mode's own parameters: name them with --parameters (e.g. --fault backlash --parameters b_bl)");
    }
    if let Some(t0) = a.onset {
        if !t0.is_finite() || t0 < 0.0 {
            crate::usage!("--onset must be a time >= 0 s, got {t0}");
        }
    }
    let mut paths = vec![("the model", a.model), ("--measurements", a.measurements)];
    paths.extend(a.thresholds.map(|p| ("--thresholds", p)));
    crate::files::check_distinct(&paths)?;
    let Some((l, d)) = diagnose::diagnoser(a.model, a.residual.settings()?, a.residual.extended)?
    else {
        return Ok(ExitCode::from(1));
    };
    let rec = diagnose::load_record(a.measurements, &d)?;
    // The candidates: the named parameters jointly, else what isolation names.
    let mut skipped: Vec<String> = Vec::new();
    let mut isolation = serde_json::Value::Null;
    let candidates: Vec<Hypothesis> = if !a.parameters.is_empty() {
        if let Some(f) = a.fault {
            if l.model.fault(f).is_none() {
                let known: Vec<&str> = l.model.faults.iter().map(|f| f.name.as_str()).collect();
                crate::usage!(
                    "unknown fault mode `{f}`; the model's fault modes are: {}",
                    known.join(", ")
                );
            }
        }
        vec![Hypothesis {
            mode: a.fault.map(str::to_string),
            parameters: a.parameters.to_vec(),
        }]
    } else {
        let th = diagnose::read_thresholds(a.thresholds.expect("checked above"), &d)?;
        th.check_rate(1.0 / rec.h)
            .map_err(|e| anyhow::anyhow!("`{}`: {e}", a.measurements.display()))?;
        let (_, dec) = d
            .evaluate(&rec.t, &rec.y, &th)
            .map_err(|e| anyhow::anyhow!("`{}`: {e}", a.measurements.display()))?;
        isolation = serde_json::json!({
            "coherence": dec.coherence, "candidates": dec.candidates,
            "detection_time": dec.detection_time, "pairs": dec.pairs,
        });
        if dec.coherence.iter().all(|&c| c == 0) {
            let msg = "no residual alarmed: the record is explained by the nominal model, nothing to identify";
            if a.json {
                println!(
                    "{}",
                    serde_json::json!({"onset": null, "best": null, "estimates": [], "isolation": isolation, "note": msg})
                );
            } else {
                println!("{msg}");
            }
            return Ok(ExitCode::SUCCESS);
        }
        let (groups, sensors) = hypotheses_after(&d, &dec);
        skipped = sensors;
        if groups.is_empty() {
            anyhow::bail!(
                "isolation names no parameter to estimate (candidates: {}); a sensor fault is not a parameter: name parameters with --parameters",
                if skipped.is_empty() { "none".to_string() } else { skipped.join(", ") }
            );
        }
        groups
    };
    let opts = IdentifyOptions {
        onset: a.onset,
        ..Default::default()
    };
    let bar = crate::spinner(&format!(
        "fitting {} candidate{}",
        candidates.len(),
        if candidates.len() == 1 { "" } else { "s" }
    ));
    let id = identify(&l.model, &rec.t, &rec.y, &candidates, &opts)
        .with_context(|| format!("identifying from `{}`", a.measurements.display()))?;
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    let best = &id.fits[0];
    let undecided: Vec<&String> = if id.best.len() > 1 {
        id.best.iter().collect()
    } else {
        Vec::new()
    };
    if a.json {
        let v = serde_json::json!({
            "onset": best.onset,
            "best": best.name,
            "undecided": undecided,
            "estimates": best.estimates,
            "residual_rms": best.residual_rms,
            "onset_ci95": best.onset_ci95,
            "explained": id.explained,
            "pairs_tried": id.pairs_tried,
            "nominal_rms": id.nominal_rms,
            "deviation_time": id.deviation_time,
            "fits": id.fits,
            "not_estimated": skipped,
            "isolation": isolation,
        });
        println!("{}", serde_json::to_string_pretty(&v)?);
        return Ok(ExitCode::SUCCESS);
    }
    println!(
        "nominal model: output error {:.3} (noise units){}",
        id.nominal_rms,
        id.deviation_time
            .map(|t| format!(", leaves the noise at {t:.4} s"))
            .unwrap_or_default()
    );
    println!(
        "{:<16} {:>9} {:>12}  estimates (value, nominal, 95 % interval)",
        "candidate", "onset [s]", "output error"
    );
    for f in &id.fits {
        let est: Vec<String> = f
            .estimates
            .iter()
            .map(|e| {
                format!(
                    "{} = {:.5e} (nominal {:.5e}, [{:.4e}, {:.4e}])",
                    e.parameter, e.value, e.nominal, e.ci95[0], e.ci95[1]
                )
            })
            .collect();
        println!(
            "{:<16} {:>9.4} {:>12.4}  {}",
            f.name,
            f.onset,
            f.residual_rms,
            est.join("; ")
        );
    }
    println!("best: {}", id.verdict());
    if !skipped.is_empty() {
        println!(
            "not estimated (sensor faults, not parameters): {}",
            skipped.join(", ")
        );
    }
    Ok(ExitCode::SUCCESS)
}
