"""Every number from the user is finite and in range (DESIGN §7, issue 10).

click's FloatRange lets NaN through ("nan" compares false with both bounds); tkcli's
options go through one ParamType (``tkcli.cli.types.Finite``), parameter values through
the device model. Each case the issue observed, and the rest of the audit: exit 2, one
line naming the option and what is allowed, zero frames, the sim state untouched.
"""

from __future__ import annotations

import click
import pytest
from conftest import Recorder, Result, Sim, check_schema

from tkcli.cli.types import Finite, NodesType, NodeType, RateType

BAD = ("nan", "NaN", "inf", "-inf", "1e400", "1e308")
BAD_ARGUMENT = tuple(b for b in BAD if not b.startswith("-"))  # "-inf" alone reads as options

# (command args with {} for the bad number, what the message names)
OPTIONS = [
    (("monitor", "1", "--rate", "{}", "--duration", "1"), "--rate"),
    (("monitor", "1", "--duration", "{}"), "--duration"),
    (("faults", "1", "--watch", "--poll", "{}"), "--poll"),
    (("faults", "1", "--watch", "--duration", "{}"), "--duration"),
    (("faults", "all", "--clear", "--reset-timeout", "{}"), "--reset-timeout"),
    (("set-node-id", "1", "9", "--boot-timeout", "{}", "--yes"), "--boot-timeout"),
    (("set-baud", "all", "500k", "--boot-timeout", "{}", "--yes"), "--boot-timeout"),
    (("restore-defaults", "1", "--boot-timeout", "{}", "--yes"), "--boot-timeout"),
    (("nmt", "reset", "1", "--boot-timeout", "{}", "--yes"), "--boot-timeout"),
    (("status", "--listen", "{}"), "--listen"),
    (("--timeout", "{}", "get", "1", "kp"), "--timeout"),
]

VALUES = [
    (("set", "1", "kp={}"), "kp="),
    (("set-impedance", "1", "--kp", "{}"), "kp="),
    (("sdo", "write", "1", "0x2010", "{}", "--type", "f32"), "0x2010"),
]
# checks that need the node's identity (its model's range, the type of its dictionary) read
# it first (DESIGN §6, exit 2): still not one write
AFTER_IDENTITY = [
    (("set-impedance", "1", "--tau-sat", "{}"), "tau_sat="),
    (("sdo", "write", "1", "0x2010", "{}"), "kp="),
]

SIM = [
    (("sim", "advance", "{}"), "SECONDS"),
    (("sim", "inject", "1", "encoder", "--after", "{}"), "--after"),
    (("sim", "set", "1", "winding_temp={}"), "winding_temp="),
    (("sim", "set", "1", "latency_ms={}"), "latency_ms="),
    (("sim", "set", "1", "supply_voltage={}"), "supply_voltage="),
    (("sim", "set", "1", "kp={}"), "kp="),
]


def _fill(args: tuple[str, ...], bad: str) -> list[str]:
    return [a.replace("{}", bad) for a in args]


def _refused(r: Result, names: str) -> None:
    assert r.exit_code == 2, r.stderr
    assert names in r.stderr
    assert "allowed" in r.stderr or "does not fit" in r.stderr or "finite" in r.stderr
    assert r.stderr.count("\n") == 1


@pytest.mark.parametrize("bad", BAD)
@pytest.mark.parametrize(("args", "names"), OPTIONS,
                         ids=lambda a: " ".join(a) if isinstance(a, tuple) else None)
def test_non_finite_or_huge_option_is_exit_2_and_nothing_sent(
        sim: Sim, recorder: Recorder, args: tuple[str, ...], names: str, bad: str) -> None:
    """`monitor --rate nan` never ended, `faults --watch --poll nan` and `set-node-id
    --boot-timeout nan` did their job: now exit 2 before the bus is opened."""
    _refused(sim(*_fill(args, bad)), names)
    assert recorder.tool_frames() == []


@pytest.mark.parametrize("bad", BAD_ARGUMENT)
@pytest.mark.parametrize(("args", "names"), VALUES,
                         ids=lambda a: " ".join(a) if isinstance(a, tuple) else None)
def test_non_finite_or_huge_value_is_exit_2_and_nothing_sent(
        sim: Sim, recorder: Recorder, args: tuple[str, ...], names: str, bad: str) -> None:
    _refused(sim(*_fill(args, bad)), names)
    assert recorder.tool_frames() == []


@pytest.mark.parametrize("bad", ["nan", "inf", "1e400"])
def test_non_finite_f64_is_exit_2_and_nothing_sent(sim: Sim, recorder: Recorder,
                                                    bad: str) -> None:
    """A raw f64 takes 1e308, but never NaN or inf."""
    _refused(sim("sdo", "write", "1", "0x2010", bad, "--type", "f64"), "0x2010")
    assert recorder.tool_frames() == []


@pytest.mark.parametrize("bad", BAD_ARGUMENT)
@pytest.mark.parametrize(("args", "names"), AFTER_IDENTITY,
                         ids=lambda a: " ".join(a) if isinstance(a, tuple) else None)
def test_value_checked_against_the_node_is_exit_2_and_nothing_written(
        sim: Sim, recorder: Recorder, args: tuple[str, ...], names: str, bad: str) -> None:
    _refused(sim(*_fill(args, bad)), names)
    assert recorder.downloads() == []
    assert recorder.nmt() == []


@pytest.mark.parametrize("bad", BAD_ARGUMENT)
@pytest.mark.parametrize(("args", "names"), SIM,
                         ids=lambda a: " ".join(a) if isinstance(a, tuple) else None)
def test_non_finite_number_to_the_sim_is_exit_2_and_the_bench_unchanged(
        sim: Sim, args: tuple[str, ...], names: str, bad: str) -> None:
    """`sim advance nan` made simulated time NaN; `sim inject --after nan` latched at
    once: now exit 2 and the state file is byte for byte what it was."""
    assert sim.sim("init").exit_code == 0
    before = sim.state.read_bytes()
    r = sim.sim(*_fill(args, bad)[1:])
    assert r.exit_code == 2, r.stderr
    assert names in r.stderr
    assert sim.state.read_bytes() == before


def test_json_error_document_for_a_bad_number(sim: Sim) -> None:
    r = sim("--json", "monitor", "1", "--rate", "nan")
    assert r.exit_code == 2
    check_schema(r.json)
    assert r.json["error"]["type"] == "usage"


def test_env_var_numbers_go_through_the_same_type(sim: Sim, recorder: Recorder,
                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    """TKCLI_TIMEOUT=nan is refused like --timeout nan."""
    monkeypatch.setenv("TKCLI_TIMEOUT", "nan")
    r = sim("get", "1", "kp")
    assert r.exit_code == 2, r.stderr
    assert "--timeout" in r.stderr
    assert recorder.tool_frames() == []


def _every_parameter() -> list[tuple[str, click.Parameter]]:
    from tkcli.cli.main import cli

    out: list[tuple[str, click.Parameter]] = [("tkcli", p) for p in cli.params]

    def walk(group: click.Group, prefix: str) -> None:
        ctx = click.Context(group)
        for name in group.list_commands(ctx):
            cmd = group.get_command(ctx, name)
            assert cmd is not None
            out.extend((f"{prefix} {name}", p) for p in cmd.params)
            if isinstance(cmd, click.Group):
                walk(cmd, f"{prefix} {name}")

    walk(cli, "tkcli")
    return out


def test_every_number_option_goes_through_the_finite_type() -> None:
    """The audit as a test: no option or argument of any command uses click's FLOAT,
    FloatRange or an unbounded INT; numbers are Finite (or a bounded integer, a node ID,
    a bitrate of the table)."""
    allowed = (Finite, NodeType, NodesType, RateType)
    wrong = []
    for where, p in _every_parameter():
        t = p.type
        if isinstance(t, allowed):
            continue
        if isinstance(t, click.FloatRange) or t is click.FLOAT or \
                isinstance(t, click.types.FloatParamType):
            wrong.append(f"{where} {p.name}: {t!r}")
        elif isinstance(t, click.IntRange):
            if t.min is None or t.max is None:
                wrong.append(f"{where} {p.name}: unbounded {t!r}")
        elif isinstance(t, click.types.IntParamType):
            wrong.append(f"{where} {p.name}: unbounded {t!r}")
    assert wrong == []
