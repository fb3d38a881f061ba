//! The hash-consed expression DAG, its simplifying constructors, differentiation and printing.
//!
//! Invariant: a node's children always have smaller ids than the node itself, so increasing
//! id order is a topological order. Every whole-DAG algorithm here (substitution,
//! differentiation, reachability) is a loop over ids, never a deep recursion, so a chain of
//! 100,000 elements cannot overflow the stack.

use crate::FastHashMap as HashMap;
use crate::Func;
use std::fmt::Write;

/// Index of a node in a [`Pool`].
pub type Id = u32;

/// Comparison operators; they evaluate to 1.0 (true) or 0.0 (false).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum CmpOp {
    Lt,
    Le,
    Gt,
    Ge,
    Eq,
    Ne,
}

impl CmpOp {
    /// The operator as written in model files.
    pub fn symbol(self) -> &'static str {
        match self {
            CmpOp::Lt => "<",
            CmpOp::Le => "<=",
            CmpOp::Gt => ">",
            CmpOp::Ge => ">=",
            CmpOp::Eq => "==",
            CmpOp::Ne => "!=",
        }
    }

    /// Evaluate.
    #[inline]
    pub fn apply(self, a: f64, b: f64) -> f64 {
        let r = match self {
            CmpOp::Lt => a < b,
            CmpOp::Le => a <= b,
            CmpOp::Gt => a > b,
            CmpOp::Ge => a >= b,
            CmpOp::Eq => a == b,
            CmpOp::Ne => a != b,
        };
        if r {
            1.0
        } else {
            0.0
        }
    }
}

/// One node of the DAG. Numbers are stored by their bit pattern so that nodes hash.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Node {
    Num(u64),
    Var(u32),
    Neg(Id),
    Add(Id, Id),
    Sub(Id, Id),
    Mul(Id, Id),
    Div(Id, Id),
    Cmp(CmpOp, Id, Id),
    Call1(Func, Id),
    Call2(Func, Id, Id),
    Call3(Func, Id, Id, Id),
}

impl Node {
    /// The children of this node, in order.
    pub fn children(&self) -> impl Iterator<Item = Id> {
        let (a, b, c): (Option<Id>, Option<Id>, Option<Id>) = match *self {
            Node::Num(_) | Node::Var(_) => (None, None, None),
            Node::Neg(a) | Node::Call1(_, a) => (Some(a), None, None),
            Node::Add(a, b)
            | Node::Sub(a, b)
            | Node::Mul(a, b)
            | Node::Div(a, b)
            | Node::Cmp(_, a, b)
            | Node::Call2(_, a, b) => (Some(a), Some(b), None),
            Node::Call3(_, a, b, c) => (Some(a), Some(b), Some(c)),
        };
        a.into_iter().chain(b).chain(c)
    }
}

/// A hash-consed, simplifying store of expression nodes. See the crate docs.
#[derive(Clone, Debug, Default)]
pub struct Pool {
    nodes: Vec<Node>,
    index: HashMap<Node, Id>,
}

impl Pool {
    /// An empty pool.
    pub fn new() -> Pool {
        Pool::default()
    }

    /// Number of distinct nodes.
    pub fn len(&self) -> usize {
        self.nodes.len()
    }

    /// True when no node has been made yet.
    pub fn is_empty(&self) -> bool {
        self.nodes.is_empty()
    }

    /// The node behind an id.
    pub fn node(&self, id: Id) -> Node {
        self.nodes[id as usize]
    }

    /// The value of a numeric node.
    pub fn as_num(&self, id: Id) -> Option<f64> {
        match self.nodes[id as usize] {
            Node::Num(bits) => Some(f64::from_bits(bits)),
            _ => None,
        }
    }

    fn intern(&mut self, n: Node) -> Id {
        if let Some(&id) = self.index.get(&n) {
            return id;
        }
        let id = self.nodes.len() as Id;
        self.nodes.push(n);
        self.index.insert(n, id);
        id
    }

    /// A number. `-0.0` is stored as `0.0`.
    pub fn num(&mut self, v: f64) -> Id {
        let v = if v == 0.0 { 0.0 } else { v };
        self.intern(Node::Num(v.to_bits()))
    }

    /// A variable.
    pub fn var(&mut self, v: u32) -> Id {
        self.intern(Node::Var(v))
    }

    fn is(&self, id: Id, v: f64) -> bool {
        self.as_num(id) == Some(v)
    }

    /// `-a`.
    pub fn neg(&mut self, a: Id) -> Id {
        match self.node(a) {
            Node::Num(_) => {
                let v = -self.as_num(a).unwrap_or(0.0);
                self.num(v)
            }
            Node::Neg(x) => x,
            Node::Sub(x, y) => self.sub(y, x),
            _ => self.intern(Node::Neg(a)),
        }
    }

    /// `a + b`.
    pub fn add(&mut self, a: Id, b: Id) -> Id {
        if let (Some(x), Some(y)) = (self.as_num(a), self.as_num(b)) {
            return self.num(x + y);
        }
        if self.is(a, 0.0) {
            return b;
        }
        if self.is(b, 0.0) {
            return a;
        }
        if let Node::Neg(c) = self.node(b) {
            return self.sub(a, c);
        }
        if let Node::Neg(c) = self.node(a) {
            return self.sub(b, c);
        }
        if let Some(y) = self.as_num(b) {
            if y < 0.0 {
                let m = self.num(-y);
                return self.sub(a, m);
            }
        }
        self.intern(Node::Add(a, b))
    }

    /// `a - b`.
    pub fn sub(&mut self, a: Id, b: Id) -> Id {
        if let (Some(x), Some(y)) = (self.as_num(a), self.as_num(b)) {
            return self.num(x - y);
        }
        if self.is(b, 0.0) {
            return a;
        }
        if self.is(a, 0.0) {
            return self.neg(b);
        }
        if a == b {
            return self.num(0.0);
        }
        if let Node::Neg(c) = self.node(b) {
            return self.add(a, c);
        }
        self.intern(Node::Sub(a, b))
    }

    /// `a * b`. Constants are moved to the left.
    pub fn mul(&mut self, a: Id, b: Id) -> Id {
        if let (Some(x), Some(y)) = (self.as_num(a), self.as_num(b)) {
            return self.num(x * y);
        }
        if self.is(a, 0.0) || self.is(b, 0.0) {
            return self.num(0.0);
        }
        if self.is(a, 1.0) {
            return b;
        }
        if self.is(b, 1.0) {
            return a;
        }
        if self.is(a, -1.0) {
            return self.neg(b);
        }
        if self.is(b, -1.0) {
            return self.neg(a);
        }
        match (self.node(a), self.node(b)) {
            (Node::Neg(x), Node::Neg(y)) => return self.mul(x, y),
            (Node::Neg(x), _) => {
                let m = self.mul(x, b);
                return self.neg(m);
            }
            (_, Node::Neg(y)) => {
                let m = self.mul(a, y);
                return self.neg(m);
            }
            _ => {}
        }
        if self.as_num(b).is_some() {
            return self.intern(Node::Mul(b, a));
        }
        self.intern(Node::Mul(a, b))
    }

    /// `a / b`.
    pub fn div(&mut self, a: Id, b: Id) -> Id {
        if let (Some(x), Some(y)) = (self.as_num(a), self.as_num(b)) {
            return self.num(x / y);
        }
        if self.is(a, 0.0) {
            return self.num(0.0);
        }
        if self.is(b, 1.0) {
            return a;
        }
        if a == b {
            return self.num(1.0);
        }
        // x / (1 / c) = x c
        if let Node::Div(one, c) = self.node(b) {
            if self.is(one, 1.0) {
                return self.mul(a, c);
            }
        }
        match (self.node(a), self.node(b)) {
            (Node::Neg(x), Node::Neg(y)) => return self.div(x, y),
            (Node::Neg(x), _) => {
                let m = self.div(x, b);
                return self.neg(m);
            }
            (_, Node::Neg(y)) => {
                let m = self.div(a, y);
                return self.neg(m);
            }
            _ => {}
        }
        self.intern(Node::Div(a, b))
    }

    /// `a <op> b`, 1.0 or 0.0.
    pub fn cmp(&mut self, op: CmpOp, a: Id, b: Id) -> Id {
        if let (Some(x), Some(y)) = (self.as_num(a), self.as_num(b)) {
            return self.num(op.apply(x, y));
        }
        self.intern(Node::Cmp(op, a, b))
    }

    /// A call of a built-in function with `args.len() == f.arity()` arguments.
    ///
    /// # Panics
    /// If the number of arguments does not match the arity (a programming error: the model
    /// parser checks arity with a located message).
    pub fn call(&mut self, f: Func, args: &[Id]) -> Id {
        assert_eq!(args.len(), f.arity(), "arity of {}", f.name());
        let nums: Option<Vec<f64>> = args.iter().map(|&a| self.as_num(a)).collect();
        if let Some(v) = nums {
            let g = |i: usize| v.get(i).copied().unwrap_or(0.0);
            return self.num(f.apply(g(0), g(1), g(2)));
        }
        match f {
            Func::If => {
                if let Some(c) = self.as_num(args[0]) {
                    return if c != 0.0 { args[1] } else { args[2] };
                }
                if args[1] == args[2] {
                    return args[1];
                }
            }
            Func::Pow => {
                if self.is(args[1], 1.0) {
                    return args[0];
                }
                if self.is(args[1], 0.0) {
                    return self.num(1.0);
                }
            }
            _ => {}
        }
        let n = match args.len() {
            1 => Node::Call1(f, args[0]),
            2 => Node::Call2(f, args[0], args[1]),
            _ => Node::Call3(f, args[0], args[1], args[2]),
        };
        self.intern(n)
    }

    fn call1(&mut self, f: Func, a: Id) -> Id {
        self.call(f, &[a])
    }

    /// `sin(a)`.
    pub fn sin(&mut self, a: Id) -> Id {
        self.call1(Func::Sin, a)
    }

    /// `if(c, a, b)`.
    pub fn if_(&mut self, c: Id, a: Id, b: Id) -> Id {
        self.call(Func::If, &[c, a, b])
    }

    /// Ids reachable from `roots` (roots included), in increasing (topological) order.
    pub fn reachable(&self, roots: &[Id]) -> Vec<Id> {
        // A hash set, not a bitmap of the whole pool: the cost is that of the sub-DAG
        // visited, so many small queries on a large pool stay linear overall.
        let mut seen: crate::FastHashSet<Id> = Default::default();
        let mut stack: Vec<Id> = roots.to_vec();
        let mut out = Vec::new();
        while let Some(id) = stack.pop() {
            if !seen.insert(id) {
                continue;
            }
            out.push(id);
            stack.extend(self.nodes[id as usize].children());
        }
        out.sort_unstable();
        out
    }

    /// Copy `roots` into another pool, mapping each variable with `var` (which builds the
    /// replacement in the target pool). Returns the new roots.
    pub fn export(
        &self,
        roots: &[Id],
        target: &mut Pool,
        mut var: impl FnMut(&mut Pool, u32) -> Id,
    ) -> Vec<Id> {
        let order = self.reachable(roots);
        let mut map: HashMap<Id, Id> =
            HashMap::with_capacity_and_hasher(order.len(), Default::default());
        for id in order {
            let m = |c: Id| map[&c];
            let new = match self.node(id) {
                Node::Num(bits) => target.num(f64::from_bits(bits)),
                Node::Var(v) => var(target, v),
                Node::Neg(a) => target.neg(m(a)),
                Node::Add(a, b) => target.add(m(a), m(b)),
                Node::Sub(a, b) => target.sub(m(a), m(b)),
                Node::Mul(a, b) => target.mul(m(a), m(b)),
                Node::Div(a, b) => target.div(m(a), m(b)),
                Node::Cmp(op, a, b) => target.cmp(op, m(a), m(b)),
                Node::Call1(f, a) => target.call(f, &[m(a)]),
                Node::Call2(f, a, b) => target.call(f, &[m(a), m(b)]),
                Node::Call3(f, a, b, c) => target.call(f, &[m(a), m(b), m(c)]),
            };
            map.insert(id, new);
        }
        roots.iter().map(|r| map[r]).collect()
    }

    /// The variables that `root` depends on, sorted.
    pub fn vars(&self, root: Id) -> Vec<u32> {
        let mut v: Vec<u32> = self
            .reachable(&[root])
            .into_iter()
            .filter_map(|id| match self.node(id) {
                Node::Var(v) => Some(v),
                _ => None,
            })
            .collect();
        v.sort_unstable();
        v.dedup();
        v
    }

    /// Rebuild `roots` with every node passed through `f` first: where `f(id)` returns
    /// `Some(new)`, `new` replaces the node (used to substitute variables). Returns the
    /// new roots in order.
    pub fn rewrite(
        &mut self,
        roots: &[Id],
        mut f: impl FnMut(&mut Pool, Id) -> Option<Id>,
    ) -> Vec<Id> {
        let order = self.reachable(roots);
        let mut map: HashMap<Id, Id> =
            HashMap::with_capacity_and_hasher(order.len(), Default::default());
        for id in order {
            if let Some(new) = f(self, id) {
                map.insert(id, new);
                continue;
            }
            let m = |c: Id| map[&c];
            let new = match self.node(id) {
                Node::Num(_) | Node::Var(_) => id,
                Node::Neg(a) => self.neg(m(a)),
                Node::Add(a, b) => self.add(m(a), m(b)),
                Node::Sub(a, b) => self.sub(m(a), m(b)),
                Node::Mul(a, b) => self.mul(m(a), m(b)),
                Node::Div(a, b) => self.div(m(a), m(b)),
                Node::Cmp(op, a, b) => self.cmp(op, m(a), m(b)),
                Node::Call1(fun, a) => self.call(fun, &[m(a)]),
                Node::Call2(fun, a, b) => self.call(fun, &[m(a), m(b)]),
                Node::Call3(fun, a, b, c) => self.call(fun, &[m(a), m(b), m(c)]),
            };
            map.insert(id, new);
        }
        roots.iter().map(|r| map[r]).collect()
    }

    /// Replace variables by expressions: `subst(v)` gives the replacement of variable `v`,
    /// or `None` to keep it.
    pub fn substitute(&mut self, roots: &[Id], subst: impl Fn(u32) -> Option<Id>) -> Vec<Id> {
        self.rewrite(roots, |p, id| match p.node(id) {
            Node::Var(v) => subst(v),
            _ => None,
        })
    }

    /// Symbolic derivative of `root` with respect to variable `var`.
    pub fn diff(&mut self, root: Id, var: u32) -> Id {
        self.diff_many(&[root], var)[0]
    }

    /// Derivatives of several roots with respect to one variable, sharing the work.
    pub fn diff_many(&mut self, roots: &[Id], var: u32) -> Vec<Id> {
        let order = self.reachable(roots);
        let mut d: HashMap<Id, Id> =
            HashMap::with_capacity_and_hasher(order.len(), Default::default());
        let zero = self.num(0.0);
        let one = self.num(1.0);
        for id in order {
            let dd = |c: Id| d[&c];
            let r = match self.node(id) {
                Node::Num(_) => zero,
                Node::Var(v) => {
                    if v == var {
                        one
                    } else {
                        zero
                    }
                }
                Node::Neg(a) => self.neg(dd(a)),
                Node::Add(a, b) => self.add(dd(a), dd(b)),
                Node::Sub(a, b) => self.sub(dd(a), dd(b)),
                Node::Mul(a, b) => {
                    let x = self.mul(dd(a), b);
                    let y = self.mul(a, dd(b));
                    self.add(x, y)
                }
                Node::Div(a, b) => {
                    // (da - (a/b) db) / b
                    let q = self.div(a, b);
                    let t = self.mul(q, dd(b));
                    let n = self.sub(dd(a), t);
                    self.div(n, b)
                }
                Node::Cmp(..) => zero,
                Node::Call1(f, a) => {
                    let da = dd(a);
                    if da == zero {
                        zero
                    } else {
                        let g = match f {
                            Func::Abs => self.call1(Func::Sign, a),
                            Func::Sign => zero,
                            Func::Exp => id,
                            Func::Log => self.div(one, a),
                            Func::Sqrt => {
                                let two = self.num(2.0);
                                let t = self.mul(two, id);
                                self.div(one, t)
                            }
                            Func::Sin => self.call1(Func::Cos, a),
                            Func::Cos => {
                                let s = self.call1(Func::Sin, a);
                                self.neg(s)
                            }
                            Func::Tan => {
                                let t2 = self.mul(id, id);
                                self.add(one, t2)
                            }
                            Func::Tanh => {
                                let t2 = self.mul(id, id);
                                self.sub(one, t2)
                            }
                            Func::Atan => {
                                let a2 = self.mul(a, a);
                                let den = self.add(one, a2);
                                self.div(one, den)
                            }
                            _ => unreachable!("unary call of binary function"),
                        };
                        self.mul(g, da)
                    }
                }
                Node::Call2(f, a, b) => {
                    let (da, db) = (dd(a), dd(b));
                    if da == zero && db == zero {
                        zero
                    } else {
                        match f {
                            Func::Min => {
                                let c = self.cmp(CmpOp::Le, a, b);
                                self.if_(c, da, db)
                            }
                            Func::Max => {
                                let c = self.cmp(CmpOp::Ge, a, b);
                                self.if_(c, da, db)
                            }
                            Func::Pow => {
                                // d(a^b) = b a^(b-1) da + a^b ln(a) db
                                let bm1 = self.sub(b, one);
                                let p = self.call(Func::Pow, &[a, bm1]);
                                let t1 = self.mul(b, p);
                                let t1 = self.mul(t1, da);
                                if db == zero {
                                    t1
                                } else {
                                    let l = self.call1(Func::Log, a);
                                    let t2 = self.mul(id, l);
                                    let t2 = self.mul(t2, db);
                                    self.add(t1, t2)
                                }
                            }
                            Func::Atan2 => {
                                // atan2(y, x): (x dy - y dx) / (x^2 + y^2)
                                let t1 = self.mul(b, da);
                                let t2 = self.mul(a, db);
                                let n = self.sub(t1, t2);
                                let a2 = self.mul(a, a);
                                let b2 = self.mul(b, b);
                                let den = self.add(a2, b2);
                                self.div(n, den)
                            }
                            Func::Deadzone => {
                                let above = self.cmp(CmpOp::Gt, a, b);
                                let nb = self.neg(b);
                                let below = self.cmp(CmpOp::Lt, a, nb);
                                let up = self.sub(da, db);
                                let lo = self.add(da, db);
                                let inner = self.if_(below, lo, zero);
                                self.if_(above, up, inner)
                            }
                            _ => unreachable!("binary call of other arity"),
                        }
                    }
                }
                Node::Call3(f, a, b, c) => {
                    let (da, db, dc) = (dd(a), dd(b), dd(c));
                    match f {
                        Func::If => self.if_(a, db, dc),
                        Func::Sat => {
                            let lo = self.cmp(CmpOp::Lt, a, b);
                            let hi = self.cmp(CmpOp::Gt, a, c);
                            let inner = self.if_(hi, dc, da);
                            self.if_(lo, db, inner)
                        }
                        _ => unreachable!("ternary call of other arity"),
                    }
                }
            };
            d.insert(id, r);
        }
        roots.iter().map(|r| d[r]).collect()
    }

    /// True when `root` is affine in variable `var` (its derivative does not depend on it),
    /// which is what lets a law be inverted symbolically.
    pub fn is_affine_in(&mut self, root: Id, var: u32) -> bool {
        let d = self.diff(root, var);
        !self.vars(d).contains(&var) && !self.depends_nonsmoothly(root, var)
    }

    fn depends_nonsmoothly(&self, root: Id, var: u32) -> bool {
        // A comparison or nonsmooth call whose argument contains `var` makes the law
        // piecewise, which the derivative test alone does not see (its derivative is an
        // `if` whose condition mentions `var`, caught above) — except for `sign` and
        // comparisons, whose derivative is zero.
        let order = self.reachable(&[root]);
        let mut has: HashMap<Id, bool> =
            HashMap::with_capacity_and_hasher(order.len(), Default::default());
        for id in order {
            let n = self.node(id);
            let h = match n {
                Node::Var(v) => v == var,
                _ => n.children().any(|c| has[&c]),
            };
            has.insert(id, h);
            let nonsmooth = match n {
                Node::Cmp(..) => true,
                Node::Call1(f, _) | Node::Call2(f, _, _) | Node::Call3(f, _, _, _) => {
                    f.is_nonsmooth()
                }
                _ => false,
            };
            if nonsmooth && n.children().any(|c| has[&c]) {
                return true;
            }
        }
        false
    }

    /// Readable infix form with minimal parentheses; `name` prints a variable.
    /// The text parses back with the model language's expression grammar.
    ///
    /// A DAG that shares large subexpressions (see [`Pool::share`]) would print as a tree
    /// exponentially larger than itself: those are printed once, under a name, after the
    /// expression: `_s2 * _s2 + _s2 where _s1 = ...; _s2 = ... _s1 ...` (definitions in
    /// dependency order). An expression that shares nothing that large prints as before,
    /// with no `where`.
    pub fn display(&self, root: Id, name: &dyn Fn(u32) -> String) -> String {
        let shared = self.share(&[root], name);
        let mut s = self.display_shared(root, name, &shared);
        if !shared.is_empty() {
            s.push_str(" where ");
            for (k, (n, d)) in shared.definitions(self, name).into_iter().enumerate() {
                if k > 0 {
                    s.push_str("; ");
                }
                s.push_str(&n);
                s.push_str(" = ");
                s.push_str(&d);
            }
        }
        s
    }

    /// The subexpressions worth printing once, under a name, when `roots` are printed
    /// together. None when the roots printed as trees have at most [`SHARE_ABOVE_NODES`]
    /// nodes in all (the usual case: the text is as it always was); otherwise the nodes
    /// used more than once (every use in the DAG reachable from `roots` counts, and each
    /// root once) whose printed size — counting the nodes already named as one — is at
    /// least [`SHARE_MIN_NODES`]. The printed size of every expression is
    /// then at most linear in the size of the DAG, where the tree form may be exponential
    /// (`y_k = y_{k-1} * y_{k-1} + y_{k-1}` over twenty stages). Names are `_s1`, `_s2`, ...
    /// in dependency order (with more leading `_` where a variable's name is of that form).
    pub fn share(&self, roots: &[Id], name: &dyn Fn(u32) -> String) -> Shared {
        let order = self.reachable(roots);
        let pos: HashMap<Id, usize> = order.iter().enumerate().map(|(i, &id)| (id, i)).collect();
        let mut uses = vec![0u32; order.len()];
        for &r in roots {
            uses[pos[&r]] = uses[pos[&r]].saturating_add(1);
        }
        for &id in &order {
            for c in self.node(id).children() {
                let k = pos[&c];
                uses[k] = uses[k].saturating_add(1);
            }
        }
        // Printed as trees when those stay small: the text is then exactly as before.
        let mut tree = vec![0u64; order.len()];
        for (i, &id) in order.iter().enumerate() {
            tree[i] = self
                .node(id)
                .children()
                .fold(1u64, |a, c| a.saturating_add(tree[pos[&c]]));
        }
        let total = roots
            .iter()
            .fold(0u64, |a, r| a.saturating_add(tree[pos[r]]));
        if total <= SHARE_ABOVE_NODES {
            return Shared::default();
        }
        let mut size = vec![0usize; order.len()];
        let mut named = vec![false; order.len()];
        let mut picked = Vec::new();
        for (i, &id) in order.iter().enumerate() {
            let n = self.node(id);
            let mut sz = 1usize;
            for c in n.children() {
                let k = pos[&c];
                sz = sz.saturating_add(if named[k] { 1 } else { size[k] });
            }
            size[i] = sz;
            if uses[i] >= 2 && sz >= SHARE_MIN_NODES && !matches!(n, Node::Num(_) | Node::Var(_)) {
                named[i] = true;
                picked.push(id);
            }
        }
        if picked.is_empty() {
            return Shared::default();
        }
        // A prefix no variable's name could be confused with.
        let var_names: std::collections::HashSet<String> = order
            .iter()
            .filter_map(|&id| match self.node(id) {
                Node::Var(v) => Some(name(v)),
                _ => None,
            })
            .collect();
        let mut prefix = "_s".to_string();
        while var_names.iter().any(|n| {
            n.strip_prefix(prefix.as_str())
                .is_some_and(|d| !d.is_empty() && d.bytes().all(|b| b.is_ascii_digit()))
        }) {
            prefix.insert(0, '_');
        }
        let names = picked
            .iter()
            .enumerate()
            .map(|(k, &id)| (id, format!("{prefix}{}", k + 1)))
            .collect();
        Shared {
            order: picked,
            names,
        }
    }

    /// Print `root` with the nodes of `shared` (other than `root` itself) as their names.
    pub fn display_shared(
        &self,
        root: Id,
        name: &dyn Fn(u32) -> String,
        shared: &Shared,
    ) -> String {
        let mut s = String::new();
        self.fmt(root, 0, name, Some((root, shared)), &mut s);
        s
    }

    fn prec(&self, id: Id) -> u8 {
        match self.node(id) {
            Node::Cmp(..) => 0,
            Node::Add(..) | Node::Sub(..) => 1,
            Node::Mul(..) | Node::Div(..) => 2,
            Node::Neg(_) => 3,
            Node::Num(bits) if f64::from_bits(bits) < 0.0 => 3,
            Node::Call2(Func::Pow, ..) => 4,
            _ => 5,
        }
    }

    /// Writes `id` with an explicit work stack rather than recursion: an expression is as
    /// deep as the causal path it came from (a chain of `n` transformers gives `n` levels),
    /// and printing must not overflow the stack where derivation and compilation cope.
    fn fmt(
        &self,
        id: Id,
        min: u8,
        name: &dyn Fn(u32) -> String,
        shared: Option<(Id, &Shared)>,
        s: &mut String,
    ) {
        enum Work {
            Expr(Id, u8),
            Text(&'static str),
            Cmp(CmpOp),
        }
        let mut stack = vec![Work::Expr(id, min)];
        while let Some(w) = stack.pop() {
            let (id, min) = match w {
                Work::Text(t) => {
                    s.push_str(t);
                    continue;
                }
                Work::Cmp(op) => {
                    let _ = write!(s, " {} ", op.symbol());
                    continue;
                }
                Work::Expr(id, min) => (id, min),
            };
            if let Some((root, sh)) = shared {
                if id != root {
                    if let Some(n) = sh.names.get(&id) {
                        s.push_str(n);
                        continue;
                    }
                }
            }
            let paren = self.prec(id) < min;
            if paren {
                s.push('(');
                stack.push(Work::Text(")"));
            }
            // Children are pushed last-first so that they pop in reading order.
            let infix = |a: Id, ma: u8, op: Work, b: Id, mb: u8, stack: &mut Vec<Work>| {
                stack.push(Work::Expr(b, mb));
                stack.push(op);
                stack.push(Work::Expr(a, ma));
            };
            match self.node(id) {
                Node::Num(bits) => {
                    let v = f64::from_bits(bits);
                    let _ = write!(s, "{}", fmt_num(v));
                }
                Node::Var(v) => s.push_str(&name(v)),
                Node::Neg(a) => {
                    // `-a * b` reads as `(-a) * b`, which is the same number exactly.
                    s.push('-');
                    stack.push(Work::Expr(a, 2));
                }
                Node::Add(a, b) => infix(a, 1, Work::Text(" + "), b, 2, &mut stack),
                Node::Sub(a, b) => infix(a, 1, Work::Text(" - "), b, 2, &mut stack),
                Node::Mul(a, b) => infix(a, 2, Work::Text(" * "), b, 3, &mut stack),
                Node::Div(a, b) => infix(a, 2, Work::Text(" / "), b, 3, &mut stack),
                Node::Cmp(op, a, b) => infix(a, 1, Work::Cmp(op), b, 1, &mut stack),
                Node::Call2(Func::Pow, a, b) => infix(a, 5, Work::Text("^"), b, 5, &mut stack),
                n => {
                    let (f, args): (Func, Vec<Id>) = match n {
                        Node::Call1(f, a) => (f, vec![a]),
                        Node::Call2(f, a, b) => (f, vec![a, b]),
                        Node::Call3(f, a, b, c) => (f, vec![a, b, c]),
                        _ => unreachable!(),
                    };
                    s.push_str(f.name());
                    s.push('(');
                    stack.push(Work::Text(")"));
                    for (i, a) in args.iter().enumerate().rev() {
                        stack.push(Work::Expr(*a, 0));
                        if i > 0 {
                            stack.push(Work::Text(", "));
                        }
                    }
                }
            }
        }
    }

    /// Evaluate `root` directly (slow path, for tests and one-off values): `var(v)` gives
    /// the value of variable `v`.
    pub fn eval(&self, root: Id, var: &dyn Fn(u32) -> f64) -> f64 {
        let order = self.reachable(&[root]);
        let mut val: HashMap<Id, f64> =
            HashMap::with_capacity_and_hasher(order.len(), Default::default());
        for id in order {
            let g = |c: Id| val[&c];
            let v = match self.node(id) {
                Node::Num(bits) => f64::from_bits(bits),
                Node::Var(v) => var(v),
                Node::Neg(a) => -g(a),
                Node::Add(a, b) => g(a) + g(b),
                Node::Sub(a, b) => g(a) - g(b),
                Node::Mul(a, b) => g(a) * g(b),
                Node::Div(a, b) => g(a) / g(b),
                Node::Cmp(op, a, b) => op.apply(g(a), g(b)),
                Node::Call1(f, a) => f.apply(g(a), 0.0, 0.0),
                Node::Call2(f, a, b) => f.apply(g(a), g(b), 0.0),
                Node::Call3(f, a, b, c) => f.apply(g(a), g(b), g(c)),
            };
            val.insert(id, v);
        }
        val[&root]
    }
}

/// Expressions that print as trees of at most this many nodes in all print as trees (see
/// [`Pool::share`]): the equations of ordinary models read as they always did.
pub const SHARE_ABOVE_NODES: u64 = 20_000;

/// Smallest printed size (in nodes) of a shared subexpression printed once under a name,
/// where expressions are too large to print as trees (see [`Pool::share`]).
pub const SHARE_MIN_NODES: usize = 12;

/// Subexpressions printed once under a name: see [`Pool::share`].
#[derive(Clone, Debug, Default)]
pub struct Shared {
    /// The named nodes in dependency order (each one's definition uses earlier names only).
    order: Vec<Id>,
    names: HashMap<Id, String>,
}

impl Shared {
    /// True when nothing is shared enough to be named.
    pub fn is_empty(&self) -> bool {
        self.order.is_empty()
    }

    /// Number of named subexpressions.
    pub fn len(&self) -> usize {
        self.order.len()
    }

    /// The name of node `id`, if it is named.
    pub fn name_of(&self, id: Id) -> Option<&str> {
        self.names.get(&id).map(String::as_str)
    }

    /// `(name, definition)` of each named subexpression, in dependency order.
    pub fn definitions(&self, pool: &Pool, name: &dyn Fn(u32) -> String) -> Vec<(String, String)> {
        self.order
            .iter()
            .map(|&id| (self.names[&id].clone(), pool.display_shared(id, name, self)))
            .collect()
    }
}

/// Shortest round-trip decimal form of a number, as printed in equations.
pub fn fmt_num(v: f64) -> String {
    if v.is_finite() && v == v.trunc() && v.abs() < 1e15 {
        format!("{}", v as i64)
    } else if v.is_finite() && (v.abs() >= 1e6 || v.abs() < 1e-4) {
        format!("{:e}", v)
    } else {
        format!("{}", v)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn names(v: u32) -> String {
        ["x", "y", "z"][v as usize].to_string()
    }

    #[test]
    fn simplifies_on_construction() {
        let mut p = Pool::new();
        let x = p.var(0);
        let zero = p.num(0.0);
        let one = p.num(1.0);
        let a = p.add(x, zero);
        assert_eq!(a, x);
        let m = p.mul(one, x);
        assert_eq!(m, x);
        let s = p.sub(x, x);
        assert_eq!(p.as_num(s), Some(0.0));
        let nx = p.neg(x);
        let nnx = p.neg(nx);
        assert_eq!(nnx, x);
    }

    #[test]
    fn prints_minimal_parentheses() {
        let mut p = Pool::new();
        let (x, y, z) = (p.var(0), p.var(1), p.var(2));
        let s = p.sub(y, z);
        let e = p.mul(x, s);
        assert_eq!(p.display(e, &names), "x * (y - z)");
        let s2 = p.sub(x, s);
        assert_eq!(p.display(s2, &names), "x - (y - z)");
        let d = p.div(x, e);
        assert_eq!(p.display(d, &names), "x / (x * (y - z))");
        let two = p.num(2.0);
        let pw = p.call(Func::Pow, &[s, two]);
        assert_eq!(p.display(pw, &names), "(y - z)^2");
        let c = p.cmp(CmpOp::Gt, s, x);
        let m = p.call(Func::Max, &[c, z]);
        let n = p.neg(m);
        let t = p.call(Func::If, &[c, n, x]);
        assert_eq!(p.display(t, &names), "if(y - z > x, -max(y - z > x, z), x)");
    }

    #[test]
    fn deep_expressions_print_without_overflowing_the_stack() {
        // A chain of transformers gives `m * (m * (... q))`: as deep as the causal path.
        let mut p = Pool::new();
        let (x, y) = (p.var(0), p.var(1));
        let n = 200_000;
        let mut e = y;
        for _ in 0..n {
            let t = p.call(Func::Tanh, &[e]);
            e = p.mul(x, t);
        }
        let text = p.display(e, &names);
        assert_eq!(text.len(), n * "x * tanh()".len() + 1);
        assert!(text.starts_with("x * tanh(x * tanh("), "{}", &text[..40]);
        assert!(text.ends_with(&format!("x * tanh(y{}", ")".repeat(n))));
    }

    #[test]
    fn derivative_matches_finite_difference() {
        let mut p = Pool::new();
        let (x, y) = (p.var(0), p.var(1));
        let xy = p.mul(x, y);
        let t = p.call(Func::Tanh, &[xy]);
        let e = p.call(Func::Exp, &[x]);
        let q = p.div(t, e);
        let h = p.num(0.1);
        let dz = p.call(Func::Deadzone, &[x, h]);
        let f = p.add(q, dz);
        let df = p.diff(f, 0);
        for &(xv, yv) in &[(0.3, 1.7), (-0.5, 0.2), (2.0, -1.0)] {
            let val = |v: f64| move |i: u32| if i == 0 { v } else { yv };
            let eps = 1e-6;
            let fd = (p.eval(f, &val(xv + eps)) - p.eval(f, &val(xv - eps))) / (2.0 * eps);
            let an = p.eval(df, &val(xv));
            assert!((fd - an).abs() < 1e-6, "x={xv}: fd {fd} vs {an}");
        }
    }

    #[test]
    fn affine_detection() {
        let mut p = Pool::new();
        let (x, y) = (p.var(0), p.var(1));
        let l = p.mul(y, x);
        assert!(p.is_affine_in(l, 0));
        let h = p.num(0.1);
        let dz = p.call(Func::Deadzone, &[x, h]);
        assert!(!p.is_affine_in(dz, 0));
        let sq = p.mul(x, x);
        assert!(!p.is_affine_in(sq, 0));
        let c = p.cmp(CmpOp::Gt, x, h);
        let piece = p.mul(c, x);
        assert!(!p.is_affine_in(piece, 0));
    }

    #[test]
    fn shared_subexpressions_print_once_when_the_tree_is_large() {
        // y_k = y_{k-1} * y_{k-1} + y_{k-1}: the tree has 3^k leaves, the DAG 2k nodes.
        let mut p = Pool::new();
        let mut y = p.var(0);
        for _ in 0..40 {
            let sq = p.mul(y, y);
            y = p.add(sq, y);
        }
        let text = p.display(y, &names);
        assert!(text.len() < 2_000, "{} bytes", text.len());
        let (body, defs) = text.split_once(" where ").expect("shared");
        assert_eq!(
            body,
            "(_s19 * _s19 + _s19) * (_s19 * _s19 + _s19) + (_s19 * _s19 + _s19)"
        );
        assert!(
            defs.starts_with("_s1 = (x * x + x) * (x * x + x) + (x * x + x); _s2 = "),
            "{text}"
        );
        // Small trees print as before, even when shared.
        let x = p.var(0);
        let sq = p.mul(x, x);
        let e = p.add(sq, x);
        assert_eq!(p.display(e, &names), "x * x + x");
        assert!(p.share(&[e], &names).is_empty());
    }

    #[test]
    fn shared_names_avoid_the_variables_names() {
        let mut p = Pool::new();
        let mut y = p.var(0);
        for _ in 0..40 {
            let sq = p.mul(y, y);
            y = p.add(sq, y);
        }
        let text = p.display(y, &|_| "_s1".to_string());
        assert!(text.contains("__s1 = "), "{}", &text[..200.min(text.len())]);
    }

    #[test]
    fn deep_chains_do_not_overflow() {
        let mut p = Pool::new();
        let x = p.var(0);
        let mut e = x;
        for _ in 0..200_000 {
            e = p.add(e, x);
        }
        let d = p.diff(e, 0);
        assert_eq!(p.eval(d, &|_| 1.0), 200_001.0);
    }
}
