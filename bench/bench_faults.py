"""Timing figures of faults --watch and monitor (moved out of the tests: they depend on the
machine's speed, so they are measured here and printed as medians, never asserted).

    python bench/bench_faults.py [--runs N]

All in one process through the library (``tkcli.ops``) on the virtual actuators:

- EMCY report latency: a fault is due 0.3 s after the bench starts while
  ``fault_watch`` listens on node 3 (EMCY only, no polling). Figures: from the EMCY frame's
  bus timestamp to its decoded event (target: under 100 ms), and from the moment the fault
  was due to that event (an upper bound: it includes the bench's start-up).
- monitor pacing: 3 nodes at 50 Hz for 2 s: the median and p95 interval between samples
  (target 20 ms +- 10 %), the mean interval over the run (the drift), skipped slots.
- monitor at 200 Hz of 6 nodes for 2 s over SDO: the share of skipped slots (DESIGN §11
  asks for at most 0.1 % through SYNC + TPDO, which tkcli does not use yet: printed for
  reference).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import itertools
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

EMCY_TARGET_MS = 100.0
DUE_S = 0.3


def tkcli(*args: str) -> None:
    from tkcli.cli.main import run

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = run(list(args))
    if code != 0:
        raise SystemExit(f"tkcli {' '.join(args)} exited {code}: {err.getvalue()}")


def emcy_once(state: Path) -> tuple[float, float]:
    """(frame -> event latency, due -> event) in ms for one EMCY."""
    from tkcli import bus as connect
    from tkcli.device.model import load_model
    from tkcli.ops import fault_watch
    from tkcli.ops.job import JobContext

    tkcli("--sim-state", str(state), "sim", "init")
    tkcli("--sim-state", str(state), "sim", "inject", "3", "over-current", "--after",
          str(DUE_S))
    model = load_model()
    stop = threading.Event()
    config = connect.resolve("sim", None, environ={})
    # the bench starts inside open_link: counting from before it, the due -> event figure
    # is an upper bound (it includes the bench's start-up)
    started = time.monotonic()
    with connect.open_link(config, model, sim_state=state) as link:
        plan = fault_watch.plan(link, [3], duration=10, poll=0)
        stream = fault_watch.run(link, plan, JobContext(stop=stop))
        for ev in stream:
            if ev.kind == "emcy":
                seen = time.monotonic()
                stop.set()
                if ev.latency_ms is None:
                    raise SystemExit("the EMCY event carries no latency")
                return ev.latency_ms, (seen - started - DUE_S) * 1000.0
    raise SystemExit("no EMCY seen within 10 s")


def monitor_once(state: Path, nodes: list[int], rate: float, duration: float) \
        -> tuple[list[float], int, int]:
    """The sample times, the number of samples and of skipped slots of one run."""
    from tkcli import bus as connect
    from tkcli.device.model import load_model
    from tkcli.ops import monitor
    from tkcli.ops.job import JobContext

    tkcli("--sim-state", str(state), "sim", "init")
    model = load_model()
    config = connect.resolve("sim", None, environ={})
    with connect.open_link(config, model, sim_state=state) as link:
        plan = monitor.plan(link, nodes, rate=rate, duration=duration)
        stream = monitor.run(link, plan, JobContext())
        times = [s.t for s in stream]
    result = stream.result
    return times, result.samples, result.skipped_slots


def pct(values: list[float], q: float) -> float:
    s = sorted(values)
    return s[min(len(s) - 1, int(q * len(s)))]


def main(runs: int = 5) -> dict[str, Any]:
    tmp = Path(tempfile.mkdtemp(prefix="tkcli-bench-faults-"))
    state = tmp / "sim-state.json"
    emcy_once(state)  # warm-up: imports, .pyc files
    lat, late = [], []
    for _ in range(runs):
        a, b = emcy_once(state)
        lat.append(a)
        late.append(b)
    gaps_med, gaps_p95, means, skipped50 = [], [], [], []
    for _ in range(runs):
        times, count, skipped = monitor_once(state, [1, 2, 3], 50.0, 2.0)
        gaps = [b - a for a, b in itertools.pairwise(times)]
        gaps_med.append(statistics.median(gaps))
        gaps_p95.append(pct(gaps, 0.95))
        means.append((times[-1] - times[0]) / (len(times) - 1))
        skipped50.append(skipped)
    share200 = []
    for _ in range(runs):
        _, count, skipped = monitor_once(state, [1, 2, 3, 4, 5, 6], 200.0, 2.0)
        share200.append(100.0 * skipped / max(1, count + skipped))
    m_lat, m_late = statistics.median(lat), statistics.median(late)
    m_gap, m_p95, m_mean = (statistics.median(x) for x in (gaps_med, gaps_p95, means))
    m_share = statistics.median(share200)
    ok_emcy = m_lat < EMCY_TARGET_MS
    ok_pace = abs(m_gap - 0.02) <= 0.002 and abs(m_mean - 0.02) <= 0.002
    print(f"faults --watch and monitor, {runs} runs each, medians:")
    print(f"  EMCY: frame -> decoded event     {m_lat:7.2f} ms   target < "
          f"{EMCY_TARGET_MS:.0f} ms   {'OK' if ok_emcy else 'MISSED'}")
    print(f"  EMCY: due -> decoded event       {m_late:7.2f} ms   (at most; includes the "
          "bench start-up)")
    print(f"  monitor 3 nodes @ 50 Hz: interval median {m_gap * 1000:6.2f} ms, p95 "
          f"{m_p95 * 1000:6.2f} ms, mean {m_mean * 1000:6.2f} ms (target 20 +- 2 ms), "
          f"skipped {statistics.median(skipped50):g}   {'OK' if ok_pace else 'MISSED'}")
    print(f"  monitor 6 nodes @ 200 Hz over SDO: {m_share:5.2f} % of slots skipped "
          "(DESIGN §11: <= 0.1 % through SYNC + TPDO, not used yet)")
    return {"runs": runs, "emcy_latency_ms": round(m_lat, 3),
            "emcy_due_to_event_ms": round(m_late, 3),
            "monitor_50hz_interval_median_s": round(m_gap, 5),
            "monitor_50hz_interval_p95_s": round(m_p95, 5),
            "monitor_50hz_interval_mean_s": round(m_mean, 5),
            "monitor_200hz_6_nodes_skipped_pct": round(m_share, 3),
            "ok": ok_emcy and ok_pace}


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    ap.add_argument("--runs", type=int, default=5)
    sys.exit(0 if main(ap.parse_args().runs)["ok"] else 1)
