"""A streaming job's ``run``: the items as they come (samples, events), then its Result.

``for item in stream: ...`` drives the job; once the loop has ended, ``stream.result`` is
the Result (with ``failure()``). The job ends by itself (a duration) or at its next safe
point once the context's ``stop`` event is set.
"""

from __future__ import annotations

from collections.abc import Generator, Iterator
from typing import Generic, TypeVar

T = TypeVar("T")
R = TypeVar("R")


class Stream(Generic[T, R]):
    def __init__(self, gen: Generator[T, None, R]) -> None:
        self._gen = gen
        self._result: R | None = None
        self._done = False

    def __iter__(self) -> Iterator[T]:
        self._result = yield from self._gen
        self._done = True

    @property
    def done(self) -> bool:
        return self._done

    @property
    def result(self) -> R:
        if not self._done or self._result is None:
            raise RuntimeError("the stream has not ended: iterate it to its end first")
        return self._result
