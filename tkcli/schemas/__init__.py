"""The JSON contract (DESIGN §6): one JSON Schema file per document, shipped here.

Every document carries ``"schema": "tkcli.<command>/<major>"``; the file of that name
(``<command>.json``) describes it. ``common.json`` holds the definitions every command
shares (node, serial, model, firmware, control mode, fault, temperatures, bus).
"""

from __future__ import annotations

import json
from functools import cache
from importlib import resources
from typing import Any

PACKAGE = "tkcli.schemas"


def names() -> list[str]:
    """The schema files (without ``.json``), ``common`` excluded."""
    base = resources.files(PACKAGE)
    return sorted(p.name[:-5] for p in base.iterdir()
                  if p.name.endswith(".json") and p.name != "common.json")


@cache
def load(name: str) -> dict[str, Any]:
    text = resources.files(PACKAGE).joinpath(f"{name}.json").read_text(encoding="utf-8")
    doc: dict[str, Any] = json.loads(text)
    return doc


def schema_name(doc: dict[str, Any]) -> str:
    """``tkcli.set-impedance/1`` -> ``set-impedance``."""
    tag = doc.get("schema")
    if not isinstance(tag, str) or not tag.startswith("tkcli.") or "/" not in tag:
        raise ValueError(f"no tkcli schema key in the document: {tag!r}")
    return tag[len("tkcli."):].split("/", 1)[0]


def validate(doc: dict[str, Any]) -> None:
    """Raise ``jsonschema.ValidationError`` unless ``doc`` fits the schema it names.

    Needs the ``jsonschema`` package (in the ``test`` extra)."""
    import jsonschema
    from referencing import Registry, Resource

    registry: Registry[Any] = Registry().with_resources(
        (f"{n}.json", Resource.from_contents(load(n)))
        for n in [*names(), "common"])
    schema = load(schema_name(doc))
    validator = jsonschema.Draft202012Validator(schema, registry=registry)
    validator.validate(doc)
