//! Storage that derivative causality would put on a differential loop stays integral in the
//! Diagnostic Bond Graph (it used to be refused), and the integrated states carry their
//! dependencies into the Fault Signature Matrix.
//!
//! The model: two RLC cells with voltage sensors only. In the DBG each inductor in
//! derivative causality would get its current only through its own series resistor, whose
//! voltage is the inductor's own `L di/dt` (its derivative would depend on itself). Kept
//! integral, each inductor's momentum is integrated from the measured voltages (hand
//! derivation, per-cell resistors `R_1`, `R_2`):
//!
//! ```text
//! d(l1.p)/dt = on - R_1 p_1 / L - v_1        r_v_1 = p_1 / L - C dv_1/dt - p_2 / L
//! d(l2.p)/dt = v_1 - R_2 p_2 / L - v_2       r_v_2 = p_2 / L - C dv_2/dt - v_2 / R_L
//! ```
//!
//! So `R_1` reaches `r_v_1` only through the integrated state `p_1`, and `v_2` reaches
//! `r_v_1` only through `p_2`: the FSM must see through integrated states (before this
//! fix the reachability stopped at them and `R_1` came out undetectable).

mod common;

use bgfdi_diagnosis::Diagnoser;
use common::{peak, read};
use std::collections::BTreeSet;

const RLC2: &str = "\
param R_1 = 1
param R_2 = 1
param L = 1e-3
param C = 1e-3
param R_L = 10
signal on = step(0)
Se U = on
R load = R_L
1 j1
R r1 = R_1
I l1 = L
0 k1
C c1 = C
1 j2
R r2 = R_2
I l2 = L
0 k2
C c2 = C
U -> j1
j1 -> r1, l1, k1
k1 -> c1, j2
j2 -> r2, l2, k2
k2 -> c2, load
De v_1 on k1
De v_2 on k2
fault r1_drift at 0.5 \"R_1 tripled\" { R_1 *= 3 }
fault r2_drift at 0.5 \"R_2 tripled\" { R_2 *= 3 }
";

fn diagnoser() -> Diagnoser {
    let model = bgfdi_model::parse_model("rlc2.bg", RLC2).expect("parses");
    Diagnoser::new(&model, RLC2, Default::default()).expect("a DBG, no longer refused")
}

#[test]
fn inductors_on_a_differential_loop_stay_integral_with_a_warning() {
    let d = diagnoser();
    let m = &d.model;
    let names: Vec<&str> = d
        .dbg
        .kept_integral
        .keys()
        .map(|&e| m.elements[e].name.as_str())
        .collect();
    assert_eq!(names, ["l1", "l2"]);
    let codes: Vec<&str> = d.dbg.warnings.iter().map(|w| w.code).collect();
    assert_eq!(
        codes,
        ["bgfdi::dbg-integral-storage", "bgfdi::dbg-integral-storage"]
    );
    assert_eq!(&RLC2[d.dbg.warnings[0].span.clone()], "l1");
    let texts: Vec<String> = (0..2).map(|i| d.dbg.rate_text(i)).collect();
    assert_eq!(
        texts,
        [
            "d(l1.p)/dt = on - R_1 * (l1.p / L) - v_1",
            "d(l2.p)/dt = v_1 - R_2 * (l2.p / L) - v_2"
        ]
    );
    assert_eq!(
        d.dbg.arr_text(0),
        "r_v_1 = l1.p / L - C * d(v_1)/dt - l2.p / L"
    );
    assert_eq!(
        d.dbg.arr_text(1),
        "r_v_2 = l2.p / L - C * d(v_2)/dt - v_2 / R_L"
    );
    assert!(d.dbg.residuals.iter().all(|r| r.uses_integral));
}

#[test]
fn the_fsm_sees_through_integrated_states() {
    let d = diagnoser();
    let sig = |c: &str| d.fsm.component(c).unwrap().signature.clone();
    assert_eq!(sig("R_1"), [1, 0], "through p_1 only");
    assert_eq!(sig("R_2"), [1, 1], "through p_2, which both relations read");
    assert_eq!(sig("R_L"), [0, 1]);
    assert_eq!(sig("v_1"), [1, 1]);
    assert_eq!(sig("v_2"), [1, 1], "into r_v_1 through p_2");
}

#[test]
fn the_integrated_residuals_respond_as_the_fsm_says() {
    // Hand computation (steady states, U = 1 V): nominal i = 1/12 A. After R_1 *= 3 the
    // plant carries i = 1/14 A with v_1 = 1 - 3/14 V; the DBG integrates p_1 with the
    // nominal R_1 = 1 and settles at i_1 = (1 - v_1) / R_1 = 3/14 A, so the raw relation
    // r_v_1 = i_1 - C dv_1/dt - i_2 settles at 3/14 - 1/14 = 1/7 A, while r_v_2 does not
    // read R_1. After R_2 *= 3: i_2 = (v_1 - v_2) / R_2 = 3/14 in the DBG against 1/14 in
    // the plant: r_v_1 settles at -1/7 A and r_v_2 at +1/7 A. The observer-corrected
    // residual keeps that offset (scaled as below); its peak over the first 50 ms after the
    // fault is the settled value (the filter's overshoot has died out by then).
    let d = diagnoser();
    let t_end = 1.0;
    let w = 0.05; // the span inspected after the fault [s]
    let run = |fault: Option<&str>, rate: f64| {
        let run = d.simulate(fault, 0.0, 0, t_end, rate).unwrap();
        let r = d.residuals(&run.t, &run.sensors).unwrap();
        [0, 1].map(|k| peak(&run.t, &r[k], 0.5, 0.5 + w))
    };
    let nominal = run(None, 10_000.0);
    assert!(
        nominal.iter().all(|p| p.abs() < 1e-9),
        "fault-free, after the start-up transient: {nominal:?}"
    );
    // The residual's observer pulls its copy of the integrated state towards the
    // measurements at the rate 1/τ, against the relation's own pace R/L = 1000 1/s at
    // which the offset is built: the settled offset is scaled by (R/L) / (R/L + 1/τ)
    // (0.999 with τ = 1 s).
    let pace = 1.0 / 1e-3;
    let seventh = 1.0 / 7.0 * pace / (pace + 1.0 / d.settings.observer_tau_s);
    let close = |p: f64, want: f64| (p - want).abs() <= 1e-4 * want.abs();
    let r1 = run(Some("r1_drift"), 10_000.0);
    assert!(close(r1[0], seventh), "r_v_1 after R_1 *= 3: {:e}", r1[0]);
    // R_1 is not in r_v_2: what it shows is the sampled-data error of the step in dv/dt
    // the fault causes (first-order hold), falling with the sampling interval: 2.4e-6 at
    // 10 kHz, 7.8e-7 at 100 kHz with the implicit trapezoid (6.3e-4 and 6.2e-5 with the
    // explicit two-step rule it replaced).
    assert!(
        r1[1].abs() < 1e-4 * seventh,
        "R_1 leaks into r_v_2: {:e}",
        r1[1]
    );
    let fine = run(Some("r1_drift"), 100_000.0);
    assert!(close(fine[0], seventh));
    assert!(
        fine[1].abs() < 0.5 * r1[1].abs(),
        "the leak is a sampling error: {:e} at 100 kHz vs {:e} at 10 kHz",
        fine[1],
        r1[1]
    );
    let r2 = run(Some("r2_drift"), 10_000.0);
    assert!(close(r2[0], -seventh), "r_v_1 after R_2 *= 3: {:e}", r2[0]);
    assert!(close(r2[1], seventh), "r_v_2 after R_2 *= 3: {:e}", r2[1]);
}

#[test]
fn an_unmeasured_mass_and_spring_are_integrated_inside_the_relation() {
    // tests/models/two_mass_one_sensor.bg: hand derivation in the file.
    let src = read("tests/models/two_mass_one_sensor.bg");
    let model = bgfdi_model::parse_model("two_mass_one_sensor.bg", &src).unwrap();
    let d = Diagnoser::new(&model, &src, Default::default()).unwrap();
    let kept: Vec<&str> = d
        .dbg
        .kept_integral
        .keys()
        .map(|&e| model.elements[e].name.as_str())
        .collect();
    assert_eq!(kept, ["k", "m2"]);
    assert_eq!(d.dbg.rate_text(0), "d(k.q)/dt = v1 - m2.p / M2");
    assert_eq!(
        d.dbg.rate_text(1),
        "d(m2.p)/dt = k.q * K - B2 * (m2.p / M2)"
    );
    assert_eq!(
        d.dbg.arr_text(0),
        "r_v1 = on - M1 * d(v1)/dt - B1 * v1 - k.q * K"
    );
    // M2, B2 and K reach r_v1 only through the integrated states.
    for c in ["M1", "M2", "K", "B1", "B2", "v1"] {
        assert_eq!(d.fsm.component(c).unwrap().signature, [1], "{c}");
    }
    // Fault-free the relation holds to numerical error; after the spring stiffens, the
    // model inside the relation (nominal K) departs from the plant. The fault-free floor
    // was the first-order sampled-data error of the start-up step carried by the internal
    // model of the unmeasured mass (damped only by B2 / M2 = 0.5 1/s) while the states were
    // integrated by an explicit two-step rule: 8.4e-4 N at 10 kHz, 9.7e-5 N at 100 kHz.
    // The implicit trapezoid cut it to 2.3e-5 N at both rates while the simulation ran at
    // rtol 1e-6 (ESDIRK34): that floor was the simulation's own error. With the simulation
    // at rtol 1e-8 (BDF, the default since 2026-12-21) what is left is 3.2e-5 N at 10 kHz
    // and 3.1e-6 N at 100 kHz: a first-order sampled-data error of the residual itself
    // (the start-up step carried by the barely damped internal model), 5,000 times below
    // the fault's response of 0.17 N. Asserted as measured: small, and falling with the
    // sampling interval.
    let w = 0.05; // the span inspected after the fault [s]
    let peak_after = |fault: Option<&str>, rate: f64| {
        let run = d.simulate(fault, 0.0, 0, 1.0, rate).unwrap();
        let r = d.residuals(&run.t, &run.sensors).unwrap();
        peak(&run.t, &r[0], 0.5, 0.5 + 4.0 * w).abs()
    };
    let floor = peak_after(None, 10_000.0);
    let fault = peak_after(Some("stiffening"), 10_000.0);
    assert!(floor < 2e-3, "fault-free r_v1 {floor:e} N");
    assert!(
        fault > 100.0 * floor,
        "r_v1 after K *= 2: {fault:e} N (floor {floor:e})"
    );
    assert!(
        floor < 1e-4,
        "fault-free r_v1 {floor:e} N: a first-order error again?"
    );
    let fine = peak_after(None, 100_000.0);
    assert!(
        fine < 1e-4 && fine < 0.2 * floor,
        "the floor does not fall with the sampling interval: {fine:e} at 100 kHz vs {floor:e}"
    );
}

/// A nonlinear capacitor on a measured node: derivative causality would have to invert
/// `e = q / C + 0.1 q^3`.
const NONLINEAR_C: &str = "\
param U = 1
param R = 1
param C = 0.1
param R_L = 2
signal on = step(0)
Se src = U * on
1 loop
R r = R
0 node
C cap : e = q / C + 0.1 * q^3
R load = R_L
src -> loop
loop -> r, node
node -> cap, load
De v on node
Df i on loop
fault leaky at 0.5 \"load resistance halved\" { R_L *= 0.5 }
";

#[test]
fn a_nonlinear_storage_law_is_kept_integral_and_its_sensor_compared_directly() {
    // Once refused (`bgfdi::dbg-derivative`). Kept integral, the capacitor's state is
    // integrated from the measured current, its voltage computed from its law, and the
    // voltmeter compared with it (hand derivation):
    //   d(cap.q)/dt = i - (q / C + 0.1 q^3) / R_L
    //   r_v = v - (q / C + 0.1 q^3)
    //   r_i = U on - R i - (q / C + 0.1 q^3)
    let model = bgfdi_model::parse_model("nlc.bg", NONLINEAR_C).unwrap();
    let d = Diagnoser::new(&model, NONLINEAR_C, Default::default()).expect("no longer refused");
    let cap = model.element("cap").unwrap();
    assert_eq!(
        d.dbg.kept_integral.get(&cap),
        Some(&bgfdi_diagnosis::KeptWhy::NoDerivativeLaw)
    );
    assert_eq!(
        d.dbg.rate_text(0),
        "d(cap.q)/dt = i - (cap.q / C + 0.1 * cap.q^3) / R_L"
    );
    assert_eq!(d.dbg.arr_text(0), "r_v = v - (cap.q / C + 0.1 * cap.q^3)");
    assert_eq!(
        d.dbg.arr_text(1),
        "r_i = U * on - R * i - (cap.q / C + 0.1 * cap.q^3)"
    );
    assert!(d.dbg.residuals[0].direct && !d.dbg.residuals[1].direct);
    let codes: BTreeSet<&str> = d.dbg.warnings.iter().map(|w| w.code).collect();
    assert_eq!(
        codes,
        BTreeSet::from(["bgfdi::dbg-direct-sensor", "bgfdi::dbg-integral-storage"])
    );
    // R_L enters through the integrated state only; both residuals read it.
    assert_eq!(d.fsm.component("R_L").unwrap().signature, [1, 1]);
    assert_eq!(d.fsm.component("R").unwrap().signature, [0, 1]);
    // Numerically. Every signal of a relation passes through the same filter H, which
    // commutes with linear laws only: through the cubic term, H v - (q_H/C + 0.1 q_H^3)
    // is not zero during the start-up transient, and the error the relation's model of the
    // capacitor takes from it is forgotten with that model's own time constant
    // C R_L = 0.2 s (measured 3.9e-3 V at 0.1 s, 5.4e-4 at 0.5 s, 7.3e-5 at 0.9 s, the
    // same at 100 kHz; the linear capacitor takes derivative causality and has a floor of
    // 9e-7 V). After R_L halves at 0.5 s, the plant's voltage falls while the relation's
    // model (nominal R_L) keeps the old one.
    let w = 0.05; // the span inspected after the fault [s]
    let peaks = |fault: Option<&str>, from: f64| {
        let run = d.simulate(fault, 0.0, 0, 1.0, 10_000.0).unwrap();
        let r = d.residuals(&run.t, &run.sensors).unwrap();
        [0, 1].map(|k| peak(&run.t, &r[k], from, from + w).abs())
    };
    let floor = peaks(None, 0.5);
    let late = peaks(None, 0.9);
    for k in 0..2 {
        assert!(floor[k] < 2e-3, "fault-free at 0.5 s: {floor:?}");
        assert!(
            late[k] < 0.2 * floor[k],
            "forgotten with 0.2 s: {late:?} at 0.9 s vs {floor:?}"
        );
    }
    let after = peaks(Some("leaky"), 0.5);
    for k in 0..2 {
        assert!(
            after[k] > 50.0 * floor[k],
            "after R_L *= 0.5: {after:?} (floor {floor:?})"
        );
    }
}
