//! What storage keeps across a fault that changes its law (tests/models/fault_keep.bg): by
//! default the energy variable (the tank's volume, the flywheel's momentum), so the level
//! and the speed jump by the ratio of the old to the new parameter; with `keep coenergy`
//! the level and the speed are continuous and the states jump instead (also for a
//! replaced, nonlinear law, whose state is solved by Newton's method).

mod common;

use bgfdi_sim::SimOptions;
use common::*;

fn around_fault(fault: &str) -> (bgfdi_sim::SimResult, usize) {
    let m = load("tests/models/fault_keep.bg");
    let r = run(
        &m,
        &SimOptions {
            t_end: 1.01,
            rate: 1e4,
            fault: Some(fault.into()),
            rtol: 1e-10,
            atol: 1e-14,
            ..Default::default()
        },
    );
    // The last sample before the fault (t = 1 is the left limit) and the next one.
    let i = r.t.iter().position(|&t| t >= 1.0).unwrap();
    (r, i)
}

/// Relative change over one sample (0.1 ms): the smooth dynamics move each signal by well
/// under 1e-3 of itself in that time, a jump by a factor 2 moves it by 0.5 or 1.
fn change(c: &[f64], i: usize) -> f64 {
    (c[i + 1] - c[i]) / c[i]
}

#[test]
fn by_default_a_fault_keeps_volume_and_momentum_so_level_and_speed_jump() {
    let (r, i) = around_fault("resized");
    assert!(
        (change(sensor(&r, "h"), i) + 0.5).abs() < 1e-3,
        "level halves"
    );
    assert!(
        (change(sensor(&r, "w"), i) + 0.5).abs() < 1e-3,
        "speed halves"
    );
    assert!(change(state(&r, "V"), i).abs() < 1e-3, "volume kept");
    assert!(change(state(&r, "L"), i).abs() < 1e-3, "momentum kept");
}

#[test]
fn keep_coenergy_keeps_level_and_speed_and_moves_the_states() {
    let (r, i) = around_fault("resized_levels");
    assert!(change(sensor(&r, "h"), i).abs() < 1e-3, "level kept");
    assert!(change(sensor(&r, "w"), i).abs() < 1e-3, "speed kept");
    assert!(
        (change(state(&r, "V"), i) - 1.0).abs() < 1e-3,
        "volume doubles"
    );
    assert!(
        (change(state(&r, "L"), i) - 1.0).abs() < 1e-3,
        "momentum doubles"
    );
}

#[test]
fn keep_coenergy_solves_a_replaced_nonlinear_law_for_the_state() {
    let (r, i) = around_fault("new_law");
    let h = sensor(&r, "h");
    assert!(
        change(h, i).abs() < 1e-3,
        "level kept: {} -> {}",
        h[i],
        h[i + 1]
    );
    // Volume after: q/A + (q/A)^3 = h_before, q = A z with z + z^3 = h.
    let a = 2.0;
    let hb = h[i];
    let mut z = hb;
    for _ in 0..50 {
        z -= (z + z * z * z - hb) / (1.0 + 3.0 * z * z);
    }
    let v = state(&r, "V");
    assert!(
        (v[i + 1] - a * z).abs() < 1e-3 * a * z,
        "{} vs {}",
        v[i + 1],
        a * z
    );
}
