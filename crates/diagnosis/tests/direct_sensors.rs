//! Sensors the Diagnostic Bond Graph cannot invert because the causality already fixes their
//! variable — a flow meter on a flow source, a sensor whose variable other inverted sensors
//! fix through a transformer — are compared directly: `r = measured − computed`.
//!
//! Checked against hand derivations (the relation text), the Fault Signature Matrix they
//! give, and simulation: the residual is zero (to the solver's tolerance) without a fault and
//! equals the hand-computed offset with one.

mod common;

use bgfdi_diagnosis::DiagnosticBondGraph;
use common::{at, diagnoser, max_abs, read, residual_index};

#[test]
fn a_flow_meter_on_a_flow_source_is_compared_directly() {
    let src = read("tests/models/two_tank_pump_meter.bg");
    let model = bgfdi_model::parse_model("two_tank_pump_meter.bg", &src).unwrap();
    let dbg = DiagnosticBondGraph::derive(&model).expect("no causal conflict");
    let pumpline = model
        .elements
        .iter()
        .position(|e| e.name == "pumpline")
        .unwrap();
    let q_pump = model.sensor("q_pump").unwrap();
    assert_eq!(
        dbg.causality.direct.get(&pumpline),
        Some(&vec![q_pump]),
        "the pump fixes the flow of `pumpline`"
    );
    assert_eq!(
        dbg.causality.inverted.values().flatten().count(),
        3,
        "p_1, p_2 and q_out are still inverted"
    );
    let r = &dbg.residuals[q_pump.index()];
    assert!(r.direct);
    assert_eq!(r.sink, "Df*", "a flow difference");
    // Hand derivation: the pump imposes Q_p * on on the line; the meter reads it.
    assert_eq!(dbg.arr_text(q_pump.index()), "r_q_pump = q_pump - Q_p * on");
    // The other relations are those of models/two_tank.bg (docs/second-model.md): the pump
    // flow in r_p_1 still comes from the source, not from the meter.
    let k = dbg
        .residuals
        .iter()
        .position(|r| r.name == "r_p_1")
        .unwrap();
    assert_eq!(
        dbg.arr_text(k),
        "r_p_1 = Q_p * on - C_1 * d(p_1)/dt - G_leak * p_1 - (p_1 - p_2) / R_12"
    );
    assert_eq!(dbg.warnings.len(), 1);
    let w = &dbg.warnings[0];
    assert_eq!(w.code, "bgfdi::dbg-direct-sensor");
    assert!(
        w.message.contains("`q_pump`") && w.message.contains("`pumpline`"),
        "{}",
        w.message
    );
    assert_eq!(
        &src[w.span.clone()],
        "q_pump",
        "the warning points at the sensor"
    );
}

#[test]
fn the_pump_meter_makes_pump_wear_isolable_from_a_leak() {
    let base = diagnoser("two_tank.bg", &read("models/two_tank.bg"));
    let with = diagnoser(
        "two_tank_pump_meter.bg",
        &read("tests/models/two_tank_pump_meter.bg"),
    );
    let (q0, l0) = (
        base.fsm.component("Q_p").unwrap(),
        base.fsm.component("G_leak").unwrap(),
    );
    assert_eq!(q0.signature, l0.signature, "without the meter: the same");
    assert!(!q0.isolable && !l0.isolable);
    // Residual order: p_1, p_2, q_out, q_pump (the model's sensor order).
    let (q, l) = (
        with.fsm.component("Q_p").unwrap(),
        with.fsm.component("G_leak").unwrap(),
    );
    assert_eq!(q.signature, [1, 0, 0, 1]);
    assert_eq!(l.signature, [1, 0, 0, 0]);
    assert!(q.isolable, "pump wear is now isolable");
    let meter = with.fsm.component("q_pump").unwrap();
    assert_eq!(meter.signature, [0, 0, 0, 1]);
    assert!(meter.isolable);
}

#[test]
fn the_direct_residual_is_zero_without_a_fault_and_the_flow_deficit_with_pump_wear() {
    let src = read("tests/models/two_tank_pump_meter.bg");
    let d = diagnoser("two_tank_pump_meter.bg", &src);
    let k = residual_index(&d, "r_q_pump");
    let p1 = residual_index(&d, "r_p_1");
    let warm = d.settings.warmup_s();
    let (t_end, rate) = (2.0, 10_000.0);
    let q_p = 1e-4; // Q_p in the model [m^3/s]

    let nominal = d.simulate(None, 0.0, 0, t_end, rate).expect("nominal run");
    let r = d.residuals(&nominal.t, &nominal.sensors).unwrap();
    let floor = max_abs(&nominal.t, &r[k], warm, t_end);
    assert!(
        floor < 1e-9 * q_p,
        "fault-free: r_q_pump = q_pump - Q_p on is zero up to rounding, got {floor:e}"
    );

    // Pump wear at t = 1 s: Q_p *= 0.6. The meter reads 0.6 Q_p, the DBG computes Q_p:
    // r = (0.6 - 1) Q_p = -4e-5 m^3/s once the filter has settled.
    let run = d.simulate(Some("pump_wear"), 0.0, 0, t_end, rate).unwrap();
    let r = d.residuals(&run.t, &run.sensors).unwrap();
    let settled = at(&run.t, &r[k], 1.0 + warm);
    assert!(
        (settled - (-0.4 * q_p)).abs() < 1e-6 * q_p,
        "r_q_pump after pump wear: {settled:e}, expected {:e}",
        -0.4 * q_p
    );
    assert!(
        max_abs(&run.t, &r[k], warm, 1.0) < 1e-9 * q_p,
        "no response before the fault"
    );

    // A leak at tank 1 leaves the pump flow, and so r_q_pump, untouched, while r_p_1 sees it.
    let run = d.simulate(Some("leak_tank1"), 0.0, 0, t_end, rate).unwrap();
    let r = d.residuals(&run.t, &run.sensors).unwrap();
    assert!(max_abs(&run.t, &r[k], warm, t_end) < 1e-9 * q_p);
    let r_p1_floor = max_abs(
        &nominal.t,
        &d.residuals(&nominal.t, &nominal.sensors).unwrap()[p1],
        warm,
        t_end,
    );
    assert!(max_abs(&run.t, &r[p1], 1.0 + warm, t_end) > 100.0 * r_p1_floor.max(1e-12));
}

/// A sensor whose variable another inverted sensor fixes through a transformer.
const TF_PAIR: &str = "\
param m = 2
param C_a = 1e-3
param R_a = 100
param R_b = 50
param I_0 = 0.01
signal on = step(0)
Sf pump = I_0 * on
0 a
C ca = C_a
R ra = R_a
TF t = m
0 b
R rb = R_b
pump -> a
a -> ca, ra, t
t -> b
b -> rb
De y_a on a
De y_b on b
fault ratio at 0.5 { m *= 1.5 }
";

#[test]
fn a_sensor_fixed_through_a_transformer_by_another_sensor_is_compared_directly() {
    let d = diagnoser("tf_pair.bg", TF_PAIR);
    let kb = residual_index(&d, "r_y_b");
    assert!(d.dbg.residuals[kb].direct);
    assert!(!d.dbg.residuals[residual_index(&d, "r_y_a")].direct);
    // TF `t = m` reads e_1 = m e_2: the effort of `b` is y_a / m.
    assert_eq!(d.dbg.arr_text(kb), "r_y_b = y_b - y_a / m");
    let m = d.fsm.component("m").unwrap();
    assert_eq!(m.signature, [1, 1]);
    assert_eq!(d.fsm.component("y_b").unwrap().signature, [0, 1]);

    let (t_end, rate) = (1.0, 10_000.0);
    let warm = d.settings.warmup_s();
    let nominal = d.simulate(None, 0.0, 0, t_end, rate).unwrap();
    let r = d.residuals(&nominal.t, &nominal.sensors).unwrap();
    let y_b_end = *nominal.sensors[1].last().unwrap();
    assert!(y_b_end > 0.1, "the test excites b: y_b(1 s) = {y_b_end}");
    assert!(max_abs(&nominal.t, &r[kb], warm, t_end) < 1e-9 * y_b_end);
    // The ratio fault m *= 1.5 at 0.5 s: y_b = y_a / (1.5 m), so
    // r = y_b - y_a / m = -y_b (1.5 - 1) = -0.5 y_b, against the plant's own y_b.
    let run = d.simulate(Some("ratio"), 0.0, 0, t_end, rate).unwrap();
    let r = d.residuals(&run.t, &run.sensors).unwrap();
    let i = run.t.len() - 1;
    let expected = -0.5 * run.sensors[1][i];
    assert!(
        (r[kb][i] - expected).abs() < 1e-3 * expected.abs(),
        "r_y_b(1 s) = {:e}, expected {expected:e}",
        r[kb][i]
    );
}
