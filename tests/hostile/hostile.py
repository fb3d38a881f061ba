#!/usr/bin/env python3
"""A hostile pass over the release binary (issue 11): generated and hand-made hostile inputs,
by category, each checked for

* no crash: exit status 0, 1 or 2 (141 only where stdout is closed), no "panicked" or
  "internal error" on stderr, no death by a signal;
* no hang: at most 60 s of wall time;
* no memory over 2 GB (peak resident set, from wait4);
* no file lost or left behind: files that existed before are unchanged unless the command
  was given --force for that very path, no `.tmp` temporaries remain, a refused command
  writes nothing;
* no silent non-finite output: a CSV written with status 0 holds only finite numbers.

Usage (from the repository root, after `cargo build --release`):

    python3 tests/hostile/hostile.py [--seed N] [--scale K] [--bin target/release/bgfdi]

It prints a table of counts by category and every finding, and exits 1 if there is one.
The counts of the last recorded pass are in docs/reliability.md ("Hostile pass").
"""
import argparse
import json
import os
import random
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
LIMIT_S = 60
LIMIT_RSS_KB = 2 * 1024 * 1024


def models():
    out = []
    for d in ["models", "tests/models", "tests/models/numerics", "tests/malformed"]:
        p = os.path.join(ROOT, d)
        if os.path.isdir(p):
            out += [os.path.join(p, f) for f in sorted(os.listdir(p)) if f.endswith(".bg")]
    return out


class Pass:
    def __init__(self, binary, seed):
        self.bin = binary
        self.rng = random.Random(seed)
        self.counts = {}
        self.findings = []
        self.work = tempfile.mkdtemp(prefix="bgfdi-hostile-")

    def run(self, category, args, *, cwd=None, force_paths=(), stdin=None, close_stdout=False,
            kill_after=None, outputs=(), keep=False):
        """Run one case; check everything; count it."""
        cwd = cwd or self.work
        before = snapshot(cwd)
        t0 = time.time()
        p = subprocess.Popen([self.bin] + args, cwd=cwd, stdin=subprocess.DEVNULL if stdin is None else stdin,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                             env=dict(os.environ, NO_COLOR="1"))
        if close_stdout:
            p.stdout.close()
        killed_by_us = False
        err = b""
        out = b""
        deadline = t0 + (kill_after if kill_after is not None else LIMIT_S)
        # Read stderr/stdout without blocking forever.
        import selectors
        sel = selectors.DefaultSelector()
        if not close_stdout:
            sel.register(p.stdout, selectors.EVENT_READ)
        sel.register(p.stderr, selectors.EVENT_READ)
        while sel.get_map():
            timeout = deadline - time.time()
            if timeout <= 0:
                if kill_after is not None:
                    p.send_signal(self.rng.choice([signal.SIGTERM, signal.SIGINT]))
                    killed_by_us = True
                    deadline = time.time() + LIMIT_S
                    kill_after = None
                    continue
                p.kill()
                break
            for key, _ in sel.select(timeout=min(timeout, 1.0)):
                chunk = key.fileobj.read1(1 << 16) if hasattr(key.fileobj, "read1") else key.fileobj.read(1 << 16)
                if not chunk:
                    sel.unregister(key.fileobj)
                elif key.fileobj is p.stderr:
                    if len(err) < (4 << 20):
                        err += chunk
                else:
                    if len(out) < (1 << 20):
                        out += chunk
        _, status, ru = os.wait4(p.pid, 0)
        wall = time.time() - t0
        code = os.waitstatus_to_exitcode(status)
        text = err.decode("utf-8", "replace")
        problems = []
        if wall > LIMIT_S:
            problems.append(f"hang: {wall:.0f} s")
        if ru.ru_maxrss > LIMIT_RSS_KB:
            problems.append(f"memory: {ru.ru_maxrss / 1024:.0f} MB")
        allowed = {0, 1, 2} | ({141} if close_stdout else set())
        if killed_by_us:
            allowed |= {130, 143, 129}
        if code not in allowed:
            problems.append(f"exit status {code}")
        if "panicked" in text or "internal error" in text:
            problems.append("panic")
        after = snapshot(cwd)
        force_abs = {os.path.abspath(os.path.join(cwd, f)) for f in force_paths}
        for path, sig in before.items():
            if path not in after:
                problems.append(f"lost file {path}")
            elif after[path] != sig and path not in force_abs:
                problems.append(f"changed file {path}")
        for path in after:
            if path.endswith(".tmp") or "/." in path and ".tmp" in path:
                problems.append(f"left temporary {path}")
        if code != 0:
            for path in after:
                if path not in before and not os.path.isdir(path):
                    problems.append(f"refused but wrote {path}")
        elif code == 0:
            for o in outputs:
                po = os.path.join(cwd, o)
                if po.endswith(".csv") and os.path.isfile(po):
                    with open(po, errors="replace") as f:
                        body = f.read(50 << 20)
                    if re.search(r"(^|,)(-?inf|NaN|nan)(,|$)", body, re.M):
                        problems.append(f"non-finite cell in {o}")
        c = self.counts.setdefault(category, {"cases": 0, "ok": 0, "refused": 0, "findings": 0})
        c["cases"] += 1
        if problems:
            c["findings"] += 1
            self.findings.append((category, args, code, problems, text[-600:]))
        elif code == 0:
            c["ok"] += 1
        else:
            c["refused"] += 1
        # Keep the work folder small and clean for the next case.
        for path in ([] if keep else after):
            if path not in before and os.path.exists(path) and not os.path.isdir(path):
                os.remove(path)
        return code, out, text

    # ---- generators -------------------------------------------------------------------

    def mutate_text(self, src):
        r = self.rng
        ops = r.randint(1, 4)
        toks = ["=", "->", "{", "}", "(", ")", "[", "]", "*", "/", "^", "+-", "%", "param", "let", "signal",
                "fault", "at", "on", "De", "Df", "C", "I", "R", "Se", "Sf", "MSe", "TF", "GY", "0", "1",
                "state", "noise", "1e308", "-1e308", "nan", "inf", "0", "-0", "1e-320", "t", "y", "x",
                "step(0.1*3)", "table(0, 1; 1, 2)", "csv(\"nope.csv\")", "\r", "\r\n", "\t", "\u00e9", "\u202e",
                "#", "\"", "::", ".", ",", ";", "sat(x, 0, 1)", "sign(x)", "sqrt(-1)", "1/0", "log(0)",
                "*= 1e306", "= 0", "= -1e-6"]
        for _ in range(ops):
            k = r.random()
            if not src:
                src = r.choice(toks)
                continue
            i = r.randrange(len(src) + 1)
            if k < 0.3:
                src = src[:i] + r.choice(toks) + " " + src[i:]
            elif k < 0.5:
                j = min(len(src), i + r.randint(1, 40))
                src = src[:i] + src[j:]
            elif k < 0.65:
                lines = src.split("\n")
                a = r.randrange(len(lines))
                lines.insert(r.randrange(len(lines) + 1), lines[a])
                src = "\n".join(lines)
            elif k < 0.75:
                src = src[:i]
            elif k < 0.85:
                src = re.sub(r"\d+(\.\d+)?(e-?\d+)?", lambda m: r.choice(["0", "-1", "1e308", "nan", m.group(0)]), src, count=r.randint(1, 3))
            else:
                src = src.replace("\n", r.choice(["\r", "\r\n", "\n\n"]))
        return src

    def model_cases(self, n):
        ms = models()
        cmds = [["check"], ["check", "--format", "json"], ["check", "--derivative"], ["equations"],
                ["equations", "--format", "json"], ["dbg"], ["dbg", "--format", "json"], ["fsm"],
                ["fsm", "--format", "json"]]
        for i in range(n):
            src = open(self.rng.choice(ms), encoding="utf-8", errors="replace").read()
            src = self.mutate_text(src)
            path = os.path.join(self.work, "m.bg")
            with open(path, "w", encoding="utf-8", errors="surrogatepass") as f:
                f.write(src)
            cmd = self.rng.choice(cmds)
            self.run("model text (mutated)", cmd[:1] + ["m.bg"] + cmd[1:], force_paths=["m.bg"])
            if self.rng.random() < 0.15:
                self.run("model text, simulated", ["simulate", "m.bg", "--t-end", "0.05", "--rate", "2000", "--out", "o.csv"],
                         outputs=["o.csv"])
            os.remove(path)

    def generated_model_cases(self):
        """Targeted hostile models: name collisions, fault edits, budgets, deep and long input."""
        base = open(os.path.join(ROOT, "tests/models/rc.bg")).read()
        cases = {
            "no storage": "model s\nparam R0 = 1 [Ohm]\nSe u = 1\nR r = R0\n1 j\nu -> j\nj -> r\nDf i on j\n",
            "sensor named like a parameter": base + "\nDf R_1 on loop\n",
            "sensor named t": base + "\nDf t on loop\n",
            "state named t": base.replace("state q_C", "state t"),
            "long line": "model x\n" + "param a = " + "1+" * 40000 + "1\n",
            "error past column 65535": "model x\n" + "# " + "x" * 70000 + "\nparam a = " + " " * 70000 + "?\n",
            "10 MB line": "model x\nparam a = 1 " + "x" * 10_000_000 + "\n",
            "CR only": base.replace("\n", "\r"),
            "BOM": "\ufeff" + base,
            "empty": "",
            "NUL bytes": base[:50] + "\0\0\0" + base[50:],
            "deep parens": "model x\nparam a = " + "(" * 5000 + "1" + ")" * 5000 + "\n",
            "fault C = 0": base + "\nfault f at 0.001 { C_1 = 0 }\n",
            "fault C < 0": base + "\nfault f at 0.001 { C_1 = -1e-6 }\n",
            "fault R < 0": base + "\nfault f at 0.001 { R_1 = -1000 }\n",
            "fault R *= 1e306": base + "\nfault f at 0.001 { R_1 *= 1e306 }\n",
            "events one ulp apart": base.replace("step(0)", "step(0.1*3)") + "\nfault g at 0.3 { R_1 *= 2 }\n",
            "table at NaN time": base.replace("step(0)", "table(0, 1; 1, 2)"),
            "csv signal": base.replace("step(0)", "csv(\"missing.csv\")"),
        }
        # A chain of submodels, each instantiating the previous twice.
        chain = ["model chain", "submodel s0 {", "  1 j", "  R r = 1", "  j -> r", "  port p = j", "}"]
        for k in range(1, 21):
            chain += [f"submodel s{k} {{", "  1 j", f"  use a = s{k-1}", f"  use b = s{k-1}", "  j -> a.p, b.p",
                      "  port p = j", "}"]
        chain += ["Se u = 1", "1 top", "use x = s20", "u -> top", "top -> x.p"]
        cases["submodels doubling 20 deep"] = "\n".join(chain) + "\n"
        ff = ["model ff", "param k = 1", "Se s0 = sin(t)", "0 j0", "R r0 = k", "s0 -> j0", "j0 -> r0", "De y0 on j0"]
        for k in range(1, 21):
            ff += [f"MSe s{k} = y{k-1}*y{k-1} + y{k-1}", f"0 j{k}", f"s{k} -> j{k}", f"R r{k} = k", f"j{k} -> r{k}",
                   f"De y{k} on j{k}"]
        cases["shared DAG 20 stages"] = "\n".join(ff) + "\n"
        for name, src in cases.items():
            path = os.path.join(self.work, "g.bg")
            with open(path, "w", encoding="utf-8", errors="surrogatepass") as f:
                f.write(src)
            for cmd in (["check", "g.bg"], ["equations", "g.bg"], ["fsm", "g.bg"],
                        ["simulate", "g.bg", "--t-end", "0.5", "--rate", "1000", "--out", "o.csv"]):
                self.run("model (targeted)", cmd, force_paths=["g.bg"], outputs=["o.csv"])
            os.remove(path)

    @staticmethod
    def first_junction(src):
        m = re.search(r"^\s*[01]\s+(\w+)", src, re.M)
        return m.group(1) if m else "j"

    def record_cases(self, n):
        rec = os.path.join(self.work, "base.csv")
        code, _, err = self.run("setup", ["simulate", os.path.join(ROOT, "models/ema.bg"), "--t-end", "0.3", "--out", "base.csv"], keep=True)
        if code != 0:
            print("setup failed:", err)
            return
        lines = open(rec).read().split("\n")
        os.rename(rec, os.path.join(self.work, "keep_base.csv"))
        for i in range(n):
            ls = list(lines)
            for _ in range(self.rng.randint(1, 3)):
                k = self.rng.random()
                j = self.rng.randrange(len(ls))
                if k < 0.3:
                    cells = ls[j].split(",")
                    c = self.rng.randrange(len(cells))
                    cells[c] = self.rng.choice(["", "nan", "inf", "1e308", "-1e308", "1e-320", "x", "\"1\"", "1,2", " 1"])
                    ls[j] = ",".join(cells)
                elif k < 0.45:
                    del ls[j]
                elif k < 0.6:
                    ls.insert(j, ls[self.rng.randrange(len(ls))])
                elif k < 0.7:
                    ls = ls[: self.rng.randrange(1, len(ls))]
                elif k < 0.8:
                    ls[0] = ls[0].replace("t,", self.rng.choice(["time,", "t,t,", "\ufefft,", "T,"]), 1)
                else:
                    ls[j] = ls[j][: self.rng.randrange(len(ls[j]) + 1)]
            with open(os.path.join(self.work, "r.csv"), "w") as f:
                f.write("\n".join(ls))
            self.run("measurement file (mutated)", ["residuals", os.path.join(ROOT, "models/ema.bg"), "--measurements", "r.csv",
                                                   "--out", "res.csv"], outputs=["res.csv"], force_paths=["r.csv"])
            os.remove(os.path.join(self.work, "r.csv"))
        os.remove(os.path.join(self.work, "keep_base.csv"))

    def thresholds_cases(self, n):
        tanks = os.path.join(ROOT, "models/two_tank.bg")
        code, _, err = self.run("setup", ["calibrate", tanks, "--runs", "2", "--t-end", "1", "--rate", "2000",
                                          "--design", "default", "--out", "th.json"], keep=True)
        if code != 0:
            print("setup failed:", err)
            return
        base = json.load(open(os.path.join(self.work, "th.json")))
        os.rename(os.path.join(self.work, "th.json"), os.path.join(self.work, "keep_th.json"))
        vals = [0, -1, 1e308, -1e308, 1e-320, "x", None, [], {}, True, 2**64, "é" * 20, float("nan")]
        for i in range(n):
            v = json.loads(json.dumps(base))
            for _ in range(self.rng.randint(1, 3)):
                path = self.random_path(v)
                if path is None:
                    continue
                parent, key = path
                if self.rng.random() < 0.2 and isinstance(parent, dict):
                    del parent[key]
                else:
                    parent[key] = self.rng.choice(vals)
            text = json.dumps(v, allow_nan=True)
            if self.rng.random() < 0.1:
                text = text[: self.rng.randrange(len(text))]
            with open(os.path.join(self.work, "t.json"), "w") as f:
                f.write(text)
            self.run("thresholds file (mutated)", ["diagnose", tanks, "--t-end", "1", "--rate", "2000",
                                                  "--thresholds", "t.json"], force_paths=["t.json"])
            os.remove(os.path.join(self.work, "t.json"))
        os.remove(os.path.join(self.work, "keep_th.json"))

    def random_path(self, v):
        cur = v
        for _ in range(6):
            if isinstance(cur, dict) and cur:
                k = self.rng.choice(list(cur))
                if not isinstance(cur[k], (dict, list)) or self.rng.random() < 0.4:
                    return cur, k
                cur = cur[k]
            elif isinstance(cur, list) and cur:
                k = self.rng.randrange(len(cur))
                if not isinstance(cur[k], (dict, list)) or self.rng.random() < 0.4:
                    return cur, k
                cur = cur[k]
            else:
                return None
        return None

    def option_cases(self, n):
        tanks = os.path.join(ROOT, "models/two_tank.bg")
        nums = ["0", "-1", "nan", "inf", "-inf", "1e308", "1e-320", "18446744073709551615", "-0", "1e9", "abc", ""]
        cmds = {
            "simulate": ["--t-end", "--rate", "--noise", "--seed", "--rtol", "--atol", "--method"],
            "calibrate": ["--runs", "--t-end", "--rate", "--noise", "--margin", "--persistence", "--filter-hz",
                          "--observer-tau", "--residual-design"],
            "diagnose": ["--t-end", "--rate", "--noise", "--seed", "--margin", "--persistence", "--filter-hz",
                         "--cal-runs", "--observer-tau"],
            "campaign": ["--runs", "--t-end", "--rate", "--noise", "--cal-runs", "--fault"],
        }
        for i in range(n):
            cmd = self.rng.choice(list(cmds))
            args = [cmd, tanks]
            # Keep runs small unless an option is being attacked.
            small = {"--t-end": "0.6", "--rate": "2000", "--runs": "1", "--cal-runs": "2"}
            attacked = self.rng.sample(cmds[cmd], k=min(2, len(cmds[cmd])))
            for flag, val in small.items():
                if flag in cmds[cmd] and flag not in attacked:
                    args += [flag, val]
            for flag in attacked:
                args += [flag, self.rng.choice(nums + ["pump_wear", "r_p_1=5:1", "bdf"])]
            if cmd in ("simulate", "calibrate"):
                args += ["--out", "o.csv" if cmd == "simulate" else "o.json"]
            if cmd == "diagnose" and self.rng.random() < 0.3:
                args += ["--format", "json"]
            self.run("command-line values", args, outputs=["o.csv"])

    def file_cases(self):
        tanks = os.path.join(ROOT, "models/two_tank.bg")
        w = self.work
        os.mkfifo(os.path.join(w, "fifo.csv"))
        with open(os.path.join(w, "mine.csv"), "w") as f:
            f.write("precious\n")
        os.symlink(os.path.join(w, "mine.csv"), os.path.join(w, "link.csv"))
        os.mkdir(os.path.join(w, "adir"))
        targets = ["/dev/null", "fifo.csv", "link.csv", "adir", "mine.csv", "missing/x.csv", "/proc/x.csv", ""]
        for out in targets:
            for force in (False, True):
                for cmd in (["simulate", tanks, "--t-end", "0.1", "--out", out],
                            ["draw", tanks, "--out", out.replace(".csv", ".svg") if out.endswith(".csv") else out],
                            ["calibrate", tanks, "--runs", "1", "--t-end", "0.6", "--rate", "2000", "--design", "default", "--out", out]):
                    args = cmd + (["--force"] if force else [])
                    # --force on a regular file of ours may replace it: that is asked for.
                    fp = [out] if force and out == "mine.csv" else []
                    self.run("output targets", args, force_paths=fp)
        # The same file twice, an output over an input.
        for args in (["simulate", tanks, "--t-end", "0.1", "--out", "a.svg", "--plot", "a.svg", "--force"],
                     ["simulate", tanks, "--t-end", "0.1", "--out", "a.csv", "--plot", "./a.csv"],
                     ["calibrate", "m2.bg", "--out", "m2.bg", "--force"],
                     ["residuals", tanks, "--measurements", "mine.csv", "--out", "mine.csv", "--force"]):
            shutil.copy(tanks, os.path.join(w, "m2.bg"))
            self.run("output targets", args)
            os.remove(os.path.join(w, "m2.bg"))
        # Inputs that are not regular files.
        for inp in ["/dev/zero", "/dev/null", "fifo.csv", "adir", "/proc/self/mem"]:
            self.run("input files", ["check", inp])
        os.remove(os.path.join(w, "fifo.csv"))
        os.remove(os.path.join(w, "link.csv"))
        os.remove(os.path.join(w, "mine.csv"))
        os.rmdir(os.path.join(w, "adir"))

    def race_cases(self, n):
        tanks = os.path.join(ROOT, "models/two_tank.bg")
        for i in range(n):
            out = os.path.join(self.work, f"race{i}.svg")
            ps = [subprocess.Popen([self.bin, "draw", tanks, "--out", out], stdout=subprocess.DEVNULL,
                                   stderr=subprocess.DEVNULL) for _ in range(2)]
            codes = [p.wait() for p in ps]
            c = self.counts.setdefault("concurrent writers", {"cases": 0, "ok": 0, "refused": 0, "findings": 0})
            c["cases"] += 1
            if codes.count(0) != 1:
                c["findings"] += 1
                self.findings.append(("concurrent writers", ["draw", out], codes, ["not exactly one writer succeeded"], ""))
            else:
                c["ok"] += 1
            os.remove(out)

    def signal_cases(self, n):
        cmds = [["simulate", os.path.join(ROOT, "models/ema.bg"), "--t-end", "20", "--out", "big.csv"],
                ["calibrate", os.path.join(ROOT, "models/ema.bg"), "--out", "th.json"],
                ["demo", "--model", os.path.join(ROOT, "models/ema.bg"), "--out", "rep", "--runs", "3"]]
        for i in range(n):
            cmd = self.rng.choice(cmds)
            self.run("signals mid-run", cmd, kill_after=self.rng.uniform(0.05, 3.0))
            shutil.rmtree(os.path.join(self.work, "rep"), ignore_errors=True)

    def pipe_cases(self):
        for cmd in (["equations"], ["fsm"], ["fsm", "--format", "json"], ["dbg", "--format", "json"], ["check", "--format", "json"]):
            self.run("closed stdout", cmd[:1] + [os.path.join(ROOT, "models/ema.bg")] + cmd[1:], close_stdout=True)


def snapshot(d):
    out = {}
    for base, dirs, files in os.walk(d):
        for f in files:
            p = os.path.join(base, f)
            try:
                st = os.lstat(p)
                out[p] = (st.st_mode, st.st_size, st.st_mtime_ns)
            except OSError:
                pass
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--scale", type=float, default=1.0, help="multiply the generated case counts")
    ap.add_argument("--bin", default=os.path.join(ROOT, "target/release/bgfdi"))
    a = ap.parse_args()
    if not os.path.exists(a.bin):
        sys.exit(f"{a.bin} not found: run `cargo build --release` first")
    p = Pass(os.path.abspath(a.bin), a.seed)
    k = a.scale
    t0 = time.time()
    p.pipe_cases()
    p.file_cases()
    p.generated_model_cases()
    p.model_cases(int(1500 * k))
    p.record_cases(int(300 * k))
    p.thresholds_cases(int(300 * k))
    p.option_cases(int(300 * k))
    p.race_cases(int(30 * k))
    p.signal_cases(int(20 * k))
    p.counts.pop("setup", None)
    print(f"hostile pass, seed {a.seed}, {time.time() - t0:.0f} s")
    print("| category | cases | correct result | clear refusal | findings |")
    print("|---|---:|---:|---:|---:|")
    tot = [0, 0, 0, 0]
    for cat, c in p.counts.items():
        print(f"| {cat} | {c['cases']} | {c['ok']} | {c['refused']} | {c['findings']} |")
        for i, key in enumerate(["cases", "ok", "refused", "findings"]):
            tot[i] += c[key]
    print(f"| all | {tot[0]} | {tot[1]} | {tot[2]} | {tot[3]} |")
    for cat, args, code, problems, err in p.findings:
        print(f"\nFINDING [{cat}] {problems} status {code}\n  bgfdi {' '.join(map(str, args))[:300]}\n  {err.strip()[-400:]}")
    shutil.rmtree(p.work, ignore_errors=True)
    sys.exit(1 if p.findings else 0)


if __name__ == "__main__":
    main()
