#!/usr/bin/env python3
"""The EMA of models/ema.bg as plain equations (numpy/scipy only).

The parameter values are read from the repository's models/ema.bg (the `param` lines and
the `let n = ...` line), so this file holds equations but no numbers of the model.

Physical states y = [i, w, x_cr, v_r, x_cL, v_L]:

    L_w  di/dt    = U_s on - R_w i - K_m w                  (em.elec, 1-junction)
    J_m  dw/dt    = K_m i - R_fm w - n F_cr                 (em.shaft, 1-junction)
         dx_cr/dt = n w - v_r                               (mpt.stretch)
    M_r  dv_r/dt  = F_cr - R_fr v_r - F_cL                  (mpt.rod, 1-junction)
         dx_cL/dt = v_r - v_L                               (coupling.stretch)
    M_L  dv_L/dt  = F_cL - F_aer on                         (load.surface, 1-junction)

    F_cr = k_cr x_cr + R_cr (n w - v_r)     roller-screw compliance force (mpt.nut)
    F_cL = k_cL x_cL + R_cL (v_r - v_L)     load-coupling force (coupling.link)
    n    = p / (2 pi)                       screw ratio, v_nut = n w, torque = n F_cr
    on   = step(0)                          both inputs switch on at t = 0

bgfdi integrates the energy states x = [lambda_w, h_m, x_cr, p_r, x_cL, p_L]
= [L_w i, J_m w, x_cr, M_r v_r, x_cL, M_L v_L]; `rhs_energy` is that form (the
hand-written system of crates/sim/benches/ema.rs) and `to_physical` / `to_energy` convert.

Run `python ema.py` for a self-check (parameters, Jacobian, energy form, exact solution),
`python ema.py --compare OUT.csv` to compare a nominal `bgfdi simulate` CSV with the exact
solution.
"""
import ast
import math
import operator
import os
import re
import sys

import numpy as np
from scipy.linalg import expm

HERE = os.path.dirname(os.path.abspath(__file__))
MODEL = os.path.normpath(os.path.join(HERE, '..', '..', 'models', 'ema.bg'))

STATES = ['i', 'w', 'x_cr', 'v_r', 'x_cL', 'v_L']
ENERGY_STATES = ['em.lambda_w', 'em.h_m', 'mpt.x_cr', 'mpt.p_r', 'coupling.x_cL', 'load.p_L']
PARAMS = ['U_s', 'L_w', 'R_w', 'K_m', 'J_m', 'R_fm', 'p', 'R_cr', 'k_cr', 'M_r', 'R_fr',
          'R_cL', 'k_cL', 'M_L', 'F_aer']

T_END = 2.0        # s
RATE = 10_000.0    # Hz: 20,001 samples on [0, 2]


# ---- reading models/ema.bg ------------------------------------------------------------

_OPS = {ast.Add: operator.add, ast.Sub: operator.sub, ast.Mult: operator.mul,
        ast.Div: operator.truediv, ast.Pow: operator.pow, ast.USub: operator.neg,
        ast.UAdd: operator.pos}


def eval_const(text, names):
    """Evaluate a constant expression of the model language (numbers, names, pi,
    + - * / ^ and parentheses) without `eval`."""
    tree = ast.parse(text.replace('^', '**'), mode='eval')

    def ev(node):
        if isinstance(node, ast.Expression):
            return ev(node.body)
        if isinstance(node, ast.Constant) and isinstance(node.value, (int, float)):
            return float(node.value)
        if isinstance(node, ast.Name):
            if node.id in names:
                return names[node.id]
            if node.id == 'pi':
                return math.pi
            raise ValueError('unknown name %r in %r' % (node.id, text))
        if isinstance(node, ast.BinOp) and type(node.op) in _OPS:
            return _OPS[type(node.op)](ev(node.left), ev(node.right))
        if isinstance(node, ast.UnaryOp) and type(node.op) in _OPS:
            return _OPS[type(node.op)](ev(node.operand))
        raise ValueError('unsupported expression %r' % text)

    return ev(tree)


def _strip_comment(line):
    """Drop a `#` comment that is not inside a "description"."""
    quoted = False
    for k, c in enumerate(line):
        if c == '"':
            quoted = not quoted
        elif c == '#' and not quoted:
            return line[:k]
    return line


# `param NAME = VALUE [UNIT] [+- DELTA[%]] ["description"]` (docs/model-format.md); the
# value ends where the unit, the uncertainty or the description begins.
_PARAM = re.compile(r'^\s*param\s+([A-Za-z_]\w*)\s*=\s*(.+?)\s*(?:\[|\+-|"|$)')
_LET = re.compile(r'^\s*let\s+([A-Za-z_]\w*)\s*=\s*(.+?)\s*$')
_SIGNAL = re.compile(r'^\s*signal\s+([A-Za-z_]\w*)\s*=\s*(.+?)\s*$')


def read_model(path=MODEL):
    """The top-level `param` and `let` values and the `signal` definitions of a .bg file:
    (params, lets, signals), dicts name -> float / float / source text."""
    params, lets, signals = {}, {}, {}
    depth = 0
    with open(path, encoding='utf-8') as f:
        for raw in f:
            line = _strip_comment(raw)
            if depth == 0:
                m = _PARAM.match(line)
                if m:
                    params[m.group(1)] = eval_const(m.group(2), params)
                m = _LET.match(line)
                if m:
                    lets[m.group(1)] = eval_const(m.group(2), {**params, **lets})
                m = _SIGNAL.match(line)
                if m:
                    signals[m.group(1)] = m.group(2)
            depth += line.count('{') - line.count('}')
    return params, lets, signals


class Ema:
    """Nominal EMA parameters (SI units, as written in the model) and its equations."""

    def __init__(self, path=MODEL):
        params, lets, signals = read_model(path)
        missing = [k for k in PARAMS if k not in params]
        if missing:
            raise ValueError('%s lacks the parameters %s' % (path, ', '.join(missing)))
        # The exact solution below assumes both inputs are unit steps at t = 0.
        if signals.get('on', '').replace(' ', '') != 'step(0)':
            raise ValueError('%s: expected `signal on = step(0)`, found %r'
                             % (path, signals.get('on')))
        if 'n' not in lets:
            raise ValueError('%s lacks `let n = ...` (the screw ratio)' % path)
        self.path = path
        self.params = {k: params[k] for k in PARAMS}
        for k, v in self.params.items():
            setattr(self, k, v)
        self.n = lets['n']
        if not math.isclose(self.n, self.p / (2 * math.pi), rel_tol=1e-15):
            raise ValueError('let n = %r is not p / (2 pi)' % self.n)
        self.mass = np.array([self.L_w, self.J_m, 1.0, self.M_r, 1.0, self.M_L])
        self.A, self.b = self._linear()

    # -- the equations, physical states --------------------------------------------------

    def rhs(self, t, y):
        """dy/dt for t >= 0 (inputs on), y = [i, w, x_cr, v_r, x_cL, v_L]."""
        i, w, x_cr, v_r, x_cl, v_l = y
        n = self.n
        f_cr = self.k_cr * x_cr + self.R_cr * (n * w - v_r)
        f_cl = self.k_cL * x_cl + self.R_cL * (v_r - v_l)
        return [
            (self.U_s - self.R_w * i - self.K_m * w) / self.L_w,
            (self.K_m * i - self.R_fm * w - n * f_cr) / self.J_m,
            n * w - v_r,
            (f_cr - self.R_fr * v_r - f_cl) / self.M_r,
            v_r - v_l,
            (f_cl - self.F_aer) / self.M_L,
        ]

    def jac(self, t, y):
        """Analytic Jacobian d(rhs)/dy (the system is linear: a constant matrix)."""
        return self.A.copy()

    def _linear(self):
        """rhs(t, y) = A y + b, written out from the partial derivatives of `rhs`."""
        n, L, J, Mr, ML = self.n, self.L_w, self.J_m, self.M_r, self.M_L
        kcr, Rcr, kcl, Rcl = self.k_cr, self.R_cr, self.k_cL, self.R_cL
        A = np.array([
            # i              w                          x_cr        v_r                     x_cL       v_L
            [-self.R_w / L, -self.K_m / L,             0.0,        0.0,                    0.0,       0.0],
            [self.K_m / J,  -(self.R_fm + n * n * Rcr) / J, -n * kcr / J, n * Rcr / J,     0.0,       0.0],
            [0.0,            n,                        0.0,        -1.0,                   0.0,       0.0],
            [0.0,            n * Rcr / Mr,             kcr / Mr,   -(Rcr + self.R_fr + Rcl) / Mr, -kcl / Mr, Rcl / Mr],
            [0.0,            0.0,                      0.0,        1.0,                    0.0,       -1.0],
            [0.0,            0.0,                      0.0,        Rcl / ML,               kcl / ML,  -Rcl / ML],
        ])
        b = np.array([self.U_s / L, 0.0, 0.0, 0.0, 0.0, -self.F_aer / ML])
        return A, b

    # -- the energy states of bgfdi ------------------------------------------------------

    def to_physical(self, x):
        """Energy states [lambda_w, h_m, x_cr, p_r, x_cL, p_L] (last axis) to physical."""
        return np.asarray(x, float) / self.mass

    def to_energy(self, y):
        return np.asarray(y, float) * self.mass

    def rhs_energy(self, t, x):
        """dx/dt in bgfdi's energy states, as `Ema::rhs` of crates/sim/benches/ema.rs."""
        i, w, v_r, v_l = x[0] / self.L_w, x[1] / self.J_m, x[3] / self.M_r, x[5] / self.M_L
        f_cr = self.k_cr * x[2] + self.R_cr * (self.n * w - v_r)
        f_cl = self.k_cL * x[4] + self.R_cL * (v_r - v_l)
        return [
            self.U_s - self.R_w * i - self.K_m * w,
            self.K_m * i - self.R_fm * w - self.n * f_cr,
            self.n * w - v_r,
            f_cr - self.R_fr * v_r - f_cl,
            v_r - v_l,
            f_cl - self.F_aer,
        ]

    # -- exact solution ------------------------------------------------------------------

    def steady_state(self):
        return np.linalg.solve(self.A, -self.b)

    def exact_grid(self, t_end=T_END, rate=RATE, y0=None):
        """Exact sampled solution from y0 (default: rest) on the grid k / rate, k = 0..N-1.

        The inputs are constant for t > 0, so one sample period is the exact map
        y[k+1] = Ad y[k] + bd with [[Ad, bd], [0, 1]] = expm([[A h, b h], [0, 0]]).
        Returns (t, Y) with Y of shape (N, 6)."""
        N = int(round(t_end * rate)) + 1
        h = 1.0 / rate
        aug = np.zeros((7, 7))
        aug[:6, :6] = self.A * h
        aug[:6, 6] = self.b * h
        E = expm(aug)
        Ad, bd = E[:6, :6], E[:6, 6]
        Y = np.empty((N, 6))
        Y[0] = 0.0 if y0 is None else y0
        for k in range(N - 1):
            Y[k + 1] = Ad @ Y[k] + bd
        return np.arange(N) / rate, Y

    def exact_at(self, times, y0=None):
        """Exact solution at arbitrary times t >= 0 (one expm per time, slower):
        y(t) = y_ss + expm(A t) (y0 - y_ss)."""
        y_ss = self.steady_state()
        d0 = (np.zeros(6) if y0 is None else np.asarray(y0, float)) - y_ss
        return np.array([y_ss + expm(self.A * t) @ d0 for t in np.asarray(times, float)])


def max_rel_err(Y, Y_ref):
    """Per state: max over samples of |y - y_ref| / max |y_ref|; then the max over states.
    Y, Y_ref of shape (N, 6). Returns (worst, per_state)."""
    Y, Y_ref = np.asarray(Y, float), np.asarray(Y_ref, float)
    per = np.abs(Y - Y_ref).max(axis=0) / np.abs(Y_ref).max(axis=0)
    return float(per.max()), per


def _self_check():
    ema = Ema()
    print('model: %s' % ema.path)
    for k in PARAMS:
        print('  %-6s = %.10g' % (k, ema.params[k]))
    print('  n      = %.10g  (let n = p / (2 pi))' % ema.n)
    ok = True

    def check(name, cond, detail=''):
        nonlocal ok
        ok &= bool(cond)
        print('%s %s %s' % ('ok  ' if cond else 'FAIL', name, detail))

    rng = np.random.default_rng(1)
    scale = np.array([4.0, 240.0, 1.3e-5, 0.1, 1e-5, 0.1])
    y = rng.standard_normal(6) * scale
    # The Jacobian against central differences of rhs (exact for a linear rhs up to
    # round-off).
    Jfd = np.empty((6, 6))
    for j in range(6):
        e = np.zeros(6)
        e[j] = 1e-3 * scale[j]
        Jfd[:, j] = (np.array(ema.rhs(0, y + e)) - np.array(ema.rhs(0, y - e))) / (2 * e[j])
    err = np.abs(Jfd - ema.A).max() / np.abs(ema.A).max()
    check('jacobian vs finite differences', err < 1e-9, '(max rel. diff %.1e)' % err)
    r = np.array(ema.rhs(0, y))
    err = np.abs(ema.A @ y + ema.b - r).max() / np.abs(r).max()
    check('rhs == A y + b', err < 1e-12, '(%.1e)' % err)
    # The energy form (crates/sim/benches/ema.rs) is M * rhs of the physical form.
    re_ = np.array(ema.rhs_energy(0, ema.to_energy(y)))
    err = np.abs(re_ - ema.mass * r).max() / np.abs(re_).max()
    check('rhs_energy == M rhs', err < 1e-12, '(%.1e)' % err)
    # The bench's evaluation point (energy states at t = 0.5 s).
    x_b = np.array([0.012, 0.3031, 1.33e-5, 0.0958, 1.0e-5, 57.48])
    print('  rhs_energy at the bench point of ema.rs:', np.array2string(
        np.array(ema.rhs_energy(0.5, x_b)), precision=6))
    t, Y = ema.exact_grid()
    y_ss = ema.steady_state()
    check('exact_grid(2 s) ~ steady state', np.all(np.abs(Y[-1] - y_ss) <= 1e-6 * np.abs(y_ss)),
          '(y_ss = %s)' % np.array2string(y_ss, precision=6))
    ks = [1, 7, 137, 2500, 10000, 20000]
    Ya = ema.exact_at(t[ks])
    err, _ = max_rel_err(Y[ks], Ya)
    check('exact_grid == exact_at (expm(A t))', err < 1e-9, '(%.1e)' % err)
    print('  steady state: i %.4f A, w %.3f rad/s, v_r = v_L %.5f m/s'
          % (y_ss[0], y_ss[1], y_ss[5]))
    return 0 if ok else 1


def compare_csv(path):
    """Compare a `bgfdi simulate` CSV of the nominal run (columns t, sensors, then the energy
    states) with the exact solution; prints the error per state, returns the worst."""
    import pyarrow.csv as pacsv
    ema = Ema()
    tab = pacsv.read_csv(path)
    missing = [c for c in ['t'] + ENERGY_STATES if c not in tab.column_names]
    if missing:
        raise SystemExit('%s lacks the columns %s' % (path, ', '.join(missing)))
    t = tab['t'].to_numpy()
    rate = round(1.0 / (t[1] - t[0]))
    t_ref, Y_ref = ema.exact_grid(t_end=t[-1], rate=rate)
    if len(t) != len(t_ref) or np.abs(t - t_ref).max() > 1e-9:
        raise SystemExit('%s: the time column is not the grid k / %g' % (path, rate))
    Y = ema.to_physical(np.column_stack([tab[c].to_numpy() for c in ENERGY_STATES]))
    err, per = max_rel_err(Y, Y_ref)
    print('%s: %d samples, max rel. error vs exact %.3e  [%s]' % (
        path, len(t), err, ' '.join('%s %.2e' % (s, e) for s, e in zip(STATES, per))))
    return err


if __name__ == '__main__':
    if len(sys.argv) >= 3 and sys.argv[1] == '--compare':
        for p in sys.argv[2:]:
            compare_csv(p)
        sys.exit(0)
    if len(sys.argv) > 1:
        sys.exit('usage: ema.py                 self-check\n'
                 '       ema.py --compare CSV... compare bgfdi simulate CSVs (nominal) '
                 'with the exact solution')
    sys.exit(_self_check())
