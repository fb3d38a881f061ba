//! `bgfdi simulate`: run a simulation, write the CSV and the plot.

use crate::files;
use crate::report::load;
use anyhow::{bail, Context, Result};
use bgfdi_plot::{render, Figure, Format, Panel, Series};
use bgfdi_sim::{simulate_with_progress, Method, SimOptions, SimResult};
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

/// Options of the `simulate` command.
pub struct SimulateArgs {
    pub model: PathBuf,
    pub t_end: f64,
    pub rate: f64,
    pub fault: Option<String>,
    pub noise: f64,
    pub seed: u64,
    pub method: String,
    pub rtol: f64,
    pub atol: f64,
    pub out: PathBuf,
    pub plot: Option<PathBuf>,
    pub force: bool,
}

fn plot_format(p: &Path) -> Result<Format> {
    let ext = p.extension().and_then(|e| e.to_str()).unwrap_or("");
    match Format::from_extension(ext) {
        Some(f) => Ok(f),
        None => bail!(
            "cannot tell the plot format from `{}`: use a .svg or .png file name",
            p.display()
        ),
    }
}

/// Plot sensors against time, one panel per sensor, the fault time marked.
pub fn sensor_figure<'a>(model_name: &str, run: &'a SimResult, fault: Option<&str>) -> Figure<'a> {
    let panels = run
        .sensor_names
        .iter()
        .enumerate()
        .map(|(k, name)| {
            let mut series = vec![Series::new(format!("{name} (measured)"), &run.sensors[k])];
            if run.noise_sigma[k] > 0.0 || fault.is_some() {
                series.push(Series::new(format!("{name} (true)"), &run.sensors_true[k]));
            }
            Panel {
                title: name.clone(),
                series,
                hlines: vec![],
            }
        })
        .collect();
    let title = match fault {
        Some(f) => format!("{model_name}: fault {f}"),
        None => format!("{model_name}: normal operation"),
    };
    Figure {
        title,
        t: &run.t,
        panels,
        vlines: run
            .fault_time
            .map(|t| vec![(t, format!("fault at {t} s"))])
            .unwrap_or_default(),
    }
}

pub fn run(a: SimulateArgs) -> Result<ExitCode> {
    let method = Method::from_name(&a.method).with_context(|| {
        format!(
            "unknown method `{}`: choose esdirk34 (default), trbdf2 or bdf",
            a.method
        )
    })?;
    // Refuse to overwrite before doing any work.
    for p in std::iter::once(&a.out).chain(a.plot.as_ref()) {
        files::check_output(p, a.force)?;
    }
    let mut paths: Vec<(&str, &std::path::Path)> = vec![("the model", &a.model), ("--out", &a.out)];
    if let Some(p) = &a.plot {
        paths.push(("--plot", p));
    }
    files::check_distinct(&paths)?;
    let plot_fmt = a.plot.as_deref().map(plot_format).transpose()?;
    let Some(l) = load(&a.model)? else {
        return Ok(ExitCode::from(1));
    };
    // The samples are held in memory (measured and true sensor columns, states); the
    // output file is streamed from them.
    crate::check_run_size(
        "simulate",
        1,
        a.t_end,
        a.rate,
        crate::sample_columns(&l.model),
        3.0,
        crate::allow_large(),
    )?;
    let opts = SimOptions {
        t_end: a.t_end,
        rate: a.rate,
        fault: a.fault.clone(),
        noise: a.noise,
        seed: a.seed,
        method,
        rtol: a.rtol,
        atol: a.atol,
        ..Default::default()
    };
    let bar = if std::io::stderr().is_terminal() {
        let pb = indicatif::ProgressBar::new(1000);
        pb.set_style(
            indicatif::ProgressStyle::with_template(
                "{spinner} simulating [{bar:40}] t = {msg} s ({elapsed})",
            )
            .expect("valid progress template")
            .progress_chars("=> "),
        );
        Some(pb)
    } else {
        None
    };
    let started = std::time::Instant::now();
    let result = simulate_with_progress(&l.model, &opts, &mut |t| {
        if let Some(pb) = &bar {
            // Only show the bar for runs long enough to need it.
            if started.elapsed().as_millis() > 300 {
                pb.set_position((1000.0 * t / opts.t_end) as u64);
                pb.set_message(format!("{t:.4}"));
            }
        }
    });
    if let Some(pb) = &bar {
        pb.finish_and_clear();
    }
    let run = match result {
        Ok(r) => r,
        Err(e) => {
            eprintln!("error: simulation of {} failed: {e}", a.model.display());
            if matches!(e, bgfdi_sim::SimError::Solver { .. }) {
                // The library's hint names no option; these are `simulate`'s (calibrate,
                // diagnose and campaign use the defaults and have none).
                eprintln!(
                    "  hint: `bgfdi simulate` chooses the method with --method (esdirk34, trbdf2, bdf; now {}) and the tolerances with --rtol/--atol (now {:e}/{:e})",
                    a.method, a.rtol, a.atol
                );
            }
            return Ok(ExitCode::from(1));
        }
    };
    let names = run.sensor_names.iter().chain(&run.state_names);
    let cols = run.sensors.iter().chain(&run.states);
    crate::check_finite_table(
        &format!("the simulation of `{}`", a.model.display()),
        &run.t,
        names.map(String::as_str).zip(cols.map(Vec::as_slice)),
    )?;
    let parquet = bgfdi_sim::table::is_parquet(&a.out);
    files::write_atomic_with(&a.out, a.force, &mut |w| {
        if parquet {
            run.write_parquet(w)
        } else {
            run.write_csv(w)
        }
    })?;
    eprintln!(
        "wrote {} ({} samples, {} steps, {} switching events, {:.1} ms)",
        a.out.display(),
        run.t.len(),
        run.stats.steps,
        run.stats.switches,
        started.elapsed().as_secs_f64() * 1e3
    );
    if run.stats.jacobian_regularized > 0 {
        eprintln!(
            "note: the Jacobian had infinite entries at {} evaluation(s) (a law with an infinite slope, e.g. sqrt at 0); they were left out of the solver's iteration matrix (docs/numerics.md)",
            run.stats.jacobian_regularized
        );
    }
    if let (Some(p), Some(fmt)) = (&a.plot, plot_fmt) {
        let fig = sensor_figure(&l.model.name, &run, a.fault.as_deref());
        let bytes = render(&fig, fmt)?;
        files::write_atomic(p, &bytes, a.force)?;
        eprintln!("wrote {}", p.display());
    }
    Ok(ExitCode::SUCCESS)
}
