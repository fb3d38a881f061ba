//! Structural analysis of a bond graph: causality and causal paths.
//!
//! The principal type is [`Causality`], built by [`assign_causality`] with the Sequential
//! Causality Assignment Procedure (SCAP). From it, [`CausalGraph`] turns every constitutive
//! relation and junction law, read in its assigned causality, into a [`Relation`] (output
//! variable, input variables, rule) and into a signal-flow graph that answers causal-path
//! questions by reachability — never by listing paths.
//!
//! This layer never evaluates a number: it reads which symbols a law uses, not their values.
//!
//! ```
//! let src = "param R = 1\nparam C = 1\nSe U = 1\nR r = R\nC c = C\n1 j\nU -> j\nj -> r, c\n";
//! let model = bgfdi_model::parse_model("rc.bg", src).unwrap();
//! let causality = bgfdi_structure::assign_causality(&model, &Default::default());
//! assert!(causality.report.is_ok());
//! let c = model.element("c").unwrap();
//! assert_eq!(causality.storage[&c], bgfdi_structure::StorageCausality::Integral);
//! ```

mod causality;
mod graph;

pub use causality::*;
pub use graph::*;
