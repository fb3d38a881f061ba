//! Shared helpers of the simulation integration tests: model loading, the EMA's parameters
//! (Table 2, written out by hand as in the SciPy baseline `benches/baselines/ema.py`, which reads them from models/ema.bg), its linear state
//! matrices, the exact sampled solution by the matrix exponential, and conversion of bgfdi's
//! energy states to the physical coordinates `(i, w, x_cr, v_r, x_cL, v_L)`.

#![allow(dead_code)]

use bgfdi_model::Model;
use bgfdi_sim::{simulate, SimOptions, SimResult};
use nalgebra::{DMatrix, DVector};
use std::path::PathBuf;

/// The workspace root (two levels above this crate).
pub fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// Text of a model file, relative to the workspace root.
pub fn source(rel: &str) -> String {
    let path = root().join(rel);
    std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// Parse a model text, panicking with the rendered diagnostics.
pub fn parse(name: &str, src: &str) -> Model {
    bgfdi_model::parse_model(name, src).unwrap_or_else(|d| panic!("{}", d.render_plain()))
}

/// Parse a model file relative to the workspace root.
pub fn load(rel: &str) -> Model {
    parse(rel, &source(rel))
}

pub fn ema() -> Model {
    load("models/ema.bg")
}

/// Run a simulation, panicking on failure.
pub fn run(model: &Model, opts: &SimOptions) -> SimResult {
    simulate(model, opts).unwrap_or_else(|e| panic!("simulation failed: {e}"))
}

/// Default options with a fault (or none).
pub fn opts(fault: Option<&str>) -> SimOptions {
    SimOptions {
        fault: fault.map(str::to_string),
        ..Default::default()
    }
}

/// A measured sensor signal by name.
pub fn sensor<'r>(r: &'r SimResult, name: &str) -> &'r [f64] {
    let k = r
        .sensor_names
        .iter()
        .position(|n| n == name)
        .unwrap_or_else(|| panic!("no sensor `{name}` in {:?}", r.sensor_names));
    &r.sensors[k]
}

/// A true (noise- and fault-free) sensor signal by name.
pub fn sensor_true<'r>(r: &'r SimResult, name: &str) -> &'r [f64] {
    let k = r.sensor_names.iter().position(|n| n == name).unwrap();
    &r.sensors_true[k]
}

/// A state by name.
pub fn state<'r>(r: &'r SimResult, name: &str) -> &'r [f64] {
    let k = r
        .state_names
        .iter()
        .position(|n| n == name)
        .unwrap_or_else(|| panic!("no state `{name}` in {:?}", r.state_names));
    &r.states[k]
}

/// Sample index of time `t` (the samples are at `k / rate`).
pub fn idx(r: &SimResult, t: f64) -> usize {
    let rate = (r.t.len() - 1) as f64 / r.t[r.t.len() - 1];
    (t * rate).round() as usize
}

/// Largest absolute value of a slice.
pub fn max_abs(x: &[f64]) -> f64 {
    x.iter().fold(0.0f64, |m, v| m.max(v.abs()))
}

pub const PHYS_NAMES: [&str; 6] = ["i", "w", "x_cr", "v_r", "x_cL", "v_L"];

/// The EMA's parameters (Table 2 of the paper, the values of `models/ema.bg` and of
/// `P_NOM` in `ema_model.py`), written out independently of the model parser.
#[derive(Clone, Copy, Debug)]
pub struct Ema {
    pub us: f64,
    pub rw: f64,
    pub lw: f64,
    pub km: f64,
    pub jm: f64,
    pub rfm: f64,
    pub p: f64,
    pub kcr: f64,
    pub rcr: f64,
    pub mr: f64,
    pub rfr: f64,
    pub kcl: f64,
    pub rcl: f64,
    pub ml: f64,
    pub faer: f64,
}

pub const NOMINAL: Ema = Ema {
    us: 115.0,
    rw: 1.5,
    lw: 3e-3,
    km: 0.46,
    jm: 0.001279,
    rfm: 1e-3,
    p: 2.54e-3,
    kcr: 3e8,
    rcr: 1e4,
    mr: 1.0,
    rfr: 1e4,
    kcl: 3e8,
    rcl: 1e4,
    ml: 600.0,
    faer: 3e3,
};

impl Ema {
    /// Roller-screw ratio n = p / (2 pi) [m/rad].
    pub fn n(&self) -> f64 {
        self.p / (2.0 * std::f64::consts::PI)
    }

    /// Parameters after a parameter fault of Table 3 (as `FAULTS` of `ema_model.py`).
    pub fn with_fault(mut self, fault: &str) -> Ema {
        match fault {
            "open_circuit" => self.rw *= 1000.0,
            "short_circuit" => self.rw *= 0.1,
            "jamming" => self.rfr *= 1000.0,
            "disconnection" => {
                self.kcl *= 1e-6;
                self.rcl *= 1e-6;
            }
            _ => panic!("`{fault}` is not a linear parameter fault"),
        }
        self
    }

    /// `x' = A x + B [U_s, F_aer]` in the physical coordinates `(i, w, x_cr, v_r, x_cL, v_L)`,
    /// as `linear_AB` of `ema_model.py` (without backlash).
    pub fn linear_ab(&self) -> (DMatrix<f64>, DMatrix<f64>) {
        let n = self.n();
        let mut a = DMatrix::zeros(6, 6);
        a[(0, 0)] = -self.rw / self.lw;
        a[(0, 1)] = -self.km / self.lw;
        a[(1, 0)] = self.km / self.jm;
        a[(1, 1)] = (-self.rfm - n * self.rcr * n) / self.jm;
        a[(1, 2)] = -n * self.kcr / self.jm;
        a[(1, 3)] = n * self.rcr / self.jm;
        a[(2, 1)] = n;
        a[(2, 3)] = -1.0;
        a[(3, 1)] = self.rcr * n / self.mr;
        a[(3, 2)] = self.kcr / self.mr;
        a[(3, 3)] = (-self.rcr - self.rfr - self.rcl) / self.mr;
        a[(3, 4)] = -self.kcl / self.mr;
        a[(3, 5)] = self.rcl / self.mr;
        a[(4, 3)] = 1.0;
        a[(4, 5)] = -1.0;
        a[(5, 3)] = self.rcl / self.ml;
        a[(5, 4)] = self.kcl / self.ml;
        a[(5, 5)] = -self.rcl / self.ml;
        let mut b = DMatrix::zeros(6, 2);
        b[(0, 0)] = 1.0 / self.lw;
        b[(5, 1)] = -1.0 / self.ml;
        (a, b)
    }

    pub fn u(&self) -> DVector<f64> {
        DVector::from_column_slice(&[self.us, self.faer])
    }

    /// Equilibrium by solving `A x = -B u`.
    pub fn steady_state(&self) -> [f64; 6] {
        let (a, b) = self.linear_ab();
        let x = a.lu().solve(&(-(b * self.u()))).expect("A is regular");
        [x[0], x[1], x[2], x[3], x[4], x[5]]
    }

    /// Equilibrium in closed form: all velocities equal (`v_L = v_r = n w`), the coupling
    /// carries `F_aer`, the screw carries `F_aer + R_fr v_r`, the motor torque balances
    /// friction and the screw (`K_m i = R_fm w + n F_cr`), the winding `U_s = R_w i + K_m w`.
    pub fn steady_state_closed_form(&self) -> [f64; 6] {
        let n = self.n();
        let w = (self.km * self.us / self.rw - n * self.faer)
            / (self.km * self.km / self.rw + self.rfm + n * n * self.rfr);
        let i = (self.us - self.km * w) / self.rw;
        let v = n * w;
        let f_cr = self.faer + self.rfr * v;
        [i, w, f_cr / self.kcr, v, self.faer / self.kcl, v]
    }

    /// Exact one-step map for a sample period `dt` with constant inputs:
    /// `x_{k+1} = Ad x_k + bd`, from the exponential of the augmented matrix
    /// `[[A dt, B u dt], [0, 0]]`. The exponential is taken in coordinates scaled by
    /// `scale` (typical magnitudes of the states), so that the matrix is not badly scaled
    /// (`x_cr` ~ 1e-5 m next to `i` ~ 40 A).
    pub fn discretise(&self, dt: f64, scale: &[f64; 6]) -> (DMatrix<f64>, DVector<f64>) {
        let (a, b) = self.linear_ab();
        let bu = b * self.u();
        let mut m = DMatrix::zeros(7, 7);
        for r in 0..6 {
            for c in 0..6 {
                m[(r, c)] = a[(r, c)] * scale[c] / scale[r] * dt;
            }
            m[(r, 6)] = bu[r] / scale[r] * dt;
        }
        let e = m.exp();
        let mut ad = DMatrix::zeros(6, 6);
        let mut bd = DVector::zeros(6);
        for r in 0..6 {
            for c in 0..6 {
                ad[(r, c)] = e[(r, c)] * scale[r] / scale[c];
            }
            bd[r] = e[(r, 6)] * scale[r];
        }
        (ad, bd)
    }
}

/// Typical magnitudes of the physical states (the nominal equilibrium, rounded).
pub const SCALE: [f64; 6] = [40.0, 240.0, 1e-5, 0.1, 1e-5, 0.1];

/// The exact sampled solution (`simulate_exact_lti` of `ema_model.py`): from rest, the
/// inputs stepped at t = 0, the nominal parameters until `t_fault`, then the fault's.
/// Returns `x[k]` at `k / rate`, `k = 0 ..= t_end * rate`.
pub fn exact(fault: Option<&str>, t_end: f64, t_fault: f64, rate: f64) -> Vec<[f64; 6]> {
    let n_samples = (t_end * rate).round() as usize + 1;
    let k_f = (t_fault * rate).round() as usize;
    let dt = 1.0 / rate;
    let nominal = NOMINAL.discretise(dt, &SCALE);
    let faulty = fault.map(|f| NOMINAL.with_fault(f).discretise(dt, &SCALE));
    let mut out = Vec::with_capacity(n_samples);
    let mut x = DVector::<f64>::zeros(6);
    out.push([0.0; 6]);
    for k in 0..n_samples - 1 {
        let (ad, bd) = match &faulty {
            Some(f) if k >= k_f => f,
            _ => &nominal,
        };
        x = ad * &x + bd;
        out.push([x[0], x[1], x[2], x[3], x[4], x[5]]);
    }
    out
}

/// bgfdi's energy states `(lambda_w, h_m, x_cr, p_r, x_cL, p_L)` of the EMA as the
/// physical states `(i, w, x_cr, v_r, x_cL, v_L)` (no fault changes `L_w`, `J_m`, `M_r`,
/// `M_L`).
pub fn physical(r: &SimResult) -> Vec<[f64; 6]> {
    let p = NOMINAL;
    let cols = [
        (state(r, "em.lambda_w"), p.lw),
        (state(r, "em.h_m"), p.jm),
        (state(r, "mpt.x_cr"), 1.0),
        (state(r, "mpt.p_r"), p.mr),
        (state(r, "coupling.x_cL"), 1.0),
        (state(r, "load.p_L"), p.ml),
    ];
    (0..r.t.len())
        .map(|k| std::array::from_fn(|s| cols[s].0[k] / cols[s].1))
        .collect()
}

/// Per state, `max_k |x_k - ref_k| / max_k |ref_k|` over the samples `range`.
pub fn rel_errors(
    x: &[[f64; 6]],
    reference: &[[f64; 6]],
    range: std::ops::Range<usize>,
) -> [f64; 6] {
    assert_eq!(x.len(), reference.len());
    std::array::from_fn(|s| {
        let scale = reference[range.clone()]
            .iter()
            .fold(0.0f64, |m, v| m.max(v[s].abs()));
        let err = range
            .clone()
            .fold(0.0f64, |m, k| m.max((x[k][s] - reference[k][s]).abs()));
        err / scale
    })
}

pub fn fmt_errors(e: &[f64; 6]) -> String {
    PHYS_NAMES
        .iter()
        .zip(e)
        .map(|(n, v)| format!("{n} {v:.2e}"))
        .collect::<Vec<_>>()
        .join(", ")
}
