"""Mutation harness: how many plausible single bugs the gate and the fast tests catch.

``python tools/mutants.py [--only ID,...] [--out results/mutants.parquet]``

Each mutant of :data:`MUTANTS` replaces one piece of source text, which must occur exactly
once in its file (else the harness stops with an error before running anything). For each
mutant a fresh copy of the repository's files (``git ls-files`` with the untracked, not
ignored ones: what is being tested is the working tree) is made in a temporary directory and
mutated; in it run, with ``PYTHONPATH`` set to the copy and ``NUMBA_CACHE_DIR`` set to one
shared base directory (the package keys the cache by a hash of the compiled sources,
:func:`stppc.compiled_sources_key`, so a mutated equation compiles afresh and an unmutated
one reuses the cache):

* the gate, ``python -m pipelines.check`` (paper and scenario golden files), caught when it
  exits non-zero;
* the fast tests (:data:`FAST_TESTS`, the ``unit`` marker), the mutated module's own test
  files first (:func:`first_tests`), stopping at the first failure; caught when pytest exits
  non-zero;

each under a time limit (a timeout counts as not caught, and is said so in ``reason``). The
table (one row per mutant: id, file, description, equivalent, equivalence argument, caught by
the gate, caught by the tests, reason / first failing test, seconds) is written as parquet and
a summary printed: the kill rate of the non-equivalent mutants with and without the gate.
"""

from __future__ import annotations

import argparse
import ast
import os
import queue
import re
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

ROOT = Path(__file__).resolve().parent.parent
#: The fast tests: the suite's ``unit`` marker (equations, metrics, claims; ``make test-fast``).
FAST_TESTS = ("-m", "unit")
CACHE_DIR = Path(tempfile.gettempdir()) / "mutants_cache"
GATE_TIMEOUT_S = 600
TESTS_TIMEOUT_S = 900


@dataclass(frozen=True)
class Mutant:
    id: str
    file: str
    old: str
    new: str
    description: str
    equivalent: str = ""  # the argument why no test can tell it apart; "" if not equivalent


C, O, A, B = "stppc/model/controller.py", "stppc/model/observer.py", "stppc/model/auxiliary.py", "stppc/designs/baseline.py"
P, L, M, CL = "stppc/model/performance.py", "stppc/model/leader.py", "stppc/analysis/metrics.py", "stppc/analysis/claims.py"

MUTANTS = (
    # ---- controller (eqs. 2, 21, 22, 40, 41, 56, 57, 71, 72)
    Mutant("C01", C, "    if v > u_max:\n", "    if v >= u_max:\n",
           "saturation: > u_max becomes >= u_max",
           "at v == u_max both branches return u_max (the value is the same)"),
    Mutant("C02", C, "return x_j - w_f + l_j - u_j", "return x_j - w_f - l_j + u_j",
           "eq. (21): signs of L_j and U_j swapped"),
    Mutant("C03", C, "return (alpha_prev - w_f) / (tau * beta)",
           "return (alpha_prev - w_f) / tau", "eq. (22): beta dropped from the filter"),
    Mutant("C04", C, "th = q1 * theta1 / (2.0 * r1 * r1 * pd)",
           "th = q1 * theta1 / (2.0 * r1 * pd)", "eq. (40), divided: r_1^2 becomes r_1"),
    Mutant("C05", C, "th = pd * q1 * theta1 / (2.0 * r1 * r1)",
           "th = q1 * theta1 / (2.0 * r1 * r1)",
           "eq. (40), multiplied reading (R9): psi Delta factor dropped"),
    Mutant("C06", C, "(psi_u / pd) * (f_dot - b_u1 * u1)", "(psi_u / pd) * (f_dot + b_u1 * u1)",
           "eq. (40): sign of b_{1,u} U_1"),
    Mutant("C07", C, "(psi_t / pd) * t_dot - 1.5 * q1)", "(psi_t / pd) * t_dot - 0.5 * q1)",
           "eq. (40): -(3/2) Q_1 becomes -(1/2) Q_1"),
    Mutant("C08", C, "- d_hat - c * q - 1.5 * q", "- d_hat - c * q - 0.5 * q",
           "eq. (56) (n >= 3 only): -(3/2) Q_j becomes -(1/2) Q_j"),
    Mutant("C09", C, "return -q * theta / (2.0 * r * r) - d_hat - c * q - 1.5 * q",
           "return -q * theta / (2.0 * r * r) + d_hat - c * q - 1.5 * q",
           "eq. (56) (n >= 3 only): sign of D_hat_j"),
    Mutant("C10", C, "- d_hat - c * q - 0.5 * q", "- d_hat - c * q - 1.5 * q",
           "eq. (71): -(1/2) Q_n becomes -(3/2) Q_n"),
    Mutant("C11", C, "return gamma * q * q / (2.0 * r * r) - sigma * theta",
           "return gamma * q * q / (2.0 * r * r) + sigma * theta",
           "eqs. (41)/(57)/(72): sign of the sigma-modification"),
    Mutant("C12", C, "return gamma * (q * q / (2.0 * r * r) - sigma * theta)",
           "return gamma * (q * q / (r * r) - sigma * theta)",
           "adaptive law, sigma_inside reading (R10): factor 1/2 dropped"),
    # ---- observer (eqs. 18-20)
    Mutant("O01", O, "return k_d * z - f", "return k_d * z + f", "eq. (18): sign of f"),
    Mutant("O02", O, "return k_d * (drive + d_hat - w_dot + l_dot - u_dot)",
           "return k_d * (drive + d_hat - w_dot - l_dot + u_dot)",
           "eqs. (19)-(20): signs of L' and U'"),
    # ---- auxiliary system (eq. 9)
    Mutant("X01", A, "return (1.5 + 0.5 * sg) * ae, (1.5 - 0.5 * sg) * ae",
           "return (1.5 - 0.5 * sg) * ae, (1.5 + 0.5 * sg) * ae",
           "eq. (9): L_{n+1} and U_{n+1} swapped"),
    Mutant("X02", A, "return -b_j * state_j + state_next", "return -b_j * state_j - state_next",
           "eq. (9): sign of the next link"),
    Mutant("X03", A, "sg = 1.0 if e > 0.0 else (-1.0 if e < 0.0 else 0.0)",
           "sg = 1.0 if e >= 0.0 else -1.0", "eq. (9): sign(0) = 1 instead of 0",
           "sign(e) only multiplies |e|, which is 0 when e == 0"),
    # ---- baseline stand-in
    Mutant("B01", B, "-(f_0 - f_inf) * kappa * g ** (kappa - 1.0) / t_p",
           "-(f_0 - f_inf) * kappa * g ** (kappa - 1.0)",
           "prescribed-time bound: derivative misses the 1/T_p of the chain rule"),
    Mutant("B02", B, "return (f_0 - f_inf) * g**kappa + f_inf",
           "return (f_0 - f_inf) * g**(kappa + 1.0) + f_inf",
           "prescribed-time bound: exponent kappa + 1 (derivative no longer matches)"),
    Mutant("B03", B, "return math.copysign(abs(x) ** a, x)", "return abs(x) ** a",
           "sig^a(x) loses the sign of x"),
    Mutant("B04", B, "(sig(q, 1.0 - g) + sig(q, 1.0 + g))", "(sig(q, 1.0 - g) + sig(q, 1.0 - g))",
           "predefined-time term: exponent 1 + g becomes 1 - g"),
    Mutant("B05", B, "return rho * u + u_bar", "return rho * u - u_bar",
           "actuator fault: sign of the bias u_bar (0 in every simulated scenario)"),
    # ---- leader
    Mutant("L01", L, "math.sin(omega * t + phase + 0.5 * math.pi * k)",
           "math.cos(omega * t + phase + 0.5 * math.pi * k)", "leader: sin becomes cos"),
    Mutant("L02", L, "    if k == 0:\n        val += offset", "    if k <= 1:\n        val += offset",
           "leader: offset added to the first derivative too (offset 0 in the paper)"),
    # ---- performance functions and barrier (eqs. 4-8, 27)
    Mutant("P01", P, "(math.pi / (2.0 * t_a)) * math.sin(2.0 * a)",
           "(math.pi / t_a) * math.sin(2.0 * a)", "eq. (4): T' doubled"),
    Mutant("P02", P, "-a_f * (f_0 - f_inf) * e", "-(f_0 - f_inf) * e",
           "eq. (5), exponential reading (R3): derivative misses a_F"),
    Mutant("P03", P, "dg = -(f_0 - f_inf) / t_b", "dg = -f_0 / t_b",
           "eq. (5), normalized reading (R3): derivative misses -F_inf"),
    Mutant("P04", P, "de = -e * t_b / (rem * rem)", "de = -e / (rem * rem)",
           "eq. (5), paper form: derivative of the exponential misses T_b"),
    Mutant("P05", P, "return p_l * p_u * zeta / ((p_l + eta) * (p_u - eta))",
           "return p_l * p_u * zeta / ((p_l - eta) * (p_u + eta))",
           "eq. (7): barrier denominators swapped"),
    Mutant("P06", P, "psi_l = p_u * z2 * shift / (a * a * b)",
           "psi_l = p_u * z2 * shift / (a * b * b)", "partial psi_l: a^2 b becomes a b^2"),
    Mutant("P07", P, "(p_l - p_u + 2.0 * zeta * shift)", "(p_u - p_l + 2.0 * zeta * shift)",
           "partial psi_T: sign of P_l - P_u"),
    # ---- metrics
    Mutant("K01", M, '_max(az[after_b]), yu)', '_max(az[after_a]), yu)',
           "max |zeta| after T_b measured after T_a"),
    Mutant("K02", M, "return float(t[0]) if bad.size == 0 else float(t[bad[-1] + 1])",
           "return float(t[0]) if bad.size == 0 else float(t[bad[-1]])",
           "first_time_staying: last bad sample instead of the next one"),
    Mutant("K03", M, "half = t <= 0.5 * (t[0] + t[-1])", "half = t <= 0.25 * (t[0] + t[-1])",
           "growth ratio: first quarter against the rest"),
    Mutant("K04", M, "np.trapezoid(u[:, i] ** 2, t)", "np.trapezoid(np.abs(u[:, i]), t)",
           "control energy: integral of |u| instead of u^2"),
    Mutant("K05", M, "np.count_nonzero(sat[:, i]) * dt_s", "(np.count_nonzero(sat[:, i]) - 1) * dt_s",
           "sat_time: one sample short"),
    Mutant("K06", M, "win = (t >= t[s0]) & (t <= t[s1] + EPISODE_TAIL_S)",
           "win = (t >= t[s0]) & (t <= t[s1])", "episode window loses its 1 s tail"),
    # ---- claims
    Mutant("Q01", CL, "np.all(enter <= t_a)", "np.all(enter < t_a)",
           "claim 1: entry at T_a no longer counts"),
    Mutant("Q02", CL, "np.all(peak <= f_inf)", "np.all(peak < f_inf)",
           "claim 2: max |zeta| == F_inf no longer passes"),
    Mutant("Q03", CL, "dist <= th.time_tolerance_s,", "dist < th.time_tolerance_s,",
           "claim 3: distance equal to the tolerance fails"),
    Mutant("Q04", CL, "s <= t_s <= e + slack", "s <= t_s <= e",
           "claim 4: the event-samples slack dropped"),
    Mutant("Q05", CL, "np.all(v <= th.max_observer_nrmse)", "np.all(v < th.max_observer_nrmse)",
           "claim 5: NRMSE equal to the threshold fails"),
    Mutant("Q06", CL, "ok = bool(np.all(np.isfinite(g)) and np.all(g <= th.max_growth))",
           "ok = bool(np.all(g <= th.max_growth))", "claim 6: finiteness test dropped",
           "inf <= max_growth and NaN <= max_growth are both False: the comparison alone "
           "already rejects non-finite ratios"),
    Mutant("Q07", CL, "ok = bool(status_ok and np.all(bad == 0) and np.all(g <= th.max_growth))",
           "ok = bool(status_ok and np.all(g <= th.max_growth))",
           "claim 7: non-finite sample count ignored"),
    Mutant("Q08", CL, "for run, ids, label in readings]\n            conditional = sorted({i for "
           "ids, _, alt in alternatives if not alt.passed",
           "for run, ids, label in readings]\n            conditional = sorted({i for "
           "ids, _, alt in alternatives if alt.passed",
           "ledger: conditional on the readings that pass instead of those that fail"),
)


def design_mutants(root=ROOT) -> tuple:
    """The designs' mutants: ``DESIGN_MUTANTS`` of tests/test_designs.py, where a design's
    tests live (read as a literal, without importing the test module), as :class:`Mutant`."""
    tree = ast.parse((root / "tests" / "test_designs.py").read_text())
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(
                isinstance(t, ast.Name) and t.id == "DESIGN_MUTANTS" for t in node.targets):
            return tuple(Mutant(*m) for m in ast.literal_eval(node.value))
    return ()


MUTANTS = MUTANTS + design_mutants()


def check_mutants(mutants, root=ROOT) -> None:
    """Stop with an error unless every mutant's text occurs exactly once in its file and the
    ids are unique."""
    ids = [m.id for m in mutants]
    if len(set(ids)) != len(ids):
        sys.exit("error: duplicate mutant ids")
    bad = []
    for m in mutants:
        n = (root / m.file).read_text().count(m.old)
        if n != 1 or m.old == m.new:
            bad.append(f"{m.id} ({m.file}): the text occurs {n} times")
    if bad:
        sys.exit("error: mutants that do not apply exactly once:\n  " + "\n  ".join(bad))


def repo_files(root=ROOT) -> list[str]:
    out = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard"],
                         cwd=root, capture_output=True, text=True, check=True).stdout
    return [f for f in out.splitlines() if (root / f).is_file()]


def make_copy(files, dest: Path, root=ROOT) -> None:
    for f in files:
        target = dest / f
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(root / f, target)


def _run(cmd, cwd: Path, timeout: float) -> tuple[int | None, str]:
    env = {**os.environ, "PYTHONPATH": str(cwd), "NUMBA_CACHE_DIR": str(CACHE_DIR),
           "STPPC_PRECOMPILE": "0",  # the unit tests compile what they use, no more
           "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    try:
        p = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True,
                           timeout=timeout, check=False)
    except subprocess.TimeoutExpired:
        return None, ""
    return p.returncode, p.stdout + p.stderr


def _gate_reason(rc, out: str) -> str:
    if rc is None:
        return f"gate: timeout {GATE_TIMEOUT_S} s"
    if rc == 0:
        return ""
    drift = [ln for ln in out.splitlines() if "DRIFT in" in ln]
    if drift:
        return "gate: " + "; ".join(d.replace("check: ", "") for d in drift)
    last = [ln for ln in out.splitlines() if ln.strip()][-1:] or ["?"]
    return f"gate: exit {rc}: {last[0][:160]}"


def _tests_reason(rc, out: str) -> str:
    if rc is None:
        return f"tests: timeout {TESTS_TIMEOUT_S} s"
    if rc == 0:
        return ""
    m = re.search(r"^(FAILED|ERROR) (\S+)", out, re.MULTILINE)
    return f"tests: {m[1]} {m[2]}" if m else f"tests: exit {rc}"


def first_tests(file: str, root=ROOT) -> list[str]:
    """The test files of the mutated module ``file`` (named after it, python-control's
    way: ``stppc/model/controller.py`` -> ``tests/test_controller.py``; a design module ->
    ``tests/test_designs.py``; ``stppc/engine/kernel.py`` -> ``tests/test_engine_kernel.py``),
    which run before the rest of the fast tests: most mutants fail there in seconds, and
    ``-x`` then skips the kernel variants the rest would compile."""
    path = Path(file)
    stem, package = path.stem, path.parent.name
    names = [f"test_{stem}.py", f"test_{package}_{stem}.py", f"test_{package}.py"]
    found = [f"tests/{n}" for n in names if (root / "tests" / n).is_file()]
    found += sorted(f"tests/{p.name}" for p in (root / "tests").glob(f"test_{stem}_*.py")
                    if f"tests/{p.name}" not in found)
    return found


def tests_in_order(file: str, root=ROOT) -> list[str]:
    """Every test file, those of :func:`first_tests` first, then the others by name: named
    one by one, as pytest keeps the order of the files it is given (not of a file given
    beside its directory, which it collects in the directory's order)."""
    first = first_tests(file, root)
    rest = sorted(f"tests/{p.name}" for p in (root / "tests").glob("test_*.py"))
    return first + [f for f in rest if f not in first]


def run_mutant(m: Mutant, files, work: Path, python=sys.executable, source=ROOT) -> dict:
    # one path for every mutant: numba's cache locator keys by the source path, so only the
    # compiled-sources key (not the copy's location) decides whether a mutant recompiles
    dest = work / "repo"
    if dest.exists():
        shutil.rmtree(dest)
    make_copy(files, dest, source)
    f = dest / m.file
    f.write_text(f.read_text().replace(m.old, m.new, 1))
    t0 = time.monotonic()
    g_rc, g_out = _run([python, "-m", "pipelines.check"], dest, GATE_TIMEOUT_S)
    t_rc, t_out = _run([python, "-m", "pytest", "-q", "-x", "-p", "no:cacheprovider",
                        *FAST_TESTS, *tests_in_order(m.file, dest)], dest, TESTS_TIMEOUT_S)
    shutil.rmtree(dest, ignore_errors=True)
    reasons = [r for r in (_gate_reason(g_rc, g_out), _tests_reason(t_rc, t_out)) if r]
    return {"mutant_id": m.id, "file": m.file, "description": m.description,
            "equivalent": bool(m.equivalent), "equivalence_argument": m.equivalent,
            "caught_by_gate": bool(g_rc not in (0, None)),
            "caught_by_tests": bool(t_rc not in (0, None)),
            "reason": "; ".join(reasons) or "not caught",
            "seconds": round(time.monotonic() - t0, 1)}


def summary(table: pd.DataFrame) -> str:
    live = table[~table["equivalent"]]
    n = len(live)
    if n == 0:
        return "no non-equivalent mutant run"
    both = int((live["caught_by_gate"] | live["caught_by_tests"]).sum())
    tests = int(live["caught_by_tests"].sum())
    gate = int(live["caught_by_gate"].sum())
    lines = [f"{len(table)} mutants run, {len(table) - n} equivalent, {n} non-equivalent",
             f"kill rate (gate + fast tests): {both}/{n} = {both / n:.0%}",
             f"kill rate without the gate (fast tests only): {tests}/{n} = {tests / n:.0%}",
             f"kill rate of the gate alone: {gate}/{n} = {gate / n:.0%}"]
    alive = live[~(live["caught_by_gate"] | live["caught_by_tests"])]
    if len(alive):
        lines.append("surviving: " + ", ".join(f"{r.mutant_id} ({r.description})"
                                               for r in alive.itertuples()))
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", help="comma-separated mutant ids")
    ap.add_argument("--out", default="results/mutants.parquet")
    ap.add_argument("--list", action="store_true", help="list the mutants and exit")
    ap.add_argument("--jobs", type=int, default=min(2, os.cpu_count() or 1),
                    help="mutants run at once (each in its own copy; numba compiles on one core)")
    a = ap.parse_args(argv)
    check_mutants(MUTANTS)
    chosen = list(MUTANTS)
    if a.only:
        want = [s.strip() for s in a.only.split(",") if s.strip()]
        unknown = set(want) - {m.id for m in MUTANTS}
        if unknown:
            sys.exit(f"error: unknown mutant ids {sorted(unknown)}")
        by_id = {m.id: m for m in MUTANTS}
        chosen = [by_id[i] for i in want]
    if a.list:
        for m in chosen:
            print(f"{m.id}  {m.file:22s} {m.description}" + ("  [equivalent]" if m.equivalent
                                                             else ""))
        return 0
    files = repo_files()
    CACHE_DIR.mkdir(parents=True, exist_ok=True)
    rows = []
    out = Path(a.out)
    out = out if out.is_absolute() else ROOT / out
    out.parent.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.gettempdir()) / "stppc_mutants_work"
    work.mkdir(parents=True, exist_ok=True)
    # one snapshot of the tree for the whole run: edits made meanwhile do not leak in
    snapshot = work / "snapshot"
    make_copy(files, snapshot)
    # one copy directory per worker, reused for each of its mutants (numba's cache is filed by
    # source path, so a worker's unmutated kernels compile once)
    slots: queue.Queue = queue.Queue()
    for k in range(max(1, a.jobs)):
        slots.put(work / f"w{k}")
    lock = threading.Lock()
    order = {m.id: k for k, m in enumerate(MUTANTS)}

    def one(m: Mutant) -> None:
        slot = slots.get()
        try:
            slot.mkdir(parents=True, exist_ok=True)
            row = run_mutant(m, files, slot, source=snapshot)
        finally:
            slots.put(slot)
        with lock:
            rows.append(row)
            print(f"{row['mutant_id']}: gate {'caught' if row['caught_by_gate'] else '-'}, "
                  f"tests {'caught' if row['caught_by_tests'] else '-'} ({row['seconds']} s) "
                  f"{row['reason']}", flush=True)
            # written after every mutant, so an interrupted run keeps what it measured
            pd.DataFrame(sorted(rows, key=lambda r: order[r["mutant_id"]])).to_parquet(
                out, index=False)

    try:
        with ThreadPoolExecutor(max_workers=max(1, a.jobs)) as pool:
            for f in [pool.submit(one, m) for m in chosen]:
                f.result()
    finally:
        shutil.rmtree(work, ignore_errors=True)
    table = pd.DataFrame(sorted(rows, key=lambda r: order[r["mutant_id"]]))
    print(summary(table))
    print(f"-> {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
