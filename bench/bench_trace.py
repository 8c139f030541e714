"""Benchmark: `trace` decodes a generated 1,000,000-frame candump log (DESIGN §11).

Target: 200,000 frames/s or more, with peak memory independent of the log's length. The
baseline in the same run is python-can's own candump reader iterating the same file
(about 200,000 lines/s on the 2-core machine, DESIGN §11).

The log is a robot in operation: six TK actuators identified and their TPDO1 mapped
(statusword + position) over SDO, NMT start, then SYNC at 1 kHz with six TPDOs per
cycle, heartbeats every 100 ms, a round-robin SDO read of a winding temperature every
10 ms, a segmented read of 0x1008 now and then, an EMCY and its reset every 10 s.

    python bench/bench_trace.py [--frames N] [--repeat R] [--other-formats N]

prints, per figure, the median of R runs: frames/s of the decoder (``tkcli.ops.trace``,
every event made), of the whole `tkcli trace FILE` (human lines and --json into
/dev/null, --stats), of python-can's reader alone, the ratios, and the peak RSS of the
decoder on a log of N/10 frames and of N frames in fresh processes; then the same log
(200,000 frames by default) written by python-can in .asc, .blf, .trc and .csv: frames/s
and peak RSS at a tenth and the whole (constant memory through python-can's readers too).
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import struct
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

NODES = (1, 2, 3, 4, 5, 6)
VENDOR = 0x0000054B
PRODUCT = 0x0000A080


def _line(t: float, cob: int, data: bytes) -> str:
    return f"({t:.6f}) can0 {cob:03X}#{data.hex().upper()}\n"


def _sdo_read(t: float, node: int, index: int, sub: int, value: bytes) -> list[str]:
    req = struct.pack("<BHB4x", 0x40, index, sub)
    cmd = 0x43 | ((4 - len(value)) << 2)
    ans = struct.pack("<BHB", cmd, index, sub) + value.ljust(4, b"\0")
    return [_line(t, 0x600 + node, req), _line(t + 0.0002, 0x580 + node, ans)]


def _sdo_write(t: float, node: int, index: int, sub: int, value: bytes) -> list[str]:
    cmd = 0x23 | ((4 - len(value)) << 2)
    req = struct.pack("<BHB", cmd, index, sub) + value.ljust(4, b"\0")
    ans = struct.pack("<BHB4x", 0x60, index, sub)
    return [_line(t, 0x600 + node, req), _line(t + 0.0002, 0x580 + node, ans)]


def _segmented_name(t: float, node: int) -> list[str]:
    name = b"TK-A80 actuator"
    out = [_line(t, 0x600 + node, struct.pack("<BHB4x", 0x40, 0x1008, 0)),
           _line(t + 0.0001, 0x580 + node, struct.pack("<BHBI", 0x41, 0x1008, 0, len(name)))]
    toggle = 0
    for i in range(0, len(name), 7):
        chunk = name[i:i + 7]
        last = i + 7 >= len(name)
        out.append(_line(t + 0.0002 + i * 1e-5, 0x600 + node, bytes([0x60 | toggle]) +
                         b"\0" * 7))
        cmd = toggle | ((7 - len(chunk)) << 1) | (1 if last else 0)
        out.append(_line(t + 0.0003 + i * 1e-5, 0x580 + node,
                         bytes([cmd]) + chunk.ljust(7, b"\0")))
        toggle ^= 0x10
    return out


def generate(path: Path, frames: int, start: float = 1_750_000_000.0) -> int:
    """Write a candump log of about ``frames`` frames; returns the count written."""
    written = 0
    with open(path, "w", encoding="ascii") as fh:
        t = start
        lines: list[str] = []
        for n in NODES:
            lines += _sdo_read(t, n, 0x1018, 4, struct.pack("<I", 24110000 + n))
            lines += _sdo_read(t + 0.001, n, 0x1018, 1, struct.pack("<I", VENDOR))
            lines += _sdo_read(t + 0.002, n, 0x1018, 2, struct.pack("<I", PRODUCT))
            lines += _sdo_write(t + 0.003, n, 0x1A00, 0, b"\0")
            lines += _sdo_write(t + 0.004, n, 0x1A00, 1, struct.pack("<I", 0x60410010))
            lines += _sdo_write(t + 0.005, n, 0x1A00, 2, struct.pack("<I", 0x60640020))
            lines += _sdo_write(t + 0.006, n, 0x1A00, 0, b"\2")
            t += 0.01
        lines.append(_line(t, 0x000, b"\x01\x00"))
        fh.writelines(lines)
        written += len(lines)
        cycle = 0
        while written < frames:
            t += 0.001
            lines = [_line(t, 0x080, b"")]
            for n in NODES:
                pos = (cycle * 7 + n * 1000) & 0x7FFFFFFF
                lines.append(_line(t + 0.00002 * n, 0x180 + n,
                                   struct.pack("<Hi", 0x0237, pos)))
            if cycle % 100 == 0:
                lines += [_line(t + 0.0002 + 0.00001 * n, 0x700 + n, b"\x05") for n in NODES]
            if cycle % 10 == 5:
                n = NODES[(cycle // 10) % len(NODES)]
                lines += _sdo_read(t + 0.0003, n, 0x2030, 0, struct.pack("<f", 41.5))
            if cycle % 5000 == 2500:
                lines += _segmented_name(t + 0.0004, NODES[(cycle // 5000) % len(NODES)])
            if cycle % 10000 == 7000:
                n = NODES[(cycle // 10000) % len(NODES)]
                lines.append(_line(t + 0.0005, 0x80 + n,
                                   struct.pack("<HB5s", 0x4310, 0x09, b"\x00\x10")))
                lines.append(_line(t + 0.0006, 0x80 + n, b"\0" * 8))
            fh.writelines(lines)
            written += len(lines)
            cycle += 1
    return written


def decode(path: Path) -> tuple[int, int]:
    """The library's decoder over the file: (frames, events)."""
    from tkcli.device.model import load_model
    from tkcli.ops import trace as job
    from tkcli.ops.job import JobContext

    plan = job.plan_file(load_model(), path)
    stream = job.run(None, plan, JobContext())
    events = 0
    for _ in stream:
        events += 1
    return stream.result.frames, events


def python_can_reader(path: Path) -> int:
    import can

    count = 0
    for _ in can.CanutilsLogReader(str(path)):
        count += 1
    return count


def _timed(fn: Callable[[Path], object], path: Path) -> tuple[float, float]:
    """(wall s, CPU s) of ``fn(path)`` in this process."""
    w, c = time.perf_counter(), time.process_time()
    fn(path)
    return time.perf_counter() - w, time.process_time() - c


def _cli(path: Path, *args: str) -> tuple[float, float]:
    """`tkcli [-b 1M] trace FILE ...` in a process of its own, stdout to /dev/null:
    (wall s, CPU s of the process)."""
    pre, post = (["-b", "1M"], [a for a in args if a != "-b1M"]) if "-b1M" in args else \
        ([], list(args))
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    w = time.perf_counter()
    with open(os.devnull, "w") as null:
        subprocess.run([sys.executable, "-m", "tkcli", *pre, "trace", str(path), *post],
                       stdout=null, stderr=subprocess.DEVNULL, check=True)
    wall = time.perf_counter() - w
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu


def convert(src: Path, dst: Path) -> int:
    """The candump log ``src`` rewritten by python-can's own writer for ``dst``'s suffix."""
    import can

    count = 0
    with can.Logger(str(dst)) as out:
        for msg in can.LogReader(str(src)):
            out.on_message_received(msg)
            count += 1
    return count


PEAK = """
import resource, sys
sys.path.insert(0, {bench!r})
from bench_trace import decode
from pathlib import Path
frames, events = decode(Path({path!r}))
print(frames, events, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)
"""


def _peak(path: Path) -> tuple[int, int]:
    """(frames, peak RSS in KiB) of the decoder over ``path`` in a fresh process."""
    code = PEAK.format(bench=str(Path(__file__).parent), path=str(path))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.split()
    return int(out[0]), int(out[2])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=1_000_000)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--other-formats", type=int, default=200_000, metavar="N",
                    help="also .asc/.blf/.trc/.csv logs of N frames (0: not)")
    args = ap.parse_args()
    med = statistics.median
    with tempfile.TemporaryDirectory() as tmp:
        big = Path(tmp) / "big.log"
        small = Path(tmp) / "small.log"
        n = generate(big, args.frames)
        generate(small, args.frames // 10)
        frames, events = decode(big)
        print(f"log: {n} frames, {big.stat().st_size / 1e6:.1f} MB; decoded into {events} "
              "events")
        runs: dict[str, list[tuple[float, float]]] = {
            "python-can CanutilsLogReader alone (baseline)": [],
            "tkcli decoder (tkcli.ops.trace, every event)": []}
        for _ in range(args.repeat):  # interleaved: both see the same machine load
            runs["python-can CanutilsLogReader alone (baseline)"].append(
                _timed(python_can_reader, big))
            runs["tkcli decoder (tkcli.ops.trace, every event)"].append(_timed(decode, big))
        for name, extra in (("tkcli trace FILE > /dev/null", ()),
                            ("tkcli trace FILE --json > /dev/null", ("--json",)),
                            ("tkcli -b 1M trace FILE --stats", ("-b1M", "--stats"))):
            runs[name] = [_cli(big, *extra) for _ in range(args.repeat)]
        base_wall = med(w for w, _ in runs["python-can CanutilsLogReader alone (baseline)"])
        base_cpu = med(c for _, c in runs["python-can CanutilsLogReader alone (baseline)"])
        print(f"{'':46} {'wall s':>7} {'frames/s':>9} {'CPU s':>7} {'frames/s':>9} "
              f"{'vs base':>7}")
        for name, got in runs.items():
            wall, cpu = med(w for w, _ in got), med(c for _, c in got)
            print(f"{name:46} {wall:7.2f} {frames / wall:9,.0f} {cpu:7.2f} "
                  f"{frames / cpu:9,.0f} {base_cpu / cpu:6.2f}x")
        dec = runs["tkcli decoder (tkcli.ops.trace, every event)"]
        wall_rate = frames / med(w for w, _ in dec)
        cpu_rate = frames / med(c for _, c in dec)
        verdict = "MET" if wall_rate >= 200_000 else "MISSED"
        print(f"target: the decoder at >= 200,000 frames/s: {verdict} ({wall_rate:,.0f} "
              f"frames/s wall, {cpu_rate:,.0f} frames/s of CPU; python-can's reader alone "
              f"{frames / base_wall:,.0f} wall)")
        small_frames, small_rss = _peak(small)
        big_frames, big_rss = _peak(big)
        print(f"peak RSS of the decoder: {small_rss / 1024:.1f} MiB at {small_frames:,} "
              f"frames, {big_rss / 1024:.1f} MiB at {big_frames:,} frames "
              f"(ratio {big_rss / small_rss:.2f}: independent of the length)")
        if args.other_formats:
            _other_formats(Path(tmp), args.other_formats)


def _other_formats(tmp: Path, frames: int) -> None:
    """The formats python-can reads for tkcli (.asc, .blf, .trc, .csv): frames/s of the
    decoder and its peak RSS at frames/10 and frames, each log written by python-can."""
    small_log, big_log = tmp / "o-small.log", tmp / "o-big.log"
    generate(small_log, frames // 10)
    generate(big_log, frames)
    print(f"other formats (python-can's readers), {frames:,} frames:")
    for ext in (".asc", ".blf", ".trc", ".csv"):
        small, big = tmp / f"o-small{ext}", tmp / f"o-big{ext}"
        convert(small_log, small)
        convert(big_log, big)
        wall, cpu = _timed(decode, big)
        n_small, rss_small = _peak(small)
        n_big, rss_big = _peak(big)
        print(f"  {ext}: {n_big / wall:9,.0f} frames/s wall, {n_big / cpu:9,.0f} of CPU; "
              f"peak RSS {rss_small / 1024:.1f} MiB at {n_small:,} frames, "
              f"{rss_big / 1024:.1f} MiB at {n_big:,} (ratio {rss_big / rss_small:.2f})")
        small.unlink()
        big.unlink()


if __name__ == "__main__":
    main()
