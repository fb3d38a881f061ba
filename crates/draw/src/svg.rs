//! Standalone SVG drawing (placeholder: replaced by the real layout).

use bgfdi_model::Model;
use bgfdi_structure::Causality;

/// A standalone SVG of the causal bond graph.
pub fn svg(model: &Model, c: &Causality) -> String {
    let _ = (model, c);
    String::from("<svg xmlns=\"http://www.w3.org/2000/svg\"/>")
}
