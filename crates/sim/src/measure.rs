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
                    } if *sensor == k => Some(*s),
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
        if *sensor != k {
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

/// Apply sensor faults (from the fault time on) and noise to the true signals. The noise
/// stream is drawn sample by sample, sensor by sensor, from ChaCha8 seeded with `seed`.
pub(crate) fn measured(
    times: &[f64],
    truth: &[Vec<f64>],
    sigma: &[f64],
    fault: Option<&Fault>,
    seed: u64,
    noise: Option<&[Vec<f64>]>,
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
    let drawn;
    let noise = match noise {
        Some(n) => Some(n),
        None => {
            drawn = noise_matrix(times, sigma, fault, seed);
            drawn.as_deref()
        }
    };
    if let Some(n) = noise {
        for (col, nk) in out.iter_mut().zip(n) {
            for (v, z) in col.iter_mut().zip(nk) {
                *v += z;
            }
        }
    }
    out
}
