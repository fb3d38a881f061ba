//! Library errors render as located reports with `miette`, as the CLI prints them: the
//! model's source travels with the problems, never passed again by the caller.

use bgfdi_sim::Simulator;

fn render(e: &dyn miette::Diagnostic) -> String {
    let mut text = String::new();
    miette::GraphicalReportHandler::new_themed(miette::GraphicalTheme::unicode_nocolor())
        .with_width(100)
        .render_report(&mut text, e)
        .unwrap();
    text
}

/// Two effort sources on one 0-junction: a causal conflict, found when the simulator
/// derives the equations. The report names the file, the line and column of the element
/// and shows the source line under a caret.
#[test]
fn a_causal_conflict_reaches_the_user_located() {
    let src = "Se U = 1\nSe V = 2\n0 n\nU -> n\nV -> n\n";
    let model = bgfdi_model::parse_model("two_sources.bg", src).unwrap();
    let Err(e) = Simulator::new(&model, None) else {
        panic!("two effort sources on a 0-junction simulated");
    };
    let text = render(&e);
    eprintln!("{text}");
    assert!(text.contains("bgfdi::equations"), "{text}");
    assert!(text.contains("bgfdi::causal-conflict"), "{text}");
    assert!(text.contains("two_sources.bg:"), "{text}");
    assert!(
        text.contains("Se V = 2") || text.contains("Se U = 1"),
        "{text}"
    );
    // The same through a boxed `miette::Report`, the shape `?` gives in `miette::Result`.
    let report = miette::Report::new(e);
    assert_eq!(
        report.code().map(|c| c.to_string()).as_deref(),
        Some("bgfdi::equations")
    );
}

/// A malformed model's problems render located too (`parse_model`'s error).
#[test]
fn a_parse_error_renders_located() {
    let src = "Se U = 1\nQ bogus\n";
    let Err(e) = bgfdi_model::parse_model("bad.bg", src) else {
        panic!("an unknown element kind parsed");
    };
    let text = render(&e);
    assert!(text.contains("bad.bg:2:"), "{text}");
}
