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
    // The DBG's four sinks first, then one relation: the three mechanical junctions
    // combined (the compliance forces eliminated) in the DBG without the current sensor,
    // whose current comes from the winding's integrated flux.
    let names: Vec<&str> = d.residuals.iter().map(|r| r.name.as_str()).collect();
    assert_eq!(
        names,
        [
            "r_i_m",
            "r_omega_m",
            "r_v_r",
            "r_v_L",
            "r_omega_m+v_r+v_L~i_m"
        ]
    );
    let x = &d.residuals[4];
    assert_eq!(x.origin.cut.len(), 2);
    assert_eq!(x.origin.unused, [m.sensor("i_m").unwrap()]);
    assert!(x.uses_integral);
    let arr = d.arr_text(4);
    for absent in ["k_cr", "R_cr", "k_cL", "R_cL", "i_m *", "x_cr", "x_cL"] {
        assert!(!arr.contains(absent), "{absent} in {arr}");
    }
    for present in [
        "K_m",
        "J_m",
        "M_r",
        "R_fr",
        "M_L",
        "F_aer",
        "em.lambda_w~i_m",
    ] {
        assert!(arr.contains(present), "{present} not in {arr}");
    }
    // Its integrated state is the winding's flux, driven by the measured speed.
    assert_eq!(d.integral.len(), 3);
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
    assert_eq!(th.residuals.len(), 5);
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
    assert_eq!(diagnose(None).coherence, [0, 0, 0, 0, 0]);
    // Backlash: the roller screw's compliance, no longer grouped with the lead p.
    let b = diagnose(Some("backlash"));
    assert_eq!(b.coherence, [0, 1, 1, 0, 0]);
    assert_eq!(b.candidates, ["R_cr", "k_cr"]);
    // A current-sensor bias: the current sensor alone, no longer grouped with K_m.
    let i = diagnose(Some("bias_i_m"));
    assert_eq!(i.coherence, [1, 1, 0, 0, 0]);
    assert_eq!(i.candidates, ["i_m"]);
    // A jam: seen at the level of the combined relation as well.
    let j = diagnose(Some("jamming"));
    assert_eq!(j.coherence, [0, 0, 1, 0, 1]);
    assert_eq!(j.candidates, ["M_r", "R_fr"]);
}
