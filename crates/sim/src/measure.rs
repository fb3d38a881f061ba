//! Measured signals: sensor faults and white Gaussian noise applied to the true outputs.

use crate::Prepared;
use bgfdi_model::{Fault, FaultChange, SensorFault};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

/// Steady state of the nominal system with the inputs at their values at `t`, by Newton's
/// method on `f(x) = 0` with the compiled Jacobian (exact in one step for linear models).
pub(crate) fn steady_state(prep: &Prepared, t: f64) -> Option<Vec<f64>> {
    let sys = &prep.nominal.sys;
    let n = sys.n_states;
    if n == 0 {
        // Purely algebraic: the outputs at the inputs' values are the steady state.
        return Some(Vec::new());
    }
    if n > 2000 {
        return None;
    }
    let mut u = vec![0.0; prep.signals.len()];
    for (v, s) in u.iter_mut().zip(&prep.signals) {
        *v = s.value(t);
    }
    let theta = &prep.nominal.theta;
    let mut ws = sys.workspace();
    let mut x = vec![0.0; n];
    let mut f = vec![0.0; n];
    let mut jac = vec![0.0; n * n];
    for _ in 0..50 {
        sys.rhs(t, &x, theta, &u, &mut f, &mut ws);
        let fnorm = f.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        if !fnorm.is_finite() {
            return None;
        }
        sys.jacobian_dense(t, &x, theta, &u, &mut jac, &mut ws);
        let a = nalgebra::DMatrix::from_row_slice(n, n, &jac);
        let b = nalgebra::DVector::from_column_slice(&f);
        let dx = a.lu().solve(&b)?;
        let mut step = 0.0f64;
        for i in 0..n {
            x[i] -= dx[i];
            step = step.max(dx[i].abs() / (1e-300 + x[i].abs()));
        }
        if step < 1e-12 {
            return Some(x);
        }
    }
    None
}

/// Noise standard deviations: `noise × |y_ss|` per sensor, with `y_ss` the sensor's value at
/// the nominal steady state (inputs at their values at the end of the run).
pub(crate) fn noise_sigmas(prep: &Prepared, noise: f64, t_end: f64) -> Vec<f64> {
    let sys = &prep.nominal.sys;
    let mut y = vec![0.0; sys.n_outputs];
    if let Some(x) = steady_state(prep, t_end) {
        let mut u = vec![0.0; prep.signals.len()];
        for (v, s) in u.iter_mut().zip(&prep.signals) {
            *v = s.value(t_end);
        }
        let mut ws = sys.workspace();
        sys.outputs(t_end, &x, &prep.nominal.theta, &u, &mut y, &mut ws);
    }
    y.iter().map(|v| noise * v.abs()).collect()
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
