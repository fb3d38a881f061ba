//! The bgfdi model language: from a text file to a validated, flat bond graph.
//!
//! The principal type is [`Model`], built by [`parse_model`]. A model file is parsed
//! (syntax), elaborated (submodel instances flattened, names qualified by instance, names
//! resolved) and validated (bond counts, junction sizes, parameter values, faults). Every
//! problem found is reported at once, each with its span, as a [`Diagnostics`] value that
//! renders like rustc with `miette`.
//!
//! This layer knows nothing of causality, equations or solvers: it only says what the bond
//! graph *is*. See `docs/model-format.md` for the language reference.
//!
//! ```
//! let src = "
//! model rc
//! param R = 1e3 [Ohm]
//! param C = 1e-6 [F]
//! signal on = step(0)
//! Se U : e = 5 * on
//! R  R1 = R
//! C  C1 = C state q_C
//! 1  loop
//! U -> loop
//! loop -> R1, C1
//! ";
//! let model = bgfdi_model::parse_model("rc.bg", src).unwrap();
//! assert_eq!(model.elements.len(), 4);
//! assert_eq!(model.bonds.len(), 3);
//! ```

mod diag;
mod elaborate;
mod lexer;
mod model;
mod parser;

pub mod ast;

pub use diag::{
    line_col, normalize_line_ends, related_problems, Diagnostics, Problem, Severity, CLIP_WIDTH,
    MAX_LINE_BYTES, MAX_PROBLEMS, MAX_RELATED, MAX_TEXT_CHARS,
};
pub use elaborate::MAX_ELEMENTS;
pub use model::*;

/// Parse, elaborate and validate a model file. `name` is used in messages (normally the
/// path as the user typed it).
pub fn parse_model(name: &str, src: &str) -> Result<Model, Diagnostics> {
    // A lone carriage return (old Mac line ends) is a line break, as `\n` and `\r\n`.
    let src = diag::normalize_line_ends(src);
    let src: &str = &src;
    let (file, mut problems) = parser::parse(src);
    // A file with syntax errors is not elaborated: its names and bonds are incomplete, and
    // every semantic message would be a follow-on of the syntax error.
    if problems.iter().any(|p| p.severity == Severity::Error) {
        return Err(Diagnostics::new(name, src, problems));
    }
    let model = elaborate::elaborate(name, src, &file, &mut problems);
    let diags = Diagnostics::new(name, src, problems);
    if diags.has_errors() {
        Err(diags)
    } else {
        let mut m = model.expect("a model is produced whenever no error was reported");
        m.warnings = diags;
        Ok(m)
    }
}

/// Parse one expression (for tests, tools and documentation): names are kept as text.
pub fn parse_expression(src: &str) -> Result<ast::Expr, Diagnostics> {
    let src = diag::normalize_line_ends(src);
    let src: &str = &src;
    let (e, problems) = parser::parse_expr_only(src);
    let diags = Diagnostics::new("<expression>", src, problems);
    match e {
        Some(e) if !diags.has_errors() => Ok(e),
        _ => Err(diags),
    }
}
