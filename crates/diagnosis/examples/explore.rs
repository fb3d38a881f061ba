use bgfdi_diagnosis::*;
fn main() {
    let path = "models/ema.bg";
    let src = std::fs::read_to_string(path).unwrap();
    let m = bgfdi_model::parse_model(path, &src).unwrap();
    let mut settings = ResidualSettings::default();
    if let Ok(f) = std::env::var("FHZ") {
        settings.filter_hz = f.parse().unwrap();
    }
    if let Ok(f) = std::env::var("TAU") {
        settings.observer_tau_s = f.parse().unwrap();
    }
    let d = Diagnoser::new(&m, &src, settings).unwrap();
    for k in 0..d.dbg.residuals.len() {
        println!(
            "{}  (observer {})",
            d.dbg.arr_text(k),
            d.dbg.residuals[k].uses_integral
        );
    }
    for q in &d.dbg.integral {
        println!("d{}/dt = {}", q.name, d.dbg.display(q.rate));
    }
    print!("{}", d.fsm.to_table());
    let noise: f64 = std::env::var("NOISE")
        .map(|s| s.parse().unwrap())
        .unwrap_or(0.01);
    for sc in [
        None,
        Some("open_circuit"),
        Some("short_circuit"),
        Some("backlash"),
        Some("jamming"),
        Some("disconnection"),
    ] {
        let run = d.simulate(sc, noise, 5, 2.0, 10000.0).unwrap();
        let r = d.residuals(&run.t, &run.sensors).unwrap();
        let b = d.blanking(0.0);
        let pre: Vec<f64> = (0..4)
            .map(|k| {
                run.t
                    .iter()
                    .zip(&r[k])
                    .filter(|(t, _)| !b.blanked(**t) && **t < 1.0)
                    .map(|(_, v)| v.abs())
                    .fold(0.0, f64::max)
            })
            .collect();
        let post: Vec<f64> = (0..4)
            .map(|k| {
                run.t
                    .iter()
                    .zip(&r[k])
                    .filter(|(t, _)| **t >= 1.0)
                    .map(|(_, v)| v.abs())
                    .fold(0.0, f64::max)
            })
            .collect();
        println!(
            "{:>14}: pre {:?}\n{:>14}  post {:?}",
            sc.unwrap_or("normal"),
            pre.iter().map(|v| format!("{v:.3e}")).collect::<Vec<_>>(),
            "",
            post.iter().map(|v| format!("{v:.3e}")).collect::<Vec<_>>()
        );
    }
}
