//! The policy of calibration and campaign options (defaults, limits, what is refused) and
//! the tables a campaign is reported in: library code, so that a Rust or Python caller gets
//! the same checks and the same tables as the CLI, which only maps its flags onto these.

use crate::{grade, CalibrationOptions, CampaignOptions, Graded, RunOutcome, ScenarioMetrics};
use bgfdi_model::Model;

/// Calibration runs when none are asked for.
pub const DEFAULT_CAL_RUNS: usize = 20;
/// The most calibration runs: the largest excursion converges long before.
pub const MAX_CAL_RUNS: usize = 100_000;
/// The most runs per scenario of a campaign.
pub const MAX_CAMPAIGN_RUNS: usize = 1_000_000;

/// An option refused by a calibration or a campaign, named by its field of
/// [`CalibrationOptions`] or [`CampaignOptions`] (`runs`, `margin`, `persistence_s`, ...);
/// a front end names the flag that set it instead.
///
/// ```
/// let o = bgfdi_diagnosis::CalibrationOptions { margin: 0.5, ..Default::default() };
/// let e = o.validate().unwrap_err();
/// assert_eq!(e.field, "margin");
/// assert_eq!(e.to_string(), "`margin` must be >= 1 (a threshold below the largest fault-free excursion alarms on healthy data), got 0.5");
/// ```
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("`{field}` {message}")]
pub struct OptionError {
    /// The field of the options (or `scenarios` for the scenario list).
    pub field: &'static str,
    /// What is wrong, without the field's name: "must be at least 1, got 0".
    pub message: String,
}

impl miette::Diagnostic for OptionError {
    fn code<'a>(&'a self) -> Option<Box<dyn std::fmt::Display + 'a>> {
        Some(Box::new("bgfdi::options"))
    }
}

fn refuse(field: &'static str, message: String) -> Result<(), OptionError> {
    Err(OptionError { field, message })
}

fn check_noise(noise: f64) -> Result<(), OptionError> {
    if !(noise >= 0.0 && noise.is_finite()) {
        return refuse(
            "noise",
            format!("must be a relative noise level >= 0, got {noise}"),
        );
    }
    Ok(())
}

impl CalibrationOptions {
    /// Refuse options no calibration can use: no run or more than [`MAX_CAL_RUNS`], a
    /// margin below 1 (thresholds below the fault-free excursions), a negative or
    /// non-finite persistence or noise, a fixed design without a name or with a
    /// non-positive cut-off or time constant. [`crate::calibrate`] calls it first.
    pub fn validate(&self) -> Result<(), OptionError> {
        if self.runs == 0 {
            return refuse("runs", "must be at least 1, got 0".into());
        }
        if self.runs > MAX_CAL_RUNS {
            return refuse(
                "runs",
                format!(
                    "is {}, more than the {MAX_CAL_RUNS} calibration runs allowed (the largest excursion converges long before)",
                    self.runs
                ),
            );
        }
        if !(self.margin >= 1.0 && self.margin.is_finite()) {
            return refuse(
                "margin",
                format!(
                    "must be >= 1 (a threshold below the largest fault-free excursion alarms on healthy data), got {}",
                    self.margin
                ),
            );
        }
        let p = self.decision.persistence_s;
        if !(p >= 0.0 && p.is_finite()) {
            return refuse("persistence_s", format!("must be a time >= 0 s, got {p}"));
        }
        check_noise(self.noise)?;
        for (name, f, tau) in &self.fixed {
            if name.trim().is_empty()
                || !(*f > 0.0 && f.is_finite() && *tau > 0.0 && tau.is_finite())
            {
                return refuse(
                    "fixed",
                    format!(
                        "must name a residual and give a positive filter cut-off and time constant, got `{name}` = {f} Hz, {tau} s"
                    ),
                );
            }
        }
        Ok(())
    }
}

impl CampaignOptions {
    /// Refuse options no campaign can use: no run per scenario (every rate would be
    /// 0/0), more than [`MAX_CAMPAIGN_RUNS`], a negative or non-finite noise.
    /// [`crate::campaign`] calls it first.
    pub fn validate(&self) -> Result<(), OptionError> {
        if self.runs == 0 {
            return refuse("runs", "must be at least 1, got 0".into());
        }
        if self.runs > MAX_CAMPAIGN_RUNS {
            return refuse(
                "runs",
                format!(
                    "is {}, more than the {MAX_CAMPAIGN_RUNS} runs per scenario a campaign allows",
                    self.runs
                ),
            );
        }
        check_noise(self.noise)
    }
}

/// The scenarios of a campaign: normal operation (`None`) first, then the fault modes
/// named, or every fault mode of the model when none is. A name the model does not
/// declare, or one given twice (it would be one scenario counted twice), is refused.
///
/// ```
/// # let src = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../../models/ema.bg")).unwrap();
/// let model = bgfdi_model::parse_model("ema.bg", &src).unwrap();
/// let s = bgfdi_diagnosis::scenarios(&model, &["jamming".into()]).unwrap();
/// assert_eq!(s, [None, Some("jamming".to_string())]);
/// assert_eq!(bgfdi_diagnosis::scenarios(&model, &[]).unwrap().len(), 1 + model.faults.len());
/// let e = bgfdi_diagnosis::scenarios(&model, &["jamming".into(), "jamming".into()]).unwrap_err();
/// assert_eq!(e.field, "scenarios");
/// ```
pub fn scenarios(model: &Model, faults: &[String]) -> Result<Vec<Option<String>>, OptionError> {
    let mut seen = std::collections::BTreeSet::new();
    for f in faults {
        if model.fault(f).is_none() {
            let known: Vec<&str> = model.faults.iter().map(|f| f.name.as_str()).collect();
            return Err(OptionError {
                field: "scenarios",
                message: format!(
                    "names the unknown fault mode `{f}`; the model's fault modes are: {}",
                    known.join(", ")
                ),
            });
        }
        if !seen.insert(f.as_str()) {
            return Err(OptionError {
                field: "scenarios",
                message: format!(
                    "names the fault mode `{f}` twice: each fault mode is one scenario, counted once"
                ),
            });
        }
    }
    let mut out: Vec<Option<String>> = vec![None];
    if faults.is_empty() {
        out.extend(model.faults.iter().map(|f| Some(f.name.clone())));
    } else {
        out.extend(faults.iter().map(|f| Some(f.clone())));
    }
    Ok(out)
}

/// The summary of a campaign, one row per scenario, as a Markdown table and as CSV.
#[derive(Clone, Debug, PartialEq)]
pub struct CampaignTables {
    pub markdown: String,
    pub csv: String,
}

/// The campaign's summary tables (`campaign.md`, `campaign.csv`).
pub fn campaign_tables(metrics: &[ScenarioMetrics]) -> CampaignTables {
    let mut md = String::from("| scenario | runs | expected coherence | detection rate | false-alarm rate | mean delay [ms] | worst delay [ms] | correct coherence | correct isolation | ranked: correct, unique | ranked: correct among several | ranked: wrong |\n|---|---|---|---|---|---|---|---|---|---|---|---|\n");
    let mut csv = String::from("scenario,runs,expected_coherence,detection_rate,false_alarm_rate,mean_delay_s,worst_delay_s,correct_coherence_rate,correct_isolation_rate\n");
    let pct = |normal: bool, v: f64| {
        if normal {
            "-".to_string()
        } else {
            format!("{:.0} %", 100.0 * v)
        }
    };
    let ms = |v: Option<f64>| {
        v.map(|x| format!("{:.1}", 1e3 * x))
            .unwrap_or_else(|| "-".into())
    };
    for m in metrics {
        let coh: Vec<String> = m.expected_coherence.iter().map(|c| c.to_string()).collect();
        let normal = m.scenario == "normal";
        md.push_str(&format!(
            "| {} | {} | [{}] | {} | {:.0} % | {} | {} | {:.0} % | {:.0} % | {} | {} | {} |\n",
            m.scenario,
            m.runs,
            coh.join(","),
            pct(normal, m.detection_rate),
            100.0 * m.false_alarm_rate,
            ms(m.mean_delay_s),
            ms(m.worst_delay_s),
            100.0 * m.correct_coherence_rate,
            100.0 * m.correct_isolation_rate,
            pct(normal, m.correct_unique_rate),
            pct(normal, m.correct_among_several_rate),
            pct(normal, m.wrong_rate),
        ));
        csv.push_str(&format!(
            "{},{},{},{},{},{},{},{},{}\n",
            m.scenario,
            m.runs,
            coh.join(""),
            m.detection_rate,
            m.false_alarm_rate,
            m.mean_delay_s.map(|v| v.to_string()).unwrap_or_default(),
            m.worst_delay_s.map(|v| v.to_string()).unwrap_or_default(),
            m.correct_coherence_rate,
            m.correct_isolation_rate
        ));
    }
    CampaignTables { markdown: md, csv }
}

/// `runs.csv`: one row per campaign run — scenario, seed, coherence vector, candidates,
/// detection delay after the fault, whether it alarmed before the fault, whether the run
/// is correct (its coherence vector is the expected one; no alarm for `normal`), the
/// ranking and its grade.
pub fn runs_csv(metrics: &[ScenarioMetrics], runs: &[RunOutcome]) -> String {
    let mut s = String::from(
        "scenario,seed,coherence,candidates,detection_time_s,delay_s,false_alarm,correct,ranking,graded\n",
    );
    for r in runs {
        let Some(m) = metrics.iter().find(|m| m.scenario == r.scenario) else {
            continue;
        };
        let dec = &r.decision;
        let coherence: String = dec.coherence.iter().map(|c| c.to_string()).collect();
        let (delay, false_alarm) = match r.fault_time {
            Some(tf) => (
                dec.alarm_times
                    .iter()
                    .flatten()
                    .copied()
                    .filter(|&a| a >= tf)
                    .reduce(f64::min)
                    .map(|a| format!("{:.6}", a - tf))
                    .unwrap_or_default(),
                dec.alarm_times.iter().flatten().any(|&a| a < tf),
            ),
            None => (String::new(), dec.detection_time.is_some()),
        };
        let correct = match r.fault_time {
            Some(_) => dec.coherence == m.expected_coherence,
            None => dec.detection_time.is_none(),
        };
        let ranking: Vec<String> = dec
            .ranking
            .iter()
            .filter(|c| c.consistent)
            .take(5)
            .map(|c| format!("{}:{:.3}", c.name, c.score))
            .collect();
        let graded = match r.fault_time {
            Some(_) => match grade(&dec.ranking, &m.injected) {
                Graded::CorrectUnique => "correct_unique",
                Graded::CorrectAmongSeveral => "correct_among_several",
                Graded::Wrong => "wrong",
            },
            None => "",
        };
        s.push_str(&format!(
            "{},{},{coherence},{},{},{delay},{false_alarm},{correct},{},{graded}\n",
            r.scenario,
            r.seed,
            dec.candidates.join(";"),
            dec.detection_time
                .map(|t| format!("{t:.6}"))
                .unwrap_or_default(),
            ranking.join(";"),
        ));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Options a calibration refuses, each named by its field; the defaults pass.
    #[test]
    fn calibration_options_refused_by_field() {
        assert_eq!(CalibrationOptions::default().validate(), Ok(()));
        let field = |o: CalibrationOptions| o.validate().unwrap_err().field;
        let d = CalibrationOptions::default;
        assert_eq!(field(CalibrationOptions { runs: 0, ..d() }), "runs");
        assert_eq!(
            field(CalibrationOptions {
                runs: MAX_CAL_RUNS + 1,
                ..d()
            }),
            "runs"
        );
        assert_eq!(
            field(CalibrationOptions {
                margin: f64::NAN,
                ..d()
            }),
            "margin"
        );
        assert_eq!(
            field(CalibrationOptions {
                noise: -0.01,
                ..d()
            }),
            "noise"
        );
        let mut o = d();
        o.decision.persistence_s = f64::INFINITY;
        assert_eq!(field(o), "persistence_s");
        let o = CalibrationOptions {
            fixed: vec![("r_i_m".into(), 5.0, 0.0)],
            ..d()
        };
        assert_eq!(field(o), "fixed");
    }

    fn ema() -> crate::Diagnoser {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../models/ema.bg");
        let src = std::fs::read_to_string(path).unwrap();
        let model = bgfdi_model::parse_model("ema.bg", &src).unwrap();
        crate::Diagnoser::from_model(&model, Default::default()).unwrap()
    }

    /// The library calls refuse bad options themselves (before any run), not only the CLI.
    #[test]
    fn calibrate_and_campaign_refuse_before_running() {
        let d = ema();
        let o = CalibrationOptions {
            runs: 0,
            ..Default::default()
        };
        let e = crate::calibrate(&d, &o, &|| {}).unwrap_err();
        assert!(
            matches!(&e, crate::RunError::Options(o) if o.field == "runs"),
            "{e}"
        );
        let small = CalibrationOptions {
            runs: 1,
            t_end: 1.5,
            rate: 2e3,
            ..Default::default()
        };
        let th = crate::calibrate(&d, &small, &|| {}).unwrap();
        let twice = [
            None,
            Some("jamming".to_string()),
            Some("jamming".to_string()),
        ];
        let e = crate::campaign(&d, &th, &twice, &CampaignOptions::default(), &|| {}).unwrap_err();
        assert!(
            matches!(&e, crate::RunError::Options(o) if o.field == "scenarios"),
            "{e}"
        );
        let e = crate::campaign(
            &d,
            &th,
            &[None],
            &CampaignOptions {
                runs: 0,
                ..Default::default()
            },
            &|| {},
        )
        .unwrap_err();
        assert!(
            matches!(&e, crate::RunError::Options(o) if o.field == "runs"),
            "{e}"
        );
    }

    /// A campaign of zero runs would report 0/0 rates: refused.
    #[test]
    fn campaign_options_refused_by_field() {
        assert_eq!(CampaignOptions::default().validate(), Ok(()));
        let o = CampaignOptions {
            runs: 0,
            ..Default::default()
        };
        assert_eq!(
            o.validate().unwrap_err().to_string(),
            "`runs` must be at least 1, got 0"
        );
        let o = CampaignOptions {
            noise: f64::NAN,
            ..Default::default()
        };
        assert_eq!(o.validate().unwrap_err().field, "noise");
    }
}
