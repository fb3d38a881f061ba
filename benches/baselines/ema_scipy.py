#!/usr/bin/env python3
"""SciPy timing and accuracy baseline: the 2 s nominal EMA simulation (from rest, both input
steps at t = 0) with `scipy.integrate.solve_ivp`, timed in-process.

Default mode: one JSON line per method on stdout,
    {"method": ..., "seconds": ..., "nfev": ..., "max_rel_err": ..., ...}
seconds = median wall time of --reps calls of solve_ivp (the model is read, the exact
solution and the output grid are built outside the timer). max_rel_err is against the exact
matrix-exponential solution (ema.Ema.exact_grid): per state, max over the samples of
|y - y_exact| / max |y_exact|, then the max over the states. With --teval the samples are
the 10 kHz grid (20,001 samples); without it, the solver's own steps (exact values there
from expm(A t), so the figure is not comparable with the --teval one).

--work-precision: sweeps rtol from 1e-3 to 1e-10 (atol = rtol * 1e-3) on the 10 kHz grid
and prints one JSON line per point, then for each method the time needed to reach
--target (default 1e-5).

Examples (from the repository root):
    benches/baselines/.venv/bin/python benches/baselines/ema_scipy.py --teval
    benches/baselines/.venv/bin/python benches/baselines/ema_scipy.py --teval --jac --methods LSODA
    benches/baselines/.venv/bin/python benches/baselines/ema_scipy.py --work-precision
"""
import argparse
import json
import math
import os
import platform
import sys
import time

import numpy as np
import scipy
from scipy.integrate import solve_ivp

sys.dont_write_bytecode = True  # no __pycache__ in the repository
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from ema import MODEL, STATES, T_END, Ema, max_rel_err  # noqa: E402

METHODS = ('LSODA', 'BDF', 'Radau')


def solve(ema, method, rtol, atol, use_jac, t_eval):
    kw = {'jac': ema.jac} if use_jac else {}
    sol = solve_ivp(ema.rhs, (0.0, T_END), np.zeros(6), method=method, t_eval=t_eval,
                    rtol=rtol, atol=atol, **kw)
    if not sol.success:
        raise RuntimeError('%s failed: %s' % (method, sol.message))
    return sol


def measure(ema, method, rtol, atol, use_jac, t_eval, reps, Y_exact):
    """Median seconds of `reps` solves, and the error of the (deterministic) last one."""
    secs = []
    for _ in range(reps):
        t0 = time.perf_counter()
        sol = solve(ema, method, rtol, atol, use_jac, t_eval)
        secs.append(time.perf_counter() - t0)
    Y = sol.y.T
    ref = Y_exact if t_eval is not None else ema.exact_at(sol.t)
    err, per = max_rel_err(Y, ref)
    return {
        'method': method,
        'seconds': float(np.median(secs)),
        'nfev': int(sol.nfev),
        'max_rel_err': err,
        'njev': int(sol.njev),
        'nlu': int(sol.nlu),
        'samples': int(len(sol.t)),
        'rtol': rtol,
        'atol': atol,
        'jac': bool(use_jac),
        'teval': t_eval is not None,
        'reps': reps,
        'seconds_min': float(min(secs)),
        'per_state_err': {s: float(e) for s, e in zip(STATES, per)},
    }


def emit(obj):
    print(json.dumps(obj), flush=True)


def time_to_target(rows, target):
    """The first point (rtol decreasing) whose error is <= target, and the time at the target
    interpolated log-log between it and the point before (when that one misses it)."""
    for k, r in enumerate(rows):
        if r['max_rel_err'] <= target:
            out = {'first_rtol': r['rtol'], 'first_seconds': r['seconds'],
                   'first_err': r['max_rel_err'], 'interpolated_seconds': r['seconds']}
            if k > 0 and rows[k - 1]['max_rel_err'] > target:
                a, b = rows[k - 1], r
                s = ((math.log(target) - math.log(a['max_rel_err']))
                     / (math.log(b['max_rel_err']) - math.log(a['max_rel_err'])))
                out['interpolated_seconds'] = math.exp(
                    math.log(a['seconds']) + s * (math.log(b['seconds']) - math.log(a['seconds'])))
            return out
    return None


def main():
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--methods', default=None,
                    help='comma-separated solve_ivp methods (default LSODA,BDF,Radau; '
                         'LSODA with --work-precision)')
    ap.add_argument('--rtol', type=float, default=1e-6)
    ap.add_argument('--atol', type=float, default=1e-9)
    ap.add_argument('--teval', action='store_true',
                    help='output on the 10 kHz grid (20,001 samples), as bgfdi simulate')
    ap.add_argument('--jac', action='store_true', help='pass the analytic Jacobian')
    ap.add_argument('--reps', type=int, default=None,
                    help='timed runs per point, the median is reported (default 5; 3 with '
                         '--work-precision)')
    ap.add_argument('--work-precision', action='store_true',
                    help='sweep rtol 1e-3..1e-10 (atol = rtol*1e-3), always on the 10 kHz grid')
    ap.add_argument('--per-decade', type=int, default=2,
                    help='work-precision points per decade of rtol (default 2)')
    ap.add_argument('--target', type=float, default=1e-5,
                    help='work-precision: error level whose cost is reported (default 1e-5)')
    ap.add_argument('--verbose', action='store_true', help='versions and model on stderr')
    a = ap.parse_args()

    wp = a.work_precision
    methods = (a.methods or ('LSODA' if wp else ','.join(METHODS))).split(',')
    reps = a.reps or (3 if wp else 5)
    if reps < 1 or a.per_decade < 1:
        ap.error('--reps and --per-decade must be at least 1')

    ema = Ema()
    t_grid, Y_exact = ema.exact_grid()
    if a.verbose:
        print('model %s; Python %s, numpy %s, scipy %s, %s, %d CPUs'
              % (MODEL, platform.python_version(), np.__version__, scipy.__version__,
                 platform.machine(), os.cpu_count()), file=sys.stderr)

    if not wp:
        t_eval = t_grid if a.teval else None
        for m in methods:
            emit(measure(ema, m, a.rtol, a.atol, a.jac, t_eval, reps, Y_exact))
        return 0

    n = 7 * a.per_decade
    rtols = [float('%.6g' % 10.0 ** (-3 - 7 * k / n)) for k in range(n + 1)]
    for m in methods:
        rows = []
        for rtol in rtols:
            atol = float('%.6g' % (rtol * 1e-3))
            r = measure(ema, m, rtol, atol, a.jac, t_grid, reps, Y_exact)
            r['mode'] = 'work-precision'
            rows.append(r)
            emit({k: r[k] for k in ('mode', 'method', 'rtol', 'atol', 'seconds', 'max_rel_err',
                                    'nfev', 'jac', 'reps')})
        hit = time_to_target(rows, a.target)
        emit({'mode': 'work-precision-target', 'method': m, 'target_err': a.target,
              'jac': a.jac, **(hit or {'reached': False})})
    return 0


if __name__ == '__main__':
    sys.exit(main())
