//! Structured fuzzing of the whole `bgfdi` command line, in-process
//! (`bgfdi_cli::run_args`): the input is decoded (`arbitrary`) into a subcommand, its
//! options with fuzzed values (0, -0, negative, NaN, ±inf, 1e300, subnormal, malformed
//! text, in range), output paths of every kind (new file of any extension, existing file,
//! a folder, a missing folder, the model itself) and one of the repository's small models,
//! optionally mutated at the text level (insert, delete, replace, splice from another model,
//! truncate, replace a number). Measurement and thresholds files are simulated and
//! calibrated by the CLI itself first (`simulate`, `calibrate`), or are fuzzed text, or
//! wrong files.
//!
//! Runs stay tiny so that an input takes milliseconds: in-range `--t-end` values are mapped
//! to at most 0.05 s (0.2 s for the commands that calibrate: calibration refuses runs
//! shorter than twice the residuals' 61 ms warm-up), `--rate` to at most 5 kHz,
//! `--runs`/`--cal-runs` to at most 2; values
//! outside the valid range (0, negative, non-finite, 1e300) are passed as they are, since
//! refusing them is what is tested. `demo` (the full EMA study at fixed sizes) is run only
//! up to its refusal to replace an existing report.
//!
//! A panic (in any thread) is a finding; a usage error (`Err`) or a non-zero exit code is
//! not. Run with `-close_fd_mask=3` (the CLI prints); `fuzz/run.sh cli` does, and replays a
//! crash without it to show the panic message.
#![no_main]

use arbitrary::Arbitrary;
use libfuzzer_sys::fuzz_target;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// Small models of the repository (and the two shipped ones), a few malformed ones.
const MODELS: &[(&str, &str)] = &[
    ("rc.bg", include_str!("../../tests/models/rc.bg")),
    (
        "voltage_divider.bg",
        include_str!("../../tests/models/voltage_divider.bg"),
    ),
    (
        "sqrt_tank.bg",
        include_str!("../../tests/models/sqrt_tank.bg"),
    ),
    (
        "orifice_meter_fdi.bg",
        include_str!("../../tests/models/orifice_meter_fdi.bg"),
    ),
    (
        "mass_spring_damper.bg",
        include_str!("../../tests/models/mass_spring_damper.bg"),
    ),
    (
        "speed_loop.bg",
        include_str!("../../tests/models/speed_loop.bg"),
    ),
    (
        "two_mass_one_sensor.bg",
        include_str!("../../tests/models/two_mass_one_sensor.bg"),
    ),
    (
        "dc_motor.bg",
        include_str!("../../tests/models/dc_motor.bg"),
    ),
    ("rlc.bg", include_str!("../../tests/models/rlc.bg")),
    (
        "fault_keep.bg",
        include_str!("../../tests/models/fault_keep.bg"),
    ),
    (
        "diode_loop.bg",
        include_str!("../../tests/models/diode_loop.bg"),
    ),
    (
        "algebraic_loop.bg",
        include_str!("../../tests/models/algebraic_loop.bg"),
    ),
    (
        "derivative_causality.bg",
        include_str!("../../tests/models/derivative_causality.bg"),
    ),
    (
        "nonmonotone_law.bg",
        include_str!("../../tests/models/nonmonotone_law.bg"),
    ),
    ("two_tank.bg", include_str!("../../models/two_tank.bg")),
    ("ema.bg", include_str!("../../models/ema.bg")),
    (
        "zero_capacitance.bg",
        include_str!("../../tests/malformed/zero_capacitance.bg"),
    ),
    (
        "singular_loop.bg",
        include_str!("../../tests/malformed/singular_loop.bg"),
    ),
    (
        "syntax_unterminated_string.bg",
        include_str!("../../tests/malformed/syntax_unterminated_string.bg"),
    ),
];

/// A measurement file in the EMA's format (the head of a simulated nominal run).
const EMA_HEAD: &str = include_str!("../seeds/parse_record/ema_nominal_head.csv");

/// A number option's value: in range three times out of four (each option maps it to its
/// range, see [`Num::text`]: the commands must get past their checks to go deep), else one of
/// the values the checks must refuse.
#[derive(Debug, Clone, Copy)]
enum Num {
    Small(u16),
    Zero,
    NegZero,
    Neg(u16),
    Nan,
    Inf,
    NegInf,
    Huge,
    Tiny,
    /// Not a number at all (a usage error).
    Bad(u8),
}

impl<'a> Arbitrary<'a> for Num {
    fn arbitrary(u: &mut arbitrary::Unstructured<'a>) -> arbitrary::Result<Self> {
        // An exhausted input reads zeros: in range.
        let k: u8 = u.arbitrary()?;
        Ok(match k {
            0..=191 => Num::Small(u.arbitrary()?),
            192..=199 => Num::Zero,
            200..=203 => Num::NegZero,
            204..=211 => Num::Neg(u.arbitrary()?),
            212..=219 => Num::Nan,
            220..=227 => Num::Inf,
            228..=231 => Num::NegInf,
            232..=239 => Num::Huge,
            240..=247 => Num::Tiny,
            _ => Num::Bad(u.arbitrary()?),
        })
    }

    fn size_hint(_depth: usize) -> (usize, Option<usize>) {
        (1, Some(3))
    }
}

impl Num {
    /// The argument text; `small` maps an in-range draw to the option's range.
    fn text(self, small: impl Fn(u16) -> f64) -> String {
        match self {
            Num::Zero => "0".into(),
            Num::NegZero => "-0".into(),
            Num::Neg(n) => format!("-{}", n as f64 / 7.0),
            Num::Nan => "NaN".into(),
            Num::Inf => "inf".into(),
            Num::NegInf => "-inf".into(),
            Num::Huge => "1e300".into(),
            Num::Tiny => "5e-324".into(),
            Num::Small(n) => format!("{}", small(n)),
            Num::Bad(k) => {
                ["", "1e", "abc", "0x10", "1_0", "1.2.3", "--", "١"][k as usize % 8].into()
            }
        }
    }
}

/// A count option's value (`--runs`, `--cal-runs`): at most 2 when valid; valid seven
/// times out of eight.
#[derive(Debug, Clone, Copy)]
enum Count {
    One,
    Two,
    Zero,
    Neg,
    Overflow,
    Bad,
}

impl<'a> Arbitrary<'a> for Count {
    fn arbitrary(u: &mut arbitrary::Unstructured<'a>) -> arbitrary::Result<Self> {
        let k: u8 = u.arbitrary()?;
        Ok(match k % 32 {
            0..=13 => Count::One,
            14..=27 => Count::Two,
            28 => Count::Zero,
            29 => Count::Neg,
            30 => Count::Overflow,
            _ => Count::Bad,
        })
    }

    fn size_hint(_depth: usize) -> (usize, Option<usize>) {
        (1, Some(1))
    }
}

impl Count {
    fn text(self) -> &'static str {
        match self {
            Count::Zero => "0",
            Count::One => "1",
            Count::Two => "2",
            Count::Neg => "-1",
            Count::Overflow => "18446744073709551616",
            Count::Bad => "two",
        }
    }
}

/// Simulation length: 0.05 s for an exhausted input, down to 5 ms.
fn t_end(n: u16) -> f64 {
    0.05 - (n % 46) as f64 / 1000.0
}
/// Length of the runs of the commands that calibrate (`calibrate`, `diagnose`, `campaign`):
/// the residuals' warm-up with the default settings is 61 ms and calibration refuses runs
/// shorter than twice that (auto designs can need 0.19 s), so 0.13 s for an exhausted
/// input, 5 ms to 0.2 s otherwise.
fn cal_t_end(n: u16) -> f64 {
    if n == 0 {
        0.13
    } else {
        0.2 - (n % 196) as f64 / 1000.0
    }
}
/// 5 kHz for an exhausted input; mostly at or above the residual filters' 2 kHz minimum,
/// one time in eight below it.
fn rate(n: u16) -> f64 {
    if n % 8 == 7 {
        (n % 2000 + 1) as f64
    } else {
        (5000 - n % 3001) as f64
    }
}
fn plain(n: u16) -> f64 {
    n as f64 / 100.0
}
fn fraction(n: u16) -> f64 {
    n as f64 / 10_000.0
}

/// A file name extension for an output.
#[derive(Arbitrary, Debug, Clone, Copy)]
enum Ext {
    Svg,
    Dot,
    Png,
    Csv,
    Json,
    Txt,
    UpperSvg,
    NoExt,
}

impl Ext {
    fn name(self) -> &'static str {
        match self {
            Ext::Svg => "out.svg",
            Ext::Dot => "out.dot",
            Ext::Png => "out.png",
            Ext::Csv => "out.csv",
            Ext::Json => "out.json",
            Ext::Txt => "out.txt",
            Ext::UpperSvg => "OUT.SVG",
            Ext::NoExt => "out",
        }
    }
}

/// Where an output goes.
#[derive(Arbitrary, Debug, Clone, Copy)]
enum Out {
    New(Ext),
    /// A file that exists already (replaced only with `--force`).
    Existing(Ext),
    /// The working folder itself.
    Folder,
    /// A file in a folder that does not exist.
    MissingFolder(Ext),
    /// The model file.
    Model,
}

/// A thresholds file.
#[derive(Arbitrary, Debug, Clone)]
enum Th {
    None,
    /// `bgfdi calibrate` of this model first (`--design default` or `auto`), at the
    /// command's rate or at 4 kHz.
    Calibrated {
        auto: bool,
        same_rate: bool,
    },
    Text(String),
    Missing,
    Folder,
    /// The model file given as a thresholds file.
    Model,
}

/// A measurement file.
#[derive(Arbitrary, Debug, Clone)]
enum Meas {
    /// `bgfdi simulate` of this model first, at the command's rate or at 4 kHz.
    Simulated {
        fault: Option<Fault>,
        noise: bool,
        same_rate: bool,
    },
    EmaHead,
    Text(String),
    Missing,
    Folder,
}

/// A fault mode name.
#[derive(Arbitrary, Debug, Clone)]
enum Fault {
    /// The model's n-th fault.
    Nth(u8),
    Unknown,
    Text(String),
}

/// Options shared by the residual commands.
#[derive(Arbitrary, Debug, Clone)]
struct ResOpts {
    filter_hz: Option<Num>,
    observer_tau: Option<Num>,
    estimate_initial_state: bool,
}

/// Calibration options.
#[derive(Arbitrary, Debug, Clone)]
struct CalOpts {
    cal_runs: Count,
    margin: Option<Num>,
    persistence: Option<Num>,
    design: Option<u8>,
    residual_design: Vec<(u8, Num, Num, bool)>,
}

#[derive(Arbitrary, Debug, Clone)]
enum Cmd {
    Check {
        format: u8,
        derivative: bool,
    },
    Equations {
        format: u8,
    },
    Draw {
        out: Out,
        force: bool,
        derivative: bool,
        dbg: bool,
    },
    Dbg {
        format: u8,
    },
    Fsm {
        format: u8,
        thresholds: Th,
    },
    Residuals {
        meas: Meas,
        out: Out,
        plot: Option<Out>,
        thresholds: Th,
        res: ResOpts,
        force: bool,
        rate: Num,
    },
    Calibrate {
        runs: Option<Count>,
        cal: CalOpts,
        noise: Option<Num>,
        t_end: Num,
        rate: Num,
        res: ResOpts,
        out: Out,
        force: bool,
    },
    Diagnose {
        fault: Option<Fault>,
        noise: Option<Num>,
        seed: Option<u64>,
        t_end: Num,
        rate: Num,
        thresholds: Th,
        meas: Option<Meas>,
        format: u8,
        plot: Option<Out>,
        cal: CalOpts,
        res: ResOpts,
        force: bool,
    },
    Campaign {
        runs: Count,
        noise: Option<Num>,
        t_end: Num,
        rate: Num,
        faults: Vec<Fault>,
        thresholds: Th,
        out: Option<Out>,
        mismatch: bool,
        cal: CalOpts,
        res: ResOpts,
        force: bool,
    },
    Simulate {
        t_end: Num,
        rate: Num,
        fault: Option<Fault>,
        noise: Option<Num>,
        seed: Option<u64>,
        method: Option<u8>,
        rtol: Option<Num>,
        atol: Option<Num>,
        out: Out,
        plot: Option<Out>,
        force: bool,
    },
    Demo {
        runs: Count,
        out: Out,
    },
}

/// A text mutation of the model.
#[derive(Arbitrary, Debug, Clone)]
enum Mutation {
    Insert {
        at: u16,
        text: String,
    },
    Delete {
        at: u16,
        len: u8,
    },
    Replace {
        at: u16,
        len: u8,
        text: String,
    },
    /// Copy a piece of another model in.
    Splice {
        model: u8,
        at: u16,
        from: u16,
        len: u8,
    },
    Truncate {
        at: u16,
    },
    /// Replace the n-th number literal.
    Number {
        nth: u8,
        value: Num,
    },
}

/// Extra raw arguments (clap's handling of the unexpected).
#[derive(Arbitrary, Debug, Clone, Copy)]
enum Extra {
    Help,
    Version,
    UnknownFlag,
    DoubleDash,
    RepeatFirst,
    EmptyArg,
}

#[derive(Arbitrary, Debug)]
struct Input {
    model: u8,
    mutations: Vec<Mutation>,
    cmd: Cmd,
    extra: Option<Extra>,
}

/// The per-process working folder.
fn workdir() -> &'static Path {
    static DIR: OnceLock<tempfile::TempDir> = OnceLock::new();
    DIR.get_or_init(|| {
        tempfile::Builder::new()
            .prefix("bgfdi-fuzz-cli-")
            .tempdir()
            .expect("create a temporary folder")
    })
    .path()
}

fn floor_boundary(s: &str, i: usize) -> usize {
    let mut i = i.min(s.len());
    while !s.is_char_boundary(i) {
        i -= 1;
    }
    i
}

fn mutate(src: &mut String, m: &Mutation) {
    let pos = |at: u16, s: &str| {
        floor_boundary(
            s,
            if s.is_empty() {
                0
            } else {
                at as usize % (s.len() + 1)
            },
        )
    };
    match m {
        Mutation::Insert { at, text } => {
            let i = pos(*at, src);
            src.insert_str(i, text);
        }
        Mutation::Delete { at, len } => {
            let i = pos(*at, src);
            let j = floor_boundary(src, i + *len as usize);
            src.replace_range(i..j, "");
        }
        Mutation::Replace { at, len, text } => {
            let i = pos(*at, src);
            let j = floor_boundary(src, i + *len as usize);
            src.replace_range(i..j, text);
        }
        Mutation::Splice {
            model,
            at,
            from,
            len,
        } => {
            let other = MODELS[*model as usize % MODELS.len()].1;
            let a = pos(*from, other);
            let b = floor_boundary(other, a + *len as usize);
            let i = pos(*at, src);
            src.insert_str(i, &other[a..b]);
        }
        Mutation::Truncate { at } => {
            let i = pos(*at, src);
            src.truncate(i);
        }
        Mutation::Number { nth, value } => {
            let bytes = src.as_bytes();
            let mut spans = Vec::new();
            let mut k = 0;
            while k < bytes.len() {
                if bytes[k].is_ascii_digit()
                    && (k == 0 || !(bytes[k - 1].is_ascii_alphanumeric() || bytes[k - 1] == b'_'))
                {
                    let s = k;
                    while k < bytes.len()
                        && (bytes[k].is_ascii_digit()
                            || bytes[k] == b'.'
                            || bytes[k] == b'e'
                            || bytes[k] == b'E')
                    {
                        k += 1;
                    }
                    spans.push((s, k));
                } else {
                    k += 1;
                }
            }
            if !spans.is_empty() {
                let (s, e) = spans[*nth as usize % spans.len()];
                src.replace_range(s..e, &value.text(plain));
            }
        }
    }
}

/// Names declared after `keyword` at the start of a line (`fault NAME`) or as the second
/// word of a sensor line (`Df NAME on`).
fn names(src: &str, keyword: &str) -> Vec<String> {
    src.lines()
        .filter_map(|l| {
            let mut w = l.split_whitespace();
            if w.next()? == keyword {
                w.next().map(|s| s.to_string())
            } else {
                None
            }
        })
        .collect()
}

struct Ctx {
    dir: PathBuf,
    model: PathBuf,
    src: String,
    faults: Vec<String>,
    sensors: Vec<String>,
}

impl Ctx {
    fn p(&self, name: &str) -> String {
        self.dir.join(name).to_string_lossy().into_owned()
    }

    fn out(&self, o: Out, tag: &str) -> String {
        match o {
            Out::New(e) => self.p(&format!("{tag}{}", e.name())),
            Out::Existing(e) => {
                let p = self.p(&format!("{tag}{}", e.name()));
                let _ = std::fs::write(&p, "existing\n");
                p
            }
            Out::Folder => self.dir.to_string_lossy().into_owned(),
            Out::MissingFolder(e) => self.p(&format!("missing/{tag}{}", e.name())),
            Out::Model => self.model.to_string_lossy().into_owned(),
        }
    }

    fn fault(&self, f: &Fault) -> String {
        match f {
            Fault::Nth(n) if !self.faults.is_empty() => {
                self.faults[*n as usize % self.faults.len()].clone()
            }
            Fault::Nth(_) | Fault::Unknown => "no_such_fault".into(),
            Fault::Text(s) => s.clone(),
        }
    }

    /// `calibrate` or `simulate` first (a step of the input: its panics count too).
    fn pre(&self, args: Vec<String>) {
        let _ = call(args);
    }

    fn thresholds(&self, th: &Th, rate_arg: &str) -> Option<String> {
        let path = self.p("th.json");
        match th {
            Th::None => return None,
            Th::Calibrated { auto, same_rate } => {
                let rate = if *same_rate {
                    rate_arg.to_string()
                } else {
                    "4000".into()
                };
                self.pre(strings(&[
                    "bgfdi",
                    "calibrate",
                    &self.model.to_string_lossy(),
                    "--runs",
                    "1",
                    "--t-end",
                    "0.13",
                    "--rate",
                    &rate,
                    "--design",
                    if *auto { "auto" } else { "default" },
                    "--out",
                    &path,
                    "--force",
                ]));
            }
            Th::Text(t) => {
                let _ = std::fs::write(&path, t);
            }
            Th::Missing => return Some(self.p("no_such_thresholds.json")),
            Th::Folder => return Some(self.dir.to_string_lossy().into_owned()),
            Th::Model => return Some(self.model.to_string_lossy().into_owned()),
        }
        Some(path)
    }

    fn measurements(&self, m: &Meas, rate_arg: &str) -> String {
        let path = self.p("meas.csv");
        match m {
            Meas::Simulated {
                fault,
                noise,
                same_rate,
            } => {
                let rate = if *same_rate {
                    rate_arg.to_string()
                } else {
                    "4000".into()
                };
                let mut a = strings(&[
                    "bgfdi",
                    "simulate",
                    &self.model.to_string_lossy(),
                    "--t-end",
                    "0.13",
                    "--rate",
                    &rate,
                    "--out",
                    &path,
                    "--force",
                ]);
                if let Some(f) = fault {
                    a.push("--fault".into());
                    a.push(self.fault(f));
                }
                if *noise {
                    a.push("--noise".into());
                    a.push("0.01".into());
                }
                self.pre(a);
            }
            Meas::EmaHead => {
                let _ = std::fs::write(&path, EMA_HEAD);
            }
            Meas::Text(t) => {
                let _ = std::fs::write(&path, t);
            }
            Meas::Missing => return self.p("no_such_measurements.csv"),
            Meas::Folder => return self.dir.to_string_lossy().into_owned(),
        }
        path
    }
}

fn strings(a: &[&str]) -> Vec<String> {
    a.iter().map(|s| s.to_string()).collect()
}

fn push_num(a: &mut Vec<String>, flag: &str, v: Option<Num>, small: impl Fn(u16) -> f64) {
    if let Some(v) = v {
        a.push(flag.into());
        a.push(v.text(small));
    }
}

fn push_res(a: &mut Vec<String>, r: &ResOpts) {
    push_num(a, "--filter-hz", r.filter_hz, |n| (n % 500 + 1) as f64);
    push_num(a, "--observer-tau", r.observer_tau, |n| {
        (n % 200 + 1) as f64 / 100.0
    });
    if r.estimate_initial_state {
        a.push("--estimate-initial-state".into());
    }
}

fn push_cal(a: &mut Vec<String>, c: &CalOpts, ctx: &Ctx) {
    a.push("--cal-runs".into());
    a.push(c.cal_runs.text().into());
    push_num(a, "--margin", c.margin, |n| 1.0 + plain(n));
    push_num(a, "--persistence", c.persistence, |n| n as f64 / 100_000.0);
    if let Some(d) = c.design {
        a.push("--design".into());
        a.push(["auto", "default", "Auto", "none"][d as usize % 4].into());
    }
    for (k, hz, tau, well_formed) in c.residual_design.iter().take(3) {
        a.push("--residual-design".into());
        let name = if ctx.sensors.is_empty() {
            "r_x".to_string()
        } else {
            format!("r_{}", ctx.sensors[*k as usize % ctx.sensors.len()])
        };
        let hz = hz.text(|n| (n % 500 + 1) as f64);
        let tau = tau.text(|n| (n % 200 + 1) as f64 / 100.0);
        a.push(if *well_formed {
            format!("{name}={hz}:{tau}")
        } else {
            format!("{name}{hz}={tau}")
        });
    }
}

fn push_out(a: &mut Vec<String>, flag: &str, o: Option<Out>, ctx: &Ctx, tag: &str) {
    if let Some(o) = o {
        a.push(flag.into());
        a.push(ctx.out(o, tag));
    }
}

fn text_format(f: u8) -> &'static str {
    ["text", "json", "JSON", "xml"][f as usize % 4]
}

/// One command line on a large stack, as `bgfdi` runs it (`main_entry`).
fn call(args: Vec<String>) -> Option<std::process::ExitCode> {
    std::thread::Builder::new()
        .stack_size(256 << 20)
        .spawn(move || bgfdi_cli::run_args(args).ok())
        .expect("spawn")
        .join()
        .expect("the command panicked")
}

fn build(input: &Input, ctx: &Ctx) -> Vec<String> {
    let model = ctx.model.to_string_lossy().into_owned();
    let mut a: Vec<String> = vec!["bgfdi".into()];
    let force = |a: &mut Vec<String>, f: bool| {
        if f {
            a.push("--force".into());
        }
    };
    match &input.cmd {
        Cmd::Check { format, derivative } => {
            a.extend(strings(&[
                "check",
                &model,
                "--format",
                text_format(*format),
            ]));
            if *derivative {
                a.push("--derivative".into());
            }
        }
        Cmd::Equations { format } => a.extend(strings(&[
            "equations",
            &model,
            "--format",
            text_format(*format),
        ])),
        Cmd::Draw {
            out,
            force: f,
            derivative,
            dbg,
        } => {
            a.extend(strings(&["draw", &model, "--out", &ctx.out(*out, "draw_")]));
            force(&mut a, *f);
            if *derivative {
                a.push("--derivative".into());
            }
            if *dbg {
                a.push("--dbg".into());
            }
        }
        Cmd::Dbg { format } => {
            a.extend(strings(&["dbg", &model, "--format", text_format(*format)]))
        }
        Cmd::Fsm { format, thresholds } => {
            let f = ["table", "markdown", "csv", "json", "text"][*format as usize % 5];
            a.extend(strings(&["fsm", &model, "--format", f]));
            if let Some(p) = ctx.thresholds(thresholds, "4000") {
                a.extend(strings(&["--thresholds", &p]));
            }
        }
        Cmd::Residuals {
            meas,
            out,
            plot,
            thresholds,
            res,
            force: f,
            rate: r,
        } => {
            let r = r.text(rate);
            let m = ctx.measurements(meas, &r);
            a.extend(strings(&[
                "residuals",
                &model,
                "--measurements",
                &m,
                "--out",
                &ctx.out(*out, "res_"),
            ]));
            push_out(&mut a, "--plot", *plot, ctx, "plot_");
            if let Some(p) = ctx.thresholds(thresholds, &r) {
                a.extend(strings(&["--thresholds", &p]));
            }
            push_res(&mut a, res);
            force(&mut a, *f);
        }
        Cmd::Calibrate {
            runs,
            cal,
            noise,
            t_end: t,
            rate: r,
            res,
            out,
            force: f,
        } => {
            a.extend(strings(&[
                "calibrate",
                &model,
                "--t-end",
                &t.text(cal_t_end),
                "--rate",
                &r.text(rate),
            ]));
            a.extend(strings(&["--out", &ctx.out(*out, "cal_")]));
            if let Some(n) = runs {
                a.extend(strings(&["--runs", n.text()]));
            }
            push_cal(&mut a, cal, ctx);
            push_num(&mut a, "--noise", *noise, fraction);
            push_res(&mut a, res);
            force(&mut a, *f);
        }
        Cmd::Diagnose {
            fault,
            noise,
            seed,
            t_end: t,
            rate: r,
            thresholds,
            meas,
            format,
            plot,
            cal,
            res,
            force: f,
        } => {
            let r = r.text(rate);
            a.extend(strings(&[
                "diagnose",
                &model,
                "--t-end",
                &t.text(cal_t_end),
                "--rate",
                &r,
            ]));
            a.extend(strings(&["--format", text_format(*format)]));
            if let Some(x) = fault {
                a.extend(strings(&["--fault", &ctx.fault(x)]));
            }
            push_num(&mut a, "--noise", *noise, fraction);
            if let Some(s) = seed {
                a.extend(strings(&["--seed", &s.to_string()]));
            }
            if let Some(p) = ctx.thresholds(thresholds, &r) {
                a.extend(strings(&["--thresholds", &p]));
            }
            if let Some(m) = meas {
                let m = ctx.measurements(m, &r);
                a.extend(strings(&["--measurements", &m]));
            }
            push_out(&mut a, "--plot", *plot, ctx, "plot_");
            push_cal(&mut a, cal, ctx);
            push_res(&mut a, res);
            force(&mut a, *f);
        }
        Cmd::Campaign {
            runs,
            noise,
            t_end: t,
            rate: r,
            faults,
            thresholds,
            out,
            mismatch,
            cal,
            res,
            force: f,
        } => {
            let r = r.text(rate);
            a.extend(strings(&[
                "campaign",
                &model,
                "--runs",
                runs.text(),
                "--t-end",
                &t.text(cal_t_end),
                "--rate",
                &r,
            ]));
            push_num(&mut a, "--noise", *noise, fraction);
            for x in faults.iter().take(3) {
                a.extend(strings(&["--fault", &ctx.fault(x)]));
            }
            if let Some(p) = ctx.thresholds(thresholds, &r) {
                a.extend(strings(&["--thresholds", &p]));
            }
            push_out(&mut a, "--out", *out, ctx, "campaign_");
            if *mismatch {
                a.push("--mismatch".into());
            }
            push_cal(&mut a, cal, ctx);
            push_res(&mut a, res);
            force(&mut a, *f);
        }
        Cmd::Simulate {
            t_end: t,
            rate: r,
            fault,
            noise,
            seed,
            method,
            rtol,
            atol,
            out,
            plot,
            force: f,
        } => {
            a.extend(strings(&[
                "simulate",
                &model,
                "--t-end",
                &t.text(t_end),
                "--rate",
                &r.text(rate),
            ]));
            a.extend(strings(&["--out", &ctx.out(*out, "sim_")]));
            if let Some(x) = fault {
                a.extend(strings(&["--fault", &ctx.fault(x)]));
            }
            push_num(&mut a, "--noise", *noise, fraction);
            if let Some(s) = seed {
                a.extend(strings(&["--seed", &s.to_string()]));
            }
            if let Some(m) = method {
                a.extend(strings(&[
                    "--method",
                    ["esdirk34", "trbdf2", "bdf", "BDF", "", "rk4"][*m as usize % 6],
                ]));
            }
            push_num(&mut a, "--rtol", *rtol, |n| (n as f64 + 1.0) * 1e-7);
            push_num(&mut a, "--atol", *atol, |n| (n as f64 + 1.0) * 1e-10);
            push_out(&mut a, "--plot", *plot, ctx, "plot_");
            force(&mut a, *f);
        }
        Cmd::Demo { runs, out } => {
            // The demo runs the full study at fixed sizes (seconds to minutes): run it only as
            // far as its refusal to replace an existing report, which comes after the model
            // is loaded and its DBG derived; without a DBG it stops before.
            let out = match out {
                Out::Model => ctx.model.to_string_lossy().into_owned(),
                Out::MissingFolder(_) | Out::New(_) => ctx.p("report"),
                Out::Existing(_) | Out::Folder => ctx.dir.to_string_lossy().into_owned(),
            };
            let diagnosable = bgfdi_model::parse_model("m.bg", &ctx.src)
                .ok()
                .and_then(|m| {
                    bgfdi_diagnosis::Diagnoser::new(&m, &ctx.src, Default::default()).ok()
                })
                .is_some();
            if diagnosable {
                let p = Path::new(&out);
                if p == ctx.model.as_path() {
                    return vec![];
                }
                let _ = std::fs::create_dir_all(p);
                let _ = std::fs::write(p.join("index.md"), "existing\n");
            }
            a.extend(strings(&[
                "demo",
                "--model",
                &model,
                "--out",
                &out,
                "--runs",
                runs.text(),
            ]));
        }
    }
    match input.extra {
        None => {}
        Some(Extra::Help) => a.push("--help".into()),
        Some(Extra::Version) => a.insert(1, "--version".into()),
        Some(Extra::UnknownFlag) => a.push("--no-such-flag".into()),
        Some(Extra::DoubleDash) => a.push("--".into()),
        Some(Extra::RepeatFirst) => {
            if let Some(x) = a.get(3).cloned() {
                a.push(x);
            }
        }
        Some(Extra::EmptyArg) => a.push(String::new()),
    }
    a
}

fn clear(dir: &Path) {
    if let Ok(entries) = std::fs::read_dir(dir) {
        for e in entries.flatten() {
            let p = e.path();
            if p.is_dir() {
                let _ = std::fs::remove_dir_all(&p);
            } else {
                let _ = std::fs::remove_file(&p);
            }
        }
    }
}

fuzz_target!(|input: Input| {
    let dir = workdir().to_path_buf();
    clear(&dir);
    let (name, text) = MODELS[input.model as usize % MODELS.len()];
    let mut src = text.to_string();
    for m in input.mutations.iter().take(3) {
        mutate(&mut src, m);
    }
    let model = dir.join(name);
    std::fs::write(&model, &src).expect("write the model");
    let ctx = Ctx {
        faults: names(&src, "fault"),
        sensors: names(&src, "Df")
            .into_iter()
            .chain(names(&src, "De"))
            .collect(),
        dir,
        model,
        src,
    };
    let args = build(&input, &ctx);
    if args.is_empty() {
        return;
    }
    let summary = std::env::var_os("BGFDI_FUZZ_CLI_TRACE").map(|_| format!("{args:?}"));
    let code = call(args);
    // BGFDI_FUZZ_CLI_TRACE=1: say what ran and how it ended (to see how deep the
    // inputs of a corpus get: run the binary over it with -runs=0 and that variable).
    if let Some(s) = summary {
        let code = code
            .map(|c| format!("{c:?}"))
            .unwrap_or_else(|| "usage error".into());
        eprintln!("bgfdi-fuzz-cli: {code}: {s}");
    }
});
