"""One open bus for many commands (``tkcli batch``, DESIGN §16).

``Runtime.link()`` asks this holder instead of opening a bus of its own: a line that
wants the bus the holder has open gets it as it is (with ``-i sim`` the same running
bench); a line with other bus options gets a bus opened for them (the bitrate alone:
the same adapter reopened). Only one bus is open at a time, so an in-process sim never
runs twice on one state file (its lock would deadlock the batch).
"""

from __future__ import annotations

import contextlib
import dataclasses
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from collections.abc import Sequence

    from tkcli.device.model import DeviceModel
    from tkcli.link import BusConfig, Link
    from tkcli.link.link import Observer


class SharedLink:
    """The open bus of a batch and the choice (the resolved options) it was opened for."""

    def __init__(self, model: DeviceModel) -> None:
        self.model = model
        self._stack: contextlib.ExitStack | None = None
        self._link: Link | None = None
        self._wanted: BusConfig | None = None  # what the open bus was asked for
        self._state: Path | None = None  # and its sim state file
        self._rate: int | None = None  # the rate it was opened (or followed) at
        self.granted: int | None = None  # the rate the bus ran at when a line got it

    @property
    def link(self) -> Link | None:
        return self._link

    @property
    def bitrate(self) -> int | None:
        """The rate the open bus runs at now (a `set-baud all` reopens it at the new one)."""
        return None if self._link is None else self._link.bitrate

    def get(self, config: BusConfig, sim_state: Path, *, listen_only: bool = False,
            observers: Sequence[Observer] = ()) -> Link:
        """The open bus if it is the one ``config`` asks for, else one opened for it
        (``listen_only``: always a fresh one, in the adapter's silent mode: -b auto;
        ``observers``: attached before a new one opens, see :func:`tkcli.bus.open_link`)."""
        link = self._get(config, sim_state, listen_only, observers)
        self.granted = link.bitrate
        return link

    def _get(self, config: BusConfig, sim_state: Path, listen_only: bool,
             observers: Sequence[Observer]) -> Link:
        from tkcli import bus as connect

        link = self._link
        if link is not None and self._wanted is not None and self._state == sim_state \
                and not listen_only and not link.listen_only:
            if _same(config, self._wanted, link.bitrate, self._rate):
                return link
            if config.bitrate is not None and _same(config, self._wanted, config.bitrate,
                                                    self._rate, ignore_rate=True):
                link.reopen(config.bitrate)
                self._wanted, self._rate = config, config.bitrate
                return link
        self.close()
        stack = contextlib.ExitStack()
        try:
            opened = stack.enter_context(connect.open_link(
                config, self.model, sim_state=sim_state, listen_only=listen_only,
                observers=observers))
        except BaseException:
            stack.close()
            raise
        self._stack, self._link, self._wanted, self._state = stack, opened, config, sim_state
        self._rate = opened.bitrate
        return opened

    def moved(self) -> int | None:
        """The new rate, when the last line's job reopened the bus at another one (a
        `set-baud all`); None otherwise."""
        link = self._link
        if link is None or self.granted is None or link.bitrate == self.granted:
            return None
        return link.bitrate

    def followed(self, bitrate: int) -> None:
        """The open bus runs at ``bitrate`` now and later lines want it so (`set-baud
        all` moved the nodes): it counts as opened for that rate."""
        if self._wanted is not None:
            self._wanted = dataclasses.replace(self._wanted, bitrate=bitrate)
            self._rate = bitrate

    def close(self) -> None:
        """Close the bus (an in-process sim saves its state file: a `sim` line, or the
        next process, sees exactly what separate invocations would have left)."""
        stack, self._stack, self._link, self._wanted = self._stack, None, None, None
        self._state = self.granted = self._rate = None
        if stack is not None:
            stack.close()


def _same(asked: BusConfig, wanted: BusConfig, rate: int | None, opened: int | None, *,
          ignore_rate: bool = False) -> bool:
    """``asked`` is served by a bus opened (at ``opened``) for ``wanted`` that now runs at
    ``rate`` (a job may have moved it: scan --all-bitrates visits every rate)."""
    if (asked.interface, asked.channel, asked.timeout, asked.simulated, asked.extra) != \
            (wanted.interface, wanted.channel, wanted.timeout, wanted.simulated, wanted.extra):
        return False
    if ignore_rate:
        return True
    if asked.bitrate is None:
        # the adapter's (or the bench's) own rate: as opened, if nothing moved it since
        return wanted.bitrate is None and rate == opened
    return asked.bitrate == rate
