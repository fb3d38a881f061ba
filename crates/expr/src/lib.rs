//! Expressions of bgfdi: the mathematics behind every constitutive law and state equation.
//!
//! The principal type is [`Pool`], a hash-consed DAG of expression nodes. Building a node
//! through the pool simplifies it on the way in (constant folding, `x + 0`, `x * 1`, ...),
//! and identical sub-expressions share one node, so substituting bond variables into each
//! other (as equation derivation does) never blows up a tree. On top of the pool:
//!
//! * [`Pool::diff`] — symbolic differentiation (for Jacobians and for inverting laws that are
//!   affine in their unknown);
//! * [`Pool::display`] — readable infix printing with minimal parentheses;
//! * [`Tape`] — a flat, allocation-free evaluation program compiled from a set of roots.
//!
//! Variables are opaque `u32` indices ([`Node::Var`]); what they mean (a state, a parameter,
//! time) is decided by the caller.
//!
//! ```
//! use bgfdi_expr::{Pool, Tape};
//! let mut p = Pool::new();
//! let x = p.var(0);
//! let k = p.var(1);
//! let kx = p.mul(k, x);
//! let e = p.sin(kx); // sin(k x)
//! let de = p.diff(e, 0); // k cos(k x)
//! assert_eq!(p.display(de, &|v| ["x", "k"][v as usize].to_string()), "cos(k * x) * k");
//! let tape = Tape::compile(&p, &[e, de]);
//! let mut regs = tape.registers();
//! let mut out = [0.0; 2];
//! tape.eval(&[0.5, 2.0], &mut regs, &mut out);
//! assert!((out[1] - 2.0 * (1.0f64).cos()).abs() < 1e-15);
//! ```

mod func;
mod pool;
mod solve;
mod tape;

pub use func::Func;
pub use pool::{fmt_num, CmpOp, Id, Node, Pool, Shared, SHARE_ABOVE_NODES, SHARE_MIN_NODES};
pub use tape::Tape;

/// A hash map with foldhash's fast hasher (randomly seeded per process, as std's): the
/// expression pool interns every node by hashing it, and SipHash was a fifth of the time
/// of the structure passes on large models.
pub type FastHashMap<K, V> = std::collections::HashMap<K, V, foldhash::fast::RandomState>;
/// A hash set with foldhash's fast hasher (see [`FastHashMap`]).
pub type FastHashSet<K> = std::collections::HashSet<K, foldhash::fast::RandomState>;
