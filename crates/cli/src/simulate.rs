//! `bgfdi simulate`: run a simulation, write the CSV and the plot.

use crate::files;
use crate::report::load;
use anyhow::{bail, Context, Result};
use bgfdi_plot::{render, Figure, Format, Panel, Series};
use bgfdi_sim::{Method, SimOptions, SimResult, Simulator};
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

/// Options of the `simulate` command.
pub struct SimulateArgs {
    pub model: PathBuf,
    pub t_end: f64,
    pub rate: f64,
    /// Fault modes to inject together (none: fault-free).
    pub fault: Vec<String>,
    pub noise: f64,
    pub seed: u64,
    pub method: String,
    pub rtol: f64,
    pub atol: f64,
    pub linear_algebra: LinearAlgebraArg,
    pub out: PathBuf,
    pub plot: Option<PathBuf>,
    pub force: bool,
}

/// `--linear-algebra`.
#[derive(Copy, Clone, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum LinearAlgebraArg {
    Auto,
    Dense,
    Sparse,
}

impl From<LinearAlgebraArg> for bgfdi_sim::LinearAlgebra {
    fn from(a: LinearAlgebraArg) -> Self {
        match a {
            LinearAlgebraArg::Auto => bgfdi_sim::LinearAlgebra::Auto,
            LinearAlgebraArg::Dense => bgfdi_sim::LinearAlgebra::Dense,
            LinearAlgebraArg::Sparse => bgfdi_sim::LinearAlgebra::Sparse,
        }
    }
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
            "unknown method `{}`: choose bdf (default), esdirk34 or trbdf2",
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
    let Some(mut l) = load(&a.model)? else {
        return Ok(ExitCode::from(1));
    };
    let fault = l.inject(&a.fault)?;
    // With --plot the run is kept in memory for the figure; without, it is streamed to
    // the file sample by sample and memory stays constant in the run's length.
    // Streamed, the same budget bounds the file instead, whose size is about that of the
    // numbers the kept run would hold (measured and true sensors, states).
    crate::check_run_size(
        if a.plot.is_some() {
            "simulate"
        } else {
            "simulate (streamed to the file, counted as its size)"
        },
        1,
        a.t_end,
        a.rate,
        crate::sample_columns(&l.model),
        if a.plot.is_some() { 2.0 } else { 1.0 },
        crate::allow_large(),
    )?;
    let opts = SimOptions {
        t_end: a.t_end,
        rate: a.rate,
        fault: fault.clone(),
        noise: a.noise,
        seed: a.seed,
        method,
        rtol: a.rtol,
        atol: a.atol,
        linear_algebra: a.linear_algebra.into(),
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
    let mut progress = |t: f64| {
        if let Some(pb) = &bar {
            // Only show the bar for runs long enough to need it.
            if started.elapsed().as_millis() > 300 {
                pb.set_position((1000.0 * t / opts.t_end) as u64);
                pb.set_message(format!("{t:.4}"));
            }
        }
    };
    let what = format!("the simulation of `{}`", a.model.display());
    let sim = Simulator::new(&l.model, fault.as_deref());
    // What the run reports, and the run itself when a figure needs it.
    let mut kept: Option<SimResult> = None;
    let mut failed: Option<bgfdi_sim::SimError> = None;
    let mut stats = None;
    let written = match &sim {
        Err(_) => Ok(()),
        Ok(sim) if a.plot.is_some() => match sim.run_with_progress(&opts, &mut progress) {
            Ok(run) => {
                let names = run.sensor_names.iter().chain(&run.state_names);
                let cols = run.sensors.iter().chain(&run.states);
                crate::check_finite_table(
                    &what,
                    &run.t,
                    names.map(String::as_str).zip(cols.map(Vec::as_slice)),
                )?;
                let r = files::write_atomic_with(&a.out, a.force, &mut |w| {
                    run.write_for_path(&a.out, w)
                });
                stats = Some((run.t.len(), run.stats.clone()));
                kept = Some(run);
                r
            }
            Err(e) => {
                failed = Some(e);
                Ok(())
            }
        },
        Ok(sim) => {
            let eqs = sim.equations();
            let names: Vec<&str> = eqs
                .outputs
                .iter()
                .map(|o| o.name.as_str())
                .chain(eqs.states.iter().map(|x| x.name.as_str()))
                .collect();
            files::write_atomic_with(&a.out, a.force, &mut |w| {
                let mut rows = bgfdi_sim::table::Rows::for_path(&a.out, w, &names)?;
                let run = sim.stream(&opts, &mut progress, &mut |s| {
                    let values = s.sensors.iter().chain(s.states);
                    if let Some((k, v)) = values.enumerate().find(|(_, v)| !v.is_finite()) {
                        return Err(format!(
                            "{what}: column `{}` is {v} at t = {} s (sample {}); no file was written\n  hint: a value beyond the range of f64 (an absurd --noise level, a diverging model), or a law outside its domain",
                            names[k], s.t, s.index
                        )
                        .into());
                    }
                    rows.row(s.t, &[s.sensors, s.states]).map_err(|e| {
                        format!("cannot write `{}`: {e}", a.out.display()).into()
                    })
                });
                match run {
                    Ok(summary) => {
                        stats = Some((summary.samples, summary.stats));
                        rows.finish()
                    }
                    Err(e) => {
                        failed = Some(e);
                        Err(std::io::Error::other("the simulation failed"))
                    }
                }
            })
        }
    };
    if let Some(pb) = &bar {
        pb.finish_and_clear();
    }
    let failed = match sim {
        Err(e) => Some(e),
        Ok(_) => failed,
    };
    if let Some(e) = failed {
        if let bgfdi_sim::SimError::Sink(msg) = &e {
            // A value the file must not hold (the sink's own, complete message).
            anyhow::bail!("{msg}");
        }
        eprintln!("error: simulation of {} failed: {e}", a.model.display());
        if matches!(e, bgfdi_sim::SimError::Solver { .. }) {
            // The library's hint names no option; these are `simulate`'s (calibrate,
            // diagnose and campaign use the defaults and have none).
            eprintln!(
                "  hint: `bgfdi simulate` chooses the method with --method (bdf, esdirk34, trbdf2; now {}) and the tolerances with --rtol/--atol (now {:e}/{:e})",
                a.method, a.rtol, a.atol
            );
        }
        return Ok(ExitCode::from(1));
    }
    written?;
    let (samples, stats) = stats.expect("a run that did not fail reports its counters");
    eprintln!(
        "wrote {} ({} samples, {} steps, {} switching events, {:.1} ms)",
        a.out.display(),
        samples,
        stats.steps,
        stats.switches,
        started.elapsed().as_secs_f64() * 1e3
    );
    if stats.jacobian_regularized > 0 {
        eprintln!(
            "note: the Jacobian had infinite entries at {} evaluation(s) (a law with an infinite slope, e.g. sqrt at 0); they were left out of the solver's iteration matrix (docs/numerics.md)",
            stats.jacobian_regularized
        );
    }
    if let (Some(p), Some(fmt), Some(run)) = (&a.plot, plot_fmt, &kept) {
        let fig = sensor_figure(&l.model.name, run, fault.as_deref());
        let bytes = render(&fig, fmt)?;
        files::write_atomic(p, &bytes, a.force)?;
        eprintln!("wrote {}", p.display());
    }
    Ok(ExitCode::SUCCESS)
}
