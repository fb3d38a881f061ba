//! The corpus of malformed models in `tests/malformed/`: every file holds one mistake and
//! must be refused by `bgfdi check` with its own located, explained message.
//!
//! Each file starts with two comment lines:
//!
//! ```text
//! # Mistake: what is wrong in this file
//! # expect: the exact error message the mistake must produce
//! ```
//!
//! (The empty file cannot carry them; its message is [`EMPTY_FILE_MESSAGE`].) The whole
//! standard error is compared with `tests/golden/malformed/<stem>.txt`; regenerate the golden
//! files with `BLESS=1 cargo test -p bgfdi --test malformed` and read the diff.

mod common;

use common::{bgfdi, golden, root, texts};
use std::collections::BTreeMap;
use std::path::Path;
use std::process::Output;

/// The corpus folder, relative to the repository root (the path shown in messages).
const DIR: &str = "tests/malformed";

/// The message expected for a file without an `# expect:` line (the empty file).
const EMPTY_FILE_MESSAGE: &str = "the model has no elements";

/// Cases whose expected message is printed, but not first: follow-on errors of the mistake
/// (an element left unbonded because the bond line with the mistake was dropped, an instance
/// that failed and left its source unconnected, ...) are located earlier in the file and the
/// problems are printed in source order. Known weakness of the reports, kept here so that the
/// test notices when it is fixed: then remove the case from this list.
const FIRST_ERROR_IS_A_FOLLOW_ON: &[&str] = &[];

/// The `*.bg` files of the corpus, sorted.
fn corpus() -> Vec<String> {
    let mut files: Vec<String> = std::fs::read_dir(root().join(DIR))
        .expect("read tests/malformed")
        .map(|e| {
            e.expect("directory entry")
                .file_name()
                .to_string_lossy()
                .into_owned()
        })
        .filter(|n| n.ends_with(".bg"))
        .collect();
    files.sort();
    files
}

/// The message a corpus file declares with `# expect: ...`.
fn expected_message(src: &str) -> Option<String> {
    src.lines()
        .find_map(|l| l.strip_prefix("# expect:"))
        .map(|m| m.trim().to_string())
}

/// The error messages (the `×` lines, continuation lines joined) of a rendered report.
fn error_messages(stderr: &str) -> Vec<String> {
    let mut out: Vec<String> = Vec::new();
    let mut in_message = false;
    for line in stderr.lines() {
        if let Some(m) = line.strip_prefix("  × ") {
            out.push(m.trim_end().to_string());
            in_message = true;
        } else if let (true, Some(more)) = (in_message, line.strip_prefix("  │ ")) {
            let last = out.last_mut().expect("a message is open");
            last.push(' ');
            last.push_str(more.trim());
        } else {
            in_message = false;
        }
    }
    out
}

/// Does `stderr` hold a rustc-style location `[<path>:LINE:COLUMN]`?
fn has_location(stderr: &str, path: &str) -> bool {
    let needle = format!("[{path}:");
    stderr.match_indices(&needle).any(|(at, _)| {
        let rest = &stderr[at + needle.len()..];
        let Some((line, rest)) = rest.split_once(':') else {
            return false;
        };
        let Some((col, _)) = rest.split_once(']') else {
            return false;
        };
        let digits = |s: &str| !s.is_empty() && s.bytes().all(|b| b.is_ascii_digit());
        digits(line) && digits(col)
    })
}

/// Does `stderr` underline a span of the source (a `·` gutter line with `┬` or `─`)?
fn has_caret(stderr: &str) -> bool {
    stderr.lines().any(|l| {
        let t = l.trim_start();
        t.starts_with('·') && (t.contains('┬') || t.contains('─'))
    })
}

/// Does `stderr` carry a `help:` line or a non-empty label (`╰── text`)?
fn has_help_or_label(stderr: &str) -> bool {
    stderr.lines().any(|l| {
        l.trim_start().starts_with("help: ")
            || l.split_once("╰── ")
                .is_some_and(|(_, text)| !text.trim().is_empty())
    })
}

fn did_not_panic(o: &Output, stderr: &str) -> Result<(), String> {
    if o.status.code() == Some(101)
        || stderr.contains("panicked")
        || stderr.contains("internal error")
    {
        return Err(format!(
            "bgfdi crashed (status {:?}):\n{stderr}",
            o.status.code()
        ));
    }
    Ok(())
}

/// Check one corpus file; returns its first error message and its expected message.
fn check_case(file: &str) -> Result<(String, String), String> {
    let path = format!("{DIR}/{file}");
    let src =
        std::fs::read_to_string(root().join(&path)).map_err(|e| format!("cannot read: {e}"))?;
    let expected = match expected_message(&src) {
        Some(m) => m,
        None if src.trim().is_empty() => EMPTY_FILE_MESSAGE.to_string(),
        None => return Err("no `# expect: MESSAGE` line".into()),
    };

    let o = bgfdi(&["check", &path]);
    let (_, stderr) = texts(&o);
    did_not_panic(&o, &stderr)?;
    let mut wrong = Vec::new();
    if o.status.code() != Some(1) {
        wrong.push(format!("exit status {:?}, expected 1", o.status.code()));
    }
    if !has_location(&stderr, &path) {
        wrong.push(format!("no location `[{path}:LINE:COLUMN]`"));
    }
    // An empty file has no source line to underline.
    if !src.trim().is_empty() && !has_caret(&stderr) {
        wrong.push("no caret/underline under the source".into());
    }
    if !has_help_or_label(&stderr) {
        wrong.push("neither a `help:` line nor a label".into());
    }
    if !stderr.contains(&format!("error: {path} could not be used: ")) {
        wrong.push("no closing `error: ... could not be used` line".into());
    }
    let messages = error_messages(&stderr);
    let first = messages.first().cloned().unwrap_or_default();
    if !messages.contains(&expected) {
        wrong.push(format!(
            "expected error `{expected}` not printed; errors: {messages:?}"
        ));
    } else if FIRST_ERROR_IS_A_FOLLOW_ON.contains(&file) {
        if first == expected {
            wrong.push(
                "the expected error is now printed first: remove the file from FIRST_ERROR_IS_A_FOLLOW_ON"
                    .into(),
            );
        }
    } else if first != expected {
        wrong.push(format!("first error is `{first}`, expected `{expected}`"));
    }
    if !wrong.is_empty() {
        return Err(format!("{}\n--- stderr ---\n{stderr}", wrong.join("\n")));
    }

    let stem = file.trim_end_matches(".bg");
    // Collect a golden mismatch like any other failure, so one run lists every case.
    let name = format!("malformed/{stem}.txt");
    std::panic::catch_unwind(|| golden(&name, &stderr)).map_err(|e| {
        e.downcast_ref::<String>()
            .cloned()
            .unwrap_or_else(|| "differs from its golden file".into())
    })?;
    Ok((first, expected))
}

#[test]
fn every_malformed_model_is_refused_with_its_own_located_message() {
    let files = corpus();
    assert!(
        files.len() >= 30,
        "the corpus has only {} files, expected at least 30",
        files.len()
    );

    let mut failures = Vec::new();
    // message -> file, for the distinctness checks.
    let mut by_expected: BTreeMap<String, String> = BTreeMap::new();
    let mut by_first: BTreeMap<String, String> = BTreeMap::new();
    for file in &files {
        match check_case(file) {
            Ok((first, expected)) => {
                if let Some(other) = by_expected.insert(expected.clone(), file.clone()) {
                    failures.push(format!("{file} and {other} both expect `{expected}`"));
                }
                if !FIRST_ERROR_IS_A_FOLLOW_ON.contains(&file.as_str()) {
                    if let Some(other) = by_first.insert(first.clone(), file.clone()) {
                        failures.push(format!("{file} and {other} both print first `{first}`"));
                    }
                }
            }
            Err(why) => failures.push(format!("{DIR}/{file}: {why}")),
        }
    }
    for f in FIRST_ERROR_IS_A_FOLLOW_ON {
        if !files.iter().any(|x| x == f) {
            failures.push(format!(
                "FIRST_ERROR_IS_A_FOLLOW_ON names {f}, which is not in the corpus"
            ));
        }
    }
    assert!(
        failures.is_empty(),
        "{} problem(s):\n\n{}",
        failures.len(),
        failures.join("\n\n")
    );
}

#[test]
fn every_malformed_golden_file_has_its_model() {
    let dir = root().join("tests/golden/malformed");
    let Ok(entries) = std::fs::read_dir(&dir) else {
        return; // nothing blessed yet
    };
    let models = corpus();
    for e in entries {
        let name = e.unwrap().file_name().to_string_lossy().into_owned();
        let stem = name.trim_end_matches(".txt");
        assert!(
            models.contains(&format!("{stem}.bg")),
            "tests/golden/malformed/{name} has no model {DIR}/{stem}.bg: delete it"
        );
    }
}

#[test]
fn a_missing_file_is_named_in_the_message() {
    let path = "tests/malformed/no_such_model.bg";
    assert!(!root().join(path).exists());
    let o = bgfdi(&["check", path]);
    let (_, stderr) = texts(&o);
    did_not_panic(&o, &stderr).unwrap();
    assert!(
        !o.status.success(),
        "a missing file was accepted:\n{stderr}"
    );
    assert!(
        stderr.contains(path),
        "the message does not name the path:\n{stderr}"
    );
    assert!(stderr.contains("cannot read"), "unclear message:\n{stderr}");
}

#[test]
fn a_non_utf8_file_gets_a_clear_message() {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("malformed_non_utf8");
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("latin1.bg");
    // `café` in Latin-1: byte 0xE9 is not valid UTF-8.
    std::fs::write(&file, b"model caf\xe9\nR r1 = 1\n").unwrap();
    let path = file.to_str().expect("a UTF-8 temporary path");
    let o = bgfdi(&["check", path]);
    let (_, stderr) = texts(&o);
    did_not_panic(&o, &stderr).unwrap();
    assert!(
        !o.status.success(),
        "a non-UTF-8 file was accepted:\n{stderr}"
    );
    assert!(
        stderr.contains(path),
        "the message does not name the path:\n{stderr}"
    );
    assert!(stderr.contains("not UTF-8"), "unclear message:\n{stderr}");
    assert!(
        stderr.contains("offset 9"),
        "the message does not say where the bad byte is:\n{stderr}"
    );
}
