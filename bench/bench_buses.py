"""DESIGN §15: ``apply`` of a two-bus robot file runs the buses in parallel.

    python bench/bench_buses.py [--runs N] [--joints J]

All in one process, on the timed wire (every frame takes its bit time on its own bus's
simulated wire). A bench of two buses, ``arm`` at 1 Mbit/s and ``hand`` at 500 kbit/s,
each with J joints (default 16); every run starts from the same fresh bench and applies
gains and mode to every joint, verified, then saved (``tkcli -i sim apply ROBOT --yes
--save`` through ``tkcli.cli.main.run``). Interleaved run by run, medians of N runs:

- the robot on both buses at once;
- the same robot's arm joints alone, and its hand joints alone (robot files of one bus).

The figure is the ratio of the two-bus time to the slower bus alone: about 1 when the
buses run in parallel (target under 1.3), about 1 + faster/slower if they ran one after
the other.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import statistics
import sys
import tempfile
import time
from pathlib import Path

TARGET_RATIO = 1.3
BUSES = {"arm": "1M", "hand": "500k"}


def robot_text(joints: int, buses: list[str]) -> str:
    lines = ["tkcli-robot: 1", "name: bench", "buses:"]
    lines += [f"  {b}: {{interface: sim, bitrate: {BUSES[b]}}}" for b in buses]
    lines += ["factory: {node_id: 1, bitrate: 1M}", "defaults: {mode: impedance}", "joints:"]
    for b in buses:
        for n in range(1, joints + 1):
            lines.append(f"  {b}_{n}: {{node_id: {n}, model: TK-A80, bus: {b}, "
                         f"kp: {30 + n % 7}, kd: {2.0 + (n % 5) / 10}}}")
    return "\n".join(lines) + "\n"


def fresh_state(path: Path, joints: int) -> None:
    from tkcli.device.model import load_model
    from tkcli.sim import store
    from tkcli.sim.buses import BusPlan, merge_buses
    from tkcli.sim.control import init_bench

    model = load_model()
    ids = list(range(1, joints + 1))
    parts = []
    for name, rate in BUSES.items():
        bitrate = model.baud_table[model.baud_index(rate)]
        bench = init_bench(model, ids, bitrate, None, [], [])
        # every actuator an A80 (the fleet mixes A40s, whose rated torque is lower)
        parts.append((BusPlan(name, tuple(ids), bitrate=bitrate), bench))
    bench = merge_buses(model, parts)
    for a in bench.actuators:
        a.model, a.product_code, a.device_name = "TK-A80", 0x0000A080, "TK-A80 actuator"
    bench.wire = "timed"
    store.save(path, bench)


def apply(state: Path, robot: Path, home: Path) -> float:
    import os

    from tkcli.cli.main import run

    os.environ["XDG_STATE_HOME"] = str(home)  # the backups of --save go here
    args = ["-i", "sim", "--sim-state", str(state), "apply", str(robot), "--yes", "--save"]
    out, err = io.StringIO(), io.StringIO()
    t = time.perf_counter()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = run(args)
    elapsed = time.perf_counter() - t
    if code != 0:
        raise SystemExit(f"apply exited {code}: {err.getvalue()}")
    return elapsed


def main(argv: list[str] | None = None) -> dict[str, float]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--joints", type=int, default=16)
    args = ap.parse_args(argv)
    times: dict[str, list[float]] = {"both": [], "arm": [], "hand": []}
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        files = {"both": d / "both.yaml", "arm": d / "arm.yaml", "hand": d / "hand.yaml"}
        files["both"].write_text(robot_text(args.joints, list(BUSES)))
        files["arm"].write_text(robot_text(args.joints, ["arm"]))
        files["hand"].write_text(robot_text(args.joints, ["hand"]))
        state = d / "sim-state.json"
        apply_once = True
        for _ in range(args.runs + 1):  # the first round warms up imports and caches
            for key in ("both", "arm", "hand"):
                fresh_state(state, args.joints)
                t = apply(state, files[key], d / "home")
                if not apply_once:
                    times[key].append(t)
            apply_once = False
    med = {k: statistics.median(v) for k, v in times.items()}
    slower = max(med["arm"], med["hand"])
    ratio = med["both"] / slower
    print(f"apply of a two-bus robot ({args.joints} joints per bus, timed wire; arm 1M, "
          f"hand 500k), medians of {args.runs}:")
    print(f"  arm alone   {med['arm'] * 1000:8.1f} ms")
    print(f"  hand alone  {med['hand'] * 1000:8.1f} ms")
    print(f"  both buses  {med['both'] * 1000:8.1f} ms")
    print(f"  ratio both / slower bus alone: {ratio:.2f} (target < {TARGET_RATIO}; "
          f"sequential would be {(med['arm'] + med['hand']) / slower:.2f})")
    return {"arm_s": med["arm"], "hand_s": med["hand"], "both_s": med["both"],
            "ratio": ratio}


if __name__ == "__main__":
    figures = main()
    sys.exit(0 if figures["ratio"] < TARGET_RATIO else 1)
