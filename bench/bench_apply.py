"""DESIGN §11: ``apply`` of a bus file to a 63-node bench (gains + mode; write, verify, save).

    python bench/bench_apply.py [--runs N]

All in one process on the virtual actuators. Every run starts from the same fresh bench
(factory gains, position mode), so each applies 63 x (kp, kd, tau_sat, mode) = 252
verified writes, 63 backups and 63 saves. Figures, medians of N runs:

- ``tkcli apply FILE --yes --save`` through ``tkcli.cli.main.run`` (click, sim session,
  file validation, identity, plan, apply on the SDO engine, report): target under 1.5 s.
- With 1 ms simulated latency on every actuator, the library API (``tkcli.ops.apply``:
  ``plan`` then ``run``, every node's program on the engine at once) against the same plan
  with each node's write program run alone, one node after another (the plan's pipelined
  identity and present-value reads are the same in both), interleaved run by run: target
  at least 3x faster.

bench/bench.py imports this module and calls ``main()`` (which returns the figures).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

NODES = list(range(1, 64))
TARGET_S = 1.5
TARGET_SPEEDUP = 3.0


def bus_file_text() -> str:
    """Gains and mode for 63 joints; tau_sat within the smaller model's 40 Nm."""
    lines = ["format: tkcli-bus", "version: 1", "comment: 63-joint benchmark", "nodes:"]
    for n in NODES:
        lines += [f"  {n}:", "    mode: impedance",
                  f"    impedance: {{kp: {30.0 + n % 7}, kd: {2.0 + (n % 5) / 10}, "
                  f"tau_sat: {30.0 + n % 3}}}"]
    return "\n".join(lines) + "\n"


def fresh_state(path: Path, latency_ms: float) -> None:
    from tkcli.device.model import load_model
    from tkcli.sim import store
    from tkcli.sim.control import init_bench

    bench = init_bench(load_model(), NODES, 1_000_000, None, [], [])
    bench.wire = "instant"  # the targets of 0.1 (bench_wire.py: the timed wire vs its floor)
    for a in bench.actuators:
        a.latency_ms = latency_ms
    store.save(path, bench)


def cli_apply(state: Path, bus: Path) -> float:
    """One whole ``tkcli -i sim apply`` through the CLI entry point, output discarded."""
    from tkcli.cli.main import run

    args = ["-i", "sim", "--sim-state", str(state), "apply", str(bus), "--yes", "--save"]
    out, err = io.StringIO(), io.StringIO()
    t = time.perf_counter()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = run(args)
    elapsed = time.perf_counter() - t
    if code != 0:
        raise SystemExit(f"apply exited {code}: {err.getvalue()}")
    if out.getvalue().count(": applied ") != len(NODES):
        raise SystemExit("apply did not apply every node:\n" + out.getvalue())
    return elapsed


def lib_apply(state: Path, bus: Path, parallel: bool, backups: Path) -> float:
    """Plan + run through the library API: every node at once, or one after another."""
    from tkcli.device.model import load_model
    from tkcli.link import BusConfig, Link
    from tkcli.ops import apply, write
    from tkcli.ops.job import JobContext
    from tkcli.ops.profiles import load_file
    from tkcli.sim.session import max_latency, sim_session

    model = load_model()
    t = time.perf_counter()
    source = load_file(bus, model)
    with sim_session(state, model) as bench:
        cfg = BusConfig("sim", bench.name, bench.state.bitrate, 0.3, simulated=True,
                        scan_window=0.01 + 2 * max_latency(bench))
        with Link(cfg, model) as link:
            plan = apply.plan(link, source, None, save=True)
            ctx = JobContext(backup_dir=backups)
            if parallel:
                outcomes = apply.run(link, plan, ctx).outcomes
            else:
                by_node = write.outcomes_for(plan)
                write.backups(plan, by_node, ctx)
                for nw in plan.nodes:
                    link.run({nw.node_id: write.node_program(model, nw,
                                                             by_node[nw.node_id])})
                outcomes = list(by_node.values())
    elapsed = time.perf_counter() - t
    bad = [o for o in outcomes if o.status != "applied" or not o.saved]
    if bad or len(outcomes) != len(NODES):
        raise SystemExit(f"library apply failed on {len(bad)} node(s): "
                         f"{bad[0] if bad else len(outcomes)}")
    return elapsed


def main(runs: int = 7) -> dict[str, Any]:
    tmp = Path(tempfile.mkdtemp(prefix="tkcli-bench-apply-"))
    old_env = {k: os.environ.get(k) for k in ("XDG_STATE_HOME", "XDG_CONFIG_HOME")}
    os.environ["XDG_STATE_HOME"] = str(tmp / "state")  # backups land in the temp dir
    os.environ["XDG_CONFIG_HOME"] = str(tmp / "config")
    try:
        state, bus, backups = tmp / "sim-state.json", tmp / "bus.yaml", tmp / "lib-backups"
        bus.write_text(bus_file_text(), encoding="utf-8")

        fresh_state(state, 0.0)
        cli_apply(state, bus)  # warm-up: imports, .pyc, page cache
        cli = []
        for _ in range(runs):
            fresh_state(state, 0.0)
            cli.append(cli_apply(state, bus))
        lib0 = []
        for _ in range(runs):
            fresh_state(state, 0.0)
            lib0.append(lib_apply(state, bus, True, backups))

        par, seq = [], []
        for _ in range(runs):  # interleaved, so machine noise hits both alike
            fresh_state(state, 1.0)
            par.append(lib_apply(state, bus, True, backups))
            fresh_state(state, 1.0)
            seq.append(lib_apply(state, bus, False, backups))
    finally:
        for k, v in old_env.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    m_cli, m_lib0 = statistics.median(cli), statistics.median(lib0)
    m_par, m_seq = statistics.median(par), statistics.median(seq)
    ratio = m_seq / m_par
    print(f"apply, 63 nodes (kp, kd, tau_sat, mode; write, verify, backup, save), "
          f"{runs} runs, medians:")
    print(f"  tkcli apply --yes --save (CLI, in-process)   {m_cli * 1000:7.1f} ms   "
          f"target < {TARGET_S * 1000:.0f} ms   {'OK' if m_cli < TARGET_S else 'MISSED'}")
    print(f"  library apply, every node at once, 0 ms      {m_lib0 * 1000:7.1f} ms")
    print(f"  1 ms latency: every node at once (engine)    {m_par * 1000:7.1f} ms")
    print(f"  1 ms latency: one node after another         {m_seq * 1000:7.1f} ms")
    print(f"  speed-up {ratio:.2f}x   target >= {TARGET_SPEEDUP:.0f}x   "
          f"{'OK' if ratio >= TARGET_SPEEDUP else 'MISSED'}")
    return {"runs": runs, "cli_apply_s": round(m_cli, 4), "lib_apply_s": round(m_lib0, 4),
            "latency_1ms_parallel_s": round(m_par, 4),
            "latency_1ms_sequential_s": round(m_seq, 4), "speedup": round(ratio, 2),
            "ok": m_cli < TARGET_S and ratio >= TARGET_SPEEDUP}


def run(report: Any = None) -> dict[str, Any]:
    """For a benchmark driver: the figures, also handed to ``report`` when given."""
    figures = main()
    if callable(report):
        report(figures)
    return figures


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    ap.add_argument("--runs", type=int, default=7)
    sys.exit(0 if main(ap.parse_args().runs)["ok"] else 1)
