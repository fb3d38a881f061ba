//! The residual generator is stable by construction and its parameter sensitivities are
//! right.
//!
//! * An **undamped unmeasured mode** (the second mass of `two_mass_one_sensor.bg` with its
//!   damper removed, so that the spring and mass integrated inside the relation form a
//!   lossless oscillator) keeps a bounded, noise-free, fault-free residual over 100 s: the
//!   implicit trapezoid neither amplifies nor damps such a mode (the explicit two-step
//!   update it replaced guaranteed neither), and the observer damps what it sees.
//! * **Sensitivities** `dr/dθ` from the generator (direct term plus the path through the
//!   integrated states, propagated by the same trapezoid and observer) match central
//!   differences of residuals recomputed with the parameter perturbed, on the EMA.

mod common;

use bgfdi_diagnosis::{Diagnoser, ResidualGenerator};
use common::read;

#[test]
fn an_undamped_unmeasured_mode_keeps_the_residual_bounded_over_100_s() {
    let src = read("tests/models/two_mass_one_sensor.bg")
        .replace("param B2 = 1     [N*s/m]", "param B2 = 0     [N*s/m]");
    assert!(src.contains("param B2 = 0 "));
    let model = bgfdi_model::parse_model("undamped.bg", &src).unwrap();
    let d = Diagnoser::new(&model, &src, Default::default()).unwrap();
    assert_eq!(d.dbg.integral.len(), 2, "spring and second mass integrated");
    let run = d.simulate(None, 0.0, 0, 100.0, 1000.0).unwrap();
    let r = d.residuals(&run.t, &run.sensors).unwrap();
    let b = d.blanking(0.0);
    let peak = |from: f64, to: f64| {
        run.t
            .iter()
            .zip(&r[0])
            .filter(|(t, _)| **t >= from && **t < to && !b.blanked(**t))
            .map(|(_, v)| v.abs())
            .fold(0.0, f64::max)
    };
    let early = peak(0.0, 10.0);
    let late = peak(90.0, 100.0);
    eprintln!("max |r_v1|: {early:.3e} N in the first 10 s, {late:.3e} N in the last 10 s");
    // The input is a 1 N step: the residual's floor is numerical error, and it must not
    // grow over the run.
    assert!(early < 1e-2, "{early:e}");
    assert!(late <= early, "grows: {late:e} after {early:e}");
}

#[test]
fn sensitivities_match_central_differences_on_the_ema() {
    let src = read("models/ema.bg");
    let model = bgfdi_model::parse_model("ema.bg", &src).unwrap();
    let d = Diagnoser::new(&model, &src, Default::default()).unwrap();
    let run = d.simulate(None, 0.0, 0, 0.3, 10_000.0).unwrap();
    let h = 1e-4;
    let theta0 = model.nominal_values();
    let np = theta0.len();
    let ns = model.sensors.len();
    // Columns of the sensitivities: the parameters, then a bias of each sensor.
    let ncol = d.compiled().n_sens_cols();
    assert_eq!(ncol, np + ns);
    let residuals_biased = |theta: &[f64], bias: &[f64]| {
        let mut g = ResidualGenerator::new(d.compiled(), theta, &d.settings, h);
        let mut out = vec![vec![0.0; run.t.len()]; ns];
        let mut rr = vec![0.0; ns];
        for i in 0..run.t.len() {
            let y: Vec<f64> = run
                .sensors
                .iter()
                .zip(bias)
                .map(|(c, b)| c[i] + b)
                .collect();
            let u = [if i == 0 { 0.0 } else { 1.0 }];
            g.push(run.t[i], &y, &u, &mut rr);
            for k in 0..ns {
                out[k][i] = rr[k];
            }
        }
        out
    };
    // Sensitivities at every sample from the generator.
    let mut g = ResidualGenerator::new(d.compiled(), &theta0, &d.settings, h);
    g.enable_sensitivities().unwrap();
    let mut sens = vec![vec![0.0; run.t.len()]; ns * ncol];
    let mut rr = vec![0.0; ns];
    for i in 0..run.t.len() {
        let y: Vec<f64> = run.sensors.iter().map(|c| c[i]).collect();
        let u = [if i == 0 { 0.0 } else { 1.0 }];
        g.push(run.t[i], &y, &u, &mut rr);
        let s = g.sensitivities().unwrap();
        for (kj, col) in sens.iter_mut().enumerate() {
            col[i] = s[kj];
        }
    }
    let residuals_with = |theta: &[f64]| residuals_biased(theta, &vec![0.0; ns]);
    let mut checked = 0;
    // A constant bias on each sensor (the columns after the parameters).
    for s in 0..ns {
        let y_scale = run.sensors[s].iter().fold(0.0f64, |m, v| m.max(v.abs()));
        let db = 1e-4 * y_scale;
        let mut up = vec![0.0; ns];
        up[s] = db;
        let mut dn = vec![0.0; ns];
        dn[s] = -db;
        let (ru, rd) = (
            residuals_biased(&theta0, &up),
            residuals_biased(&theta0, &dn),
        );
        for k in 0..ns {
            let fd: Vec<f64> = (0..run.t.len())
                .map(|i| (ru[k][i] - rd[k][i]) / (2.0 * db))
                .collect();
            let scale = fd.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            let got = &sens[k * ncol + np + s];
            let err = fd
                .iter()
                .zip(got)
                .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
            assert!(
                err <= 1e-4 * scale.max(1e-12),
                "d r_{k} / d bias({}): max error {err:e} against a scale {scale:e}",
                model.sensors[s].name
            );
            checked += (scale > 0.0) as usize;
        }
    }
    for (j, p) in model.params.iter().enumerate() {
        let dth = 1e-4 * theta0[j].abs().max(1e-12);
        let mut up = theta0.clone();
        up[j] += dth;
        let mut dn = theta0.clone();
        dn[j] -= dth;
        let (ru, rd) = (residuals_with(&up), residuals_with(&dn));
        for k in 0..ns {
            let fd: Vec<f64> = (0..run.t.len())
                .map(|i| (ru[k][i] - rd[k][i]) / (2.0 * dth))
                .collect();
            let scale = fd.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            let got = &sens[k * ncol + j];
            let err = fd
                .iter()
                .zip(got)
                .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
            if scale > 0.0 {
                checked += 1;
                assert!(
                    err <= 1e-4 * scale,
                    "d r_{k} / d {}: max error {err:e} against a scale {scale:e}",
                    p.name
                );
            } else {
                assert!(
                    got.iter().all(|v| v.abs() < 1e-9),
                    "d r_{k} / d {}: not zero",
                    p.name
                );
            }
        }
    }
    assert!(checked >= 20, "{checked}");
}

#[test]
fn a_record_taken_mid_run_starts_closer_with_the_initial_state_estimated() {
    // The EMA, noise-free, recorded from 0.5 s on: its compliances are deflected by the
    // running force (about 1.3e-5 m). Started at rest, the relations' copies of the
    // deflections are wrong by that much at first and the observer (τ = 1 s) forgets it
    // slowly; estimated during the warm-up (2 ms observer), they start right.
    let src = read("models/ema.bg");
    let model = bgfdi_model::parse_model("ema.bg", &src).unwrap();
    let peaks = |settings: bgfdi_diagnosis::ResidualSettings| {
        let d = Diagnoser::new(&model, &src, settings).unwrap();
        let run = d.simulate(None, 0.0, 0, 1.0, 10_000.0).unwrap();
        let i0 = run.t.iter().position(|t| *t >= 0.5).unwrap();
        let t = run.t[i0..].to_vec();
        let y: Vec<Vec<f64>> = run.sensors.iter().map(|c| c[i0..].to_vec()).collect();
        let r = d.residuals(&t, &y).unwrap();
        let b = d.blanking(t[0]);
        r.iter()
            .map(|rk| {
                t.iter()
                    .zip(rk)
                    .filter(|(ti, _)| !b.blanked(**ti))
                    .map(|(_, v)| v.abs())
                    .fold(0.0, f64::max)
            })
            .collect::<Vec<f64>>()
    };
    let at_rest = peaks(Default::default());
    let estimated = peaks(bgfdi_diagnosis::ResidualSettings {
        estimate_initial_state: true,
        ..Default::default()
    });
    eprintln!("peaks after the warm-up: at rest {at_rest:?}, estimated {estimated:?}");
    // r_i_m reads no integrated state; the three mechanical relations do.
    for k in 1..4 {
        assert!(
            estimated[k] < 0.1 * at_rest[k],
            "residual {k}: estimated {:e} vs at rest {:e}",
            estimated[k],
            at_rest[k]
        );
    }
}
