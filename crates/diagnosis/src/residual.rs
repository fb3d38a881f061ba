//! Numerical residuals from measured samples: a streaming pass, one sample at a time, with no
//! allocation per sample.
//!
//! Every signal that enters a relation — each measured signal and each known input — passes
//! through the **same** second-order state-variable filter
//!
//! $$ H(s) = \frac{\omega_c^2}{s^2 + 2\zeta\omega_c s + \omega_c^2} $$
//!
//! whose two states are `H y` and `s H y`. Because every term of a (linear) relation is
//! filtered by the same `H`, the filtered relation is exactly `H` applied to the true
//! residual: noise above `ω_c` is attenuated, derivatives are never taken of raw samples,
//! and no junction's fast dynamics leak into its neighbours' residuals. The filter is
//! discretised exactly for inputs linear between samples (first-order hold).
//!
//! States that stay integral in the DBG (a compliance between two measured velocities)
//! are integrated from filtered signals by the **implicit trapezoidal rule** (A-stable:
//! lightly damped, undamped and stiff unmeasured dynamics stay bounded), each residual that
//! reads them with its own copy corrected by an **observer term** of time constant `τ`
//! (`--observer-tau`, default 1 s):
//!
//! $$ \dot{\hat q}_k = f(\hat q_k, y) - \frac{1}{\tau}\,\frac{\nabla_q r_k}{|\nabla_q r_k|^2}\, r_k(\hat q_k, y) $$
//!
//! For a relation affine in the states this makes the residual the fault's effect seen
//! through a first-order high-pass of time constant `τ`: the unknown initial state and the
//! random walk of integrated noise are forgotten at that pace (bounded), while a fault's
//! level stays visible for seconds and a slowly growing fault shows as its slope times `τ`.

// Small dense linear algebra over states and parameters reads best with indices.
#![allow(clippy::needless_range_loop)]

use crate::dbg::CompiledDbg;
use bgfdi_equations::{lu_apply_into, lu_factor_into};
use nalgebra::{Matrix4, Vector2};

/// Settings of the residual generator (they are part of a thresholds file: thresholds are
/// only valid for the settings they were calibrated with).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ResidualSettings {
    /// Filter cut-off frequency [Hz].
    pub filter_hz: f64,
    /// Filter damping ratio.
    pub damping: f64,
    /// Time constant of the observer correction of integrated states [s].
    pub observer_tau_s: f64,
    /// Estimate the integrated states at the start of a record (a fast observer, time
    /// constant [`START_TAU_S`], during the warm-up) instead of starting them at rest. For
    /// records that do not start at the plant's rest state (a recording taken mid-run); it
    /// costs sensitivity to faults already present at the start, which the estimate absorbs.
    #[serde(default)]
    pub estimate_initial_state: bool,
}

impl Default for ResidualSettings {
    fn default() -> Self {
        ResidualSettings {
            filter_hz: 100.0,
            damping: std::f64::consts::FRAC_1_SQRT_2,
            observer_tau_s: 1.0,
            estimate_initial_state: false,
        }
    }
}

/// Time constant of the observer during the warm-up after a record's start: the unknown
/// initial state of integrated storage is found in a few milliseconds, then the observer
/// slows down to [`ResidualSettings::observer_tau_s`].
pub const START_TAU_S: f64 = 0.002;

/// Settling margin of the warm-up: after an input step the sampled-data (first-order hold)
/// error of the derivative terms takes tens of milliseconds to fall to the solver's
/// floor (EMA, `r_i_m`: 3e-2 V at 11 ms, 4e-5 V at 61 ms after the supply step).
pub const SETTLE_S: f64 = 0.05;

impl ResidualSettings {
    /// Warm-up after the start of a record and after input events: five filter time
    /// constants and [`SETTLE_S`], plus five start-up observer time constants when the
    /// initial state is estimated. Alarms are not raised during it.
    pub fn warmup_s(&self) -> f64 {
        let filter = 5.0 / (2.0 * std::f64::consts::PI * self.filter_hz * self.damping) + SETTLE_S;
        match self.start_tau_s() {
            Some(t) => filter + 5.0 * t,
            None => filter,
        }
    }

    /// The observer's time constant during the warm-up after a record's start, when the
    /// initial state is estimated (never slower than the observer itself).
    pub fn start_tau_s(&self) -> Option<f64> {
        self.estimate_initial_state
            .then(|| START_TAU_S.min(self.observer_tau_s))
    }

    /// The filter's group delay at low frequency, `2ζ/ω_c` — the detection delay it costs.
    pub fn filter_delay_s(&self) -> f64 {
        2.0 * self.damping / (2.0 * std::f64::consts::PI * self.filter_hz)
    }

    /// Smallest sample rate the filter supports: the cut-off must stay below a tenth of the
    /// Nyquist frequency.
    pub fn min_rate_hz(&self) -> f64 {
        20.0 * self.filter_hz
    }

    /// Largest sample rate accepted: 10⁵ samples per filter period (10 MHz at the default
    /// 100 Hz). Beyond it the discrete filter's coefficients differ from the identity by
    /// less than 4e-9 and lose their precision; it also catches time columns in the wrong
    /// unit.
    pub fn max_rate_hz(&self) -> f64 {
        1e5 * self.filter_hz
    }
}

/// The discrete state-variable filter (first-order-hold exact discretisation).
#[derive(Clone, Copy, Debug)]
struct Svf {
    phi: [[f64; 2]; 2],
    g0: [f64; 2],
    g1: [f64; 2],
}

impl Svf {
    fn new(settings: &ResidualSettings, h: f64) -> Svf {
        let w = 2.0 * std::f64::consts::PI * settings.filter_hz;
        let z = settings.damping;
        // Augmented matrix [[A h, B h, 0], [0, 0, 1], [0, 0, 0]] (states z1, z2, u, du/h).
        let mut m = Matrix4::<f64>::zeros();
        m[(0, 1)] = h;
        m[(1, 0)] = -w * w * h;
        m[(1, 1)] = -2.0 * z * w * h;
        m[(1, 2)] = w * w * h;
        m[(2, 3)] = 1.0;
        let e = m.exp();
        // z[k+1] = Φ z[k] + Γa u[k] + Γb (u[k+1] - u[k])
        let phi = [[e[(0, 0)], e[(0, 1)]], [e[(1, 0)], e[(1, 1)]]];
        let ga = [e[(0, 2)], e[(1, 2)]];
        let gb = [e[(0, 3)], e[(1, 3)]];
        Svf {
            phi,
            g0: [ga[0] - gb[0], ga[1] - gb[1]],
            g1: gb,
        }
    }

    #[inline]
    fn step(&self, z: &mut Vector2<f64>, u0: f64, u1: f64) {
        let a = self.phi[0][0] * z[0] + self.phi[0][1] * z[1] + self.g0[0] * u0 + self.g1[0] * u1;
        let b = self.phi[1][0] * z[0] + self.phi[1][1] * z[1] + self.g0[1] * u0 + self.g1[1] * u1;
        z[0] = a;
        z[1] = b;
    }
}

/// One residual's observer-corrected copy of the integrated states.
#[derive(Clone, Debug)]
struct Observer {
    /// The residual it serves.
    k: usize,
    q: Vec<f64>,
    /// Rates at the previous sample.
    f: Vec<f64>,
    /// Sensitivities of the states to the parameters, `∂q_i/∂θ_j` (row-major nq × np).
    s: Vec<f64>,
    /// `∂rate_i/∂θ_j` at the previous sample.
    b: Vec<f64>,
    /// The largest `|q_i|` so far: the scale of a state's rounding once it has decayed
    /// (as a solver's error norm relative to the largest value), where the rate is the
    /// near-cancellation of inputs the Jacobian does not see (a charged capacitor's
    /// voltage against the source's).
    scale: Vec<f64>,
    /// The residual tape cut down to residual `k` ([`Tape::select`]): its Newton
    /// iteration evaluates only what `r_k` needs, bit for bit as the full tape would.
    tape: bgfdi_expr::Tape,
    regs: Vec<f64>,
}

/// One filter-and-observer design evaluating the relations (every residual of a
/// [`ResidualGenerator`] comes from the lane of its design).
struct Lane {
    c: CompiledDbg,
    theta: Vec<f64>,
    settings: ResidualSettings,
    svf: Svf,
    h: f64,
    started: bool,
    t0: f64,
    /// Filter states per measured signal, then per input signal.
    z: Vec<Vector2<f64>>,
    prev_raw: Vec<f64>,
    inputs: Vec<f64>,
    regs_res: Vec<f64>,
    regs_rate: Vec<f64>,
    regs_jac: Vec<f64>,
    block: Option<bgfdi_equations::BlockScratch>,
    /// The first failed solve (DBG unknowns or the trapezoid): (time, why).
    failure: Option<(f64, String)>,
    raw: Vec<f64>,
    observers: Vec<Observer>,
    // Scratch of the trapezoid's Newton iteration.
    qn: Vec<f64>,
    qtry: Vec<f64>,
    fq: Vec<f64>,
    f0: Vec<f64>,
    r0: Vec<f64>,
    perm: Vec<usize>,
    jac_out: Vec<f64>,
    mat: Vec<f64>,
    gain: Vec<f64>,
    d: Vec<f64>,
    /// Sensitivities `dr_k/dθ_j` (row-major nr × np, nr residuals) of the last sample, when enabled.
    sens: Option<Vec<f64>>,
    regs_sens: Vec<f64>,
    sens_out: Vec<f64>,
    col: Vec<f64>,
}

impl Lane {
    /// A generator for samples `h` seconds apart with parameter values `theta` (the model's
    /// nominal values: the DBG is the fault-free reference).
    fn new(
        c: &CompiledDbg,
        theta: &[f64],
        settings: &ResidualSettings,
        h: f64,
        mine: &[bool],
    ) -> Lane {
        let ns = c.n_sensors;
        let nr = c.n_residuals;
        let nsig = c.n_signals;
        let nq = c.n_integral;
        let observers = if nq == 0 {
            Vec::new()
        } else {
            (0..nr)
                .filter(|&k| c.integrates[k] && mine[k])
                .map(|k| {
                    let tape = c.residuals.select(&[k]);
                    Observer {
                        k,
                        q: vec![0.0; nq],
                        f: vec![0.0; nq],
                        scale: vec![0.0; nq],
                        s: Vec::new(),
                        b: Vec::new(),
                        regs: tape.registers(),
                        tape,
                    }
                })
                .collect()
        };
        Lane {
            theta: theta.to_vec(),
            settings: *settings,
            svf: Svf::new(settings, h),
            h,
            started: false,
            t0: 0.0,
            z: vec![Vector2::zeros(); ns + nsig],
            prev_raw: vec![0.0; ns + nsig],
            inputs: vec![0.0; c.n_inputs()],
            regs_res: c.residuals.registers(),
            regs_rate: c.rates.registers(),
            regs_jac: c.jac.as_ref().map_or(Vec::new(), |j| j.registers()),
            block: c.block.as_ref().map(|b| b.scratch()),
            failure: None,
            raw: vec![0.0; nr],
            observers,
            qn: vec![0.0; nq],
            qtry: vec![0.0; nq],
            fq: vec![0.0; nq],
            f0: vec![0.0; nq],
            r0: vec![0.0; nr],
            perm: vec![0; nq],
            jac_out: vec![0.0; nq * (nq + nr)],
            mat: vec![0.0; nq * nq],
            gain: vec![0.0; nq],
            d: vec![0.0; nq],
            sens: None,
            regs_sens: Vec::new(),
            sens_out: Vec::new(),
            col: vec![0.0; nq],
            c: c.clone(),
        }
    }

    /// The first failed solve since the generator was made or reset — of the DBG's numeric
    /// unknowns or of the implicit trapezoid of the integrated states: its time and why
    /// (the residuals are NaN from there).
    pub fn failure(&self) -> Option<&(f64, String)> {
        self.failure.as_ref()
    }

    /// Also compute, with every sample, each residual's sensitivity to each parameter
    /// `dr_k/dθ_j` (read with [`ResidualGenerator::sensitivities`]): the direct term of
    /// the relation plus, for relations with integrated states, the path through them,
    /// propagated by the same implicit trapezoid and observer as the states. `Err` when
    /// numeric unknowns of the DBG stand in between (not supported).
    pub fn enable_sensitivities(&mut self) -> Result<(), String> {
        let Some(t) = &self.c.sens else {
            return Err("the Diagnostic Bond Graph solves numeric unknowns (an algebraic loop or an inverted law) with every sample; parameter sensitivities through them are not supported".into());
        };
        if self.c.n_integral > 0 && self.c.jac.is_none() {
            return Err("the integrated states depend on numeric unknowns; parameter sensitivities through them are not supported".into());
        }
        let np = self.c.n_sens_cols();
        let nq = self.c.n_integral;
        self.regs_sens = t.registers();
        self.sens_out = vec![0.0; np * (nq + self.c.n_residuals)];
        self.sens = Some(vec![0.0; np * self.c.n_residuals]);
        for o in &mut self.observers {
            o.s = vec![0.0; nq * np];
            o.b = vec![0.0; nq * np];
        }
        Ok(())
    }

    /// `dr_k/dθ_j` at the last sample (row-major: residual `k`, parameter `j`), when
    /// enabled.
    pub fn sensitivities(&self) -> Option<&[f64]> {
        self.sens.as_deref()
    }

    fn eval_sens(&mut self, q: &[f64]) {
        let ns = self.c.n_sensors;
        let nq = q.len();
        self.inputs[1 + 2 * ns..1 + 2 * ns + nq].copy_from_slice(q);
        if let Some(t) = &self.c.sens {
            t.eval(&self.inputs, &mut self.regs_sens, &mut self.sens_out);
        }
    }

    /// Propagate observer `o`'s state sensitivities over the step just taken (the
    /// factors of its matrix `J` still in place) and write its residual's row.
    fn step_sensitivities(&mut self, o: usize, tau: f64, first: bool) {
        let nq = self.c.n_integral;
        let np = self.c.n_sens_cols();
        let h = self.h;
        let k = self.observers[o].k;
        let q = std::mem::take(&mut self.observers[o].q);
        self.eval_sens(&q);
        self.observers[o].q = q;
        let (b_new, c_all) = self.sens_out.split_at(nq * np);
        let c_new = &c_all[k * np..(k + 1) * np];
        let ob = &mut self.observers[o];
        if !first {
            let f = &self.jac_out[..nq * nq];
            let grad = &self.jac_out[nq * nq + k * nq..nq * nq + (k + 1) * nq];
            for j in 0..np {
                for i in 0..nq {
                    let mut fs = 0.0;
                    for l in 0..nq {
                        fs += f[i * nq + l] * ob.s[l * np + j];
                    }
                    self.col[i] = ob.s[i * np + j]
                        + 0.5 * h * (fs + ob.b[i * np + j] + b_new[i * np + j])
                        - h / tau * self.gain[i] * c_new[j];
                }
                lu_apply_into(&self.mat, &self.perm, &mut self.col, &mut self.d, nq);
                for i in 0..nq {
                    ob.s[i * np + j] = self.col[i];
                }
            }
            let sens = self.sens.as_mut().expect("enabled");
            for j in 0..np {
                let mut v = c_new[j];
                for i in 0..nq {
                    v += grad[i] * ob.s[i * np + j];
                }
                sens[k * np + j] = v;
            }
        } else {
            let sens = self.sens.as_mut().expect("enabled");
            sens[k * np..(k + 1) * np].copy_from_slice(c_new);
        }
        ob.b.copy_from_slice(b_new);
    }

    /// Start again from an empty history (a new record).
    pub fn reset(&mut self) {
        self.started = false;
        for o in &mut self.observers {
            o.q.iter_mut().for_each(|v| *v = 0.0);
            o.f.iter_mut().for_each(|v| *v = 0.0);
            o.scale.iter_mut().for_each(|v| *v = 0.0);
            o.s.iter_mut().for_each(|v| *v = 0.0);
            o.b.iter_mut().for_each(|v| *v = 0.0);
        }
        self.failure = None;
    }

    /// The integrated states `q` into the tapes' inputs, and the DBG's numeric unknowns
    /// solved for them (a failed solve is recorded, first one kept).
    fn load_states(&mut self, q: &[f64]) {
        let nq = q.len();
        let ns = self.c.n_sensors;
        self.inputs[1 + 2 * ns..1 + 2 * ns + nq].copy_from_slice(q);
        if let (Some(b), Some(s)) = (&self.c.block, &mut self.block) {
            if !b.solve(&mut self.inputs, s) && self.failure.is_none() {
                self.failure = Some((self.inputs[0], s.failure().unwrap_or_default()));
            }
        }
    }

    /// Rates and residuals at the integrated states `q` (the other inputs in place).
    fn eval_at(&mut self, q: &[f64], rates: bool) {
        self.load_states(q);
        if rates {
            self.c
                .rates
                .eval(&self.inputs, &mut self.regs_rate, &mut self.fq);
        }
        self.c
            .residuals
            .eval(&self.inputs, &mut self.regs_res, &mut self.raw);
    }

    /// The rates `fq` and observer `o`'s residual `raw[k]` at states `q` (the other
    /// residuals are not evaluated): what its Newton iteration reads.
    fn eval_observer_at(&mut self, o: usize, q: &[f64]) {
        self.load_states(q);
        self.c
            .rates
            .eval(&self.inputs, &mut self.regs_rate, &mut self.fq);
        let ob = &mut self.observers[o];
        let mut rk = [0.0];
        ob.tape.eval(&self.inputs, &mut ob.regs, &mut rk);
        self.raw[ob.k] = rk[0];
    }

    /// `∂rate/∂q` (row-major) and `∂r/∂q` at `q` into `jac_out`: exact tapes, or forward
    /// differences when numeric unknowns sit in between.
    fn jacobian_at(&mut self, q: &mut [f64]) {
        let nq = q.len();
        let ns = self.c.n_sensors;
        if let Some(j) = &self.c.jac {
            self.inputs[1 + 2 * ns..1 + 2 * ns + nq].copy_from_slice(q);
            j.eval(&self.inputs, &mut self.regs_jac, &mut self.jac_out);
            return;
        }
        self.eval_at(q, true);
        self.f0.copy_from_slice(&self.fq);
        self.r0.copy_from_slice(&self.raw);
        for j in 0..nq {
            let qj = q[j];
            let dq = 1e-7 * qj.abs().max(1e-6);
            q[j] = qj + dq;
            self.eval_at(q, true);
            q[j] = qj;
            for i in 0..nq {
                self.jac_out[i * nq + j] = (self.fq[i] - self.f0[i]) / dq;
            }
            for k in 0..self.c.n_residuals {
                self.jac_out[nq * nq + k * nq + j] = (self.raw[k] - self.r0[k]) / dq;
            }
        }
    }

    /// One implicit-trapezoid step of observer `o` to the current inputs, with the
    /// observer time constant `tau`: solves
    /// `G(q) = q − q_n − h/2 (f_n + f(q)) + (h/τ) g r_k(q) = 0`, `g = ∇r_k / |∇r_k|²`
    /// (frozen over the step), by Newton's method with the Jacobian at `q_n`. Leaves `raw`
    /// and `fq` at the solution; false when it does not converge.
    fn step_observer(&mut self, o: usize, tau: f64, correct: bool) -> bool {
        let nq = self.c.n_integral;
        let h = self.h;
        let k = self.observers[o].k;
        let mut qn = std::mem::take(&mut self.qn);
        let mut q = std::mem::take(&mut self.qtry);
        qn.copy_from_slice(&self.observers[o].q);
        self.jacobian_at(&mut qn);
        let grad = &self.jac_out[nq * nq + k * nq..nq * nq + (k + 1) * nq];
        let gg: f64 = grad.iter().map(|v| v * v).sum();
        for j in 0..nq {
            self.gain[j] = if correct && gg > 0.0 && gg.is_finite() {
                grad[j] / gg
            } else {
                0.0
            };
        }
        // J = I − h/2 ∂f/∂q + (h/τ) g ∇r_kᵀ
        for i in 0..nq {
            for j in 0..nq {
                self.mat[i * nq + j] = (i == j) as u8 as f64 - 0.5 * h * self.jac_out[i * nq + j]
                    + h / tau * self.gain[i] * self.jac_out[nq * nq + k * nq + j];
            }
        }
        let mut ok = lu_factor_into(&mut self.mat, nq, &mut self.perm);
        let mut converged = false;
        if ok {
            // Predictor: explicit Euler.
            for i in 0..nq {
                q[i] = qn[i] + h * self.observers[o].f[i];
            }
            for _ in 0..30 {
                self.eval_observer_at(o, &q);
                let rk = self.raw[k];
                for i in 0..nq {
                    self.d[i] = q[i] - qn[i] - 0.5 * h * (self.observers[o].f[i] + self.fq[i])
                        + h / tau * self.gain[i] * rk;
                }
                lu_apply_into(&self.mat, &self.perm, &mut self.d, &mut self.f0, nq);
                // Per state: the size of the terms that cancel in G_i, not just of its
                // value (at an equilibrium the rate is ~0 while its terms are not, and
                // rounding in them is all Newton's step can still remove); plus a floor of
                // 1e-13 of the largest, since the solve mixes the states' rounding.
                for i in 0..nq {
                    let terms: f64 = (0..nq)
                        .map(|j| {
                            (self.jac_out[i * nq + j].abs() * h
                                + h / tau
                                    * (self.gain[i] * self.jac_out[nq * nq + k * nq + j]).abs())
                                * qn[j].abs()
                        })
                        .sum();
                    self.col[i] = qn[i].abs()
                        + q[i].abs()
                        + h * (self.observers[o].f[i].abs() + self.fq[i].abs())
                        + terms
                        + 1e-300;
                }
                let floor = 1e-13 * self.col.iter().fold(0.0f64, |m, v| m.max(*v));
                let mut small = true;
                let scale = &self.observers[o].scale;
                for i in 0..nq {
                    let size = self.col[i].max(scale[i]);
                    if self.d[i].is_nan() || self.d[i].abs() > 1e-10 * size + floor {
                        small = false;
                    }
                    q[i] -= self.d[i];
                }
                if small {
                    converged = true;
                    break;
                }
            }
        }
        if converged {
            self.eval_observer_at(o, &q);
            ok = q.iter().all(|v| v.is_finite());
            let ob = &mut self.observers[o];
            ob.q.copy_from_slice(&q);
            ob.f.copy_from_slice(&self.fq);
            for (s, v) in ob.scale.iter_mut().zip(&q) {
                *s = s.max(v.abs());
            }
        }
        self.qn = qn;
        self.qtry = q;
        ok && converged
    }

    /// Feed one sample: time `t`, measured values `y` (sensor order), input signal values
    /// `u` (model signal order). Writes the residuals into `out`.
    pub fn push(&mut self, t: f64, y: &[f64], u: &[f64], out: &mut [f64]) {
        let ns = self.c.n_sensors;
        let nsig = self.c.n_signals;
        let nq = self.c.n_integral;
        let np = self.c.n_params;
        // 1. Filters.
        for k in 0..ns + nsig {
            let v = if k < ns { y[k] } else { u[k - ns] };
            if self.started {
                self.svf.step(&mut self.z[k], self.prev_raw[k], v);
            } else {
                self.z[k] = Vector2::new(v, 0.0);
            }
            self.prev_raw[k] = v;
        }
        // 2. Inputs of the tapes: [t, y, dy, q, θ, u, du].
        let inp = &mut self.inputs;
        inp[0] = t;
        for k in 0..ns {
            inp[1 + k] = self.z[k][0];
            inp[1 + ns + k] = self.z[k][1];
        }
        let base_theta = 1 + 2 * ns + nq;
        inp[base_theta..base_theta + np].copy_from_slice(&self.theta);
        for j in 0..nsig {
            inp[base_theta + np + j] = self.z[ns + j][0];
            inp[base_theta + np + nsig + j] = self.z[ns + j][1];
        }
        // 3. Relations that read no integrated state.
        let mut q = std::mem::take(&mut self.qtry);
        q.iter_mut().for_each(|v| *v = 0.0);
        self.eval_at(&q, false);
        if self.sens.is_some() {
            self.eval_sens(&q);
            let np = self.c.n_sens_cols();
            let off = nq * np;
            let sens = self.sens.as_mut().expect("enabled");
            sens.copy_from_slice(&self.sens_out[off..off + self.c.n_residuals * np]);
        }
        self.qtry = q;
        out[..self.c.n_residuals].copy_from_slice(&self.raw);
        // 4. Each observer: an implicit-trapezoid step (the first sample only evaluates).
        if !self.started {
            self.t0 = t;
        }
        let tau = match self.settings.start_tau_s() {
            Some(fast) if t - self.t0 < self.settings.warmup_s() => fast,
            _ => self.settings.observer_tau_s,
        };
        for o in 0..self.observers.len() {
            let k = self.observers[o].k;
            if self.started {
                // Where the relation's gradient in the states nearly vanishes the
                // observer's gain `∇r / |∇r|²` is ill-conditioned and a nonlinear
                // relation can stall Newton's method: that step is then taken by the
                // plain trapezoid (no correction), which the gain only ever damps.
                if !self.step_observer(o, tau, true) && !self.step_observer(o, tau, false) {
                    // At the previous states: a relation or rate that is not finite there
                    // has left its domain (the caller names the relation); otherwise the
                    // trapezoid itself failed.
                    let q = std::mem::take(&mut self.observers[o].q);
                    self.eval_at(&q, true);
                    self.observers[o].q = q;
                    let defined = self.raw[k].is_finite() && self.fq.iter().all(|v| v.is_finite());
                    if defined && self.failure.is_none() {
                        self.failure = Some((
                            t,
                            "the implicit trapezoid of the integrated states did not converge"
                                .into(),
                        ));
                    }
                    self.raw[k] = f64::NAN;
                } else if self.sens.is_some() {
                    let r = self.raw[k];
                    self.step_sensitivities(o, tau, false);
                    self.raw[k] = r;
                }
            } else {
                let q = std::mem::take(&mut self.observers[o].q);
                self.eval_at(&q, true);
                self.observers[o].q = q;
                self.observers[o].f.copy_from_slice(&self.fq);
                if self.sens.is_some() {
                    let r = self.raw[k];
                    self.step_sensitivities(o, tau, true);
                    self.raw[k] = r;
                }
            }
            out[k] = self.raw[k];
        }
        self.started = true;
    }
}

/// Streaming residual generator: feed it samples with [`ResidualGenerator::push`].
///
/// ```
/// # let src = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../../models/ema.bg")).unwrap();
/// # let model = bgfdi_model::parse_model("ema.bg", &src).unwrap();
/// use bgfdi_diagnosis::{DiagnosticBondGraph, ResidualGenerator, ResidualSettings};
/// let dbg = DiagnosticBondGraph::derive(&model).unwrap();
/// let mut gen = ResidualGenerator::new(&dbg.compile(&model), &model.nominal_values(), &ResidualSettings::default(), 1e-4);
/// let mut r = vec![0.0; 4];
/// // At rest with no input: every residual is zero.
/// gen.push(0.0, &[0.0; 4], &[0.0], &mut r);
/// assert!(r.iter().all(|v| *v == 0.0));
/// ```
pub struct ResidualGenerator {
    lanes: Vec<Lane>,
    /// The lane of each residual.
    owner: Vec<usize>,
    n_params: usize,
    scratch: Vec<f64>,
    sens: Option<Vec<f64>>,
}

impl ResidualGenerator {
    /// A generator for samples `h` seconds apart with parameter values `theta` (the model's
    /// nominal values: the DBG is the fault-free reference), every residual with the same
    /// design `settings`.
    pub fn new(
        c: &CompiledDbg,
        theta: &[f64],
        settings: &ResidualSettings,
        h: f64,
    ) -> ResidualGenerator {
        ResidualGenerator::with_designs(c, theta, &vec![*settings; c.n_residuals], h)
    }

    /// A generator whose residual `k` uses its own design `designs[k]` (filter cut-off,
    /// observer time constant): residuals that share a design share one lane.
    pub fn with_designs(
        c: &CompiledDbg,
        theta: &[f64],
        designs: &[ResidualSettings],
        h: f64,
    ) -> ResidualGenerator {
        let nr = c.n_residuals;
        let mut distinct: Vec<ResidualSettings> = Vec::new();
        let owner: Vec<usize> = (0..nr)
            .map(|k| {
                let d = designs.get(k).copied().unwrap_or_default();
                match distinct.iter().position(|x| *x == d) {
                    Some(i) => i,
                    None => {
                        distinct.push(d);
                        distinct.len() - 1
                    }
                }
            })
            .collect();
        if distinct.is_empty() {
            distinct.push(designs.first().copied().unwrap_or_default());
        }
        let lanes = distinct
            .iter()
            .enumerate()
            .map(|(l, d)| {
                let mine: Vec<bool> = owner.iter().map(|&o| o == l).collect();
                Lane::new(c, theta, d, h, &mine)
            })
            .collect();
        ResidualGenerator {
            lanes,
            owner,
            n_params: c.n_sens_cols(),
            scratch: vec![0.0; nr],
            sens: None,
        }
    }

    /// Number of residuals.
    pub fn len(&self) -> usize {
        self.owner.len()
    }

    /// True when there is no residual.
    pub fn is_empty(&self) -> bool {
        self.owner.is_empty()
    }

    /// The first failed solve since the generator was made or reset — of the DBG's numeric
    /// unknowns or of the implicit trapezoid of the integrated states: its time and why
    /// (the residuals are NaN from there).
    pub fn failure(&self) -> Option<&(f64, String)> {
        self.lanes
            .iter()
            .filter_map(|l| l.failure())
            .min_by(|a, b| a.0.total_cmp(&b.0))
    }

    /// Also compute, with every sample, each residual's sensitivity to each parameter
    /// `dr_k/dθ_j` (read with [`ResidualGenerator::sensitivities`]): the direct term of
    /// the relation plus, for relations with integrated states, the path through them,
    /// propagated by the same implicit trapezoid and observer as the states. `Err` when
    /// numeric unknowns of the DBG stand in between (not supported).
    pub fn enable_sensitivities(&mut self) -> Result<(), String> {
        for l in &mut self.lanes {
            l.enable_sensitivities()?;
        }
        self.sens = Some(vec![0.0; self.owner.len() * self.n_params]);
        Ok(())
    }

    /// `dr_k/dθ_j` at the last sample (row-major: residual `k`, parameter `j`), when
    /// enabled.
    pub fn sensitivities(&self) -> Option<&[f64]> {
        self.sens.as_deref()
    }

    /// Start again from an empty history (a new record).
    pub fn reset(&mut self) {
        for l in &mut self.lanes {
            l.reset();
        }
    }

    /// Feed one sample: time `t`, measured values `y` (sensor order), input signal values
    /// `u` (model signal order). Writes the residuals into `out`.
    pub fn push(&mut self, t: f64, y: &[f64], u: &[f64], out: &mut [f64]) {
        let np = self.n_params;
        for (l, lane) in self.lanes.iter_mut().enumerate() {
            lane.push(t, y, u, &mut self.scratch);
            for (k, &o) in self.owner.iter().enumerate() {
                if o == l {
                    out[k] = self.scratch[k];
                    if let (Some(dst), Some(src)) = (self.sens.as_mut(), lane.sensitivities()) {
                        dst[k * np..(k + 1) * np].copy_from_slice(&src[k * np..(k + 1) * np]);
                    }
                }
            }
        }
    }
}

/// Residuals of a whole record, `out[k][i]` for residual `k` at sample `i`.
pub fn residuals_of_record(
    generator: &mut ResidualGenerator,
    t: &[f64],
    y: &[Vec<f64>],
    u_of_t: &dyn Fn(f64, &mut [f64]),
    n_signals: usize,
) -> Vec<Vec<f64>> {
    let ns = y.len();
    let nr = generator.len();
    let mut out: Vec<Vec<f64>> = (0..nr).map(|_| Vec::with_capacity(t.len())).collect();
    let mut yy = vec![0.0; ns];
    let mut uu = vec![0.0; n_signals];
    let mut rr = vec![0.0; nr];
    generator.reset();
    for (i, &ti) in t.iter().enumerate() {
        for k in 0..ns {
            yy[k] = y[k][i];
        }
        u_of_t(ti, &mut uu);
        generator.push(ti, &yy, &uu, &mut rr);
        for k in 0..nr {
            out[k].push(rr[k]);
        }
    }
    out
}

/// A residual that is not a finite number: never passed on as a value.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("residual `{residual}` is {what} at t = {time} s (sample {sample}): {cause}")]
pub struct ResidualError {
    pub residual: String,
    pub time: f64,
    pub sample: usize,
    pub what: &'static str,
    pub cause: String,
}

impl miette::Diagnostic for ResidualError {
    fn code<'a>(&'a self) -> Option<Box<dyn std::fmt::Display + 'a>> {
        Some(Box::new("bgfdi::residual::non-finite"))
    }
}
