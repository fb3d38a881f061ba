//! A reader that closes stdout early (`bgfdi ... | head`) is not an internal error: the
//! command exits quietly with the shell's SIGPIPE status (141).

mod common;

use std::io::Read;
use std::process::{Command, Stdio};

#[test]
fn a_closed_stdout_ends_the_command_quietly() {
    // Every command that prints to stdout: `bgfdi equations big.bg | head -n1` and
    // `fsm`/`dbg --format json | head` panicked as internal errors.
    for args in [
        &["fsm", "models/ema.bg", "--format", "json"][..],
        &["fsm", "models/ema.bg"],
        &["dbg", "models/ema.bg", "--format", "json"],
        &["dbg", "models/ema.bg"],
        &["equations", "models/ema.bg"],
        &["equations", "models/ema.bg", "--format", "json"],
        &["check", "models/ema.bg", "--format", "json"],
    ] {
        // The read end is closed before the command starts: every write it makes fails
        // (closing it after the spawn raced with a fast command, whose whole output
        // could fit in the pipe's buffer first).
        let (reader, writer) = std::io::pipe().expect("a pipe");
        drop(reader);
        let mut child = Command::new(env!("CARGO_BIN_EXE_bgfdi"))
            .args(args)
            .current_dir(common::root())
            .env("NO_COLOR", "1")
            .stdout(writer)
            .stderr(Stdio::piped())
            .spawn()
            .expect("run bgfdi");
        let mut err = String::new();
        child
            .stderr
            .take()
            .unwrap()
            .read_to_string(&mut err)
            .unwrap();
        let status = child.wait().unwrap();
        assert!(!err.contains("internal error"), "{args:?}: {err}");
        assert!(!err.contains("panicked"), "{args:?}: {err}");
        assert_eq!(status.code(), Some(141), "{args:?}: {err}");
    }
}
