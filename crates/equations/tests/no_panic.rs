//! No input makes the pipeline panic: random mutations of the shipped model (deleted,
//! duplicated and swapped lines, inserted tokens, cut text) go through parse, validation,
//! causality, equations and compilation. The corpus-wide fuzzing lives in `fuzz/`; this is
//! the quick version that runs with every `cargo test`.

use rand::{seq::SliceRandom, Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const TOKENS: &[&str] = &[
    "->",
    "=",
    "*=",
    ":",
    ",",
    ".",
    "(",
    ")",
    "{",
    "}",
    "0",
    "1",
    "R",
    "C",
    "I",
    "Se",
    "Sf",
    "TF",
    "GY",
    "MSe",
    "De",
    "Df",
    "on",
    "param",
    "let",
    "signal",
    "submodel",
    "use",
    "port",
    "fault",
    "at",
    "law",
    "sensor",
    "state",
    "init",
    "e",
    "f",
    "q",
    "p",
    "t",
    "pi",
    "1e999",
    "0/0",
    "-",
    "^",
    "if(",
    "deadzone(",
    "\"",
    "[",
    "#",
    "\n",
    "em.elec",
    "mpt.rod",
    "k_cr",
    "x",
    "step(0)",
    ";",
];

fn mutate(rng: &mut ChaCha8Rng, src: &str) -> String {
    let mut lines: Vec<String> = src.lines().map(|l| l.to_string()).collect();
    for _ in 0..rng.gen_range(1..6) {
        if lines.is_empty() {
            break;
        }
        let k = rng.gen_range(0..lines.len());
        match rng.gen_range(0..6) {
            0 => {
                lines.remove(k);
            }
            1 => {
                let l = lines[k].clone();
                lines.insert(k, l);
            }
            2 => {
                let j = rng.gen_range(0..lines.len());
                lines.swap(k, j);
            }
            3 => {
                let chars: Vec<char> = lines[k].chars().collect();
                let at = rng.gen_range(0..=chars.len());
                let tok = TOKENS.choose(rng).unwrap();
                let mut s: String = chars[..at].iter().collect();
                s.push_str(tok);
                s.extend(chars[at..].iter());
                lines[k] = s;
            }
            4 => {
                let chars: Vec<char> = lines[k].chars().collect();
                if !chars.is_empty() {
                    let a = rng.gen_range(0..chars.len());
                    let b = rng.gen_range(a..=chars.len());
                    lines[k] = chars[..a].iter().chain(chars[b..].iter()).collect();
                }
            }
            _ => {
                let cut = rng.gen_range(0..lines.len());
                lines.truncate(cut);
            }
        }
    }
    lines.join("\n")
}

fn run_pipeline(src: &str) {
    let Ok(model) = bgfdi_model::parse_model("mutant.bg", src) else {
        return;
    };
    let c = bgfdi_structure::assign_causality(&model, &Default::default());
    let _ = bgfdi_structure::CausalGraph::new(&model, &c);
    let d = bgfdi_structure::assign_causality(
        &model,
        &bgfdi_structure::CausalityOptions {
            preference: bgfdi_structure::Preference::Derivative,
            invert_sensors: true,
        },
    );
    let _ = bgfdi_structure::CausalGraph::new(&model, &d);
    if let Ok(eqs) = bgfdi_equations::derive_equations(&model) {
        let sys = eqs.compile();
        let mut ws = sys.workspace();
        let x = vec![0.1; sys.n_states];
        let u = vec![1.0; sys.n_signals];
        let mut dx = vec![0.0; sys.n_states];
        sys.rhs(0.0, &x, &model.nominal_values(), &u, &mut dx, &mut ws);
        let _ = eqs.to_text();
    }
}

#[test]
fn mutated_models_never_panic() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../models/ema.bg");
    let src = std::fs::read_to_string(path).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(2026);
    let mut accepted = 0;
    for case in 0..3000 {
        let m = mutate(&mut rng, &src);
        let r = std::panic::catch_unwind(|| run_pipeline(&m));
        assert!(r.is_ok(), "case {case} panicked on input:\n{m}");
        if bgfdi_model::parse_model("m.bg", &m).is_ok() {
            accepted += 1;
        }
    }
    // Both accepted and rejected inputs were exercised.
    assert!(
        accepted > 100 && accepted < 2900,
        "accepted {accepted} of 3000"
    );
}
