"""Compare the state equations `bgfdi equations` prints (the blessed goldens
tests/golden/textbook/**/<stem>.equations.txt) with the hand derivations at the end of the
model files, transcribed below, symbolically (sympy: the difference simplifies to 0) and
numerically (random positive parameters, real states and signals). Parameters and lets are
positive symbols. For a model without states the outputs are compared.

    python3 tests/models/textbook/hand_vs_printed.py

Prints one line per model: per state SYMBOLIC (the difference simplifies to 0) or
not-symbolic, the largest relative numeric difference, and `implicit` where the printed
equation has a factor on the left (dependent storage). See README.md for the table.
"""
import os, re, random, sys
import sympy as sp

random.seed(0)
ROOT = os.path.normpath(os.path.join(os.path.dirname(os.path.abspath(__file__)), "../../.."))
FUNCS = {"sqrt": sp.sqrt, "abs": sp.Abs, "sign": sp.sign, "sin": sp.sin, "cos": sp.cos,
         "exp": sp.exp, "log": sp.log}

def norm(s):
    s = s.replace("->", "__")
    s = re.sub(r"(?<=[A-Za-z_0-9])\.(?=[A-Za-z_])", "_", s)
    return s.replace("^", "**")

def syms_of(model_path):
    txt = open(model_path).read()
    params = set(re.findall(r"^\s*param\s+(\w+)", txt, re.M))
    lets = set(re.findall(r"^\s*let\s+(\w+)", txt, re.M))
    return params | lets

def parse(expr, positive):
    expr = norm(expr)
    names = set(re.findall(r"(?<![A-Za-z_0-9])[A-Za-z_][A-Za-z_0-9]*", expr)) - set(FUNCS)
    expr = re.sub(r"(?<![A-Za-z_0-9])([A-Za-z_][A-Za-z_0-9]*)", lambda m: m.group(1) if m.group(1) in FUNCS else "S_" + m.group(1), expr)
    loc = dict(FUNCS)
    for n in names:
        loc["S_" + n] = sp.Symbol("S_" + n, positive=True) if n in positive else sp.Symbol("S_" + n, real=True)
    return sp.parse_expr(expr, local_dict=loc)

def golden(stem_path, section):
    lines = open(stem_path).read().splitlines()
    out, on = [], False
    for l in lines:
        if l.startswith(section):
            on = True
            continue
        if on:
            if not l.strip():
                break
            out.append(l.strip())
    return out

def parse_state_eq(line, positive):
    m = re.match(r"^(.*) \* d(\S+)/dt = (.*)$", line) or re.match(r"^()d(\S+)/dt = (.*)$", line)
    factor, state, rhs = m.groups()
    state = state.strip("()")
    f = parse(factor, positive) if factor else sp.Integer(1)
    return state, parse(rhs, positive) / f, bool(factor)

def subs_defs(e, defs, positive):
    # repeatedly substitute hand-only abbreviations
    for _ in range(5):
        for k, v in defs.items():
            e = e.subs(sp.Symbol("S_" + norm(k), positive=True), parse(v, positive))
            e = e.subs(sp.Symbol("S_" + norm(k), real=True), parse(v, positive))
    return e

def numeric_equal(a, b, trials=20):
    fs = sorted(a.free_symbols | b.free_symbols, key=str)
    worst = 0.0
    for _ in range(trials):
        vals = {s: (random.uniform(0.5, 2.0) if s.is_positive else random.uniform(-2, 2)) for s in fs}
        va, vb = complex(a.evalf(subs=vals)), complex(b.evalf(subs=vals))
        worst = max(worst, abs(va - vb) / max(1e-300, abs(va) + abs(vb)))
    return worst

CASES = {}
def case(path, eqs, defs=None, section="state equations"):
    CASES[path] = (eqs, defs or {}, section)

T = "tests/models/textbook/"
case(T+"dc_motor_flexible_gearbox.bg", {
    "lambda_a": "U_a*on - R_a*lambda_a/L_a - K*h_m/J_m",
    "h_m": "K*lambda_a/L_a - b_m*h_m/J_m - n*k_s*theta_s",
    "theta_s": "n*h_m/J_m - h_L/J_L",
    "h_L": "k_s*theta_s - b_L*h_L/J_L - T_L*load"})
case(T+"dc_motor_rigid_gearbox.bg", {
    "lambda_a": "U_a*on - R_a*lambda_a/L_a - K*h_m/J_m",
    "h_m": "J_m/(J_m + n^2*J_L)*(K*lambda_a/L_a - (b_m + n^2*b_L)*h_m/J_m - n*T_L*load)"})
case(T+"diode_rc.bg", {"q_C": "loop->dnode.f"})
case(T+"gears.bg", {"p_1": "J_1/(J_1 + n^2*J_2)*(T_0*on - (b_1 + n^2*b_2)*p_1/J_1)"})
case(T+"hydraulic_cylinder.bg", {
    "V_c": "Q_p*on - V_c/(C_h*R_leak) - A_p*p_m/m",
    "p_m": "A_p*V_c/C_h - b*p_m/m - k*x", "x": "p_m/m"}, {"C_h": "V_0/beta"})
for s in ["orifice_conductance", "orifice_flow_meter"]:
    case(T+s+".bg", {"V": "K*sqrt(abs(P_s*on - V/C_t))*sign(P_s*on - V/C_t) - V/(C_t*R_out)"})
case(T+"orifice_tanks.bg", {"V_1": "-K*sqrt(abs(dp))*sign(dp)", "V_2": "K*sqrt(abs(dp))*sign(dp)"},
     {"dp": "V_1/C_1 - V_2/C_2"})
case(T+"orifice_tanks_level.bg", {"V_1": "-K*sqrt(abs(dp))*sign(dp)", "V_2": "K*sqrt(abs(dp))*sign(dp)"},
     {"dp": "V_1/C_t - V_2/C_t"})
case(T+"parallel_resistors.bg", {"q_C": "(U_0*on - q_C/C_1)/(R_s + R_p)"}, {"R_p": "1/(1/R_a + G_b)"})
case(T+"pendulum.bg", {"theta": "p/J", "p": "-b*p/J - m*g*L*sin(theta)"})
case(T+"quarter_car.bg", {"q_t": "v_road - p_u/m_u", "p_u": "k_t*q_t - F_s",
     "q_s": "p_u/m_u - p_s/m_s", "p_s": "F_s"}, {"F_s": "k_s*q_s + b_s*(p_u/m_u - p_s/m_s)"})
case(T+"radiation_cooling.bg", {"Q_h": "-s_r*((Q_h/C_th)^4 - T_a^4) - G*(Q_h/C_th - T_a)"})
case(T+"radiation_two_bodies.bg", {"Q_1": "-f_r", "Q_2": "f_r - G*(Q_2/C_2 - T_a)"},
     {"f_r": "s_r*((Q_1/C_1)^4 - (Q_2/C_2)^4)"})
case(T+"resistor_ladder.bg", {"q_C": "(u_a - q_C/C_1)/R_3 - q_C/(C_1*R_4)"},
     {"u_a": "(U_0*on/R_1 + (q_C/C_1)/R_3)/(1/R_1 + 1/R_2 + 1/R_3)"})
case(T+"rigid_masses.bg", {"p_1": "m_1/(m_1 + m_2)*(F_0*on - b*p_1/m_1 - k*x)", "x": "p_1/m_1"})
case(T+"rlc_init_expr.bg", {"lambda": "U_0*on - R_1*lambda/L_1 - q_C/C_1", "q_C": "lambda/L_1"})
case(T+"series_dampers.bg", {"p": "F_0*on - b_1*b_2/(b_1 + b_2)*p/m"})
case(T+"tank_sqrt_from_empty.bg", {"V": "Q_in*on - k_o*sqrt(V/C_t)"})
case(T+"two_tank_linear.bg", {"V_1": "Q_in*on - (V_1/C_1 - V_2/C_2)/R_12",
     "V_2": "(V_1/C_1 - V_2/C_2)/R_12 - V_2/(C_2*R_out)"})
case(T+"two_tank_nonlinear.bg", {"V_1": "Q_in*on - q_12", "V_2": "q_12 - q_out"},
     {"q_12": "K_12*sqrt(abs(dp))*sign(dp)", "q_out": "K_o*sqrt(V_2/C_2)", "dp": "V_1/C_1 - V_2/C_2"})
case(T+"voltage_divider.bg", {"i": "u/(R_1 + R_p)", "u_m": "R_p*u/(R_1 + R_p)"},
     {"R_p": "R_2*R_L/(R_2 + R_L)"}, section="outputs")
M = "tests/models/"
case(M+"geared_inertias.bg", {"p_1": "(T_0*on - (b_1 + n^2*b_2)*p_1/J_1)/(1 + n^2*J_2/J_1)"})
case(M+"series_dampers.bg", {"p": "on - b_1*b_2/(b_1 + b_2)*p/M"})
case(M+"diode_loop.bg", {"q": "d.f - q/(C_1*R_2)"})
case(M+"resistor_network.bg", {"i_1": "U_0*on/(R_1 + R_p)", "u_split": "R_p*U_0*on/(R_1 + R_p)"},
     {"R_p": "R_2*R_3/(R_2 + R_3)"}, section="outputs")
case(M+"two_masses_one_junction.bg", {"m1.p": "M_1/(M_1 + M_2)*(F_0*on - b*m1.p/M_1)"})
case(M+"derivative_causality.bg", {"h_1": "J_1/(J_1 + J_2)*(T_0*on - b*h_1/J_1)"})
case(M+"algebraic_loop.bg", {"q_C": "(u_n - q_C/C_1)/R_3"},
     {"u_n": "(U_0*on + (R_1/R_3)*q_C/C_1)/(1 + R_1/R_2 + R_1/R_3)"})
# No hand derivation in these files: the obvious one (ours).
case(M+"orifice_meter.bg", {"V_1": "Q*on - K*sqrt(abs(dp))*sign(dp)", "V_2": "K*sqrt(abs(dp))*sign(dp)"},
     {"dp": "V_1/A_1 - V_2/A_2"})
case(M+"sqrt_tank.bg", {"V": "Q*on - k*sqrt(V/A)"})
case(M+"voltage_divider.bg", {"u": "U_0*on*R_2/(R_1 + R_2)", "i": "U_0*on/(R_1 + R_2)"}, section="outputs")

for path, (hand, defs, section) in CASES.items():
    stem = path.split("/")[-1][:-3]
    g = ROOT + "/tests/golden/textbook/" + ("" if "/textbook/" in path else "models/") + stem + ".equations.txt"
    positive = syms_of(ROOT + "/" + path)
    lines = golden(g, section)
    got = {}
    for l in lines:
        if section == "outputs":
            name, rhs = l.split(" = ", 1)
            got[name] = (parse(rhs, positive), False)
        else:
            st, e, implicit = parse_state_eq(l, positive)
            got[st] = (e, implicit)
    res = []
    for st, h in hand.items():
        he = subs_defs(parse(h, positive), defs, positive)
        pe, implicit = got[st]
        d = sp.simplify(sp.expand(pe - he))
        sym = d == 0
        if not sym:
            d2 = sp.simplify(sp.together(pe - he))
            sym = d2 == 0
        num = numeric_equal(pe, he)
        res.append(f"{st}: {'SYMBOLIC' if sym else 'not-symbolic'} num={num:.1e}{' implicit' if implicit else ''}")
    missing = set(got) - set(hand)
    print(f"{path}: " + "; ".join(res) + (f"  UNCHECKED {sorted(missing)}" if missing else ""))
