"""The JSON contract (DESIGN §6): the schema files shipped in tkcli/schemas are valid JSON
Schema (Draft 2020-12), named after their document, resolvable, and fit what the commands
print."""

from __future__ import annotations

import json
from collections.abc import Iterator
from importlib import resources
from typing import Any

import jsonschema
import pytest
from conftest import Sim, check_schema, invoke
from referencing import Registry, Resource

from tkcli.cli.main import COMMANDS
from tkcli.schemas import load, names

FILES = sorted(p.name for p in resources.files("tkcli.schemas").iterdir()
               if p.name.endswith(".json"))
DRAFT = "https://json-schema.org/draft/2020-12/schema"
SHARED = {"common", "error", "plan", "buses"}  # not one command's: every command's
# faults: the --clear and --watch documents; trace: --stats; tune: --recover
GROUPS = ("sim", "sdo", "faults", "backups", "lss", "trace", "export", "tune")


def _refs(node: Any) -> Iterator[str]:
    if isinstance(node, dict):
        for key, value in node.items():
            if key == "$ref" and isinstance(value, str):
                yield value
            else:
                yield from _refs(value)
    elif isinstance(node, list):
        for item in node:
            yield from _refs(item)


def _registry() -> Registry[Any]:
    return Registry().with_resources(
        (f"{n}.json", Resource.from_contents(load(n))) for n in [*names(), "common"])


@pytest.mark.parametrize("file", FILES)
def test_file_is_valid_draft_2020_12(file: str) -> None:
    """Each file is JSON, declares Draft 2020-12 and is a valid schema of that draft."""
    text = resources.files("tkcli.schemas").joinpath(file).read_text(encoding="utf-8")
    doc = json.loads(text)
    assert doc.get("$schema") == DRAFT
    jsonschema.Draft202012Validator.check_schema(doc)


@pytest.mark.parametrize("file", FILES)
def test_id_is_the_file_name_and_schema_const_matches(file: str) -> None:
    """`$id` is the file name; a document's `schema` const is tkcli.<file name>/<major>."""
    name = file.removesuffix(".json")
    doc = load(name)
    assert doc["$id"] == file
    if name == "common":
        assert "properties" not in doc and doc["$defs"]
        return
    const = doc.get("properties", {}).get("schema", {}).get("const")
    assert const is not None, f"{file}: no properties.schema.const"
    assert const.startswith(f"tkcli.{name}/") and const.rsplit("/", 1)[1].isdigit()


@pytest.mark.parametrize("file", FILES)
def test_every_ref_resolves(file: str) -> None:
    """Every $ref points at a file of the package and a definition that exists."""
    name = file.removesuffix(".json")
    resolver = _registry().resolver(base_uri=file)
    refs = sorted(set(_refs(load(name))))
    for ref in refs:
        resolved = resolver.lookup(ref)
        assert isinstance(resolved.contents, dict), ref


def test_every_file_belongs_to_a_command() -> None:
    """A file is a shared document (common, error, plan), a command's, or a subcommand's
    (sim-status: `sim status`)."""
    strays = [n for n in names() if n not in SHARED and n not in COMMANDS
              and not any(n.startswith(f"{g}-") for g in GROUPS)]
    assert strays == []


@pytest.mark.parametrize("name", [n for n in names() if n.startswith("sim-")] + ["completion"])
def test_sim_and_completion_keys_are_described(name: str) -> None:
    """Each top-level key of the sim and completion documents says what it means (the man
    pages print it)."""
    from tkcli.cli.manpages import json_keys

    undescribed = [k for k, text, _ in json_keys(name)
                   if not text or text in ("string", "boolean", "number", "integer")]
    assert undescribed == []


def test_validation_rejects_a_document_that_does_not_fit() -> None:
    """The schemas are strict enough to catch a changed contract: a missing key, a key
    renamed, a code given as text."""
    doc = invoke("sim", "status", "--json").json
    check_schema(doc)
    broken = json.loads(json.dumps(doc))
    del broken["actuators"][0]["serial"]
    with pytest.raises(jsonschema.ValidationError):
        check_schema(broken)
    renamed = json.loads(json.dumps(doc))
    renamed["actuators"][0]["winding_temp"] = renamed["actuators"][0].pop("winding_temp_c")
    with pytest.raises(jsonschema.ValidationError):
        check_schema(renamed)
    texty = json.loads(json.dumps(doc))
    texty["actuators"][0]["node_id"] = "3"
    with pytest.raises(jsonschema.ValidationError):
        check_schema(texty)
    with pytest.raises(ValueError, match="no tkcli schema key"):
        check_schema({"nodes": []})


@pytest.mark.parametrize("args", [
    ("sim", "status"),
    ("completion", "zsh"),
    ("set", "3", "kp=35"),
    ("set", "3", "kp=35", "--dry-run"),
    ("set-impedance", "1-2", "--kp", "30", "--yes"),
    ("mode", "3"),
    ("mode", "3", "torque"),
    ("save", "3"),
    ("set", "3", "kp=600"),  # usage: the error document
    ("--timeout", "0.05", "mode", "9"),  # no response: the error document
], ids=lambda a: " ".join(a))
def test_one_command_of_every_kind_fits_its_schema(sim: Sim, args: tuple[str, ...]) -> None:
    """A read, a write, a dry run, a save, a sim document, completion and the error
    documents, each with --json against the sim: each fits the schema it names."""
    r = sim(*args, "--json") if args[0] not in ("sim", "completion") else \
        invoke(*args, "--json")
    doc = r.json  # exactly one document on stdout, success or not
    check_schema(doc)
    result = doc.get("error", {}).get("result") if isinstance(doc.get("error"), dict) else None
    if result is not None:
        check_schema(result)
