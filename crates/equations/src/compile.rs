//! Compilation of the equations into flat evaluation tapes, with a sparse Jacobian.
//!
//! Input layout of every tape: `[t, x_0 .. x_{n-1}, θ_0 .. θ_{p-1}, u_0 .. u_{s-1}]`
//! (time, states, parameters in model order, signal values in model order). Lets are
//! inlined and `pi` becomes a constant, so a tape reads nothing by name.

use crate::Equations;
use bgfdi_expr::{Id, Pool, Tape};
use bgfdi_model::Sym;

/// Compiled right-hand side, Jacobian and outputs of a system.
#[derive(Clone, Debug)]
pub struct Compiled {
    pub n_states: usize,
    pub n_params: usize,
    pub n_signals: usize,
    pub n_outputs: usize,
    rhs: Tape,
    jac: Tape,
    out: Tape,
    /// `(row, column)` of each structurally non-zero Jacobian entry, in the order
    /// [`Compiled::jacobian`] writes them.
    pub jac_pattern: Vec<(usize, usize)>,
    /// The compiled expressions (for inspection and the switching functions of nonsmooth laws).
    pub pool: Pool,
    pub rate_roots: Vec<Id>,
    pub output_roots: Vec<Id>,
}

/// Scratch memory for evaluation: make one per thread with [`Compiled::workspace`].
#[derive(Clone, Debug)]
pub struct Workspace {
    inputs: Vec<f64>,
    regs_rhs: Vec<f64>,
    regs_jac: Vec<f64>,
    regs_out: Vec<f64>,
}

impl Equations {
    /// Compile into flat tapes (see the module docs for the input layout).
    pub fn compile(&self) -> Compiled {
        let n = self.states.len();
        let np = self.n_params;
        let mut target = Pool::new();
        let pi = std::f64::consts::PI;
        // Lets first (they only use parameters, pi and earlier lets).
        let mut let_ids: Vec<Id> = Vec::with_capacity(self.lets.len());
        let map_var = |t: &mut Pool, v: u32, let_ids: &[Id], syms: &[Sym], n_syms: usize| -> Id {
            let v = v as usize;
            if v >= n_syms {
                return t.var((1 + (v - n_syms)) as u32);
            }
            match syms[v] {
                Sym::Time => t.var(0),
                Sym::Param(j) => t.var((1 + n + j) as u32),
                Sym::Signal(k) => t.var((1 + n + np + k) as u32),
                Sym::Pi => t.num(pi),
                Sym::Let(i) => let_ids.get(i).copied().unwrap_or_else(|| t.num(f64::NAN)),
                // Locals and sensors are substituted during derivation.
                Sym::Local(_) | Sym::Sensor(_) => t.num(f64::NAN),
            }
        };
        for (_, e) in &self.lets {
            let id = self.pool.export(&[*e], &mut target, |t, v| {
                map_var(t, v, &let_ids, &self.syms, self.n_syms)
            })[0];
            let_ids.push(id);
        }
        let rate_roots = self.pool.export(&self.rates, &mut target, |t, v| {
            map_var(t, v, &let_ids, &self.syms, self.n_syms)
        });
        let out_exprs: Vec<Id> = self.outputs.iter().map(|o| o.expr).collect();
        let output_roots = self.pool.export(&out_exprs, &mut target, |t, v| {
            map_var(t, v, &let_ids, &self.syms, self.n_syms)
        });

        // Sparse Jacobian by symbolic differentiation, row by row, only with respect to
        // the states each row actually uses.
        let mut pattern = Vec::new();
        let mut entries = Vec::new();
        for (i, &r) in rate_roots.iter().enumerate() {
            let cols: Vec<usize> = target
                .vars(r)
                .into_iter()
                .filter(|&v| v >= 1 && (v as usize) <= n)
                .map(|v| v as usize - 1)
                .collect();
            for j in cols {
                let d = target.diff(r, (1 + j) as u32);
                if target.as_num(d) == Some(0.0) {
                    continue;
                }
                pattern.push((i, j));
                entries.push(d);
            }
        }
        let rhs = Tape::compile(&target, &rate_roots);
        let jac = Tape::compile(&target, &entries);
        let out = Tape::compile(&target, &output_roots);
        Compiled {
            n_states: n,
            n_params: np,
            n_signals: self.n_signals,
            n_outputs: self.outputs.len(),
            rhs,
            jac,
            out,
            jac_pattern: pattern,
            pool: target,
            rate_roots,
            output_roots,
        }
    }
}

impl Compiled {
    /// Length of the input vector.
    pub fn n_inputs(&self) -> usize {
        1 + self.n_states + self.n_params + self.n_signals
    }

    /// Scratch memory for [`Compiled::rhs`], [`Compiled::jacobian`] and [`Compiled::outputs`].
    pub fn workspace(&self) -> Workspace {
        Workspace {
            inputs: vec![0.0; self.n_inputs()],
            regs_rhs: self.rhs.registers(),
            regs_jac: self.jac.registers(),
            regs_out: self.out.registers(),
        }
    }

    #[inline]
    fn load(&self, t: f64, x: &[f64], theta: &[f64], u: &[f64], ws: &mut Workspace) {
        let n = self.n_states;
        let np = self.n_params;
        ws.inputs[0] = t;
        ws.inputs[1..1 + n].copy_from_slice(&x[..n]);
        ws.inputs[1 + n..1 + n + np].copy_from_slice(&theta[..np]);
        ws.inputs[1 + n + np..].copy_from_slice(&u[..self.n_signals]);
    }

    /// `dx = f(t, x, θ, u)`. No allocation.
    ///
    /// # Panics
    /// If a slice is shorter than the system's dimension.
    #[inline]
    pub fn rhs(
        &self,
        t: f64,
        x: &[f64],
        theta: &[f64],
        u: &[f64],
        dx: &mut [f64],
        ws: &mut Workspace,
    ) {
        self.load(t, x, theta, u, ws);
        self.rhs.eval(&ws.inputs, &mut ws.regs_rhs, dx);
    }

    /// Non-zero Jacobian entries `∂f_i/∂x_j`, in [`Compiled::jac_pattern`] order.
    #[inline]
    pub fn jacobian(
        &self,
        t: f64,
        x: &[f64],
        theta: &[f64],
        u: &[f64],
        values: &mut [f64],
        ws: &mut Workspace,
    ) {
        self.load(t, x, theta, u, ws);
        self.jac.eval(&ws.inputs, &mut ws.regs_jac, values);
    }

    /// Dense row-major Jacobian (`n × n`), for small systems and tests.
    pub fn jacobian_dense(
        &self,
        t: f64,
        x: &[f64],
        theta: &[f64],
        u: &[f64],
        jac: &mut [f64],
        ws: &mut Workspace,
    ) {
        let mut vals = vec![0.0; self.jac_pattern.len()];
        self.jacobian(t, x, theta, u, &mut vals, ws);
        jac.iter_mut().for_each(|v| *v = 0.0);
        for (k, &(i, j)) in self.jac_pattern.iter().enumerate() {
            jac[i * self.n_states + j] = vals[k];
        }
    }

    /// Sensor outputs `y = g(t, x, θ, u)`.
    #[inline]
    pub fn outputs(
        &self,
        t: f64,
        x: &[f64],
        theta: &[f64],
        u: &[f64],
        y: &mut [f64],
        ws: &mut Workspace,
    ) {
        self.load(t, x, theta, u, ws);
        self.out.eval(&ws.inputs, &mut ws.regs_out, y);
    }

    /// Number of tape instructions (right-hand side, Jacobian, outputs).
    pub fn tape_sizes(&self) -> (usize, usize, usize) {
        (self.rhs.len(), self.jac.len(), self.out.len())
    }
}
