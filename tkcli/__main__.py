"""``python -m tkcli`` and the ``tkcli`` command.

Ctrl-C is taken over first, before click, python-can or canopen are imported, so an
interrupt during start-up never prints a traceback (DESIGN §7).
"""


def main() -> None:
    from tkcli.cli import interrupt

    interrupt.install()
    from tkcli.cli.main import main as cli_main

    cli_main()


if __name__ == "__main__":
    main()
