//! Closed-loop semantics: a law that reads a sensor reads the measured signal — sensor
//! faults and noise included — sampled with the record and held between samples
//! (`tests/models/speed_loop.bg`, hand derivation in the file).

use bgfdi_sim::{simulate, SimOptions};

fn model() -> bgfdi_model::Model {
    let src = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../tests/models/speed_loop.bg"
    ))
    .unwrap();
    bgfdi_model::parse_model("speed_loop.bg", &src).unwrap()
}

fn opts(fault: Option<&str>, noise: f64) -> SimOptions {
    SimOptions {
        t_end: 2.0,
        rate: 1000.0,
        fault: fault.map(String::from),
        noise,
        seed: 5,
        ..Default::default()
    }
}

#[test]
fn a_sensor_bias_enters_the_loop() {
    let m = model();
    assert_eq!(bgfdi_sim::feedback_sensors(&m), [0]);
    let r = simulate(&m, &opts(Some("bias_w"), 0.0)).unwrap();
    let (kp, b, w_ref) = (2.0, 0.1, 10.0);
    let before = kp * w_ref / (b + kp);
    let after = kp * (w_ref - 1.0) / (b + kp);
    let truth = &r.sensors_true[0];
    let meas = &r.sensors[0];
    // Settled (time constant J / (B + Kp) = 4.8 ms) before and after the fault.
    assert!(
        (truth[900] - before).abs() < 1e-6 * before,
        "{}",
        truth[900]
    );
    assert!(
        (truth[2000] - after).abs() < 1e-6 * after,
        "{}",
        truth[2000]
    );
    // The record is what the controller read.
    assert_eq!(meas[2000], truth[2000] + 1.0);
    assert_eq!(meas[900], truth[900]);
}

#[test]
fn sensor_noise_enters_the_loop_and_the_record_is_what_the_law_read() {
    let m = model();
    let quiet = simulate(&m, &opts(None, 0.0)).unwrap();
    let noisy = simulate(&m, &opts(None, 0.01)).unwrap();
    let sigma = noisy.noise_sigma[0];
    assert!(sigma > 0.0);
    // Open loop the true signal would not move; in the loop it follows the noise the
    // controller reads (low-pass filtered by the loop).
    let dev = (500..2001)
        .map(|i| (noisy.sensors_true[0][i] - quiet.sensors_true[0][i]).abs())
        .fold(0.0, f64::max);
    assert!(
        dev > 0.05 * sigma,
        "the loop does not see the noise: {dev:e} vs sigma {sigma:e}"
    );
    // The noise of the record is the noise the law read: the measured minus the true
    // signal has the declared standard deviation.
    let n: Vec<f64> = (0..2001)
        .map(|i| noisy.sensors[0][i] - noisy.sensors_true[0][i])
        .collect();
    let std = (n.iter().map(|v| v * v).sum::<f64>() / n.len() as f64).sqrt();
    assert!((std / sigma - 1.0).abs() < 0.1, "{std} vs {sigma}");
}

#[test]
fn a_stuck_sensor_without_a_value_in_a_loop_is_refused_with_the_sensor_named() {
    let src = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../tests/models/speed_loop.bg"
    ))
    .unwrap()
        + "fault stuck_w at 1 { sensor w stuck }\n";
    let m = bgfdi_model::parse_model("speed_loop.bg", &src).unwrap();
    let e = simulate(&m, &opts(Some("stuck_w"), 0.0))
        .unwrap_err()
        .to_string();
    assert!(e.contains("sensor `w` is read by a law"), "{e}");
}
