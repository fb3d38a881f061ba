//! Compilation of the equations into flat evaluation tapes, with a sparse Jacobian.
//!
//! Input layout of every tape: `[t, x_0 .. x_{n-1}, θ_0 .. θ_{p-1}, u_0 .. u_{s-1},
//! w_0 .. w_{m-1}]` (time, states, parameters in model order, signal values in model
//! order, then the unknowns of [`Equations::unknowns`]). Lets are inlined and `pi` becomes
//! a constant, so a tape reads nothing by name.
//!
//! **Unknowns** (nonlinear algebraic loops, laws used in the causality they are not
//! written in and with no closed-form inverse, nonlinearly coupled dependent storage) are
//! solved before every evaluation: Newton's method on `G(t, x, θ, u, w) = 0` with the
//! symbolic Jacobian `∂G/∂w`, a backtracking line search on `|G|`, started from the last
//! solution (so that along a trajectory it converges in one or two iterations), with a
//! bracketing fallback for a single unknown. The Jacobian of the right-hand side includes
//! the implicit part, `df/dx = ∂f/∂x - ∂f/∂w (∂G/∂w)⁻¹ ∂G/∂x`. A solve that fails leaves
//! NaN and is reported by [`Compiled::implicit_failure`].

use crate::Equations;
use bgfdi_expr::{Id, Pool, Tape};
use bgfdi_model::Sym;

/// The variable-to-tape layout every compiled tape shares (the behavioural equations'
/// and the DBG's residuals): model symbols go to fixed input slots (time, parameters in
/// model order, signals in model order), `pi` becomes a constant, lets are inlined
/// (exported once, in order, from the symbols and earlier lets), a symbol with no value
/// in a tape (a local, sensor or bond variable, all substituted during derivation) reads
/// NaN; the variables past the symbols (states, measured signals, unknowns, ...) are
/// placed by the caller's rule `other`, given their index past the symbols.
///
/// ```
/// use bgfdi_equations::TapeInputs;
/// use bgfdi_expr::Pool;
/// use bgfdi_model::Sym;
/// let syms = [Sym::Time, Sym::Param(bgfdi_model::ParamId(0)), Sym::Pi];
/// // Time at input 0, the parameters from input 3; variable 3 (the first past the
/// // symbols) at input 1.
/// let inputs = TapeInputs::new(&syms, 0, 3, 4, &|t: &mut Pool, r: usize| t.var(1 + r as u32));
/// let mut src = Pool::new();
/// let (p0, x) = (src.var(1), src.var(3));
/// let e = src.mul(p0, x);
/// let mut tape_pool = Pool::new();
/// let root = inputs.export(&src, &[e], &mut tape_pool)[0];
/// assert_eq!(tape_pool.vars(root), [1, 3]);
/// ```
pub struct TapeInputs<'s> {
    syms: &'s [Sym],
    time: u32,
    params: u32,
    signals: u32,
    lets: Vec<Id>,
    other: &'s dyn Fn(&mut Pool, usize) -> Id,
}

impl<'s> TapeInputs<'s> {
    /// The layout of `syms` with time at input `time`, parameter `j` at `params + j`,
    /// signal `k` at `signals + k`, and variable `syms.len() + r` wherever `other(r)`
    /// puts it. No let is known until [`TapeInputs::export_lets`].
    pub fn new(
        syms: &'s [Sym],
        time: u32,
        params: u32,
        signals: u32,
        other: &'s dyn Fn(&mut Pool, usize) -> Id,
    ) -> TapeInputs<'s> {
        TapeInputs {
            syms,
            time,
            params,
            signals,
            lets: Vec::new(),
            other,
        }
    }

    /// Export the lets' expressions `lets` of `pool` (in model order: each may read the
    /// earlier ones) into `target`, to be inlined wherever a later export reads them.
    pub fn export_lets(&mut self, pool: &Pool, lets: &[Id], target: &mut Pool) {
        for &e in lets {
            let id = self.export(pool, &[e], target)[0];
            self.lets.push(id);
        }
    }

    /// `roots` of `pool`, exported into `target` with this layout.
    pub fn export(&self, pool: &Pool, roots: &[Id], target: &mut Pool) -> Vec<Id> {
        pool.export(roots, target, |t, v| self.var(t, v))
    }

    fn var(&self, t: &mut Pool, v: u32) -> Id {
        let v = v as usize;
        let Some(&sym) = self.syms.get(v) else {
            return (self.other)(t, v - self.syms.len());
        };
        match sym {
            Sym::Time => t.var(self.time),
            Sym::Param(j) => t.var(self.params + j.index() as u32),
            Sym::Signal(k) => t.var(self.signals + k.index() as u32),
            Sym::Pi => t.num(std::f64::consts::PI),
            Sym::Let(i) => self
                .lets
                .get(i.index())
                .copied()
                .unwrap_or_else(|| t.num(f64::NAN)),
            Sym::Local(_) | Sym::Sensor(_) | Sym::State(_) | Sym::Effort(_) | Sym::Flow(_) => {
                t.num(f64::NAN)
            }
        }
    }
}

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
    /// Co-energy variables of the states' elements (see [`Equations::coenergy`]).
    coe: Tape,
    /// `(row, column)` of each structurally non-zero Jacobian entry, in the order
    /// [`Compiled::jacobian`] writes them.
    pub jac_pattern: Vec<(usize, usize)>,
    /// The compiled expressions (for inspection and the switching functions of nonsmooth laws).
    pub pool: Pool,
    pub rate_roots: Vec<Id>,
    pub output_roots: Vec<Id>,
    block: Option<Block>,
}

/// The tapes of the unknowns solved at every evaluation, with what the Jacobian of the
/// right-hand side needs of them.
#[derive(Clone, Debug)]
struct Block {
    imp: ImplicitBlock,
    /// `∂G/∂x` for the states in `g_states`, dense row-major `m × g_states.len()`.
    gx: Tape,
    /// `∂f/∂w`, dense row-major `n × m`.
    fw: Tape,
    g_states: Vec<usize>,
}

/// Unknowns `w` solved from `G(…, w) = 0` before a tape is evaluated: the last `m` slots of
/// the tape's input vector. Shared by the behavioural equations and the residuals of the
/// Diagnostic Bond Graph.
///
/// Newton's method with the symbolic Jacobian `∂G/∂w` and a backtracking line search on
/// `max |G|`, from the last solution (so that along a trajectory it converges in one or
/// two iterations), then from zero; for a single unknown, a bracketing search outwards
/// from the start and bisection. A failed solve leaves NaN and records why.
#[derive(Clone, Debug)]
pub struct ImplicitBlock {
    m: usize,
    /// `G(w)`, `m` values.
    g: Tape,
    /// `∂G/∂w`, dense row-major `m × m`.
    gw: Tape,
    names: Vec<String>,
}

/// Scratch memory and the warm start of an [`ImplicitBlock`].
#[derive(Clone, Debug)]
pub struct BlockScratch {
    w: Vec<f64>,
    regs_g: Vec<f64>,
    regs_gw: Vec<f64>,
    g: Vec<f64>,
    gw: Vec<f64>,
    /// Set when a solve failed: the time input, and what failed.
    failure: Option<(f64, String)>,
    /// Sign of `det ∂G/∂w` at the last solution (0 before the first).
    det_sign: f64,
}

/// Largest number of Newton iterations per solve.
const NEWTON_MAX: usize = 60;

/// Scratch memory for evaluation: make one per thread with [`Compiled::workspace`].
#[derive(Clone, Debug)]
pub struct Workspace {
    inputs: Vec<f64>,
    regs_rhs: Vec<f64>,
    regs_jac: Vec<f64>,
    regs_out: Vec<f64>,
    block: Option<BlockScratch>,
    regs_gx: Vec<f64>,
    regs_fw: Vec<f64>,
}

impl Equations {
    /// Compile into flat tapes (see the module docs for the input layout).
    pub fn compile(&self) -> Compiled {
        let n = self.states.len();
        let np = self.n_params;
        let ns = self.n_signals;
        let m = self.unknowns.len();
        let mut target = Pool::new();
        // Past the symbols: the states (inputs 1..=n), then the unknowns after the
        // parameters and signals.
        let other = |t: &mut Pool, r: usize| -> Id {
            if r >= n {
                t.var((1 + n + np + ns + (r - n)) as u32)
            } else {
                t.var((1 + r) as u32)
            }
        };
        debug_assert_eq!(self.syms.len(), self.n_syms);
        let mut inputs =
            TapeInputs::new(&self.syms, 0, (1 + n) as u32, (1 + n + np) as u32, &other);
        // Lets first (they only use parameters, pi and earlier lets).
        let lets: Vec<Id> = self.lets.iter().map(|(_, e)| *e).collect();
        inputs.export_lets(&self.pool, &lets, &mut target);
        let rate_roots = inputs.export(&self.pool, &self.rates, &mut target);
        let coenergy_roots = inputs.export(&self.pool, &self.coenergy, &mut target);
        let out_exprs: Vec<Id> = self.outputs.iter().map(|o| o.expr).collect();
        let output_roots = inputs.export(&self.pool, &out_exprs, &mut target);

        let res_exprs: Vec<Id> = self.unknowns.iter().map(|u| u.residual).collect();
        let res_roots = inputs.export(&self.pool, &res_exprs, &mut target);
        let w0 = (1 + n + np + ns) as u32;
        let is_state = |v: u32| v >= 1 && (v as usize) <= n;
        let is_w = |v: u32| v >= w0 && v < w0 + m as u32;

        // Sparse Jacobian by symbolic differentiation, row by row, only with respect to
        // the states each row actually uses — directly, or through the unknowns.
        let g_states: Vec<usize> = {
            let mut c: Vec<usize> = res_roots
                .iter()
                .flat_map(|&r| target.vars(r))
                .filter(|&v| is_state(v))
                .map(|v| v as usize - 1)
                .collect();
            c.sort_unstable();
            c.dedup();
            c
        };
        let mut pattern = Vec::new();
        let mut entries = Vec::new();
        let mut f_w = Vec::new();
        for (i, &r) in rate_roots.iter().enumerate() {
            let vars = target.vars(r);
            let mut cols: Vec<usize> = vars
                .iter()
                .filter(|&&v| is_state(v))
                .map(|&v| v as usize - 1)
                .collect();
            let through_w = vars.iter().any(|&v| is_w(v));
            if through_w {
                cols.extend(g_states.iter().copied());
                cols.sort_unstable();
                cols.dedup();
            }
            for j in cols {
                let d = target.diff(r, (1 + j) as u32);
                if !through_w && target.as_num(d) == Some(0.0) {
                    continue;
                }
                pattern.push((i, j));
                entries.push(d);
            }
            for k in 0..m {
                f_w.push(target.diff(r, w0 + k as u32));
            }
        }
        let block = (m > 0).then(|| {
            let mut gx = Vec::with_capacity(m * g_states.len());
            for &g in &res_roots {
                for &j in &g_states {
                    gx.push(target.diff(g, (1 + j) as u32));
                }
            }
            Block {
                imp: ImplicitBlock::new(
                    &mut target,
                    &res_roots,
                    w0,
                    self.unknowns.iter().map(|u| u.name.clone()).collect(),
                ),
                gx: Tape::compile(&target, &gx),
                fw: Tape::compile(&target, &f_w),
                g_states: g_states.clone(),
            }
        });
        let rhs = Tape::compile(&target, &rate_roots);
        let jac = Tape::compile(&target, &entries);
        let out = Tape::compile(&target, &output_roots);
        let coe = Tape::compile(&target, &coenergy_roots);
        Compiled {
            n_states: n,
            n_params: np,
            n_signals: self.n_signals,
            n_outputs: self.outputs.len(),
            rhs,
            jac,
            out,
            jac_pattern: pattern,
            coe,
            pool: target,
            rate_roots,
            output_roots,
            block,
        }
    }
}

/// The tapes of forward parametric sensitivities (see [`Compiled::sensitivity_tapes`]):
/// `∂f/∂θ` (`n × p`), `∂g/∂x` (`n_outputs × n`) and `∂g/∂θ` (`n_outputs × p`), dense
/// row-major, by symbolic differentiation of the compiled rates and outputs.
#[derive(Clone, Debug)]
pub struct SensitivityTapes {
    /// Rows of each block, in order: `n`, `n_outputs`, `n_outputs`; columns `p`, `n`, `p`.
    pub n: usize,
    pub n_outputs: usize,
    pub p: usize,
    f_theta: Tape,
    g_x: Tape,
    g_theta: Tape,
}

impl SensitivityTapes {
    /// Evaluate the three blocks at the inputs loaded by [`Compiled::load_inputs`].
    pub fn eval(&self, inputs: &[f64], f_theta: &mut [f64], g_x: &mut [f64], g_theta: &mut [f64]) {
        self.f_theta
            .eval(inputs, &mut self.f_theta.registers(), f_theta);
        self.g_x.eval(inputs, &mut self.g_x.registers(), g_x);
        self.g_theta
            .eval(inputs, &mut self.g_theta.registers(), g_theta);
    }
}

impl Compiled {
    /// The tapes of the sensitivities to the parameters `params` (model order indices):
    /// what the forward sensitivity equations `Ṡ = ∂f/∂x S + ∂f/∂θ`, `∂y/∂θ = ∂g/∂x S +
    /// ∂g/∂θ` need besides the Jacobian. `None` for a system that solves unknowns with
    /// every evaluation (their implicit dependence on θ is not differentiated).
    pub fn sensitivity_tapes(&self, params: &[usize]) -> Option<SensitivityTapes> {
        if self.block.is_some() || params.iter().any(|&j| j >= self.n_params) {
            return None;
        }
        let n = self.n_states;
        let mut pool = self.pool.clone();
        let slot = |j: usize| (1 + n + j) as u32;
        let mut f_theta = Vec::with_capacity(n * params.len());
        for &r in &self.rate_roots {
            for &j in params {
                f_theta.push(pool.diff(r, slot(j)));
            }
        }
        let (mut g_x, mut g_theta) = (Vec::new(), Vec::new());
        for &r in &self.output_roots {
            for i in 0..n {
                g_x.push(pool.diff(r, (1 + i) as u32));
            }
            for &j in params {
                g_theta.push(pool.diff(r, slot(j)));
            }
        }
        Some(SensitivityTapes {
            n,
            n_outputs: self.output_roots.len(),
            p: params.len(),
            f_theta: Tape::compile(&pool, &f_theta),
            g_x: Tape::compile(&pool, &g_x),
            g_theta: Tape::compile(&pool, &g_theta),
        })
    }

    /// Length of the input vector (time, states, parameters, signals, unknowns).
    pub fn n_inputs(&self) -> usize {
        1 + self.n_states + self.n_params + self.n_signals + self.n_unknowns()
    }

    /// Number of unknowns solved at every evaluation (0 for explicit systems).
    pub fn n_unknowns(&self) -> usize {
        self.block.as_ref().map_or(0, |b| b.imp.m)
    }

    /// Scratch memory for [`Compiled::rhs`], [`Compiled::jacobian`] and [`Compiled::outputs`].
    pub fn workspace(&self) -> Workspace {
        let b = self.block.as_ref();
        Workspace {
            inputs: vec![0.0; self.n_inputs()],
            regs_rhs: self.rhs.registers(),
            regs_jac: self.jac.registers(),
            regs_out: self.out.registers(),
            block: b.map(|b| b.imp.scratch()),
            regs_gx: b.map(|b| b.gx.registers()).unwrap_or_default(),
            regs_fw: b.map(|b| b.fw.registers()).unwrap_or_default(),
        }
    }

    /// Fill the input vector: time, states, parameters, signals, and the unknowns solved
    /// for them. Returns the inputs (the layout of the module docs).
    pub fn load_inputs<'w>(
        &self,
        t: f64,
        x: &[f64],
        theta: &[f64],
        u: &[f64],
        ws: &'w mut Workspace,
    ) -> &'w [f64] {
        self.load(t, x, theta, u, ws);
        &ws.inputs
    }

    /// The failure of a solve of the unknowns since the workspace was made (or since
    /// [`Compiled::clear_failure`]), as a message naming them.
    pub fn implicit_failure(&self, ws: &Workspace) -> Option<String> {
        ws.block.as_ref().and_then(|b| b.failure())
    }

    /// The time of that failure (the time input of the failed solve).
    pub fn implicit_failure_time(&self, ws: &Workspace) -> Option<f64> {
        ws.block.as_ref().and_then(|b| b.failure_time())
    }

    /// Forget a recorded failure.
    pub fn clear_failure(&self, ws: &mut Workspace) {
        if let Some(b) = &mut ws.block {
            b.failure = None;
        }
    }

    #[inline]
    fn load(&self, t: f64, x: &[f64], theta: &[f64], u: &[f64], ws: &mut Workspace) {
        let n = self.n_states;
        let np = self.n_params;
        let ns = self.n_signals;
        ws.inputs[0] = t;
        ws.inputs[1..1 + n].copy_from_slice(&x[..n]);
        ws.inputs[1 + n..1 + n + np].copy_from_slice(&theta[..np]);
        ws.inputs[1 + n + np..1 + n + np + ns].copy_from_slice(&u[..ns]);
        if let (Some(b), Some(bs)) = (&self.block, &mut ws.block) {
            b.imp.solve(&mut ws.inputs, bs);
        }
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
        if let Some(b) = &self.block {
            self.implicit_jacobian(b, values, ws);
        }
    }

    /// Add `-∂f/∂w (∂G/∂w)⁻¹ ∂G/∂x` to the direct entries.
    fn implicit_jacobian(&self, b: &Block, values: &mut [f64], ws: &mut Workspace) {
        let (m, n, ng) = (b.imp.m, self.n_states, b.g_states.len());
        let mut gx = vec![0.0; m * ng];
        let mut fw = vec![0.0; n * m];
        let Some(bs) = ws.block.as_mut() else { return };
        b.imp.gw.eval(&ws.inputs, &mut bs.regs_gw, &mut bs.gw);
        b.gx.eval(&ws.inputs, &mut ws.regs_gx, &mut gx);
        b.fw.eval(&ws.inputs, &mut ws.regs_fw, &mut fw);
        // dw/dx = -(∂G/∂w)⁻¹ ∂G/∂x, column by column.
        let mut lu = bs.gw.clone();
        let mut dw = vec![0.0; m * ng];
        let mut col = vec![0.0; m];
        let mut factored = lu_factor(&mut lu, m);
        for c in 0..ng {
            for k in 0..m {
                col[k] = -gx[k * ng + c];
            }
            match &mut factored {
                Some(piv) => lu_apply(&lu, piv, &mut col, m),
                None => col.iter_mut().for_each(|v| *v = f64::NAN),
            }
            for k in 0..m {
                dw[k * ng + c] = col[k];
            }
        }
        for (e, &(i, j)) in self.jac_pattern.iter().enumerate() {
            let Some(c) = b.g_states.iter().position(|&s| s == j) else {
                continue;
            };
            let mut acc = 0.0;
            for k in 0..m {
                let f = fw[i * m + k];
                if f != 0.0 {
                    acc += f * dw[k * ng + c];
                }
            }
            values[e] += acc;
        }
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

    /// The co-energy variable of each state's element (effort of a C, flow of an I).
    pub fn coenergy(
        &self,
        t: f64,
        x: &[f64],
        theta: &[f64],
        u: &[f64],
        out: &mut [f64],
        ws: &mut Workspace,
    ) {
        self.load(t, x, theta, u, ws);
        let mut regs = self.coe.registers();
        self.coe.eval(&ws.inputs, &mut regs, out);
    }

    /// Names of the unknowns solved at every evaluation.
    pub fn unknown_names(&self) -> &[String] {
        self.block.as_ref().map_or(&[], |b| &b.imp.names)
    }

    /// Number of tape instructions (right-hand side, Jacobian, outputs).
    pub fn tape_sizes(&self) -> (usize, usize, usize) {
        (self.rhs.len(), self.jac.len(), self.out.len())
    }
}

/// LU factorization with partial pivoting in place (row-major `m × m`), the row order in
/// `piv` (length `m`); false when a pivot is zero or not finite. Allocation-free, for
/// per-sample solves (the DBG's implicit trapezoid uses it too).
pub fn lu_factor_into(a: &mut [f64], m: usize, piv: &mut [usize]) -> bool {
    for (i, p) in piv.iter_mut().enumerate().take(m) {
        *p = i;
    }
    for k in 0..m {
        let (p, best) = (k..m)
            .map(|r| (r, a[r * m + k].abs()))
            .fold((k, -1.0), |acc, x| if x.1 > acc.1 { x } else { acc });
        if best == 0.0 || !best.is_finite() {
            return false;
        }
        if p != k {
            for c in 0..m {
                a.swap(k * m + c, p * m + c);
            }
            piv.swap(k, p);
        }
        let d = a[k * m + k];
        for r in k + 1..m {
            let f = a[r * m + k] / d;
            a[r * m + k] = f;
            for c in k + 1..m {
                a[r * m + c] -= f * a[k * m + c];
            }
        }
    }
    true
}

/// Solve with a factorization of [`lu_factor_into`], in place (`tmp`: scratch of length
/// `m`).
pub fn lu_apply_into(lu: &[f64], piv: &[usize], b: &mut [f64], tmp: &mut [f64], m: usize) {
    for r in 0..m {
        tmp[r] = b[piv[r]];
    }
    b[..m].copy_from_slice(&tmp[..m]);
    for r in 0..m {
        for c in 0..r {
            b[r] -= lu[r * m + c] * b[c];
        }
    }
    for r in (0..m).rev() {
        for c in r + 1..m {
            b[r] -= lu[r * m + c] * b[c];
        }
        b[r] /= lu[r * m + r];
    }
}

/// [`lu_factor_into`], the pivots returned.
fn lu_factor(a: &mut [f64], m: usize) -> Option<Vec<usize>> {
    let mut piv = vec![0; m];
    lu_factor_into(a, m, &mut piv).then_some(piv)
}

/// [`lu_apply_into`] with its own scratch.
fn lu_apply(lu: &[f64], piv: &[usize], b: &mut [f64], m: usize) {
    let mut tmp = vec![0.0; m];
    lu_apply_into(lu, piv, b, &mut tmp, m);
}

/// Solve `a x = b` (overwrites both); false when singular.
fn lu_solve(a: &mut [f64], b: &mut [f64], m: usize) -> bool {
    match lu_factor(a, m) {
        Some(piv) => {
            lu_apply(a, &piv, b, m);
            b.iter().all(|v| v.is_finite())
        }
        None => false,
    }
}

impl ImplicitBlock {
    /// Compile the residuals `G` (roots in `pool`) whose unknowns are the variables
    /// `w0 .. w0 + residuals.len()`, the last slots of the tapes' input vector.
    pub fn new(pool: &mut Pool, residuals: &[Id], w0: u32, names: Vec<String>) -> ImplicitBlock {
        let m = residuals.len();
        let mut gw = Vec::with_capacity(m * m);
        for &g in residuals {
            for k in 0..m {
                gw.push(pool.diff(g, w0 + k as u32));
            }
        }
        ImplicitBlock {
            m,
            g: Tape::compile(pool, residuals),
            gw: Tape::compile(pool, &gw),
            names,
        }
    }

    /// Number of unknowns.
    pub fn len(&self) -> usize {
        self.m
    }

    /// True when there is no unknown.
    pub fn is_empty(&self) -> bool {
        self.m == 0
    }

    /// Names of the unknowns.
    pub fn names(&self) -> &[String] {
        &self.names
    }

    /// Scratch memory (one per thread).
    pub fn scratch(&self) -> BlockScratch {
        BlockScratch {
            w: vec![0.0; self.m],
            regs_g: self.g.registers(),
            regs_gw: self.gw.registers(),
            g: vec![0.0; self.m],
            gw: vec![0.0; self.m * self.m],
            failure: None,
            det_sign: 0.0,
        }
    }

    /// Solve for the unknowns in the last `m` slots of `inputs` (the other slots filled
    /// in); true on success. On failure they are NaN and the scratch records why.
    pub fn solve(&self, inputs: &mut [f64], s: &mut BlockScratch) -> bool {
        let m = self.m;
        let w0 = inputs.len() - m;
        let start: Vec<f64> = if s.w.iter().all(|v| v.is_finite()) {
            s.w.clone()
        } else {
            vec![0.0; m]
        };
        let ok = self.newton(inputs, s, &start)
            || (start.iter().any(|&v| v != 0.0) && self.newton(inputs, s, &vec![0.0; m]))
            || (m == 1 && self.bracket(inputs, s, start[0]))
            || self.levenberg_marquardt(inputs, s, &start);
        if ok {
            // A monotone law (a well-posed loop) keeps the sign of det ∂G/∂w; a change of
            // sign means the solution passed a turning point, where another solution
            // exists: the answer is no longer unique, so it is an error, not a value.
            let sign = self.det_sign(inputs, s);
            if sign != 0.0 && s.det_sign != 0.0 && sign != s.det_sign {
                for v in &mut inputs[w0..] {
                    *v = f64::NAN;
                }
                if s.failure.is_none() {
                    s.failure = Some((
                        inputs[0],
                        format!(
                            "{} is not monotone on the range it is used: the derivative of its equation changed sign, so it has more than one solution here",
                            self.names.iter().map(|n| format!("`{n}`")).collect::<Vec<_>>().join(", ")
                        ),
                    ));
                }
                return false;
            }
            if sign != 0.0 {
                s.det_sign = sign;
            }
            s.w.copy_from_slice(&inputs[w0..]);
            return true;
        }
        for v in &mut inputs[w0..] {
            *v = f64::NAN;
        }
        if s.failure.is_none() {
            s.failure = Some((
                inputs[0],
                format!(
                    "no solution found for {} (Newton's method{} failed): the algebraic loop or inverted law has no solution here, or it is not monotone on the range it is used",
                    self.names.iter().map(|n| format!("`{n}`")).collect::<Vec<_>>().join(", "),
                    if m == 1 { " and bracketing" } else { "" }
                ),
            ));
        }
        false
    }

    /// Sign of `det ∂G/∂w` at the inputs (0 when singular or not finite).
    fn det_sign(&self, inputs: &[f64], s: &mut BlockScratch) -> f64 {
        let m = self.m;
        self.gw.eval(inputs, &mut s.regs_gw, &mut s.gw);
        let mut a = s.gw.clone();
        let Some(piv) = lu_factor(&mut a, m) else {
            return 0.0;
        };
        let mut sign = 1.0;
        for k in 0..m {
            sign *= a[k * m + k].signum();
        }
        // Parity of the row permutation.
        let mut seen = vec![false; m];
        for start in 0..m {
            if seen[start] {
                continue;
            }
            let mut len = 0;
            let mut j = start;
            while !seen[j] {
                seen[j] = true;
                j = piv[j];
                len += 1;
            }
            if len % 2 == 0 {
                sign = -sign;
            }
        }
        sign
    }

    fn residual(&self, inputs: &[f64], s: &mut BlockScratch) -> f64 {
        self.g.eval(inputs, &mut s.regs_g, &mut s.g);
        s.g.iter().fold(0.0f64, |a, v| {
            if v.is_nan() {
                f64::INFINITY
            } else {
                a.max(v.abs())
            }
        })
    }

    /// `∂G/∂w` into `s.gw`, with entries that are not finite (a law with an infinite
    /// slope at the point, `sqrt(abs(x))` at 0) replaced by one-sided difference quotients.
    fn jacobian(&self, inputs: &mut [f64], s: &mut BlockScratch) {
        let m = self.m;
        let w0 = inputs.len() - m;
        self.gw.eval(inputs, &mut s.regs_gw, &mut s.gw);
        if s.gw.iter().all(|v| v.is_finite()) {
            return;
        }
        self.g.eval(inputs, &mut s.regs_g, &mut s.g);
        let g0 = s.g.clone();
        for j in 0..m {
            if (0..m).all(|i| s.gw[i * m + j].is_finite()) {
                continue;
            }
            let wj = inputs[w0 + j];
            let h0 = f64::EPSILON.sqrt() * wj.abs().max(1e-8);
            let mut col = None;
            for h in [h0, -h0] {
                inputs[w0 + j] = wj + h;
                self.g.eval(inputs, &mut s.regs_g, &mut s.g);
                if s.g.iter().all(|v| v.is_finite()) {
                    col = Some((h, s.g.clone()));
                    break;
                }
            }
            inputs[w0 + j] = wj;
            for i in 0..m {
                if !s.gw[i * m + j].is_finite() {
                    s.gw[i * m + j] = match &col {
                        Some((h, g)) => (g[i] - g0[i]) / h,
                        None => 0.0,
                    };
                }
            }
        }
    }

    /// Newton's method with backtracking from `start`. Converged when a full step is a
    /// few ulps of `w`, or when `|G|` can no longer be reduced and the step is already
    /// below `1e-10 (1 + |w|)` (the rounding floor of `G`).
    fn newton(&self, inputs: &mut [f64], s: &mut BlockScratch, start: &[f64]) -> bool {
        let m = self.m;
        let w0 = inputs.len() - m;
        inputs[w0..].copy_from_slice(start);
        let mut norm = self.residual(inputs, s);
        let mut delta = vec![0.0; m];
        for _ in 0..NEWTON_MAX {
            if norm == 0.0 {
                return true;
            }
            if !norm.is_finite() {
                return false;
            }
            self.jacobian(inputs, s);
            self.g.eval(inputs, &mut s.regs_g, &mut s.g);
            delta.copy_from_slice(&s.g);
            if !lu_solve(&mut s.gw, &mut delta, m) {
                return false;
            }
            let w: Vec<f64> = inputs[w0..].to_vec();
            if (0..m)
                .all(|k| delta[k].abs() <= 4.0 * f64::EPSILON * (f64::MIN_POSITIVE + w[k].abs()))
            {
                for k in 0..m {
                    inputs[w0 + k] = w[k] - delta[k];
                }
                return true;
            }
            // Backtracking: accept the first step that reduces |G|.
            let mut lambda = 1.0;
            let mut accepted = false;
            for _ in 0..40 {
                for k in 0..m {
                    inputs[w0 + k] = w[k] - lambda * delta[k];
                }
                let nn = self.residual(inputs, s);
                if nn.is_finite() && nn < norm {
                    norm = nn;
                    accepted = true;
                    break;
                }
                lambda *= 0.5;
            }
            if !accepted {
                inputs[w0..].copy_from_slice(&w);
                // At the rounding floor of G: the root is within the (tiny) step. One
                // unknown is walked ulp by ulp towards it while |G| decreases (an
                // ill-conditioned G, such as atanh near ±1, changes much per ulp).
                let near = (0..m).all(|k| delta[k].abs() <= 1e-10 * (1.0 + w[k].abs()));
                if near && m == 1 {
                    let down = delta[0] > 0.0;
                    for _ in 0..4096 {
                        let cur = inputs[w0];
                        inputs[w0] = if down { cur.next_down() } else { cur.next_up() };
                        let nn = self.residual(inputs, s);
                        if nn.is_finite() && nn < norm {
                            norm = nn;
                        } else {
                            inputs[w0] = cur;
                            break;
                        }
                    }
                }
                return near;
            }
        }
        false
    }

    /// Levenberg–Marquardt on `|G|^2` from `start`, for a start where Newton's iteration
    /// matrix is singular (a cubic law at 0) or its steps do not reduce `|G|`: the damping
    /// regularizes the step, and a Newton polish from its end point decides convergence.
    fn levenberg_marquardt(&self, inputs: &mut [f64], s: &mut BlockScratch, start: &[f64]) -> bool {
        let m = self.m;
        let w0 = inputs.len() - m;
        inputs[w0..].copy_from_slice(start);
        let mut f = self.residual(inputs, s);
        if !f.is_finite() {
            return false;
        }
        let sq = |g: &[f64]| g.iter().map(|v| v * v).sum::<f64>();
        let mut cost = sq(&s.g);
        let mut mu = 1e-3;
        for _ in 0..200 {
            if cost == 0.0 {
                return true;
            }
            self.jacobian(inputs, s);
            self.g.eval(inputs, &mut s.regs_g, &mut s.g);
            let (j, g) = (s.gw.clone(), s.g.clone());
            // (JᵀJ + μ diag(JᵀJ) + μ I) δ = Jᵀ g
            let mut a = vec![0.0; m * m];
            let mut b = vec![0.0; m];
            for r in 0..m {
                for c in 0..m {
                    a[r * m + c] = (0..m).map(|k| j[k * m + r] * j[k * m + c]).sum();
                }
                b[r] = (0..m).map(|k| j[k * m + r] * g[k]).sum();
            }
            let w: Vec<f64> = inputs[w0..].to_vec();
            let mut improved = false;
            for _ in 0..20 {
                let mut aa = a.clone();
                for r in 0..m {
                    aa[r * m + r] += mu * (a[r * m + r] + 1.0);
                }
                let mut d = b.clone();
                if !lu_solve(&mut aa, &mut d, m) {
                    mu *= 10.0;
                    continue;
                }
                for k in 0..m {
                    inputs[w0 + k] = w[k] - d[k];
                }
                f = self.residual(inputs, s);
                let c = sq(&s.g);
                if f.is_finite() && c < cost {
                    cost = c;
                    mu = (mu * 0.1).max(1e-12);
                    improved = true;
                    break;
                }
                mu *= 10.0;
            }
            if !improved {
                inputs[w0..].copy_from_slice(&w);
                break;
            }
            let end: Vec<f64> = inputs[w0..].to_vec();
            if self.newton(inputs, s, &end) {
                return true;
            }
            inputs[w0..].copy_from_slice(&end);
            f = self.residual(inputs, s);
        }
        let _ = f;
        false
    }

    /// One unknown: search outwards from `start` for a sign change of `G`, then bisect.
    fn bracket(&self, inputs: &mut [f64], s: &mut BlockScratch, start: f64) -> bool {
        let w0 = inputs.len() - 1;
        let eval = |w: f64, inputs: &mut [f64], s: &mut BlockScratch| {
            inputs[w0] = w;
            self.g.eval(inputs, &mut s.regs_g, &mut s.g);
            s.g[0]
        };
        let x0 = if start.is_finite() { start } else { 0.0 };
        let g0 = eval(x0, inputs, s);
        if g0 == 0.0 {
            return true;
        }
        // Infinite values still have a sign (an exponential law far from its root); only
        // NaN (outside a law's domain) carries none.
        if g0.is_nan() {
            return false;
        }
        let mut step = 1e-6 * (1.0 + x0.abs());
        let mut found = None;
        for _ in 0..1100 {
            for cand in [x0 + step, x0 - step] {
                let g = eval(cand, inputs, s);
                if !g.is_nan() && g.signum() != g0.signum() {
                    found = Some(cand);
                    break;
                }
            }
            step *= 2.0;
            if found.is_some() || !step.is_finite() {
                break;
            }
        }
        let Some(other) = found else { return false };
        let (mut lo, mut hi) = if other < x0 { (other, x0) } else { (x0, other) };
        let mut glo = eval(lo, inputs, s);
        for _ in 0..2000 {
            let mid = 0.5 * (lo + hi);
            if mid <= lo || mid >= hi {
                break;
            }
            let gm = eval(mid, inputs, s);
            if gm == 0.0 {
                lo = mid;
                hi = mid;
                break;
            }
            if gm.signum() == glo.signum() {
                lo = mid;
                glo = gm;
            } else {
                hi = mid;
            }
        }
        // A sign change across a pole is not a root: check the residual is small next to
        // its values at the bracket's ends.
        let g_mid = eval(0.5 * (lo + hi), inputs, s);
        let scale = g0.abs().min(glo.abs()).max(f64::MIN_POSITIVE);
        g_mid.is_finite()
            && (g_mid.abs() <= 1e-6 * scale
                || hi - lo <= 4.0 * f64::EPSILON * hi.abs().max(lo.abs()))
    }
}

impl BlockScratch {
    /// Why the last failed solve failed (its time: [`BlockScratch::failure_time`]).
    pub fn failure(&self) -> Option<String> {
        self.failure.clone().map(|(_, m)| m)
    }

    /// The time input of the last failed solve.
    pub fn failure_time(&self) -> Option<f64> {
        self.failure.as_ref().map(|f| f.0)
    }
}
