"""DESIGN §12, §15: ``commission`` of a two-bus robot runs the buses side by side.

    python bench/bench_commission_buses.py [--runs N] [--joints J]

All in one process, on the timed wire (every frame takes its bit time on its own bus's
simulated wire). Every run starts from a fresh bench with a factory batch of J
unconfigured actuators (LSS) on each of two buses, ``arm`` and ``hand``, and commissions
the whole robot (LSS assignment, the bitrate change to 500k on the arm and 250k on the
hand, configure and save, reset and verify, health, record) through
``tkcli.cli.main.run``. Interleaved run by run, medians of N runs:

- the robot on both buses at once (``sim init --bus arm:factory=J --bus hand:factory=J``);
- the arm alone and the hand alone (a bench of that bus only, the robot file's joints of
  that bus, ``--bus NAME``).

The figure is the ratio of the two-bus time to the slower bus alone: about 1 when the
buses run in parallel (target under 1.3), about 1 + faster/slower if they ran one after
the other.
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

TARGET_RATIO = 1.3
RATES = {"arm": "500k", "hand": "250k"}


def cli(args: list[str]) -> tuple[int, str, str]:
    from tkcli.cli.main import run

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = run(args)
    return code, out.getvalue(), err.getvalue()


def fresh(state: Path, buses: list[str], joints: int) -> dict[str, list[tuple[int, str]]]:
    """A bench of factory batches on ``buses``; per bus its actuators (serial, model)."""
    specs = [a for b in buses for a in ("--bus", f"{b}:factory={joints}")]
    code, _, err = cli(["--sim-state", str(state), "sim", "init", *specs, "--lss"])
    if code != 0:
        raise SystemExit(f"sim init exited {code}: {err}")
    code, out, err = cli(["--sim-state", str(state), "sim", "status", "--json"])
    if code != 0:
        raise SystemExit(f"sim status exited {code}: {err}")
    found: dict[str, list[tuple[int, str]]] = {b: [] for b in buses}
    for a in json.loads(out)["actuators"]:
        found[a["bus"]].append((a["serial"], a["model"]))
    return found


def robot_text(found: dict[str, list[tuple[int, str]]]) -> str:
    lines = ["tkcli-robot: 1", "name: bench", "buses:"]
    lines += [f"  {b}: {{interface: sim, bitrate: {RATES[b]}}}" for b in found]
    lines += ["factory: {node_id: unconfigured, bitrate: 1M}",
              "defaults: {mode: impedance, heartbeat: 100}", "joints:"]
    for b, actuators in found.items():
        for n, (serial, model) in enumerate(sorted(actuators), 1):
            lines.append(f"  {b}_{n}: {{node_id: {n}, model: {model}, bus: {b}, "
                         f"serial: {serial}, kp: {30 + n % 7}, kd: {2.0 + (n % 5) / 10}}}")
    return "\n".join(lines) + "\n"


def commission(state: Path, robot: Path, home: Path, bus: str | None) -> float:
    os.environ["XDG_STATE_HOME"] = str(home)  # the backups go here
    args = ["-i", "sim", "--sim-state", str(state), *(["--bus", bus] if bus else []),
            "commission", str(robot), "--yes", "--records", str(home / "records")]
    t = time.perf_counter()
    code, _, err = cli(args)
    elapsed = time.perf_counter() - t
    if code != 0:
        raise SystemExit(f"commission exited {code}: {err}")
    return elapsed


def main(argv: list[str] | None = None) -> dict[str, float]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--joints", type=int, default=6)
    args = ap.parse_args(argv)
    times: dict[str, list[float]] = {"both": [], "arm": [], "hand": []}
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        state = d / "sim-state.json"
        for i in range(args.runs + 1):  # the first round warms up imports and caches
            for key in ("both", "arm", "hand"):
                buses = list(RATES) if key == "both" else [key]
                robot = d / f"{key}.yaml"
                robot.write_text(robot_text(fresh(state, buses, args.joints)))
                t = commission(state, robot, d / "home", None if key == "both" else key)
                if i:
                    times[key].append(t)
    med = {k: statistics.median(v) for k, v in times.items()}
    slower = max(med["arm"], med["hand"])
    ratio = med["both"] / slower
    print(f"commission of a two-bus robot from factory batches ({args.joints} unconfigured "
          f"actuators per bus, LSS, timed wire; arm -> 500k, hand -> 250k), medians of "
          f"{args.runs}:")
    print(f"  arm alone   {med['arm']:7.2f} s")
    print(f"  hand alone  {med['hand']:7.2f} s")
    print(f"  both buses  {med['both']:7.2f} s")
    print(f"  ratio both / slower bus alone: {ratio:.2f} (target < {TARGET_RATIO}; "
          f"sequential would be {(med['arm'] + med['hand']) / slower:.2f})")
    return {"arm_s": med["arm"], "hand_s": med["hand"], "both_s": med["both"],
            "ratio": ratio}


if __name__ == "__main__":
    figures = main()
    sys.exit(0 if figures["ratio"] < TARGET_RATIO else 1)
