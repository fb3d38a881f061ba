//! Regression tests of the simulator for defects a hostile test of the `bgfdi` binary
//! found, each named after its bug: events one floating-point step apart, models without
//! storage, signals at a NaN time.

mod common;

use bgfdi_sim::{merge_events, simulate, SimOptions, EVENT_MERGE_TOL};
use common::parse;

/// An RC circuit (tau = R C = 0.1 s) charged by a 1 V step at `0.1 * 3` s, whose resistance
/// doubles at a fault at 0.3 s: the two events are 5.6e-17 s apart.
const RC_TWO_EVENTS: &str = "param R = 1
param C = 0.1
signal on = step(0.1 * 3)
Se U = on
R r = R
C c = C state q
1 loop
U -> loop
loop -> r, c
Df i on loop
fault f at 0.3 { R *= 2 }
";

#[test]
fn bug_events_one_floating_point_step_apart_stop_the_solver() {
    assert_ne!(0.1 * 3.0, 0.3);
    let m = parse("rc.bg", RC_TWO_EVENTS);
    let opts = SimOptions {
        t_end: 1.0,
        rate: 100.0,
        fault: Some("f".into()),
        ..Default::default()
    };
    // It stopped with "Stop time is at the current state time" at t = 0.3.
    let run = simulate(&m, &opts).unwrap_or_else(|e| panic!("{e}"));
    let q = run.column("q").unwrap();
    // Charging from 0.3 s through the doubled resistance: q = C (1 - exp(-(t - 0.3) / (2 R C))).
    for (k, &t) in run.t.iter().enumerate() {
        let exact = if t <= 0.3 {
            0.0
        } else {
            0.1 * (1.0 - (-(t - 0.3) / 0.2f64).exp())
        };
        assert!(
            (q[k] - exact).abs() < 1e-6,
            "t = {t}: q = {} vs {exact}",
            q[k]
        );
    }
    // Without the fault, the step alone.
    let nominal = simulate(
        &m,
        &SimOptions {
            fault: None,
            ..opts
        },
    )
    .unwrap();
    let q = nominal.column("q").unwrap();
    let at_half = 0.1 * (1.0 - (-(0.5 - 0.3) / 0.1f64).exp());
    assert!((q[50] - at_half).abs() < 1e-6, "{} vs {at_half}", q[50]);
}

#[test]
fn bug_merged_fault_event_skips_keep_coenergy() {
    // The fault that keeps co-energy was re-solved only at a segment starting exactly at
    // its time: merged into the step just after it, the state would have been kept.
    let src = "param C = 0.1
param R = 1
signal on = step(0.1 * 3, 0, 1)
Se U = on
R r = R
C c = C state q init 0.1
1 loop
0 n
U -> loop
loop -> r, n
n -> c
De u on n
fault f at 0.3 keep coenergy { C *= 2 }
";
    let m = parse("keep.bg", src);
    let run = simulate(
        &m,
        &SimOptions {
            t_end: 1.0,
            rate: 100.0,
            fault: Some("f".into()),
            ..Default::default()
        },
    )
    .unwrap_or_else(|e| panic!("{e}"));
    let q = run.column("q").unwrap();
    let u = run.column("u").unwrap();
    // Before the fault: charged to 1 V (q = C e = 0.1); after, the effort is kept at 1 V,
    // so the charge doubles.
    assert!((q[29] - 0.1).abs() < 1e-9, "{}", q[29]);
    assert!((q[31] - 0.2).abs() < 1e-6, "{}", q[31]);
    assert!((u[31] - 1.0).abs() < 1e-6, "{}", u[31]);
}

#[test]
fn events_closer_than_the_tolerance_are_merged_into_the_last() {
    let tol = EVENT_MERGE_TOL * 2.0;
    assert_eq!(
        merge_events(
            vec![0.5, 0.3, 0.1 * 3.0, tol / 2.0, 2.0 - tol / 2.0, 1.0, 1.0],
            2.0
        ),
        [0.1 * 3.0, 0.5, 1.0]
    );
    // Clusters are measured from their first event: a chain of close events does not drift.
    let chain: Vec<f64> = (0..10).map(|k| 1.0 + k as f64 * 0.6 * tol).collect();
    let merged = merge_events(chain.clone(), 2.0);
    assert_eq!(merged.len(), 5, "{merged:?}");
    assert_eq!(merge_events(vec![f64::NAN, 0.5], 2.0), [0.5]);
}

#[test]
fn bug_model_without_storage_panics_in_simulate() {
    // "Matrix slicing out of bounds" in nalgebra: a model with no state, with a fault,
    // noise and a table input.
    let src = "param R = 1e3
signal u = table(0: 0, 0.5: 5, 1: 5)
Se U = u
R r = R
1 loop
U -> loop
loop -> r
Df i on loop
fault f at 0.5 { R *= 2 }
";
    let m = parse("z.bg", src);
    for (fault, noise) in [(None, 0.0), (Some("f".to_string()), 0.01)] {
        let run = simulate(
            &m,
            &SimOptions {
                t_end: 1.0,
                rate: 10.0,
                fault: fault.clone(),
                noise,
                ..Default::default()
            },
        )
        .unwrap_or_else(|e| panic!("{e}"));
        assert!(run.states.is_empty() && run.state_names.is_empty());
        let i = &run.sensors_true[0];
        assert_eq!(i.len(), 11);
        // i = u / R, u rising to 5 V at 0.5 s; R doubled from 0.5 s with the fault.
        assert!((i[2] - 0.002).abs() < 1e-15, "{}", i[2]);
        let after = if fault.is_some() { 2.5e-3 } else { 5e-3 };
        assert!((i[8] - after).abs() < 1e-15, "{}", i[8]);
    }
}
