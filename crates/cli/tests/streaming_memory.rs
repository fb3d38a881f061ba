//! `bgfdi simulate` streams a run to its file: memory is constant in the run's length, to
//! CSV and to Parquet. Alone in its test binary, so that the test process is small when it
//! starts the runs (a child's peak resident size starts from its parent's at fork).

mod common;

use std::path::{Path, PathBuf};

fn dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("bgfdi-stream-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// Peak resident memory (KiB) of `bgfdi args` and its exit status, from `wait4` on that
/// process alone.
// The child is reaped by `wait4`, which std's `wait` cannot replace (it reports no usage).
#[allow(clippy::zombie_processes)]
fn peak_rss_kib(args: &[&str]) -> (i32, i64) {
    let child = std::process::Command::new(env!("CARGO_BIN_EXE_bgfdi"))
        .args(args)
        .current_dir(common::root())
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("run bgfdi");
    let mut status = 0;
    // SAFETY: an all-zero rusage is a valid value; wait4 fills it for our own child.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    let pid = unsafe { libc::wait4(child.id() as i32, &mut status, 0, &mut usage) };
    assert_eq!(pid, child.id() as i32);
    (libc::WEXITSTATUS(status), usage.ru_maxrss)
}

#[test]
fn a_200_s_run_at_10_khz_streams_to_csv_and_parquet_in_constant_memory() {
    let d = dir("memory");
    // 2,000,001 samples of 10 columns: 160 MB as numbers, 410 MB as CSV text.
    let mut peaks = Vec::new();
    for name in ["long.csv", "long.parquet"] {
        let out = d.join(name);
        let (code, kib) = peak_rss_kib(&[
            "simulate",
            "models/ema.bg",
            "--t-end",
            "200",
            "--noise",
            "0.01",
            "--out",
            s(&out),
        ]);
        assert_eq!(code, 0, "{name}");
        peaks.push((name, kib));
    }
    // Read back only after both runs.
    for (name, kib) in peaks {
        assert!(kib < 150 * 1024, "{name}: peak RSS {kib} KiB");
        let out = d.join(name);
        let rows = if name.ends_with(".csv") {
            std::fs::read_to_string(&out).unwrap().lines().count() - 1
        } else {
            let bytes = std::fs::read(&out).unwrap();
            let t = bgfdi_sim::table::read_parquet(bytes, &["t"]).unwrap();
            t.columns[0].as_ref().unwrap().len()
        };
        assert_eq!(rows, 2_000_001, "{name}");
        let _ = std::fs::remove_file(&out);
    }
}
