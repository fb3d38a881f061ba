//! bgfdi against SciPy on the EMA (models/ema.bg, 2 s at 10 kHz output, 20,001 samples),
//! the ratios measured in the same `cargo bench` run:
//!
//! * `ema_vs_scipy/process`: the whole `bgfdi simulate models/ema.bg --out run.csv`
//!   process at its defaults (BDF, rtol 1e-8, atol 1e-12: 4.7e-6 worst relative error),
//!   spawned and waited for;
//! * `ema_vs_scipy/in_process`: `bgfdi_sim::simulate` at the same defaults (derivation,
//!   compilation, integration, dense output), in this process.
//!
//! Then SciPy's LSODA in-process, through `benches/baselines/ema_scipy.py` (its own timer
//! around `solve_ivp` only): at rtol 1e-6 / atol 1e-9 (its usual settings) and the time it
//! needs to reach a 1e-5 error (its work–precision sweep). The ratios are printed at the
//! end. Without the baseline's environment (`bash benches/baselines/setup.sh`) the SciPy
//! part is skipped with a message. Run with `cargo bench -p bgfdi --bench vs_scipy`.

use criterion::{black_box, criterion_group, criterion_main, Criterion};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../..")
        .canonicalize()
        .expect("repository root")
}

fn bgfdi_process(out: &Path) {
    let st = Command::new(env!("CARGO_BIN_EXE_bgfdi"))
        .args(["simulate", "models/ema.bg", "--force", "--out"])
        .arg(out)
        .current_dir(root())
        .output()
        .expect("run bgfdi");
    assert!(
        st.status.success(),
        "{}",
        String::from_utf8_lossy(&st.stderr)
    );
}

/// A number after `"key": ` in a JSON line (the baseline prints flat JSON objects).
fn field(line: &str, key: &str) -> Option<f64> {
    let at = line.find(&format!("\"{key}\": "))? + key.len() + 4;
    let rest = &line[at..];
    let end = rest.find([',', '}']).unwrap_or(rest.len());
    rest[..end].trim().parse().ok()
}

/// LSODA's in-process seconds and error at rtol 1e-6 / atol 1e-9, and its seconds to
/// reach a 1e-5 error.
fn scipy() -> Result<(f64, f64, f64), String> {
    let py = root().join("benches/baselines/.venv/bin/python");
    if !py.exists() {
        return Err("no baseline environment: run `bash benches/baselines/setup.sh` first".into());
    }
    let script = root().join("benches/baselines/ema_scipy.py");
    let run = |args: &[&str]| -> Result<String, String> {
        let o = Command::new(&py)
            .arg(&script)
            .args(args)
            .current_dir(root())
            .output()
            .map_err(|e| format!("cannot run the baseline: {e}"))?;
        if !o.status.success() {
            return Err(String::from_utf8_lossy(&o.stderr).into_owned());
        }
        Ok(String::from_utf8_lossy(&o.stdout).into_owned())
    };
    let plain = run(&["--teval", "--methods", "LSODA", "--reps", "5"])?;
    let line = plain
        .lines()
        .find(|l| l.contains("\"LSODA\""))
        .ok_or("no LSODA line")?;
    let secs = field(line, "seconds").ok_or("no seconds")?;
    let err = field(line, "max_rel_err").ok_or("no error")?;
    let wp = run(&["--work-precision", "--per-decade", "2", "--reps", "3"])?;
    let line = wp
        .lines()
        .find(|l| l.contains("work-precision-target"))
        .ok_or("no work-precision target line")?;
    let at_1e5 = field(line, "interpolated_seconds")
        .or_else(|| field(line, "first_seconds"))
        .ok_or("no time to 1e-5")?;
    Ok((secs, err, at_1e5))
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn bench(c: &mut Criterion) {
    let dir = std::env::temp_dir().join(format!("bgfdi-vs-scipy-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let out = dir.join("run.csv");
    let src = std::fs::read_to_string(root().join("models/ema.bg")).unwrap();
    let model = bgfdi_model::parse_model("ema.bg", &src).unwrap();
    let opts = bgfdi_sim::SimOptions::default();
    let mut g = c.benchmark_group("ema_vs_scipy");
    g.bench_function("process", |b| b.iter(|| bgfdi_process(black_box(&out))));
    g.bench_function("in_process", |b| {
        b.iter(|| black_box(bgfdi_sim::simulate(black_box(&model), &opts).unwrap()))
    });
    g.finish();
    // Our own medians for the ratios, taken right before SciPy's.
    let time = |f: &mut dyn FnMut()| {
        median(
            (0..15)
                .map(|_| {
                    let t = Instant::now();
                    f();
                    t.elapsed().as_secs_f64()
                })
                .collect(),
        )
    };
    let process = time(&mut || bgfdi_process(&out));
    let in_process = time(&mut || {
        black_box(bgfdi_sim::simulate(&model, &opts).unwrap());
    });
    eprintln!(
        "\nbgfdi at its defaults (BDF, rtol {:e}, atol {:e}): whole process {:.1} ms, in-process {:.2} ms (medians of 15)",
        opts.rtol,
        opts.atol,
        process * 1e3,
        in_process * 1e3
    );
    match scipy() {
        Ok((secs, err, at_1e5)) => {
            eprintln!(
                "SciPy LSODA in-process: {:.1} ms at rtol 1e-6 / atol 1e-9 (error {err:.2e}), {:.1} ms to reach 1e-5",
                secs * 1e3,
                at_1e5 * 1e3
            );
            eprintln!(
                "ratios: process vs LSODA at 1e-6: {:.1}x; process vs LSODA at 1e-5: {:.1}x (goal 10x); in-process vs LSODA at 1e-5: {:.1}x (goal 30x)",
                secs / process,
                at_1e5 / process,
                at_1e5 / in_process
            );
        }
        Err(why) => eprintln!("SciPy baseline skipped: {why}"),
    }
    let _ = std::fs::remove_dir_all(&dir);
}

fn config() -> Criterion {
    Criterion::default()
        .sample_size(20)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(4))
}

criterion_group! {
    name = benches;
    config = config();
    targets = bench
}
criterion_main!(benches);
