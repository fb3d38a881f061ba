//! The syntax tree of a model file, as written (names unresolved, spans everywhere).

use bgfdi_expr::CmpOp;
use std::ops::Range;

/// A name with where it was written.
#[derive(Clone, Debug, PartialEq)]
pub struct Name {
    pub text: String,
    pub span: Range<usize>,
}

/// Binary arithmetic operators.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BinOp {
    Add,
    Sub,
    Mul,
    Div,
    Pow,
}

/// An expression as written.
#[derive(Clone, Debug, PartialEq)]
pub enum Expr {
    Num(f64, Range<usize>),
    /// A possibly qualified name (`em.i_m`), joined with dots.
    Name(Name),
    Neg(Box<Expr>, Range<usize>),
    Bin(BinOp, Box<Expr>, Box<Expr>),
    Cmp(CmpOp, Box<Expr>, Box<Expr>),
    Call(Name, Vec<Expr>, Range<usize>),
}

impl Expr {
    /// The whole span of the expression.
    pub fn span(&self) -> Range<usize> {
        match self {
            Expr::Num(_, s) | Expr::Neg(_, s) | Expr::Call(_, _, s) => s.clone(),
            Expr::Name(n) => n.span.clone(),
            Expr::Bin(_, a, b) | Expr::Cmp(_, a, b) => a.span().start..b.span().end,
        }
    }
}

/// A signal argument: an expression, a string, or a `t: v` pair (tables).
#[derive(Clone, Debug, PartialEq)]
pub enum SigArg {
    Expr(Expr),
    Str(String, Range<usize>),
    Pair(Expr, Expr),
}

/// The law part of an element declaration.
#[derive(Clone, Debug, PartialEq)]
pub struct LawAst {
    /// `e` or `f` (or `None` for the linear shorthand `= expr`).
    pub output: Option<Name>,
    pub expr: Expr,
    pub span: Range<usize>,
}

/// A statement of a model file or submodel body.
#[derive(Clone, Debug, PartialEq)]
pub enum Stmt {
    Model {
        name: Name,
        description: Option<String>,
    },
    Param {
        name: Name,
        value: Expr,
        unit: Option<String>,
        /// `+- EXPR` (absolute, in the parameter's unit) or `+- EXPR %` (relative).
        uncertainty: Option<(Expr, bool)>,
        description: Option<String>,
    },
    Let {
        name: Name,
        expr: Expr,
    },
    Signal {
        name: Name,
        kind: Name,
        args: Vec<SigArg>,
        span: Range<usize>,
    },
    Element {
        kind: Name,
        name: Name,
        law: Option<LawAst>,
        state: Option<Name>,
        initial: Option<Expr>,
        /// The field this element is a port of (`field C NAME (a, b) : ...` becomes the
        /// port elements `NAME.a`, `NAME.b`), whose laws may read the other ports.
        field: Option<Name>,
    },
    /// A multiport field, as parsed: its port elements (flattened into the block).
    Field {
        name: Name,
        ports: Vec<Stmt>,
        span: Range<usize>,
    },
    Junction {
        one: bool,
        name: Name,
        span: Range<usize>,
    },
    Sensor {
        kind: Name,
        name: Name,
        target: Name,
        /// `noise EXPR [UNIT]`: the standard deviation of the sensor's noise, in its unit.
        noise: Option<Expr>,
    },
    Port {
        name: Name,
        target: Name,
    },
    Use {
        name: Name,
        submodel: Name,
        args: Vec<(Name, Expr)>,
    },
    /// `a -> b, c`: one bond from `a` to each target.
    Bonds {
        from: Name,
        to: Vec<Name>,
    },
    Submodel {
        name: Name,
        formals: Vec<Name>,
        body: Vec<Stmt>,
        span: Range<usize>,
    },
    Fault {
        name: Name,
        time: Expr,
        description: Option<String>,
        /// `keep energy` or `keep coenergy`: what storage keeps across the fault.
        keep: Option<Name>,
        changes: Vec<FaultStmt>,
    },
}

/// A statement inside a `fault` block.
#[derive(Clone, Debug, PartialEq)]
pub enum FaultStmt {
    Set {
        param: Name,
        value: Expr,
    },
    Scale {
        param: Name,
        factor: Expr,
    },
    Law {
        element: Name,
        law: LawAst,
    },
    Sensor {
        sensor: Name,
        kind: Name,
        value: Option<Expr>,
    },
}

/// A parsed file.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct File {
    pub stmts: Vec<Stmt>,
}
