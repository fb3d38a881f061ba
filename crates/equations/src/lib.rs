//! State and output equations of a causal bond graph.
//!
//! The principal type is [`Equations`], derived by [`derive_equations`] from a model and its
//! integral causality: explicit state equations
//!
//! $$ \dot x = f(x, u(t), \theta), \qquad y = g(x, u(t), \theta) $$
//!
//! where `x` are the energy states (displacements `q` of C elements, momenta `p` of I
//! elements), `u` the signals, `θ` the parameters and `y` the sensor outputs. Each bond
//! variable is substituted through the relations of `bgfdi-structure` (memoized, in a
//! shared DAG). [`Equations::compile`] turns them into a [`Compiled`] system: flat tapes for
//! `f`, its sparse Jacobian `∂f/∂x` (symbolic differentiation) and `g`, evaluated without
//! allocation or name look-up.
//!
//! ```
//! let src = "param R = 2\nparam C = 0.5\nSe U = 1\nR r = R\nC c = C state q\n1 j\nU -> j\nj -> r, c\n";
//! let model = bgfdi_model::parse_model("rc.bg", src).unwrap();
//! let eqs = bgfdi_equations::derive_equations(&model).unwrap();
//! assert_eq!(eqs.state_equation_text(0), "dq/dt = (1 - q / C) / R");
//! let sys = eqs.compile();
//! let mut ws = sys.workspace();
//! let mut dx = [0.0];
//! sys.rhs(0.0, &[0.25], &model.nominal_values(), &[], &mut dx, &mut ws);
//! assert!((dx[0] - 0.25).abs() < 1e-15); // (1 - 0.25/0.5)/2
//! ```

mod compile;
mod derive;

pub use compile::{
    lu_apply_into, lu_factor_into, BlockScratch, Compiled, ImplicitBlock, SensitivityTapes,
    TapeInputs, Workspace,
};
pub use derive::*;
