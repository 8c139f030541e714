"""Property tests of the argument parsers: NODES, bitrates, objects, parameter values."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from tkcli.device.model import format_bitrate, load_model, parse_bitrate, parse_object_text
from tkcli.device.nodes import format_nodes, parse_nodes
from tkcli.errors import UsageError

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
