//! Print the SVG drawing of a model: `cargo run -p bgfdi-draw --example svg -- models/ema.bg [--dbg]`.
//! With `--dbg`, the sensors are inverted into sources (Diagnostic Bond Graph causality).

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let Some(path) = args.iter().find(|a| !a.starts_with("--")) else {
        eprintln!("usage: svg MODEL.bg [--dbg]");
        std::process::exit(2);
    };
    let src = std::fs::read_to_string(path).expect("read model");
    let model = match bgfdi_model::parse_model(path, &src) {
        Ok(m) => m,
        Err(e) => {
            eprintln!("{e:?}");
            std::process::exit(1);
        }
    };
    let mut opts = bgfdi_structure::CausalityOptions::default();
    if args.iter().any(|a| a == "--dbg") {
        opts.invert_sensors = true;
        opts.preference = bgfdi_structure::Preference::Derivative;
    }
    let c = bgfdi_structure::assign_causality(&model, &opts);
    print!("{}", bgfdi_draw::svg(&model, &c));
}
