//! The Diagnostic Bond Graph of every model of the textbook suite
//! (`tests/models/textbook/*.bg`) and of the small models of `tests/models/` that exercise
//! dependent storage, algebraic loops and nonlinear laws, checked on simulated data.
//!
//! For each model (all of them have sensors):
//!
//! * the behavioural equations and the DBG are derived. A DBG refusal must carry one of the
//!   problem codes the model's entry below lists (the message is printed); a refusal not
//!   listed fails. (No model is expected to be refused at present: every list is empty.)
//! * Every sensor is inverted or compared directly, no relation holds a NaN constant.
//! * **The relations vanish on simulated data.** The nominal model is simulated by
//!   `bgfdi_sim::simulate` at rtol 1e-10 and atol 1e-13; at 50 sample times spread over
//!   the run (neither among the first 5 % of the samples nor within 0.5 ms or 3 samples of
//!   a signal event: the tangent differences below reach 2e-4 s either side) the simulated
//!   state `x` gives every DBG variable exactly as property (h) of `properties.rs` does
//!   (`common/relations.rs`): `y` the compiled outputs, `dy` a 4-point difference along
//!   `(1, f(t, x))`, the integrated DBG states the behavioural states of the same
//!   elements, the signals and their derivatives, and the DBG's numeric unknowns solved by
//!   its compiled block. Each residual must satisfy `|r| <= 1e-6 S + 1e-12`, `S` the sum of
//!   the absolute values of its additive terms. These are identities of the model at any
//!   state, so the bound does not depend on the accuracy of the simulation, only on the
//!   difference quotient (error `~ (h omega)^4`) and rounding. The largest figure, some
//!   5e-7 in `orifice_tanks` after the levels meet (t > 1.043 s), is rounding: the step
//!   `h` does not scale with the state, so where the flow is nearly zero the tangent moves
//!   a volume of 1e-3 m^3 by some 1e-13 m^3 and the difference quotient keeps only about
//!   seven digits (the relation is linear in `x` there, the difference otherwise exact).
//! * **The Fault Signature Matrix covers what the relations read** (property (i)): every
//!   parameter or sensor a residual's expression uses, through lets and integrated states'
//!   rates, has a 1 in that residual's signature.
//!
//! Every failure of a model is collected and reported at once. `--nocapture` prints per
//! model the residual count and the worst `|r| / S`.

mod common;

use bgfdi_diagnosis::DiagnosticBondGraph;
use bgfdi_sim::{simulate, SimOptions};
use common::relations::{fsm_misses, has_nan_constant, Evaluator};

/// Relative bound on a residual, against the sum of its terms.
const REL: f64 = 1e-6;
/// Absolute floor of the bound.
const ABS: f64 = 1e-12;
/// Sample times evaluated per model.
const POINTS: usize = 50;

/// One model of the check.
struct Case {
    /// Model file, relative to the workspace root.
    path: &'static str,
    t_end: f64,
    rate: f64,
    /// Problem codes the DBG may be refused with (with the reason, in a comment).
    refusals: &'static [&'static str],
}

fn check(case: Case) {
    let src = common::read(case.path);
    let m = bgfdi_model::parse_model(case.path, &src)
        .unwrap_or_else(|d| panic!("{}: does not parse:\n{}", case.path, d.render_plain()));
    assert!(!m.sensors.is_empty(), "{}: no sensors", case.path);
    let eqs = bgfdi_equations::derive_equations(&m)
        .unwrap_or_else(|e| panic!("{}: no behavioural equations: {e}", case.path));
    let dbg = match DiagnosticBondGraph::derive(&m) {
        Ok(d) => d,
        Err(e) => {
            eprintln!("{}: DBG refused: {e}", case.path);
            let bad: Vec<String> = e
                .problems
                .iter()
                .filter(|p| !case.refusals.contains(&p.code))
                .map(|p| format!("{}: {}", p.code, p.message))
                .collect();
            assert!(
                bad.is_empty(),
                "{}: DBG refused with a problem not expected for this model (expected one of {:?}):\n{}",
                case.path,
                case.refusals,
                bad.join("\n")
            );
            return;
        }
    };
    let mut fail: Vec<String> = Vec::new();
    let c = &dbg.causality;
    let n_inv: usize = c.inverted.values().map(|v| v.len()).sum();
    let n_dir: usize = c.direct.values().map(|v| v.len()).sum();
    if n_inv + n_dir != m.sensors.len() {
        fail.push(format!(
            "{n_inv} sensors inverted and {n_dir} compared directly, of {}",
            m.sensors.len()
        ));
    }
    if dbg.residuals.len() != m.sensors.len() {
        fail.push(format!(
            "{} residuals for {} sensors",
            dbg.residuals.len(),
            m.sensors.len()
        ));
    }
    if has_nan_constant(&dbg) {
        fail.push("a NaN constant in the DBG's relations".into());
    }
    // (i) the FSM covers what the relations read.
    fail.extend(fsm_misses(&m, &dbg));
    // (h) on simulated data.
    // Worst |r| / terms of each residual, and where.
    let mut worst = vec![0.0f64; dbg.residuals.len()];
    let mut worst_t = vec![f64::NAN; dbg.residuals.len()];
    let mut evaluated = 0;
    match Evaluator::new(&m, &eqs, &dbg) {
        Err(why) => fail.push(why.to_string()),
        Ok(mut ev) => {
            let opts = SimOptions {
                t_end: case.t_end,
                rate: case.rate,
                rtol: 1e-10,
                atol: 1e-13,
                ..Default::default()
            };
            let run = simulate(&m, &opts)
                .unwrap_or_else(|e| panic!("{}: simulation failed: {e}", case.path));
            // Simulated states in the order of the behavioural equations.
            let cols: Vec<&[f64]> = eqs
                .states
                .iter()
                .map(|s| {
                    run.column(&s.name)
                        .unwrap_or_else(|| panic!("{}: no state column {}", case.path, s.name))
                })
                .collect();
            for i in sample_indices(&m, &run.t, case.rate) {
                let t = run.t[i];
                let x: Vec<f64> = cols.iter().map(|c| c[i]).collect();
                let Some(p) = ev.point(t, &x) else {
                    fail.push(format!(
                        "no finite evaluation point at t = {t}, x = {x:?} (f, y, dy or the \
                         signals not finite, or the DBG's Newton block failed)"
                    ));
                    continue;
                };
                evaluated += 1;
                for (k, r) in dbg.residuals.iter().enumerate() {
                    let (value, scale) = ev.residual(k, &p);
                    let ok = value.abs() <= REL * scale + ABS;
                    let rel = if scale > ABS {
                        value.abs() / scale
                    } else if value.is_finite() {
                        0.0
                    } else {
                        f64::INFINITY
                    };
                    let rel = if rel.is_nan() { f64::INFINITY } else { rel };
                    if rel > worst[k] {
                        worst[k] = rel;
                        worst_t[k] = t;
                    }
                    if !ok {
                        fail.push(format!(
                            "{} = {value:e} (terms {scale:e}) at t = {t}, x = {x:?}, y = {:?}, \
                             dy = {:?}, q = {:?}, w = {:?}\n  {}",
                            r.name,
                            p.y,
                            p.dy,
                            p.q,
                            p.w,
                            dbg.arr_text(k)
                        ));
                    }
                }
            }
        }
    }
    let overall = worst.iter().fold(0.0f64, |a, &b| a.max(b));
    eprintln!(
        "{}: {} residuals ({} inverted, {} direct, {} integrated states, {} numeric unknowns), \
         {evaluated} points, worst |r| / terms {overall:.2e}",
        case.path,
        dbg.residuals.len(),
        n_inv,
        n_dir,
        dbg.integral.len(),
        dbg.unknowns.len()
    );
    for (k, r) in dbg.residuals.iter().enumerate() {
        eprintln!(
            "    {:<12} {:.2e} (t = {})   {}",
            r.name,
            worst[k],
            worst_t[k],
            dbg.arr_text(k)
        );
    }
    // Keep the report readable: the first few failures, and how many there were.
    let n_fail = fail.len();
    fail.truncate(8);
    assert!(
        n_fail == 0,
        "{}: {n_fail} failures, the first {}:\n{}",
        case.path,
        fail.len(),
        fail.join("\n")
    );
}

/// `POINTS` sample indices spread evenly over the run, avoiding the first 5 % of the
/// samples and the neighbourhood of every signal event (the tangent differences reach
/// `2 h <= 2e-4` s either side).
fn sample_indices(m: &bgfdi_model::Model, t: &[f64], rate: f64) -> Vec<usize> {
    let mut events: Vec<f64> = m
        .signals
        .iter()
        .flat_map(|s| s.kind.event_times())
        .collect();
    events.push(0.0);
    let guard = (3.0 / rate).max(5e-4);
    let first = (t.len() / 20).max(3);
    let ok: Vec<usize> = (first..t.len())
        .filter(|&i| events.iter().all(|e| (t[i] - e).abs() > guard))
        .collect();
    assert!(ok.len() >= POINTS, "only {} usable samples", ok.len());
    (0..POINTS)
        .map(|j| ok[j * (ok.len() - 1) / (POINTS - 1)])
        .collect()
}

/// Every model of `tests/models/textbook/` has an entry here.
const TEXTBOOK: &[&str] = &[
    "check_valve_tanks",
    "crank_slider",
    "dc_motor_flexible_gearbox",
    "dc_motor_rigid_gearbox",
    "diode_rc",
    "gears",
    "hydraulic_cylinder",
    "orifice_conductance",
    "orifice_flow_meter",
    "orifice_tanks",
    "orifice_tanks_level",
    "parallel_resistors",
    "pendulum",
    "quarter_car",
    "radiation_cooling",
    "radiation_two_bodies",
    "resistor_ladder",
    "rigid_masses",
    "rlc_init_expr",
    "series_dampers",
    "tank_sqrt_from_empty",
    "two_tank_linear",
    "two_tank_nonlinear",
    "voltage_divider",
];

#[test]
fn every_textbook_model_is_checked() {
    let dir = format!("{}/../../tests/models/textbook", env!("CARGO_MANIFEST_DIR"));
    let mut found: Vec<String> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{dir}: {e}"))
        .filter_map(|e| {
            let p = e.ok()?.path();
            if p.extension()? != "bg" {
                return None;
            }
            Some(p.file_stem()?.to_string_lossy().into_owned())
        })
        .collect();
    found.sort();
    let mut listed: Vec<String> = TEXTBOOK.iter().map(|s| s.to_string()).collect();
    listed.sort();
    assert_eq!(
        found, listed,
        "tests/models/textbook/ and this file's list (and tests) differ"
    );
}

/// One test per model: `name`, file, end time, sample rate, expected refusal codes.
macro_rules! cases {
    ($($name:ident: $path:expr, $t_end:expr, $rate:expr, $refusals:expr;)*) => {
        $(
            #[test]
            fn $name() {
                check(Case { path: $path, t_end: $t_end, rate: $rate, refusals: $refusals });
            }
        )*
    };
}

// End times and sample rates of the textbook models as in crates/sim/tests/textbook.rs.
cases! {
    check_valve_tanks: "tests/models/textbook/check_valve_tanks.bg", 40.0, 10.0, &[];
    crank_slider: "tests/models/textbook/crank_slider.bg", 3.0, 500.0, &[];
    dc_motor_flexible_gearbox: "tests/models/textbook/dc_motor_flexible_gearbox.bg", 0.1, 10_000.0, &[];
    dc_motor_rigid_gearbox: "tests/models/textbook/dc_motor_rigid_gearbox.bg", 0.1, 10_000.0, &[];
    diode_rc: "tests/models/textbook/diode_rc.bg", 0.01, 100_000.0, &[];
    gears: "tests/models/textbook/gears.bg", 2.0, 500.0, &[];
    hydraulic_cylinder: "tests/models/textbook/hydraulic_cylinder.bg", 2.5, 2000.0, &[];
    orifice_conductance: "tests/models/textbook/orifice_conductance.bg", 2.5, 400.0, &[];
    orifice_flow_meter: "tests/models/textbook/orifice_flow_meter.bg", 2.5, 400.0, &[];
    orifice_tanks: "tests/models/textbook/orifice_tanks.bg", 2.0, 500.0, &[];
    orifice_tanks_level: "tests/models/textbook/orifice_tanks_level.bg", 1.0, 100.0, &[];
    parallel_resistors: "tests/models/textbook/parallel_resistors.bg", 0.25, 4000.0, &[];
    pendulum: "tests/models/textbook/pendulum.bg", 5.0, 200.0, &[];
    quarter_car: "tests/models/textbook/quarter_car.bg", 2.0, 1000.0, &[];
    radiation_cooling: "tests/models/textbook/radiation_cooling.bg", 4.0, 250.0, &[];
    radiation_two_bodies: "tests/models/textbook/radiation_two_bodies.bg", 5.0, 200.0, &[];
    resistor_ladder: "tests/models/textbook/resistor_ladder.bg", 0.1, 10_000.0, &[];
    rigid_masses: "tests/models/textbook/rigid_masses.bg", 2.0, 500.0, &[];
    rlc_init_expr: "tests/models/textbook/rlc_init_expr.bg", 0.06, 10_000.0, &[];
    textbook_series_dampers: "tests/models/textbook/series_dampers.bg", 1.5, 1000.0, &[];
    tank_sqrt_from_empty: "tests/models/textbook/tank_sqrt_from_empty.bg", 5.0, 200.0, &[];
    two_tank_linear: "tests/models/textbook/two_tank_linear.bg", 6.0, 200.0, &[];
    two_tank_nonlinear: "tests/models/textbook/two_tank_nonlinear.bg", 5.0, 200.0, &[];
    textbook_voltage_divider: "tests/models/textbook/voltage_divider.bg", 0.4, 1000.0, &[];
}

// The small models of tests/models/: a few time constants of each.
cases! {
    geared_inertias: "tests/models/geared_inertias.bg", 5.0, 100.0, &[];
    series_dampers: "tests/models/series_dampers.bg", 3.0, 100.0, &[];
    diode_loop: "tests/models/diode_loop.bg", 0.5, 1000.0, &[];
    orifice_meter: "tests/models/orifice_meter.bg", 100.0, 2.0, &[];
    sqrt_tank: "tests/models/sqrt_tank.bg", 100.0, 2.0, &[];
    voltage_divider: "tests/models/voltage_divider.bg", 1.0, 100.0, &[];
    resistor_network: "tests/models/resistor_network.bg", 1.0, 100.0, &[];
    two_masses_one_junction: "tests/models/two_masses_one_junction.bg", 5.0, 100.0, &[];
    derivative_causality: "tests/models/derivative_causality.bg", 5.0, 100.0, &[];
    algebraic_loop: "tests/models/algebraic_loop.bg", 0.02, 10_000.0, &[];
}

// The multiport fields of tests/models/fields/ and the fault-semantics model.
cases! {
    field_coupled_springs: "tests/models/fields/coupled_springs.bg", 3.0, 200.0, &[];
    field_coupled_springs_oneports: "tests/models/fields/coupled_springs_oneports.bg", 3.0, 200.0, &[];
    field_radiation: "tests/models/fields/radiation.bg", 200.0, 5.0, &[];
    field_cylinder_chamber: "tests/models/fields/cylinder_chamber.bg", 0.2, 2000.0, &[];
    field_inertia_field: "tests/models/fields/inertia_field.bg", 2.0, 500.0, &[];
    fault_keep: "tests/models/fault_keep.bg", 2.0, 200.0, &[];
}
