//! The `Simulator` stage: built once per model and fault mode, run many times, with the
//! same results as `simulate` (which builds one per call), bit for bit.

use bgfdi_sim::{simulate, SimError, SimOptions, Simulator};

fn ema() -> bgfdi_model::Model {
    let src = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../../models/ema.bg"))
        .expect("models/ema.bg");
    bgfdi_model::parse_model("ema.bg", &src).expect("the EMA parses")
}

fn opts(fault: Option<&str>, seed: u64) -> SimOptions {
    SimOptions {
        // Past the faults' time (1 s), so that both phases run.
        t_end: 1.2,
        rate: 2_000.0,
        fault: fault.map(str::to_string),
        noise: 0.01,
        seed,
        ..Default::default()
    }
}

#[test]
fn a_simulator_run_many_times_gives_what_simulate_gives_bit_for_bit() {
    let model = ema();
    // A fault whose relative noise needs the fault-free reference run, and a fault-free one.
    for fault in [None, Some("jamming"), Some("backlash"), Some("bias_i_m")] {
        let sim = Simulator::new(&model, fault).expect("the EMA compiles");
        for seed in [1, 2, 7] {
            let o = opts(fault, seed);
            let a = sim.run(&o).expect("the run");
            let b = simulate(&model, &o).expect("simulate");
            assert_eq!(a.t, b.t);
            assert_eq!(a.sensors, b.sensors, "{fault:?} seed {seed}");
            assert_eq!(a.states, b.states, "{fault:?} seed {seed}");
            assert_eq!(a.noise_sigma, b.noise_sigma);
            assert_eq!(a.stats, b.stats);
            assert!(a.noise_sigma.iter().all(|s| *s > 0.0));
            assert_eq!(a.fault_time, fault.map(|_| 1.0));
        }
    }
}

#[test]
fn a_simulator_refuses_a_run_of_another_fault_mode() {
    let model = ema();
    let sim = Simulator::new(&model, Some("jamming")).expect("the EMA compiles");
    let e = sim.run(&opts(None, 1)).expect_err("another fault mode");
    assert!(matches!(e, SimError::Options(_)), "{e}");
    let text = e.to_string();
    assert!(
        text.contains("`jamming`") && text.contains("no fault"),
        "{text}"
    );
    let sim = Simulator::new(&model, None).expect("the EMA compiles");
    let e = sim.run(&opts(Some("jamming"), 1)).expect_err("a fault");
    assert!(e.to_string().contains("`jamming`"), "{e}");
    assert!(matches!(
        Simulator::new(&model, Some("no_such_fault")),
        Err(SimError::UnknownFault { .. })
    ));
}

#[test]
fn noise_levels_from_a_simulator_are_those_of_the_free_function() {
    let model = ema();
    let sim = Simulator::new(&model, Some("jamming")).expect("the EMA compiles");
    let a = sim.noise_sigmas(0.02, 0.3, 2_000.0).expect("levels");
    let b = bgfdi_sim::noise_sigmas(&model, 0.02, 0.3, 2_000.0).expect("levels");
    assert_eq!(a, b);
    assert!(a.iter().all(|s| *s > 0.0));
}

/// `t`, then measured sensors, true sensors and states as columns.
type Collected = (Vec<f64>, Vec<Vec<f64>>, Vec<Vec<f64>>, Vec<Vec<f64>>);

/// A streamed run, collected back into columns.
fn streamed(sim: &Simulator, o: &SimOptions) -> Collected {
    let (mut t, mut y, mut yt, mut x) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let summary = sim
        .stream(o, &mut |_| {}, &mut |s| {
            assert_eq!(s.index, t.len());
            t.push(s.t);
            y.push(s.sensors.to_vec());
            yt.push(s.sensors_true.to_vec());
            x.push(s.states.to_vec());
            Ok(())
        })
        .expect("the streamed run");
    assert_eq!(summary.samples, t.len());
    let cols = |rows: Vec<Vec<f64>>| -> Vec<Vec<f64>> {
        let n = rows.first().map_or(0, Vec::len);
        (0..n)
            .map(|k| rows.iter().map(|r| r[k]).collect())
            .collect()
    };
    (t, cols(y), cols(yt), cols(x))
}

#[test]
fn a_streamed_run_hands_out_the_samples_of_a_kept_run_bit_for_bit() {
    let model = ema();
    for fault in [None, Some("jamming"), Some("bias_i_m"), Some("backlash")] {
        let sim = Simulator::new(&model, fault).expect("the EMA compiles");
        // Relative noise (a reference pass first), given levels, and none.
        for (noise, sigma) in [
            (0.01, None),
            (0.0, Some(vec![0.1, 0.2, 1e-4, 1e-4])),
            (0.0, None),
        ] {
            let o = SimOptions {
                noise,
                noise_sigma: sigma.clone(),
                ..opts(fault, 5)
            };
            let kept = sim.run(&o).expect("the run");
            let (t, y, yt, x) = streamed(&sim, &o);
            assert_eq!(t, kept.t);
            assert_eq!(y, kept.sensors, "{fault:?} {noise} {sigma:?}");
            assert_eq!(yt, kept.sensors_true);
            assert_eq!(x, kept.states);
        }
    }
}

#[test]
fn a_sink_error_stops_the_run_and_is_returned() {
    let model = ema();
    let sim = Simulator::new(&model, None).expect("the EMA compiles");
    let mut seen = 0;
    let e = sim
        .stream(&opts(None, 1), &mut |_| {}, &mut |s| {
            seen += 1;
            if s.index == 10 {
                return Err("disk full".into());
            }
            Ok(())
        })
        .expect_err("the sink fails");
    assert!(matches!(e, SimError::Sink(_)), "{e}");
    assert_eq!(e.to_string(), "disk full");
    assert_eq!(seen, 11);
}
