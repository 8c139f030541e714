"""One module per job; each takes a Link and returns plain dataclasses."""
