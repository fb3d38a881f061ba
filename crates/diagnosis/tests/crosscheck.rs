//! Numerical cross-check of the EMA's structural Fault Signature Matrix: every component is
//! perturbed in simulation (noise-free), the residuals are computed from the simulated
//! sensors with the nominal parameters, and the residuals that respond must be exactly those
//! the FSM predicts, entry by entry.
//!
//! # The experiment
//!
//! * **Parameters** (the 15 of Table 2 that the nominal model uses): a fault `X *= 2` (and,
//!   in a second test, `X *= 1.2`) present from `t = 0`. The EMA starts at rest, so a fault
//!   at `t = 0` changes no state: the perturbed plant follows its own smooth step response,
//!   which excites every term of every relation. A step in steady state is a worse
//!   experiment, for two reasons measured by `report_abrupt_parameter_steps` (ignored):
//!   a storage parameter step (`J_m`, `M_r`, `M_L`: `f = p / m`; `k_cr`, `k_cL`: `e = k q`)
//!   makes a measured flow or a force jump between two samples, and the first-order-hold
//!   filters then leak an error into relations that do not contain the parameter (`J_m`
//!   × 1.2 gives 0.26 V in `r_i_m`, 158 N in `r_v_r` and 46 N in `r_v_L` at 10 kHz; 0.026 V,
//!   24 N and 0.5 N at 100 kHz: a sampled-data error, of order `h` for a jump); and in steady
//!   state the compliance dampers `R_cr`, `R_cL` carry no force (no relative velocity), so
//!   `R_cr` leaves `r_omega_m` at its floor and `R_cL` leaves `r_v_L` at its floor.
//! * **The aerodynamic force** enters `r_v_L` as `F_aer × (input)`. `r_v_L` is evaluated in
//!   observer-corrected form, which forgets a constant with its time constant: with the EMA's step
//!   input, `F_aer` changed from `t = 0` only adds a constant to the raw relation and stays
//!   invisible after the warm-up (measured: 0.6 × the floor, `X *= 1.2`). So the test model
//!   drives the aerodynamic source with its own profile `gust` (the same step at 0, then a
//!   20 % ramp between 0.3 and 0.5 s) instead of `on`. This changes no structure (asserted:
//!   same FSM), only the excitation.
//! * **Sensors**: a bias of 1 % of the sensor's nominal steady value at `t = 0.7` s (a bias
//!   changes the measurement, not the plant: no state jumps).
//!
//! # The rule
//!
//! Residual `k` *responds* to a component when its largest `|r_k|` from the fault time on
//! exceeds `RATIO = 10` times its **floor**: the largest `|r_k|` of the fault-free,
//! noise-free run of the same test model. Both maxima skip the blanked intervals (the
//! warm-up `d.settings.warmup_s()` after the start and after each input event).
//!
//! The floor is pure numerical error: solver tolerance (rtol 1e-6) and sampled-data
//! (first-order hold) error, magnified by the stiff compliances (`k_cr = k_cL = 3e8 N/m`);
//! it is 3.7e-5 V, 4.0e-4 N m, 0.018 N and 0.99 N for the four residuals. A component outside
//! a residual's signature does not appear in its relation at all; it only changes the
//! trajectory on which the relation is evaluated, and so the numerical error by a factor of
//! order one (measured: at most 2.5 with `× 2`, 1.9 with `× 1.2`). A component inside the
//! signature adds `Δθ × (its coefficient along the trajectory)` to the residual, in
//! proportion to the perturbation: with `× 2` the weakest responses are the `i_m` bias in
//! `r_omega_m` (54 × the floor), `R_cr` in `r_omega_m` (82) and `R_cL` in `r_v_L` (83; the
//! coupling damper's force is about 1e-3 of the spring's); with `× 1.2`, `R_cr` in
//! `r_omega_m` (17) and `R_cL` in `r_v_L` (17). A decade of rule sits between the two
//! groups; the `× 2` test also asserts the margins (no leak above 4, no response below 40).

use bgfdi_diagnosis::{ComponentKind, Diagnoser};

const T_END: f64 = 1.0;
const RATE: f64 = 10_000.0;
const FACTOR: f64 = 2.0;
const BIAS_AT: f64 = 0.7;
const BIAS_FRACTION: f64 = 0.01;
const RATIO: f64 = 10.0;

fn ema_source() -> String {
    std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../../models/ema.bg"))
        .expect("models/ema.bg")
}

/// The EMA with the aerodynamic source on its own input profile (see the module docs).
fn test_source() -> String {
    let src = ema_source();
    let (on, aero) = ("signal on = step(0)", "Se aero = F_aer * on");
    assert!(
        src.contains(on) && src.contains(aero),
        "models/ema.bg changed: update the cross-check's input profile"
    );
    src.replace(
        on,
        &format!("{on}\nsignal gust = table(0: 0, 0.0001: 1, 0.3: 1, 0.5: 1.2)"),
    )
    .replace(aero, "Se aero = F_aer * gust")
}

fn parse(src: &str) -> bgfdi_model::Model {
    bgfdi_model::parse_model("ema.bg", src)
        .unwrap_or_else(|d| panic!("test model does not parse:\n{}", d.render_plain()))
}

/// Largest `|r_k|` over the samples at or after `from` that are not blanked.
fn max_abs(d: &Diagnoser, t: &[f64], r: &[Vec<f64>], from: f64) -> Vec<f64> {
    let b = d.blanking(t[0]);
    r.iter()
        .map(|rk| {
            t.iter()
                .zip(rk)
                .filter(|(ti, _)| **ti >= from && !b.blanked(**ti))
                .map(|(_, v)| v.abs())
                .fold(0.0, f64::max)
        })
        .collect()
}

struct Experiment {
    d: Diagnoser,
    floor: Vec<f64>,
}

/// The test model with one perturbation fault per FSM component appended.
fn experiment(at_param: f64, factor: f64, rate: f64) -> Experiment {
    let base = test_source();
    let model = parse(&base);
    let d0 = Diagnoser::new(&model, &base, Default::default()).expect("DBG");
    let nominal = d0.simulate(None, 0.0, 0, T_END, rate).expect("nominal run");
    let mut src = base.clone();
    for c in &d0.fsm.components {
        match c.kind {
            ComponentKind::Parameter => src.push_str(&format!(
                "fault xc_{0} at {at_param} {{ {0} *= {factor} }}\n",
                c.name
            )),
            ComponentKind::Sensor => {
                let k = model.sensors.iter().position(|s| s.name == c.name).unwrap();
                let y = nominal.sensors_true[k].last().unwrap().abs();
                assert!(y > 0.0, "sensor {} reads 0 in steady state", c.name);
                src.push_str(&format!(
                    "fault xc_{0} at {BIAS_AT} {{ sensor {0} bias {1:e} }}\n",
                    c.name,
                    BIAS_FRACTION * y
                ));
            }
        }
    }
    let d = Diagnoser::new(&parse(&src), &src, Default::default()).expect("DBG");
    assert_eq!(d.fsm, d0.fsm, "fault modes do not change the FSM");
    let r0 = d.residuals(&nominal.t, &nominal.sensors).unwrap();
    let floor = max_abs(&d, &nominal.t, &r0, 0.0);
    assert!(floor.iter().all(|f| *f > 0.0 && f.is_finite()), "{floor:?}");
    Experiment { d, floor }
}

/// `max |r_k|` after the fault time of component `c`'s perturbation.
fn response(e: &Experiment, c: &str, rate: f64) -> Vec<f64> {
    let f = format!("xc_{c}");
    let run =
        e.d.simulate(Some(&f), 0.0, 0, T_END, rate)
            .unwrap_or_else(|err| panic!("{f}: {err}"));
    let tf = run.fault_time.expect("fault time");
    let r = e.d.residuals(&run.t, &run.sensors).unwrap();
    max_abs(&e.d, &run.t, &r, tf)
}

/// [`response`] over the floor.
fn ratios(e: &Experiment, c: &str, rate: f64) -> Vec<f64> {
    let m = response(e, c, rate);
    m.iter().zip(&e.floor).map(|(a, b)| a / b).collect()
}

/// One row of a result table: component, FSM signature, one value per residual.
type Row = (String, Vec<u8>, Vec<f64>);

fn table(e: &Experiment, rows: &[Row]) -> String {
    let mut s = format!(
        "{:<9} {:<14} {}\n",
        "component",
        "FSM",
        e.d.fsm
            .residuals
            .iter()
            .map(|r| format!("{r:>10}"))
            .collect::<String>()
    );
    for (name, sig, ratio) in rows {
        s.push_str(&format!(
            "{name:<9} {:<14} {}\n",
            format!("{sig:?}"),
            ratio
                .iter()
                .map(|v| format!("{v:>10.2e}"))
                .collect::<String>()
        ));
    }
    s.push_str(&format!(
        "{:<9} {:<14} {}\n",
        "floor",
        "",
        e.floor
            .iter()
            .map(|v| format!("{v:>10.2e}"))
            .collect::<String>()
    ));
    s
}

#[test]
fn the_test_model_has_the_emas_fsm() {
    let src = ema_source();
    let a = Diagnoser::new(&parse(&src), &src, Default::default()).unwrap();
    let t = test_source();
    let b = Diagnoser::new(&parse(&t), &t, Default::default()).unwrap();
    assert_eq!(a.fsm, b.fsm);
    assert_eq!(a.fsm.components.len(), 19);
}

/// The numerical signature of every component at perturbation `factor`, against the FSM;
/// returns the table and the ratios.
fn cross_check(factor: f64) -> (String, Vec<Row>) {
    let e = experiment(0.0, factor, RATE);
    let mut rows = Vec::new();
    let mut wrong = Vec::new();
    for c in &e.d.fsm.components {
        let ratio = ratios(&e, &c.name, RATE);
        let responds: Vec<u8> = ratio.iter().map(|r| (*r > RATIO) as u8).collect();
        for (k, (got, want)) in responds.iter().zip(&c.signature).enumerate() {
            if got != want {
                wrong.push(format!(
                    "{} on {}: FSM {want}, numerically {got} ({:.2e} x the floor)",
                    c.name, e.d.fsm.residuals[k], ratio[k]
                ));
            }
        }
        rows.push((c.name.clone(), c.signature.clone(), ratio));
    }
    let t = table(&e, &rows);
    println!(
        "x {factor} from t = 0: max |r| after the fault / fault-free floor (responds above {RATIO}):\n{t}"
    );
    assert!(
        wrong.is_empty(),
        "the numerical signature differs from the FSM:\n  {}\n{t}",
        wrong.join("\n  ")
    );
    (t, rows)
}

#[test]
fn perturbed_components_move_exactly_the_residuals_of_their_signature() {
    let (t, rows) = cross_check(FACTOR);
    // Every non-response stays within a factor 4 of the floor and every response is above
    // 40 x: the decade around the rule is not crowded.
    for (name, sig, ratio) in &rows {
        for (s, r) in sig.iter().zip(ratio) {
            if *s == 1 {
                assert!(*r > 4.0 * RATIO, "{name}: weak response {r:.2e}\n{t}");
            } else {
                assert!(*r < RATIO / 2.5, "{name}: large leak {r:.2e}\n{t}");
            }
        }
    }
}

/// The `× 1.2` of a typical parameter fault passes the same rule, with smaller margins.
#[test]
fn a_twenty_percent_perturbation_gives_the_same_signatures() {
    cross_check(1.2);
}

/// Not a check: parameter steps of `× 1.2` in steady state (at 0.7 s, after the gust ramp),
/// at 10 and 100 kHz: the largest `|r|` after the step, in residual units (V, N m, N, N),
/// next to the floor. It shows why the test above perturbs from the start of the run. Run
/// with `cargo test -p bgfdi-diagnosis --release --test crosscheck -- --ignored --nocapture`.
#[test]
#[ignore]
fn report_abrupt_parameter_steps() {
    for rate in [1e4, 1e5] {
        let e = experiment(BIAS_AT, 1.2, rate);
        let rows: Vec<_> =
            e.d.fsm
                .components
                .iter()
                .map(|c| {
                    (
                        c.name.clone(),
                        c.signature.clone(),
                        response(&e, &c.name, rate),
                    )
                })
                .collect();
        println!(
            "x 1.2 at t = {BIAS_AT} s, {rate} Hz (max |r| after the step):\n{}",
            table(&e, &rows)
        );
    }
}
