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

/// Peak resident memory (KiB) of `bgfdi args`, from `wait4` on that process alone. A
/// failed run panics with its status and what it printed on stderr.
// The child is reaped by `wait4`, which std's `wait` cannot replace (it reports no usage).
#[allow(clippy::zombie_processes)]
fn peak_rss_kib(args: &[&str], stderr_file: &Path) -> i64 {
    let child = std::process::Command::new(env!("CARGO_BIN_EXE_bgfdi"))
        .args(args)
        .current_dir(common::root())
        .stdout(std::process::Stdio::null())
        .stderr(std::fs::File::create(stderr_file).unwrap())
        .spawn()
        .expect("run bgfdi");
    let mut status = 0;
    // SAFETY: an all-zero rusage is a valid value; wait4 fills it for our own child.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    let pid = unsafe { libc::wait4(child.id() as i32, &mut status, 0, &mut usage) };
    assert_eq!(pid, child.id() as i32);
    let code = libc::WEXITSTATUS(status);
    assert!(
        libc::WIFEXITED(status) && code == 0,
        "bgfdi {} failed (wait status {status}):\n{}",
        args.join(" "),
        std::fs::read_to_string(stderr_file).unwrap_or_default()
    );
    usage.ru_maxrss
}

/// Rows of a CSV file (header excluded), counted line by line so that the test process
/// stays small for the runs it starts next.
fn csv_rows(p: &Path) -> usize {
    use std::io::BufRead;
    let f = std::io::BufReader::new(std::fs::File::open(p).unwrap());
    f.lines().count() - 1
}

/// Memory that does not grow with the run: a run 10 times as long (1,000,001 samples at
/// 10 kHz) peaks within 2 MiB of the short one, to CSV and to Parquet. Holding one number
/// per sample (8 bytes, e.g. the sample times) would add 7 MiB; holding the run, 30 MiB.
/// The files are kept small (an RC circuit: 4 columns, 70 MB of CSV at most, one file
/// on disk at a time) so that the test needs little free space.
#[test]
fn a_long_run_streams_to_csv_and_parquet_in_constant_memory() {
    let d = dir("memory");
    let run = |name: &str, t_end: &str| -> (PathBuf, i64) {
        let out = d.join(name);
        let kib = peak_rss_kib(
            &[
                "simulate",
                "tests/models/rc.bg",
                "--t-end",
                t_end,
                "--noise",
                "0.01",
                "--out",
                s(&out),
            ],
            &d.join("stderr.txt"),
        );
        (out, kib)
    };
    // CSV: count each file's rows and remove it before the next run.
    let (short, short_kib) = run("short.csv", "10");
    assert_eq!(csv_rows(&short), 100_001);
    std::fs::remove_file(&short).unwrap();
    let (long, long_kib) = run("long.csv", "100");
    assert_eq!(csv_rows(&long), 1_000_001);
    std::fs::remove_file(&long).unwrap();
    let mut peaks = vec![("csv", short_kib, long_kib)];
    // Parquet: both runs first, then read back (reading grows the test process).
    let (short, short_kib) = run("short.parquet", "10");
    let (long, long_kib) = run("long.parquet", "100");
    peaks.push(("parquet", short_kib, long_kib));
    for (p, rows) in [(short, 100_001), (long, 1_000_001)] {
        let bytes = std::fs::read(&p).unwrap();
        let t = bgfdi_sim::table::read_parquet(bytes, &["t"]).unwrap();
        assert_eq!(
            t.columns[0].as_ref().unwrap().len(),
            rows,
            "{}",
            p.display()
        );
        std::fs::remove_file(&p).unwrap();
    }
    for (format, short_kib, long_kib) in peaks {
        assert!(
            long_kib < 64 * 1024,
            "{format}: peak RSS {long_kib} KiB for 1,000,001 samples"
        );
        assert!(
            long_kib - short_kib < 2 * 1024,
            "{format}: peak RSS grew from {short_kib} KiB (100,001 samples) to {long_kib} KiB (1,000,001 samples)"
        );
    }
    let _ = std::fs::remove_dir_all(&d);
}
