//! A compiled, flat evaluation program ("tape") over a set of root expressions.
//!
//! Compilation walks the DAG once; evaluation is a single loop over instructions writing into
//! a caller-owned register file: no allocation, no name look-up, no recursion per call.

use crate::pool::{CmpOp, Id, Node, Pool};
use crate::Func;
use std::collections::HashMap;

#[derive(Clone, Copy, Debug)]
enum Op {
    Const(f64),
    Input(u32),
    Neg(u32),
    Add(u32, u32),
    Sub(u32, u32),
    Mul(u32, u32),
    Div(u32, u32),
    Cmp(CmpOp, u32, u32),
    Call1(Func, u32),
    Call2(Func, u32, u32),
    Call3(Func, u32, u32, u32),
}

/// A flat program computing several outputs from an input vector. Variable `v` of the pool
/// reads `inputs[v]`.
#[derive(Clone, Debug)]
pub struct Tape {
    ops: Vec<Op>,
    outputs: Vec<u32>,
    n_inputs: usize,
}

impl Tape {
    /// Compile the expressions `roots` of `pool`; output `k` of [`Tape::eval`] is `roots[k]`.
    pub fn compile(pool: &Pool, roots: &[Id]) -> Tape {
        let order = pool.reachable(roots);
        let mut slot: HashMap<Id, u32> = HashMap::with_capacity(order.len());
        let mut ops = Vec::with_capacity(order.len());
        let mut n_inputs = 0usize;
        for id in order {
            let s = |c: Id| slot[&c];
            let op = match pool.node(id) {
                Node::Num(bits) => Op::Const(f64::from_bits(bits)),
                Node::Var(v) => {
                    n_inputs = n_inputs.max(v as usize + 1);
                    Op::Input(v)
                }
                Node::Neg(a) => Op::Neg(s(a)),
                Node::Add(a, b) => Op::Add(s(a), s(b)),
                Node::Sub(a, b) => Op::Sub(s(a), s(b)),
                Node::Mul(a, b) => Op::Mul(s(a), s(b)),
                Node::Div(a, b) => Op::Div(s(a), s(b)),
                Node::Cmp(op, a, b) => Op::Cmp(op, s(a), s(b)),
                Node::Call1(f, a) => Op::Call1(f, s(a)),
                Node::Call2(f, a, b) => Op::Call2(f, s(a), s(b)),
                Node::Call3(f, a, b, c) => Op::Call3(f, s(a), s(b), s(c)),
            };
            slot.insert(id, ops.len() as u32);
            ops.push(op);
        }
        let outputs = roots.iter().map(|r| slot[r]).collect();
        Tape {
            ops,
            outputs,
            n_inputs,
        }
    }

    /// A register file of the right size for [`Tape::eval`]; allocate it once and reuse it.
    pub fn registers(&self) -> Vec<f64> {
        vec![0.0; self.ops.len()]
    }

    /// Number of instructions.
    pub fn len(&self) -> usize {
        self.ops.len()
    }

    /// True for a tape with no instruction.
    pub fn is_empty(&self) -> bool {
        self.ops.is_empty()
    }

    /// Number of outputs.
    pub fn n_outputs(&self) -> usize {
        self.outputs.len()
    }

    /// Smallest input vector length the tape reads.
    pub fn n_inputs(&self) -> usize {
        self.n_inputs
    }

    /// Evaluate: `out[k]` receives output `k`.
    ///
    /// # Panics
    /// If `inputs` is shorter than [`Tape::n_inputs`], `regs` is not from
    /// [`Tape::registers`], or `out` is shorter than [`Tape::n_outputs`].
    #[inline]
    pub fn eval(&self, inputs: &[f64], regs: &mut [f64], out: &mut [f64]) {
        assert!(regs.len() >= self.ops.len() && inputs.len() >= self.n_inputs);
        for (k, op) in self.ops.iter().enumerate() {
            // Safety net without bounds checks in the hot loop would need unsafe; the
            // indices are all < k by construction, so the checks are cheap and predictable.
            let r = |i: u32| regs[i as usize];
            let v = match *op {
                Op::Const(c) => c,
                Op::Input(i) => inputs[i as usize],
                Op::Neg(a) => -r(a),
                Op::Add(a, b) => r(a) + r(b),
                Op::Sub(a, b) => r(a) - r(b),
                Op::Mul(a, b) => r(a) * r(b),
                Op::Div(a, b) => r(a) / r(b),
                Op::Cmp(op, a, b) => op.apply(r(a), r(b)),
                Op::Call1(f, a) => f.apply(r(a), 0.0, 0.0),
                Op::Call2(f, a, b) => f.apply(r(a), r(b), 0.0),
                Op::Call3(f, a, b, c) => f.apply(r(a), r(b), r(c)),
            };
            regs[k] = v;
        }
        for (o, &s) in out.iter_mut().zip(&self.outputs) {
            *o = regs[s as usize];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tape_agrees_with_direct_evaluation() {
        let mut p = Pool::new();
        let (x, y) = (p.var(0), p.var(1));
        let a = p.mul(x, y);
        let b = p.call(Func::Sat, &[a, x, y]);
        let c = p.call(Func::Max, &[b, x]);
        let d = p.div(c, y);
        let t = Tape::compile(&p, &[d, a]);
        let mut regs = t.registers();
        let mut out = [0.0; 2];
        for &(xv, yv) in &[(0.5, 3.0), (-2.0, 0.25), (4.0, 1.0)] {
            t.eval(&[xv, yv], &mut regs, &mut out);
            let direct = p.eval(d, &|v| if v == 0 { xv } else { yv });
            assert_eq!(out[0], direct);
            assert_eq!(out[1], xv * yv);
        }
    }
}
