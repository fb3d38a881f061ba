//! Sensor-bias fault modes of the EMA (`bias_i_m`, `bias_omega_m`, `bias_v_r`, `bias_v_L` in
//! models/ema.bg) and the study of their numerical detectability (docs/sensor-bias.md).
//!
//! * `shipped_bias_faults_give_their_signature` (fast): each shipped bias fault gives the
//!   signature the FSM predicts for its sensor, and the sensor is a candidate, for seeds 1..=5.
//! * `bias_detectability_study` (`#[ignore]`, release mode, a few minutes): per sensor, the
//!   smallest bias, as a fraction of the sensor's nominal steady value, whose coherence vector
//!   equals the sensor's FSM signature in at least 99 of 100 seeds, and the residual of the
//!   signature that fails first at smaller biases. Run it with
//!   `cargo test -p bgfdi-diagnosis --release --test sensor_bias -- --ignored --nocapture`.

use bgfdi_diagnosis::{
    calibrate, excursions, CalibrationOptions, Diagnoser, ResidualSettings, Thresholds,
};
use rayon::prelude::*;

const SENSORS: [&str; 4] = ["i_m", "omega_m", "v_r", "v_L"];
/// Run length and sample rate of the campaigns (those of `CampaignOptions::default()`).
const T_END: f64 = 2.0;
const RATE: f64 = 10_000.0;
const NOISE: f64 = 0.01;

fn ema_src() -> String {
    std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../../models/ema.bg"))
        .expect("models/ema.bg")
}

fn diagnoser(src: &str) -> Diagnoser {
    let model = bgfdi_model::parse_model("ema.bg", src)
        .unwrap_or_else(|e| panic!("the EMA model does not parse: {e:?}"));
    Diagnoser::new(&model, src, ResidualSettings::default()).expect("the EMA has a DBG")
}

/// Thresholds calibrated as `bgfdi calibrate` does by default (20 fault-free runs, noise
/// 0.01, seeds from 1 000 000).
fn thresholds(d: &Diagnoser) -> Thresholds {
    calibrate(d, &CalibrationOptions::default(), &|| {}).expect("calibration runs")
}

/// The FSM signature of a sensor.
fn signature(d: &Diagnoser, sensor: &str) -> Vec<u8> {
    d.fsm
        .component(sensor)
        .unwrap_or_else(|| panic!("sensor {sensor} is in the FSM"))
        .signature
        .clone()
}

#[test]
fn shipped_bias_faults_give_their_signature() {
    let src = ema_src();
    let d = diagnoser(&src);
    let th = thresholds(&d);
    th.check(&d).expect("thresholds fit the model");
    let jobs: Vec<(&str, u64)> = SENSORS
        .iter()
        .flat_map(|s| (1..=5u64).map(move |seed| (*s, seed)))
        .collect();
    let failures: Vec<String> = jobs
        .par_iter()
        .filter_map(|&(sensor, seed)| {
            let fault = format!("bias_{sensor}");
            assert!(
                d.model.fault(&fault).is_some(),
                "models/ema.bg has the fault mode {fault}"
            );
            assert_eq!(d.fault_components(&fault), [sensor]);
            let run = d
                .simulate(Some(&fault), NOISE, seed, T_END, RATE)
                .expect("simulation");
            let (_, dec) = d.evaluate(&run.t, &run.sensors, &th).unwrap();
            let sig = signature(&d, sensor);
            let mut why = Vec::new();
            if dec.coherence != sig {
                why.push(format!("coherence {:?}, signature {sig:?}", dec.coherence));
            }
            if !dec.candidates.iter().any(|c| c == sensor) {
                why.push(format!("candidates {:?} lack {sensor}", dec.candidates));
            }
            match dec.detection_time {
                Some(td) if td >= 1.0 => {}
                other => why.push(format!("detection time {other:?}, the fault is at 1 s")),
            }
            (!why.is_empty()).then(|| format!("{fault}, seed {seed}: {}", why.join("; ")))
        })
        .collect();
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

/// Nominal steady values of the sensors: the noise-free fault-free run at its end.
fn nominal(d: &Diagnoser) -> Vec<f64> {
    let run = d.simulate(None, 0.0, 0, T_END, RATE).expect("nominal run");
    run.sensors_true
        .iter()
        .map(|c| *c.last().expect("samples"))
        .collect()
}

/// The EMA with one extra fault mode `study_bias`: `sensor` biased by `bias` from t = 1 s.
fn biased(src: &str, sensor: &str, bias: f64) -> Diagnoser {
    let text = format!("{src}\nfault study_bias at 1 {{\n  sensor {sensor} bias {bias:e}\n}}\n");
    diagnoser(&text)
}

/// Seeds per bias level, and how many of them must give the full signature.
const SEEDS: u64 = 100;
const REQUIRED: usize = 99;
/// Bias levels of the sweep, as fractions of the sensor's nominal steady value.
const GRID: [f64; 13] = [
    0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0,
];
/// Bisection stops when the bracket is narrower than this fraction of its upper end.
const REL_TOL: f64 = 0.01;

/// What `SEEDS` seeds of one bias level gave.
#[derive(Clone)]
struct Level {
    /// Seeds whose coherence vector equals the sensor's signature.
    full: usize,
    /// Per residual, the seeds in which it alarmed.
    alarms: Vec<usize>,
    /// The most frequent coherence vector that is not the signature, and its count.
    wrong: Option<(Vec<u8>, usize)>,
}

/// The sweep of one sensor: levels evaluated so far, by fraction.
struct Sweep<'a> {
    src: &'a str,
    th: &'a Thresholds,
    sensor: &'a str,
    y0: f64,
    sig: Vec<u8>,
    levels: Vec<(f64, Level)>,
}

impl Sweep<'_> {
    fn at(&mut self, frac: f64) -> Level {
        if let Some((_, l)) = self.levels.iter().find(|(f, _)| *f == frac) {
            return l.clone();
        }
        let d = biased(self.src, self.sensor, frac * self.y0);
        let (th, sig) = (self.th, &self.sig);
        let coh: Vec<Vec<u8>> = (1..=SEEDS)
            .into_par_iter()
            .map(|seed| {
                let run = d
                    .simulate(Some("study_bias"), NOISE, seed, T_END, RATE)
                    .expect("simulation");
                d.evaluate(&run.t, &run.sensors, th).unwrap().1.coherence
            })
            .collect();
        let mut alarms = vec![0; sig.len()];
        for c in &coh {
            for (a, v) in alarms.iter_mut().zip(c) {
                *a += *v as usize;
            }
        }
        let mut wrong: Vec<(Vec<u8>, usize)> = Vec::new();
        for c in coh.iter().filter(|c| *c != sig) {
            match wrong.iter_mut().find(|(w, _)| w == c) {
                Some((_, n)) => *n += 1,
                None => wrong.push((c.clone(), 1)),
            }
        }
        let l = Level {
            full: coh.iter().filter(|c| *c == sig).count(),
            alarms,
            wrong: wrong.into_iter().max_by_key(|(_, n)| *n),
        };
        self.levels.push((frac, l.clone()));
        l
    }

    /// Smallest fraction meeting `ok`: the first grid level that does, then bisection down
    /// to `REL_TOL` against the grid level below it. `None` when no grid level does.
    fn smallest(&mut self, ok: &dyn Fn(&Level) -> bool) -> Option<f64> {
        let mut lo = 0.0;
        let mut hi = None;
        for f in GRID {
            if ok(&self.at(f)) {
                hi = Some(f);
                break;
            }
            lo = f;
        }
        let mut hi = hi?;
        while hi - lo > REL_TOL * hi {
            // Bisect geometrically while the bracket spans a factor of more than two.
            let mid = if lo > 0.0 && hi / lo > 2.0 {
                (lo * hi).sqrt()
            } else {
                0.5 * (lo + hi)
            };
            if ok(&self.at(mid)) {
                hi = mid;
            } else {
                lo = mid;
            }
        }
        Some(hi)
    }
}

/// Largest |r_biased - r_nominal| after the fault time, per residual, for a bias of one
/// nominal value, noise-free: the residuals' response to the bias alone (the true signals
/// of a sensor fault are the nominal ones). Whole response, and what is left once 0.2 s
/// have passed (an observer-corrected residual forgets a constant offset with its time constant).
fn response(src: &str, r0: &[Vec<f64>], sensor: &str, bias: f64) -> (Vec<f64>, Vec<f64>) {
    let d = biased(src, sensor, bias);
    let run = d
        .simulate(Some("study_bias"), 0.0, 0, T_END, RATE)
        .expect("simulation");
    let r = d.residuals(&run.t, &run.sensors).unwrap();
    let peak = |lo: f64| -> Vec<f64> {
        r.iter()
            .zip(r0)
            .map(|(rk, r0k)| {
                (0..run.t.len())
                    .filter(|&i| run.t[i] >= lo)
                    .map(|i| (rk[i] - r0k[i]).abs())
                    .fold(0.0, f64::max)
            })
            .collect()
    };
    (peak(1.0), peak(1.2))
}

fn pct(f: f64) -> String {
    format!("{:.3} %", 100.0 * f)
}

#[test]
#[ignore = "study: run in release mode with --ignored --nocapture (a few minutes)"]
fn bias_detectability_study() {
    let started = std::time::Instant::now();
    let src = ema_src();
    let d = diagnoser(&src);
    let th = thresholds(&d);
    let thr: Vec<f64> = th.residuals.iter().map(|r| r.threshold).collect();
    let y0 = nominal(&d);
    let names: Vec<&str> = d.dbg.residuals.iter().map(|r| r.name.as_str()).collect();
    let nominal_run = d.simulate(None, 0.0, 0, T_END, RATE).expect("nominal run");
    let r0 = d.residuals(&nominal_run.t, &nominal_run.sensors).unwrap();
    println!("thresholds: {}", th.rule);
    for r in &th.residuals {
        println!("  {:<10} {:.4e}", r.name, r.threshold);
    }
    // What sets each threshold: the largest fault-free excursion over the calibration seeds
    // with the noise of one sensor only (the other signals noise-free), and with none.
    let cal = CalibrationOptions::default();
    let mut exc = vec![vec![0.0f64; names.len()]; SENSORS.len() + 1];
    for i in 0..cal.runs as u64 {
        let run = d
            .simulate(None, cal.noise, cal.seed0 + i, cal.t_end, cal.rate)
            .expect("calibration run");
        for (src_k, e) in exc.iter_mut().enumerate() {
            let mut y = run.sensors_true.clone();
            if src_k < SENSORS.len() {
                y[src_k] = run.sensors[src_k].clone();
            }
            let r = d.residuals(&run.t, &y).unwrap();
            for (a, b) in e.iter_mut().zip(excursions(&run.t, &r, &d.blanking(0.0))) {
                *a = a.max(b);
            }
        }
    }
    println!(
        "largest fault-free excursion over the {} calibration seeds, noise on one sensor only:",
        cal.runs
    );
    println!(
        "  {:<10} {:>11} {}{:>11}",
        "residual",
        "threshold",
        SENSORS
            .iter()
            .map(|s| format!("{s:>11}"))
            .collect::<String>(),
        "no noise"
    );
    for (j, n) in names.iter().enumerate() {
        println!(
            "  {n:<10} {:>11.4e} {}",
            thr[j],
            exc.iter()
                .map(|e| format!("{:>11.4e}", e[j]))
                .collect::<String>()
        );
    }
    println!(
        "criterion: coherence vector == FSM signature of the sensor in >= {REQUIRED} of {SEEDS} seeds (1..={SEEDS}), noise {NOISE}, bias from t = 1 s"
    );
    let mut summary = Vec::new();
    for (k, &sensor) in SENSORS.iter().enumerate() {
        let sig = signature(&d, sensor);
        let in_sig: Vec<usize> = (0..sig.len()).filter(|&j| sig[j] == 1).collect();
        println!(
            "\n== {sensor}: nominal {:.4e}, signature {sig:?} ({})",
            y0[k],
            in_sig
                .iter()
                .map(|&j| names[j])
                .collect::<Vec<_>>()
                .join(", ")
        );
        // Noise-free response to a bias of one nominal value, and the fraction at which it
        // would just reach the threshold.
        let (all, late) = response(&src, &r0, sensor, y0[k]);
        for &j in &in_sig {
            println!(
                "  {:<10} response per nominal value: peak {:.4e}, after 0.2 s {:.4e}; threshold/peak = {}",
                names[j],
                all[j],
                late[j],
                pct(thr[j] / all[j])
            );
        }
        let mut sw = Sweep {
            src: &src,
            th: &th,
            sensor,
            y0: y0[k],
            sig: sig.clone(),
            levels: Vec::new(),
        };
        let full = sw
            .smallest(&|l: &Level| l.full >= REQUIRED)
            .unwrap_or_else(|| {
                panic!(
                    "{sensor}: no bias up to {} gives the full signature",
                    GRID[12]
                )
            });
        let per_res: Vec<(usize, f64)> = in_sig
            .iter()
            .map(|&j| {
                let f = sw
                    .smallest(&|l: &Level| l.alarms[j] >= REQUIRED)
                    .unwrap_or_else(|| panic!("{sensor}: {} never alarms", names[j]));
                (j, f)
            })
            .collect();
        let mut levels = sw.levels.clone();
        levels.sort_by(|a, b| a.0.total_cmp(&b.0));
        println!(
            "  {:>10}  {:>8}  {}  most frequent other coherence (seeds): its candidates",
            "bias",
            "full",
            names.iter().map(|n| format!("{n:>10}")).collect::<String>()
        );
        for (f, l) in &levels {
            println!(
                "  {:>10}  {:>4}/{SEEDS}  {}  {}",
                pct(*f),
                l.full,
                l.alarms
                    .iter()
                    .map(|a| format!("{a:>10}"))
                    .collect::<String>(),
                match &l.wrong {
                    Some((c, n)) => format!("{c:?} ({n}): {:?}", d.fsm.candidates(c)),
                    None => "-".into(),
                }
            );
        }
        // The sweep is monotone above the level found: every grid level above passes.
        for (f, l) in &levels {
            if *f >= full {
                assert!(
                    l.full >= REQUIRED,
                    "{sensor}: {} passes but {} gives {}/{SEEDS}",
                    pct(full),
                    pct(*f),
                    l.full
                );
            }
        }
        let (weak, weak_f) = per_res
            .iter()
            .copied()
            .max_by(|a, b| a.1.total_cmp(&b.1))
            .expect("a signature with residuals");
        for (j, f) in &per_res {
            println!(
                "  {:<10} alarms in >= {REQUIRED}/{SEEDS} from {} ({:.4e})",
                names[*j],
                pct(*f),
                f * y0[k]
            );
        }
        println!(
            "  full signature in >= {REQUIRED}/{SEEDS} from {} of nominal = {:.4e}; weak residual {} (from {})",
            pct(full),
            full * y0[k],
            names[weak],
            pct(weak_f)
        );
        summary.push((
            sensor,
            sig,
            full,
            full * y0[k],
            names[weak],
            weak_f,
            levels.len(),
        ));
    }
    println!("\n| sensor | signature | smallest bias for {REQUIRED}/{SEEDS} (fraction of nominal) | absolute | weak residual (its own {REQUIRED}/{SEEDS} level) | levels run |");
    println!("|---|---|---|---|---|---|");
    for (s, sig, f, a, w, wf, n) in &summary {
        println!(
            "| {s} | {sig:?} | {} | {a:.4e} | {w} ({}) | {n} |",
            pct(*f),
            pct(*wf)
        );
    }
    // The shipped fault modes, over the same 100 seeds.
    println!();
    for (k, &sensor) in SENSORS.iter().enumerate() {
        let fault = format!("bias_{sensor}");
        let sig = signature(&d, sensor);
        let bias = d
            .model
            .fault(&fault)
            .and_then(|f| {
                f.changes.iter().find_map(|c| match c {
                    bgfdi_model::FaultChange::Sensor {
                        fault: bgfdi_model::SensorFault::Bias(b),
                        ..
                    } => Some(*b),
                    _ => None,
                })
            })
            .unwrap_or_else(|| panic!("models/ema.bg has a bias fault {fault}"));
        let ok = (1..=SEEDS)
            .into_par_iter()
            .filter(|&seed| {
                let run = d
                    .simulate(Some(&fault), NOISE, seed, T_END, RATE)
                    .expect("simulation");
                d.evaluate(&run.t, &run.sensors, &th).unwrap().1.coherence == sig
            })
            .count();
        println!(
            "shipped {fault}: bias {bias:e} ({} of nominal, {:.1} x the {REQUIRED}/{SEEDS} level): full signature in {ok}/{SEEDS} seeds",
            pct(bias / y0[k]),
            bias / summary[k].3
        );
        assert!(ok >= REQUIRED, "{fault}: {ok}/{SEEDS}");
    }
    println!("\nstudy: {:.1} s", started.elapsed().as_secs_f64());
}
