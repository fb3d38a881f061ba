//! Accuracy and time of `bgfdi_sim::simulate` on the EMA (models/ema.bg) against the exact
//! solution of the linear EMA (matrix exponential of the augmented matrix
//! `[[A dt, B dt], [0, 0]]`, as `Ema.exact_grid` of `benches/baselines/ema.py`).
//!
//! ```sh
//! cargo run --release -p bgfdi-sim --example ema_error -- [--method M[,M..]] [--fault F]
//!     [--rtol R[,R..]] [--atol A[,A..]] [--reps N]
//! ```
//!
//! One line per method and tolerance pair: the best wall time of `--reps` runs, the steps,
//! and the maximum relative error with the metric of `ema_scipy.py --verbose` (per state,
//! max over the 10 kHz samples of `|y - y_exact|` over max `|y_exact|`; then the max over
//! the states), in the physical states `(i, w, x_cr, v_r, x_cL, v_L)`.

use bgfdi_model::Model;
use bgfdi_sim::{simulate, Method, SimOptions};
use nalgebra::{DMatrix, DVector};
use std::time::Instant;

const RATE: f64 = 10_000.0;

/// `x' = A x + b` in physical states, with the inputs applied (as `linear_AB`).
fn physical_ab(model: &Model, theta: &[f64]) -> (DMatrix<f64>, DVector<f64>) {
    let p = |name: &str| theta[model.param(name).expect(name).index()];
    let (l_w, r_w, k_m, j_m, r_fm) = (p("L_w"), p("R_w"), p("K_m"), p("J_m"), p("R_fm"));
    let n = p("p") / (2.0 * std::f64::consts::PI);
    let (r_cr, k_cr, m_r, r_fr) = (p("R_cr"), p("k_cr"), p("M_r"), p("R_fr"));
    let (r_cl, k_cl, m_l) = (p("R_cL"), p("k_cL"), p("M_L"));
    let mut a = DMatrix::zeros(6, 6);
    a[(0, 0)] = -r_w / l_w;
    a[(0, 1)] = -k_m / l_w;
    a[(1, 0)] = k_m / j_m;
    a[(1, 1)] = (-r_fm - n * r_cr * n) / j_m;
    a[(1, 2)] = -n * k_cr / j_m;
    a[(1, 3)] = n * r_cr / j_m;
    a[(2, 1)] = n;
    a[(2, 3)] = -1.0;
    a[(3, 1)] = r_cr * n / m_r;
    a[(3, 2)] = k_cr / m_r;
    a[(3, 3)] = (-r_cr - r_fr - r_cl) / m_r;
    a[(3, 4)] = -k_cl / m_r;
    a[(3, 5)] = r_cl / m_r;
    a[(4, 3)] = 1.0;
    a[(4, 5)] = -1.0;
    a[(5, 3)] = r_cl / m_l;
    a[(5, 4)] = k_cl / m_l;
    a[(5, 5)] = -r_cl / m_l;
    let mut b = DVector::zeros(6);
    b[0] = p("U_s") / l_w;
    b[5] = -p("F_aer") / m_l;
    (a, b)
}

/// Exact samples from rest; `pieces[s] = (first sample, parameter values)`.
fn exact(model: &Model, pieces: &[(usize, Vec<f64>)], n_samples: usize) -> Vec<[f64; 6]> {
    let dt = 1.0 / RATE;
    let mut y = vec![[0.0; 6]; n_samples];
    for (s, (k0, theta)) in pieces.iter().enumerate() {
        let k1 = pieces.get(s + 1).map(|q| q.0).unwrap_or(n_samples - 1);
        let (a, b) = physical_ab(model, theta);
        let mut m = DMatrix::zeros(7, 7);
        m.view_mut((0, 0), (6, 6)).copy_from(&(&a * dt));
        m.view_mut((0, 6), (6, 1)).copy_from(&(&b * dt));
        let e = m.exp();
        let ad = e.view((0, 0), (6, 6)).into_owned();
        let bd = e.view((0, 6), (6, 1)).into_owned();
        for k in *k0..k1 {
            let next = &ad * DVector::from_column_slice(&y[k]) + &bd;
            y[k + 1].copy_from_slice(next.as_slice());
        }
    }
    y
}

fn max_rel_err(y: &[[f64; 6]], r: &[[f64; 6]]) -> (f64, [f64; 6]) {
    let mut per = [0.0; 6];
    for (j, e) in per.iter_mut().enumerate() {
        let scale = r.iter().map(|v| v[j].abs()).fold(0.0, f64::max);
        let err = y
            .iter()
            .zip(r)
            .map(|(a, b)| (a[j] - b[j]).abs())
            .fold(0.0, f64::max);
        *e = err / scale;
    }
    (per.iter().cloned().fold(0.0, f64::max), per)
}

fn list(v: &str) -> Vec<String> {
    v.split(',').map(|s| s.trim().to_string()).collect()
}

fn main() {
    let mut methods = vec!["esdirk34".to_string(), "trbdf2".into(), "bdf".into()];
    let mut fault: Option<String> = None;
    let mut rtols = vec![1e-6];
    let mut atols = vec![1e-9];
    let mut reps = 5;
    let args: Vec<String> = std::env::args().skip(1).collect();
    let mut k = 0;
    while k < args.len() {
        let val = args.get(k + 1).cloned().unwrap_or_default();
        match args[k].as_str() {
            "--method" => methods = list(&val),
            "--fault" => fault = Some(val),
            "--rtol" => rtols = list(&val).iter().map(|s| s.parse().unwrap()).collect(),
            "--atol" => atols = list(&val).iter().map(|s| s.parse().unwrap()).collect(),
            "--reps" => reps = val.parse().unwrap(),
            other => panic!("unknown argument {other}"),
        }
        k += 2;
    }
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../models/ema.bg");
    let src = std::fs::read_to_string(path).expect("read models/ema.bg");
    let model = bgfdi_model::parse_model("ema.bg", &src).expect("parse");
    let theta = model.nominal_values();
    let opts0 = SimOptions {
        fault: fault.clone(),
        ..Default::default()
    };
    let n_samples = (opts0.t_end * RATE).round() as usize + 1;
    let mut pieces = vec![(0, theta.clone())];
    if let Some(f) = &fault {
        let f = model.fault(f).expect("fault mode");
        let mut th = theta.clone();
        model.apply_fault_params(f, &mut th);
        pieces.push(((f.time * RATE).round() as usize, th));
    }
    let reference = exact(&model, &pieces, n_samples);
    // The masses, inertia and inductance are the same in every fault mode.
    let p = |name: &str| theta[model.param(name).unwrap().index()];
    let scale = [
        1.0 / p("L_w"),
        1.0 / p("J_m"),
        1.0,
        1.0 / p("M_r"),
        1.0,
        1.0 / p("M_L"),
    ];
    println!("method    rtol     atol     time_ms  steps  max_rel_err  per state (i w x_cr v_r x_cL v_L)");
    for m in &methods {
        let method = Method::from_name(m).expect("method");
        for &rtol in &rtols {
            for &atol in &atols {
                let opts = SimOptions {
                    method,
                    rtol,
                    atol,
                    ..opts0.clone()
                };
                let mut best = f64::INFINITY;
                let mut run = None;
                for _ in 0..reps.max(1) {
                    let t0 = Instant::now();
                    let r = simulate(&model, &opts).expect("simulate");
                    best = best.min(t0.elapsed().as_secs_f64());
                    run = Some(r);
                }
                let r = run.unwrap();
                let y: Vec<[f64; 6]> = (0..r.t.len())
                    .map(|k| std::array::from_fn(|j| r.states[j][k] * scale[j]))
                    .collect();
                let (e, per) = max_rel_err(&y, &reference);
                let per: Vec<String> = per.iter().map(|v| format!("{v:.1e}")).collect();
                println!(
                    "{:9} {rtol:<8.0e} {atol:<8.0e} {:7.2} {:6} {e:.2e}     {}",
                    method.name(),
                    best * 1e3,
                    r.stats.steps,
                    per.join(" ")
                );
            }
        }
    }
}
