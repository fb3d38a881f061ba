//! Forward parametric sensitivities of a run's outputs: `∂y/∂θ` at every sample, for
//! output-error parameter estimation (`bgfdi identify`).
//!
//! Along a run's sampled trajectory `x(t_i)`, the state sensitivity `S = ∂x/∂θ` obeys
//!
//! ```text
//! Ṡ = A(t) S + B(t),   A = ∂f/∂x,  B = ∂f/∂θ,   S(0) = 0,
//! ∂y/∂θ = C(t) S + D(t),   C = ∂g/∂x,  D = ∂g/∂θ,
//! ```
//!
//! with `A` from the compiled Jacobian tape and `B`, `C`, `D` from tapes of the symbolic
//! derivatives ([`bgfdi_equations::Compiled::sensitivity_tapes`]). It is integrated on the
//! sample grid by the trapezoidal rule, which is A-stable (the stiff compliance modes of an
//! actuator stay bounded at any sample rate):
//! `(I − h/2 A_{i+1}) S_{i+1} = (I + h/2 A_i) S_i + h/2 (B_i + B_{i+1})`. Its error is
//! `O(h²)` in the slow modes that carry a parameter's effect; the fast modes it damps or
//! rings are those the outputs barely show.
//!
//! A fault's parameters: the sensitivity is to their value *after* the fault time, so `B`
//! and `D` are zero before it (the nominal phase does not read them).
//!
//! The fault time `t₀` itself: a later onset keeps the nominal rates `f₀` for longer, so
//! just after it `∂x/∂t₀ = f₀(x(t₀)) − f₁(x(t₀))` (`f₁` the faulty rates), carried on by
//! `Ṡ = A S`; `∂y/∂t₀ = C S` (an output's own jump at `t₀` is a sample's worth and is not
//! differentiated). The jump is evaluated at the first sample after `t₀` (an `O(h)`
//! error).

use crate::{integrate, SimError, SimResult, Simulator};
use bgfdi_model::ParamId;

/// `∂y_k/∂θ_j` at every sample: `[j][k][i]`.
pub type OutputSensitivities = Vec<Vec<Vec<f64>>>;

impl Simulator {
    /// The sensitivities of `run`'s true outputs (a run of this simulator, not of another)
    /// to the parameters `params`: to their values in the faulty phase when this simulator
    /// injects a fault (zero before the fault time), else to their nominal values.
    ///
    /// With `onset`, one more block follows the parameters': the sensitivity to the fault
    /// time (refused without a fault).
    ///
    /// Refused for models whose laws read sensors (the sensor path would need the
    /// measurement's sensitivity) and for systems that solve unknowns numerically.
    pub fn output_sensitivities(
        &self,
        run: &SimResult,
        params: &[ParamId],
        onset: bool,
    ) -> Result<OutputSensitivities, SimError> {
        if !self.feedback.is_empty() {
            return Err(SimError::Options(
                "output sensitivities of a model whose laws read sensors are not computed yet"
                    .into(),
            ));
        }
        let prep = &self.prepared;
        let idx: Vec<usize> = params.iter().map(|p| p.index()).collect();
        let phases: Vec<(&crate::Phase, bool)> = match &prep.faulty {
            Some((_, ph, _)) => vec![(&prep.nominal, false), (ph, true)],
            None => vec![(&prep.nominal, true)],
        };
        let mut tapes = Vec::new();
        for (ph, _) in &phases {
            tapes.push(ph.sys.sensitivity_tapes(&idx).ok_or_else(|| {
                SimError::Options("output sensitivities of a system that solves unknowns with every evaluation are not computed".into())
            })?);
        }
        if onset && prep.faulty.is_none() {
            return Err(SimError::Options(
                "the sensitivity to the fault time needs a simulator with a fault".into(),
            ));
        }
        let n = prep.nominal.sys.n_states;
        let ny = prep.nominal.sys.n_outputs;
        let np = idx.len();
        // Columns of S: the parameters, then the onset.
        let p = np + usize::from(onset);
        let samples = run.t.len();
        if run.states.len() != n || run.states.iter().any(|c| c.len() != samples) {
            return Err(SimError::Options(format!(
                "output sensitivities need a run of this simulator with its states kept: got {} state columns for {n} states",
                run.states.len()
            )));
        }
        let mut out = vec![vec![vec![0.0; samples]; ny]; p];
        if samples == 0 {
            return Ok(out);
        }
        let fault_time = prep.faulty.as_ref().map(|f| f.0);
        let mut ws: Vec<_> = phases.iter().map(|(ph, _)| ph.sys.workspace()).collect();
        let mut u = vec![0.0; prep.signals.len()];
        let mut x = vec![0.0; n];
        // A, B, C, D at one sample.
        struct At {
            a: Vec<f64>,
            b: Vec<f64>,
            c: Vec<f64>,
            d: Vec<f64>,
        }
        let mut eval = |i: usize, x: &mut [f64], u: &mut [f64]| -> At {
            let t = run.t[i];
            let k = match fault_time {
                Some(tf) if t >= tf => 1,
                _ => 0,
            };
            let (ph, active) = phases[k];
            for (v, col) in x.iter_mut().zip(&run.states) {
                *v = col[i];
            }
            integrate::eval_signals(&prep.signals, t, u);
            let mut at = At {
                a: vec![0.0; n * n],
                b: vec![0.0; n * p],
                c: vec![0.0; ny * n],
                d: vec![0.0; ny * p],
            };
            ph.sys
                .jacobian_dense(t, x, &ph.theta, u, &mut at.a, &mut ws[k]);
            let inputs = ph.sys.load_inputs(t, x, &ph.theta, u, &mut ws[k]);
            let (mut b, mut d) = (vec![0.0; n * np], vec![0.0; ny * np]);
            tapes[k].eval(inputs, &mut b, &mut at.c, &mut d);
            if active {
                for r in 0..n {
                    at.b[r * p..r * p + np].copy_from_slice(&b[r * np..(r + 1) * np]);
                }
                for r in 0..ny {
                    at.d[r * p..r * p + np].copy_from_slice(&d[r * np..(r + 1) * np]);
                }
            }
            at
        };
        let (mut ws0, mut ws1) = (
            phases[0].0.sys.workspace(),
            phases[phases.len() - 1].0.sys.workspace(),
        );
        // The onset's column at the first sample after the fault: `f₀(x) − f₁(x)`.
        let mut jump = |t: f64, x: &[f64], u: &mut [f64], s: &mut [f64]| {
            let (mut f0, mut f1) = (vec![0.0; n], vec![0.0; n]);
            integrate::eval_signals(&prep.signals, t, u);
            let (nom, fau) = (phases[0].0, phases[phases.len() - 1].0);
            nom.sys.rhs(t, x, &nom.theta, u, &mut f0, &mut ws0);
            fau.sys.rhs(t, x, &fau.theta, u, &mut f1, &mut ws1);
            for r in 0..n {
                s[r * p + np] = f0[r] - f1[r];
            }
        };
        let mut s = vec![0.0; n * p];
        let mut prev = eval(0, &mut x, &mut u);
        let write = |i: usize, at: &At, s: &[f64], out: &mut OutputSensitivities| {
            for (j, per_param) in out.iter_mut().enumerate() {
                for (k, col) in per_param.iter_mut().enumerate() {
                    let mut v = at.d[k * p + j];
                    for l in 0..n {
                        v += at.c[k * n + l] * s[l * p + j];
                    }
                    col[i] = v;
                }
            }
        };
        // A fault at or before the first sample: the onset's column starts there.
        if let (true, Some(tf)) = (onset, fault_time) {
            if run.t[0] >= tf {
                jump(run.t[0], &x, &mut u, &mut s);
            }
        }
        write(0, &prev, &s, &mut out);
        let mut lu = vec![0.0; n * n];
        let mut piv = vec![0usize; n];
        let mut rhs = vec![0.0; n];
        let mut tmp = vec![0.0; n];
        for i in 1..samples {
            let h = run.t[i] - run.t[i - 1];
            let next = eval(i, &mut x, &mut u);
            for r in 0..n {
                for c in 0..n {
                    let id = if r == c { 1.0 } else { 0.0 };
                    lu[r * n + c] = id - 0.5 * h * next.a[r * n + c];
                }
            }
            if !bgfdi_equations::lu_factor_into(&mut lu, n, &mut piv) {
                return Err(SimError::Solver {
                    time: run.t[i],
                    message: "the sensitivity equations' trapezoid matrix is singular".into(),
                    state: String::new(),
                    hint: "the Jacobian has an eigenvalue 2/h: sample the run at another rate"
                        .into(),
                });
            }
            let mut s_new = vec![0.0; n * p];
            for j in 0..p {
                for r in 0..n {
                    let mut v = s[r * p + j] + 0.5 * h * (prev.b[r * p + j] + next.b[r * p + j]);
                    for c in 0..n {
                        v += 0.5 * h * prev.a[r * n + c] * s[c * p + j];
                    }
                    rhs[r] = v;
                }
                bgfdi_equations::lu_apply_into(&lu, &piv, &mut rhs, &mut tmp, n);
                for r in 0..n {
                    s_new[r * p + j] = rhs[r];
                }
            }
            s = s_new;
            // The onset's column starts at the first sample after the fault time.
            if let (true, Some(tf)) = (onset, fault_time) {
                if run.t[i] >= tf && run.t[i - 1] < tf {
                    jump(run.t[i], &x, &mut u, &mut s);
                }
            }
            write(i, &next, &s, &mut out);
            prev = next;
        }
        Ok(out)
    }
}
