fn main() {
    let args: Vec<String> = std::env::args().collect();
    let src = std::fs::read_to_string(&args[1]).unwrap();
    let m = bgfdi_model::parse_model(&args[1], &src).unwrap();
    let mut o = bgfdi_sim::SimOptions::default();
    if args.len() > 2 {
        o.fault = Some(args[2].clone());
    }
    if args.len() > 3 {
        o.method = bgfdi_sim::Method::from_name(&args[3]).unwrap();
    }
    let t0 = std::time::Instant::now();
    let r = bgfdi_sim::simulate(&m, &o).unwrap();
    let dt = t0.elapsed();
    println!("{:?} {:?}", dt, r.stats);
    for (k, n) in r.sensor_names.iter().enumerate() {
        let col = &r.sensors[k];
        let max = col.iter().cloned().fold(f64::MIN, f64::max);
        println!(
            "{n}: final {:.6} max {:.4} at1s {:.6}",
            col[col.len() - 1],
            max,
            col[10000]
        );
    }
}
