fn main() {
    let path = std::env::args().nth(1).unwrap();
    let src = std::fs::read_to_string(&path).unwrap();
    let m = bgfdi_model::parse_model(&path, &src).unwrap_or_else(|d| {
        eprint!("{}", d.render_plain());
        std::process::exit(1)
    });
    match bgfdi_equations::derive_equations(&m) {
        Ok(e) => {
            print!("{}", e.to_text());
            let c = e.compile();
            println!("{:?} {:?}", c.tape_sizes(), c.jac_pattern);
        }
        Err(e) => eprint!(
            "{}",
            bgfdi_model::Diagnostics::new(&path, &src, e.problems).render_plain()
        ),
    }
}
