//! Measured signals: sensor faults and white Gaussian noise applied to the true outputs.

use bgfdi_model::{Fault, FaultChange, SensorFault};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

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
