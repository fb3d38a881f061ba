//! Measured signals of the EMA: reproducible Gaussian noise (ChaCha8 by seed) scaled by the
//! RMS of each sensor's fault-free signal over the run (or as the model declares it), and the sensor faults (bias, gain, drift, stuck,
//! extra noise) applied exactly from the fault time on. Run with `--nocapture` for the
//! figures.

mod common;

use bgfdi_sim::{SimOptions, SimResult};
use common::*;

fn noisy(seed: u64) -> SimOptions {
    SimOptions {
        noise: 0.01,
        seed,
        ..Default::default()
    }
}

/// The nominal steady state of the four sensors `i_m, omega_m, v_r, v_L` from the
/// parameters (the closed-form equilibrium, see `common::Ema`).
fn sensor_steady_state() -> [(&'static str, f64); 4] {
    let x = NOMINAL.steady_state_closed_form();
    [
        ("i_m", x[0]),
        ("omega_m", x[1]),
        ("v_r", x[3]),
        ("v_L", x[5]),
    ]
}

fn bits(r: &SimResult) -> Vec<Vec<u64>> {
    r.sensors
        .iter()
        .map(|c| c.iter().map(|v| v.to_bits()).collect())
        .collect()
}

fn mean_std(x: &[f64]) -> (f64, f64) {
    let n = x.len() as f64;
    let mean = x.iter().sum::<f64>() / n;
    let var = x.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0);
    (mean, var.sqrt())
}

#[test]
fn same_seed_is_bit_identical_other_seed_differs() {
    let m = ema();
    let a = run(&m, &noisy(7));
    let b = run(&m, &noisy(7));
    let c = run(&m, &noisy(8));
    assert_eq!(bits(&a), bits(&b), "same seed, different measured signals");
    assert_eq!(a.noise_sigma, b.noise_sigma);
    // The noise does not touch the physics: states and true signals are bit-identical
    // whatever the seed.
    for (x, y) in a.states.iter().zip(&c.states) {
        assert!(x.iter().zip(y).all(|(u, v)| u.to_bits() == v.to_bits()));
    }
    assert_eq!(a.sensors_true, c.sensors_true);
    // Another seed: a different noise stream, uncorrelated with the first.
    for k in 0..a.sensors.len() {
        let na: Vec<f64> = (0..a.t.len())
            .map(|i| a.sensors[k][i] - a.sensors_true[k][i])
            .collect();
        let nc: Vec<f64> = (0..c.t.len())
            .map(|i| c.sensors[k][i] - c.sensors_true[k][i])
            .collect();
        let same = na.iter().zip(&nc).filter(|(x, y)| x == y).count();
        let (ma, sa) = mean_std(&na);
        let (mc, sc) = mean_std(&nc);
        let corr = na
            .iter()
            .zip(&nc)
            .map(|(x, y)| (x - ma) * (y - mc))
            .sum::<f64>()
            / ((na.len() - 1) as f64 * sa * sc);
        eprintln!(
            "{}: seeds 7 and 8: {same} equal samples of {}, correlation {corr:+.4}",
            a.sensor_names[k],
            na.len()
        );
        assert_eq!(same, 0);
        // 20001 samples: the correlation of independent streams is ~N(0, 0.007).
        assert!(corr.abs() < 0.05, "{corr}");
    }
}

#[test]
fn noise_sigma_and_sample_std() {
    let m = ema();
    let r = run(&m, &noisy(1));
    // The reference: the RMS of the noise-free, fault-free run, computed here.
    let quiet = normal_quiet();
    for (name, _) in sensor_steady_state() {
        let k = r.sensor_names.iter().position(|n| n == name).unwrap();
        let sigma = r.noise_sigma[k];
        let y = &quiet.sensors_true[k];
        let rms = (y.iter().map(|v| v * v).sum::<f64>() / y.len() as f64).sqrt();
        let expected = 0.01 * rms;
        let noise: Vec<f64> = (0..r.t.len())
            .map(|i| r.sensors[k][i] - r.sensors_true[k][i])
            .collect();
        let (mean, std) = mean_std(&noise);
        eprintln!(
            "{name}: noise_sigma {sigma:.6e} (0.01 RMS = {expected:.6e}), sample std {std:.6e} ({:+.2} %), mean {mean:+.2e} ({:+.2} sigma/sqrt(N))",
            100.0 * (std / sigma - 1.0),
            mean / (sigma / (noise.len() as f64).sqrt())
        );
        assert!(
            (sigma - expected).abs() <= 1e-9 * expected,
            "{name}: sigma {sigma} vs {expected}"
        );
        // 20001 samples: the sample std is within ~0.5 % of sigma (one standard error), so
        // 5 % is a 10-standard-error band; the mean within 5 standard errors of 0.
        assert!(
            (std / sigma - 1.0).abs() < 0.05,
            "{name}: std {std} vs {sigma}"
        );
        assert!(mean.abs() < 5.0 * sigma / (noise.len() as f64).sqrt());
    }
    // No noise asked: measured = true, bit for bit, and zero sigmas.
    let quiet = normal_quiet();
    assert_eq!(quiet.sensors, quiet.sensors_true);
    assert!(quiet.noise_sigma.iter().all(|s| *s == 0.0));
}

#[test]
fn declared_noise_is_used_and_a_level_that_cannot_be_formed_names_the_sensor() {
    let src = "param R = 1\nparam C = 1\nsignal on = step(0)\nSe U = on\nR r = R\nC c = C state q\n1 j\n0 k\nR leak = R\nU -> j\nj -> r, k\nk -> c, leak\nDf i on j noise 0.004 [A]\nDe v on k\n";
    let m = parse("rc_noise.bg", src);
    // Declared noise applies with --noise 0, the relative level to the others.
    let r = run(
        &m,
        &SimOptions {
            t_end: 1.0,
            rate: 1000.0,
            ..noisy(3)
        },
    );
    let v = &r.sensors_true[1];
    let rms = (v.iter().map(|x| x * x).sum::<f64>() / v.len() as f64).sqrt();
    assert_eq!(r.noise_sigma[0], 0.004);
    assert!((r.noise_sigma[1] - 0.01 * rms).abs() <= 1e-12 * rms);
    let r0 = run(
        &m,
        &SimOptions {
            t_end: 1.0,
            rate: 1000.0,
            ..Default::default()
        },
    );
    assert_eq!(r0.noise_sigma, [0.004, 0.0]);
    // With no input the voltmeter reads exactly 0: a relative level is 0, which is refused
    // with the sensor named rather than silently used.
    let still = parse("rc_still.bg", &src.replace("step(0)", "step(5)"));
    let e = bgfdi_sim::simulate(
        &still,
        &SimOptions {
            t_end: 1.0,
            rate: 1000.0,
            ..noisy(3)
        },
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("sensor `v` reads exactly 0"), "{e}");
    assert!(e.contains("noise SIGMA"), "{e}");
    // The same level in a faulty run comes from the fault-free run, not from the fault.
    let faulty = parse(
        "rc_fault.bg",
        &format!("{src}fault short at 0.5 {{ R *= 0.1 }}\n"),
    );
    let f = run(
        &faulty,
        &SimOptions {
            t_end: 1.0,
            rate: 1000.0,
            fault: Some("short".into()),
            ..noisy(3)
        },
    );
    assert_eq!(f.noise_sigma, r.noise_sigma);
}

fn normal_quiet() -> SimResult {
    run(&ema(), &opts(None))
}

/// The EMA source with sensor faults appended, as a user would write them.
fn ema_with_sensor_faults() -> bgfdi_model::Model {
    let mut src = source("models/ema.bg");
    src.push_str(
        "\n# ---- sensor faults (added by the test) ----\n\
         fault test_bias_v_r at 1 { sensor v_r bias 0.01 }\n\
         fault gain_i_m at 1 { sensor i_m gain 1.5 }\n\
         fault drift_omega_m at 1 { sensor omega_m drift 2 }\n\
         fault stuck_v_L at 1 { sensor v_L stuck }\n\
         fault stuck_v_r_at at 1 { sensor v_r stuck 0.05 }\n\
         fault noise_v_L at 1 { sensor v_L noise 0.001 }\n",
    );
    parse("ema_sensor_faults.bg", &src)
}

/// Checks a sensor fault: before the fault time and on the other sensors the measured
/// signal is the true one bit for bit; from it on, `expected(t, y_true, y_true(t_f))`
/// exactly.
fn check_sensor_fault(
    m: &bgfdi_model::Model,
    fault: &str,
    sensor_name: &str,
    expected: impl Fn(f64, f64, f64) -> f64,
) -> SimResult {
    let r = run(m, &opts(Some(fault)));
    assert_eq!(r.fault_time, Some(1.0));
    let k_f = idx(&r, 1.0);
    assert_eq!(r.t[k_f], 1.0);
    for (k, name) in r.sensor_names.iter().enumerate() {
        let (meas, truth) = (&r.sensors[k], &r.sensors_true[k]);
        if name != sensor_name {
            assert_eq!(meas, truth, "{fault}: sensor {name} changed");
            continue;
        }
        for i in 0..k_f {
            assert_eq!(meas[i].to_bits(), truth[i].to_bits(), "{fault}: before t_f");
        }
        for i in k_f..r.t.len() {
            let want = expected(r.t[i], truth[i], truth[k_f]);
            assert_eq!(
                meas[i].to_bits(),
                want.to_bits(),
                "{fault}: at t = {}: {} vs {want}",
                r.t[i],
                meas[i]
            );
        }
    }
    // The fault is in the sensor only: the physics is the normal run's, up to the
    // integration error (the run restarts at the fault time and takes other steps;
    // measured 5.7e-6 of each signal's maximum, the integration error itself is ~1e-4).
    let quiet = normal_quiet();
    let rel = (0..r.sensors_true.len())
        .map(|k| {
            let d = (0..r.t.len())
                .map(|i| (r.sensors_true[k][i] - quiet.sensors_true[k][i]).abs())
                .fold(0.0, f64::max);
            d / max_abs(&quiet.sensors_true[k])
        })
        .fold(0.0, f64::max);
    eprintln!("{fault}: exact from t_f on; true signals vs the normal run: {rel:.1e}");
    assert!(rel < 1e-4, "{fault}: {rel:e}");
    r
}

#[test]
fn sensor_faults_exact() {
    let m = ema_with_sensor_faults();
    check_sensor_fault(&m, "test_bias_v_r", "v_r", |_, y, _| y + 0.01);
    check_sensor_fault(&m, "gain_i_m", "i_m", |_, y, _| 1.5 * y);
    check_sensor_fault(&m, "drift_omega_m", "omega_m", |t, y, _| {
        y + 2.0 * (t - 1.0)
    });
    let r = check_sensor_fault(&m, "stuck_v_L", "v_L", |_, _, y_f| y_f);
    eprintln!("stuck_v_L: held at {:.9} m/s", sensor(&r, "v_L")[20_000]);
    check_sensor_fault(&m, "stuck_v_r_at", "v_r", |_, _, _| 0.05);
}

#[test]
fn sensor_noise_fault_and_noise_with_bias() {
    let m = ema_with_sensor_faults();
    // Extra noise of 0.001 m/s on v_L from 1 s (no nominal noise asked).
    let r = run(&m, &opts(Some("noise_v_L")));
    let k = r.sensor_names.iter().position(|n| n == "v_L").unwrap();
    let k_f = idx(&r, 1.0);
    let d: Vec<f64> = (0..r.t.len())
        .map(|i| r.sensors[k][i] - r.sensors_true[k][i])
        .collect();
    assert!(d[..k_f].iter().all(|v| *v == 0.0), "noise before t_f");
    let (mean, std) = mean_std(&d[k_f..]);
    eprintln!("noise_v_L: sample std after t_f {std:.6e} (0.001), mean {mean:+.2e}");
    assert!((std / 1e-3 - 1.0).abs() < 0.05);
    for (j, name) in r.sensor_names.iter().enumerate() {
        if j != k {
            assert_eq!(r.sensors[j], r.sensors_true[j], "{name}");
        }
    }
    // Nominal noise with a bias: the same noise stream as without the fault (drawn sample
    // by sample from the seed), plus the bias from t_f on.
    let with = run(
        &m,
        &SimOptions {
            fault: Some("test_bias_v_r".into()),
            ..noisy(3)
        },
    );
    let without = run(&m, &noisy(3));
    let k = with.sensor_names.iter().position(|n| n == "v_r").unwrap();
    assert_eq!(with.noise_sigma, without.noise_sigma);
    let mut worst = 0.0f64;
    for i in 0..with.t.len() {
        let bias = if i >= k_f { 0.01 } else { 0.0 };
        let n_with = with.sensors[k][i] - with.sensors_true[k][i] - bias;
        let n_without = without.sensors[k][i] - without.sensors_true[k][i];
        worst = worst.max((n_with - n_without).abs());
    }
    eprintln!("bias_v_r with noise: noise streams agree to {worst:.1e} m/s");
    assert!(worst < 1e-12, "{worst:e}");
}
