//! The extended residual set (more residuals than sensors).

use bgfdi_diagnosis::{DiagnosticBondGraph, FaultSignatureMatrix};

fn load(path: &str) -> bgfdi_model::Model {
    let p = format!("{}/../../{path}", env!("CARGO_MANIFEST_DIR"));
    let src = std::fs::read_to_string(&p).unwrap();
    bgfdi_model::parse_model(path, &src).unwrap()
}

#[test]
fn ema_scratch() {
    let m = load("models/ema.bg");
    let (d, ext) = DiagnosticBondGraph::extended(&m).unwrap();
    let fsm = FaultSignatureMatrix::derive(&m, &d);
    println!("{ext:?}");
    for k in 0..d.residuals.len() {
        println!("{}   {:?}", d.arr_text(k), d.residuals[k].origin);
    }
    for i in 0..d.integral.len() {
        println!("{}", d.rate_text(i));
    }
    println!("{}", fsm.to_table());
}

#[test]
fn ema_scratch_numeric() {
    use bgfdi_diagnosis::{calibrate, CalibrationOptions, Diagnoser};
    use bgfdi_sim::SimOptions;
    let m = load("models/ema.bg");
    let d = Diagnoser::extended(&m, Default::default()).unwrap();
    let cal = CalibrationOptions {
        runs: 6,
        t_end: 2.0,
        rate: 1e4,
        ..Default::default()
    };
    let th = calibrate(&d, &cal, &|| {}).unwrap();
    println!(
        "{:?}",
        th.residuals
            .iter()
            .map(|r| (r.name.clone(), r.threshold))
            .collect::<Vec<_>>()
    );
    for f in [
        None,
        Some("open_circuit"),
        Some("short_circuit"),
        Some("backlash"),
        Some("jamming"),
        Some("disconnection"),
        Some("bias_i_m"),
        Some("bias_omega_m"),
        Some("bias_v_r"),
        Some("bias_v_L"),
    ] {
        let opts = SimOptions {
            t_end: 2.0,
            rate: 1e4,
            noise: 0.01,
            seed: 11,
            fault: f.map(Into::into),
            ..Default::default()
        };
        let run = d.simulator(f).unwrap().run(&opts).unwrap();
        let (_r, dec) = d.evaluate(&run.t, &run.sensors, &th).unwrap();
        println!(
            "{f:?}: {:?} {:?} {:?}",
            dec.coherence, dec.candidates, dec.detection_time
        );
    }
}
