//! Numerical residuals from measured samples: a streaming pass, one sample at a time, with no
//! allocation per sample.
//!
//! Every signal that enters a relation — each measured signal and each known input — passes
//! through the **same** second-order state-variable filter
//!
//! $$ H(s) = \frac{\omega_c^2}{s^2 + 2\zeta\omega_c s + \omega_c^2} $$
//!
//! whose two states are `H y` and `s H y`. Because every term of a (linear) relation is
//! filtered by the same `H`, the filtered relation is exactly `H` applied to the true
//! residual: noise above `ω_c` is attenuated, derivatives are never taken of raw samples,
//! and no junction's fast dynamics leak into its neighbours' residuals. The filter is
//! discretised exactly for inputs linear between samples (first-order hold).
//!
//! States that stay integral in the DBG (a compliance between two measured velocities)
//! are integrated (trapezoid) from filtered signals; a relation that uses one is evaluated
//! in **moving-window form** `r(t) - r(t - W)`: the unknown initial state cancels and the
//! integrated noise is bounded by the window instead of growing as a random walk.

use crate::dbg::CompiledDbg;
use nalgebra::{Matrix4, Vector2};

/// Settings of the residual generator (they are part of a thresholds file: thresholds are
/// only valid for the settings they were calibrated with).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ResidualSettings {
    /// Filter cut-off frequency [Hz].
    pub filter_hz: f64,
    /// Filter damping ratio.
    pub damping: f64,
    /// Window of the moving-window form [s].
    pub window_s: f64,
}

impl Default for ResidualSettings {
    fn default() -> Self {
        ResidualSettings {
            filter_hz: 100.0,
            damping: std::f64::consts::FRAC_1_SQRT_2,
            window_s: 0.05,
        }
    }
}

impl ResidualSettings {
    /// Warm-up after the start of a record: five filter time constants plus one window.
    /// Alarms are not raised during it.
    pub fn warmup_s(&self) -> f64 {
        5.0 / (2.0 * std::f64::consts::PI * self.filter_hz * self.damping) + self.window_s
    }

    /// The filter's group delay at low frequency, `2ζ/ω_c` — the detection delay it costs.
    pub fn filter_delay_s(&self) -> f64 {
        2.0 * self.damping / (2.0 * std::f64::consts::PI * self.filter_hz)
    }

    /// Smallest sample rate the filter supports: the cut-off must stay below a tenth of the
    /// Nyquist frequency.
    pub fn min_rate_hz(&self) -> f64 {
        20.0 * self.filter_hz
    }

    /// Largest sample rate the moving window supports: it holds at most
    /// [`MAX_WINDOW_SAMPLES`] samples per residual (21 MHz for the default 50 ms window).
    pub fn max_rate_hz(&self) -> f64 {
        MAX_WINDOW_SAMPLES as f64 / self.window_s
    }
}

/// Most samples the moving window of one residual holds (8 MiB of `f64` per windowed
/// residual; relations without integrated states have no window).
pub const MAX_WINDOW_SAMPLES: usize = 1 << 20;

/// The discrete state-variable filter (first-order-hold exact discretisation).
#[derive(Clone, Copy, Debug)]
struct Svf {
    phi: [[f64; 2]; 2],
    g0: [f64; 2],
    g1: [f64; 2],
}

impl Svf {
    fn new(settings: &ResidualSettings, h: f64) -> Svf {
        let w = 2.0 * std::f64::consts::PI * settings.filter_hz;
        let z = settings.damping;
        // Augmented matrix [[A h, B h, 0], [0, 0, 1], [0, 0, 0]] (states z1, z2, u, du/h).
        let mut m = Matrix4::<f64>::zeros();
        m[(0, 1)] = h;
        m[(1, 0)] = -w * w * h;
        m[(1, 1)] = -2.0 * z * w * h;
        m[(1, 2)] = w * w * h;
        m[(2, 3)] = 1.0;
        let e = m.exp();
        // z[k+1] = Φ z[k] + Γa u[k] + Γb (u[k+1] - u[k])
        let phi = [[e[(0, 0)], e[(0, 1)]], [e[(1, 0)], e[(1, 1)]]];
        let ga = [e[(0, 2)], e[(1, 2)]];
        let gb = [e[(0, 3)], e[(1, 3)]];
        Svf {
            phi,
            g0: [ga[0] - gb[0], ga[1] - gb[1]],
            g1: gb,
        }
    }

    #[inline]
    fn step(&self, z: &mut Vector2<f64>, u0: f64, u1: f64) {
        let a = self.phi[0][0] * z[0] + self.phi[0][1] * z[1] + self.g0[0] * u0 + self.g1[0] * u1;
        let b = self.phi[1][0] * z[0] + self.phi[1][1] * z[1] + self.g0[1] * u0 + self.g1[1] * u1;
        z[0] = a;
        z[1] = b;
    }
}

/// Streaming residual generator: feed it samples with [`ResidualGenerator::push`].
///
/// ```
/// # let src = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../../models/ema.bg")).unwrap();
/// # let model = bgfdi_model::parse_model("ema.bg", &src).unwrap();
/// use bgfdi_diagnosis::{DiagnosticBondGraph, ResidualGenerator, ResidualSettings};
/// let dbg = DiagnosticBondGraph::derive(&model).unwrap();
/// let mut gen = ResidualGenerator::new(&dbg.compile(&model), &model.nominal_values(), &ResidualSettings::default(), 1e-4);
/// let mut r = vec![0.0; 4];
/// // At rest with no input: every residual is zero.
/// gen.push(0.0, &[0.0; 4], &[0.0], &mut r);
/// assert!(r.iter().all(|v| *v == 0.0));
/// ```
pub struct ResidualGenerator {
    c: CompiledDbg,
    theta: Vec<f64>,
    svf: Svf,
    h: f64,
    started: bool,
    /// Filter states per measured signal, then per input signal.
    z: Vec<Vector2<f64>>,
    prev_raw: Vec<f64>,
    q: Vec<f64>,
    rate_prev: Vec<f64>,
    inputs: Vec<f64>,
    regs_res: Vec<f64>,
    regs_rate: Vec<f64>,
    block: Option<bgfdi_equations::BlockScratch>,
    /// The first failed solve of the DBG's unknowns: (time, why).
    failure: Option<(f64, String)>,
    raw: Vec<f64>,
    rate: Vec<f64>,
    /// Ring buffers of the raw residuals for the moving-window form, one per windowed
    /// residual (`slot[k]`): relations without integrated states need none.
    ring: Vec<f64>,
    slot: Vec<Option<usize>>,
    window: usize,
    pos: usize,
    filled: usize,
    first_raw: Vec<f64>,
}

impl ResidualGenerator {
    /// A generator for samples `h` seconds apart with parameter values `theta` (the model's
    /// nominal values: the DBG is the fault-free reference).
    pub fn new(
        c: &CompiledDbg,
        theta: &[f64],
        settings: &ResidualSettings,
        h: f64,
    ) -> ResidualGenerator {
        let ns = c.n_sensors;
        let nsig = c.n_signals;
        // Capped: records faster than `settings.max_rate_hz()` are refused by the reader,
        // and a generator built for a smaller `h` must not try to allocate an endless ring.
        let window = ((settings.window_s / h)
            .round()
            .clamp(1.0, MAX_WINDOW_SAMPLES as f64) as usize)
            .max(1);
        ResidualGenerator {
            theta: theta.to_vec(),
            svf: Svf::new(settings, h),
            h,
            started: false,
            z: vec![Vector2::zeros(); ns + nsig],
            prev_raw: vec![0.0; ns + nsig],
            q: vec![0.0; c.n_integral],
            rate_prev: vec![0.0; c.n_integral],
            inputs: vec![0.0; c.n_inputs()],
            regs_res: c.residuals.registers(),
            regs_rate: c.rates.registers(),
            block: c.block.as_ref().map(|b| b.scratch()),
            failure: None,
            raw: vec![0.0; ns],
            rate: vec![0.0; c.n_integral],
            ring: vec![0.0; window * c.windowed.iter().filter(|w| **w).count()],
            slot: c
                .windowed
                .iter()
                .scan(0, |next, &w| {
                    Some(w.then(|| {
                        *next += 1;
                        *next - 1
                    }))
                })
                .collect(),
            window,
            pos: 0,
            filled: 0,
            first_raw: vec![0.0; ns],
            c: c.clone(),
        }
    }

    /// Number of residuals.
    pub fn len(&self) -> usize {
        self.c.n_sensors
    }

    /// True when there is no residual.
    pub fn is_empty(&self) -> bool {
        self.c.n_sensors == 0
    }

    /// The first failed solve of the DBG's numeric unknowns since the generator was made
    /// or reset: its time and why (their residuals are NaN from there).
    pub fn failure(&self) -> Option<&(f64, String)> {
        self.failure.as_ref()
    }

    /// Start again from an empty history (a new record).
    pub fn reset(&mut self) {
        self.started = false;
        self.q.iter_mut().for_each(|v| *v = 0.0);
        self.rate_prev.iter_mut().for_each(|v| *v = 0.0);
        self.pos = 0;
        self.filled = 0;
        self.failure = None;
    }

    /// Feed one sample: time `t`, measured values `y` (sensor order), input signal values
    /// `u` (model signal order). Writes the residuals into `out`.
    pub fn push(&mut self, t: f64, y: &[f64], u: &[f64], out: &mut [f64]) {
        let ns = self.c.n_sensors;
        let nsig = self.c.n_signals;
        let nq = self.c.n_integral;
        let np = self.c.n_params;
        // 1. Filters.
        for k in 0..ns + nsig {
            let v = if k < ns { y[k] } else { u[k - ns] };
            if self.started {
                self.svf.step(&mut self.z[k], self.prev_raw[k], v);
            } else {
                self.z[k] = Vector2::new(v, 0.0);
            }
            self.prev_raw[k] = v;
        }
        // 2. Inputs of the tapes: [t, y, dy, q, θ, u, du].
        let inp = &mut self.inputs;
        inp[0] = t;
        for k in 0..ns {
            inp[1 + k] = self.z[k][0];
            inp[1 + ns + k] = self.z[k][1];
        }
        let base_theta = 1 + 2 * ns + nq;
        inp[base_theta..base_theta + np].copy_from_slice(&self.theta);
        for j in 0..nsig {
            inp[base_theta + np + j] = self.z[ns + j][0];
            inp[base_theta + np + nsig + j] = self.z[ns + j][1];
        }
        // 3. Integrated states: trapezoid on their rates.
        if nq > 0 {
            inp[1 + 2 * ns..1 + 2 * ns + nq].copy_from_slice(&self.q);
            if let (Some(b), Some(s)) = (&self.c.block, &mut self.block) {
                if !b.solve(inp, s) && self.failure.is_none() {
                    self.failure = Some((t, s.failure().unwrap_or_default()));
                }
            }
            self.c.rates.eval(inp, &mut self.regs_rate, &mut self.rate);
            if self.started {
                for i in 0..nq {
                    self.q[i] += 0.5 * self.h * (self.rate_prev[i] + self.rate[i]);
                }
            }
            self.rate_prev.copy_from_slice(&self.rate);
            inp[1 + 2 * ns..1 + 2 * ns + nq].copy_from_slice(&self.q);
        }
        // 4. Residuals, moving-window form where a relation integrates.
        if let (Some(b), Some(s)) = (&self.c.block, &mut self.block) {
            if !b.solve(inp, s) && self.failure.is_none() {
                self.failure = Some((t, s.failure().unwrap_or_default()));
            }
        }
        self.c
            .residuals
            .eval(inp, &mut self.regs_res, &mut self.raw);
        if !self.started {
            self.first_raw.copy_from_slice(&self.raw);
        }
        let w = self.window;
        for (k, o) in out.iter_mut().enumerate().take(ns) {
            let r = self.raw[k];
            *o = match self.slot[k] {
                Some(sl) => {
                    let old = if self.filled >= w {
                        self.ring[sl * w + self.pos]
                    } else {
                        self.first_raw[k]
                    };
                    self.ring[sl * w + self.pos] = r;
                    r - old
                }
                None => r,
            };
        }
        self.pos = (self.pos + 1) % w;
        self.filled = (self.filled + 1).min(w);
        self.started = true;
    }
}

/// Residuals of a whole record, `out[k][i]` for residual `k` at sample `i`.
pub fn residuals_of_record(
    generator: &mut ResidualGenerator,
    t: &[f64],
    y: &[Vec<f64>],
    u_of_t: &dyn Fn(f64, &mut [f64]),
    n_signals: usize,
) -> Vec<Vec<f64>> {
    let ns = y.len();
    let mut out: Vec<Vec<f64>> = (0..ns).map(|_| Vec::with_capacity(t.len())).collect();
    let mut yy = vec![0.0; ns];
    let mut uu = vec![0.0; n_signals];
    let mut rr = vec![0.0; ns];
    generator.reset();
    for (i, &ti) in t.iter().enumerate() {
        for k in 0..ns {
            yy[k] = y[k][i];
        }
        u_of_t(ti, &mut uu);
        generator.push(ti, &yy, &uu, &mut rr);
        for k in 0..ns {
            out[k].push(rr[k]);
        }
    }
    out
}

/// A residual that is not a finite number: never passed on as a value.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("residual `{residual}` is {what} at t = {time} s (sample {sample}): {cause}")]
pub struct ResidualError {
    pub residual: String,
    pub time: f64,
    pub sample: usize,
    pub what: &'static str,
    pub cause: String,
}
