"""'Did you mean': the one place that guesses which known name a mistyped one meant."""

from __future__ import annotations

import difflib
from collections.abc import Iterable


def close_names(word: str, known: Iterable[str], n: int = 3) -> list[str]:
    """The known names ``word`` most likely means: those it starts (``imp`` ->
    ``impedance``), else the nearest by spelling (``kpp`` -> ``kp``), the clearly nearest
    alone (``sotf`` -> ``soft``, not ``stiff`` too)."""
    names = list(dict.fromkeys(known))
    w = word.strip().lower().replace("-", "_")
    norm = {k: k.lower().replace("-", "_") for k in names}
    prefixed = [k for k in names if w and norm[k].startswith(w) and norm[k] != w]
    if prefixed:
        return prefixed[:n]
    scored = sorted(((difflib.SequenceMatcher(None, w, v).ratio(), k)
                     for k, v in norm.items()), key=lambda t: -t[0])
    near = [(r, k) for r, k in scored if r >= 0.6]
    if not near:
        return []
    best = near[0][0]
    return [k for r, k in near if r >= best - 0.05][:n]


def did_you_mean(word: str, known: Iterable[str]) -> str:
    """``did you mean 'kp'?`` (or ``'kd' or 'kp'``), or '' when nothing is close."""
    close = close_names(word, known)
    if not close:
        return ""
    return "did you mean " + " or ".join(repr(c) for c in close) + "?"


def unknown(what: str, word: str, known: Iterable[str], *, listing: str | None = None) \
        -> str:
    """``unknown parameter 'kpp'; did you mean 'kp'?``; with no close name, the known ones
    (``listing`` replaces the plain list, e.g. with a hint where to look)."""
    names = list(known)
    guess = did_you_mean(word, names)
    if guess:
        return f"unknown {what} {word!r}; {guess}"
    return f"unknown {what} {word!r}; known: {listing or ', '.join(names)}"
