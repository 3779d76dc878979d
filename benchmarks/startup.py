"""What one command costs as a whole process (issue 25): fresh `python -m quadlink simulate` /
`compare` processes, and a flight in a fresh process taken apart (its imports, the cached
machine code it loads, the flight, the metrics, the output).

Every figure is taken twice in the same run: with the project's cache load (controllers/jit.py,
no numba registry refresh) and with numba's own (`jit.LEAN_LOAD = False`), the baseline the
ratio is against. Wall AND CPU seconds (user + system, from the child's rusage): other work
on a shared machine moves the wall time far more than the CPU time, so judge by the CPU.
The children write and reuse Python's bytecode cache as a user's Python does (a
PYTHONDONTWRITEBYTECODE=1 in the environment recompiles every project module each time, about
0.1 s a process here: the row says which was used).

    python -m benchmarks --only startup_rows
"""
from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import time

from .core import Row

# A fresh process: imports, the first flight (loading the cached flight loop), then the same
# flight warm; the cached units loaded, and what the metrics and the table cost, measured.
_FIRST_FLIGHT = r"""
import json, sys, time
c0, t0 = time.process_time(), time.perf_counter()
from controllers import jit
from quadlink.offline import engine
from quadlink.offline.report import table
from quadlink.offline.scenarios import load_scenario
from quadlink.offline.simulate import simulate
scn = load_scenario("disturbed_unknown_drag")
c1, t1 = time.process_time(), time.perf_counter()
jit.LEAN_LOAD = sys.argv[1] == "lean"
from numba.core import caching
loads, finishes = [], []
inner = caching.Cache.load_overload
def counted(self, sig, ctx):
    a, b = time.perf_counter(), time.process_time()
    r = inner(self, sig, ctx)
    loads.append((self._name.split()[1], r is not None, time.perf_counter() - a, time.process_time() - b))
    return r
caching.Cache.load_overload = counted
numba_finish = engine.finish
def timed_finish(*a, **k):
    s = time.perf_counter(); r = numba_finish(*a, **k); finishes.append(time.perf_counter() - s)
    return r
engine.finish = timed_finish
res = simulate("absmc-ext", scn)
c2, t2 = time.process_time(), time.perf_counter()
simulate("absmc-ext", scn)
c3, t3 = time.process_time(), time.perf_counter()
table([res.metrics])
t4 = time.perf_counter()
print(json.dumps({"imports": [t1 - t0, c1 - c0], "first": [t2 - t1, c2 - c1], "warm": [t3 - t2, c3 - c2],
                  "load": [sum(x[2] for x in loads), sum(x[3] for x in loads)],
                  "units": [x[0] for x in loads if x[1]], "metrics": finishes, "table": t4 - t3}))
"""

# the CLI, with the project's cache load on or off (argv[1]); the rest is quadlink's argv
_CLI = ("import sys\nfrom controllers import jit\njit.LEAN_LOAD = sys.argv.pop(1) == 'lean'\n"
        "from quadlink.cli.main import main\nsys.exit(main())\n")

# what `simulate` and `compare` never use: importing one would be start-up paid for nothing
NOT_IMPORTED = ("pymavlink", "pandas", "pyarrow", "matplotlib", "scipy.linalg", "dask", "distributed",
                "quadlink.companion", "benchmarks")
SIMULATE = ["simulate", "--controller", "absmc-ext", "--scenario", "disturbed_unknown_drag"]
COMPARE = ["compare", "--scenario", "all"]


def child_env() -> dict:
    env = dict(os.environ, MAVLINK20="1")
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    return env


def process_cost(cmd, env) -> tuple[float, float]:
    """(wall, CPU) seconds of one whole process; CPU is user + system from its rusage."""
    t0 = time.perf_counter()
    p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    _, status, ru = os.wait4(p.pid, 0)
    wall = time.perf_counter() - t0
    p.returncode = os.waitstatus_to_exitcode(status)  # (reaped here, not by Popen)
    if status != 0:
        raise RuntimeError(f"startup_rows: {' '.join(map(str, cmd))} failed (wait status {status})")
    return wall, ru.ru_utime + ru.ru_stime


def import_breakdown(env) -> tuple[dict, list[str]]:
    """Self import times of `python -X importtime -m quadlink simulate ...` summed by who owns
    the module (seconds; importtime's own overhead included), and the NOT_IMPORTED modules the
    command imported."""
    r = subprocess.run([sys.executable, "-X", "importtime", "-m", "quadlink", *SIMULATE], capture_output=True,
                       text=True, env=env, timeout=600, check=True)
    groups = {"numpy": 0.0, "numba, llvmlite": 0.0, "scipy, yaml (numba's)": 0.0, "the project": 0.0,
              "the rest": 0.0}
    names = []
    for line in r.stderr.splitlines():
        if not line.startswith("import time:") or "self [us]" in line:
            continue
        self_us, _cum, name = line[len("import time:"):].split("|", 2)
        name = name.strip()
        names.append(name)
        top = name.split(".")[0]
        key = ("numpy" if top == "numpy" else "numba, llvmlite" if top in ("numba", "llvmlite")
               else "scipy, yaml (numba's)" if top in ("scipy", "yaml")
               else "the project" if top in ("controllers", "sim_bridge", "quadlink") else "the rest")
        groups[key] += int(self_us) / 1e6
    bad = sorted({n for n in names for m in NOT_IMPORTED if n == m or n.startswith(m + ".")})
    return groups, bad


def _median(samples, path):
    vals = [s for s in samples]
    for key in path:
        vals = [v[key] for v in vals]
    return statistics.median(vals), (max(vals) - min(vals)) / 2


def startup_rows(quick: bool) -> list[Row]:
    reps = 2 if quick else 7
    env = child_env()
    load = os.getloadavg()[0]
    bytecode = "bytecode cached" if "PYTHONDONTWRITEBYTECODE" not in env else "no bytecode cache"
    subprocess.run([sys.executable, "-c", _FIRST_FLIGHT, "lean"], check=True, capture_output=True, env=env,
                   timeout=600)  # (writes the bytecode cache; compiles if nothing is cached)
    runs = {"lean": [], "numba": []}
    for _ in range(reps):  # interleaved: the load moves both alike
        for mode in runs:
            out = subprocess.run([sys.executable, "-c", _FIRST_FLIGHT, mode], check=True, capture_output=True,
                                 text=True, env=env, timeout=600)
            runs[mode].append(json.loads(out.stdout.strip().splitlines()[-1]))
    lean, base = runs["lean"], runs["numba"]
    warm, warm_sp = _median(lean, ("warm", 0))
    warm_cpu, _ = _median(lean, ("warm", 1))
    first, first_sp = _median(lean, ("first", 0))
    first_cpu, _ = _median(lean, ("first", 1))
    base_first, base_sp = _median(base, ("first", 0))
    base_first_cpu, _ = _median(base, ("first", 1))
    imp, imp_sp = _median(lean, ("imports", 0))
    imp_cpu, _ = _median(lean, ("imports", 1))
    load_s, load_sp = _median(lean, ("load", 0))
    base_load_s, _ = _median(base, ("load", 0))
    metrics_s = statistics.median(s["metrics"][-1] for s in lean)
    table_s = statistics.median(s["table"] for s in lean)
    units = lean[-1]["units"]
    common = {"load_avg_1min": load, "python": bytecode}
    rows = [
        Row("warm flight: absmc-ext 30 s at 1 kHz, in process (2nd of a process)", "s", warm, warm_sp,
            "", None, "<= 0.012 s", warm <= 0.012, common),
        Row("fresh process: imports (scenarios, simulate, engine)", "s", imp, imp_sp, "warm flight", warm, "",
            None, {"cpu_s": imp_cpu}),
        Row("fresh process: first flight after imports", "s", first, first_sp, "warm flight", warm, "<= 0.1 s",
            first <= 0.1, {"cpu_s": first_cpu}),
        Row("warm flight, CPU", "s", warm_cpu, 0.0, "", None, ""),
        Row("fresh process: first flight, CPU", "s", first_cpu, 0.0, "the same, numba's own cache load",
            base_first_cpu, "<= 0.1 s", first_cpu <= 0.1, {"over_warm_cpu": first_cpu / warm_cpu}),
        Row("fresh process: first flight, numba's own cache load", "s", base_first, base_sp, "warm flight",
            warm, "", None, {"cpu_s": base_first_cpu}),
        Row("first flight: cached units loaded", "units", float(len(units)), 0.0, "", None, "",
            None, {"units": units}),
        Row("first flight: loading them (index, unpickle, link)", "s", load_s, load_sp,
            "numba's own cache load", base_load_s, "", None),
        Row("first flight: the metrics (numpy, 47-field log)", "s", metrics_s, 0.0, "warm flight", warm, ""),
        Row("first flight: the table printed", "s", table_s, 0.0, "warm flight", warm, ""),
    ]
    groups, bad = import_breakdown(env)
    for name, s in groups.items():
        rows.append(Row(f"simulate's imports (-X importtime, self): {name}", "s", s, 0.0, "", None, ""))
    rows.append(Row("simulate's imports: modules it never uses", "modules", float(len(bad)), 0.0, "", None,
                    "0", not bad, {"imported": bad}))
    cli = [sys.executable, "-c", _CLI]
    for label, args, goal, n in (("quadlink simulate absmc-ext disturbed_unknown_drag", SIMULATE, 0.6, reps),
                                 ("quadlink compare --scenario all", COMPARE, 1.0, max(1, reps // 2))):
        costs = {"lean": [], "numba": []}
        for _ in range(n):
            for mode in costs:
                costs[mode].append(process_cost(cli + [mode] + args, env))
        wall, wall_sp = _median(costs["lean"], (0,))
        cpu, cpu_sp = _median(costs["lean"], (1,))
        base_cpu, _ = _median(costs["numba"], (1,))
        base_wall, _ = _median(costs["numba"], (0,))
        rows.append(Row(f"{label}, whole process", "s", wall, wall_sp, "numba's own cache load", base_wall,
                        f"<= {goal} s", wall <= goal, {"cpu_s": cpu, "load_avg_1min": os.getloadavg()[0]}))
        rows.append(Row(f"{label}, whole process, CPU (user + system)", "s", cpu, cpu_sp,
                        "numba's own cache load", base_cpu, f"<= {goal} s", cpu <= goal))
    return rows


SECTIONS = (startup_rows,)
