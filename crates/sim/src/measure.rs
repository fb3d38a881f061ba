//! Measured signals: sensor faults and white Gaussian noise applied to the true outputs.

use crate::Prepared;
use bgfdi_model::{Fault, FaultChange, SensorFault};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

/// Steady state of the nominal system with the inputs at their values at `t`, by Newton's
/// method on `f(x) = 0` with the compiled Jacobian (exact in one step for linear models;
/// non-finite entries, from a law with an infinite slope, replaced by difference
/// quotients), with step halving on `max |f|`. `Err` says why it failed.
pub(crate) fn steady_state(prep: &Prepared, t: f64) -> Result<Vec<f64>, String> {
    let sys = &prep.nominal.sys;
    let n = sys.n_states;
    if n == 0 {
        // Purely algebraic: the outputs at the inputs' values are the steady state.
        return Ok(Vec::new());
    }
    if n > 2000 {
        return Err(format!(
            "{n} states: the dense steady-state solve is limited to 2,000"
        ));
    }
    let mut u = vec![0.0; prep.signals.len()];
    for (v, s) in u.iter_mut().zip(&prep.signals) {
        *v = s.value(t);
    }
    let theta = &prep.nominal.theta;
    let mut ws = sys.workspace();
    let mut x = vec![0.0; n];
    let mut f = vec![0.0; n];
    let mut vals = vec![0.0; sys.jac_pattern.len()];
    sys.rhs(t, &x, theta, &u, &mut f, &mut ws);
    let mut fnorm = max_abs(&f);
    for _ in 0..100 {
        if !fnorm.is_finite() {
            return Err("the right-hand side is not finite at the start or along the way".into());
        }
        let jac = dense_jacobian(sys, t, &x, theta, &u, &mut vals, &mut ws);
        let b = nalgebra::DVector::from_column_slice(&f);
        let Some(dx) = jac.lu().solve(&b) else {
            return Err("the Jacobian is singular: the model has no isolated equilibrium (a free integrator such as a tank with no outlet or a mass with no spring, or a zero input)".into());
        };
        if dx.iter().any(|v| !v.is_finite()) {
            return Err("Newton's step is not finite".into());
        }
        // Step halving until |f| decreases (or the step is negligible).
        let mut lambda = 1.0;
        let mut xn = x.clone();
        let mut accepted = false;
        for _ in 0..30 {
            for i in 0..n {
                xn[i] = x[i] - lambda * dx[i];
            }
            sys.rhs(t, &xn, theta, &u, &mut f, &mut ws);
            let nn = max_abs(&f);
            if nn < fnorm || nn == 0.0 {
                fnorm = nn;
                accepted = true;
                break;
            }
            lambda *= 0.5;
        }
        let step = (0..n)
            .map(|i| (lambda * dx[i]).abs() / (1e-300 + xn[i].abs()))
            .fold(0.0f64, f64::max);
        if !accepted {
            if step < 1e-10 {
                x = xn;
                break;
            }
            // Newton cannot leave the start (a law with an infinite slope at rest, such as
            // an orifice between equal levels): pseudo-transient continuation, which follows
            // the dynamics towards a stable equilibrium with growing pseudo-time steps.
            return transient_continuation(prep, t, &u).map_err(|e| {
                format!("Newton's method stalled, and pseudo-transient continuation failed: {e}")
            });
        }
        x = xn;
        if step < 1e-12 || fnorm == 0.0 {
            return Ok(x);
        }
    }
    sys.rhs(t, &x, theta, &u, &mut f, &mut ws);
    if max_abs(&f) <= 1e-12 * (1.0 + x.iter().fold(0.0f64, |m, v| m.max(v.abs()))) {
        return Ok(x);
    }
    Err("Newton's method did not converge in 100 iterations".into())
}

/// Pseudo-transient continuation from rest: `(I/Δτ - J) Δx = f` (backward Euler in a
/// pseudo-time), with `Δτ` grown by the ratio of successive `|f|` (switched evolution
/// relaxation) and at least by 1.3 per step, until `f` vanishes. It follows
/// the model's own dynamics, so it finds a stable equilibrium where Newton's method from
/// rest cannot (limited to 200 states: dense solves).
fn transient_continuation(prep: &Prepared, t: f64, u: &[f64]) -> Result<Vec<f64>, String> {
    let sys = &prep.nominal.sys;
    let n = sys.n_states;
    if n > 200 {
        return Err(format!("{n} states (limited to 200)"));
    }
    let theta = &prep.nominal.theta;
    let mut ws = sys.workspace();
    let mut x = vec![0.0; n];
    let mut f = vec![0.0; n];
    let mut vals = vec![0.0; sys.jac_pattern.len()];
    sys.rhs(t, &x, theta, u, &mut f, &mut ws);
    let mut fnorm = max_abs(&f);
    let mut dtau = 1e-6;
    for _ in 0..2000 {
        if !fnorm.is_finite() {
            return Err("the right-hand side is not finite along the way".into());
        }
        let mut a = -dense_jacobian(sys, t, &x, theta, u, &mut vals, &mut ws);
        for i in 0..n {
            a[(i, i)] += 1.0 / dtau;
        }
        let b = nalgebra::DVector::from_column_slice(&f);
        let Some(dx) = a.lu().solve(&b) else {
            return Err("singular pseudo-transient system".into());
        };
        let xn: Vec<f64> = (0..n).map(|i| x[i] + dx[i]).collect();
        sys.rhs(t, &xn, theta, u, &mut f, &mut ws);
        let nn = max_abs(&f);
        if !nn.is_finite() {
            dtau *= 0.1;
            sys.rhs(t, &x, theta, u, &mut f, &mut ws);
            continue;
        }
        let step = (0..n)
            .map(|i| dx[i].abs() / (1e-300 + xn[i].abs()))
            .fold(0.0f64, f64::max);
        // Backward-Euler steps are stable for any Δτ on a stable equilibrium: grow it at
        // least geometrically (the residual may stay flat while the states fill up).
        dtau = (dtau * (fnorm / nn.max(1e-300)).max(1.3)).min(1e12);
        x = xn;
        fnorm = nn;
        if fnorm == 0.0 || (step < 1e-13 && dtau > 1e6) {
            return Ok(x);
        }
    }
    Err("no equilibrium reached in 2,000 pseudo-time steps (the model may have none for these inputs)".into())
}

/// `max |f|`, infinite where an entry is NaN.
fn max_abs(f: &[f64]) -> f64 {
    f.iter().fold(0.0f64, |m, v| {
        if v.is_nan() {
            f64::INFINITY
        } else {
            m.max(v.abs())
        }
    })
}

/// The dense Jacobian at `x`, its non-finite entries replaced by difference quotients.
#[allow(clippy::too_many_arguments)]
fn dense_jacobian(
    sys: &bgfdi_equations::Compiled,
    t: f64,
    x: &[f64],
    theta: &[f64],
    u: &[f64],
    vals: &mut [f64],
    ws: &mut bgfdi_equations::Workspace,
) -> nalgebra::DMatrix<f64> {
    let n = x.len();
    sys.jacobian(t, x, theta, u, vals, ws);
    if vals.iter().any(|v| !v.is_finite()) {
        crate::integrate::regularize(sys, &sys.jac_pattern, t, x, theta, u, vals, ws, true);
    }
    let mut jac = nalgebra::DMatrix::<f64>::zeros(n, n);
    for (k, &(i, j)) in sys.jac_pattern.iter().enumerate() {
        jac[(i, j)] = vals[k];
    }
    jac
}

/// Noise standard deviations: `noise × |y_ss|` per sensor, with `y_ss` the sensor's value at
/// the nominal steady state (inputs at their values at the end of the run). A noise level
/// that cannot be computed is an error, never a silent 0.
pub(crate) fn noise_sigmas(prep: &Prepared, noise: f64, t_end: f64) -> Result<Vec<f64>, String> {
    let sys = &prep.nominal.sys;
    let mut y = vec![0.0; sys.n_outputs];
    if noise == 0.0 {
        return Ok(y);
    }
    let x = steady_state(prep, t_end)?;
    let mut u = vec![0.0; prep.signals.len()];
    for (v, s) in u.iter_mut().zip(&prep.signals) {
        *v = s.value(t_end);
    }
    let mut ws = sys.workspace();
    sys.outputs(t_end, &x, &prep.nominal.theta, &u, &mut y, &mut ws);
    if let Some(k) = y.iter().position(|v| !v.is_finite()) {
        return Err(format!("sensor {k}'s steady-state value is not finite"));
    }
    Ok(y.iter().map(|v| noise * v.abs()).collect())
}

/// Apply sensor faults (from the fault time on) and noise to the true signals. The noise
/// stream is drawn sample by sample, sensor by sensor, from ChaCha8 seeded with `seed`.
pub(crate) fn measured(
    times: &[f64],
    truth: &[Vec<f64>],
    sigma: &[f64],
    fault: Option<&Fault>,
    seed: u64,
) -> Vec<Vec<f64>> {
    let mut out: Vec<Vec<f64>> = truth.to_vec();
    if let Some(f) = fault {
        let start = times.partition_point(|t| *t < f.time);
        for c in &f.changes {
            let FaultChange::Sensor { sensor, fault } = c else {
                continue;
            };
            let col = &mut out[*sensor];
            // Stuck without a value: held at the first sample at or after the fault time.
            let held = match fault {
                SensorFault::Stuck(None) => col.get(start).copied(),
                _ => None,
            };
            for i in start..col.len() {
                let y = col[i];
                col[i] = match *fault {
                    SensorFault::Bias(b) => y + b,
                    SensorFault::Gain(g) => g * y,
                    SensorFault::Drift(r) => y + r * (times[i] - f.time),
                    SensorFault::Stuck(Some(v)) => v,
                    SensorFault::Stuck(None) => held.unwrap_or(y),
                    SensorFault::Noise(_) => y,
                };
            }
        }
    }
    let extra: Vec<f64> = (0..out.len())
        .map(|k| {
            fault
                .map(|f| {
                    f.changes
                        .iter()
                        .filter_map(|c| match c {
                            FaultChange::Sensor {
                                sensor,
                                fault: SensorFault::Noise(s),
                            } if *sensor == k => Some(*s),
                            _ => None,
                        })
                        .sum::<f64>()
                })
                .unwrap_or(0.0)
        })
        .collect();
    let t_f = fault.map(|f| f.time).unwrap_or(f64::INFINITY);
    if sigma.iter().all(|s| *s == 0.0) && extra.iter().all(|s| *s == 0.0) {
        return out;
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    for i in 0..times.len() {
        for k in 0..out.len() {
            let z: f64 = StandardNormal.sample(&mut rng);
            let s = if times[i] >= t_f {
                (sigma[k].powi(2) + extra[k].powi(2)).sqrt()
            } else {
                sigma[k]
            };
            out[k][i] += s * z;
        }
    }
    out
}
