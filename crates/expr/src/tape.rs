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

impl Op {
    /// The registers the instruction reads (the first `n` of the array).
    fn operands(&self) -> ([u32; 3], usize) {
        match *self {
            Op::Neg(a) | Op::Call1(_, a) => ([a, 0, 0], 1),
            Op::Add(a, b)
            | Op::Sub(a, b)
            | Op::Mul(a, b)
            | Op::Div(a, b)
            | Op::Cmp(_, a, b)
            | Op::Call2(_, a, b) => ([a, b, 0], 2),
            Op::Call3(_, a, b, c) => ([a, b, c], 3),
        }
    }

    /// The same instruction reading registers `r(a), r(b), ...` instead.
    fn remap(self, r: impl Fn(u32) -> u32) -> Op {
        match self {
            Op::Neg(a) => Op::Neg(r(a)),
            Op::Add(a, b) => Op::Add(r(a), r(b)),
            Op::Sub(a, b) => Op::Sub(r(a), r(b)),
            Op::Mul(a, b) => Op::Mul(r(a), r(b)),
            Op::Div(a, b) => Op::Div(r(a), r(b)),
            Op::Cmp(c, a, b) => Op::Cmp(c, r(a), r(b)),
            Op::Call1(f, a) => Op::Call1(f, r(a)),
            Op::Call2(f, a, b) => Op::Call2(f, r(a), r(b)),
            Op::Call3(f, a, b, c) => Op::Call3(f, r(a), r(b), r(c)),
        }
    }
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
        let tape = Tape {
            ops,
            consts,
            outputs,
            n_inputs,
        };
        tape.check_layout();
        tape
    }

    /// The invariant [`Tape::eval`]'s unchecked register accesses rest on: every operand
    /// of instruction `k` is a register below `n_inputs + consts + k` (an input, a
    /// constant, or a result computed before it), and every output is a register of the
    /// file. `compile` makes tapes in topological order, so this holds by construction;
    /// it is checked once here, not at every access of every evaluation.
    fn check_layout(&self) {
        let base = self.n_inputs + self.consts.len();
        for (k, op) in self.ops.iter().enumerate() {
            let (regs, n) = op.operands();
            let ok = regs[..n].iter().all(|&i| (i as usize) < base + k);
            assert!(ok, "tape instruction {k} reads a register not yet computed");
        }
        let n = base + self.ops.len();
        assert!(
            self.outputs.iter().all(|&o| (o as usize) < n),
            "tape output outside its register file"
        );
    }

    /// The tape of only the outputs `keep` (output `j` of the new tape is output
    /// `keep[j]` of this one): the instructions they do not need are dropped, the others
    /// kept in their order, so each kept output is computed by the same operations on the
    /// same values, bit for bit. The inputs are those of this tape (same layout), so a
    /// caller evaluates both on one input vector. For a loop that needs one of several
    /// outputs many times (the Newton iteration of one residual's observer).
    ///
    /// ```
    /// # use bgfdi_expr::{Pool, Tape};
    /// let mut p = Pool::new();
    /// let (x, y) = (p.var(0), p.var(1));
    /// let a = p.mul(x, y);
    /// let b = p.sub(x, y);
    /// let full = Tape::compile(&p, &[a, b]);
    /// let only_b = full.select(&[1]);
    /// assert_eq!((full.len(), only_b.len()), (2, 1));
    /// let mut out = [0.0];
    /// only_b.eval(&[5.0, 2.0], &mut only_b.registers(), &mut out);
    /// assert_eq!(out, [3.0]);
    /// ```
    ///
    /// # Panics
    /// If an index of `keep` is not an output of this tape.
    pub fn select(&self, keep: &[usize]) -> Tape {
        let base = self.n_inputs + self.consts.len();
        let n = base + self.ops.len();
        let mut needed = vec![false; n];
        for &k in keep {
            needed[self.outputs[k] as usize] = true;
        }
        // Operands precede their instruction: one backward pass marks what is needed.
        for k in (0..self.ops.len()).rev() {
            if !needed[base + k] {
                continue;
            }
            let (regs, n) = self.ops[k].operands();
            for &i in &regs[..n] {
                needed[i as usize] = true;
            }
        }
        // New registers: the inputs as they were, the constants needed, then the
        // instructions kept, in order.
        let mut new_of = vec![u32::MAX; n];
        for (i, slot) in new_of.iter_mut().enumerate().take(self.n_inputs) {
            *slot = i as u32;
        }
        let mut consts = Vec::new();
        for (c, &v) in self.consts.iter().enumerate() {
            if needed[self.n_inputs + c] {
                new_of[self.n_inputs + c] = (self.n_inputs + consts.len()) as u32;
                consts.push(v);
            }
        }
        let new_base = self.n_inputs + consts.len();
        let mut ops = Vec::new();
        for (k, op) in self.ops.iter().enumerate() {
            if !needed[base + k] {
                continue;
            }
            let op = op.remap(|i| new_of[i as usize]);
            new_of[base + k] = (new_base + ops.len()) as u32;
            ops.push(op);
        }
        let tape = Tape {
            ops,
            consts,
            outputs: keep
                .iter()
                .map(|&k| new_of[self.outputs[k] as usize])
                .collect(),
            n_inputs: self.n_inputs,
        };
        tape.check_layout();
        tape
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
        let p = regs.as_mut_ptr();
        for (k, op) in self.ops.iter().enumerate() {
            // Operands precede the operation (topological order).
            // SAFETY: `check_layout`, run by every constructor (`compile`, `select`; the
            // fields are private to this module), proved that
            // every operand of instruction `k` is a register below `base + k`, and the
            // assert above fixed `regs.len() == base + ops.len()`: every read and the
            // write at `base + k` are inside `regs`. All accesses go through `p`.
            let r = |i: u32| unsafe { *p.add(i as usize) };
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
            // SAFETY: `base + k < base + ops.len() == regs.len()` (see above).
            unsafe { *p.add(base + k) = v };
        }
        for (o, &s) in out.iter_mut().zip(&self.outputs) {
            *o = regs[s as usize];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The guard of the unchecked evaluation refuses an instruction that reads a register
    /// computed after it (or outside the file).
    #[test]
    #[should_panic(expected = "reads a register not yet computed")]
    fn layout_check_refuses_a_forward_read() {
        let t = Tape {
            // Inputs 0..2, no constants: instruction 0 is register 2 and may read 0 and 1.
            ops: vec![Op::Add(0, 2)],
            consts: Vec::new(),
            outputs: vec![2],
            n_inputs: 2,
        };
        t.check_layout();
    }

    #[test]
    fn layout_check_accepts_compiled_tapes() {
        let mut p = Pool::new();
        let (x, y) = (p.var(0), p.var(1));
        let a = p.mul(x, y);
        let b = p.sub(a, x);
        let t = Tape::compile(&p, &[b, a]);
        t.check_layout();
        let mut regs = t.registers();
        let mut out = [0.0; 2];
        t.eval(&[2.0, 5.0], &mut regs, &mut out);
        assert_eq!(out, [8.0, 10.0]);
    }

    /// A selected tape computes its outputs bit for bit as the full tape does, with only
    /// the instructions they need.
    #[test]
    fn select_keeps_the_outputs_bit_for_bit() {
        let mut p = Pool::new();
        let (x, y, z) = (p.var(0), p.var(1), p.var(2));
        let s = p.call(Func::Sin, &[x]);
        let a = p.mul(s, y);
        let two = p.num(2.0);
        let b = p.div(a, two);
        let c = p.call(Func::Exp, &[z]);
        let e = p.add(c, s);
        let full = Tape::compile(&p, &[a, e, b, x]);
        let mut regs = full.registers();
        for keep in [vec![0], vec![1], vec![2, 0], vec![3], vec![1, 1]] {
            let sub = full.select(&keep);
            assert!(sub.len() <= full.len());
            let mut sregs = sub.registers();
            for inp in [[0.3, -2.0, 1.5], [1e3, 7.0, -40.0], [f64::NAN, 1.0, 0.0]] {
                let mut all = [0.0; 4];
                full.eval(&inp, &mut regs, &mut all);
                let mut got = vec![0.0; keep.len()];
                sub.eval(&inp, &mut sregs, &mut got);
                for (j, &k) in keep.iter().enumerate() {
                    assert_eq!(got[j].to_bits(), all[k].to_bits(), "output {k} of {keep:?}");
                }
            }
        }
        // The exponential is not needed for output 2 (sin x · y / 2).
        assert_eq!(full.select(&[2]).len(), 3);
    }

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
