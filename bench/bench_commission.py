"""DESIGN §11 (0.2): commissioning on the virtual actuators.

    python bench/bench_commission.py [--runs N] [--lss-runs N] [--no-stock]

Whole processes (`python -m tkcli ...`), each from the same fresh state file, medians:

- ``commission`` of a 63-actuator factory batch with LSS (``sim init --factory 63 --lss``,
  a robot file of 63 joints, factory ``unconfigured`` at 1M, robot at 500k): all seven
  stages, record included. Target: under 30 s wall.
- One ``commission --next`` step (one joint, no LSS) at 1M: ``sim init --factory 6
  --unplugged`` and ``sim plug --next`` before the timing, then the step (stages 1, 2 and
  the record) for a robot at 1M; target: under 1 s wall. The same step for a robot at
  500k is shown as well (stage 1 then also probes the empty 500k bus: nothing answers
  there, so that probe waits the SDO timeout before it may say so).
- ``lss scan`` of the default bench (no LSS): it must say so (exit 4) in well under a
  second.

Baselines from the same run: the import floor (``python -c "import canopen, click,
rich.console, yaml"``, interleaved with every run), and for LSS the stock python-canopen
master: ``network.lss.fast_scan()`` of one unconfigured node of the same sim (its fixed
0.5 s timeout per one-bit and 10 ms sleeps per frame), beside tkcli's cost per node.
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

FLOOR = [sys.executable, "-c", "import canopen, click, rich.console, yaml"]
TKCLI = [sys.executable, "-m", "tkcli"]
LSS_TARGET_S = 30.0
NEXT_TARGET_S = 1.0
MODELS = ["TK-A80", "TK-A80", "TK-A80", "TK-A40", "TK-A40", "TK-A40"]  # the sim's fleet


def robot(path: Path, joints: int, rate: str, factory: str) -> Path:
    lines = ["tkcli-robot: 1", f"name: bench-{joints}", f"bus: {{bitrate: {rate}}}",
             f"factory: {{node_id: {factory}, bitrate: 1M}}",
             "defaults: {profile: default, mode: impedance, heartbeat: 100}", "joints:"]
    lines += [f"  j{i:02d}: {{node_id: {i}, model: {MODELS[(i - 1) % 6]}}}"
              for i in range(1, joints + 1)]
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def timed(cmd: list[str], env: dict[str, str], cwd: Path, exit_code: int = 0) -> float:
    t = time.perf_counter()
    proc = subprocess.run(cmd, env=env, cwd=cwd, stdout=subprocess.DEVNULL,
                          stderr=subprocess.PIPE, text=True)
    elapsed = time.perf_counter() - t
    if proc.returncode != exit_code:
        raise SystemExit(f"{' '.join(cmd)} exited {proc.returncode}: {proc.stderr}")
    return elapsed


def tkcli(env: dict[str, str], cwd: Path, *args: str) -> None:
    subprocess.run([*TKCLI, *args], env=env, cwd=cwd, check=True,
                   stdout=subprocess.DEVNULL)


def series(name: str, setup: list[list[str]], cmd: list[str], env: dict[str, str],
           cwd: Path, runs: int, target: float, exit_code: int = 0) -> dict[str, object]:
    """Median wall time of ``cmd`` after ``setup`` (not timed), beside the import floor."""
    state = Path(env["XDG_STATE_HOME"]) / "tkcli" / "sim-state.json"
    for step in setup:
        tkcli(env, cwd, *step)
    saved = state.with_suffix(".bench")
    shutil.copyfile(state, saved)
    floors, times = [], []
    for _ in range(runs):
        shutil.copyfile(saved, state)
        shutil.rmtree(cwd / "records", ignore_errors=True)
        floors.append(timed(FLOOR, env, cwd))
        times.append(timed([*TKCLI, *cmd], env, cwd, exit_code))
    t, f = statistics.median(times), statistics.median(floors)
    ok = t < target
    print(f"{name:<46} {t:7.3f} s   floor {f:6.3f} s   ratio {t / f:5.2f}   "
          f"target < {target:g} s   {'OK' if ok else 'MISSED'}")
    return {"what": name, "median_s": round(t, 4), "floor_median_s": round(f, 4),
            "ratio": round(t / f, 3), "target_s": target, "ok": ok, "runs": runs}


def stock_fast_scan(state: Path) -> float:
    """python-canopen 2.4.1's LssMaster.fast_scan() of one node of the same sim."""
    import can
    import canopen

    from tkcli.device.model import load_model, sim_channel
    from tkcli.sim.session import sim_session

    canopen.Network.NOTIFIER_CYCLE = 0.1
    with sim_session(state, load_model(), name="bench-stock") as bench:
        net = canopen.Network(can.Bus(interface="virtual",
                                      channel=sim_channel(bench.name, 1_000_000)))
        net.connect()
        try:
            t = time.perf_counter()
            found, ident = net.lss.fast_scan()
            elapsed = time.perf_counter() - t
            net.lss.send_switch_state_global(net.lss.WAITING_STATE)
        finally:
            net.disconnect()
    if not found:
        raise SystemExit("python-canopen's fast_scan found no node")
    print(f"{'stock python-canopen fast_scan, 1 node':<46} {elapsed:7.3f} s   "
          f"(identity {[hex(x) for x in ident]})")
    return elapsed


def main() -> dict[str, object]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=9, help="runs of the --next step")
    ap.add_argument("--lss-runs", type=int, default=3, help="runs of the 63-node LSS batch")
    ap.add_argument("--no-stock", action="store_true",
                    help="skip python-canopen's fast_scan (it takes ~10 s)")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="tkcli-bench-commission-"))
    env = {k: v for k, v in os.environ.items() if not k.startswith(("TKCLI_", "CAN_"))}
    env.update(XDG_STATE_HOME=str(tmp / "state"), XDG_CONFIG_HOME=str(tmp / "config"),
               NO_COLOR="1")
    print(f"python {sys.version.split()[0]}, {os.cpu_count()} cores; medians, whole "
          "processes")
    big = robot(tmp / "big.yaml", 63, "500k", "unconfigured")
    one = robot(tmp / "six.yaml", 6, "1M", "1")
    one_500k = robot(tmp / "six-500k.yaml", 6, "500k", "1")
    plug = [["sim", "init", "--factory", "6", "--unplugged"], ["sim", "plug", "--next"]]
    rows = [
        series("commission --next, one joint, at 1M", plug,
               ["-i", "sim", "commission", str(one), "--next", "--yes"], env, tmp,
               args.runs, NEXT_TARGET_S),
        series("commission --next, one joint, robot at 500k", plug,
               ["-i", "sim", "commission", str(one_500k), "--next", "--yes"], env, tmp,
               args.runs, NEXT_TARGET_S * 2),
        series("commission, 63 actuators by LSS, 7 stages", [["sim", "init", "--factory",
                                                              "63", "--lss"]],
               ["-i", "sim", "commission", str(big), "--yes"], env, tmp, args.lss_runs,
               LSS_TARGET_S),
    ]
    rows.append(series("lss scan of a bench without LSS (exit 4)", [["sim", "init"]],
                       ["-i", "sim", "lss", "scan"], env, tmp, args.runs, 1.0, exit_code=4))
    figures: dict[str, object] = {"rows": rows}
    if not args.no_stock:
        tkcli(env, tmp, "sim", "init", "--factory", "1", "--lss")
        stock = stock_fast_scan(Path(env["XDG_STATE_HOME"]) / "tkcli" / "sim-state.json")
        per_node = float(rows[2]["median_s"]) / 63  # type: ignore[arg-type]
        print(f"{'tkcli, whole commission per actuator (63)':<46} {per_node:7.3f} s   "
              f"{stock / per_node:5.1f}x less than the stock fast_scan of one node alone")
        figures.update(stock_fast_scan_s=round(stock, 3), tkcli_per_node_s=round(per_node, 4))
    return figures


if __name__ == "__main__":
    main()
