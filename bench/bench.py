"""The DESIGN §11 figures, each beside its baseline from the same run.

    python bench/bench.py [--runs N] [--skip-apply] [--skip-batch]

Whole-process timings are medians of N interleaved runs (each target run right after its
baseline run, so machine noise hits both alike). The baseline for start-up and scan is
the import floor: `python -c "import canopen, click, rich.console, yaml"`.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

FLOOR = [sys.executable, "-c", "import canopen, click, rich.console, yaml"]
TKCLI = [sys.executable, "-m", "tkcli"]


def run_once(cmd: list[str], env: dict[str, str]) -> tuple[float, int, str]:
    """Wall time (s), peak RSS (KiB) and stdout of one process."""
    t = time.perf_counter()
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL)
    out = proc.stdout.read() if proc.stdout else b""
    _, status, usage = os.wait4(proc.pid, 0)
    elapsed = time.perf_counter() - t
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} exited {proc.returncode}")
    return elapsed, usage.ru_maxrss, out.decode()


def compare(name: str, cmd: list[str], env: dict[str, str], runs: int, target: float) \
        -> dict[str, object]:
    base, mine, rss = [], [], []
    out = ""
    run_once(cmd, env)  # warm the page cache and .pyc files
    for _ in range(runs):
        base.append(run_once(FLOOR, env)[0])
        t, m, out = run_once(cmd, env)
        mine.append(t)
        rss.append(m)
    b, t = statistics.median(base), statistics.median(mine)
    row = {"what": name, "median_s": round(t, 4), "floor_median_s": round(b, 4),
           "ratio": round(t / b, 3), "target_ratio": target, "ok": t / b <= target,
           "peak_rss_mib": round(max(rss) / 1024, 1)}
    print(f"{name:<34} {t * 1000:7.1f} ms   floor {b * 1000:7.1f} ms   "
          f"ratio {t / b:5.2f} (target <= {target})   peak {max(rss) / 1024:5.1f} MiB"
          f"   {'OK' if t / b <= target else 'MISSED'}")
    row["stdout"] = out
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=15)
    ap.add_argument("--skip-apply", action="store_true")
    ap.add_argument("--skip-batch", action="store_true",
                    help="skip bench_batch.py (60 commands, batch vs separate: minutes)")
    ap.add_argument("--json", action="store_true", help="also print the figures as JSON")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="tkcli-bench-"))
    env = {k: v for k, v in os.environ.items() if not k.startswith(("TKCLI_", "CAN_"))}
    env.update(XDG_STATE_HOME=str(tmp / "state"), XDG_CONFIG_HOME=str(tmp / "config"),
               NO_COLOR="1")
    # the instant wire: these targets are for tkcli itself (bench_wire.py holds the timed
    # wire against its floor)
    subprocess.run([*TKCLI, "sim", "init", "--nodes", "1-63", "--wire", "instant"], env=env,
                   check=True, stdout=subprocess.DEVNULL)
    print(f"python {sys.version.split()[0]}, {os.cpu_count()} cores, {args.runs} runs each; "
          "medians")
    rows = [
        compare("tkcli --help", [*TKCLI, "--help"], env, args.runs, 0.5),
        compare("tkcli --version", [*TKCLI, "--version"], env, args.runs, 0.5),
        compare("tkcli -i sim scan (63 nodes)", [*TKCLI, "-i", "sim", "scan"], env,
                args.runs, 2.0),
    ]
    # the scan itself, as the scan reports it (127 IDs probed, 63 found with details)
    inner = []
    for _ in range(args.runs):
        doc = json.loads(run_once([*TKCLI, "-i", "sim", "scan", "--json"], env)[2])
        assert len(doc["nodes"]) == 63, len(doc["nodes"])
        inner.append(doc["duration_s"])
    scan_s = statistics.median(inner)
    print(f"{'scan itself (127 probed, 63 found)':<34} {scan_s * 1000:7.1f} ms   "
          f"target < 200 ms   {'OK' if scan_s < 0.2 else 'MISSED'}")
    peak = rows[2]["peak_rss_mib"]
    print(f"{'peak memory, 63-node scan':<34} {peak:7.1f} MiB  target < 100 MiB   "
          f"{'OK' if isinstance(peak, float) and peak < 100 else 'MISSED'}")
    figures: dict[str, object] = {"rows": [{k: v for k, v in r.items() if k != "stdout"}
                                           for r in rows],
                                  "scan_itself_s": scan_s}
    if not args.skip_apply:
        try:
            sys.path.insert(0, str(Path(__file__).parent))
            import bench_apply  # type: ignore[import-not-found]
        except ImportError:
            print("apply benchmark: bench/bench_apply.py not found, skipped")
        else:
            figures["apply"] = bench_apply.main()
    if not args.skip_batch:
        sys.path.insert(0, str(Path(__file__).parent))
        import bench_batch  # type: ignore[import-not-found]

        figures["batch"] = bench_batch.main()
    if args.json:
        print(json.dumps(figures, indent=2, default=str))


if __name__ == "__main__":
    main()
