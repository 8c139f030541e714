"""Opening a bus as tkcli does: options, then TKCLI_*, then python-can's configuration.

Used by the CLI and by :mod:`tkcli.api`, so a Python script reaches the same bus the same
way. The environment is passed in explicitly (the library below never reads it).
"""

from __future__ import annotations

import contextlib
import dataclasses
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path

from tkcli.clock import MONOTONIC, Clock
from tkcli.device.model import DeviceModel, parse_bitrate
from tkcli.errors import BusError, UsageError
from tkcli.link import BusConfig, Link
from tkcli.link.config import DEFAULT_TIMEOUT
from tkcli.link.link import SIM_SCAN_BASE, Observer

SIM = "sim"


def resolve(interface: str | None = None, channel: str | None = None,
            bitrate: int | str | None = None, timeout: float | str | None = None, *,
            environ: Mapping[str, str] | None = None,
            python_can_config: bool = True) -> BusConfig:
    """The bus to open: the arguments, else ``TKCLI_*`` in ``environ``, else python-can's
    own configuration (``CAN_INTERFACE``, ``~/.canrc``, ...)."""
    env = environ or {}
    interface = interface or env.get("TKCLI_INTERFACE") or None
    channel = channel or env.get("TKCLI_CHANNEL") or None
    if bitrate is None and env.get("TKCLI_BITRATE"):
        bitrate = env["TKCLI_BITRATE"]
    rate = None if bitrate is None else parse_bitrate(str(bitrate))
    if timeout is None and env.get("TKCLI_TIMEOUT"):
        timeout = env["TKCLI_TIMEOUT"]
    t = _timeout(timeout)
    if interface is not None:
        interface = interface.strip().lower()
    if interface == SIM:
        return BusConfig(SIM, channel, rate, t, simulated=True)
    if interface is None and python_can_config:
        interface = python_can_interface()
    if interface is None:
        raise BusError("no CAN interface was given",
                       hint="give -i/--interface (e.g. -i socketcan -c can0), set "
                            "TKCLI_INTERFACE or python-can's CAN_INTERFACE / ~/.canrc, or "
                            "try the virtual actuators with -i sim")
    return BusConfig(interface, channel, rate, t)


def _timeout(value: float | str | None) -> float:
    if value is None:
        return DEFAULT_TIMEOUT
    try:
        t = float(value)
    except ValueError:
        raise UsageError(f"timeout {value!r} is not a number of seconds; allowed: 0.001 to "
                         "60 s") from None
    if not 0.001 <= t <= 60:  # also refuses NaN
        raise UsageError(f"timeout {value} is out of range; allowed: 0.001 to 60 s")
    return t


def python_can_interface() -> str | None:
    """The interface python-can's own configuration names (env or files), if any."""
    import can
    from can.util import load_environment_config, load_file_config

    named = None
    for source in (load_environment_config, load_file_config):
        try:
            cfg = source()
        except Exception as exc:  # an unreadable ~/.canrc
            raise BusError(f"python-can's configuration cannot be read: {exc}",
                           hint="fix CAN_INTERFACE / ~/.canrc, give -i, or use -i sim") \
                from None
        named = cfg.get("interface") or cfg.get("bustype")
        if named:
            break
    if not named:
        return None
    if str(named) not in can.VALID_INTERFACES:
        raise BusError(f"python-can's configuration names an unknown interface {named!r}",
                       hint="fix CAN_INTERFACE / ~/.canrc, give -i, or use -i sim")
    return str(named)


@contextlib.contextmanager
def open_link(config: BusConfig, model: DeviceModel, *, clock: Clock = MONOTONIC,
              sim_state: Path | None = None, listen_only: bool = False,
              bus: str | None = None, observers: Sequence[Observer] = ()) -> Iterator[Link]:
    """The open bus; with ``-i sim`` the bench of ``sim_state`` runs meanwhile (its bus
    ``bus``: None is the only one; see :mod:`tkcli.buses` for named buses).
    ``listen_only``: opened in the adapter's silent mode (``-b auto``: nothing is sent).
    ``observers`` see every frame from the moment the adapter is open (--record: the
    in-process sim runs before that, so a frame it sends early is not missed)."""
    if config.simulated:
        from tkcli.sim.session import max_latency, sim_session

        if sim_state is None:
            raise UsageError("-i sim needs a sim state file")
        with sim_session(sim_state, model, name=config.channel, clock=clock,
                         bus=bus) as bench:
            cfg = dataclasses.replace(
                config, channel=bench.name, bitrate=config.bitrate or bench.state.bitrate,
                scan_window=SIM_SCAN_BASE + 2 * max_latency(bench))
            link = Link(cfg, model, clock)
            link.peer_busy = bench.busy
            link.opener = bench.wire.open_port  # the sim's medium, not a virtual channel
            link.listen_only = listen_only
            link.observers.extend(observers)
            try:
                link.open()
                yield link
            finally:
                link.close()
        return
    link = Link(config, model, clock)
    link.listen_only = listen_only
    link.observers.extend(observers)
    try:
        link.open()
        yield link
    finally:
        link.close()
