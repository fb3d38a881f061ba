//! Fault identification (`bgfdi_diagnosis::identify`) on simulated EMA records with 1 %
//! noise: the estimated value, its interval and the onset against what was injected; the
//! candidate that the fit prefers; pairs when no single fault explains the record.

use bgfdi_diagnosis::{
    calibrate, hypotheses_after, identify, CalibrationOptions, Diagnoser, Hypothesis,
    IdentifyOptions, EXPLAINED_RMS,
};
use bgfdi_sim::{SimOptions, Simulator};

fn ema() -> bgfdi_model::Model {
    let p = format!("{}/../../models/ema.bg", env!("CARGO_MANIFEST_DIR"));
    bgfdi_model::parse_model("ema.bg", &std::fs::read_to_string(p).unwrap()).unwrap()
}

/// A noisy record of `faults` (injected together) over 1.5 s at 10 kHz.
fn record(m: &bgfdi_model::Model, faults: &[&str]) -> (Vec<f64>, Vec<Vec<f64>>) {
    record_of(m, faults, 1.5)
}

fn record_of(m: &bgfdi_model::Model, faults: &[&str], t_end: f64) -> (Vec<f64>, Vec<Vec<f64>>) {
    let (m, name) = if faults.len() == 1 {
        (m.clone(), faults[0].to_string())
    } else {
        m.with_combined_fault(faults).unwrap()
    };
    let sim = Simulator::new(&m, Some(&name)).unwrap();
    let run = sim
        .run(&SimOptions {
            t_end,
            rate: 1e4,
            noise: 0.01,
            seed: 21,
            fault: Some(name),
            ..Default::default()
        })
        .unwrap();
    (run.t, run.sensors)
}

/// The DBG's diagnoser of `m` and thresholds from 6 fault-free runs of `t_end` at 10 kHz.
fn calibrated(m: &bgfdi_model::Model, t_end: f64) -> (Diagnoser, bgfdi_diagnosis::Thresholds) {
    let d = Diagnoser::from_model(m, Default::default()).unwrap();
    let cal = CalibrationOptions {
        runs: 6,
        t_end,
        rate: 1e4,
        ..Default::default()
    };
    let th = calibrate(&d, &cal, &|| {}).unwrap();
    (d, th)
}

fn names(list: &[&str]) -> Vec<Hypothesis> {
    list.iter().map(|n| Hypothesis::parameters(&[n])).collect()
}

/// Short circuit (R_w × 0.1 at 1 s): R_w explains the record, U_s and L_w do not; the
/// value is within 0.5 % and its interval holds the truth; the onset within 1 ms.
#[test]
fn a_short_circuit_is_identified_with_its_value_and_onset() {
    let m = ema();
    let (t, y) = record(&m, &["short_circuit"]);
    let id = identify(
        &m,
        &t,
        &y,
        &names(&["U_s", "L_w", "R_w"]),
        &IdentifyOptions::default(),
    )
    .unwrap();
    let best = &id.fits[0];
    assert_eq!(best.name, "R_w", "{id:#?}");
    assert_eq!(id.best, ["R_w"]);
    assert!(id.explained && best.residual_rms < EXPLAINED_RMS);
    let e = &best.estimates[0];
    assert!((e.value - 0.15).abs() < 0.005 * 0.15, "{e:?}");
    assert!(e.ci95[0] <= 0.15 && 0.15 <= e.ci95[1], "{e:?}");
    assert!((best.onset - 1.0).abs() < 1e-3, "onset {}", best.onset);
    // The onset was estimated: it has an interval, and it holds the truth.
    let oc = best.onset_ci95.expect("an estimated onset has an interval");
    assert!(oc[0] <= 1.0 && 1.0 <= oc[1], "{oc:?}");
    assert!(best.converged);
    // The others leave the output error far above the noise.
    for f in &id.fits[1..] {
        assert!(f.residual_rms > 2.0 * best.residual_rms, "{f:?}");
    }
}

/// Jamming (R_fr × 1000): the FSM cannot tell R_fr from M_r, the fit can.
#[test]
fn a_jam_is_told_apart_from_the_rod_mass_by_the_fit() {
    let m = ema();
    let (t, y) = record(&m, &["jamming"]);
    let opts = IdentifyOptions {
        onset: Some(1.0),
        ..Default::default()
    };
    let id = identify(&m, &t, &y, &names(&["M_r", "R_fr"]), &opts).unwrap();
    assert_eq!(id.best, ["R_fr"], "{id:#?}");
    let e = &id.fits[0].estimates[0];
    assert!((e.value / 1e7 - 1.0).abs() < 0.01, "{e:?}");
    assert!(id.fits[1].residual_rms > 10.0, "{:?}", id.fits[1]);
}

/// Short circuit and jam together: no single candidate explains the record, so pairs are
/// fitted, and the injected pair is ranked first with both values.
#[test]
fn a_double_fault_ranks_the_injected_pair_first() {
    let m = ema();
    let (t, y) = record(&m, &["short_circuit", "jamming"]);
    let opts = IdentifyOptions {
        onset: Some(1.0),
        ..Default::default()
    };
    let id = identify(&m, &t, &y, &names(&["R_w", "R_fr", "M_r"]), &opts).unwrap();
    assert!(id.pairs_tried, "{id:#?}");
    let best = &id.fits[0];
    assert_eq!(best.name, "R_w+R_fr", "{id:#?}");
    assert!(id.explained, "{best:?}");
    let v: Vec<f64> = best.estimates.iter().map(|e| e.value).collect();
    assert!(
        (v[0] / 0.15 - 1.0).abs() < 0.01 && (v[1] / 1e7 - 1.0).abs() < 0.01,
        "{v:?}"
    );
}

/// Backlash: the fault mode replaces the screw's spring law; its gap `b_bl` is fitted
/// within that mode. The plant's gap is 0.45 mm, the model's 0.3 mm. The cost is flat
/// and worse than nominal outside ±10 % of the truth, so a local fit from 0.3 mm fails
/// and the scan finds the basin.
#[test]
fn the_backlash_gap_is_estimated_within_the_fault_mode() {
    let m = ema();
    let plant_src = std::fs::read_to_string(format!(
        "{}/../../models/ema.bg",
        env!("CARGO_MANIFEST_DIR")
    ))
    .unwrap()
    .replace("param b_bl  = 0.3e-3 ", "param b_bl  = 0.45e-3");
    let plant = bgfdi_model::parse_model("plant.bg", &plant_src).unwrap();
    assert_eq!(plant.params[plant.param("b_bl").unwrap()].value, 0.45e-3);
    let (t, y) = record(&plant, &["backlash"]);
    let h = Hypothesis {
        mode: Some("backlash".into()),
        parameters: vec!["b_bl".into()],
    };
    let opts = IdentifyOptions {
        onset: Some(1.0),
        ..Default::default()
    };
    let id = identify(&m, &t, &y, &[h], &opts).unwrap();
    let f = &id.fits[0];
    assert_eq!(f.name, "backlash(b_bl)");
    assert!(id.explained, "{f:?}");
    let b = f.estimates[0].value;
    assert!((b / 0.45e-3 - 1.0).abs() < 0.1, "gap {b}");
}

/// After isolation: a disconnection (k_cL and R_cL × 10⁻⁶) is explained by neither
/// parameter alone; the model's fault mode that changes both is a hypothesis of its own,
/// fitted from the mode's values, and it explains the record with k_cL within 1 %. On the
/// CLI's 2 s record: the free-running load's weak spring (0.7 rad/s) needs the second
/// after the fault; from 1.5 s records the estimate is 3 % low (measured, 291 for 300),
/// with an interval that misses the truth.
#[test]
fn isolation_then_the_fault_modes_hypothesis_explains_a_disconnection() {
    let m = ema();
    let (d, th) = calibrated(&m, 2.0);
    let (t, y) = record_of(&m, &["disconnection"], 2.0);
    let (_, dec) = d.evaluate(&t, &y, &th).unwrap();
    let (hyps, sensors) = hypotheses_after(&d, &dec);
    assert_eq!(sensors, ["v_L"]);
    let mode = Hypothesis {
        mode: Some("disconnection".into()),
        parameters: vec!["R_cL".into(), "k_cL".into()],
    };
    assert!(hyps.contains(&mode), "{hyps:?}");
    assert!(
        hyps.contains(&Hypothesis::parameters(&["k_cL"])),
        "{hyps:?}"
    );
    let id = identify(&m, &t, &y, &hyps, &IdentifyOptions::default()).unwrap();
    let best = &id.fits[0];
    assert_eq!(best.name, "disconnection(R_cL+k_cL)", "{id:#?}");
    assert!(id.explained);
    let k = best
        .estimates
        .iter()
        .find(|e| e.parameter == "k_cL")
        .unwrap();
    assert!((k.value / 300.0 - 1.0).abs() < 0.01, "{k:?}");
    for f in &id.fits[1..] {
        assert!(f.residual_rms > 100.0, "{f:?}");
    }
}

/// A 20 % loss of torque constant: `r_omega_m` cannot see it (0.37 N·m against its
/// threshold), so the exact signature match names the winding; the graded ranking keeps
/// K_m among its tied best, and the fit picks K_m, at 0.8 × 0.46 within 0.5 %.
#[test]
fn identification_corrects_the_signature_match_of_a_demagnetization() {
    let m = ema();
    let (d, th) = calibrated(&m, 1.5);
    let (t, y) = record(&m, &["demagnetization"]);
    let (_, dec) = d.evaluate(&t, &y, &th).unwrap();
    assert!(!dec.candidates.iter().any(|c| c == "K_m"), "{dec:?}");
    let (hyps, _) = hypotheses_after(&d, &dec);
    assert!(hyps.contains(&Hypothesis::parameters(&["K_m"])), "{hyps:?}");
    let id = identify(&m, &t, &y, &hyps, &IdentifyOptions::default()).unwrap();
    assert_eq!(id.best, ["K_m"], "{id:#?}");
    let k = id.fits[0].estimates[0].value;
    assert!((k / (0.8 * 0.46) - 1.0).abs() < 0.005, "K_m {k}");
}

/// A record that does not start at t = 0 is refused (fits simulate from the initial
/// state), as is an unknown parameter.
#[test]
fn records_and_parameters_it_cannot_use_are_refused() {
    let m = ema();
    let (t, y) = record(&m, &["short_circuit"]);
    let late: Vec<f64> = t.iter().map(|t| t + 0.5).collect();
    let e = identify(&m, &late, &y, &names(&["R_w"]), &IdentifyOptions::default()).unwrap_err();
    assert!(e.to_string().contains("must start at t = 0"), "{e}");
    let e = identify(&m, &t, &y, &names(&["R_nope"]), &IdentifyOptions::default()).unwrap_err();
    assert!(e.to_string().contains("R_nope"), "{e}");
    // A non-finite sample, named; an onset outside the record.
    let mut bad = y.clone();
    bad[2][100] = f64::NAN;
    let e = identify(&m, &t, &bad, &names(&["R_w"]), &IdentifyOptions::default()).unwrap_err();
    assert!(e.to_string().contains("sensor `v_r`"), "{e}");
    let late = IdentifyOptions {
        onset: Some(9.0),
        ..Default::default()
    };
    let e = identify(&m, &t, &y, &names(&["R_w"]), &late).unwrap_err();
    assert!(e.to_string().contains("onset"), "{e}");
    // A fault mode that faults a sensor is not a parameter hypothesis.
    let h = Hypothesis {
        mode: Some("bias_i_m".into()),
        parameters: vec!["R_w".into()],
    };
    let e = identify(&m, &t, &y, &[h], &IdentifyOptions::default()).unwrap_err();
    assert!(e.to_string().contains("faults a sensor"), "{e}");
    // A closed-loop model: refused up front, with the reason.
    let p = format!(
        "{}/../../models/ema_closed_loop.bg",
        env!("CARGO_MANIFEST_DIR")
    );
    let cl = bgfdi_model::parse_model("cl.bg", &std::fs::read_to_string(p).unwrap()).unwrap();
    let yc = vec![t.iter().map(|_| 0.0).collect::<Vec<f64>>(); cl.sensors.len()];
    let e = identify(&cl, &t, &yc, &names(&["R_fr"]), &IdentifyOptions::default()).unwrap_err();
    assert!(e.to_string().contains("closed-loop"), "{e}");
}
