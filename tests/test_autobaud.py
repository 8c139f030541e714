"""-b auto and scan --all-bitrates (DESIGN §4): listen-only first at every rate, probes
only where listening found no error frames, every rate with nodes reported."""

from __future__ import annotations

from typing import Any

from conftest import Recorder, Sim, check_schema, invoke

TK_RATES = {1_000_000, 500_000, 250_000}


def _rates(doc: dict[str, Any]) -> dict[int, dict[str, Any]]:
    return {r["bitrate"]: r for r in doc["autobaud"]["rates"]}


def _listen_first(doc: dict[str, Any]) -> None:
    """Every rate was listened at; none was probed where listening saw error frames."""
    for r in doc["autobaud"]["rates"]:
        assert r["listened_s"] > 0
        if r["error_frames"]:
            assert not r["probed"] and r["answered"] == []


def test_b_auto_finds_a_500k_bench(sim: Sim) -> None:
    """A silent 500k bench (no heartbeats): listening hears nothing anywhere, so each rate
    is probed; only 500k answers, and the wrong rates met the nodes' error flags."""
    assert sim.sim("init", "--bitrate", "500k").exit_code == 0
    sim.set("1-6", "heartbeat=0")
    r = invoke("-i", "sim", "-c", sim.channel, "-b", "auto", "scan", "--json")
    assert r.exit_code == 0, r.stderr
    doc = r.json
    check_schema(doc)
    assert doc["autobaud"]["found"] == [500_000]
    assert [(n["node_id"], n["bitrate"]) for n in doc["nodes"]] == \
        [(n, 500_000) for n in range(1, 7)]
    _listen_first(doc)
    for rate, rep in _rates(doc).items():
        assert rep["probed"]
        if rate != 500_000:
            assert rep["probe_error_frames"] > 0 and rep["answered"] == []
    r = invoke("-i", "sim", "-c", sim.channel, "-b", "auto", "get", "3", "kp")
    assert r.exit_code == 0, r.stderr
    assert float(r.stdout) > 0
    assert "-b auto: using 500kbit/s" in r.stderr


def test_listen_only_is_honoured_no_frame_where_errors_were_heard(sim: Sim,
                                                                   recorder: Recorder) -> None:
    """Heartbeats at 1M: listening at every other rate sees error frames, so the tool sends
    nothing there (zero frames at 500k and 250k on the recorder); at 1M it heard valid
    frames first, then probed."""
    sim.set("1-6", "heartbeat=20")
    r = invoke("-i", "sim", "-c", sim.channel, "-b", "auto", "scan", "--json")
    assert r.exit_code == 0, r.stderr
    doc = r.json
    check_schema(doc)
    _listen_first(doc)
    rates = _rates(doc)
    assert rates[1_000_000]["frames"] > 0 and rates[1_000_000]["error_frames"] == 0
    assert rates[1_000_000]["heard"] == [1, 2, 3, 4, 5, 6]
    for rate, rep in rates.items():
        if rate != 1_000_000:
            assert rep["error_frames"] > 0 and not rep["probed"]
    sent = recorder.tool_frames()
    assert sent and {rate for rate, _, _ in sent} == {1_000_000}


def test_all_bitrates_reports_every_rate_with_nodes(sim: Sim) -> None:
    """Node 4 at 500k, the others at 1M (no heartbeats, so listening is clean and both
    rates are probed): both found, each node with its rate; a command other than scan
    refuses to guess between them (exit 2)."""
    sim.set("1-6", "heartbeat=0")
    sim.set(4, "baud=1")
    r = sim("scan", "--all-bitrates", "--json")
    assert r.exit_code == 0, r.stderr
    doc = r.json
    check_schema(doc)
    assert sorted(doc["autobaud"]["found"]) == [500_000, 1_000_000]
    got = {(n["node_id"], n["bitrate"]) for n in doc["nodes"]}
    assert got == {(1, 10**6), (2, 10**6), (3, 10**6), (4, 500_000), (5, 10**6), (6, 10**6)}
    assert {b["bitrate"]: b["nodes"] for b in doc["bitrates"]} == \
        {1_000_000: [1, 2, 3, 5, 6], 500_000: [4]}
    _listen_first(doc)
    human = sim("scan", "--all-bitrates")
    assert human.exit_code == 0
    assert "500k" in human.stdout and "bitrate" in human.stdout
    r = invoke("-i", "sim", "-c", sim.channel, "-b", "auto", "get", "3", "kp")
    assert r.exit_code == 2
    assert "more than one bitrate" in r.stderr and "-b" in r.stderr


def test_nothing_at_any_rate_exits_4(sim: Sim) -> None:
    sim.set("1-6", "powered=false")
    r = invoke("-i", "sim", "-c", sim.channel, "-b", "auto", "scan", "--json")
    assert r.exit_code == 4
    check_schema(r.json)
    assert "no node heard or answered" in r.json["error"]["message"]


def test_b_auto_refused_where_python_can_has_no_listen_only(sim: Sim) -> None:
    """socketcan and python-can's virtual bus: no listen-only mode through python-can, so
    tkcli refuses to guess (exit 2 naming the interface) and opens nothing."""
    for iface in ("socketcan", "virtual"):
        r = invoke("-i", iface, "-c", "nonexistent0", "-b", "auto", "scan")
        assert r.exit_code == 2, r.stderr
        assert f"'{iface}'" in r.stderr and "-b" in r.stderr
        r = invoke("-i", iface, "-c", "nonexistent0", "scan", "--all-bitrates")
        assert r.exit_code == 2


def test_bad_bitrate_text_is_still_exit_2(sim: Sim, recorder: Recorder) -> None:
    r = invoke("-i", "sim", "-c", sim.channel, "-b", "automatic", "scan")
    assert r.exit_code == 2
    assert recorder.tool_frames() == []
