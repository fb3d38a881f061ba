//! The extended residual set (more residuals than sensors) on the EMA: which components it
//! isolates, what each relation is, and what it gives on simulated faults.

use bgfdi_diagnosis::{
    calibrate, CalibrationOptions, Diagnoser, DiagnosticBondGraph, FaultSignatureMatrix,
};
use bgfdi_sim::SimOptions;

fn load(path: &str) -> bgfdi_model::Model {
    let p = format!("{}/../../{path}", env!("CARGO_MANIFEST_DIR"));
    let src = std::fs::read_to_string(&p).unwrap();
    bgfdi_model::parse_model(path, &src).unwrap()
}

#[test]
fn the_ema_extended_fsm_isolates_k_m_p_and_every_sensor() {
    let m = load("models/ema.bg");
    let (d, ext) = DiagnosticBondGraph::extended(&m).unwrap();
    let fsm = FaultSignatureMatrix::derive(&m, &d);
    let isolable: Vec<&str> = fsm
        .components
        .iter()
        .filter(|c| c.isolable)
        .map(|c| c.name.as_str())
        .collect();
    assert_eq!(isolable, ["K_m", "p", "i_m", "omega_m", "v_r", "v_L"]);
    assert!(fsm.components.iter().all(|c| c.detectable));
    // The DBG's four sinks first, then two relations. The three mechanical junctions
    // combined (both compliance forces eliminated): it reads no integrated state, so it
    // sees levels. The speed sink in the DBG without the current sensor, whose current
    // comes from the winding's integrated flux: it separates K_m from i_m.
    let names: Vec<&str> = d.residuals.iter().map(|r| r.name.as_str()).collect();
    assert_eq!(
        names,
        [
            "r_i_m",
            "r_omega_m",
            "r_v_r",
            "r_v_L",
            "r_omega_m+v_r+v_L",
            "r_omega_m~i_m"
        ]
    );
    let x = &d.residuals[4];
    assert_eq!(x.origin.cut.len(), 2);
    assert!(x.origin.unused.is_empty());
    assert!(!x.uses_integral);
    let arr = d.arr_text(4);
    for absent in ["k_cr", "R_cr", "k_cL", "R_cL", "x_cr", "x_cL", "U_s", "R_w"] {
        assert!(!arr.contains(absent), "{absent} in {arr}");
    }
    for present in [
        "K_m * i_m",
        "J_m * d(omega_m)/dt",
        "M_r * d(v_r)/dt",
        "R_fr * v_r",
        "M_L * d(v_L)/dt",
        "F_aer",
    ] {
        assert!(arr.contains(present), "{present} not in {arr}");
    }
    let y = &d.residuals[5];
    assert_eq!(y.origin.unused, [m.sensor("i_m").unwrap()]);
    assert!(y.uses_integral);
    let arr = d.arr_text(5);
    assert!(
        arr.contains("em.lambda_w~i_m") && !arr.contains("i_m *"),
        "{arr}"
    );
    // Its integrated states: the winding's flux, driven by the measured speed, and its own
    // copy of the screw's deflection.
    assert_eq!(d.integral.len(), 4);
    assert_eq!(
        d.rate_text(2),
        "d(em.lambda_w~i_m)/dt = U_s * on - R_w * (em.lambda_w~i_m / L_w) - K_m * omega_m"
    );
    assert!(
        ext.exact && ext.classes == 12 && ext.notes.is_empty(),
        "{ext:?}"
    );
    // Ids and signatures of the sinks are those of the DBG's own FSM.
    let base = FaultSignatureMatrix::derive(&m, &DiagnosticBondGraph::derive(&m).unwrap());
    for (c, b) in fsm.components.iter().zip(&base.components) {
        assert_eq!(c.name, b.name);
        assert_eq!(c.signature[..4], b.signature[..]);
    }
    // Over the level-seeing residuals alone (r_i_m and the combined relation), the
    // mechanical components share one class and the electrical ones another.
    let level: Vec<usize> = (0..d.residuals.len())
        .filter(|&k| !d.residuals[k].uses_integral)
        .collect();
    assert_eq!(level, [0, 4]);
    let key = |name: &str| -> Vec<u8> {
        let c = fsm.components.iter().find(|c| c.name == name).unwrap();
        level.iter().map(|&k| c.signature[k]).collect()
    };
    for mech in [
        "J_m", "R_fm", "p", "M_r", "R_fr", "M_L", "F_aer", "v_r", "v_L",
    ] {
        assert_eq!(key(mech), [0, 1], "{mech}");
    }
    for elec in ["U_s", "L_w", "R_w"] {
        assert_eq!(key(elec), [1, 0], "{elec}");
    }
    assert_eq!(key("K_m"), [1, 1]);
}

/// Calibrated and run: the faults the DBG's four residuals could not tell apart now are.
#[test]
fn the_extended_set_isolates_what_the_four_residuals_could_not() {
    let m = load("models/ema.bg");
    let d = Diagnoser::extended(&m, Default::default()).unwrap();
    let cal = CalibrationOptions {
        runs: 6,
        t_end: 1.5,
        rate: 1e4,
        ..Default::default()
    };
    let th = calibrate(&d, &cal, &|| {}).unwrap();
    assert_eq!(th.residuals.len(), 6);
    let diagnose = |fault: Option<&str>| {
        let opts = SimOptions {
            t_end: 1.5,
            rate: 1e4,
            noise: 0.01,
            seed: 11,
            fault: fault.map(Into::into),
            ..Default::default()
        };
        let run = d.simulator(fault).unwrap().run(&opts).unwrap();
        d.evaluate(&run.t, &run.sensors, &th).unwrap().1
    };
    assert_eq!(diagnose(None).coherence, [0, 0, 0, 0, 0, 0]);
    // Backlash: the roller screw's compliance, no longer grouped with the lead p.
    let b = diagnose(Some("backlash"));
    assert_eq!(b.coherence, [0, 1, 1, 0, 0, 1]);
    assert_eq!(b.candidates, ["R_cr", "k_cr"]);
    // A current-sensor bias: the current sensor alone, no longer grouped with K_m.
    let i = diagnose(Some("bias_i_m"));
    assert_eq!(i.coherence, [1, 1, 0, 0, 1, 0]);
    assert_eq!(i.candidates, ["i_m"]);
    // A jam: seen at the level of the combined relation as well.
    let j = diagnose(Some("jamming"));
    assert_eq!(j.coherence, [0, 0, 1, 0, 1, 0]);
    assert_eq!(j.candidates, ["M_r", "R_fr"]);
}

/// A record that starts 0.5 s after a jam, at the stalled plant: the combined mechanical
/// relation reads no integrated state, so it sees the jam's friction force from the first
/// sample after the warm-up to the last, over 10 times its threshold; the relations with
/// integrated compliance forces start from a wrong (rest) deflection and cannot.
#[test]
fn a_record_that_starts_after_a_jam_is_seen_by_the_level_relation() {
    let m = load("models/ema.bg");
    let d = Diagnoser::extended(&m, Default::default()).unwrap();
    let cal = CalibrationOptions {
        runs: 6,
        t_end: 1.0,
        rate: 1e4,
        ..Default::default()
    };
    let th = calibrate(&d, &cal, &|| {}).unwrap();
    let opts = SimOptions {
        t_end: 2.5,
        rate: 1e4,
        noise: 0.01,
        seed: 5,
        fault: Some("jamming".into()),
        ..Default::default()
    };
    let run = d.simulator(Some("jamming")).unwrap().run(&opts).unwrap();
    // From t = 1.5 s (the jam came at 1 s), time restarting at 0.
    let from = run.t.iter().position(|&t| t >= 1.5 - 1e-9).unwrap();
    let t: Vec<f64> = run.t[from..].iter().map(|t| t - run.t[from]).collect();
    let y: Vec<Vec<f64>> = run.sensors.iter().map(|c| c[from..].to_vec()).collect();
    let (res, dec) = d.evaluate(&t, &y, &th).unwrap();
    assert_eq!(dec.coherence[4], 1, "{dec:?}");
    let k = 4;
    let t_k = th.residuals[k].threshold;
    let warm = t.iter().position(|&ti| ti >= 0.1).unwrap();
    let weakest = res[k][warm..]
        .iter()
        .map(|v| v.abs())
        .fold(f64::INFINITY, f64::min);
    // With the default 100 Hz filter the threshold is ~4e3 N (differentiated velocity
    // noise times the load mass); the stalled jam holds ~7.5e4 N.
    assert!(
        weakest > 10.0 * t_k,
        "weakest |r| {weakest} vs threshold {t_k}"
    );
}
