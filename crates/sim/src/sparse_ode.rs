//! The ODE of a compiled system as diffsol equations with a sparse Jacobian whose pattern
//! and values come from the compiled system itself.
//!
//! diffsol's closure builder, given sparse matrices, finds the Jacobian's pattern by probing
//! one column per batch lane (`n` lanes of `n` values: `O(n²)` time and memory, 650 MB at
//! 6,400 states) and then builds the matrix from one product per colour. The compiled
//! system already knows both: its symbolic sparse Jacobian has the pattern, and one
//! evaluation of its Jacobian tape gives every value. So these equations hand diffsol that
//! pattern and write the values straight into the matrix (`set_data_with_indices`), with no
//! probe and no colouring: building costs `O(nnz)`, each Jacobian one tape evaluation.

use diffsol::matrix::sparsity::MatrixSparsity;
use diffsol::{
    ConstantOp, FaerSparseMat, FaerVec, Matrix, NonLinearOp, NonLinearOpJacobian, OdeEquations,
    OdeEquationsRef, Op, ParameterisedOp, UnitCallable, Vector, VectorIndex,
};
use std::cell::RefCell;

pub(crate) type SparseM = FaerSparseMat<f64>;
type V = FaerVec<f64>;
type C = diffsol::FaerContext;
type Index = <V as Vector>::Index;

/// A function of the state and time writing into a slice: the right-hand side, the
/// switching functions.
pub(crate) type StateFn<'c> = &'c dyn Fn(&[f64], f64, &mut [f64]);
/// The Jacobian-vector product `J(x, t) v`.
pub(crate) type JacMulFn<'c> = &'c dyn Fn(&[f64], f64, &[f64], &mut [f64]);
/// The Jacobian's values at `(x, t)`, in the order of its pattern, handed to a consumer.
pub(crate) type JacValuesFn<'c> = &'c dyn Fn(&[f64], f64, &mut dyn FnMut(&[f64]));

/// The equations of one segment.
pub(crate) struct SparseOde<'c> {
    n: usize,
    n_roots: usize,
    rhs: StateFn<'c>,
    jac_mul: JacMulFn<'c>,
    jac_values: JacValuesFn<'c>,
    root: Option<StateFn<'c>>,
    x0: Vec<f64>,
    sparsity: <SparseM as Matrix>::Sparsity,
    /// Where each pattern entry goes in the matrix's data, and `0..nnz`.
    dst: Index,
    src: Index,
    values: RefCell<V>,
    ctx: C,
}

impl<'c> SparseOde<'c> {
    /// Equations for the state `x0` (also the initial value), with Jacobian `pattern`
    /// (row, column; no duplicates) and `n_roots` switching functions (`root`, if any).
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn new(
        x0: &[f64],
        pattern: &[(usize, usize)],
        rhs: StateFn<'c>,
        jac_mul: JacMulFn<'c>,
        jac_values: JacValuesFn<'c>,
        root: Option<StateFn<'c>>,
        n_roots: usize,
    ) -> Result<SparseOde<'c>, String> {
        let n = x0.len();
        let ctx = C::default();
        let sparsity =
            <<SparseM as Matrix>::Sparsity as MatrixSparsity<SparseM>>::try_from_indices(
                n,
                n,
                pattern.to_vec(),
            )
            .map_err(|e| format!("the Jacobian's sparsity pattern: {e}"))?;
        let dst = MatrixSparsity::<SparseM>::get_index(&sparsity, pattern, ctx);
        let src = Index::from_vec((0..pattern.len()).collect(), ctx);
        Ok(SparseOde {
            n,
            n_roots,
            rhs,
            jac_mul,
            jac_values,
            root,
            x0: x0.to_vec(),
            sparsity,
            dst,
            src,
            values: RefCell::new(V::zeros(pattern.len(), ctx)),
            ctx,
        })
    }
}

/// One operator of [`SparseOde`]: what it evaluates is chosen by the wrapper type.
pub(crate) struct Rhs<'a, 'c>(&'a SparseOde<'c>);
pub(crate) struct Init<'a, 'c>(&'a SparseOde<'c>);
pub(crate) struct Root<'a, 'c>(&'a SparseOde<'c>);

macro_rules! sparse_op {
    ($name:ident, $nout:expr) => {
        impl Op for $name<'_, '_> {
            type M = SparseM;
            type V = V;
            type T = f64;
            type C = C;
            fn nstates(&self) -> usize {
                self.0.n
            }
            fn nout(&self) -> usize {
                #[allow(clippy::redundant_closure_call)]
                ($nout)(self.0)
            }
            fn nparams(&self) -> usize {
                0
            }
            fn context(&self) -> &C {
                &self.0.ctx
            }
        }
    };
}

sparse_op!(Rhs, |e: &SparseOde| e.n);
sparse_op!(Init, |e: &SparseOde| e.n);
sparse_op!(Root, |e: &SparseOde| e.n_roots);

impl Op for SparseOde<'_> {
    type M = SparseM;
    type V = V;
    type T = f64;
    type C = C;
    fn nstates(&self) -> usize {
        self.n
    }
    fn nout(&self) -> usize {
        self.n
    }
    fn nparams(&self) -> usize {
        0
    }
    fn context(&self) -> &C {
        &self.ctx
    }
}

impl NonLinearOp for Rhs<'_, '_> {
    fn call_inplace(&self, x: &V, t: f64, y: &mut V) {
        y.for_each_batch_host([x], |y, [x], _| (self.0.rhs)(x, t, y));
    }
}

impl NonLinearOpJacobian for Rhs<'_, '_> {
    fn jac_mul_inplace(&self, x: &V, t: f64, v: &V, y: &mut V) {
        y.for_each_batch_host([x, v], |y, [x, v], _| (self.0.jac_mul)(x, t, v, y));
    }
    fn jacobian_inplace(&self, x: &V, t: f64, y: &mut SparseM) {
        let mut values = self.0.values.borrow_mut();
        values.for_each_batch_host([x], |dst, [x], _| {
            (self.0.jac_values)(x, t, &mut |vals| dst.copy_from_slice(vals))
        });
        y.set_data_with_indices(&self.0.dst, &self.0.src, &values);
    }
    fn jacobian_sparsity(&self) -> Option<<SparseM as Matrix>::Sparsity> {
        Some(self.0.sparsity.clone())
    }
}

impl ConstantOp for Init<'_, '_> {
    fn call_inplace(&self, _t: f64, y: &mut V) {
        y.for_each_batch_host([], |y, [], _| y.copy_from_slice(&self.0.x0));
    }
}

impl NonLinearOp for Root<'_, '_> {
    fn call_inplace(&self, x: &V, t: f64, y: &mut V) {
        if let Some(root) = self.0.root {
            y.for_each_batch_host([x], |y, [x], _| root(x, t, y));
        }
    }
}

impl<'a, 'c> OdeEquationsRef<'a> for SparseOde<'c> {
    type Rhs = Rhs<'a, 'c>;
    type Init = Init<'a, 'c>;
    type Root = Root<'a, 'c>;
    type Mass = ParameterisedOp<'a, UnitCallable<SparseM>>;
    type Out = ParameterisedOp<'a, UnitCallable<SparseM>>;
    type Reset = ParameterisedOp<'a, UnitCallable<SparseM>>;
}

impl<'c> OdeEquations for SparseOde<'c> {
    fn rhs(&self) -> Rhs<'_, 'c> {
        Rhs(self)
    }
    fn mass(&self) -> Option<ParameterisedOp<'_, UnitCallable<SparseM>>> {
        None
    }
    fn root(&self) -> Option<Root<'_, 'c>> {
        self.root.map(|_| Root(self))
    }
    fn out(&self) -> Option<ParameterisedOp<'_, UnitCallable<SparseM>>> {
        None
    }
    fn init(&self) -> Init<'_, 'c> {
        Init(self)
    }
    fn set_params(&mut self, _p: &V) {}
    fn get_params(&self, _p: &mut V) {}
}
