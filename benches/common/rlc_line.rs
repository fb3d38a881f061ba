//! A generated model shared by the benchmarks of several crates (included with
//! `#[path = "../../../benches/common/rlc_line.rs"] mod rlc_line;`). Not every bench
//! uses every item.
#![allow(dead_code)]

use std::fmt::Write as _;

/// Elements per cell of [`rlc_line`]: `1 jK`, `R rK`, `I lK`, `0 kK`, `C cK`.
pub const CELL: usize = 5;

/// Number of cells of a line of about `n` elements (source, cells, load).
pub fn cells_for_elements(n: usize) -> usize {
    (n.saturating_sub(2) / CELL).max(1)
}

/// The text of a lumped transmission line (or mechanical chain of masses, dampers and
/// springs) of `m` cells, `2 + 5m` elements and `2m` states:
///
/// ```text
/// Se U -> j1;  jK -> rK, lK, kK;  kK -> cK, j(K+1);  km -> load
/// ```
///
/// `jK` is a 1-junction (series current: the inductor `lK` and resistor `rK`), `kK` a
/// 0-junction (node voltage: the shunt capacitor `cK`). Power flows from the source along
/// the chain into the resistive load. Every I and C is in integral causality, so there is
/// one state per storage element. Sensors: input current, four node voltages along the
/// line, the load current.
pub fn rlc_line(m: usize) -> String {
    let mut s = String::with_capacity(m * 120 + 1024);
    let _ = writeln!(
        s,
        "model chain{m} \"Lumped transmission line, {m} RLC cells\"\n"
    );
    s.push_str("param R_s = 0.01  [Ohm] \"Series resistance of a cell\"\n");
    s.push_str("param L_s = 1e-6  [H]   \"Series inductance of a cell\"\n");
    s.push_str("param C_s = 1e-9  [F]   \"Shunt capacitance of a cell\"\n");
    s.push_str("param R_L = 50    [Ohm] \"Load resistance\"\n\n");
    s.push_str("Se U = 1\n");
    s.push_str("R load = R_L\n");
    for k in 1..=m {
        let _ = writeln!(s, "1 j{k}");
        let _ = writeln!(s, "R r{k} = R_s");
        let _ = writeln!(s, "I l{k} = L_s");
        let _ = writeln!(s, "0 k{k}");
        let _ = writeln!(s, "C c{k} = C_s");
    }
    s.push('\n');
    s.push_str("U -> j1\n");
    for k in 1..=m {
        let _ = writeln!(s, "j{k} -> r{k}, l{k}, k{k}");
        if k < m {
            let _ = writeln!(s, "k{k} -> c{k}, j{}", k + 1);
        } else {
            let _ = writeln!(s, "k{k} -> c{k}, load");
        }
    }
    s.push('\n');
    s.push_str("Df i_in on j1\n");
    for q in 1..=4 {
        let k = (m * q / 4).max(1);
        let _ = writeln!(s, "De v_{q} on k{k}");
    }
    let _ = writeln!(s, "Df i_out on j{m}");
    s
}
