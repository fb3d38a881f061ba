//! A compiled, flat evaluation program ("tape") over a set of root expressions.
//!
//! Compilation walks the DAG once; evaluation is a single loop over instructions writing into
//! a caller-owned register file: no allocation, no name look-up, no recursion per call.
//!
//! Register layout: `[inputs | constants | computed]`. Inputs are copied in with one
//! `copy_from_slice`, constants are written once when the register file is made, so the
//! instruction loop only computes operations.

use crate::pool::{CmpOp, Id, Node, Pool};
use crate::FastHashMap as HashMap;
use crate::Func;

#[derive(Clone, Copy, Debug)]
enum Op {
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
    consts: Vec<f64>,
    outputs: Vec<u32>,
    n_inputs: usize,
}

impl Tape {
    /// Compile the expressions `roots` of `pool`; output `k` of [`Tape::eval`] is `roots[k]`.
    pub fn compile(pool: &Pool, roots: &[Id]) -> Tape {
        let order = pool.reachable(roots);
        let n_inputs = order
            .iter()
            .filter_map(|&id| match pool.node(id) {
                Node::Var(v) => Some(v as usize + 1),
                _ => None,
            })
            .max()
            .unwrap_or(0);
        let mut consts = Vec::new();
        for &id in &order {
            if let Node::Num(bits) = pool.node(id) {
                consts.push(f64::from_bits(bits));
            }
        }
        let base = (n_inputs + consts.len()) as u32;
        let mut slot: HashMap<Id, u32> =
            HashMap::with_capacity_and_hasher(order.len(), Default::default());
        let mut ops = Vec::with_capacity(order.len());
        let mut next_const = n_inputs as u32;
        for id in order {
            let s = |c: Id| slot[&c];
            let op = match pool.node(id) {
                Node::Num(_) => {
                    slot.insert(id, next_const);
                    next_const += 1;
                    continue;
                }
                Node::Var(v) => {
                    slot.insert(id, v);
                    continue;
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
            slot.insert(id, base + ops.len() as u32);
            ops.push(op);
        }
        let outputs = roots.iter().map(|r| slot[r]).collect();
        Tape {
            ops,
            consts,
            outputs,
            n_inputs,
        }
    }

    /// A register file of the right size for [`Tape::eval`], with the constants in place;
    /// allocate it once and reuse it.
    pub fn registers(&self) -> Vec<f64> {
        let mut r = vec![0.0; self.n_inputs + self.consts.len() + self.ops.len()];
        r[self.n_inputs..self.n_inputs + self.consts.len()].copy_from_slice(&self.consts);
        r
    }

    /// Number of instructions (operations; inputs and constants are not instructions).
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
        let n_in = self.n_inputs;
        let base = n_in + self.consts.len();
        assert!(
            regs.len() == base + self.ops.len()
                && inputs.len() >= n_in
                && out.len() >= self.outputs.len()
        );
        regs[..n_in].copy_from_slice(&inputs[..n_in]);
        for (k, op) in self.ops.iter().enumerate() {
            // Operands precede the operation (topological order).
            let r = |i: u32| regs[i as usize];
            let v = match *op {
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
            regs[base + k] = v;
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
        let three = p.num(3.0);
        let d = p.div(c, y);
        let e = p.add(d, three);
        let t = Tape::compile(&p, &[e, a, x, three]);
        let mut regs = t.registers();
        let mut out = [0.0; 4];
        for &(xv, yv) in &[(0.5, 3.0), (-2.0, 0.25), (4.0, 1.0)] {
            t.eval(&[xv, yv], &mut regs, &mut out);
            let direct = p.eval(e, &|v| if v == 0 { xv } else { yv });
            assert_eq!(out[0], direct);
            assert_eq!(out[1], xv * yv);
            assert_eq!(out[2], xv);
            assert_eq!(out[3], 3.0);
        }
    }
}
