"""tune and monitor sampling figures (DESIGN §11), measured here, never asserted in tests.

    python bench/bench_tune.py [--runs N] [--monitor-seconds S]

All in one process through the library on the virtual actuators (``-i sim``, the timed
wire at 1 Mbit/s), medians of N runs:

- tune of one joint (node 3, TK-A80, step 0.1 rad, 1 s each way at the default 500 Hz,
  sampled by SYNC + TPDO): the achieved sample rate and the sample-interval p50/p99/max
  (target: 500 Hz or more, p99 in the output). Baseline, same process: the SDO cycle
  tune uses where a node has no TPDOs (θ_ref write, position, velocity, torque reads;
  controlword and statusword every fifth cycle) back to back without pacing, i.e. the
  most the SDO path gives on this machine.
- the analytic comparison: overshoot and settling time of a linear joint (the model
  without Coulomb friction) against the second-order prediction (target: within 5 %).
- monitor of 6 nodes at 200 Hz for S seconds (default 10), the nodes OPERATIONAL so that
  SYNC + TPDO samples them: the share of skipped samples (target: at most 0.1 %), beside
  the same over SDO (``--sdo``).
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

RATE_TARGET = 500.0
MATCH_TARGET = 0.05
SKIP_TARGET_PCT = 0.1


def tkcli(*args: str) -> None:
    from tkcli.cli.main import run

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = run(list(args))
    if code != 0:
        raise SystemExit(f"tkcli {' '.join(args)} exited {code}: {err.getvalue()}")


@contextlib.contextmanager
def bench(state: Path, model_dir: str | None = None) -> Any:
    from tkcli import bus as connect
    from tkcli.device.model import load_model

    tkcli("--sim-state", str(state), "sim", "init")
    tkcli("--sim-state", str(state), "sim", "set", "1-6", "heartbeat=50")
    config = connect.resolve("sim", None, environ={})
    with connect.open_link(config, load_model(model_dir), sim_state=state) as link:
        yield link


def tune_once(state: Path, model_dir: str | None = None, kp: float = 100.0,
              kd: float = 2.0) -> Any:
    from tkcli.ops import job, tune

    with bench(state, model_dir) as link:
        plan = tune.plan(link, 3, 0.1, specs=[tune.GainSpec("bench", {"kp": kp, "kd": kd})])
        result = tune.run(link, plan, job.JobContext())
    if result.failure() is not None:
        raise SystemExit(f"tune failed: {result.failure()}")
    return result.runs[0]


def back_to_back(state: Path, cycles: int = 2000) -> float:
    """Cycles per second of the tune cycle's SDO transactions with no pacing."""
    from tkcli.device import codec
    from tkcli.link import sdo

    with bench(state) as link:
        model = link.model

        def program() -> Any:
            theta = model.param("theta_ref")
            for k in range(cycles):
                yield sdo.Download(theta.index, 0, codec.encode(theta.dtype, 0.0))
                if k % 5 == 0:
                    yield sdo.Download(0x6040, 0, codec.encode("u16", 0))
                for index in (0x6064, 0x606C, 0x6077):
                    yield sdo.Upload(index)
                if k % 5 == 0:
                    yield sdo.Upload(0x6041)

        start = time.perf_counter()
        link.run({3: program()})
        return cycles / (time.perf_counter() - start)


def monitor_once(state: Path, rate: float, seconds: float, sync: bool = True) \
        -> tuple[int, int, bool, float]:
    """(samples, skipped slots, sampled by SYNC, CPU seconds per second) of one run; the
    nodes OPERATIONAL. The CPU figure is this process's (the tool and the simulated bench
    together): above what the machine has free, slots are skipped however fast the bus."""
    from tkcli.ops import monitor
    from tkcli.ops.job import JobContext

    with bench(state) as link:
        for n in range(1, 7):
            link.nmt(n, "start")
        plan = monitor.plan(link, [1, 2, 3, 4, 5, 6], rate=rate, duration=seconds, sync=sync)
        stream = monitor.run(link, plan, JobContext())
        cpu, wall = time.process_time(), time.perf_counter()
        for _ in stream:
            pass
        cpu, wall = time.process_time() - cpu, time.perf_counter() - wall
    return stream.result.samples, stream.result.skipped_slots, bool(plan.sync), cpu / wall


def linear_models(directory: Path) -> str:
    from tkcli.device.model import load_model

    directory.mkdir(parents=True, exist_ok=True)
    for m in load_model().models.values():
        data = dict(m.data, coulomb_friction_nm=0.0)
        (directory / f"{m.name.lower()}.json").write_text(json.dumps(data), encoding="utf-8")
    return str(directory)


def main(runs: int = 5, monitor_seconds: float = 10.0) -> dict[str, Any]:
    tmp = Path(tempfile.mkdtemp(prefix="tkcli-bench-tune-"))
    state = tmp / "sim-state.json"
    tune_once(state)  # warm-up
    rates, p50, p99, worst, floors = [], [], [], [], []
    for _ in range(runs):
        floors.append(back_to_back(state))
        s = tune_once(state).sampling
        rates.append(s.rate_hz)
        p50.append(s.interval_p50_s)
        p99.append(s.interval_p99_s)
        worst.append(s.interval_max_s)
    models = linear_models(tmp / "models")
    os_err, ts_err = [], []
    for _ in range(runs):
        run = tune_once(state, models, kp=40.0, kd=1.0)
        m, p = run.metrics, run.prediction
        os_err.append(abs(m.overshoot / p.overshoot - 1))
        ts_err.append(abs(m.settling_time_s / p.settling_time_s - 1))
    skip200, skip_sdo, cpu200 = [], [], []
    by_sync = True
    for _ in range(max(1, runs // 2)):
        count, skipped, sync, cpu = monitor_once(state, 200.0, monitor_seconds)
        by_sync = by_sync and sync
        skip200.append(100.0 * skipped / max(1, count + skipped))
        cpu200.append(cpu)
        count, skipped, _, _ = monitor_once(state, 200.0, monitor_seconds, sync=False)
        skip_sdo.append(100.0 * skipped / max(1, count + skipped))
    med = statistics.median
    m_rate, m_floor = med(rates), med(floors)
    ok_rate = m_rate >= RATE_TARGET
    ok_match = max(med(os_err), med(ts_err)) <= MATCH_TARGET
    ok_skip = med(skip200) <= SKIP_TARGET_PCT
    print(f"tune and monitor sampling, {runs} runs, medians (load average "
          f"{os.getloadavg()[0]:.1f}):")
    print(f"  tune, 1 joint @ 500 Hz: {m_rate:6.1f} samples/s, interval p50 "
          f"{med(p50) * 1000:5.2f} ms, p99 {med(p99) * 1000:5.2f} ms, max "
          f"{med(worst) * 1000:5.2f} ms   target >= {RATE_TARGET:.0f} Hz   "
          f"{'OK' if ok_rate else 'MISSED'}")
    print(f"    baseline: the same SDO cycle back to back {m_floor:6.1f} cycles/s "
          f"(tune reaches {m_rate / m_floor:.2f} of it)")
    print(f"  analytic match (linear TK-A80, kp 40, kd 1): overshoot {med(os_err):.2%}, "
          f"settling time {med(ts_err):.2%} off   target <= {MATCH_TARGET:.0%}   "
          f"{'OK' if ok_match else 'MISSED'}")
    via = "SYNC + TPDO" if by_sync else "SDO (no TPDOs?)"
    print(f"  monitor 6 nodes @ 200 Hz for {monitor_seconds:g} s, {via}: {med(skip200):6.2f} % "
          f"skipped   target <= {SKIP_TARGET_PCT} %   {'OK' if ok_skip else 'MISSED'}")
    print(f"    CPU of the tool and the simulated bench together: {med(cpu200):.2f} s per s "
          f"(of {os.cpu_count()} cores; the load average counts the others)")
    print(f"    baseline: the same over SDO (--sdo) {med(skip_sdo):6.2f} % skipped")
    return {"runs": runs, "tune_rate_hz": round(m_rate, 1),
            "tune_interval_p50_s": round(med(p50), 6),
            "tune_interval_p99_s": round(med(p99), 6),
            "tune_interval_max_s": round(med(worst), 6),
            "sdo_cycle_back_to_back_hz": round(m_floor, 1),
            "overshoot_error": round(med(os_err), 5),
            "settling_error": round(med(ts_err), 5),
            "monitor_200hz_6_nodes_skipped_pct": round(med(skip200), 3),
            "monitor_200hz_6_nodes_sdo_skipped_pct": round(med(skip_sdo), 3),
            "monitor_200hz_cpu_s_per_s": round(med(cpu200), 3),
            "load_average": round(os.getloadavg()[0], 1),
            "ok": ok_rate and ok_match and ok_skip}


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--monitor-seconds", type=float, default=10.0)
    args = ap.parse_args()
    sys.exit(0 if main(args.runs, args.monitor_seconds)["ok"] else 1)
