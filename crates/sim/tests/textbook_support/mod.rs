//! The harness of `textbook.rs`: a hand-written reference right-hand side integrated by
//! the classical fixed-step Runge-Kutta method (RK4), its convergence shown by step
//! halving, and the comparison of `bgfdi_sim::simulate` against it, state by state and
//! sensor by sensor, by name.
//!
//! # The reference
//!
//! RK4 with `m` equal substeps per output sample, so that every sample time (and every
//! input event, which the tests put on the sample grid) is a step boundary. Inside the
//! sample interval `[t_k, t_k+1]` the right-hand side is never evaluated at `t_k+1` itself
//! but at the float just below it: an input that steps at `t_k+1` is seen at its left
//! value until the interval ends (and at its right value from `t_k+1` on, at the start of
//! the next interval), so a step on the grid costs no accuracy.
//!
//! The first sample interval is integrated with [`FIRST_REFINE`] = 1000 times more
//! substeps: a tank draining through `k sqrt(p)` from empty has `V = Q t - c t^(3/2) + ...`
//! near t = 0, where RK4 converges only as `h^1.5`; everywhere else the solutions here are
//! smooth between the events (or, for the square-law orifice, lose smoothness where RK4's
//! error is far below the bound anyway). It costs one sample's worth of steps per 1000.
//!
//! The reference is run twice, with `m` and `2 m` substeps; the largest difference between
//! the two, relative to each state's scale (its largest magnitude over the run), must be
//! below [`RICHARDSON_BOUND`] = 1e-10. For a method of order `r` the error of the finer run
//! is `diff / (2^r - 1)`: 1/15 of the difference for RK4 on a smooth problem, at most the
//! difference itself for any method that converges at all (order >= 1, the nonsmooth
//! cases). The finer run is the reference.
//!
//! # The comparison
//!
//! Every column of the simulation (every state and every sensor) must have a reference
//! column of the same name, and every required reference column must be in the
//! simulation (dependent storage: one column of a group of alternatives, whichever
//! momentum the causality assignment keeps). Errors are `max_k |sim_k - ref_k| / scale`,
//! the scale being the column's largest reference magnitude (or a floor given by the test
//! for a column that is identically zero).
//!
//! * **tight run**: the default method at rtol 1e-10 and atol 1e-10 times the smallest
//!   state scale, each column within its `tight` bound (1e-6 unless the test says why not);
//! * **default run**: `SimOptions` with only `t_end` and `rate` set, each column within its
//!   `loose` bound (1e-3 unless the test says why not). A default run that exits OK with a
//!   trajectory further off than that is the failure this suite exists to catch; a default
//!   run that refuses (an error) is reported as a failure too.
//!
//! All failures of a case are collected and reported together (with the numbers of the
//! columns that passed), so that one run of the suite tells which features are missing.

#![allow(dead_code)]

use bgfdi_sim::{simulate, SimOptions, SimResult};

/// Largest relative difference allowed between the `m`- and `2 m`-substep reference runs.
pub const RICHARDSON_BOUND: f64 = 1e-10;
/// Default bound of the tight run.
pub const TIGHT: f64 = 1e-6;
/// Default bound of the default-options run.
pub const LOOSE: f64 = 1e-3;

/// Is a column required, or one of a group of alternatives?
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Need {
    Required,
    /// At least one column of the group must be in the simulation.
    OneOf(&'static str),
}

/// A column's value at `(t, x)`.
pub type ColFn<'a> = Box<dyn Fn(f64, &[f64]) -> f64 + 'a>;

/// A reference column: a function of the sample time and the reference state.
pub struct Col<'a> {
    pub name: &'static str,
    pub value: ColFn<'a>,
    pub floor: f64,
    pub need: Need,
    pub tight: f64,
    pub loose: f64,
}

/// A required column with the default bounds.
pub fn col<'a>(name: &'static str, f: impl Fn(f64, &[f64]) -> f64 + 'a) -> Col<'a> {
    Col {
        name,
        value: Box::new(f),
        floor: 0.0,
        need: Need::Required,
        tight: TIGHT,
        loose: LOOSE,
    }
}

/// The reference state component `i` under the simulation's state name `name`.
pub fn x<'a>(name: &'static str, i: usize) -> Col<'a> {
    col(name, move |_, x| x[i])
}

impl Col<'_> {
    /// One of a group of alternative columns (dependent storage).
    pub fn alt(mut self, group: &'static str) -> Self {
        self.need = Need::OneOf(group);
        self
    }
    /// The scale of a column that is (or may be) identically zero.
    pub fn floor(mut self, scale: f64) -> Self {
        self.floor = scale;
        self
    }
    /// Bounds other than the defaults (the test says why).
    pub fn tol(mut self, tight: f64, loose: f64) -> Self {
        self.tight = tight;
        self.loose = loose;
        self
    }
}

/// A right-hand side `dx = f(t, x)`, borrowed.
pub type RhsFn<'a> = dyn Fn(f64, &[f64], &mut [f64]) + 'a;

/// Right-hand side `dx = f(t, x)`.
pub type Rhs<'a> = Box<dyn Fn(f64, &[f64], &mut [f64]) + 'a>;

/// One textbook model and its reference.
pub struct Case<'a> {
    /// Model file, relative to the workspace root.
    pub path: &'static str,
    pub x0: Vec<f64>,
    pub rhs: Rhs<'a>,
    pub t_end: f64,
    /// Output sample rate [Hz]; input events must lie on its grid.
    pub rate: f64,
    /// RK4 substeps per sample of the coarse reference run (the fine run takes twice as
    /// many).
    pub substeps: usize,
    pub cols: Vec<Col<'a>>,
}

/// The float just below `t` (`t > 0`).
fn before(t: f64) -> f64 {
    debug_assert!(t > 0.0);
    f64::from_bits(t.to_bits() - 1)
}

/// Sample times `k / rate`, `k = 0 ..= round(t_end rate)`, computed as `simulate` does.
pub fn sample_times(t_end: f64, rate: f64) -> Vec<f64> {
    let n = (t_end * rate).round() as usize + 1;
    (0..n).map(|k| k as f64 / rate).collect()
}

/// The first sample interval takes this many times more substeps (see the module
/// documentation).
pub const FIRST_REFINE: usize = 1000;

/// Classical RK4 with `m` substeps per sample interval (`m FIRST_REFINE` in the first);
/// the states at the samples.
pub fn rk4(rhs: &RhsFn, x0: &[f64], times: &[f64], m: usize) -> Vec<Vec<f64>> {
    let n = x0.len();
    let mut x = x0.to_vec();
    let (mut k1, mut k2, mut k3, mut k4, mut tmp) = (
        vec![0.0; n],
        vec![0.0; n],
        vec![0.0; n],
        vec![0.0; n],
        vec![0.0; n],
    );
    let mut out = Vec::with_capacity(times.len());
    out.push(x.clone());
    for (k, w) in times.windows(2).enumerate() {
        let (t0, t1) = (w[0], w[1]);
        let m = if k == 0 { m * FIRST_REFINE } else { m };
        let h = (t1 - t0) / m as f64;
        let clamp = |t: f64| if t >= t1 { before(t1) } else { t };
        for j in 0..m {
            let t = t0 + j as f64 * h;
            rhs(clamp(t), &x, &mut k1);
            axpy(&mut tmp, &x, 0.5 * h, &k1);
            rhs(clamp(t + 0.5 * h), &tmp, &mut k2);
            axpy(&mut tmp, &x, 0.5 * h, &k2);
            rhs(clamp(t + 0.5 * h), &tmp, &mut k3);
            axpy(&mut tmp, &x, h, &k3);
            rhs(clamp(t + h), &tmp, &mut k4);
            for (i, xi) in x.iter_mut().enumerate() {
                *xi += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
            }
        }
        out.push(x.clone());
    }
    out
}

/// `out = x + a k`.
fn axpy(out: &mut [f64], x: &[f64], a: f64, k: &[f64]) {
    for ((o, xi), ki) in out.iter_mut().zip(x).zip(k) {
        *o = xi + a * ki;
    }
}

/// Largest magnitude of each state over a trajectory (1 where a state is identically 0).
fn state_scales(traj: &[Vec<f64>], n: usize) -> Vec<f64> {
    (0..n)
        .map(|i| {
            let s = traj.iter().fold(0.0f64, |m, x| m.max(x[i].abs()));
            if s > 0.0 {
                s
            } else {
                1.0
            }
        })
        .collect()
}

/// The converged reference: the fine run, its columns, and the Richardson figure.
pub struct Reference {
    pub times: Vec<f64>,
    pub traj: Vec<Vec<f64>>,
    pub state_scales: Vec<f64>,
    /// `max |x_m - x_2m| / scale` over samples and states.
    pub richardson: f64,
}

pub fn reference(case: &Case) -> Reference {
    let times = sample_times(case.t_end, case.rate);
    let n = case.x0.len();
    let coarse = rk4(&case.rhs, &case.x0, &times, case.substeps);
    let fine = rk4(&case.rhs, &case.x0, &times, 2 * case.substeps);
    let scales = state_scales(&fine, n);
    let mut richardson = 0.0f64;
    for (a, b) in coarse.iter().zip(&fine) {
        for (i, ((ai, bi), si)) in a.iter().zip(b).zip(&scales).enumerate() {
            assert!(
                bi.is_finite(),
                "{}: reference state {i} not finite",
                case.path
            );
            richardson = richardson.max((ai - bi).abs() / si);
        }
    }
    Reference {
        times,
        traj: fine,
        state_scales: scales,
        richardson,
    }
}

/// Compare one simulation with the reference columns; failures are pushed to `fail`.
fn compare_run(
    what: &str,
    case: &Case,
    r: &SimResult,
    cols: &[(Vec<f64>, f64)],
    bound: impl Fn(&Col) -> f64,
    fail: &mut Vec<String>,
    report: &mut Vec<String>,
) {
    if r.t.len() != cols.first().map_or(r.t.len(), |c| c.0.len()) {
        fail.push(format!(
            "{what}: {} samples, the reference has {}",
            r.t.len(),
            cols[0].0.len()
        ));
        return;
    }
    for name in r.state_names.iter().chain(&r.sensor_names) {
        if !case.cols.iter().any(|c| c.name == name) {
            fail.push(format!(
                "{what}: column `{name}` of the simulation has no reference"
            ));
        }
    }
    let mut groups: Vec<(&str, bool)> = Vec::new();
    for (c, (reference, scale)) in case.cols.iter().zip(cols) {
        let sim = r.column(c.name);
        if let Need::OneOf(g) = c.need {
            match groups.iter_mut().find(|(n, _)| *n == g) {
                Some(e) => e.1 |= sim.is_some(),
                None => groups.push((g, sim.is_some())),
            }
        }
        let Some(sim) = sim else {
            if c.need == Need::Required {
                fail.push(format!(
                    "{what}: no column `{}` in the simulation (states {:?}, sensors {:?})",
                    c.name, r.state_names, r.sensor_names
                ));
            }
            continue;
        };
        let (mut err, mut at) = (0.0f64, 0usize);
        for (k, (s, v)) in sim.iter().zip(reference).enumerate() {
            let e = (s - v).abs() / scale;
            // NaN counts as an infinite error.
            if e > err || e.is_nan() {
                err = if e.is_nan() { f64::INFINITY } else { e };
                at = k;
            }
        }
        let b = bound(c);
        report.push(format!(
            "{what} {} {err:.2e} (bound {b:.0e}, scale {scale:.3e}{})",
            c.name,
            if err > 0.0 {
                format!(", worst at t = {}", r.t[at])
            } else {
                String::new()
            }
        ));
        // NaN fails too.
        if err.is_nan() || err > b {
            fail.push(format!(
                "{what}: `{}` off by {err:.3e} of its scale {scale:.3e} at t = {} (sim {:e}, reference {:e}; bound {b:e})",
                c.name, r.t[at], sim[at], reference[at]
            ));
        }
    }
    for (g, present) in groups {
        if !present {
            fail.push(format!(
                "{what}: none of the alternative columns `{g}` in the simulation (states {:?})",
                r.state_names
            ));
        }
    }
}

/// The whole check of one case: reference convergence, tight run, default run. Panics
/// with every failure found.
pub fn check(case: Case) {
    let model = super::common::load(case.path);
    let reference = reference(&case);
    let mut fail = Vec::new();
    let mut report = vec![format!(
        "reference: RK4, {} and {} substeps per sample, max |x_m - x_2m| / scale = {:.2e}",
        case.substeps,
        2 * case.substeps,
        reference.richardson
    )];
    assert!(
        reference.richardson <= RICHARDSON_BOUND,
        "{}: the reference itself is not converged: step halving changes it by {:e} of a state's scale",
        case.path,
        reference.richardson
    );
    let cols: Vec<(Vec<f64>, f64)> = case
        .cols
        .iter()
        .map(|c| {
            let v: Vec<f64> = reference
                .times
                .iter()
                .zip(&reference.traj)
                .map(|(t, x)| (c.value)(*t, x))
                .collect();
            let scale = v.iter().fold(c.floor, |m, y| m.max(y.abs()));
            assert!(
                scale > 0.0,
                "{}: column `{}` is identically zero: give it a floor",
                case.path,
                c.name
            );
            (v, scale)
        })
        .collect();
    let min_scale = reference
        .state_scales
        .iter()
        .copied()
        .fold(f64::INFINITY, f64::min);
    let atol = if min_scale.is_finite() {
        1e-10 * min_scale
    } else {
        1e-12
    };
    let tight = SimOptions {
        t_end: case.t_end,
        rate: case.rate,
        rtol: 1e-10,
        atol,
        ..Default::default()
    };
    match simulate(&model, &tight) {
        Ok(r) => {
            report.push(format!(
                "tight run (rtol 1e-10, atol {atol:.1e}): {} steps",
                r.stats.steps
            ));
            compare_run(
                "tight",
                &case,
                &r,
                &cols,
                |c| c.tight,
                &mut fail,
                &mut report,
            );
        }
        Err(e) => fail.push(format!(
            "tight run (rtol 1e-10, atol {atol:e}) refused: {e}"
        )),
    }
    let default = SimOptions {
        t_end: case.t_end,
        rate: case.rate,
        ..Default::default()
    };
    match simulate(&model, &default) {
        Ok(r) => {
            report.push(format!("default run: {} steps", r.stats.steps));
            compare_run(
                "default",
                &case,
                &r,
                &cols,
                |c| c.loose,
                &mut fail,
                &mut report,
            );
        }
        Err(e) => fail.push(format!("default run refused: {e}")),
    }
    eprintln!("{}:\n  {}", case.path, report.join("\n  "));
    if !fail.is_empty() {
        panic!(
            "{}: {} failure(s):\n  {}",
            case.path,
            fail.len(),
            fail.join("\n  ")
        );
    }
}

/// `step(t0)`: 0 before `t0`, 1 from `t0` on.
pub fn step(t0: f64, t: f64) -> f64 {
    if t >= t0 {
        1.0
    } else {
        0.0
    }
}

/// `sign(x)` as bgfdi's: -1, 0 or 1 (`f64::signum` gives 1 at +0).
pub fn sign(x: f64) -> f64 {
    if x > 0.0 {
        1.0
    } else if x < 0.0 {
        -1.0
    } else {
        0.0
    }
}

/// `table(...)`: piecewise linear through the points, constant outside.
pub fn table(points: &[(f64, f64)], t: f64) -> f64 {
    let (first, last) = (points[0], points[points.len() - 1]);
    if t <= first.0 {
        return first.1;
    }
    if t >= last.0 {
        return last.1;
    }
    for w in points.windows(2) {
        let ((t0, v0), (t1, v1)) = (w[0], w[1]);
        if t <= t1 {
            return v0 + (v1 - v0) * (t - t0) / (t1 - t0);
        }
    }
    unreachable!()
}
