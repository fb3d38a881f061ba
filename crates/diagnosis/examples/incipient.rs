use bgfdi_diagnosis::*;
fn main() {
    let src = std::fs::read_to_string("/tmp/ema_jam.bg").unwrap();
    let m = bgfdi_model::parse_model("ema.bg", &src).unwrap();
    let mut settings = ResidualSettings::default();
    if let Ok(f) = std::env::var("TAU") {
        settings.observer_tau_s = f.parse().unwrap();
    }
    let d = Diagnoser::new(&m, &src, settings).unwrap();
    let th = calibrate(&d, &CalibrationOptions::default(), &|| {}).unwrap();
    println!("thresholds {:?}", th.residuals.iter().map(|r| r.threshold).collect::<Vec<_>>());
    let thr: Vec<f64> = th.residuals.iter().map(|x| x.threshold).collect();
    for (f, tend, from) in [("jam_growing", 11.0, 0.0), ("jam_early", 2.0, 0.7), ("jamming", 2.0, 0.0)] {
        let run = d.simulate(Some(f), 0.01, 7, tend, 10000.0).unwrap();
        let i0 = run.t.iter().position(|t| *t >= from).unwrap();
        let t: Vec<f64> = run.t[i0..].to_vec();
        let y: Vec<Vec<f64>> = run.sensors.iter().map(|c| c[i0..].to_vec()).collect();
        let r = d.residuals(&t, &y).unwrap();
        let b = d.blanking(t[0]);
        let dec = decide(&t, &r, &thr, &th.decision, &b, &d.fsm);
        let peaks: Vec<String> = (0..4).map(|k| format!("{:.2e}", r[k].iter().zip(&t).filter(|(_, ti)| !b.blanked(**ti)).map(|(v, _)| v.abs()).fold(0.0, f64::max))).collect();
        println!("{f}: coherence {:?} cand {:?} det {:?} peaks {peaks:?}", dec.coherence, dec.candidates, dec.detection_time);
    }
}
