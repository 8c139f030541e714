"""Property tests of the parsers: NODES, bitrates, objects, parameter values, sim settings,
number options, the sim state file."""

from __future__ import annotations

import json
import math

import click
import pytest
from hypothesis import given
from hypothesis import strategies as st

from tkcli.cli.types import Finite
from tkcli.device.model import format_bitrate, load_model, parse_bitrate, parse_object_text
from tkcli.device.nodes import format_nodes, parse_nodes
from tkcli.errors import UsageError
from tkcli.sim.control import parse_setting
from tkcli.sim.knobs import KNOBS, SAVED
from tkcli.sim.state import BenchState, new_bench

MODEL = load_model()


@given(st.sets(st.integers(1, 127), min_size=1))
def test_nodes_round_trip(ids: set[int]) -> None:
    """format_nodes then parse_nodes gives back the same sorted IDs."""
    assert parse_nodes(format_nodes(sorted(ids))) == sorted(ids)


@given(st.text(max_size=12))
def test_nodes_parser_never_crashes(text: str) -> None:
    """Any text is either a valid node list or a UsageError, never another exception."""
    try:
        ids = parse_nodes(text)
    except UsageError:
        return
    assert ids is None or all(1 <= i <= 127 for i in ids)


@given(st.sampled_from([250_000, 500_000, 1_000_000, 125_000, 800_000]))
def test_bitrate_round_trip(rate: int) -> None:
    """Every bitrate survives format (250k, 1M) and parse."""
    assert parse_bitrate(format_bitrate(rate)) == rate
    assert parse_bitrate(str(rate)) == rate


@given(st.integers(0, 0xFFFF), st.integers(0, 0xFF))
def test_object_text_round_trip(index: int, sub: int) -> None:
    """0xIIII:S and IIIIsubS name the same object."""
    assert parse_object_text(f"0x{index:04X}:{sub}") == (index, sub)
    assert parse_object_text(f"{index:04X}sub{sub:X}") == (index, sub)


@given(st.floats(allow_nan=True, allow_infinity=True))
def test_kp_values_in_range_or_refused(value: float) -> None:
    """A Kp value is accepted exactly when it is finite and within 0-500."""
    kp = MODEL.param("kp")
    ok = math.isfinite(value) and 0 <= value <= 500
    if ok:
        assert MODEL.parse_value(kp, repr(value)) == value
    else:
        with pytest.raises(UsageError, match="allowed: 0 to 500 Nm/rad"):
            MODEL.parse_value(kp, repr(value))


@pytest.mark.parametrize("text", ["250k", "500K", "1M", "1m", "0", "1", "2", "250000"])
def test_baud_index_spellings(text: str) -> None:
    """The baud table accepts names, rates and indices."""
    assert MODEL.baud_index(text) in (0, 1, 2)


@pytest.mark.parametrize("text", ["3", "125k", "fast", ""])
def test_baud_index_refused(text: str) -> None:
    """Anything else names what is allowed."""
    with pytest.raises(UsageError, match="allowed: 250k"):
        MODEL.baud_index(text)


# -- sim set, the number options, the sim state file -----------------------------------------


@given(st.sampled_from(sorted(KNOBS) + list(SAVED)), st.text(max_size=12))
def test_sim_setting_parser_never_crashes(key: str, text: str) -> None:
    """Any `sim set key=text` is a validated setting or a UsageError, nothing else."""
    try:
        name, value = parse_setting(MODEL, f"{key}={text}")
    except UsageError:
        return
    assert name == key
    assert isinstance(value, (bool, str)) or math.isfinite(value)


@given(st.sampled_from([k for k, v in KNOBS.items() if v.kind == "float"]),
       st.floats(allow_nan=True, allow_infinity=True))
def test_float_knobs_in_range_or_refused(key: str, value: float) -> None:
    """A number knob takes exactly the finite values of its range."""
    knob = KNOBS[key]
    if math.isfinite(value) and knob.lo <= value <= knob.hi:
        assert parse_setting(MODEL, f"{key}={value!r}") == (key, value)
    else:
        with pytest.raises(UsageError, match=f"allowed: {knob.lo:g} to {knob.hi:g}"):
            parse_setting(MODEL, f"{key}={value!r}")


@given(st.sampled_from([k for k, v in KNOBS.items() if v.kind == "bool"]),
       st.sampled_from(["true", "FALSE", "on", "off", "1", "0", "yes", "no"]))
def test_bool_knob_spellings(key: str, text: str) -> None:
    _, value = parse_setting(MODEL, f"{key}={text}")
    assert value is (text.lower() in ("true", "on", "1", "yes"))


@given(st.floats(allow_nan=True, allow_infinity=True))
def test_finite_option_type_refuses_nan_and_inf(value: float) -> None:
    """The number type of options (sim advance, --after, --timeout) takes exactly the
    finite values of its range: click's FloatRange would let NaN through."""
    kind = Finite(0, 3600, unit="s")
    if math.isfinite(value) and 0 <= value <= 3600:
        assert kind.convert(repr(value), None, None) == value
    else:
        with pytest.raises(click.BadParameter, match="allowed: 0 to 3600 s"):
            kind.convert(repr(value), None, None)


@given(st.floats(-40, 200), st.sampled_from([True, False, "on-reset"]),
       st.sampled_from([True, False, "silent"]), st.integers(0, 0xFFFF))
def test_sim_state_round_trip(temp: float, mute: bool | str, save: bool | str,
                              fault: int) -> None:
    """A bench written to its file reads back the same."""
    bench = new_bench(MODEL, [1, 2])
    a = bench.actuators[1]
    a.winding_temp, a.mute, a.refuse_next_save, a.fault = temp, mute, save, fault
    again = BenchState.from_dict(json.loads(json.dumps(bench.to_dict())))
    assert again == bench
