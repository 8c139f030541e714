"""DESIGN §11 (0.2): ``scan`` and ``apply`` of 63 nodes on the timed wire, beside their floor.

    python bench/bench_wire.py [--runs N] [--rates 1M,250k]

Every run is one whole ``tkcli -i sim ... --json`` through ``tkcli.cli.main.run`` in this
process, on a fresh 63-node bench at the rate (the sim's timed wire: every frame takes its
bit time, frames arbitrate). The floor is the job's own report (``bus_time`` in its JSON
document): the wire time of every frame the job sent and every SDO answer it received,
stuff bits counted, plus its listen windows. The bus time beside it is the span from the
job's first frame to its last. Medians of N runs; ratio = median bus time / median floor;
target at most 1.5.

- scan: 127 IDs probed, 63 found, each identified (every serial answer collected) and
  read (name, firmware, mode, last fault, statusword).
- apply: a bus file of gains + mode for 63 nodes, ``--yes --save``: identity, present
  values and backups read, 4 writes + read-backs and one save per node.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

NODES = list(range(1, 64))
TARGET = 1.5


def bus_file_text() -> str:
    lines = ["format: tkcli-bus", "version: 1", "comment: 63-joint wire benchmark", "nodes:"]
    for n in NODES:
        lines += [f"  {n}:", "    mode: impedance",
                  f"    impedance: {{kp: {30.0 + n % 7}, kd: {2.0 + (n % 5) / 10}, "
                  f"tau_sat: {30.0 + n % 3}}}"]
    return "\n".join(lines) + "\n"


def fresh_state(path: Path, bitrate: int) -> None:
    from tkcli.device.model import load_model
    from tkcli.sim import store
    from tkcli.sim.control import init_bench

    bench = init_bench(load_model(), NODES, bitrate, None, [], [])
    bench.wire = "timed"
    store.save(path, bench)


def tkcli_json(args: list[str]) -> dict[str, Any]:
    from tkcli.cli.main import run

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = run(args)
    if code != 0:
        raise SystemExit(f"tkcli {' '.join(args)} exited {code}: {err.getvalue()}")
    doc = json.loads(out.getvalue())
    assert isinstance(doc, dict)
    return doc


def measure(job: str, rate: int, runs: int, tmp: Path) -> dict[str, Any]:
    state, bus = tmp / f"state-{job}-{rate}.json", tmp / "bus.yaml"
    bus.write_text(bus_file_text(), encoding="utf-8")
    base = ["-i", "sim", "--sim-state", str(state)]
    args = base + (["scan", "--json"] if job == "scan"
                   else ["apply", str(bus), "--yes", "--save", "--json"])
    times, floors, frames, cpu = [], [], [], []
    fresh_state(state, rate)
    tkcli_json(args)  # warm-up: imports, caches
    for _ in range(runs):
        fresh_state(state, rate)
        c0 = time.process_time()
        doc = tkcli_json(args)
        cpu.append(time.process_time() - c0)
        if job == "scan":
            assert len(doc["nodes"]) == 63, len(doc["nodes"])
        else:
            assert sum(1 for n in doc["nodes"] if n["status"] == "applied") == 63
        bt = doc["bus_time"]
        assert bt["bitrate"] == rate
        times.append(bt["bus_time_s"])
        floors.append(bt["floor_s"])
        frames.append(bt["frames"])
    t, f = statistics.median(times), statistics.median(floors)
    return {"job": job, "bitrate": rate, "runs": runs, "bus_time_s": round(t, 4),
            "floor_s": round(f, 4), "ratio": round(t / f, 3), "frames": frames[0],
            "cpu_s": round(statistics.median(cpu), 4),
            "target_ratio": TARGET, "ok": t / f <= TARGET}


def main(runs: int = 7, rates: tuple[int, ...] = (1_000_000, 250_000)) -> list[dict[str, Any]]:
    from tkcli.device.model import format_bitrate

    tmp = Path(tempfile.mkdtemp(prefix="tkcli-bench-wire-"))
    old = {k: os.environ.get(k) for k in ("XDG_STATE_HOME", "XDG_CONFIG_HOME")}
    os.environ["XDG_STATE_HOME"] = str(tmp / "state")  # backups land in the temp dir
    os.environ["XDG_CONFIG_HOME"] = str(tmp / "config")
    rows = []
    try:
        for rate in rates:
            for job in ("scan", "apply"):
                rows.append(measure(job, rate, runs, tmp))
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    print(f"timed wire, 63 nodes, {runs} runs each, medians (python {sys.version.split()[0]}, "
          f"{os.cpu_count()} cores)")
    print(f"{'job':<6} {'bitrate':>7} {'frames':>7} {'floor':>10} {'bus time':>10} "
          f"{'ratio':>6}  target       {'CPU':>10}")
    for r in rows:
        print(f"{r['job']:<6} {format_bitrate(r['bitrate']):>7} {r['frames']:>7} "
              f"{r['floor_s'] * 1000:>7.1f} ms {r['bus_time_s'] * 1000:>7.1f} ms "
              f"{r['ratio']:>6.2f}  <= {TARGET} {'OK    ' if r['ok'] else 'MISSED'} "
              f"{r['cpu_s'] * 1000:>7.1f} ms")
    print("CPU: this process's CPU time for the whole command (tool and simulated bench "
          "share it); where it nears the floor, a loaded machine decides the ratio")
    return rows


if __name__ == "__main__":
    from tkcli.device.model import parse_bitrate

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    ap.add_argument("--runs", type=int, default=7)
    ap.add_argument("--rates", default="1M,250k")
    ap.add_argument("--json", action="store_true", help="also print the rows as JSON")
    a = ap.parse_args()
    result = main(a.runs, tuple(parse_bitrate(r) for r in a.rates.split(",")))
    if a.json:
        print(json.dumps(result, indent=2))
    sys.exit(0 if all(r["ok"] for r in result) else 1)
