"""tkcli scan."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import click

from tkcli.cli.runtime import json_option, runtime
from tkcli.cli.types import NodeList, NodesType

if TYPE_CHECKING:  # click >= 8.2 makes ParamType generic (see tkcli.cli.types)
    from tkcli.device.versions import VersionSpec
    from tkcli.link import Link
    from tkcli.ops.job import JobContext

    _Spec = click.ParamType[VersionSpec]
else:
    _Spec = click.ParamType

ID_RANGE = NodesType(allow_all=False)


class FirmwareSpecType(_Spec):
    """``>=2.4.0``, ``==2.4.1``, ``>=2.3,<2.5``."""

    name = "spec"

    def convert(self, value: Any, param: click.Parameter | None,
                ctx: click.Context | None) -> VersionSpec:
        from tkcli.device.versions import VersionSpec, parse_spec
        from tkcli.errors import TkError

        if isinstance(value, VersionSpec):
            return value
        try:
            return parse_spec(str(value))
        except TkError as exc:
            self.fail(exc.message, param, ctx)


@click.command(epilog="""\b
Examples:
  tkcli -i sim scan
  tkcli -i sim scan --range 1-63 --expect 1-6
  tkcli -i socketcan -c can0 -b 1M scan --json
  tkcli -i sim scan --expect-firmware '>=2.4.0'
  tkcli -i sim scan --all-bitrates
  tkcli -i pcan -c PCAN_USBBUS1 -b auto scan

\b
Exit 0: every node found was identified, one device per ID (and the set is the
expected one). 4: nothing answered (try -b auto). 7: a node answered but could not
be identified or read, or a node was heard but never answered a probe. 9: two
devices share an ID, --expect differs, or a firmware is outside --expect-firmware.""")
@click.option("--range", "id_range", type=ID_RANGE, default="1-127", metavar="NODES",
              show_default=True, help="Node IDs to probe.")
@click.option("--expect", type=ID_RANGE, metavar="NODES",
              help="Exit 9 unless exactly these nodes are found.")
@click.option("--expect-firmware", type=FirmwareSpecType(), metavar="SPEC",
              help="Exit 9 when a TK actuator's firmware is outside SPEC: conditions "
                   "(==, !=, >=, <=, >, < and MM.mm.pp) joined by commas, e.g. '>=2.4.0'.")
@click.option("--all-bitrates", is_flag=True,
              help="Find every bitrate where nodes are (listen-only first, then probes, "
                   "as -b auto) and scan each. Needs an adapter with listen-only mode.")
@json_option
def scan(id_range: NodeList, expect: NodeList | None,
         expect_firmware: VersionSpec | None, all_bitrates: bool) -> None:
    """Find every node on the bus and identify it.

    Sends paced SDO probes to every ID in the range while listening for boot-up,
    heartbeat and EMCY frames, then identifies each node (0x1018) and reads a TK
    actuator's name, firmware, control mode, last fault and drive state. Devices of
    other vendors are shown with their CiA 301 identity only; two devices answering
    on one ID are flagged with both serials. A node only heard (heartbeat, boot-up)
    is probed once more and, silent again, listed as "heard only", not as found.
    When firmware versions differ on the bus, a warning says so.
    """
    from tkcli.ops import scan as job
    from tkcli.render import scan as render_scan

    rt = runtime()
    ids = list(id_range.ids or ())
    many = all_bitrates or rt.auto_bitrate
    with rt.link(find_rates=many) as link:
        rt.progress(f"scanning {len(ids)} IDs ...")
        plan = job.plan(link, ids, None if expect is None else list(expect.ids or ()),
                        expect_firmware)
        if not many:
            rt.execute(link, "scan", plan, job.run, render_scan)
            return
        found = rt.autobaud

        def run(link: Link, plan: job.ScanPlan, ctx: JobContext) -> job.ScanResult:
            return job.run_rates(link, plan, found.found, ctx, found.as_dict())

        rt.execute(link, "scan", plan, run, render_scan)
