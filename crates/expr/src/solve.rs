//! Symbolic inversion: solve `g(x) = y` for `x` where `g` is built from invertible pieces.
//!
//! Laws are written in one causality (`f = K sqrt(e)`) and the bond graph may need them in
//! the other (`e = (f / K)^2`). [`Pool::solve_for`] walks from the root of `g` down to the
//! single occurrence of `x`, undoing each operation on the way (the classic "peel the
//! onion" inversion). It handles sums, products and quotients by expressions free of `x`,
//! negation, `exp`/`log`, `sqrt`, powers with a constant exponent, `tan`/`atan`, `tanh`,
//! and odd power laws written with `sign` and `abs` (`sign(x) * abs(x)^n`,
//! `x * abs(x)`, `sign(x) * sqrt(abs(x))`), which occur in orifice and drag laws.
//!
//! It never guesses: a law that is not monotone in `x` (an even power, `sin`, `abs(x)`
//! alone) or one where `x` appears twice in another shape gives `None`, and the caller
//! solves it numerically or refuses it. Where the inverse only exists on part of the range
//! (`sqrt`: `y >= 0`), the result is `NaN` outside that range, never a wrong value.
//!
//! ```
//! use bgfdi_expr::{Func, Pool};
//! let mut p = Pool::new();
//! let (e, k, f) = (p.var(0), p.var(1), p.var(2));
//! let s = p.call(Func::Sqrt, &[e]);
//! let law = p.mul(k, s); // f = k sqrt(e)
//! let inv = p.solve_for(law, 0, f).unwrap();
//! let v = p.eval(inv, &|v| [0.0, 2.0, 6.0][v as usize]);
//! assert_eq!(v, 9.0); // e = (f / k)^2
//! ```

use crate::FastHashMap as HashMap;
use crate::{Func, Id, Node, Pool};

impl Pool {
    /// Solve `root = y` for variable `var`: an expression of `y` and the other variables of
    /// `root`, or `None` when `root` is not invertible in `var` by the rules of the module.
    pub fn solve_for(&mut self, root: Id, var: u32, y: Id) -> Option<Id> {
        self.solve_for_with(root, var, y, true)
    }

    /// [`Pool::solve_for`], with the inverses that are singular or undefined on part of the
    /// line left out when `saturating` is false: those of saturating laws (`tanh`, `atan`)
    /// and those with a bounded domain (`log` for `exp`, the square for `sqrt`, roots and
    /// logarithms of powers). Near saturation the closed forms lose every digit of
    /// the result for a rounding of `y`, which a caller that solves `y` itself (a torn
    /// loop) cannot afford; a numeric solve of the law as written keeps `y` exact.
    pub fn solve_for_with(&mut self, root: Id, var: u32, y: Id, saturating: bool) -> Option<Id> {
        let has = self.contains_map(root, var);
        if !has.get(&root).copied().unwrap_or(false) {
            return None;
        }
        // Affine (the variable may appear several times): (y - g(0)) / g'.
        if self.is_affine_in(root, var) {
            let a = self.diff(root, var);
            if self.as_num(a) == Some(0.0) {
                return None;
            }
            let zero = self.num(0.0);
            let b0 = self.substitute(&[root], |v| (v == var).then_some(zero))[0];
            let num = self.sub(y, b0);
            return Some(self.div(num, a));
        }
        let mut node = root;
        let mut target = y;
        // Each step strictly descends the DAG: bounded by its depth.
        loop {
            let h = |id: Id| has.get(&id).copied().unwrap_or(false);
            match self.node(node) {
                Node::Var(v) if v == var => return Some(target),
                Node::Neg(a) => {
                    target = self.neg(target);
                    node = a;
                }
                Node::Add(a, b) => match (h(a), h(b)) {
                    (true, false) => {
                        target = self.sub(target, b);
                        node = a;
                    }
                    (false, true) => {
                        target = self.sub(target, a);
                        node = b;
                    }
                    _ => return None,
                },
                Node::Sub(a, b) => match (h(a), h(b)) {
                    (true, false) => {
                        target = self.add(target, b);
                        node = a;
                    }
                    (false, true) => {
                        target = self.sub(a, target);
                        node = b;
                    }
                    _ => return None,
                },
                Node::Mul(a, b) => match (h(a), h(b)) {
                    (true, false) => {
                        target = self.div(target, b);
                        node = a;
                    }
                    (false, true) => {
                        target = self.div(target, a);
                        node = b;
                    }
                    _ => {
                        let (inner, coef, power) = self.odd_power(node, &has)?;
                        // coef * sign(w) |w|^power = target  =>  w = sign(z) |z|^(1/power)
                        let z = self.div(target, coef);
                        target = self.odd_root(z, power);
                        node = inner;
                    }
                },
                Node::Div(a, b) => match (h(a), h(b)) {
                    (true, false) => {
                        target = self.mul(target, b);
                        node = a;
                    }
                    (false, true) => {
                        target = self.div(a, target);
                        node = b;
                    }
                    _ => {
                        let (inner, coef, power) = self.odd_power(node, &has)?;
                        let z = self.div(target, coef);
                        target = self.odd_root(z, power);
                        node = inner;
                    }
                },
                Node::Call1(f, a) => {
                    target = match f {
                        Func::Exp if saturating => self.call(Func::Log, &[target]),
                        Func::Log => self.call(Func::Exp, &[target]),
                        Func::Sqrt if saturating => {
                            // x = y^2 for y >= 0; no real solution below.
                            let zero = self.num(0.0);
                            let ok = self.cmp(crate::CmpOp::Ge, target, zero);
                            let sq = self.mul(target, target);
                            let nan = self.num(f64::NAN);
                            self.if_(ok, sq, nan)
                        }
                        Func::Atan if saturating => self.call(Func::Tan, &[target]),
                        Func::Tanh if saturating => {
                            // atanh(y) = log((1 + y) / (1 - y)) / 2 (NaN outside (-1, 1)).
                            let one = self.num(1.0);
                            let n = self.add(one, target);
                            let d = self.sub(one, target);
                            let q = self.div(n, d);
                            let l = self.call(Func::Log, &[q]);
                            let half = self.num(0.5);
                            self.mul(half, l)
                        }
                        _ => return None,
                    };
                    node = a;
                }
                Node::Call2(Func::Pow, a, b) if h(a) && !h(b) => {
                    let c = self.as_num(b)?;
                    if c == 0.0 || !c.is_finite() {
                        return None;
                    }
                    let inv = self.num(1.0 / c);
                    let is_int = c.fract() == 0.0;
                    if is_int && (c as i64) % 2 == 0 {
                        // Even power: not monotone.
                        return None;
                    }
                    target = if is_int {
                        // Odd integer power: monotone on the whole line.
                        self.odd_root_exp(target, inv)
                    } else if saturating {
                        // x^c with non-integer c is only defined for x >= 0.
                        self.call(Func::Pow, &[target, inv])
                    } else {
                        return None;
                    };
                    node = a;
                }
                Node::Call2(Func::Pow, a, b) if !h(a) && h(b) && saturating => {
                    // a^x = y  =>  x = log(y) / log(a)
                    let ly = self.call(Func::Log, &[target]);
                    let la = self.call(Func::Log, &[a]);
                    target = self.div(ly, la);
                    node = b;
                }
                _ => return None,
            }
        }
    }

    /// Solve the linear system `a w = b` symbolically (Gaussian elimination, pivoting on
    /// the first entry that is not structurally zero, preferring numeric pivots). `a` is
    /// row-major `n × n`. `None` when the system is structurally singular: every candidate
    /// pivot of some column is the number 0.
    pub fn solve_linear(&mut self, a: &[Vec<Id>], b: &[Id]) -> Option<Vec<Id>> {
        let n = b.len();
        let mut a: Vec<Vec<Id>> = a.to_vec();
        let mut b: Vec<Id> = b.to_vec();
        for col in 0..n {
            let is_zero = |p: &Pool, id: Id| p.as_num(id) == Some(0.0);
            let numeric = (col..n).find(|&r| {
                self.as_num(a[r][col])
                    .is_some_and(|v| v != 0.0 && v.is_finite())
            });
            let piv = numeric.or_else(|| (col..n).find(|&r| !is_zero(self, a[r][col])))?;
            a.swap(col, piv);
            b.swap(col, piv);
            for r in 0..n {
                if r == col || is_zero(self, a[r][col]) {
                    continue;
                }
                let f = self.div(a[r][col], a[col][col]);
                let pivot_row = a[col].clone();
                for (k, v) in a[r].iter_mut().enumerate().skip(col) {
                    let t = self.mul(f, pivot_row[k]);
                    *v = self.sub(*v, t);
                }
                let t = self.mul(f, b[col]);
                b[r] = self.sub(b[r], t);
            }
        }
        Some((0..n).map(|i| self.div(b[i], a[i][i])).collect())
    }

    /// `sign(z) * |z|^(1/power)`.
    fn odd_root(&mut self, z: Id, power: f64) -> Id {
        let inv = self.num(1.0 / power);
        self.odd_root_exp(z, inv)
    }

    fn odd_root_exp(&mut self, z: Id, inv: Id) -> Id {
        if self.as_num(inv) == Some(1.0) {
            return z;
        }
        let s = self.call(Func::Sign, &[z]);
        let a = self.call(Func::Abs, &[z]);
        let p = if self.as_num(inv) == Some(0.5) {
            self.call(Func::Sqrt, &[a])
        } else {
            self.call(Func::Pow, &[a, inv])
        };
        self.mul(s, p)
    }

    /// A product/quotient whose factors containing the variable are all of one inner
    /// expression `w`: `sign(w)`, `abs(w)`, `sqrt(abs(w))`, `abs(w)^c`, `w`, `w^k` (integer
    /// k). Returns `(w, coefficient, p)` when the whole is `coefficient * sign(w) |w|^p` with
    /// `p > 0` (an odd, monotone power law).
    fn odd_power(&mut self, root: Id, has: &HashMap<Id, bool>) -> Option<(Id, Id, f64)> {
        let h = |id: Id| has.get(&id).copied().unwrap_or(false);
        // Flatten into (factor, exponent ±1) pairs.
        let mut factors: Vec<(Id, f64)> = Vec::new();
        let mut stack = vec![(root, 1.0)];
        while let Some((id, e)) = stack.pop() {
            match self.node(id) {
                Node::Mul(a, b) => {
                    stack.push((a, e));
                    stack.push((b, e));
                }
                Node::Div(a, b) => {
                    stack.push((a, e));
                    stack.push((b, -e));
                }
                Node::Neg(a) => {
                    let m1 = self.num(-1.0);
                    factors.push((m1, 1.0));
                    stack.push((a, e));
                }
                _ => factors.push((id, e)),
            }
            if factors.len() + stack.len() > 64 {
                return None;
            }
        }
        let mut inner: Option<Id> = None;
        let mut sign_count = 0i64;
        let mut power = 0.0f64;
        let mut coef = self.num(1.0);
        for (f, e) in factors {
            if !h(f) {
                coef = if e > 0.0 {
                    self.mul(coef, f)
                } else {
                    self.div(coef, f)
                };
                continue;
            }
            // (w, sign exponent, abs exponent)
            let (w, s, p) = match self.node(f) {
                Node::Call1(Func::Sign, w) => (w, 1i64, 0.0),
                Node::Call1(Func::Abs, w) => (w, 0, 1.0),
                Node::Call1(Func::Sqrt, a) => match self.node(a) {
                    Node::Call1(Func::Abs, w) => (w, 0, 0.5),
                    _ => return None,
                },
                Node::Call2(Func::Pow, a, b) => {
                    let c = self.as_num(b)?;
                    match self.node(a) {
                        Node::Call1(Func::Abs, w) => (w, 0, c),
                        _ if c.fract() == 0.0 && c.abs() < 64.0 => (a, c as i64, c),
                        _ => return None,
                    }
                }
                _ => (f, 1, 1.0),
            };
            if inner.is_some_and(|i| i != w) {
                return None;
            }
            inner = Some(w);
            // sign(w)^-1 = sign(w) where w != 0.
            sign_count += s;
            power += e * p;
        }
        let w = inner?;
        if sign_count.rem_euclid(2) != 1 || power <= 0.0 || !power.is_finite() {
            return None;
        }
        if h(coef) {
            return None;
        }
        Some((w, coef, power))
    }

    /// Which nodes under `root` contain variable `var`.
    pub(crate) fn contains_map(&self, root: Id, var: u32) -> HashMap<Id, bool> {
        let order = self.reachable(&[root]);
        let mut has: HashMap<Id, bool> =
            HashMap::with_capacity_and_hasher(order.len(), Default::default());
        for id in order {
            let n = self.node(id);
            let v = match n {
                Node::Var(v) => v == var,
                _ => n.children().any(|c| has[&c]),
            };
            has.insert(id, v);
        }
        has
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn check(build: impl Fn(&mut Pool, Id) -> Id, xs: &[f64]) {
        let mut p = Pool::new();
        let x = p.var(0);
        let y = p.var(1);
        let g = build(&mut p, x);
        let inv = p.solve_for(g, 0, y).expect("invertible");
        for &xv in xs {
            let yv = p.eval(g, &|v| if v == 0 { xv } else { 0.0 });
            let back = p.eval(inv, &|v| if v == 1 { yv } else { 0.0 });
            assert!(
                (back - xv).abs() <= 1e-12 * (1.0 + xv.abs()),
                "x = {xv}: g = {yv}, inverse gives {back}"
            );
        }
    }

    const XS: [f64; 7] = [-3.5, -1.0, -0.01, 0.0, 0.2, 1.0, 7.25];
    const POS: [f64; 5] = [0.0, 0.01, 0.2, 1.0, 7.25];

    #[test]
    fn affine_pieces_invert() {
        check(
            |p, x| {
                let a = p.num(3.0);
                let b = p.num(2.0);
                let m = p.mul(a, x);
                let s = p.sub(b, m);
                p.neg(s)
            },
            &XS,
        );
    }

    #[test]
    fn square_law_orifice_inverts_on_the_whole_line() {
        // f = K sign(e) sqrt(|e|)
        check(
            |p, x| {
                let k = p.num(0.7);
                let s = p.call(Func::Sign, &[x]);
                let a = p.call(Func::Abs, &[x]);
                let r = p.call(Func::Sqrt, &[a]);
                let m = p.mul(k, r);
                p.mul(m, s)
            },
            &XS,
        );
        // e = f |f| / K^2
        check(
            |p, x| {
                let a = p.call(Func::Abs, &[x]);
                let m = p.mul(x, a);
                let k = p.num(0.49);
                p.div(m, k)
            },
            &XS,
        );
        // sign(x) |x|^1.5
        check(
            |p, x| {
                let a = p.call(Func::Abs, &[x]);
                let c = p.num(1.5);
                let pw = p.call(Func::Pow, &[a, c]);
                let s = p.call(Func::Sign, &[x]);
                p.mul(s, pw)
            },
            &XS,
        );
    }

    #[test]
    fn sqrt_exp_log_and_powers_invert() {
        check(
            |p, x| {
                let s = p.call(Func::Sqrt, &[x]);
                let k = p.num(2.0);
                p.mul(k, s)
            },
            &POS,
        );
        check(
            |p, x| {
                let e = p.call(Func::Exp, &[x]);
                let one = p.num(1.0);
                let d = p.sub(e, one);
                let is = p.num(1e-3);
                p.mul(is, d)
            },
            &XS,
        );
        check(
            |p, x| {
                let c = p.num(3.0);
                p.call(Func::Pow, &[x, c])
            },
            &XS,
        );
        check(
            |p, x| {
                let c = p.num(1.5);
                p.call(Func::Pow, &[x, c])
            },
            &POS,
        );
        check(
            |p, x| p.call(Func::Tanh, &[x]),
            &[-2.0, -0.3, 0.0, 0.5, 1.5],
        );
    }

    #[test]
    fn non_monotone_laws_are_not_inverted() {
        let mut p = Pool::new();
        let x = p.var(0);
        let y = p.var(1);
        let two = p.num(2.0);
        let sq = p.call(Func::Pow, &[x, two]);
        assert_eq!(p.solve_for(sq, 0, y), None);
        let ab = p.call(Func::Abs, &[x]);
        assert_eq!(p.solve_for(ab, 0, y), None);
        let s = p.sin(x);
        assert_eq!(p.solve_for(s, 0, y), None);
        let xx = p.mul(x, x);
        assert_eq!(p.solve_for(xx, 0, y), None);
        // Affine with the variable twice is solved.
        let two_x = p.add(x, x);
        assert!(p.solve_for(two_x, 0, y).is_some());
        // x + sin(x): x twice, not an odd power law.
        let xs = p.add(x, s);
        assert_eq!(p.solve_for(xs, 0, y), None);
        // Saturating laws only when allowed.
        let th = p.call(Func::Tanh, &[x]);
        assert!(p.solve_for(th, 0, y).is_some());
        assert_eq!(p.solve_for_with(th, 0, y, false), None);
    }

    #[test]
    fn linear_systems_solve_and_singular_ones_are_refused() {
        let mut p = Pool::new();
        let (x, y) = (p.var(0), p.var(1));
        // [x 1; 2 y] w = [1; 0]
        let one = p.num(1.0);
        let two = p.num(2.0);
        let zero = p.num(0.0);
        let w = p
            .solve_linear(&[vec![x, one], vec![two, y]], &[one, zero])
            .unwrap();
        let at = |v: u32| if v == 0 { 3.0 } else { 5.0 };
        let (w0, w1) = (p.eval(w[0], &at), p.eval(w[1], &at));
        assert!((3.0 * w0 + w1 - 1.0).abs() < 1e-14 && (2.0 * w0 + 5.0 * w1).abs() < 1e-14);
        assert!(p
            .solve_linear(&[vec![zero, one], vec![zero, y]], &[one, one])
            .is_none());
    }

    #[test]
    fn sqrt_outside_its_range_is_nan_not_a_value() {
        let mut p = Pool::new();
        let x = p.var(0);
        let y = p.var(1);
        let s = p.call(Func::Sqrt, &[x]);
        let inv = p.solve_for(s, 0, y).unwrap();
        assert!(p.eval(inv, &|_| -1.0).is_nan());
    }
}
