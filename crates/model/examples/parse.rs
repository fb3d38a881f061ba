fn main() {
    let path = std::env::args().nth(1).unwrap();
    let src = std::fs::read_to_string(&path).unwrap();
    match bgfdi_model::parse_model(&path, &src) {
        Ok(m) => {
            println!(
                "{} elements, {} bonds, {} sensors, {} faults",
                m.elements.len(),
                m.bonds.len(),
                m.sensors.len(),
                m.faults.len()
            );
            for e in &m.elements {
                println!(
                    "{:?} {} bonds={:?} law={:?}",
                    e.kind,
                    e.name,
                    e.bonds,
                    e.law.as_ref().map(|l| m.display_expr(l.expr, None))
                );
            }
            print!("{}", m.warnings.render_plain());
        }
        Err(d) => print!("{}", d.render_plain()),
    }
}
