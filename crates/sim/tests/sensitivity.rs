//! Forward output sensitivities (`Simulator::output_sensitivities`) against the analytic
//! derivatives of an RC circuit's step response, nominal and after a fault.

use bgfdi_sim::{SimOptions, Simulator};

fn rc() -> bgfdi_model::Model {
    let p = format!("{}/../../tests/models/rc.bg", env!("CARGO_MANIFEST_DIR"));
    let src = std::fs::read_to_string(&p).unwrap();
    bgfdi_model::parse_model("rc.bg", &src).unwrap()
}

/// `u_C = U (1 − e^{−t/RC})`: `∂u_C/∂R = −U t/(R² C) e^{−t/RC}`,
/// `∂u_C/∂C = −U t/(R C²) e^{−t/RC}`, and `i = (U − u_C)/R`.
#[test]
fn rc_step_response_sensitivities_match_the_analytic_ones() {
    let m = rc();
    let (r, c, u) = (1e3, 1e-6, 5.0);
    let sim = Simulator::new(&m, None).unwrap();
    let opts = SimOptions {
        t_end: 0.005,
        rate: 1e5,
        rtol: 1e-9,
        atol: 1e-12,
        ..Default::default()
    };
    let run = sim.run(&opts).unwrap();
    let params = [m.param("R_1").unwrap(), m.param("C_1").unwrap()];
    let s = sim.output_sensitivities(&run, &params, false).unwrap();
    let k_u = run.sensor_names.iter().position(|n| n == "u_C").unwrap();
    let k_i = run.sensor_names.iter().position(|n| n == "i").unwrap();
    let tau = r * c;
    let mut worst: f64 = 0.0;
    for (i, &t) in run.t.iter().enumerate() {
        let e = (-t / tau).exp();
        let du_dr = -u * t / (r * r * c) * e;
        let du_dc = -u * t / (r * c * c) * e;
        let uc = u * (1.0 - e);
        // i = (U − u_C)/R: ∂i/∂R = −(U − u_C)/R² − (∂u_C/∂R)/R.
        let di_dr = -(u - uc) / (r * r) - du_dr / r;
        for (got, want, scale) in [
            (s[0][k_u][i], du_dr, u / r),
            (s[1][k_u][i], du_dc, u / c),
            (s[0][k_i][i], di_dr, u / (r * r)),
        ] {
            worst = worst.max((got - want).abs() / scale);
        }
    }
    // Trapezoid on the sample grid, h/τ = 0.01: error ~ (h/τ)²/12 of the peak.
    assert!(worst < 5e-5, "worst scaled error {worst}");
}

/// Sensitivity to the value a fault gives a parameter: zero before the fault time, then
/// that of a step response restarting from the state at the fault. And to the fault time:
/// `∂u_C/∂t_f = D (1/τ₁ − 1/τ₂) e^{−(t−t_f)/τ₂}`, `D = U − u_C(t_f)` (a later onset
/// charges at the nominal rate for longer).
#[test]
fn a_faults_parameter_is_differentiated_after_the_fault_only() {
    let m = rc();
    let sim = Simulator::new(&m, Some("resistor_drift")).unwrap();
    let opts = SimOptions {
        t_end: 0.01,
        rate: 1e5,
        rtol: 1e-9,
        atol: 1e-12,
        fault: Some("resistor_drift".into()),
        ..Default::default()
    };
    let run = sim.run(&opts).unwrap();
    let s = sim
        .output_sensitivities(&run, &[m.param("R_1").unwrap()], true)
        .unwrap();
    let k_u = run.sensor_names.iter().position(|n| n == "u_C").unwrap();
    let (r2, c, u, tf) = (2e3, 1e-6, 5.0, 0.005);
    let u0 = u * (1.0 - (-tf / 1e-3f64).exp());
    let (mut worst, mut worst_onset): (f64, f64) = (0.0, 0.0);
    let (tau1, tau2) = (1e-3, r2 * c);
    for (i, &t) in run.t.iter().enumerate() {
        if t < tf {
            assert_eq!(s[0][k_u][i], 0.0, "t = {t}");
            assert_eq!(s[1][k_u][i], 0.0, "t = {t}");
            continue;
        }
        // After the fault: u_C = U − (U − u0) e^{−(t−tf)/(R₂C)}.
        let dt = t - tf;
        let want = -(u - u0) * dt / (r2 * r2 * c) * (-dt / tau2).exp();
        worst = worst.max((s[0][k_u][i] - want).abs() / (u / r2));
        let want_onset = (u - u0) * (1.0 / tau1 - 1.0 / tau2) * (-dt / tau2).exp();
        worst_onset = worst_onset.max((s[1][k_u][i] - want_onset).abs() / (u / tau1));
    }
    assert!(worst < 1e-4, "worst scaled error {worst}");
    // The jump is taken at the first sample at or after t_f: h/τ₂ = 0.005.
    assert!(worst_onset < 5e-3, "worst scaled onset error {worst_onset}");
}
