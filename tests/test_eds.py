"""The EDS reader (tkcli/device/eds.py): what configparser reads, faster, with the line of
anything it cannot read."""

from __future__ import annotations

import configparser
from pathlib import Path

import pytest
from conftest import DATA

from tkcli.device.eds import sections
from tkcli.device.model import load_model


def _configparser(text: str) -> dict[str, dict[str, str]]:
    parser = configparser.RawConfigParser(inline_comment_prefixes=(";",))
    parser.optionxform = str  # type: ignore[assignment,method-assign]
    parser.read_string(text)
    return {name: dict(parser[name]) for name in parser.sections()}


@pytest.mark.parametrize("path", [Path(load_model().eds_path), DATA / "foreign-collide.eds"],
                         ids=["tk", "foreign"])
def test_sections_are_what_configparser_reads(path: Path) -> None:
    text = path.read_text(encoding="utf-8")
    assert sections(text) == _configparser(text)


@pytest.mark.parametrize(("text", "expected"), [
    ("[1000]\nDataType\n", "line 2: 'DataType' is not KEY=VALUE in a section"),
    ("DataType=0x7\n", "line 1: 'DataType=0x7' is not KEY=VALUE in a section"),
    ("[1000\nA=1\n", "line 1: '[1000' is not a section header"),
    ("[1000]\nA=1\n[1000]\n", "line 3: section [1000] appears twice"),
    ("[1000]\nA=1\nA=2\n", "line 3: A appears twice in its section"),
])
def test_what_it_cannot_read_names_the_line(text: str, expected: str) -> None:
    with pytest.raises(ValueError, match=expected.replace("[", r"\[")):
        sections(text)


def test_comments_and_inline_comments() -> None:
    text = "; a comment\n[1000]\nParameterName=Device type ; the CiA 301 one\nA=x;y\n"
    assert sections(text) == {"1000": {"ParameterName": "Device type", "A": "x;y"}}
