//! Long campaigns of issue 10, ignored by default (minutes on two cores):
//!
//! ```sh
//! cargo test --release -p bgfdi-diagnosis --test long_campaigns -- --ignored --nocapture
//! ```
//!
//! * EMA, 1 % noise, designs chosen by calibration: 3,000 seeds per fault mode of the
//!   model and 3,000 normal runs; at least 99.9 % correct coherence per fault and no false
//!   alarm. Thresholds from 100 calibration runs: with the default 20 (`margin 1.5 × the
//!   largest excursion`), one normal run in 3,000 alarmed (seed printed by the test when
//!   it happens): the largest of 20 noise excursions is not the tail of 3,000.
//! * Every EMA parameter declared `+- 1%` (R_w `+- 15%`), observer τ = 0.05 s: 200
//!   Monte-Carlo plants (`mismatch`) give no false alarm, and the five faults of Table 3
//!   stay at least 99 % correct.

use bgfdi_diagnosis::{calibrate, campaign, CalibrationOptions, CampaignOptions, Diagnoser};

fn ema() -> String {
    std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../../models/ema.bg")).unwrap()
}

fn report(metrics: &[bgfdi_diagnosis::ScenarioMetrics]) {
    for m in metrics {
        eprintln!(
            "{:<14} runs {:>5}  detected {:>6.2} %  false alarms {:>6.2} %  correct coherence {:>7.3} %  unique {:>6.2} %  among several {:>6.2} %  wrong {:>6.2} %",
            m.scenario,
            m.runs,
            100.0 * m.detection_rate,
            100.0 * m.false_alarm_rate,
            100.0 * m.correct_coherence_rate,
            100.0 * m.correct_unique_rate,
            100.0 * m.correct_among_several_rate,
            100.0 * m.wrong_rate
        );
    }
}

#[test]
#[ignore = "long: 33,000 runs"]
fn ema_three_thousand_seeds_per_fault() {
    let src = ema();
    let model = bgfdi_model::parse_model("ema.bg", &src).unwrap();
    let d = Diagnoser::new(&model, &src, Default::default()).unwrap();
    let th = calibrate(
        &d,
        &CalibrationOptions {
            auto_design: true,
            runs: 100,
            ..Default::default()
        },
        &|| {},
    )
    .unwrap();
    let mut scenarios: Vec<Option<String>> = vec![None];
    scenarios.extend(model.faults.iter().map(|f| Some(f.name.clone())));
    let (metrics, runs) = campaign(
        &d,
        &th,
        &scenarios,
        &CampaignOptions {
            runs: 3000,
            ..Default::default()
        },
        &|| {},
    )
    .unwrap();
    report(&metrics);
    for r in runs
        .iter()
        .filter(|r| r.fault_time.is_none() && r.decision.detection_time.is_some())
    {
        eprintln!(
            "false alarm: seed {} alarms {:?}",
            r.seed, r.decision.alarm_times
        );
    }
    for m in &metrics {
        assert_eq!(m.false_alarm_rate, 0.0, "{}", m.scenario);
        assert!(
            m.correct_coherence_rate >= 0.999,
            "{}: {}",
            m.scenario,
            m.correct_coherence_rate
        );
    }
}

#[test]
#[ignore = "long: 1,200 Monte-Carlo runs"]
fn ema_monte_carlo_plants_within_declared_uncertainty() {
    let src: String = ema()
        .lines()
        .map(|l| {
            if !l.starts_with("param ") || l.starts_with("param b_bl") {
                return l.to_string();
            }
            let pm = if l.starts_with("param R_w ") {
                "15%"
            } else {
                "1%"
            };
            // After the unit (or the value when there is none), before the description.
            match l.find(']') {
                Some(i) => format!("{} +- {pm}{}", &l[..=i], &l[i + 1..]),
                None => l.to_string(),
            }
        })
        .collect::<Vec<_>>()
        .join("\n");
    let model = bgfdi_model::parse_model("ema_uncertain.bg", &src).unwrap();
    assert!(model.params.iter().filter(|p| p.delta() > 0.0).count() >= 15);
    let settings = bgfdi_diagnosis::ResidualSettings {
        observer_tau_s: 0.05,
        ..Default::default()
    };
    let d = Diagnoser::new(&model, &src, settings).unwrap();
    let th = calibrate(&d, &CalibrationOptions::default(), &|| {}).unwrap();
    let scenarios: Vec<Option<String>> = [
        None,
        Some("open_circuit"),
        Some("short_circuit"),
        Some("backlash"),
        Some("jamming"),
        Some("disconnection"),
    ]
    .into_iter()
    .map(|s| s.map(String::from))
    .collect();
    let (metrics, _) = campaign(
        &d,
        &th,
        &scenarios,
        &CampaignOptions {
            runs: 200,
            mismatch: true,
            ..Default::default()
        },
        &|| {},
    )
    .unwrap();
    report(&metrics);
    for m in &metrics {
        assert_eq!(m.false_alarm_rate, 0.0, "{}", m.scenario);
        assert!(
            m.correct_coherence_rate >= 0.99,
            "{}: {}",
            m.scenario,
            m.correct_coherence_rate
        );
    }
}
