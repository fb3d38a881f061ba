//! The validated, flat bond graph that the rest of bgfdi works on.

use crate::Diagnostics;
use bgfdi_expr::{Id, Pool};
use std::ops::Range;

/// Index into [`Model::elements`].
pub type ElementId = usize;
/// Index into [`Model::bonds`].
pub type BondId = usize;
/// A typed index into one of the model's tables: it cannot be mistaken for another kind of
/// index or a sample number, serializes as the bare index, and indexes its table directly
/// (`model.params[id]`).
macro_rules! typed_id {
    ($(#[$doc:meta])* $name:ident, $item:ty) => {
        $(#[$doc])*
        #[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize)]
        #[serde(transparent)]
        pub struct $name(pub usize);

        impl $name {
            /// The position in its table.
            pub fn index(self) -> usize {
                self.0
            }
        }

        impl std::ops::Index<$name> for [$item] {
            type Output = $item;
            fn index(&self, id: $name) -> &$item {
                &self[id.0]
            }
        }

        impl std::ops::Index<$name> for Vec<$item> {
            type Output = $item;
            fn index(&self, id: $name) -> &$item {
                &self[id.0]
            }
        }

        impl std::ops::IndexMut<$name> for Vec<$item> {
            fn index_mut(&mut self, id: $name) -> &mut $item {
                &mut self[id.0]
            }
        }
    };
}

typed_id!(
    /// A parameter of a model: its position in [`Model::params`] (and in a parameter
    /// vector θ).
    ///
    /// ```
    /// # let src = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../../models/ema.bg")).unwrap();
    /// let model = bgfdi_model::parse_model("ema.bg", &src).unwrap();
    /// let id = model.param("R_w").unwrap();
    /// assert_eq!(model.params[id].value, 1.5);
    /// ```
    ParamId,
    Parameter
);

/// A sensor of a model: the index of its entry in [`Model::sensors`], typed so that it
/// cannot be mistaken for an element, a bond or a sample index. It serializes as the bare
/// index, and indexes the sensors directly (`model.sensors[id]`).
///
/// ```
/// # let src = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../../models/ema.bg")).unwrap();
/// let model = bgfdi_model::parse_model("ema.bg", &src).unwrap();
/// let id = model.sensor("i_m").unwrap();
/// assert_eq!(model.sensors[id].name, "i_m");
/// assert_eq!(id.index(), 0);
/// ```
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize)]
#[serde(transparent)]
pub struct SensorId(pub usize);

impl SensorId {
    /// The position in [`Model::sensors`] (and in every per-sensor table: outputs,
    /// residuals, measured columns).
    pub fn index(self) -> usize {
        self.0
    }
}

impl std::ops::Index<SensorId> for [Sensor] {
    type Output = Sensor;
    fn index(&self, id: SensorId) -> &Sensor {
        &self[id.0]
    }
}

impl std::ops::Index<SensorId> for Vec<Sensor> {
    type Output = Sensor;
    fn index(&self, id: SensorId) -> &Sensor {
        &self[id.0]
    }
}
typed_id!(
    /// A signal of a model: its position in [`Model::signals`] (and in the signal inputs
    /// of the compiled tapes).
    SignalId,
    Signal
);
typed_id!(
    /// A `let` of a model: its position in [`Model::lets`].
    LetId,
    Let
);

/// Kinds of bond-graph nodes. Junctions are nodes too.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize)]
pub enum Kind {
    Se,
    Sf,
    MSe,
    MSf,
    R,
    C,
    I,
    TF,
    MTF,
    GY,
    MGY,
    /// 0-junction: common effort, flows sum to zero.
    Zero,
    /// 1-junction: common flow, efforts sum to zero.
    One,
}

impl Kind {
    /// Parse the keyword of an element kind as written in model files.
    pub fn from_keyword(s: &str) -> Option<Kind> {
        Some(match s {
            "Se" => Kind::Se,
            "Sf" => Kind::Sf,
            "MSe" => Kind::MSe,
            "MSf" => Kind::MSf,
            "R" => Kind::R,
            "C" => Kind::C,
            "I" => Kind::I,
            "TF" => Kind::TF,
            "MTF" => Kind::MTF,
            "GY" => Kind::GY,
            "MGY" => Kind::MGY,
            _ => return None,
        })
    }

    /// The keyword (`0` and `1` for junctions).
    pub fn keyword(self) -> &'static str {
        match self {
            Kind::Se => "Se",
            Kind::Sf => "Sf",
            Kind::MSe => "MSe",
            Kind::MSf => "MSf",
            Kind::R => "R",
            Kind::C => "C",
            Kind::I => "I",
            Kind::TF => "TF",
            Kind::MTF => "MTF",
            Kind::GY => "GY",
            Kind::MGY => "MGY",
            Kind::Zero => "0",
            Kind::One => "1",
        }
    }

    /// Every element keyword, for hints.
    pub const ELEMENT_KEYWORDS: &'static str =
        "Se, Sf, MSe, MSf, R, C, I, TF, MTF, GY, MGY (and 0, 1 for junctions)";

    /// Junctions.
    pub fn is_junction(self) -> bool {
        matches!(self, Kind::Zero | Kind::One)
    }
    /// Elements with one power port.
    pub fn is_one_port(self) -> bool {
        matches!(
            self,
            Kind::Se | Kind::Sf | Kind::MSe | Kind::MSf | Kind::R | Kind::C | Kind::I
        )
    }
    /// TF, MTF, GY, MGY.
    pub fn is_two_port(self) -> bool {
        matches!(self, Kind::TF | Kind::MTF | Kind::GY | Kind::MGY)
    }
    /// Se, Sf and their modulated forms.
    pub fn is_source(self) -> bool {
        matches!(self, Kind::Se | Kind::Sf | Kind::MSe | Kind::MSf)
    }
    /// Effort sources.
    pub fn is_effort_source(self) -> bool {
        matches!(self, Kind::Se | Kind::MSe)
    }
    /// C and I.
    pub fn is_storage(self) -> bool {
        matches!(self, Kind::C | Kind::I)
    }
    /// TF and MTF.
    pub fn is_transformer(self) -> bool {
        matches!(self, Kind::TF | Kind::MTF)
    }
    /// GY and MGY.
    pub fn is_gyrator(self) -> bool {
        matches!(self, Kind::GY | Kind::MGY)
    }
}

/// A variable local to one element's constitutive law.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum PortVar {
    /// Effort `e` on the element's bond.
    Effort,
    /// Flow `f` into the element (power-in convention for R, C, I).
    Flow,
    /// The energy state: displacement `q` of a C, momentum `p` of an I.
    State,
}

/// What a variable of a model expression means. Expressions live in [`Model::pool`];
/// `Var(k)` there stands for `Model::syms[k]`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Sym {
    Param(ParamId),
    Let(LetId),
    Signal(SignalId),
    /// The measured value of a sensor (used by modulated sources: feedback).
    Sensor(SensorId),
    /// Time `t`.
    Time,
    /// The constant pi (kept symbolic so that equations print `2 * pi`).
    Pi,
    /// A variable of the element that owns the law.
    Local(PortVar),
    /// The energy state of a storage element (C or I), read by name from a modulus or a
    /// modulated source's law (modulation by the graph's own variables).
    State(ElementId),
    /// The effort of a bond, read by `effort(X)` (X a one-port element, or a 0-junction).
    Effort(BondId),
    /// The flow of a bond, positive along its half-arrow, read by `flow(X)` (X a one-port
    /// element, or a 1-junction).
    Flow(BondId),
}

/// A named parameter: the components of the Fault Signature Matrix are these.
#[derive(Clone, Debug)]
pub struct Parameter {
    pub name: String,
    pub value: f64,
    /// Unit as written (not interpreted).
    pub unit: Option<String>,
    /// Declared uncertainty `+- δ` (absolute) or `+- δ %` (relative): the parameter's true
    /// value lies within `value ± delta()`.
    pub uncertainty: Option<Uncertainty>,
    pub description: Option<String>,
    pub span: Range<usize>,
}

/// A parameter's declared uncertainty.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub enum Uncertainty {
    /// In the parameter's unit.
    Absolute(f64),
    /// A fraction of the nominal value (`+- 15%` is 0.15).
    Relative(f64),
}

impl Parameter {
    /// Half-width of the declared uncertainty interval, in the parameter's unit (0 when
    /// none is declared).
    pub fn delta(&self) -> f64 {
        match self.uncertainty {
            None => 0.0,
            Some(Uncertainty::Absolute(d)) => d,
            Some(Uncertainty::Relative(r)) => r * self.value.abs(),
        }
    }
}

/// A derived quantity `let n = p / (2 * pi)`: a named expression of parameters.
#[derive(Clone, Debug)]
pub struct Let {
    pub name: String,
    pub expr: Id,
    pub span: Range<usize>,
}

/// A time signal feeding sources.
#[derive(Clone, Debug)]
pub struct Signal {
    pub name: String,
    pub kind: SignalKind,
    pub span: Range<usize>,
}

/// The built-in signal shapes.
#[derive(Clone, Debug, PartialEq)]
pub enum SignalKind {
    Constant(f64),
    /// `initial` before `t0`, `initial + height` from `t0` on.
    Step {
        t0: f64,
        height: f64,
        initial: f64,
    },
    /// Zero before `t0`, then `slope * (t - t0)`.
    Ramp {
        t0: f64,
        slope: f64,
    },
    /// `offset + amplitude * sin(2 pi freq t + phase)`.
    Sine {
        amplitude: f64,
        freq: f64,
        phase: f64,
        offset: f64,
    },
    /// Piecewise-linear through `(t, value)` points, held constant outside.
    Table(Vec<(f64, f64)>),
    /// A column of a CSV file (path relative to the model file). Model files cannot
    /// declare it (`csv(...)` is refused where written: recorded inputs are not
    /// supported); kept for tools that build models, which the simulator refuses.
    Csv {
        path: String,
        column: String,
    },
    /// Sample and hold: the value of the last point at or before `t` (the first point's
    /// before it). Made by the simulator for what a feedback law reads of a sensor (its
    /// sampled measurement); not written in model files.
    Held(Vec<(f64, f64)>),
}

impl SignalKind {
    /// Times at which the signal (or its slope) jumps: integration restarts there.
    pub fn event_times(&self) -> Vec<f64> {
        match self {
            SignalKind::Step { t0, .. } | SignalKind::Ramp { t0, .. } => vec![*t0],
            SignalKind::Table(pts) => pts.iter().map(|p| p.0).collect(),
            // Only where the held value changes.
            SignalKind::Held(pts) => pts
                .windows(2)
                .filter(|w| w[1].1 != w[0].1)
                .map(|w| w[1].0)
                .collect(),
            _ => Vec::new(),
        }
    }

    /// Value at time `t` (CSV signals are evaluated by the simulation layer, which reads
    /// the file; here they give NaN).
    pub fn value(&self, t: f64) -> f64 {
        // A value at an undefined time is undefined (never a panic, never a number).
        if t.is_nan() && !matches!(self, SignalKind::Constant(_)) {
            return f64::NAN;
        }
        match self {
            SignalKind::Constant(v) => *v,
            SignalKind::Step {
                t0,
                height,
                initial,
            } => {
                if t >= *t0 {
                    initial + height
                } else {
                    *initial
                }
            }
            SignalKind::Ramp { t0, slope } => {
                if t > *t0 {
                    slope * (t - t0)
                } else {
                    0.0
                }
            }
            SignalKind::Sine {
                amplitude,
                freq,
                phase,
                offset,
            } => offset + amplitude * (2.0 * std::f64::consts::PI * freq * t + phase).sin(),
            SignalKind::Table(pts) => table_value(pts, t),
            SignalKind::Held(pts) => match pts.partition_point(|p| p.0 <= t) {
                0 => pts.first().map_or(0.0, |p| p.1),
                k => pts[k - 1].1,
            },
            SignalKind::Csv { .. } => f64::NAN,
        }
    }
}

/// Piecewise-linear interpolation through sorted points, constant outside (NaN at a NaN
/// time).
pub fn table_value(pts: &[(f64, f64)], t: f64) -> f64 {
    if t.is_nan() {
        return f64::NAN;
    }
    match pts {
        [] => 0.0,
        [(_, v)] => *v,
        _ => {
            if t <= pts[0].0 {
                return pts[0].1;
            }
            let last = pts[pts.len() - 1];
            if t >= last.0 {
                return last.1;
            }
            // 1 <= k <= len - 1 here: pts[0].0 < t < last.0.
            let k = pts.partition_point(|p| p.0 <= t).clamp(1, pts.len() - 1);
            let (t0, v0) = pts[k - 1];
            let (t1, v1) = pts[k];
            v0 + (v1 - v0) * (t - t0) / (t1 - t0)
        }
    }
}

/// A constitutive law `output = expr`, where `expr` may use the element's other local
/// variables ([`Sym::Local`]), parameters, lets, signals and time.
#[derive(Clone, Debug)]
pub struct Law {
    pub output: PortVar,
    pub expr: Id,
    pub span: Range<usize>,
}

/// A bond-graph node: an element or a junction.
#[derive(Clone, Debug)]
pub struct Element {
    /// Qualified name (`mpt.spring`).
    pub name: String,
    pub kind: Kind,
    /// The law of a 1-port, or `None` for junctions and two-ports.
    pub law: Option<Law>,
    /// Modulus of TF/GY (and their modulated forms).
    pub modulus: Option<Id>,
    /// State name of a C or I element.
    pub state: Option<String>,
    /// Initial value of the state (the `init` expression at the nominal parameter values).
    pub initial: f64,
    /// The `init` expression as written (parameters, lets, `pi` and numbers), when one was.
    pub initial_expr: Option<Id>,
    /// The multiport field this element is a port of (qualified name), if any: a C-, I-
    /// or R-field is one port element per port, whose laws read the other ports.
    pub field: Option<String>,
    /// Incident bonds. For two-ports: `[in, out]` (power flows in through the first).
    pub bonds: Vec<BondId>,
    /// Instance path of the submodel it came from (`""` at top level).
    pub subsystem: String,
    pub span: Range<usize>,
}

/// A power bond; the half-arrow points from `from` to `to` (positive power direction).
#[derive(Clone, Debug)]
pub struct Bond {
    pub from: ElementId,
    pub to: ElementId,
    pub span: Range<usize>,
}

impl Bond {
    /// The power sign of the bond at its end `e`: +1 when the half-arrow points into `e`
    /// (power positive into it), −1 when it points out. The one rule behind the signs of
    /// junction sums, of element laws written in the element's convention, and of the
    /// DBG's derivative laws.
    ///
    /// ```
    /// let b = bgfdi_model::Bond { from: 0, to: 1, span: 0..0 };
    /// assert_eq!((b.sign_at(1), b.sign_at(0)), (1.0, -1.0));
    /// ```
    pub fn sign_at(&self, e: ElementId) -> f64 {
        if self.to == e {
            1.0
        } else {
            -1.0
        }
    }

    /// The other end of the bond, seen from `e`.
    pub fn other(&self, e: ElementId) -> ElementId {
        if self.from == e {
            self.to
        } else {
            self.from
        }
    }
}

/// Effort or flow detector.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize)]
pub enum SensorKind {
    De,
    Df,
}

/// A sensor: a De on a 0-junction reads its effort, a Df on a 1-junction its flow. It draws
/// no power (a signal bond).
#[derive(Clone, Debug)]
pub struct Sensor {
    pub name: String,
    pub kind: SensorKind,
    /// The junction it reads.
    pub junction: ElementId,
    /// Declared noise: standard deviation in the sensor's unit (`noise 0.04 [A]`).
    pub noise: Option<f64>,
    pub subsystem: String,
    pub span: Range<usize>,
}

/// A fault mode: changes that take effect at `time`.
#[derive(Clone, Debug)]
pub struct Fault {
    pub name: String,
    pub time: f64,
    pub description: Option<String>,
    pub changes: Vec<FaultChange>,
    /// Where each change is written (byte ranges, in the order of `changes`).
    pub change_spans: Vec<Range<usize>>,
    /// What storage elements whose law the fault changes keep continuous at `time`.
    pub keep: Keep,
    pub span: Range<usize>,
}

/// What a storage element keeps across a fault that changes its law (a C or I parameter,
/// a replaced law).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Keep {
    /// Its energy variable: the displacement `q` of a C, the momentum `p` of an I (the
    /// state is unchanged, so the effort `e = Φ(q)` or flow `f = Φ(p)` jumps). The
    /// default: a spring that stiffens keeps its deflection (its force jumps), a body
    /// whose inertia changes keeps its momentum (its speed jumps).
    #[default]
    Energy,
    /// Its co-energy variable: the effort of a C, the flow of an I (the state is
    /// re-solved at the fault so that `Φ_after(q⁺) = Φ_before(q⁻)`): a tank whose area
    /// changes keeps its level, a flywheel whose inertia changes keeps its speed.
    Coenergy,
}

/// One change of a fault mode.
#[derive(Clone, Debug)]
pub enum FaultChange {
    /// The parameter takes a new value.
    SetParam { param: ParamId, value: f64 },
    /// The parameter is multiplied by a factor.
    ScaleParam { param: ParamId, factor: f64 },
    /// The element's constitutive law is replaced.
    ReplaceLaw { element: ElementId, law: Law },
    /// A sensor fault applied to the measured signal.
    Sensor {
        sensor: SensorId,
        fault: SensorFault,
    },
}

/// Sensor faults.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum SensorFault {
    /// `y + b`.
    Bias(f64),
    /// `g * y`.
    Gain(f64),
    /// `y + r (t - t_f)`.
    Drift(f64),
    /// Held at the given value, or at the value it had at `t_f`.
    Stuck(Option<f64>),
    /// Extra white noise of this standard deviation (absolute).
    Noise(f64),
}

/// A validated, flat bond graph with its parameters, signals, sensors and fault modes.
#[derive(Clone, Debug)]
pub struct Model {
    pub name: String,
    pub description: Option<String>,
    /// Expression store of every law, modulus and let.
    pub pool: Pool,
    /// Meaning of each pool variable.
    pub syms: Vec<Sym>,
    pub params: Vec<Parameter>,
    pub lets: Vec<Let>,
    pub signals: Vec<Signal>,
    pub elements: Vec<Element>,
    pub bonds: Vec<Bond>,
    pub sensors: Vec<Sensor>,
    pub faults: Vec<Fault>,
    /// Warnings found while validating (the model is still usable).
    pub warnings: Diagnostics,
}

impl Model {
    /// The source text this model was parsed from (as the lexer saw it: a lone carriage
    /// return made a line feed), for the diagnostics' spans and for tying results such
    /// as thresholds files to the exact model they came from.
    pub fn source(&self) -> &str {
        self.warnings.source_text()
    }

    /// The file name this model was parsed under (as given to [`crate::parse_model`]).
    pub fn file_name(&self) -> &str {
        self.warnings.file_name()
    }

    /// `problems` found in this model by a later stage (causality, equations, the DBG),
    /// with the model's source attached, so that each renders located (file, line,
    /// column, caret) wherever it goes: a library user reports them with `miette` as
    /// the CLI does, without passing the source again. Sorted by position, clipped as
    /// [`Diagnostics::new`] does.
    ///
    /// ```
    /// let src = "Se U = 1\nSe V = 2\n0 n\nU -> n\nV -> n\n";
    /// let model = bgfdi_model::parse_model("two.bg", src).unwrap();
    /// let p = bgfdi_model::Problem::error("bgfdi::example", 9..17, "the second source");
    /// let located = model.locate(vec![p]);
    /// let mut text = String::new();
    /// miette::GraphicalReportHandler::new_themed(miette::GraphicalTheme::unicode_nocolor())
    ///     .render_report(&mut text, &located[0])
    ///     .unwrap();
    /// assert!(text.contains("two.bg:2:1"), "{text}");
    /// ```
    pub fn locate(&self, problems: Vec<crate::Problem>) -> Vec<crate::Problem> {
        if problems.is_empty() {
            return problems;
        }
        self.diagnostics(problems).problems
    }

    /// `problems` found in this model as a [`Diagnostics`] of its file (see
    /// [`Model::locate`]).
    pub fn diagnostics(&self, problems: Vec<crate::Problem>) -> Diagnostics {
        Diagnostics::new(self.file_name(), self.source(), problems)
    }

    /// The pool variable standing for `sym`, if any expression uses it.
    pub fn sym_var(&self, sym: Sym) -> Option<u32> {
        self.syms.iter().position(|s| *s == sym).map(|k| k as u32)
    }

    /// Name of a symbol as printed in equations. Local variables print as `e`, `f`,
    /// `q`/`p` of the given element.
    pub fn sym_name(&self, sym: Sym, owner: Option<ElementId>) -> String {
        match sym {
            Sym::Param(i) => self.params[i].name.clone(),
            Sym::Let(i) => self.lets[i].name.clone(),
            Sym::Signal(i) => self.signals[i].name.clone(),
            Sym::Sensor(i) => self.sensors[i].name.clone(),
            Sym::Time => "t".into(),
            Sym::Pi => "pi".into(),
            Sym::State(e) => self.elements[e]
                .state
                .clone()
                .unwrap_or_else(|| self.elements[e].name.clone()),
            Sym::Effort(b) => format!(
                "effort({}->{})",
                self.elements[self.bonds[b].from].name, self.elements[self.bonds[b].to].name
            ),
            Sym::Flow(b) => format!(
                "flow({}->{})",
                self.elements[self.bonds[b].from].name, self.elements[self.bonds[b].to].name
            ),
            Sym::Local(v) => {
                let is_i = owner
                    .map(|o| self.elements[o].kind == Kind::I)
                    .unwrap_or(false);
                match v {
                    PortVar::Effort => "e".into(),
                    PortVar::Flow => "f".into(),
                    PortVar::State => {
                        if is_i {
                            "p".into()
                        } else {
                            "q".into()
                        }
                    }
                }
            }
        }
    }

    /// Print a model expression (a law, a modulus, a let) as text.
    pub fn display_expr(&self, id: Id, owner: Option<ElementId>) -> String {
        self.pool
            .display(id, &|v| self.sym_name(self.syms[v as usize], owner))
    }

    /// Find a parameter by name.
    pub fn param(&self, name: &str) -> Option<ParamId> {
        self.params.iter().position(|p| p.name == name).map(ParamId)
    }

    /// Find an element or junction by qualified name.
    pub fn element(&self, name: &str) -> Option<ElementId> {
        self.elements.iter().position(|e| e.name == name)
    }

    /// The sensors with their ids, in model order.
    pub fn sensor_ids(&self) -> impl Iterator<Item = (SensorId, &Sensor)> + '_ {
        self.sensors
            .iter()
            .enumerate()
            .map(|(k, s)| (SensorId(k), s))
    }

    /// Find a sensor by name.
    pub fn sensor(&self, name: &str) -> Option<SensorId> {
        self.sensors
            .iter()
            .position(|s| s.name == name)
            .map(SensorId)
    }

    /// Find a fault mode by name.
    pub fn fault(&self, name: &str) -> Option<&Fault> {
        self.faults.iter().find(|f| f.name == name)
    }

    /// Nominal parameter values, in [`Model::params`] order.
    pub fn nominal_values(&self) -> Vec<f64> {
        self.params.iter().map(|p| p.value).collect()
    }
}

/// Why fault modes cannot be injected together.
#[derive(Clone, Debug, PartialEq, thiserror::Error, miette::Diagnostic)]
pub enum CombineError {
    #[error("unknown fault mode `{name}` (the model has: {known})")]
    #[diagnostic(code(bgfdi::fault::unknown))]
    Unknown { name: String, known: String },
    #[error("fault mode `{name}` is named twice")]
    #[diagnostic(code(bgfdi::fault::twice))]
    Twice { name: String },
    #[error("fault modes `{a}` (at {ta} s) and `{b}` (at {tb} s) start at different times; faults injected together must share their time")]
    #[diagnostic(
        code(bgfdi::fault::times),
        help("give both fault blocks the same `at` time")
    )]
    Times {
        a: String,
        ta: f64,
        b: String,
        tb: f64,
    },
    #[error("fault modes `{a}` and `{b}` both change {what}: which applies first is not defined")]
    #[diagnostic(
        code(bgfdi::fault::overlap),
        help("write one fault block with the combined change")
    )]
    Overlap { a: String, b: String, what: String },
    #[error("fault modes `{a}` and `{b}` keep different variables of the storage whose laws they change")]
    #[diagnostic(code(bgfdi::fault::keep))]
    Keep { a: String, b: String },
}

impl Model {
    /// The model with one more fault mode, `a+b+...`, that applies the changes of the fault
    /// modes `names` together (a multiple fault), and that mode's name. One name gives the
    /// model unchanged. Refused when a name is unknown or repeated, when the modes start at
    /// different times, when two change the same parameter, law or sensor, or keep
    /// different variables.
    ///
    /// ```
    /// # let src = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../../models/ema.bg")).unwrap();
    /// let model = bgfdi_model::parse_model("ema.bg", &src).unwrap();
    /// let (m, name) = model.with_combined_fault(&["short_circuit", "jamming"]).unwrap();
    /// assert_eq!(name, "short_circuit+jamming");
    /// assert_eq!(m.faults.last().unwrap().changes.len(), 2);
    /// ```
    pub fn with_combined_fault(&self, names: &[&str]) -> Result<(Model, String), CombineError> {
        let mut picked: Vec<&Fault> = Vec::new();
        for &n in names {
            let Some(f) = self.faults.iter().find(|f| f.name == n) else {
                let known: Vec<&str> = self.faults.iter().map(|f| f.name.as_str()).collect();
                return Err(CombineError::Unknown {
                    name: n.to_string(),
                    known: if known.is_empty() {
                        "none".into()
                    } else {
                        known.join(", ")
                    },
                });
            };
            if picked.iter().any(|p| p.name == n) {
                return Err(CombineError::Twice {
                    name: n.to_string(),
                });
            }
            picked.push(f);
        }
        if picked.len() < 2 {
            let name = picked.first().map(|f| f.name.clone()).unwrap_or_default();
            return Ok((self.clone(), name));
        }
        let target = |c: &FaultChange| -> String {
            match c {
                FaultChange::SetParam { param, .. } | FaultChange::ScaleParam { param, .. } => {
                    format!("parameter `{}`", self.params[*param].name)
                }
                FaultChange::ReplaceLaw { element, .. } => {
                    format!("the law of `{}`", self.elements[*element].name)
                }
                FaultChange::Sensor { sensor, .. } => {
                    format!("sensor `{}`", self.sensors[*sensor].name)
                }
            }
        };
        for (i, a) in picked.iter().enumerate() {
            for b in &picked[i + 1..] {
                if a.time != b.time {
                    return Err(CombineError::Times {
                        a: a.name.clone(),
                        ta: a.time,
                        b: b.name.clone(),
                        tb: b.time,
                    });
                }
                for ca in &a.changes {
                    if b.changes.iter().any(|cb| target(cb) == target(ca)) {
                        return Err(CombineError::Overlap {
                            a: a.name.clone(),
                            b: b.name.clone(),
                            what: target(ca),
                        });
                    }
                }
                let laws = |f: &Fault| {
                    f.changes.iter().any(|c| {
                        matches!(
                            c,
                            FaultChange::ReplaceLaw { .. }
                                | FaultChange::ScaleParam { .. }
                                | FaultChange::SetParam { .. }
                        )
                    })
                };
                if a.keep != b.keep && laws(a) && laws(b) {
                    return Err(CombineError::Keep {
                        a: a.name.clone(),
                        b: b.name.clone(),
                    });
                }
            }
        }
        let name = names.join("+");
        let first = picked[0];
        // What storage keeps matters only for the modes that change laws or parameters.
        let keep = picked
            .iter()
            .find(|f| {
                f.changes
                    .iter()
                    .any(|c| !matches!(c, FaultChange::Sensor { .. }))
            })
            .map_or(Keep::default(), |f| f.keep);
        let combined = Fault {
            name: name.clone(),
            time: first.time,
            description: Some(format!(
                "{} together",
                picked
                    .iter()
                    .map(|f| f.name.as_str())
                    .collect::<Vec<_>>()
                    .join(" and ")
            )),
            changes: picked
                .iter()
                .flat_map(|f| f.changes.iter().cloned())
                .collect(),
            change_spans: picked
                .iter()
                .flat_map(|f| f.change_spans.iter().cloned())
                .collect(),
            keep,
            span: first.span.clone(),
        };
        let mut m = self.clone();
        m.faults.push(combined);
        Ok((m, name))
    }

    /// The model with the constitutive laws a fault replaces (parameter and sensor changes
    /// are not applied: they are values, applied by the simulation at the fault time).
    pub fn with_fault_laws(&self, fault: &Fault) -> Model {
        let mut m = self.clone();
        for c in &fault.changes {
            if let FaultChange::ReplaceLaw { element, law } = c {
                m.elements[*element].law = Some(law.clone());
            }
        }
        m
    }

    /// Parameter values after a fault's parameter changes, starting from `values`.
    pub fn apply_fault_params(&self, fault: &Fault, values: &mut [f64]) {
        for c in &fault.changes {
            match c {
                FaultChange::SetParam { param, value } => values[param.index()] = *value,
                FaultChange::ScaleParam { param, factor } => values[param.index()] *= *factor,
                _ => {}
            }
        }
    }
}
