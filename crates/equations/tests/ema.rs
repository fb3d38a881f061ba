//! The EMA's compiled equations against a hand-written right-hand side (the equations of
//! the issue / the SciPy baseline), and the compiled Jacobian against finite differences.

use bgfdi_equations::{derive_equations, Compiled, Equations};
use bgfdi_model::Model;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn ema() -> Model {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../models/ema.bg");
    let src = std::fs::read_to_string(path).unwrap();
    bgfdi_model::parse_model("models/ema.bg", &src).unwrap()
}

struct P {
    us: f64,
    lw: f64,
    rw: f64,
    km: f64,
    jm: f64,
    rfm: f64,
    p: f64,
    rcr: f64,
    kcr: f64,
    mr: f64,
    rfr: f64,
    rcl: f64,
    kcl: f64,
    ml: f64,
    faer: f64,
    b: f64,
}

fn params(m: &Model, theta: &[f64]) -> P {
    let g = |n: &str| {
        theta[m
            .param(n)
            .unwrap_or_else(|| panic!("parameter {n}"))
            .index()]
    };
    P {
        us: g("U_s"),
        lw: g("L_w"),
        rw: g("R_w"),
        km: g("K_m"),
        jm: g("J_m"),
        rfm: g("R_fm"),
        p: g("p"),
        rcr: g("R_cr"),
        kcr: g("k_cr"),
        mr: g("M_r"),
        rfr: g("R_fr"),
        rcl: g("R_cL"),
        kcl: g("k_cL"),
        ml: g("M_L"),
        faer: g("F_aer"),
        b: g("b_bl"),
    }
}

/// Hand-written EMA in energy states [lambda, h, x_cr, p_r, x_cL, p_L].
fn hand_rhs(p: &P, y: &[f64; 6], on: f64, backlash: bool) -> [f64; 6] {
    let n = p.p / (2.0 * std::f64::consts::PI);
    let (i, w, xcr, vr, xcl, vl) = (
        y[0] / p.lw,
        y[1] / p.jm,
        y[2],
        y[3] / p.mr,
        y[4],
        y[5] / p.ml,
    );
    let dx = n * w - vr;
    let fcr = if backlash {
        let h = p.b / 2.0;
        if xcr > h {
            (p.kcr * (xcr - h) + p.rcr * dx).max(0.0)
        } else if xcr < -h {
            (p.kcr * (xcr + h) + p.rcr * dx).min(0.0)
        } else {
            0.0
        }
    } else {
        p.kcr * xcr + p.rcr * dx
    };
    let fcl = p.kcl * xcl + p.rcl * (vr - vl);
    [
        p.us * on - p.rw * i - p.km * w,
        p.km * i - p.rfm * w - n * fcr,
        dx,
        fcr - p.rfr * vr - fcl,
        vr - vl,
        fcl - p.faer * on,
    ]
}

const STATE_NAMES: [&str; 6] = [
    "em.lambda_w",
    "em.h_m",
    "mpt.x_cr",
    "mpt.p_r",
    "coupling.x_cL",
    "load.p_L",
];

fn order(e: &Equations) -> Vec<usize> {
    STATE_NAMES
        .iter()
        .map(|n| {
            e.states
                .iter()
                .position(|s| s.name == *n)
                .unwrap_or_else(|| panic!("state {n}"))
        })
        .collect()
}

fn random_point(rng: &mut ChaCha8Rng, m: &Model) -> (Vec<f64>, [f64; 6]) {
    let mut theta = m.nominal_values();
    for v in theta.iter_mut() {
        *v *= rng.gen_range(0.5..2.0);
    }
    let scale = [0.2, 0.5, 3e-4, 0.2, 3e-5, 60.0];
    let mut y = [0.0; 6];
    for k in 0..6 {
        y[k] = scale[k] * rng.gen_range(-1.0..1.0);
    }
    (theta, y)
}

fn eval(c: &Compiled, ord: &[usize], theta: &[f64], y: &[f64; 6], on: f64) -> [f64; 6] {
    let mut x = vec![0.0; 6];
    for k in 0..6 {
        x[ord[k]] = y[k];
    }
    let mut ws = c.workspace();
    let mut dx = vec![0.0; 6];
    c.rhs(0.5, &x, theta, &[on], &mut dx, &mut ws);
    let mut out = [0.0; 6];
    for k in 0..6 {
        out[k] = dx[ord[k]];
    }
    out
}

fn check_against_hand(m: &Model, backlash: bool, seed: u64) {
    let eqs = derive_equations(m).unwrap();
    assert_eq!(eqs.states.len(), 6);
    let ord = order(&eqs);
    let c = eqs.compile();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut contact = 0;
    for _ in 0..2000 {
        let (theta, y) = random_point(&mut rng, m);
        let on = if rng.gen_bool(0.8) { 1.0 } else { 0.0 };
        let p = params(m, &theta);
        if y[2].abs() > p.b / 2.0 {
            contact += 1;
        }
        let got = eval(&c, &ord, &theta, &y, on);
        let want = hand_rhs(&p, &y, on, backlash);
        // Terms of very different sizes cancel in the sums: compare relative to the sum of
        // the magnitudes of each row's terms.
        let n = p.p / (2.0 * std::f64::consts::PI);
        let (i, w, vr, vl) = (y[0] / p.lw, y[1] / p.jm, y[3] / p.mr, y[5] / p.ml);
        let fcr = p.kcr * y[2].abs() + p.rcr * (n * w.abs() + vr.abs());
        let fcl = p.kcl * y[4].abs() + p.rcl * (vr.abs() + vl.abs());
        let row_scale = [
            p.us + (p.rw * i).abs() + (p.km * w).abs(),
            (p.km * i).abs() + (p.rfm * w).abs() + n * fcr,
            n * w.abs() + vr.abs(),
            fcr + (p.rfr * vr).abs() + fcl,
            vr.abs() + vl.abs(),
            fcl + p.faer,
        ];
        for k in 0..6 {
            let tol = 1e-13 * row_scale[k];
            assert!(
                (got[k] - want[k]).abs() <= tol,
                "row {k}: compiled {} vs hand {} at y={y:?}",
                got[k],
                want[k]
            );
        }
    }
    if backlash {
        // Both branches of the contact law were exercised.
        assert!(contact > 100 && contact < 1900, "contact samples {contact}");
    }
}

#[test]
fn compiled_rhs_matches_hand_written_ema() {
    check_against_hand(&ema(), false, 7);
}

#[test]
fn compiled_backlash_law_matches_hand_written_contact_model() {
    let m = ema();
    let f = m.fault("backlash").unwrap().clone();
    check_against_hand(&m.with_fault_laws(&f), true, 11);
}

#[test]
fn jacobian_matches_finite_differences() {
    let m = ema();
    let eqs = derive_equations(&m).unwrap();
    let c = eqs.compile();
    let mut ws = c.workspace();
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let n = 6;
    for _ in 0..200 {
        let (theta, y) = random_point(&mut rng, &m);
        let mut jac = vec![0.0; n * n];
        c.jacobian_dense(0.3, &y, &theta, &[1.0], &mut jac, &mut ws);
        for j in 0..n {
            let h = 1e-4 * y[j].abs().max(1e-9);
            let (mut xp, mut xm) = (y.to_vec(), y.to_vec());
            xp[j] += h;
            xm[j] -= h;
            let (mut fp, mut fm) = (vec![0.0; n], vec![0.0; n]);
            c.rhs(0.3, &xp, &theta, &[1.0], &mut fp, &mut ws);
            c.rhs(0.3, &xm, &theta, &[1.0], &mut fm, &mut ws);
            for i in 0..n {
                let fd = (fp[i] - fm[i]) / (2.0 * h);
                let an = jac[i * n + j];
                // The nominal EMA is linear: central differences are exact up to the
                // rounding of f, of relative size 1e-16 of its largest terms, over h.
                let tol = 1e-9 * an.abs() + 1e-13 * (fp[i].abs() + fm[i].abs() + 1.0) / h;
                assert!(
                    (fd - an).abs() <= tol,
                    "J[{i}][{j}]: analytic {an} vs finite difference {fd}"
                );
            }
        }
    }
    // The sparsity pattern is exactly the coupling structure of the EMA (18 entries).
    assert_eq!(c.jac_pattern.len(), 18);
}

#[test]
fn outputs_are_the_flows_of_the_sensed_junctions() {
    let m = ema();
    let eqs = derive_equations(&m).unwrap();
    let ord = order(&eqs);
    let c = eqs.compile();
    let mut ws = c.workspace();
    let theta = m.nominal_values();
    let p = params(&m, &theta);
    let y = [0.1, 0.2, 1e-5, 0.05, 2e-6, 30.0];
    let mut x = vec![0.0; 6];
    for k in 0..6 {
        x[ord[k]] = y[k];
    }
    let mut out = vec![0.0; 4];
    c.outputs(0.0, &x, &theta, &[1.0], &mut out, &mut ws);
    let names: Vec<&str> = eqs.outputs.iter().map(|o| o.name.as_str()).collect();
    assert_eq!(names, ["i_m", "omega_m", "v_r", "v_L"]);
    let want = [y[0] / p.lw, y[1] / p.jm, y[3] / p.mr, y[5] / p.ml];
    for k in 0..4 {
        assert!(
            (out[k] - want[k]).abs() <= 1e-15 * want[k].abs(),
            "{}: {} vs {}",
            names[k],
            out[k],
            want[k]
        );
    }
}
