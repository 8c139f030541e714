"""tkcli lss scan|assign|identify|store: CiA 305 LSS for firmware that supports it."""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import click

from tkcli.cli.runtime import boot_timeout_option, json_option, runtime, write_options
from tkcli.cli.types import Finite
from tkcli.errors import UsageError

if TYPE_CHECKING:
    from tkcli.link.lss import LssAddress

U32 = click.IntRange(0, 0xFFFFFFFF)


@click.group(epilog="""\b
Examples:
  tkcli sim init --factory 6 --lss          # unconfigured actuators with LSS
  tkcli -i sim lss scan
  tkcli -i sim lss assign 24110005 1 --yes
  tkcli -i sim lss identify 24110042
  tkcli -i sim lss store 24110042 --yes

Only TK actuators are switched: selectively, by their full LSS address with the TK
vendor ID, or by a fastscan whose vendor part is fixed to it, so another vendor's LSS
slave is never selected, configured or stored. The only global service sent is switch
state waiting, which ends every sequence. Each answer is awaited for a time derived
from the bitrate (4.5 ms at 1 Mbit/s; --lss-timeout for slow slaves).""")
def lss() -> None:
    """CiA 305 LSS: find unconfigured TK actuators and give them node IDs."""


def lss_timeout_option(f: Callable[..., Any]) -> Callable[..., Any]:
    return click.option("--lss-timeout", type=Finite(0.0005, 5, unit="s"), metavar="S",
                        help="Wait this long for each LSS answer (default: from the "
                             "bitrate).")(f)


def _cache() -> Path:
    from tkcli import paths

    return paths.state_dir(os.environ) / "lss-scan.json"


def _save_scan(found: list[LssAddress]) -> None:
    from tkcli.files import write_atomic

    write_atomic(_cache(), json.dumps({"format": "tkcli-lss-scan", "version": 1,
                                       "found": [list(a.parts) for a in found]}))


def _address(serial: int, product: int | None, revision: int | None) -> LssAddress:
    """The rest of the LSS address: given, or from the last ``lss scan``."""
    from tkcli.ops.lss import tk_address

    model = runtime().model
    if product is not None and revision is not None:
        return tk_address(model, product, revision, serial)
    try:
        doc = json.loads(_cache().read_text(encoding="utf-8"))
        known = [tuple(int(x) for x in a) for a in doc["found"]]
    except (OSError, ValueError, KeyError, TypeError):
        known = []
    for v, p, r, s in known:
        if s == serial and v == model.vendor_id:
            return tk_address(model, product if product is not None else p,
                              revision if revision is not None else r, serial)
    raise UsageError(f"serial {serial} is not in the last `tkcli lss scan`",
                     hint="run `tkcli lss scan` first, or give --product and --revision "
                          "(0x1018:2 and :3)")


def address_options(f: Callable[..., Any]) -> Callable[..., Any]:
    f = click.option("--revision", type=U32, metavar="N",
                     help="Its revision number (0x1018:3); default: from the last scan.")(f)
    f = click.option("--product", type=U32, metavar="N",
                     help="Its product code (0x1018:2); default: from the last scan.")(f)
    return click.argument("serial", type=U32)(f)


@lss.command("scan", epilog="""\b
Examples:
  tkcli -i sim lss scan
  tkcli -i sim lss scan --json

Fastscan (CiA 305) finds only unconfigured nodes. Nothing is selected or changed;
the addresses found are kept for `lss assign`. With nothing found it exits 4 and
says whether TK actuators with LSS but a node ID, another vendor's unconfigured
slave, or nothing at all answered.""")
@lss_timeout_option
@json_option
def lss_scan(lss_timeout: float | None) -> None:
    """List every unconfigured TK actuator (vendor, product, revision, serial)."""
    from tkcli.ops import lss as job
    from tkcli.render import lss as render

    rt = runtime()
    with rt.link() as link:
        plan = job.plan_scan(link, lss_timeout)
        result = job.run_scan(link, plan, rt.job_context())
        if result.found:
            _save_scan(result.found)
        rt.finish(result, render.scan)


@lss.command("assign", epilog="""\b
Examples:
  tkcli -i sim lss assign 24110005 3 --yes
  tkcli -i sim lss assign 24110005 3 --no-store --dry-run

Selects the actuator by its LSS address, configures NODE_ID, stores it (unless
--no-store), switches every slave back to waiting (an unconfigured node takes its
ID at once) and verifies serial and 0x2001 at the new ID. A node that had an ID
takes the new one at its reset communication: sent to its old ID when that ID is
answered by this actuator alone, else the ID stays pending.""")
@address_options
@click.argument("node_id", type=click.IntRange(1, 63))
@click.option("--store/--no-store", default=True, show_default=True,
              help="Store the node ID in the actuator (LSS store configuration).")
@lss_timeout_option
@boot_timeout_option
@write_options
def lss_assign(serial: int, product: int | None, revision: int | None, node_id: int,
               store: bool, lss_timeout: float | None, boot_timeout: float, dry_run: bool,
               yes: bool) -> None:
    """Give one TK actuator a node ID (1-63) by LSS, verified."""
    from tkcli.ops import lss as job
    from tkcli.render import lss as render

    rt = runtime()
    address = _address(serial, product, revision)
    rt.gate(True, yes, dry_run)
    with rt.link() as link:
        plan = job.plan_assign(link, address, node_id, store=store, timeout=lss_timeout,
                               boot_timeout=boot_timeout)
        rt.execute(link, "lss-assign", plan, job.run_assign, render.assign,
                   dry_run=dry_run, yes=yes,
                   question=f"give serial {serial} the node ID {node_id} by LSS?")


@lss.command("identify", epilog="""\b
Example:
  tkcli -i sim lss identify 24110005

Selects the actuator, inquires its LSS address and active node ID, and switches it
back to waiting.""")
@address_options
@lss_timeout_option
@json_option
def lss_identify(serial: int, product: int | None, revision: int | None,
                 lss_timeout: float | None) -> None:
    """What one TK actuator says over LSS: its address and active node ID."""
    from tkcli.ops import lss as job
    from tkcli.render import lss as render

    rt = runtime()
    address = _address(serial, product, revision)
    with rt.link() as link:
        plan = job.plan_selected(link, "lss-identify", address, lss_timeout)
        rt.finish(job.run_selected(link, plan, rt.job_context()), render.selected)


@lss.command("store", epilog="""\b
Example:
  tkcli -i sim lss store 24110005 --yes

Selects the actuator and stores its pending LSS configuration (node ID and bit
timing), so it keeps them at power-up.""")
@address_options
@lss_timeout_option
@write_options
def lss_store(serial: int, product: int | None, revision: int | None,
              lss_timeout: float | None, dry_run: bool, yes: bool) -> None:
    """Store one TK actuator's LSS configuration (kept at power-up)."""
    from tkcli.ops import lss as job
    from tkcli.render import lss as render

    rt = runtime()
    address = _address(serial, product, revision)
    rt.gate(True, yes, dry_run)
    with rt.link() as link:
        plan = job.plan_selected(link, "lss-store", address, lss_timeout)
        rt.execute(link, "lss-store", plan, job.run_selected, render.selected,
                   dry_run=dry_run, yes=yes,
                   question=f"store the LSS configuration of serial {serial}?")
