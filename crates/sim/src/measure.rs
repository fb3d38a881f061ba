//! Measured signals: sensor faults and white Gaussian noise applied to the true outputs.

use bgfdi_model::{Fault, FaultChange, SensorFault};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

/// The extra noise standard deviation a sensor-noise fault adds to sensor `k`.
fn extra_sigma(fault: Option<&Fault>, k: usize) -> f64 {
    fault
        .map(|f| {
            f.changes
                .iter()
                .filter_map(|c| match c {
                    FaultChange::Sensor {
                        sensor,
                        fault: SensorFault::Noise(s),
                    } if sensor.index() == k => Some(*s),
                    _ => None,
                })
                .sum::<f64>()
        })
        .unwrap_or(0.0)
}

/// The noise added to each sensor at each sample, `[k][i]`, drawn sample by sample, sensor
/// by sensor, from ChaCha8 seeded with `seed` (`None` when every level is 0).
pub(crate) fn noise_matrix(
    times: &[f64],
    sigma: &[f64],
    fault: Option<&Fault>,
    seed: u64,
) -> Option<Vec<Vec<f64>>> {
    let ns = sigma.len();
    let extra: Vec<f64> = (0..ns).map(|k| extra_sigma(fault, k)).collect();
    if sigma.iter().all(|s| *s == 0.0) && extra.iter().all(|s| *s == 0.0) {
        return None;
    }
    let t_f = fault.map(|f| f.time).unwrap_or(f64::INFINITY);
    let mut out = vec![vec![0.0; times.len()]; ns];
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    for (i, &t) in times.iter().enumerate() {
        for k in 0..ns {
            let z: f64 = StandardNormal.sample(&mut rng);
            let s = if t >= t_f {
                (sigma[k].powi(2) + extra[k].powi(2)).sqrt()
            } else {
                sigma[k]
            };
            out[k][i] = s * z;
        }
    }
    Some(out)
}

/// The affine map `y ↦ gain · y + offset` that sensor `k`'s faults apply at time `t`
/// (bias, gain, drift, stuck at a value; in the fault's order), or `Err` for a fault that
/// is not affine in the true value (stuck at the value of the fault time).
pub(crate) fn fault_map(fault: Option<&Fault>, k: usize, t: f64) -> Result<(f64, f64), String> {
    let mut gain = 1.0;
    let mut offset = 0.0;
    let Some(f) = fault else {
        return Ok((gain, offset));
    };
    if t < f.time {
        return Ok((gain, offset));
    }
    for c in &f.changes {
        let FaultChange::Sensor { sensor, fault } = c else {
            continue;
        };
        if sensor.index() != k {
            continue;
        }
        match *fault {
            SensorFault::Bias(b) => offset += b,
            SensorFault::Gain(g) => {
                gain *= g;
                offset *= g;
            }
            SensorFault::Drift(r) => offset += r * (t - f.time),
            SensorFault::Stuck(Some(v)) => {
                gain = 0.0;
                offset = v;
            }
            SensorFault::Stuck(None) => {
                return Err("a sensor stuck at its value at the fault time".into());
            }
            SensorFault::Noise(_) => {}
        }
    }
    Ok((gain, offset))
}

/// Sensor faults (from the fault time on) and noise, applied sample by sample: the same
/// arithmetic in the same order whether a run is kept in columns or streamed. The noise
/// stream is drawn sample by sample, sensor by sensor, from ChaCha8 seeded with `seed`
/// (or taken from a noise matrix drawn before, `[k][i]`, for a closed loop).
pub(crate) struct Measurer<'a> {
    fault: Option<&'a Fault>,
    /// Per sensor: the noise level before and after the fault time.
    sigma: Vec<(f64, f64)>,
    rng: Option<ChaCha8Rng>,
    matrix: Option<&'a [Vec<f64>]>,
    /// Per fault change: the value a sensor stuck without a value holds.
    held: Vec<Option<f64>>,
}

impl<'a> Measurer<'a> {
    pub(crate) fn new(
        sigma: &[f64],
        fault: Option<&'a Fault>,
        seed: u64,
        matrix: Option<&'a [Vec<f64>]>,
    ) -> Measurer<'a> {
        let extra: Vec<f64> = (0..sigma.len()).map(|k| extra_sigma(fault, k)).collect();
        let any = sigma.iter().any(|s| *s != 0.0) || extra.iter().any(|s| *s != 0.0);
        Measurer {
            fault,
            sigma: sigma
                .iter()
                .zip(&extra)
                .map(|(s, e)| (*s, (s.powi(2) + e.powi(2)).sqrt()))
                .collect(),
            rng: (any && matrix.is_none()).then(|| ChaCha8Rng::seed_from_u64(seed)),
            matrix,
            held: fault.map_or(Vec::new(), |f| vec![None; f.changes.len()]),
        }
    }

    /// Turn the true outputs `y` of sample `i` (at time `t`) into measured ones, in place.
    pub(crate) fn apply(&mut self, i: usize, t: f64, y: &mut [f64]) {
        if let Some(f) = self.fault {
            if t >= f.time {
                for (c, held) in f.changes.iter().zip(self.held.iter_mut()) {
                    let FaultChange::Sensor { sensor, fault } = c else {
                        continue;
                    };
                    let v = &mut y[sensor.index()];
                    *v = match *fault {
                        SensorFault::Bias(b) => *v + b,
                        SensorFault::Gain(g) => g * *v,
                        SensorFault::Drift(r) => *v + r * (t - f.time),
                        SensorFault::Stuck(Some(s)) => s,
                        // Held at its value at the first sample at or after the fault time.
                        SensorFault::Stuck(None) => *held.get_or_insert(*v),
                        SensorFault::Noise(_) => *v,
                    };
                }
            }
        }
        if let Some(m) = self.matrix {
            for (v, col) in y.iter_mut().zip(m) {
                *v += col[i];
            }
        } else if let Some(rng) = &mut self.rng {
            let after = self.fault.is_some_and(|f| t >= f.time);
            for (v, (before, faulted)) in y.iter_mut().zip(&self.sigma) {
                let z: f64 = StandardNormal.sample(rng);
                *v += if after { *faulted } else { *before } * z;
            }
        }
    }
}

/// Apply sensor faults and noise ([`Measurer`]) to the true signals kept in columns.
pub(crate) fn measured(
    times: &[f64],
    truth: &[Vec<f64>],
    sigma: &[f64],
    fault: Option<&Fault>,
    seed: u64,
    noise: Option<&[Vec<f64>]>,
) -> Vec<Vec<f64>> {
    let mut out: Vec<Vec<f64>> = truth.to_vec();
    let mut m = Measurer::new(sigma, fault, seed, noise);
    let mut y = vec![0.0; truth.len()];
    for (i, &t) in times.iter().enumerate() {
        for (v, col) in y.iter_mut().zip(&out) {
            *v = col[i];
        }
        m.apply(i, t, &mut y);
        for (col, v) in out.iter_mut().zip(&y) {
            col[i] = *v;
        }
    }
    out
}
