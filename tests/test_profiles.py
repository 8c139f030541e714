"""Gain profiles and bus files (DESIGN §9): loading, validation, round trips (issue 5)."""

from __future__ import annotations

import os
import string
from collections.abc import Callable
from pathlib import Path

import pytest
from conftest import Recorder, Sim, check_schema
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tkcli.device.codec import real32
from tkcli.device.model import load_model
from tkcli.errors import ProfileError
from tkcli.ops import profiles as P

MODEL = load_model()
GOOD_BUS = """\
format: tkcli-bus
version: 1
nodes:
  3:
    mode: impedance
    impedance:
      kp: 30.0
"""


def write(tmp_path: Path, name: str, text: str) -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


# -- built-in profiles ---------------------------------------------------------------------


@pytest.mark.parametrize("name", ["soft", "default", "stiff"])
def test_builtin_gain_profiles_load_by_name(name: str) -> None:
    """soft, default and stiff are found by name in the package and hold valid gains."""
    prof = P.load_gain_profile(name, MODEL)
    assert prof.name == name
    assert set(prof.values) <= set(P.GAIN_KEYS) and prof.values
    assert prof.description


def test_builtin_profiles_are_ordered_soft_to_stiff() -> None:
    """Stiffness rises from soft over default to stiff; default is the firmware's 20/1.5."""
    kp = [P.load_gain_profile(n, MODEL).values["kp"] for n in ("soft", "default", "stiff")]
    assert kp[0] < kp[1] < kp[2]
    assert P.load_gain_profile("default", MODEL).values == {"kp": 20.0, "kd": 1.5}


def test_unknown_profile_name_lists_the_builtins() -> None:
    """A name that is neither built in nor a file is a ProfileError listing the built-ins."""
    with pytest.raises(ProfileError) as exc:
        P.load_gain_profile("squishy", MODEL)
    assert "soft" in exc.value.message and "stiff" in exc.value.message
    assert exc.value.exit_code == 2


def test_gain_profile_from_a_file_path(tmp_path: Path) -> None:
    """A path loads a user's gain profile file; a subset of the gains is fine."""
    path = write(tmp_path, "mine.yaml", "format: tkcli-gains\nversion: 1\nname: mine\n"
                                        "impedance:\n  kd: 2.5\n")
    prof = P.load_gain_profile(str(path), MODEL)
    assert prof.name == "mine" and prof.values == {"kd": 2.5}


def test_example_arm_bus_file_is_valid() -> None:
    """profiles/arm-6dof.yaml is a bus file for nodes 1-6 within every model's range."""
    bus = P.load_file("arm-6dof", MODEL)
    assert isinstance(bus, P.BusFile)
    assert sorted(bus.nodes) == [1, 2, 3, 4, 5, 6]
    assert all(s.mode == MODEL.modes["impedance"] for s in bus.nodes.values())
    assert all(s.impedance["tau_sat"] <= 40 for n, s in bus.nodes.items() if n >= 4)


# -- errors naming file, line and key --------------------------------------------------------

BAD_FILES = [
    ("unknown key", GOOD_BUS.replace("      kp: 30.0", "      kq: 30.0"), 7,
     "nodes.3.impedance.kq", "unknown key"),
    ("wrong type", GOOD_BUS.replace("kp: 30.0", "kp: stiff"), 7,
     "nodes.3.impedance.kp", "expected a number"),
    ("out of range", GOOD_BUS.replace("kp: 30.0", "kp: 900"), 7,
     "nodes.3.impedance.kp", "allowed: 0 to 500"),
    ("NaN", GOOD_BUS.replace("kp: 30.0", "kp: .nan"), 7,
     "nodes.3.impedance.kp", "not a finite number"),
    ("bad mode", GOOD_BUS.replace("mode: impedance", "mode: wobble"), 5,
     "nodes.3.mode", "not a control mode"),
    ("unknown node key", GOOD_BUS.replace("    mode: impedance", "    gain: 3"), 5,
     "nodes.3.gain", "unknown key"),
    ("node out of range", GOOD_BUS.replace("  3:", "  200:"), 4, "nodes.200", "1 to 127"),
    ("bad baud", GOOD_BUS.replace("    mode: impedance", "    baud: 2M"), 5,
     "nodes.3.baud", "unsupported bitrate"),
    ("broken YAML", GOOD_BUS.replace("kp: 30.0", "kp: [30.0"), 8, "kp", "not valid YAML"),
    ("duplicate key", GOOD_BUS + "    mode: torque\n", 8, "nodes.3.mode", "duplicate"),
    ("wrong format", GOOD_BUS.replace("tkcli-bus", "tkcli-bananas"), 1, "format", "expected"),
    ("bad version", GOOD_BUS.replace("version: 1", "version: 7"), 2, "version",
     "not supported"),
    ("python tag", GOOD_BUS.replace("kp: 30.0", "kp: !!python/name:os.system x"),
     7, "nodes.3.impedance.kp", "unreadable value"),
]


@pytest.mark.parametrize(("text", "line", "key", "words"),
                         [b[1:] for b in BAD_FILES], ids=[b[0] for b in BAD_FILES])
def test_bad_bus_file_exits_2_naming_file_line_key_and_sends_nothing(
        sim: Sim, recorder: Recorder, text: str, line: int, key: str, words: str) -> None:
    """apply and diff of a bad file: exit 2, one line naming file, line and key; no frame."""
    write(Path.cwd(), "bad.yaml", text)
    for args in (("apply", "bad.yaml", "--yes"), ("diff", "bad.yaml")):
        r = sim(*args)
        assert r.exit_code == 2, r.stderr
        assert r.stderr.count("\n") == 1
        assert f"bad.yaml, line {line}: key '{key}'" in r.stderr
        assert words in r.stderr
    assert recorder.tool_frames() == []


@pytest.mark.parametrize(("text", "line", "key"), [
    ("format: tkcli-gains\nversion: 1\nname: x\nimpedance:\n  kp: -1\n", 5, "impedance.kp"),
    ("format: tkcli-gains\nversion: 1\nname: x\nimpedance:\n  kd: '2'\n", 5, "impedance.kd"),
    ("format: tkcli-gains\nversion: 1\nname: x\nimpedance:\n  theta_ref: 4\n", 5,
     "impedance.theta_ref"),
    ("format: tkcli-gains\nversion: 1\nname: x\ncolour: red\nimpedance:\n  kp: 1\n", 4,
     "colour"),
    ("format: tkcli-gains\nversion: 1\nname: x\nimpedance:\n  kp: true\n", 5, "impedance.kp"),
    ("format: tkcli-gains\nversion: 1\nname: x\nimpedance: {}\n", 4, "impedance"),
])
def test_bad_gain_profile_names_line_and_key(sim: Sim, recorder: Recorder, text: str,
                                             line: int, key: str) -> None:
    """A bad gain profile given to apply: exit 2 naming file, line and key; zero frames."""
    write(Path.cwd(), "g.yaml", text)
    r = sim("apply", "g.yaml", "--nodes", "3")
    assert r.exit_code == 2
    assert f"g.yaml, line {line}: key '{key}'" in r.stderr
    assert recorder.tool_frames() == []


def test_error_details_in_json(sim: Sim) -> None:
    """--json: the error document carries file, line and key as fields."""
    write(Path.cwd(), "bad.yaml", GOOD_BUS.replace("kp: 30.0", "kp: 900"))
    r = sim("diff", "bad.yaml", "--json")
    assert r.exit_code == 2
    check_schema(r.json)
    err = r.json["error"]
    assert err["type"] == "profile"
    assert (err["file"], err["line"], err["key"]) == ("bad.yaml", 7, "nodes.3.impedance.kp")


def test_missing_file_and_empty_file_exit_2(sim: Sim, recorder: Recorder) -> None:
    """A file that is not there, or is empty, is exit 2 and nothing is sent."""
    assert "no such file" in sim("diff", "gone.yaml").stderr
    write(Path.cwd(), "empty.yaml", "")
    r = sim("apply", "empty.yaml", "--yes")
    assert r.exit_code == 2 and "empty" in r.stderr
    assert recorder.tool_frames() == []


@pytest.mark.parametrize("make, words", [
    (lambda p: p.mkdir(), "is a directory"),
    (os.mkfifo, "not a regular file"),
    (lambda p: p.write_bytes(b"format: tkcli-bus\n" + b"#" * (4 * 1024 * 1024)),
     "larger than 4 MiB"),
    (lambda p: p.write_bytes(b"format: tkcli-bus\nversion: 1\ncomment: \xff\n"),
     "not UTF-8"),
], ids=["directory", "fifo", "too large", "not utf-8"])
def test_only_regular_text_files_up_to_4_mib_are_read(
        sim: Sim, recorder: Recorder, make: Callable[[Path], object], words: str) -> None:
    """DESIGN §7: a FIFO (which would block), a directory, a huge or binary file: exit 2,
    one line naming the file, nothing sent."""
    path = Path.cwd() / "odd.yaml"
    make(path)
    for args in (("apply", "odd.yaml", "--yes"), ("diff", "odd.yaml")):
        r = sim(*args)
        assert r.exit_code == 2, r.stderr
        assert r.stderr.count("\n") == 1
        assert "odd.yaml" in r.stderr and words in r.stderr
    assert recorder.tool_frames() == []


def test_tau_sat_above_rated_torque_is_refused_before_any_write(
        sim: Sim, recorder: Recorder) -> None:
    """tau_sat 60 Nm on node 4 (TK-A40, 40 Nm rated): exit 2 naming line and key, only reads."""
    write(Path.cwd(), "t.yaml", "format: tkcli-bus\nversion: 1\nnodes:\n  4:\n"
                                "    impedance:\n      tau_sat: 60\n")
    r = sim("apply", "t.yaml", "--yes")
    assert r.exit_code == 2
    assert "t.yaml, line 6: key 'nodes.4.impedance.tau_sat'" in r.stderr
    assert "rated torque" in r.stderr and "40 Nm" in r.stderr
    downloads = [f for f in recorder.tool_frames() if f[1] != 0 and f[2][0] & 0xE0 == 0x20]
    assert downloads == []
    # the same value is fine on node 1 (TK-A80, 80 Nm)
    write(Path.cwd(), "t1.yaml", "format: tkcli-bus\nversion: 1\nnodes:\n  1:\n"
                                 "    impedance:\n      tau_sat: 60\n")
    assert sim("apply", "t1.yaml").exit_code == 0


# -- round trips (hypothesis) ----------------------------------------------------------------


def _in(name: str) -> st.SearchStrategy[float]:
    p = MODEL.param(name)
    assert p.minimum is not None and p.maximum is not None
    return st.floats(min_value=p.minimum, max_value=p.maximum, allow_nan=False)


GAINS = st.fixed_dictionaries({}, optional={k: _in(k) for k in P.GAIN_KEYS}).filter(bool)
TEXT = st.text(alphabet=string.ascii_letters + string.digits + " -_.:'\"#é", min_size=1,
               max_size=30).filter(lambda s: s.strip() == s and s != "")


@settings(max_examples=60, deadline=None)
@given(name=TEXT, description=st.none() | TEXT, values=GAINS)
def test_gain_profile_round_trip(name: str, description: str | None,
                                 values: dict[str, float]) -> None:
    """Any valid gain profile written by tkcli loads back to the same values."""
    prof = P.GainProfile(name, values, description)
    text = P.to_yaml(P.gain_document(prof))
    back = P.parse_gain_profile(text, "rt.yaml", MODEL)
    assert (back.name, back.values, back.description) == (name, values, description)


Spec = tuple[int | None, int | None, int | None, int | None, dict[str, float]]
NODE_SPEC: st.SearchStrategy[Spec] = st.builds(
    lambda serial, baud, mode, hb, imp: (serial, baud, mode, hb, imp),
    st.none() | st.integers(0, 0xFFFFFFFF), st.none() | st.sampled_from([0, 1, 2]),
    st.none() | st.sampled_from(sorted(MODEL.mode_names)),
    st.none() | st.integers(0, 65535), st.just({}) | GAINS)


@settings(max_examples=40, deadline=None,
          suppress_health_check=[HealthCheck.too_slow])
@given(nodes=st.dictionaries(st.integers(1, 127), NODE_SPEC, min_size=1, max_size=8),
       comment=st.none() | TEXT)
def test_bus_file_round_trip(nodes: dict[int, Spec], comment: str | None) -> None:
    """Any valid bus file written by tkcli loads back to the same node specs."""
    specs = {}
    for nid, (serial, baud, mode, hb, imp) in nodes.items():
        specs[nid] = P.NodeSpec(nid, serial, baud, mode, hb, dict(imp))
    bus = P.BusFile("rt.yaml", specs, comment)
    text = P.to_yaml(P.bus_file_document(bus, MODEL))
    back = P.parse_bus_file(text, "rt.yaml", MODEL)
    assert back.nodes == dict(sorted(specs.items()))
    assert back.comment == comment


@settings(max_examples=30, deadline=None)
@given(value=st.floats(width=32, allow_nan=False, allow_infinity=False))
def test_real32_tidy_is_the_same_float32(value: float) -> None:
    """Dumped REAL32 values are short decimals that encode to the very same float32 bits."""
    import struct

    tidy = real32(value)
    assert struct.pack("<f", tidy) == struct.pack("<f", value)
    assert len(repr(tidy)) <= max(len(repr(value)), 16)


def test_gain_profile_tau_sat_checked_per_node_model(sim: Sim, recorder: Recorder) -> None:
    """A gain profile with tau_sat 60 fits node 1 (80 Nm) but not node 5 (40 Nm): exit 2."""
    write(Path.cwd(), "g.yaml", "format: tkcli-gains\nversion: 1\nname: strong\n"
                                "impedance:\n  tau_sat: 60\n")
    r = sim("apply", "g.yaml", "--nodes", "1,5", "--yes")
    assert r.exit_code == 2
    assert "g.yaml, line 5: key 'impedance.tau_sat'" in r.stderr and "node 5" in r.stderr
    assert [f for f in recorder.tool_frames() if f[2][0] & 0xE0 == 0x20] == []
    assert sim("apply", "g.yaml", "--nodes", "1").exit_code == 0
