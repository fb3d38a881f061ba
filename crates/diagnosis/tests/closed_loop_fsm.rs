//! The closed-loop EMA (models/ema_closed_loop.bg): its Fault Signature Matrix checked
//! against one derived by hand from its relations.
//!
//! The DBG's relations (`bgfdi dbg models/ema_closed_loop.bg`), with `law(y)` the duty
//! command the controllers compute from the measured signals and `z_w`, `z_i` their
//! integrators, integrated in the DBG from the same measured errors:
//!
//! ```text
//! r_i_m     = g_br U_s d - L_w di_m/dt - R_w i_m - K_m omega_m
//! r_omega_m = K_m i_m - J_m domega_m/dt - R_fm omega_m - n (k_cr x_cr + R_cr (n omega_m - v_r))
//! r_v_r     = k_cr x_cr + R_cr (n omega_m - v_r) - M_r dv_r/dt - R_fr v_r - (k_cL x_cL + R_cL (v_r - v_L))
//! r_v_L     = k_cL x_cL + R_cL (v_r - v_L) - M_L dv_L/dt - F_aer
//! r_x_L     = v_L - dx_L/dt
//! r_d       = law(y) / tau_d - dd/dt - d / tau_d
//! r_u_m     = u_m - g_br U_s d
//! ```
//!
//! with `dx_cr/dt = n omega_m - v_r`, `dx_cL/dt = v_r - v_L`, `n = p / (2 pi)`. A parameter
//! is in a residual's signature when its relation (or the rate of a state it reads) uses
//! it; `law(y)` uses `p` (through `n`), `U_s` and the controller gains. A sensor is in it
//! when the relation reads it outside the controller's law: the plant's controller read
//! the same measured values, faults included, so `r_d` sees no sensor fault but that of
//! `d` itself, and the current-sensor fault, read by the law and by the winding and rotor
//! relations, shows in `r_i_m` and `r_omega_m` only.

use bgfdi_diagnosis::{DiagnosticBondGraph, FaultSignatureMatrix};

#[test]
fn the_closed_loop_fsm_is_the_hand_derived_one() {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../models/ema_closed_loop.bg"
    );
    let src = std::fs::read_to_string(path).unwrap();
    let m = bgfdi_model::parse_model("ema_closed_loop.bg", &src).unwrap();
    let fsm = FaultSignatureMatrix::derive(&m, &DiagnosticBondGraph::derive(&m).unwrap());
    assert_eq!(
        fsm.residuals,
        [
            "r_i_m",
            "r_omega_m",
            "r_v_r",
            "r_v_L",
            "r_x_L",
            "r_d",
            "r_u_m"
        ]
    );
    let controller = [0, 0, 0, 0, 0, 1, 0];
    #[rustfmt::skip]
    let hand: Vec<(&str, [u8; 7])> = vec![
        ("U_s",   [1, 0, 0, 0, 0, 1, 1]), // r_i_m (u = g U d), r_d (law / U_s), r_u_m
        ("L_w",   [1, 0, 0, 0, 0, 0, 0]),
        ("R_w",   [1, 0, 0, 0, 0, 0, 0]),
        ("K_m",   [1, 1, 0, 0, 0, 0, 0]), // back-emf and torque
        ("J_m",   [0, 1, 0, 0, 0, 0, 0]),
        ("R_fm",  [0, 1, 0, 0, 0, 0, 0]),
        ("p",     [0, 1, 1, 0, 0, 1, 0]), // the screw (x_cr's rate) and the speed command
        ("R_cr",  [0, 1, 1, 0, 0, 0, 0]),
        ("k_cr",  [0, 1, 1, 0, 0, 0, 0]),
        ("M_r",   [0, 0, 1, 0, 0, 0, 0]),
        ("R_fr",  [0, 0, 1, 0, 0, 0, 0]),
        ("R_cL",  [0, 0, 1, 1, 0, 0, 0]),
        ("k_cL",  [0, 0, 1, 1, 0, 0, 0]),
        ("M_L",   [0, 0, 0, 1, 0, 0, 0]),
        ("F_aer", [0, 0, 0, 1, 0, 0, 0]),
        ("g_br",  [1, 0, 0, 0, 0, 0, 1]), // the bridge: motor voltage and terminal check
        ("K_x",   controller),
        ("v_max", controller),
        ("Kp_w",  controller),
        ("Ki_w",  controller),
        ("I_max", controller),
        ("Kp_i",  controller),
        ("Ki_i",  controller),
        ("tau_d", controller),
        ("i_m",     [1, 1, 0, 0, 0, 0, 0]),
        ("omega_m", [1, 1, 1, 0, 0, 0, 0]),
        ("v_r",     [0, 1, 1, 1, 0, 0, 0]),
        ("v_L",     [0, 0, 1, 1, 1, 0, 0]),
        ("x_L",     [0, 0, 0, 0, 1, 0, 0]),
        ("d",       [1, 0, 0, 0, 0, 1, 1]),
        ("u_m",     [0, 0, 0, 0, 0, 0, 1]),
    ];
    let got: Vec<(&str, Vec<u8>)> = fsm
        .components
        .iter()
        .map(|c| (c.name.as_str(), c.signature.clone()))
        .collect();
    let want: Vec<(&str, Vec<u8>)> = hand.iter().map(|(n, s)| (*n, s.to_vec())).collect();
    assert_eq!(got, want);
    // The fault modes' components: the bridge is isolable, and so are the sensors but the
    // current sensor (grouped with K_m) and the duty (grouped with the bus voltage).
    let iso: Vec<&str> = fsm
        .components
        .iter()
        .filter(|c| c.isolable)
        .map(|c| c.name.as_str())
        .collect();
    assert_eq!(iso, ["p", "g_br", "omega_m", "v_r", "v_L", "x_L", "u_m"]);
}
