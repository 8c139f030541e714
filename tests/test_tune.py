"""tune: the one command that moves a joint (DESIGN §14, §7 the motion rule).

Every test ends by checking the drive is disabled and what tune must put back (θ_ref, mode,
gains, NMT state) is as it was, and the sim's enable counter says how often a drive was
enabled. The analytic comparison runs on a linear joint: model files without Coulomb
friction in the user's model directory (the sim and the prediction read the same files).
"""

from __future__ import annotations

import itertools
import json
import math
import os
import re
import select
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from conftest import FOREIGN_ID, Foreign, Recorder, Result, Sim, check_schema, plan_frames

MODELS = Path(__file__).parent.parent / "tkcli" / "data" / "models"


def _doc(r: Result) -> dict[str, Any]:
    """The tune document, also when the command failed (it is then inside the error)."""
    doc = r.json
    check_schema(doc)
    if "error" in doc and doc.get("schema") == "tkcli.error/1":
        doc = doc["error"]["result"]
        check_schema(doc)
    assert isinstance(doc, dict)
    return doc


@pytest.fixture(scope="session")
def _font_cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("matplotlib")


@pytest.fixture
def plotting(_font_cache: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """matplotlib present, with one font cache for the session (each test has a HOME of
    its own, where matplotlib would build its cache again). It is in the `test` extra
    (CI installs it): missing, these tests fail rather than skip."""
    import matplotlib

    assert matplotlib.__version__
    monkeypatch.setenv("MPLCONFIGDIR", str(_font_cache))


def _fast_heartbeat(sim: Sim) -> None:
    """Heartbeats every 50 ms: tune learns the NMT state from one, so planning is quick."""
    sim.set("1-6", "heartbeat=50")


def _as_before(sim: Sim, node: int, *, kp: float = 20.0, kd: float = 1.5,
               theta_ref: float = 0.0, mode: float = 8, nmt: str = "pre-operational",
               enables: int = 1) -> dict[str, Any]:
    """The drive is off and everything tune touched is as it was."""
    a = sim.node(node)
    assert a["drive_state"] != "operation_enabled" and a["drive_state"] != "quick_stop_active"
    assert a["enable_count"] == enables
    assert a["ram"]["theta_ref"] == pytest.approx(theta_ref, abs=1e-6)
    assert a["ram"]["kp"] == pytest.approx(kp) and a["ram"]["kd"] == pytest.approx(kd)
    assert a["ram"]["control_mode"] == mode
    assert a["nmt_state"] == nmt
    assert a["eeprom"]["kp"] == 20.0  # tune never saves
    return a


def _linear_models(home: Path) -> None:
    """The shipped models without Coulomb friction, as user model files (same product
    codes, so they replace the shipped ones for the sim and for the prediction)."""
    d = home / "config" / "tkcli" / "models"
    d.mkdir(parents=True, exist_ok=True)
    for name in ("tk-a80.json", "tk-a40.json"):
        m = json.loads((MODELS / name).read_text(encoding="utf-8"))
        m["coulomb_friction_nm"] = 0.0
        (d / name).write_text(json.dumps(m), encoding="utf-8")


def _profile(path: Path, name: str, kp: float, kd: float) -> str:
    path.write_text(f"format: tkcli-gains\nversion: 1\nname: {name}\n"
                    f"impedance: {{kp: {kp}, kd: {kd}}}\n", encoding="utf-8")
    return str(path)


# -- the analytic comparison -----------------------------------------------------------------


# underdamped gains whose 2 % settling time is not near a jump (the last peak outside the
# band and the first inside it are at least 25 % away from the band's edge)
GRID = {3: [(20, 1.0), (40, 1.0), (150, 1.0)],  # TK-A80: J 0.05 kg·m², b 0.2 Nm·s/rad
        4: [(10, 0.3), (20, 0.3), (40, 0.3)]}  # TK-A40: J 0.02 kg·m², b 0.1 Nm·s/rad


STALL = 0.006  # s: three periods at 500 Hz without a sample
NEAR = 0.03  # s either side of the predicted peak and settling time


def _stalled(csv_text: str, name: str, predicted: dict[str, Any]) -> bool:
    """Whether this machine stalled (no sample for three periods) near the instants the
    metrics rest on (the predicted peak and the 2 % settling time): there the samples
    cannot show the response, whatever the joint did."""
    times = sorted(float(row.split(",")[2]) for row in csv_text.splitlines()[1:]
                   if row.split(",")[:2] == [name, "step"])
    moments = [predicted["peak_time_s"], predicted["settling_time_s"]]
    return any(b - a > STALL and a - NEAR <= t <= b + NEAR
               for a, b in itertools.pairwise(times) for t in moments)


@pytest.mark.parametrize("node", sorted(GRID))
def test_linear_step_response_matches_the_second_order_prediction(
        sim: Sim, isolated: Path, tmp_path: Path, node: int) -> None:
    """No Coulomb friction, no load, τ_sat not reached: overshoot and settling time of
    the measured response within 5 % of the analytic ones (ωn = √(Kp/J), ζ = (Kd + b) /
    (2√(Kp·J))), each gain set run by `--compare`; the prediction is not approximate.
    A gain set whose samples have a stall of this machine near its peak or settling time
    (a busy machine: three periods without a sample) is measured again, up to twice."""
    _linear_models(isolated)
    _fast_heartbeat(sim)
    gains = dict(enumerate(GRID[node]))
    files = {i: _profile(tmp_path / f"g{i}.yaml", f"g{i}", kp, kd) for i, (kp, kd) in
             gains.items()}
    pending, runs, enables = sorted(gains), {}, 0
    for _ in range(3):
        data = tmp_path / "samples.csv"
        r = sim("tune", node, "--step", "0.1", "--enable-motion", "--yes", "--json",
                "--duration", "0.6", "--csv", str(data), "--compare",
                ",".join(files[i] for i in pending))
        assert r.exit_code == 0, r.stderr
        doc = _doc(r)
        assert [run["gain_set"]["name"] for run in doc["runs"]] == [f"g{i}" for i in pending]
        enables += len(pending)
        text = data.read_text(encoding="utf-8")
        for i, run in zip(list(pending), doc["runs"]):
            runs[i] = run
            if not _stalled(text, f"g{i}", run["predicted"]):
                pending.remove(i)
        if not pending:
            break
    for i, (kp, kd) in gains.items():
        run = runs[i]
        p, m = run["predicted"], run["metrics"]
        j, b = (0.05, 0.2) if node == 3 else (0.02, 0.1)
        assert p["omega_n_rad_s"] == pytest.approx(math.sqrt(kp / j), rel=1e-4)
        assert p["zeta"] == pytest.approx((kd + b) / (2 * math.sqrt(kp * j)), rel=1e-4)
        assert p["approximate"] is False, p["reasons"]
        assert m["overshoot"] == pytest.approx(p["overshoot"], rel=0.05), (kp, kd)
        assert m["settling_time_s"] == pytest.approx(p["settling_time_s"], rel=0.05), (kp, kd)
        assert m["tau_sat_hit"] is False
        assert run["ended"] == "completed" and run["disabled"] is True
    _as_before(sim, node, enables=enables, nmt="pre-operational")


def test_friction_marks_the_prediction_approximate(sim: Sim) -> None:
    """The shipped models have Coulomb friction: the output says the prediction is
    approximate, and why; a steady-state error remains (friction holds the joint short)."""
    _fast_heartbeat(sim)
    r = sim("tune", 3, "--step", "0.1", "--enable-motion", "--yes", "--duration", "0.4")
    assert r.exit_code == 0, r.stderr
    assert "prediction approximate: Coulomb friction 0.15 Nm" in r.stdout
    assert "SIMULATED" in r.stdout
    for label in ("rise time 10-90%", "overshoot", "settling time 2%", "steady-state error",
                  "peak torque", "natural frequency ωn", "damping ratio ζ", "τ_sat reached"):
        assert label in r.stdout
    assert "put back: theta_ref 0, control_mode position, NMT pre-operational" in r.stdout


# -- the document, the picture, the comparison -----------------------------------------------


def test_json_reports_metrics_and_the_sample_interval_p99(sim: Sim) -> None:
    """`tune 3 --step 0.1 --enable-motion --yes --json`: the metrics, the prediction, the
    sampling (rate, interval p99), and an account of what was put back; the drive ends
    disabled with θ_ref, mode and NMT state as before."""
    _fast_heartbeat(sim)
    r = sim("tune", 3, "--step", "0.1", "--enable-motion", "--yes", "--json", "--duration",
            "0.4")
    assert r.exit_code == 0, r.stderr
    doc = _doc(r)
    assert doc["schema"] == "tkcli.tune/1" and doc["simulated"] is True
    assert doc["node_id"] == 3 and doc["model"] == "TK-A80"
    (run,) = doc["runs"]
    s = run["sampling"]
    assert 0 < s["interval_p50_s"] <= s["interval_p99_s"] <= s["interval_max_s"]
    assert s["samples"] > 150  # hold + 2 × 0.4 s at up to 500 Hz, on any machine
    assert s["via"] in ("sync", "sdo")
    m = run["metrics"]
    for key in ("rise_time_s", "settling_time_s", "steady_state_error_rad",
                "peak_torque_nm", "tau_sat_hit"):
        assert m[key] is not None
    # Kp·step at the instant of the step, less by the time the first sample is taken (one
    # period later: 1.9 Nm; still above 0.5 Nm if this machine stalled for 20 ms there)
    assert 0.5 < m["peak_torque_nm"] <= 2.0 + 0.01
    assert run["predicted"]["peak_torque_nm"] == pytest.approx(2.0)
    assert run["enabled"] and run["disabled"] and run["quick_stop"] is False
    assert run["drive_state"] == "switch_on_disabled"
    assert {x["param"] for x in doc["restored"]} == {"theta_ref", "control_mode"}
    assert all(x["ok"] for x in doc["restored"])
    assert doc["nmt_sent"] == "preop"
    _as_before(sim, 3)


def test_plot_png_shows_a_curve(sim: Sim, tmp_path: Path, plotting: None) -> None:
    """--plot out.png: a valid PNG, and its pixels show the response's curve (the line
    colour in most columns of the picture), not a blank canvas."""
    from matplotlib import image

    _fast_heartbeat(sim)
    out = tmp_path / "out.png"
    r = sim("tune", 3, "--step", "0.1", "--enable-motion", "--yes", "--plot", str(out),
            "--duration", "0.3", "--kp", "100", "--kd", "2")
    assert r.exit_code == 0, r.stderr
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    px = image.imread(str(out))
    h, w = px.shape[:2]
    blue = (abs(px[:, :, 0] - 0x1F / 255) < 0.08) & (abs(px[:, :, 1] - 0x77 / 255) < 0.08) \
        & (abs(px[:, :, 2] - 0xB4 / 255) < 0.08)
    columns = [x for x in range(w) if blue[:, x].any()]
    assert len(columns) > w * 0.6, "the curve's colour is missing from the picture"
    rows = {y for y in range(h) if blue[y, :].any()}
    assert len(rows) > h * 0.2, "a flat line, not a step response"
    _as_before(sim, 3)


def test_svg_and_csv(sim: Sim, tmp_path: Path, plotting: None) -> None:
    _fast_heartbeat(sim)
    svg, data = tmp_path / "step.svg", tmp_path / "step.csv"
    r = sim("tune", 4, "--step", "-0.05", "--enable-motion", "--yes", "--duration", "0.3",
            "--plot", str(svg), "--csv", str(data))
    assert r.exit_code == 0, r.stderr
    assert svg.read_text(encoding="utf-8").lstrip().startswith("<?xml")
    rows = data.read_text(encoding="utf-8").splitlines()
    assert rows[0] == "gain_set,phase,t_s,theta_ref_rad,position_rad,velocity_rad_s,torque_nm"
    phases = {row.split(",")[1] for row in rows[1:]}
    assert phases == {"hold", "step", "back"}
    step_refs = {row.split(",")[3] for row in rows[1:] if row.split(",")[1] == "step"}
    assert step_refs == {"-0.050000"}
    _as_before(sim, 4)


def test_compare_gives_one_row_per_gain_set(sim: Sim) -> None:
    """--compare soft,default,stiff: each gain set run in turn (enabled, stepped, disabled),
    shown side by side; the gains in force before are put back."""
    _fast_heartbeat(sim)
    r = sim("tune", 3, "--step", "0.05", "--enable-motion", "--yes", "--json", "--duration",
            "0.2", "--compare", "soft,default,stiff")
    assert r.exit_code == 0, r.stderr
    doc = _doc(r)
    sets = [(run["gain_set"]["name"], run["gain_set"]["kp"], run["gain_set"]["kd"])
            for run in doc["runs"]]
    assert sets == [("soft", 5.0, 0.5), ("default", 20.0, 1.5), ("stiff", 150.0, 6.0)]
    zetas = [run["predicted"]["zeta"] for run in doc["runs"]]
    assert len(set(zetas)) == 3
    assert all(run["ended"] == "completed" for run in doc["runs"])
    _as_before(sim, 3, enables=3)
    human = sim("tune", 3, "--step", "0.05", "--enable-motion", "--yes", "--duration", "0.2",
                "--compare", "soft,stiff")
    assert human.exit_code == 0, human.stderr
    lines = human.lines()
    head = lines.index("measured (predicted), one row per gain set") + 1
    assert lines[head].split()[:4] == ["gain", "set", "kp", "kd"]
    assert [ln.split()[:3] for ln in lines[head + 1:head + 3]] == [["soft", "5", "0.5"],
                                                                   ["stiff", "150", "6"]]


def test_tau_sat_reached_is_measured_and_marks_the_prediction(sim: Sim) -> None:
    """A trial τ_sat below Kp·step: the torque stays at τ_sat (the sim saturates the
    impedance law), the metrics say τ_sat was reached, the prediction is approximate and
    says why, and the τ_sat in force before is put back."""
    _fast_heartbeat(sim)
    r = sim("tune", 3, "--step", "0.1", "--enable-motion", "--yes", "--json", "--duration",
            "0.3", "--tau-sat", "0.5")
    assert r.exit_code == 0, r.stderr
    doc = _doc(r)
    (run,) = doc["runs"]
    assert run["gain_set"]["tau_sat"] == 0.5
    m, p = run["metrics"], run["predicted"]
    assert m["tau_sat_hit"] is True
    assert 0.5 - 0.08 <= m["peak_torque_nm"] <= 0.5 + 1e-6  # 0x6077: 1/1000 of 80 Nm
    assert p["approximate"] is True
    assert any("τ_sat 0.5 Nm below the 2 Nm the step needs" in why for why in p["reasons"])
    assert {x["param"] for x in doc["restored"]} == {"theta_ref", "tau_sat", "control_mode"}
    a = _as_before(sim, 3)
    assert a["ram"]["tau_sat"] == pytest.approx(80.0)


def test_trial_gains_are_put_back_unless_keep(sim: Sim) -> None:
    _fast_heartbeat(sim)
    r = sim("tune", 3, "--step", "0.05", "--enable-motion", "--yes", "--duration", "0.2",
            "--kp", "35", "--kd", "2")
    assert r.exit_code == 0, r.stderr
    _as_before(sim, 3)
    r = sim("tune", 3, "--step", "0.05", "--enable-motion", "--yes", "--duration", "0.2",
            "--profile", "stiff", "--keep")
    assert r.exit_code == 0, r.stderr
    assert "kept the trial gains in RAM" in r.stdout
    _as_before(sim, 3, kp=150.0, kd=6.0, enables=2)


# -- the checks before anything is written ---------------------------------------------------


@pytest.mark.parametrize("args", [
    ("3", "--step", "0.1"),  # no --enable-motion
    ("3", "--step", "0.1", "--enable-motion"),  # off a TTY without --yes
    ("3", "--step", "0.3", "--enable-motion", "--yes"),  # beyond the default cap
    ("3", "--step", "0.5", "--max-step", "4", "--enable-motion", "--yes"),
    ("3", "--step", "0", "--enable-motion", "--yes"),
    ("3", "--step", "nan", "--enable-motion", "--yes"),
    ("3", "--step", "0.1", "--enable-motion", "--yes", "--kp", "600"),
    ("3", "--step", "0.1", "--enable-motion", "--yes", "--keep"),
    ("3", "--step", "0.1", "--enable-motion", "--yes", "--compare", "soft", "--kp", "3"),
    ("3", "--step", "0.1", "--enable-motion", "--yes", "--profile", "nosuch"),
    ("3", "--step", "0.1", "--enable-motion", "--yes", "--plot", "out.gif"),
    ("3", "--step", "0.1", "--enable-motion", "--yes", "--duration", "0"),
])
def test_refused_with_exit_2_and_zero_frames(sim: Sim, recorder: Recorder,
                                             args: tuple[str, ...]) -> None:
    r = sim("tune", *args)
    assert r.exit_code == 2, (r.stdout, r.stderr)
    assert r.stderr.startswith("error:") and r.stderr.count("\n") == 1  # one line
    assert recorder.tool_frames() == []


def test_plot_without_matplotlib_names_the_extra(sim: Sim, recorder: Recorder,
                                                 monkeypatch: pytest.MonkeyPatch,
                                                 tmp_path: Path) -> None:
    """matplotlib not installed (an import of it fails): --plot (tune) and --plot-file
    (monitor) are exit 2 naming the extra to install, before anything is sent; the
    terminal chart and --csv need nothing more."""
    monkeypatch.setitem(sys.modules, "matplotlib", None)  # as if not installed
    out = tmp_path / "out.png"
    r = sim("tune", 3, "--step", "0.1", "--enable-motion", "--yes", "--plot", str(out))
    assert r.exit_code == 2, r.stderr
    assert r.stderr.count("\n") == 1 and 'pip install "tkcli[plot]"' in r.stderr
    r = sim("monitor", "3", "--duration", "0.1", "--plot-file", str(out))
    assert r.exit_code == 2 and 'pip install "tkcli[plot]"' in r.stderr
    assert recorder.tool_frames() == [] and not out.exists()
    _fast_heartbeat(sim)
    r = sim("tune", 3, "--step", "0.05", "--enable-motion", "--yes", "--duration", "0.1",
            "--csv", str(tmp_path / "s.csv"))
    assert r.exit_code == 0, r.stderr
    assert sim.node(3)["enable_count"] == 1


def test_without_enable_motion_the_message_says_so(sim: Sim, recorder: Recorder) -> None:
    r = sim("tune", "3", "--step", "0.1", "--yes")
    assert r.exit_code == 2
    assert "--enable-motion" in r.stderr
    r = sim("tune", "3", "--step", "0.1", "--enable-motion")
    assert r.exit_code == 2 and "--yes" in r.stderr
    assert recorder.tool_frames() == []
    assert sim.node(3)["enable_count"] == 0


def test_checks_that_need_the_node_write_nothing(sim: Sim, recorder: Recorder) -> None:
    """A fault, a target beyond ±π, τ_sat above the rated torque, an enabled drive: refused
    after the planning reads, before any write (no download, no NMT)."""
    sim.sim("inject", "3", "over-temperature")
    sim.set(2, "position=3.1")
    sim.set(5, "enabled=true", "controller=true")  # another master drives it
    cases = [(3, (), 8), (2, (), 2), (1, ("--tau-sat", "100"), 2), (5, (), 9)]
    for node, extra, code in cases:
        r = sim("tune", node, "--step", "0.1", "--enable-motion", "--yes", *extra)
        assert r.exit_code == code, (node, r.stderr)
        assert "nothing was written" in r.stderr
        assert recorder.downloads(node) == [] and recorder.nmt() == []
    assert [a["enable_count"] for a in sim.nodes()] == [0, 0, 0, 0, 1, 0]


def test_a_foreign_node_is_refused(sim: Sim, foreign: Foreign, recorder: Recorder) -> None:
    r = sim("tune", FOREIGN_ID, "--step", "0.1", "--enable-motion", "--yes")
    assert r.exit_code == 9
    assert "not a TK actuator" in r.stderr
    assert recorder.downloads(FOREIGN_ID) == [] and recorder.nmt() == []


def test_a_shared_id_is_refused(sim: Sim, recorder: Recorder) -> None:
    sim.sim("init", "--duplicate", "3")
    r = sim("tune", 3, "--step", "0.1", "--enable-motion", "--yes")
    assert r.exit_code == 9
    assert "answered by 2 devices" in r.stderr
    assert recorder.downloads(3) == [] and recorder.nmt() == []


def test_several_buses_one_at_a_time(two_buses: Sim,
                                     bus_recorders: dict[str, Recorder]) -> None:
    """tune moves one joint of one bus: `--bus arm,hand` is exit 2 with nothing sent;
    `--bus hand` moves node 3 of the hand and leaves node 3 of the arm alone."""
    r = two_buses.on("arm,hand")("tune", 3, "--step", "0.1", "--enable-motion", "--yes")
    assert r.exit_code == 2 and "one bus at a time" in r.stderr
    assert all(rec.tool_frames() == [] for rec in bus_recorders.values())
    r = two_buses.on("hand")("tune", 3, "--step", "0.05", "--enable-motion", "--yes",
                             "--duration", "0.1", "--json")
    assert r.exit_code == 0, r.stderr
    assert _doc(r)["runs"][0]["disabled"] is True
    assert bus_recorders["arm"].tool_frames() == []
    counts = {(a["bus"], a["node_id"]): a["enable_count"] for a in two_buses.nodes()}
    assert counts[("hand", 3)] == 1 and counts[("arm", 3)] == 0


def test_dry_run_lists_every_step_and_the_frames_sent_are_the_plans(
        sim: Sim, recorder: Recorder) -> None:
    """The dry run moves nothing and needs no --enable-motion; the frames a run sends are
    the plan's, in order, once the cyclic ones (θ_ref every cycle, the controlword every
    fifth) are folded into their POLL steps."""
    _fast_heartbeat(sim)
    dry = sim("tune", 3, "--step", "0.1", "--dry-run", "--json", "--kp", "30")
    assert dry.exit_code == 0, dry.stderr
    plan = dry.json
    check_schema(plan)
    assert recorder.downloads(3) == []
    texts = [s["text"] for s in plan["steps"]]
    assert any("Enable Operation" in t for t in texts)
    assert any("Quick Stop" in t for t in texts)
    assert any("every 2 ms for 1 s" in t for t in texts)
    recorder.clear()
    r = sim("tune", 3, "--step", "0.1", "--enable-motion", "--yes", "--kp", "30",
            "--duration", "0.2")
    assert r.exit_code == 0, r.stderr
    sent = _fold_cycles(recorder.sent())
    assert sent == plan_frames(plan, 3)
    assert plan_frames(plan)[0] == "000#0103" and plan_frames(plan)[-1] == "000#8003"


def _fold_cycles(sent: list[str]) -> list[str]:
    """The frames in order, without the repeats of the cyclic frames while the drive is
    enabled: a θ_ref equal to the last one written, a controlword 0x000F after the first."""
    enable, disables = "603#2B4060000F000000", ("603#2B40600007000000", "603#2B40600002000000",
                                                "603#2B40600000000000")
    out: list[str] = []
    enabled = False
    theta = None
    for f in sent:
        if enabled and (f == enable or (f.startswith("603#23122000") and f == theta)):
            continue
        if f == enable:
            enabled = True
        elif f in disables:
            enabled = False
        if f.startswith("603#23122000"):
            theta = f
        out.append(f)
    return out


# -- safety: every path ends disabled, everything put back -----------------------------------


def test_fault_mid_step_quick_stop_then_disable(sim: Sim) -> None:
    """`sim inject 3 over-current --after 1`: the fault latches 1 s into the session, while
    the joint moves (the step and the way back take 2 s; planning takes a fraction of one
    even on a busy machine); its EMCY ends the motion with a quick stop, then disable;
    exit 8 naming the fault; θ_ref, mode and NMT state put back."""
    _fast_heartbeat(sim)
    assert sim.sim("inject", "3", "over-current", "--after", "1").exit_code == 0
    r = sim("tune", 3, "--step", "0.1", "--enable-motion", "--yes", "--json")
    assert r.exit_code == 8, r.stderr
    assert "0x3000 Over-current" in r.stderr
    doc = _doc(r)
    (run,) = doc["runs"]
    assert run["ended"] in ("emcy", "fault")
    assert run["quick_stop"] is True and run["disabled"] is True
    assert run["fault"]["code"] == 0x3000
    assert 0 < run["sampling"]["samples"] < 1000  # cut short
    a = _as_before(sim, 3)
    assert a["drive_state"] == "fault"


def test_missed_sample_deadline_ends_the_motion(sim: Sim) -> None:
    """A node that answers in 40 ms, sampled at 100 Hz: its answers take longer than three
    sample periods (30 ms), a missed deadline once the drive is enabled: quick stop,
    disable (at the SDO timeout again), exit 4, everything put back."""
    _fast_heartbeat(sim)
    sim.set(3, "latency_ms=40")
    r = sim("tune", 3, "--step", "0.1", "--enable-motion", "--yes", "--json", "--rate", "100")
    assert r.exit_code == 4, r.stderr
    assert "missed the sample deadline" in r.stderr
    (run,) = _doc(r)["runs"]
    assert run["ended"] == "deadline" and run["quick_stop"] and run["disabled"]
    _as_before(sim, 3)


@pytest.mark.parametrize("via", ["sync", "sdo"])
def test_the_watchdog_is_fed_by_the_controlword_at_any_rate(sim: Sim, recorder: Recorder,
                                                            via: str) -> None:
    """At 10 Hz the controlword goes out every cycle (every fifth would be 500 ms apart, the
    whole fieldbus timeout; the sim counts only a controlword or an RPDO as a command,
    never θ_ref's SDO write, which also goes out every cycle): a motion of over twice the
    timeout latches no 0x5000.

    A machine that stalls the tool for the whole timeout (two busy loops and three other
    test workers on two cores) starves a real drive's watchdog too: such a run must still
    have sent a controlword in every cycle it ran, and is measured again (up to twice) on
    a fresh bench."""
    for attempt in range(3):
        if attempt:
            assert sim.sim("init").exit_code == 0
        _fast_heartbeat(sim)
        if via == "sdo":  # TPDO3 off: sampled over SDO
            assert sim("sdo", "write", "3", "0x1802:1", "0x80000383", "--type",
                       "u32").exit_code == 0
        recorder.clear()
        r = sim("tune", 3, "--step", "0.05", "--enable-motion", "--yes", "--json", "--rate",
                "10", "--duration", "0.6")
        keepalives = [f for f in recorder.downloads(3, 0x6040) if f[2][4:6] == b"\x0f\x00"]
        thetas = recorder.downloads(3, 0x2012)
        if r.exit_code == 8 and "0x5000" in r.stderr and attempt < 2:
            assert len(keepalives) >= len(thetas) - 1  # the tool kept to one per cycle
            continue
        break
    assert r.exit_code == 0, r.stderr
    (run,) = _doc(r)["runs"]
    assert run["sampling"]["via"] == via and run["ended"] == "completed"
    assert len(keepalives) >= run["sampling"]["samples"]  # one per cycle, and the enable
    assert len(thetas) >= run["sampling"]["samples"]  # θ_ref too
    a = _as_before(sim, 3)
    assert a["fault"] is None and a["history"] == []


def _tune_process(sim: Sim, *args: str, interface: tuple[str, ...] = ()) \
        -> subprocess.Popen[str]:
    bus = interface or ("-i", "sim", "-c", sim.channel)
    return subprocess.Popen([sys.executable, "-m", "tkcli", "--sim-state", str(sim.state),
                             *bus, "tune", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def _wait_for_line(proc: subprocess.Popen[str], pattern: str, timeout: float = 60) -> str:
    """Read the process's stderr until a line matches (the bound only keeps a broken
    process from hanging the test)."""
    assert proc.stderr is not None
    deadline = time.monotonic() + timeout
    seen = []
    while time.monotonic() < deadline:
        ready, _, _ = select.select([proc.stderr], [], [], 1.0)
        if not ready:
            if proc.poll() is not None:
                break
            continue
        line = proc.stderr.readline()
        if not line:
            break
        seen.append(line)
        if re.search(pattern, line):
            return line
    raise AssertionError(f"no line matching {pattern!r}; stderr so far: {''.join(seen)}")


def test_ctrl_c_mid_step_in_a_real_process(sim: Sim) -> None:
    """SIGINT while the joint moves: quick stop, disable, everything put back, exit 130
    with an account of what was done."""
    _fast_heartbeat(sim)
    proc = _tune_process(sim, "3", "--step", "0.1", "--enable-motion", "--yes",
                         "--duration", "10")
    try:
        _wait_for_line(proc, r"node 3: step \+0\.1 rad")
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 130, err
    assert "Traceback" not in err
    assert "tune interrupted; node 3: gain set 'present' interrupted" in err
    assert "quick stop, then disabled" in err and "put back: theta_ref, control_mode" in err
    _as_before(sim, 3)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _serve(sim: Sim) -> tuple[subprocess.Popen[str], str]:
    """`tkcli sim serve` in a process of its own on this test's state file, and its URL."""
    proc = subprocess.Popen([sys.executable, "-m", "tkcli", "--sim-state", str(sim.state),
                             "sim", "serve", "--port", "0"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None
        ready, _, _ = select.select([proc.stdout], [], [], 60)
        assert ready, "the server printed no URL"
        m = re.search(r"(ws://127\.0\.0\.1:\d+/)", proc.stdout.readline())
        assert m
    except BaseException:
        _end(proc, signal.SIGKILL)
        raise
    return proc, m.group(1)


def _end(proc: subprocess.Popen[str], how: signal.Signals) -> None:
    if proc.poll() is None:
        proc.send_signal(how)
    try:
        proc.communicate(timeout=30)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.communicate()


@pytest.fixture
def served(sim: Sim) -> Iterator[str]:
    """`tkcli sim serve` up for the test; its URL."""
    pytest.importorskip("can_remote")
    proc, url = _serve(sim)
    try:
        yield url
    finally:
        _end(proc, signal.SIGTERM)


def test_sigkill_mid_step_leaves_the_watchdog_to_disable(sim: Sim, served: str) -> None:
    """tune killed (SIGKILL) while the joint moves, `sim serve` up: no more commands, so
    after 500 ms the drive's fieldbus watchdog latches 0x5000 and the drive is off. The
    next `tune --recover` puts back θ_ref, mode and NMT state from the journal tune wrote
    before it enabled."""
    sim.set("1-6", "heartbeat=50")
    proc = _tune_process(sim, "3", "--step", "0.1", "--enable-motion", "--yes",
                         "--duration", "10", "--rate", "50",
                         interface=("-i", "remote", "-c", served))
    try:
        _wait_for_line(proc, r"node 3: step \+0\.1 rad")
        proc.send_signal(signal.SIGKILL)
        proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    a = _eventually(lambda: _latched(sim, 3))
    assert a["fault"]["code"] == 0x5000 and a["drive_state"] == "fault"
    assert a["enable_count"] == 1
    r = _recover(sim, served)
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    check_schema(doc)
    a = sim.node(3)
    assert a["ram"]["theta_ref"] == 0.0 and a["ram"]["control_mode"] == 8
    assert a["nmt_state"] == "pre-operational"


def test_bus_lost_mid_step_leaves_the_watchdog_as_the_backstop(sim: Sim) -> None:
    """The bus lost while the joint moves (`sim serve`, tune's adapter, killed): tune cannot
    reach the drive, says it is not confirmed disabled and that the fieldbus timeout is the
    backstop (exit 3), and keeps its journal. On the actuator time passes without a command
    (`sim advance 1`): its watchdog latches 0x5000 and the drive is off; `tune --recover`
    then puts θ_ref, mode and NMT state back."""
    pytest.importorskip("can_remote")
    sim.set("1-6", "heartbeat=50")
    server, url = _serve(sim)
    try:
        proc = _tune_process(sim, "3", "--step", "0.1", "--enable-motion", "--yes",
                             "--duration", "10", "--rate", "50", "--json",
                             interface=("-i", "remote", "-c", url))
        try:
            _wait_for_line(proc, r"node 3: step \+0\.1 rad")
            # the server has written the enabled drive to the state file (it writes every
            # 50 ms, later on a busy machine): what the actuator is when the bus goes
            _eventually(lambda: sim.node(3)["drive_state"] == "operation_enabled")
            _end(server, signal.SIGKILL)
            out, err = proc.communicate(timeout=60)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.communicate()
    finally:
        _end(server, signal.SIGKILL)
    assert proc.returncode == 3, err
    assert "Traceback" not in err
    assert "drive NOT confirmed disabled (its fieldbus timeout is the backstop)" in err
    doc = json.loads(out)
    check_schema(doc)
    assert doc["error"]["type"] == "bus"
    assert "not put back: theta_ref = 0, control_mode = position" in doc["error"]["message"]
    (run,) = _doc_of(doc)["runs"]
    assert run["ended"] == "bus_error" and run["disabled"] is False
    assert sim.sim("advance", "1").exit_code == 0
    a = sim.node(3)
    assert a["fault"]["code"] == 0x5000 and a["drive_state"] == "fault"
    assert a["enable_count"] == 1
    r = sim("tune", 3, "--recover", "--yes", "--json")
    assert r.exit_code == 0, r.stderr
    check_schema(r.json)
    a = sim.node(3)
    assert a["ram"]["theta_ref"] == 0.0 and a["ram"]["control_mode"] == 8
    assert a["nmt_state"] == "pre-operational" and a["enable_count"] == 1


def _doc_of(doc: dict[str, Any]) -> dict[str, Any]:
    result = doc["error"]["result"]
    check_schema(result)
    assert isinstance(result, dict)
    return result


def _recover(sim: Sim, url: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "tkcli", "--sim-state", str(sim.state),
                           "-i", "remote", "-c", url, "tune", "3", "--recover", "--yes",
                           "--json"], capture_output=True, text=True, timeout=120)


def _latched(sim: Sim, node: int) -> dict[str, Any] | None:
    a = sim.node(node)
    return a if a["fault"] is not None else None


def _eventually(check: Any, timeout: float = 60.0) -> Any:
    """Poll the state file until ``check`` returns something (the server writes it every
    50 ms); the bound only keeps a broken server from hanging the test."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        got = check()
        if got:
            return got
        time.sleep(0.1)
    raise AssertionError("the sim never got there")


def test_interrupted_library_call_through_the_stop_event(sim: Sim) -> None:
    """The library's Ctrl-C (the context's stop event) set as the step goes out: the same
    quick stop, disable and put-back; the Result says interrupted (exit 130)."""
    import threading

    from tkcli import api
    from tkcli.errors import Interrupted

    _fast_heartbeat(sim)
    stop = threading.Event()

    def events(event: Any) -> None:
        if event.kind == "motion" and "step" in event.text:
            stop.set()

    with api.connect("sim", sim.channel, sim_state=sim.state, events=events) as bus, \
            pytest.raises(Interrupted) as caught:
        bus.tune(3, 0.1, enable_motion=True, stop=stop)
    result = caught.value.result
    (run,) = result.runs
    assert run.ended == "interrupted" and run.stopped and run.disabled
    _as_before(sim, 3)


# -- on a terminal ---------------------------------------------------------------------------


def _on_a_terminal(sim: Sim, *args: str, answer: str = "", timeout: float = 120) \
        -> tuple[int, str]:
    """tkcli in a pseudo-terminal (stdin, stdout and stderr a TTY), typing ``answer`` once
    it asks; returns the exit code and everything it wrote."""
    import pty

    master, slave = pty.openpty()
    env = dict(os.environ, COLUMNS="120", LINES="60", TERM="xterm-256color")
    proc = subprocess.Popen([sys.executable, "-m", "tkcli", "--sim-state", str(sim.state),
                             "-i", "sim", "-c", sim.channel, *args], stdin=slave,
                            stdout=slave, stderr=slave, env=env, close_fds=True)
    os.close(slave)
    out = b""
    answered = not answer
    deadline = time.monotonic() + timeout
    try:
        while time.monotonic() < deadline:
            ready, _, _ = select.select([master], [], [], 0.5)
            if ready:
                try:
                    chunk = os.read(master, 65536)
                except OSError:  # the process closed its side
                    break
                if not chunk:
                    break
                out += chunk
                if not answered and b"[y/N]" in out:
                    os.write(master, answer.encode() + b"\n")
                    answered = True
            elif proc.poll() is not None:
                break
        code = proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        os.close(master)
    return code, out.decode("utf-8", "replace")


def test_on_a_terminal_it_asks_first_and_charts_the_response(sim: Sim) -> None:
    """A TTY: the question names joint, amplitude, gains and τ_sat; after "y" the metrics
    and a braille chart of θ_ref and θ."""
    _fast_heartbeat(sim)
    code, text = _on_a_terminal(sim, "tune", "3", "--step", "0.1", "--enable-motion",
                                "--duration", "0.3", "--kp", "60", "--kd", "1",
                                answer="y")
    assert code == 0, text
    assert "tune MOVES node 3 (TK-A80, serial" in text
    assert "step +0.1 rad from +0.0000 to +0.1000 rad" in text
    assert "kp 60 Nm/rad, kd 1 Nm·s/rad, tau_sat 80 Nm" in text
    assert "enable the drive of node 3 and move the joint?" in text
    assert any(0x2801 <= ord(ch) <= 0x28FF for ch in text), "no braille chart"
    assert "θ_ref" in text
    _as_before(sim, 3)


def test_on_a_terminal_no_is_nothing_written(sim: Sim) -> None:
    _fast_heartbeat(sim)
    code, text = _on_a_terminal(sim, "tune", "3", "--step", "0.1", "--enable-motion",
                                answer="n")
    assert code == 2, text
    assert "cancelled; nothing was changed" in text
    a = sim.node(3)
    assert a["enable_count"] == 0 and a["nmt_state"] == "pre-operational"
    assert a["ram"]["control_mode"] == 8


def test_monitor_plot_charts_live_on_a_terminal_and_writes_a_picture(
        sim: Sim, tmp_path: Path, plotting: None) -> None:
    """monitor --plot: the chosen signals as braille charts on a terminal; off a terminal
    it needs --plot-file (exit 2), which writes the picture at the end."""
    code, text = _on_a_terminal(sim, "monitor", "3,4", "--plot", "position,torque",
                                "--duration", "0.3", "--rate", "20")
    assert code == 0, text
    assert "position rad:" in text and "torque Nm:" in text
    assert any(0x2801 <= ord(ch) <= 0x28FF for ch in text) or "⠀" in text or "┤" in text
    r = sim("monitor", "3", "--plot", "position", "--duration", "0.1")
    assert r.exit_code == 2 and "--plot-file" in r.stderr
    r = sim("monitor", "3", "--plot", "speed", "--duration", "0.1")
    assert r.exit_code == 2 and "allowed: position, velocity, torque" in r.stderr
    png = tmp_path / "m.png"
    r = sim("monitor", "3,4", "--duration", "0.3", "--rate", "20", "--csv", "--plot-file",
            str(png), "--plot", "velocity")
    assert r.exit_code == 0, r.stderr
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


# -- how the samples come: SYNC + TPDO, or SDO -----------------------------------------------


def _syncs(recorder: Recorder) -> int:
    return sum(1 for f in recorder.frames if f[1] == 0x080 and f[2] == b"")


def test_sampled_by_sync_where_the_tpdos_carry_the_values(sim: Sim,
                                                         recorder: Recorder) -> None:
    """The shipped EDS maps statusword + position, velocity, torque to TPDO2-4 at every
    SYNC: tune sends one SYNC per cycle and reads no actual value over SDO."""
    _fast_heartbeat(sim)
    r = sim("tune", 3, "--step", "0.1", "--enable-motion", "--yes", "--json", "--duration",
            "0.2")
    assert r.exit_code == 0, r.stderr
    (run,) = _doc(r)["runs"]
    assert run["sampling"]["via"] == "sync"
    assert _syncs(recorder) >= run["sampling"]["samples"]
    uploads = [f for f in recorder.requests(3) if f[2][0] == 0x40]
    actual = [f for f in uploads if f[2][1:3] in (b"\x64\x60", b"\x6c\x60", b"\x77\x60")]
    assert len(actual) == 1  # the planning read of the present angle, nothing after it


def test_sampled_over_sdo_where_no_tpdo_carries_them(sim: Sim, recorder: Recorder) -> None:
    """TPDO3 (velocity) switched off on node 3 (COB-ID bit 31, in PRE-OPERATIONAL): the
    plan says why, and tune reads the values over SDO; it changes no PDO configuration."""
    _fast_heartbeat(sim)
    assert sim("sdo", "write", "3", "0x1802:1", "0x80000383", "--type", "u32").exit_code == 0
    dry = sim("tune", 3, "--step", "0.1", "--dry-run")
    assert "none, SDO (no TPDO sent at every SYNC carries velocity (0x606C))" in dry.stdout
    recorder.clear()
    r = sim("tune", 3, "--step", "0.1", "--enable-motion", "--yes", "--json", "--duration",
            "0.2")
    assert r.exit_code == 0, r.stderr
    (run,) = _doc(r)["runs"]
    assert run["sampling"]["via"] == "sdo"
    assert _syncs(recorder) == 0
    assert not recorder.downloads(3, 0x1802)
    with sim.link() as link:
        assert link.upload(3, 0x1802, 1) == bytes.fromhex("83030080")


def test_monitor_samples_by_sync_when_the_nodes_are_operational(sim: Sim,
                                                                recorder: Recorder) -> None:
    """monitor changes no NMT state: PRE-OPERATIONAL nodes are read over SDO (after one
    probe SYNC that nothing answers); OPERATIONAL ones by one SYNC per sample, the slow
    fields over SDO in turn; --sdo keeps to SDO."""
    r = sim("monitor", "1-3", "--duration", "0.3", "--rate", "50", "--json")
    assert r.exit_code == 0, r.stderr
    assert _syncs(recorder) <= 1
    assert sim("nmt", "start", "1-3", "--yes").exit_code == 0
    recorder.clear()
    r = sim("monitor", "1-3", "--duration", "0.3", "--rate", "50", "--json")
    assert r.exit_code == 0, r.stderr
    lines = [json.loads(x) for x in r.lines()]
    for doc in lines:
        check_schema(doc)
    assert _syncs(recorder) >= len(lines) + 1
    first = lines[-1]["nodes"][0]
    assert first["winding_temp_c"] is not None and first["control_mode"] == "position"
    assert first["position_rad"] == 0.0 and first["faulted"] is False
    recorder.clear()
    r = sim("monitor", "1-3", "--duration", "0.2", "--rate", "50", "--json", "--sdo")
    assert r.exit_code == 0 and _syncs(recorder) == 0
