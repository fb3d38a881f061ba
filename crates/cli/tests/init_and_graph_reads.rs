//! `bgfdi equations` on a model with an `init` expression and a modulus that reads a state:
//! the text lists the initial value with its expression, the JSON gives `initial_expr`.

mod common;

use common::*;

const MODEL: &str = "
param C_1 = 1e-5
param U_0 = 1
param R_1 = 1e3
param r = 0.5
Se U = U_0
R r1 = R_1
C c = C_1 state q_C init 2 * C_1 * U_0
1 j
U -> j
j -> r1, c
MSf w : f = r * q_C
0 n
C c2 = 1 state x init 0.25
w -> n
n -> c2
";

fn model_file(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("bgfdi-init-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("init.bg");
    std::fs::write(&path, MODEL).unwrap();
    path
}

#[test]
fn equations_text_lists_initial_values() {
    let path = model_file("text");
    let o = bgfdi(&["equations", path.to_str().unwrap()]);
    let (out, err) = texts(&o);
    assert!(o.status.success(), "{err}");
    assert!(out.contains("  dx/dt = r * q_C\n"), "{out}");
    assert!(
        out.ends_with("\ninitial values (1)\n  q_C(0) = 2 * C_1 * U_0 = 2e-5\n"),
        "{out}"
    );
    let _ = std::fs::remove_dir_all(path.parent().unwrap());
}

#[test]
fn equations_json_gives_the_initial_expression() {
    let path = model_file("json");
    let o = bgfdi(&["equations", path.to_str().unwrap(), "--format", "json"]);
    let (out, err) = texts(&o);
    assert!(o.status.success(), "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    let states = v["states"].as_array().unwrap();
    assert_eq!(states[0]["name"], "q_C");
    assert_eq!(states[0]["initial"], 2e-5);
    assert_eq!(states[0]["initial_expr"], "2 * C_1 * U_0");
    // A plain number is only the value.
    assert_eq!(states[1]["initial"], 0.25);
    assert!(states[1].get("initial_expr").is_none(), "{}", states[1]);
    let _ = std::fs::remove_dir_all(path.parent().unwrap());
}
