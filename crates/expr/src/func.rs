//! The built-in function library available in constitutive laws.

/// A built-in function. Nonsmooth functions (`abs`, `sign`, `min`, `max`, `sat`, `deadzone`,
/// `if`, comparisons) are differentiated piecewise: the derivative is that of the active
/// branch, which is what an implicit solver needs between switching events.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Func {
    Abs,
    Sign,
    Exp,
    Log,
    Sqrt,
    Sin,
    Cos,
    Tan,
    Tanh,
    Atan,
    Min,
    Max,
    Pow,
    Atan2,
    /// `sat(x, lo, hi)`: `x` clipped to `[lo, hi]`.
    Sat,
    /// `deadzone(x, h)`: `x - h` above `h`, `x + h` below `-h`, zero in between.
    Deadzone,
    /// `if(c, a, b)`: `a` where `c != 0`, else `b`.
    If,
}

impl Func {
    /// Every function, for documentation and error hints.
    pub const ALL: [Func; 17] = [
        Func::Abs,
        Func::Sign,
        Func::Exp,
        Func::Log,
        Func::Sqrt,
        Func::Sin,
        Func::Cos,
        Func::Tan,
        Func::Tanh,
        Func::Atan,
        Func::Min,
        Func::Max,
        Func::Pow,
        Func::Atan2,
        Func::Sat,
        Func::Deadzone,
        Func::If,
    ];

    /// The name used in model files.
    pub fn name(self) -> &'static str {
        match self {
            Func::Abs => "abs",
            Func::Sign => "sign",
            Func::Exp => "exp",
            Func::Log => "log",
            Func::Sqrt => "sqrt",
            Func::Sin => "sin",
            Func::Cos => "cos",
            Func::Tan => "tan",
            Func::Tanh => "tanh",
            Func::Atan => "atan",
            Func::Min => "min",
            Func::Max => "max",
            Func::Pow => "pow",
            Func::Atan2 => "atan2",
            Func::Sat => "sat",
            Func::Deadzone => "deadzone",
            Func::If => "if",
        }
    }

    /// Look a function up by its model-file name.
    pub fn from_name(name: &str) -> Option<Func> {
        Func::ALL.iter().copied().find(|f| f.name() == name)
    }

    /// Number of arguments.
    pub fn arity(self) -> usize {
        match self {
            Func::Min | Func::Max | Func::Pow | Func::Atan2 | Func::Deadzone => 2,
            Func::Sat | Func::If => 3,
            _ => 1,
        }
    }

    /// Evaluate on already evaluated arguments (unused trailing ones are ignored).
    #[inline]
    pub fn apply(self, a: f64, b: f64, c: f64) -> f64 {
        match self {
            Func::Abs => a.abs(),
            Func::Sign => {
                if a > 0.0 {
                    1.0
                } else if a < 0.0 {
                    -1.0
                } else {
                    0.0
                }
            }
            Func::Exp => a.exp(),
            Func::Log => a.ln(),
            Func::Sqrt => a.sqrt(),
            Func::Sin => a.sin(),
            Func::Cos => a.cos(),
            Func::Tan => a.tan(),
            Func::Tanh => a.tanh(),
            Func::Atan => a.atan(),
            Func::Min => a.min(b),
            Func::Max => a.max(b),
            Func::Pow => a.powf(b),
            Func::Atan2 => a.atan2(b),
            Func::Sat => {
                if a < b {
                    b
                } else if a > c {
                    c
                } else {
                    a
                }
            }
            Func::Deadzone => {
                if a > b {
                    a - b
                } else if a < -b {
                    a + b
                } else {
                    0.0
                }
            }
            Func::If => {
                if a != 0.0 {
                    b
                } else {
                    c
                }
            }
        }
    }

    /// True for functions whose value or slope jumps: their arguments are switching
    /// functions that a solver should locate.
    pub fn is_nonsmooth(self) -> bool {
        matches!(
            self,
            Func::Abs | Func::Sign | Func::Min | Func::Max | Func::Sat | Func::Deadzone | Func::If
        )
    }
}
