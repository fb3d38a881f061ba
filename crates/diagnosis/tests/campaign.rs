//! Campaign acceptance on the EMA: normal operation and the five fault modes of the paper's
//! Table 3, with thresholds calibrated from 20 fault-free runs (the defaults of
//! `bgfdi calibrate`), at sensor noise 0.01.
//!
//! * `full_campaign_acceptance` (`#[ignore]`, release mode, about 10 s on 2 cores): 100 seeds
//!   per scenario; every fault has the FSM's coherence vector and its components among the
//!   candidates in at least 99 of 100 runs, and normal operation never alarms. Run it with
//!   `cargo test -p bgfdi-diagnosis --release --test campaign -- --ignored --nocapture`.
//! * `quick_campaign`: the same with 5 seeds per scenario (all must be right).
//! * `campaign_outcomes_do_not_depend_on_the_number_of_threads`,
//!   `the_same_seed_gives_bit_identical_residuals`: determinism.
//!
//! The fault modes are named here, not taken from the model: models/ema.bg also has sensor
//! bias faults (tested in `sensor_bias.rs`).

use bgfdi_diagnosis::{
    calibrate, campaign, CalibrationOptions, CampaignOptions, Diagnoser, RunOutcome,
    ScenarioMetrics, Thresholds,
};

/// The fault modes of Table 3.
const TABLE3: [&str; 5] = [
    "open_circuit",
    "short_circuit",
    "backlash",
    "jamming",
    "disconnection",
];

fn diagnoser() -> Diagnoser {
    let src = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../../models/ema.bg"))
        .expect("models/ema.bg");
    let model = bgfdi_model::parse_model("ema.bg", &src)
        .unwrap_or_else(|d| panic!("the EMA does not parse:\n{}", d.render_plain()));
    let d = Diagnoser::new(&model, &src, Default::default()).expect("the EMA has a DBG");
    for f in TABLE3 {
        assert!(
            d.model.fault(f).is_some(),
            "models/ema.bg has no fault `{f}`"
        );
    }
    d
}

/// Thresholds as `bgfdi calibrate` makes them by default: 20 runs of 2 s at noise 0.01.
fn thresholds(d: &Diagnoser) -> Thresholds {
    let o = CalibrationOptions::default();
    assert_eq!((o.runs, o.noise), (20, 0.01));
    calibrate(d, &o, &|| {}).expect("calibration runs")
}

fn scenarios() -> Vec<Option<String>> {
    std::iter::once(None)
        .chain(TABLE3.iter().map(|f| Some(f.to_string())))
        .collect()
}

fn run_campaign(
    d: &Diagnoser,
    th: &Thresholds,
    runs: usize,
) -> (Vec<ScenarioMetrics>, Vec<RunOutcome>) {
    let o = CampaignOptions {
        runs,
        ..Default::default()
    };
    assert_eq!(o.noise, 0.01);
    campaign(d, th, &scenarios(), &o, &|| {}).expect("campaign runs")
}

fn ms(v: Option<f64>) -> String {
    v.map(|x| format!("{:.1}", 1e3 * x))
        .unwrap_or_else(|| "-".into())
}

/// The campaign table, as `bgfdi campaign` prints it (rates in runs out of `runs`).
fn table(m: &[ScenarioMetrics]) -> String {
    let mut s = String::from(
        "| scenario | runs | expected coherence | injected | detected | false alarms | mean delay [ms] | worst delay [ms] | correct coherence | correct isolation |\n|---|---|---|---|---|---|---|---|---|---|\n",
    );
    let n = |rate: f64, runs: usize| format!("{}/{runs}", (rate * runs as f64).round());
    for x in m {
        s.push_str(&format!(
            "| {} | {} | {:?} | {} | {} | {} | {} | {} | {} | {} |\n",
            x.scenario,
            x.runs,
            x.expected_coherence,
            x.injected.join(", "),
            if x.scenario == "normal" {
                "-".into()
            } else {
                n(x.detection_rate, x.runs)
            },
            n(x.false_alarm_rate, x.runs),
            ms(x.mean_delay_s),
            ms(x.worst_delay_s),
            n(x.correct_coherence_rate, x.runs),
            n(x.correct_isolation_rate, x.runs),
        ));
    }
    s
}

/// Every fault: at least `need` of `runs` with the right coherence and isolation; normal
/// operation: no alarm in any run.
fn accept(m: &[ScenarioMetrics], outcomes: &[RunOutcome], runs: usize, need: usize) {
    let t = table(m);
    println!("{t}");
    assert_eq!(m.len(), 6, "{t}");
    let count = |rate: f64, runs: usize| (rate * runs as f64).round() as usize;
    let mut wrong = Vec::new();
    for x in m {
        assert_eq!(x.runs, runs, "{t}");
        if x.scenario == "normal" {
            if count(x.false_alarm_rate, runs) != 0 || count(x.correct_isolation_rate, runs) != runs
            {
                wrong.push(format!("normal operation alarmed:\n{t}"));
            }
            continue;
        }
        assert!(
            !x.injected.is_empty(),
            "{}: no injected component",
            x.scenario
        );
        let coh = count(x.correct_coherence_rate, runs);
        let iso = count(x.correct_isolation_rate, runs);
        if coh < need || iso < need {
            let bad: Vec<String> = outcomes
                .iter()
                .filter(|o| {
                    o.scenario == x.scenario && o.decision.coherence != x.expected_coherence
                })
                .map(|o| {
                    format!(
                        "seed {}: {:?} {:?}",
                        o.seed, o.decision.coherence, o.decision.candidates
                    )
                })
                .collect();
            wrong.push(format!(
                "{}: coherence {coh}/{runs}, isolation {iso}/{runs} (need {need}); expected {:?}, wrong runs: {}",
                x.scenario,
                x.expected_coherence,
                bad.join("; ")
            ));
        }
    }
    assert!(wrong.is_empty(), "{}\n{t}", wrong.join("\n"));
}

#[test]
#[ignore = "100 seeds per scenario: run in release mode with --ignored --nocapture"]
fn full_campaign_acceptance() {
    let d = diagnoser();
    let started = std::time::Instant::now();
    let th = thresholds(&d);
    let cal = started.elapsed();
    let (m, outcomes) = run_campaign(&d, &th, 100);
    println!(
        "calibration (20 runs) {:.2} s, campaign (600 runs) {:.2} s, {} threads",
        cal.as_secs_f64(),
        (started.elapsed() - cal).as_secs_f64(),
        rayon::current_num_threads()
    );
    for r in &th.residuals {
        println!("  {:<10} threshold {:.4e}", r.name, r.threshold);
    }
    accept(&m, &outcomes, 100, 99);
}

#[test]
fn quick_campaign() {
    let d = diagnoser();
    let th = thresholds(&d);
    let (m, outcomes) = run_campaign(&d, &th, 5);
    accept(&m, &outcomes, 5, 5);
}

/// What must not depend on the thread count: every run's seed, scenario and decision.
fn key(o: &[RunOutcome]) -> Vec<String> {
    o.iter()
        .map(|r| {
            format!(
                "{} {} {:?} {:?}",
                r.scenario,
                r.seed,
                r.fault_time,
                serde_json::to_string(&r.decision).unwrap()
            )
        })
        .collect()
}

#[test]
fn campaign_outcomes_do_not_depend_on_the_number_of_threads() {
    let d = diagnoser();
    // Thresholds from a short calibration: enough to make decisions to compare.
    let th = calibrate(
        &d,
        &CalibrationOptions {
            runs: 2,
            t_end: 1.2,
            ..Default::default()
        },
        &|| {},
    )
    .unwrap();
    let o = CampaignOptions {
        runs: 2,
        t_end: 1.2,
        ..Default::default()
    };
    let sc = scenarios();
    let one = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap()
        .install(|| {
            assert_eq!(rayon::current_num_threads(), 1);
            campaign(&d, &th, &sc, &o, &|| {}).unwrap()
        });
    let many = campaign(&d, &th, &sc, &o, &|| {}).unwrap();
    assert_eq!(one.1.len(), 12);
    assert_eq!(key(&one.1), key(&many.1));
    let metrics = |m: &[ScenarioMetrics]| serde_json::to_string(m).unwrap();
    assert_eq!(metrics(&one.0), metrics(&many.0));
    // And the calibration too.
    let o = CalibrationOptions {
        runs: 3,
        t_end: 0.5,
        ..Default::default()
    };
    let a = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap()
        .install(|| calibrate(&d, &o, &|| {}).unwrap());
    let b = calibrate(&d, &o, &|| {}).unwrap();
    assert_eq!(a, b);
}

#[test]
fn the_same_seed_gives_bit_identical_residuals() {
    let d = diagnoser();
    let a = d
        .simulate(Some("backlash"), 0.01, 7, 1.2, 10_000.0)
        .unwrap();
    let b = d
        .simulate(Some("backlash"), 0.01, 7, 1.2, 10_000.0)
        .unwrap();
    let bits = |r: &[Vec<f64>]| -> Vec<Vec<u64>> {
        r.iter()
            .map(|x| x.iter().map(|v| v.to_bits()).collect())
            .collect()
    };
    assert_eq!(bits(&a.sensors), bits(&b.sensors));
    let ra = d.residuals(&a.t, &a.sensors).unwrap();
    let rb = d.residuals(&b.t, &b.sensors).unwrap();
    assert_eq!(bits(&ra), bits(&rb));
    assert!(ra.iter().flatten().all(|v| v.is_finite()));
    // Another seed gives other noise.
    let c = d
        .simulate(Some("backlash"), 0.01, 8, 1.2, 10_000.0)
        .unwrap();
    assert_ne!(bits(&a.sensors), bits(&c.sensors));
}
