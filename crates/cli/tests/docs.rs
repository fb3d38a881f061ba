//! The examples of the documentation run and print what the documentation says.

mod common;

use common::*;

/// Code blocks of a Markdown file (the text between ``` fences).
fn blocks(md: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut cur: Option<String> = None;
    for line in md.lines() {
        if line.trim_start().starts_with("```") {
            match cur.take() {
                Some(b) => out.push(b),
                None => cur = Some(String::new()),
            }
        } else if let Some(b) = cur.as_mut() {
            b.push_str(line);
            b.push('\n');
        }
    }
    out
}

fn equations_of(model_text: &str, name: &str) -> String {
    let dir = std::env::temp_dir().join(format!("bgfdi-docs-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join(format!("{name}.bg"));
    std::fs::write(&path, model_text).unwrap();
    let o = bgfdi(&["equations", path.to_str().unwrap()]);
    let (out, err) = texts(&o);
    assert!(o.status.success(), "{name}: {err}");
    let _ = std::fs::remove_dir_all(&dir);
    out
}

#[test]
fn model_format_rc_example_prints_the_documented_equation() {
    let md = std::fs::read_to_string(root().join("docs/model-format.md")).unwrap();
    let rc = blocks(&md)
        .into_iter()
        .find(|b| b.starts_with("# RC circuit"))
        .expect("the RC example");
    let out = equations_of(&rc, "rc");
    assert!(md.contains("`bgfdi equations rc.bg` prints `dq_C/dt = (5 * on - q_C / C) / R`."));
    assert!(out.contains("dq_C/dt = (5 * on - q_C / C) / R"), "{out}");
}

#[test]
fn readme_example_prints_the_documented_output() {
    let md = std::fs::read_to_string(root().join("README.md")).unwrap();
    let bs = blocks(&md);
    let model = bs
        .iter()
        .find(|b| b.starts_with("# rc.bg"))
        .expect("the README model");
    let shown = bs
        .iter()
        .find(|b| b.starts_with("$ bgfdi equations rc.bg"))
        .expect("the README output");
    let out = equations_of(model, "readme");
    let expected: String = shown.lines().skip(1).map(|l| format!("{l}\n")).collect();
    assert_eq!(
        out.trim_end(),
        expected.trim_end().replace("model rc:", "model readme:")
    );
}
