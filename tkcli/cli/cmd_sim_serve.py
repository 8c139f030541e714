"""tkcli sim serve: the virtual actuators shared with other processes (python-can-remote)."""

from __future__ import annotations

import click

from tkcli.cli.runtime import json_option, runtime
from tkcli.cli.types import RATE

TK_BITRATES = "the TK actuator supports 250k, 500k, 1M"


def tk_bitrate(ctx: click.Context, param: click.Parameter, value: int | None) -> int | None:
    """A bitrate the TK actuator supports (a click callback: a usage error otherwise)."""
    if value is not None and value not in runtime().model.baud_table.values():
        from tkcli.device.model import format_bitrate

        raise click.BadParameter(f"{format_bitrate(value)}: {TK_BITRATES}", ctx, param)
    return value


@click.command("serve", epilog="""\b
Examples:
  tkcli sim serve &                   # serving 6 simulated actuators on ws://127.0.0.1:54701/
  tkcli sim serve --port 0            # any free port (printed)
  tkcli -i remote -c ws://127.0.0.1:54701/ scan
  python -m can.logger -i remote -c ws://127.0.0.1:54701/
  tkcli sim inject 3 over-current     # seen by the remote clients at once""")
@click.option("--port", type=click.IntRange(0, 65535), default=54701, show_default=True,
              metavar="N", help="TCP port; 0 picks a free one (printed on start).")
@click.option("--host", default="127.0.0.1", show_default=True, metavar="ADDR",
              help="Address to listen on. Anything but 127.0.0.1 needs --allow-remote-host.")
@click.option("--allow-remote-host", is_flag=True,
              help="Allow --host other than 127.0.0.1: anyone who reaches the port can "
                   "drive the virtual actuators (no authentication).")
@click.option("--bitrate", type=RATE, metavar="RATE", callback=tk_bitrate,
              help="Serve the nodes at this bitrate (default: the bench's, from sim init "
                   "--bitrate); nodes at another bitrate stay silent, as on a real bus.")
@json_option
def sim_serve(port: int, host: str, allow_remote_host: bool, bitrate: int | None) -> None:
    """Share the virtual actuators with other processes over python-can-remote.

    Runs the bench of the state file on a python-can-remote server (pip install
    "tkcli[sim]") until Ctrl-C or SIGTERM, then saves it and exits 0. The first line on
    stdout names the URL (with --json: the one document). Other processes reach the
    actuators with -i remote -c ws://127.0.0.1:N/, python-can's own tools included. The
    state file stays shared: tkcli sim set/inject/advance from other processes take effect
    in the running server within about 50 ms, and the server writes its state back as it
    changes. While it runs, simulated time runs.

    Do not use -i sim on the same state file meanwhile: that runs a second copy of
    the actuators.
    """
    import signal
    import threading

    from tkcli.render import sim as render_sim
    from tkcli.sim.serve import SimServer, check_host

    rt = runtime()
    path = rt.sim_state_path
    bind = check_host(host, allow_remote_host)
    stop = threading.Event()
    previous = {sig: signal.signal(sig, lambda *_: stop.set())
                for sig in (signal.SIGINT, signal.SIGTERM)}
    server = SimServer(path, rt.model, host=bind, port=port, bitrate=bitrate)
    try:
        server.start()
        try:
            rt.report(render_sim.serve_document(server, path),
                      lambda out: render_sim.serve_human(server, path, out))
            render_sim.serve_warnings(server, rt.out())
            server.run(stop)
        finally:
            server.stop()
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    if not rt.json:
        render_sim.serve_stopped(path, rt.out())
