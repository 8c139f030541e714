"""DESIGN §11 (0.2): `tkcli batch` of a 60-command commissioning script against the same 60
commands as separate invocations: at least 5x faster.

    python bench/bench_batch.py [--runs N] [--timeout S]

The script is tests/data/arm-60.tk (the one the acceptance test runs both ways): a 6-DOF
arm from IDs 1-6 at 1 Mbit/s to IDs 11-16 at 500 kbit/s, gains, modes, a fault cleared,
saved, dumped, diffed, reset, restored, power-cycled. Every run starts from a fresh
bench (`tkcli sim init`). Both ways are whole processes, as a shell script runs them:

- separate: 60 processes, `python -m tkcli -i sim <line>` each (--expect-serial, the
  batch's pin, left out), one after another;
- batch: one process, `python -m tkcli -i sim batch arm-60.tk --keep-going`.

The two are interleaved run by run (so machine noise hits both alike); the figures are
medians. Both check the same per-line exit codes (4, 8, 9 where the script means them).
`--timeout` is the SDO timeout of both (default tkcli's own 0.3 s): a smaller one
shortens the probes of free IDs, the same for both.

bench/bench.py imports this module and calls ``main()`` (which returns the figures).
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

SCRIPT = Path(__file__).resolve().parent.parent / "tests" / "data" / "arm-60.tk"
TKCLI = [sys.executable, "-m", "tkcli"]
TARGET = 5.0


def commands() -> list[list[str]]:
    out = []
    for raw in SCRIPT.read_text(encoding="utf-8").splitlines():
        words = shlex.split(raw, comments=True)
        if words:
            if "--expect-serial" in words:
                i = words.index("--expect-serial")
                del words[i:i + 2]
            out.append(words)
    return out


def fresh(state: Path, env: dict[str, str]) -> None:
    subprocess.run([*TKCLI, "--sim-state", str(state), "sim", "init"], env=env,
                   check=True, stdout=subprocess.DEVNULL)


def separate(state: Path, env: dict[str, str], cwd: Path, base: list[str]) \
        -> tuple[float, list[int]]:
    codes = []
    t = time.perf_counter()
    for words in commands():
        proc = subprocess.run([*TKCLI, *base, "--sim-state", str(state), *words], env=env,
                              cwd=cwd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        codes.append(proc.returncode)
    return time.perf_counter() - t, codes


def batch(state: Path, env: dict[str, str], cwd: Path, base: list[str]) \
        -> tuple[float, list[int]]:
    t = time.perf_counter()
    proc = subprocess.run([*TKCLI, *base, "--sim-state", str(state), "batch", str(SCRIPT),
                           "--keep-going", "--json"], env=env, cwd=cwd,
                          stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    elapsed = time.perf_counter() - t
    docs = [json.loads(ln) for ln in proc.stdout.splitlines()]
    return elapsed, [d["exit_code"] for d in docs if "line" in d]


def main(runs: int = 3, timeout: float | None = None) -> dict[str, Any]:
    tmp = Path(tempfile.mkdtemp(prefix="tkcli-bench-batch-"))
    env = {k: v for k, v in os.environ.items()
           if not k.startswith(("TKCLI_", "CAN_")) and k != "NO_COLOR"}
    env.update(XDG_STATE_HOME=str(tmp / "state"), XDG_CONFIG_HOME=str(tmp / "config"))
    base = ["-i", "sim"] + (["--timeout", str(timeout)] if timeout is not None else [])
    state = tmp / "sim-state.json"
    for d in ("alone", "batch"):
        (tmp / d).mkdir()
    fresh(state, env)
    batch(state, env, tmp / "batch", base)  # warm-up: .pyc files, page cache
    alone_t, batch_t = [], []
    alone_codes: list[int] = []
    batch_codes: list[int] = []
    for _ in range(runs):
        fresh(state, env)
        t, alone_codes = separate(state, env, tmp / "alone", base)
        alone_t.append(t)
        fresh(state, env)
        t, batch_codes = batch(state, env, tmp / "batch", base)
        batch_t.append(t)
    if alone_codes != batch_codes:
        raise SystemExit(f"the exit codes differ:\n  separate {alone_codes}\n"
                         f"  batch    {batch_codes}")
    m_alone, m_batch = statistics.median(alone_t), statistics.median(batch_t)
    ratio = m_alone / m_batch
    n = len(commands())
    shown = f"--timeout {timeout:g}" if timeout is not None else "default SDO timeout"
    print(f"{n} commands of {SCRIPT.name} ({shown}), {runs} interleaved runs, medians:")
    print(f"  {n} separate invocations   {m_alone:7.2f} s   "
          f"({m_alone / n * 1000:.0f} ms per command)")
    print(f"  one tkcli batch            {m_batch:7.2f} s   "
          f"({m_batch / n * 1000:.0f} ms per command)")
    print(f"  batch {ratio:.1f}x faster   target >= {TARGET:.0f}x   "
          f"{'OK' if ratio >= TARGET else 'MISSED'}")
    print(f"  same exit code per command: {sorted(set(batch_codes))} "
          f"({sum(1 for c in batch_codes if c)} non-zero, as the script means them)")
    return {"commands": n, "runs": runs, "timeout_s": timeout,
            "separate_s": round(m_alone, 3), "batch_s": round(m_batch, 3),
            "speedup": round(ratio, 2), "ok": ratio >= TARGET}


def run(report: Any = None) -> dict[str, Any]:
    """For a benchmark driver: the figures, also handed to ``report`` when given."""
    figures = main()
    if callable(report):
        report(figures)
    return figures


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--timeout", type=float, default=None,
                    help="SDO timeout of both ways (default: tkcli's own)")
    args = ap.parse_args()
    sys.exit(0 if main(args.runs, args.timeout)["ok"] else 1)
