"""Man pages generated from the click tree: tkcli(1) and one page per command.

Run ``python -m tkcli.cli.manpages`` (default output: the repository's ``man/``) after
changing any help text, schema file or exit-code table; ``python -m tkcli.cli.manpages
--check DIR`` says which pages in DIR are stale (tests/test_manpages.py runs it on man/).
The output depends only on the click tree, the JSON Schema files in ``tkcli/schemas``,
the tables here and the package version (no dates), so a regeneration without changes is
byte-identical.

Each command page has a JSON OUTPUT section (the schema name and the top-level keys of
the command's schema file, with their descriptions) and an EXIT STATUS section (the
codes of ``EXIT_STATUS`` below, with their meaning from ``tkcli.errors.EXIT_CODES``).
"""

from __future__ import annotations

import inspect
import sys
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import click

from tkcli import __version__
from tkcli import schemas as schema_files
from tkcli.errors import EXIT_CODES

MANUAL = "tkcli manual"
REGENERATE = "python -m tkcli.cli.manpages"
GLOBAL_NOTE = ("The global options \\fB\\-i\\fR, \\fB\\-c\\fR, \\fB\\-b\\fR, "
               "\\fB\\-\\-timeout\\fR, \\fB\\-\\-record\\fR, "
               "\\fB\\-\\-sim\\-state\\fR and \\fB\\-\\-debug\\fR go before the command name; "
               "see \\fBtkcli\\fR(1). \\fB\\-\\-json\\fR and \\fB\\-\\-bus\\fR work before or "
               "after it.")

ENVIRONMENT: list[tuple[str, str]] = [
    ("TKCLI_INTERFACE", "Default for -i/--interface: a python-can interface name "
                        "(socketcan, pcan, kvaser, slcan, gs_usb, remote, ...) or sim."),
    ("TKCLI_CHANNEL", "Default for -c/--channel (can0, PCAN_USBBUS1, /dev/ttyACM0, "
                      "ws://127.0.0.1:N/, ...)."),
    ("TKCLI_BITRATE", "Default for -b/--bitrate: 250000, 250k, 500k or 1M."),
    ("TKCLI_TIMEOUT", "Default for --timeout, the SDO response timeout in seconds (0.3)."),
    ("TKCLI_SIM_STATE", "Default for --sim-state, the state file of the virtual actuators."),
    ("TKCLI_RECORD", "Default for --record: every frame each command sends and receives is "
                     "written to this file (.log, .asc, .blf, .trc, .csv); see tkcli-trace(1)."),
    ("TKCLI_BUS", "Default for --bus: a bus of the buses file (or, with -i sim, of the sim "
                  "bench), several as a,b, or all (the command runs on each in parallel)."),
    ("NO_COLOR", "When set (to anything), no colour, boxes or live displays, even on a "
                 "terminal."),
    ("XDG_STATE_HOME", "Base of the state directory (default ~/.local/state): the sim state "
                       "file and the configuration backups live in $XDG_STATE_HOME/tkcli."),
    ("XDG_CONFIG_HOME", "Base of the configuration directory (default ~/.config): extra "
                        "actuator model files go in $XDG_CONFIG_HOME/tkcli/models/*.json."),
    ("CAN_INTERFACE, CAN_CHANNEL, CAN_BITRATE, CAN_CONFIG",
     "python-can's own configuration, used when neither an option nor a TKCLI_ variable "
     "gives the value; python-can also reads ~/can.conf, /etc/can.conf, ~/.can, ~/.canrc "
     "and ./can.ini (section [default]). Without any of them tkcli exits 3 and suggests "
     "-i sim."),
]

# tkcli(1) says more than `tkcli --help` has room for
INTRO = """\
Every command has -h/--help with examples. NODE is a node ID 1-127; NODES is 3, 1-6,
1,3,5-7 or all (every node a scan finds).

The bus is chosen with -i/-c/-b in python-can's vocabulary; any python-can interface
works. -i sim runs the bundled virtual actuators in the same process, with their whole
state kept in a state file between invocations (see tkcli-sim(1)); their output always
says SIMULATED. tkcli sim serve shares them with other processes on 127.0.0.1.

Results go to stdout; progress, warnings and errors to stderr. Colour and tables only on
a terminal. With --json the output is exactly one JSON document (streams: one object per
line), and a failure is {"error": {"type", "message", "hint", "node", ...}} with a
non-zero exit status.

Values are validated before the first frame is sent; every write is read back; a node's
configuration is backed up before every persistent change; saves (0x1010), restores
(0x1011) and controlword writes (0x6040) are never retried automatically. tkcli never
enables a drive. Commands that change node IDs or bitrates, restore defaults or write to
several nodes ask for confirmation on a terminal and need --yes elsewhere.
"""

FILES: list[tuple[str, str]] = [
    ("$XDG_STATE_HOME/tkcli/sim-state.json",
     "The virtual actuators (EEPROM and RAM), shared by every tkcli process; guarded by "
     "sim-state.json.lock and replaced atomically."),
    ("$XDG_STATE_HOME/tkcli/backups/",
     "A node's configuration, written before every persistent change, named by serial "
     "number and UTC time; tkcli apply FILE restores it."),
    ("$XDG_CONFIG_HOME/tkcli/buses.yaml",
     "Named buses (format tkcli-buses): per bus its interface, channel and bitrate; "
     "--bus NAME selects one, --bus a,b or all runs a command on several in parallel."),
    ("$XDG_CONFIG_HOME/tkcli/models/*.json",
     "Additional actuator models (rated torque, SI scaling) for your hardware."),
]


# The exit codes each command can return (DESIGN §6): the one table of them. A command
# (its words after `tkcli`) missing here fails tests/test_manpages.py.
_READ = (0, 1, 2, 3, 4, 5, 7, 9, 130)
_WRITE = (0, 1, 2, 3, 4, 5, 6, 7, 9, 130)
_SIM = (0, 1, 2, 130)
EXIT_STATUS: dict[str, tuple[int, ...]] = {
    "scan": _READ,
    "info": _READ,
    "get": _READ,
    "set": _WRITE,
    "set-node-id": (0, 1, 2, 3, 4, 5, 6, 9, 130),
    "set-baud": _WRITE,
    "set-impedance": _WRITE,
    "mode": _WRITE,
    "save": (0, 1, 2, 3, 4, 5, 7, 9, 130),
    "restore-defaults": _WRITE,
    "faults": (0, 1, 2, 3, 4, 5, 7, 8, 9, 130),
    "status": (0, 1, 2, 3, 4, 5, 7, 130),
    "monitor": (0, 1, 2, 3, 4, 5, 7, 130),
    "tune": (0, 1, 2, 3, 4, 5, 6, 8, 9, 130),
    "dump": _READ,
    "diff": _READ,
    "apply": _WRITE,
    "sdo read": (0, 1, 2, 3, 4, 5, 9, 130),
    "sdo write": (0, 1, 2, 3, 4, 5, 6, 9, 130),
    "nmt": (0, 1, 2, 3, 4, 7, 9, 130),
    "commission": (0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 130),
    "export ros2-canopen": (0, 1, 2, 130),
    "lss scan": (0, 1, 2, 3, 4, 130),
    "lss assign": (0, 1, 2, 3, 4, 5, 6, 130),
    "lss identify": (0, 1, 2, 3, 4, 5, 130),
    "lss store": (0, 1, 2, 3, 4, 5, 130),
    "sim init": _SIM,
    "sim status": _SIM,
    "sim set": _SIM,
    "sim inject": _SIM,
    "sim power-cycle": _SIM,
    "sim reset": _SIM,
    "sim advance": _SIM,
    "sim plug": _SIM,
    "sim unplug": _SIM,
    "sim serve": (0, 1, 2, 3),  # Ctrl-C or SIGTERM is its normal stop: exit 0
    "completion": (0, 1, 2),
    "batch": (0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 130),  # a line's code, or the lines' summed up
    "backups list": (0, 1, 2, 130),
    "backups show": (0, 1, 2, 130),
    "backups prune": (0, 1, 2, 7, 130),
    "trace": (0, 1, 2, 3, 7, 130),  # 7: a live trace dropped frames; Ctrl-C ends live: 0
}

# Documents a command prints besides the one its page is named after (schema file names);
# tkcli.plan/1 (--dry-run) and tkcli.error/1 (failure) are said on every page they apply to.
EXTRA_SCHEMAS: dict[str, tuple[str, ...]] = {"trace": ("trace-stats",),
                                             "tune": ("tune-recover",)}
# commands whose --dry-run prints their own document (dry_run: true), not tkcli.plan/1
OWN_DRY_RUN = frozenset({"batch", "backups prune"})


@dataclass(frozen=True)
class Page:
    path: tuple[str, ...]  # ("tkcli",), ("tkcli", "sim", "init")
    command: click.Command
    ctx: click.Context
    short: str

    @property
    def name(self) -> str:
        return "-".join(self.path)

    @property
    def filename(self) -> str:
        return f"{self.name}.1"


# -- roff ------------------------------------------------------------------------------------

def esc(text: str) -> str:
    """Text for roff: backslashes and hyphen-minus escaped (options copy-paste as typed)."""
    return text.replace("\\", "\\e").replace("-", "\\-")


def line(text: str) -> str:
    """One input line; a leading . or ' would be taken as a request."""
    out = esc(text)
    return "\\&" + out if out.startswith((".", "'")) else out


def _paragraphs(text: str) -> Iterator[tuple[bool, list[str]]]:
    """click's help paragraphs: (verbatim, lines); a ``\\b`` line marks a verbatim one."""
    text = inspect.cleandoc(text).split("\f", 1)[0]
    for block in text.split("\n\n"):
        lines = block.split("\n")
        verbatim = lines[0].strip() == "\b"
        if verbatim:
            lines = lines[1:]
        lines = [ln.rstrip() for ln in lines]
        if any(ln.strip() for ln in lines):
            yield verbatim, lines


def _text(text: str, skip: tuple[str, ...] = ()) -> list[str]:
    out: list[str] = []
    for verbatim, lines in _paragraphs(text):
        if lines[0].strip().startswith(skip):
            continue
        out.append(".PP")
        if verbatim:
            out += [".nf", *(line(ln) for ln in lines), ".fi"]
        else:
            out.append(line(" ".join(ln.strip() for ln in lines)))
    return out


def _examples(epilog: str) -> tuple[list[str], list[str]]:
    """The epilog's example block (heading line dropped) and any other paragraphs."""
    examples: list[str] = []
    rest: list[str] = []
    for verbatim, lines in _paragraphs(epilog):
        head = lines[0].strip().lower()
        if head in ("examples:", "example:"):
            body = [ln[2:] if ln.startswith("  ") else ln for ln in lines[1:]]
            examples += [".PP", ".nf", ".RS 4", *(line(ln) for ln in body), ".RE", ".fi"]
        elif not head.startswith("exit codes:"):  # tkcli(1) has the full EXIT STATUS table
            rest += _text("\b\n" + "\n".join(lines) if verbatim else "\n".join(lines))
    return examples, rest


def _option_lines(page: Page) -> list[str]:
    out: list[str] = []
    for param in page.command.get_params(page.ctx):
        if not isinstance(param, click.Option):
            continue  # arguments are in the synopsis and explained in the description
        record = param.get_help_record(page.ctx)
        if record is None:
            continue
        opts, help_text = record
        out += [".TP", f"\\fB{esc(opts)}\\fR"]
        if help_text:
            out.append(line(" ".join(help_text.split())))
    return out


def _synopsis(page: Page) -> list[str]:
    pieces = page.command.collect_usage_pieces(page.ctx)
    if len(page.path) == 1:
        words = [f"\\fB{esc(page.path[0])}\\fR", *map(esc, pieces)]
    else:
        words = [f"\\fB{esc(page.path[0])}\\fR", "[\\fIGLOBAL OPTIONS\\fR]",
                 *(f"\\fB{esc(p)}\\fR" for p in page.path[1:]), *map(esc, pieces)]
    return [" ".join(words)]


def _subcommands(page: Page, children: list[Page]) -> list[str]:
    if not children:
        return []
    out = [".SH COMMANDS"]
    for child in children:
        out += [".TP", f"\\fB{esc(child.path[-1])}\\fR",
                f"{line(child.short)} See \\fB{esc(child.name)}\\fR(1)."]
    return out


# -- JSON OUTPUT and EXIT STATUS --------------------------------------------------------------

def _resolve(ref: str, base: str) -> tuple[dict[str, Any], str]:
    """The schema a ``$ref`` points at (``file.json#/$defs/x`` or ``#/$defs/x``)."""
    file, _, pointer = ref.partition("#")
    name = file[:-len(".json")] if file else base
    node: Any = schema_files.load(name)
    for part in pointer.strip("/").split("/") if pointer.strip("/") else []:
        node = node[part]
    return node, name


Described = tuple[int, str]  # (rank: 0 its own description ... 4 only a type, the text)


def _describe(schema: dict[str, Any], base: str) -> Described:
    """What the page says about one key: its description, else its definition's, else
    its constant, its values or its type."""
    if "description" in schema:
        return 0, str(schema["description"])
    if "$ref" in schema:
        target, name = _resolve(schema["$ref"], base)
        rank, text = _describe(target, name)
        return max(rank, 1), text
    for part in schema.get("allOf", []):
        rank, text = _describe(part, base)
        if text:
            return max(rank, 1), text
    if "const" in schema:
        return 2, "always " + str(schema["const"]).replace("True", "true")
    if "enum" in schema:
        return 3, "one of " + ", ".join(str(v) for v in schema["enum"])
    kind = schema.get("type")
    items = schema.get("items", {})
    if kind == "array" and isinstance(items, dict) and "$ref" in items:
        return 4, f"a list of {items['$ref'].rsplit('/', 1)[-1]}"
    return 4, " or ".join(kind) if isinstance(kind, list) else str(kind or "")


def _keys(schema: dict[str, Any], base: str) -> dict[str, tuple[Described, bool]]:
    """Top-level key -> (its description, always present), through $ref, allOf, oneOf and
    anyOf (a key of only some branches is optional); the best description wins."""
    out: dict[str, tuple[Described, bool]] = {}

    def add(key: str, described: Described, required: bool) -> None:
        if key in out:
            old, was = out[key]
            out[key] = (min(old, described, key=lambda d: d[0]), was or required)
        else:
            out[key] = (described, required)

    if "$ref" in schema:
        target, name = _resolve(schema["$ref"], base)
        for k, (d, req) in _keys(target, name).items():
            add(k, d, req)
    for part in schema.get("allOf", []):
        for k, (d, req) in _keys(part, base).items():
            add(k, d, req)
    alternatives = [*schema.get("oneOf", []), *schema.get("anyOf", [])]
    branches = [_keys(b, base) for b in alternatives]
    # a branch may require a key that the enclosing schema defines
    needs = [{k for k, (_, req) in keys.items() if req} | set(b.get("required", []))
             for b, keys in zip(alternatives, branches)]
    for branch in branches:
        for k, (d, _) in branch.items():
            add(k, d, all(k in n for n in needs))
    for k in set.intersection(*needs) - set(out) if needs else ():
        out[k] = ((4, ""), True)
    required = set(schema.get("required", []))
    for k, sub in schema.get("properties", {}).items():
        add(k, _describe(sub, base), k in required)
    for k in required & set(out):
        out[k] = (out[k][0], True)
    return out


def json_keys(name: str) -> list[tuple[str, str, bool]]:
    """(key, description, always present) of a schema file's documents, in file order."""
    return [(k, d[1], req) for k, (d, req) in _keys(schema_files.load(name), name).items()]


def schema_of(page: Page) -> list[str]:
    """The schema files of the documents a command prints (none for a group)."""
    if isinstance(page.command, click.Group) or len(page.path) == 1:
        return []
    known = set(schema_files.names())
    own = [n for n in ("-".join(page.path[1:]), page.path[1]) if n in known][:1]
    return own + [n for n in EXTRA_SCHEMAS.get(" ".join(page.path[1:]), ()) if n in known]


def _json_section(page: Page) -> list[str]:
    names = schema_of(page)
    if not names:
        return []
    out = [".SH JSON OUTPUT"]
    for name in names:
        tag = schema_files.load(name).get("properties", {}).get("schema", {}).get("const")
        out += [".PP", f"With \\fB\\-\\-json\\fR: one document of schema \\fB{esc(str(tag))}\\fR "
                f"(\\fI{esc(name)}.json\\fR in the package's \\fItkcli/schemas\\fR); its "
                "top\\-level keys:"]
        for key, text, always in json_keys(name):
            out += [".TP", f"\\fB{esc(key)}\\fR" + ("" if always else " (optional)"),
                    line(text)]
    dry = any(isinstance(p, click.Option) and p.name == "dry_run"
              for p in page.command.get_params(page.ctx)) \
        and " ".join(page.path[1:]) not in OWN_DRY_RUN
    tail = "With \\fB\\-\\-dry\\-run\\fR the document is the plan, schema " \
           "\\fBtkcli.plan/1\\fR. " if dry else ""
    out += [".PP", tail + "On failure it is \\fBtkcli.error/1\\fR: {\\(dqerror\\(dq: "
            "{type, message, hint, node, exit_code, ...}}, with the exit status below."]
    return out


def _root_json_section() -> list[str]:
    """tkcli(1): the contract every document keeps, and the two documents of every command."""
    out = [".SH JSON OUTPUT", ".PP",
           "With \\fB\\-\\-json\\fR every command prints one JSON document (a stream: one "
           "per line) whose \\fBschema\\fR key names its JSON Schema, "
           "\\fBtkcli.\\fR\\fIcommand\\fR\\fB/\\fR\\fImajor\\fR; the schema files ship in the "
           "package (\\fItkcli/schemas/\\fR\\fIcommand\\fR\\fI.json\\fR) and each command's page "
           "lists its keys. One key means one thing in every document. A breaking change "
           "bumps the major number."]
    for name, when in (("error", "On failure (any non\\-zero exit status)"),
                       ("plan", "With \\fB\\-\\-dry\\-run\\fR")):
        out += [".PP", f"{when}: \\fBtkcli.{name}/1\\fR, with the keys:"]
        for key, text, always in json_keys(name):
            out += [".TP", f"\\fB{esc(key)}\\fR" + ("" if always else " (optional)"),
                    line(text)]
    return out


def _exit_section(page: Page) -> list[str]:
    codes = EXIT_STATUS.get(" ".join(page.path[1:]))
    if codes is None or isinstance(page.command, click.Group):
        return []
    meaning = dict(EXIT_CODES)
    out = [".SH EXIT STATUS"]
    for code in codes:
        text = meaning[code]
        out += [".TP", f"\\fB{code}\\fR", line(text[:1].upper() + text[1:] + ".")]
    return out


def render(page: Page, children: list[Page], all_pages: list[Page]) -> str:
    cmd = page.command
    root = len(page.path) == 1
    title = page.name.upper()
    out = [f'.\\" Generated by {REGENERATE} from the click tree; do not edit.',
           f'.TH "{esc(title)}" "1" "" "tkcli {esc(__version__)}" "{MANUAL}"',
           ".ad l", ".nh",
           ".SH NAME", f"{esc(page.name)} \\- {line(page.short)}",
           ".SH SYNOPSIS", *_synopsis(page),
           ".SH DESCRIPTION", *_text(cmd.help or "")]
    if root:
        out += _text(INTRO)
    else:
        out += [".PP", GLOBAL_NOTE]
    out += _subcommands(page, children)
    opts = _option_lines(page)
    if opts:
        out += [".SH OPTIONS" if not root else ".SH GLOBAL OPTIONS", *opts]
    examples, notes = _examples(cmd.epilog or "")
    if not root:
        out += _json_section(page) + _exit_section(page)
    if root:
        out += _root_json_section()
        out += [".SH EXIT STATUS"]
        for code, meaning in EXIT_CODES:
            out += [".TP", f"\\fB{code}\\fR", line(meaning[:1].upper() + meaning[1:] + ".")]
        out += [".SH ENVIRONMENT"]
        for name, meaning in ENVIRONMENT:
            out += [".TP", f"\\fB{esc(name)}\\fR", line(meaning)]
        out += [".PP", "Precedence: option, TKCLI_ variable, python\\-can's configuration."]
        out += [".SH FILES"]
        for name, meaning in FILES:
            out += [".TP", f"\\fI{esc(name)}\\fR", line(meaning)]
    if notes:
        out += [".SH NOTES", *notes]
    if examples:
        out += [".SH EXAMPLES", *examples]
    see = [p for p in all_pages if p is not page and (
        (root and len(p.path) == 2) or (not root and p.path == page.path[:-1]))]
    if not root:
        see = [all_pages[0], *[p for p in see if p is not all_pages[0]]]
    refs = [f"\\fB{esc(p.name)}\\fR(1)" for p in see]
    if refs:
        out += [".SH SEE ALSO", ",\n".join(refs)]
    return "\n".join(out) + "\n"


# -- the click tree --------------------------------------------------------------------------

def _short(cmd: click.Command, name: str, parent: click.Command | None) -> str:
    from tkcli.cli.main import COMMANDS, cli

    if parent is cli and name in COMMANDS:
        return COMMANDS[name][1]  # what `tkcli --help` shows
    return cmd.get_short_help_str(limit=200)


def walk(root: click.Command | None = None, commands: Iterable[str] | None = None) \
        -> list[Page]:
    """Every command of the tree (default: tkcli's), depth first; LazyGroup imports each
    module on the way. ``commands`` limits the top-level commands visited."""
    from tkcli.cli.main import cli

    only = None if commands is None else set(commands)
    pages: list[Page] = []

    def visit(cmd: click.Command, path: tuple[str, ...], parent_ctx: click.Context | None,
              parent: click.Command | None) -> None:
        ctx = click.Context(cmd, info_name=path[-1], parent=parent_ctx, **cmd.context_settings)
        short = _short(cmd, path[-1], parent) if parent is not None else \
            (cmd.help or "").split("\n", 1)[0].strip()
        pages.append(Page(path, cmd, ctx, short))
        if isinstance(cmd, click.Group):
            for name in cmd.list_commands(ctx):
                if len(path) == 1 and only is not None and name not in only:
                    continue
                sub = cmd.get_command(ctx, name)
                if sub is not None and not sub.hidden:
                    visit(sub, (*path, name), ctx, cmd)

    top = root or cli
    visit(top, (top.name or "tkcli",) if root is not None else ("tkcli",), None, None)
    return pages


def generate(root: click.Command | None = None,
             commands: Iterable[str] | None = None) -> dict[str, str]:
    """File name -> roff text of every page (of ``walk(root, commands)``)."""
    pages = walk(root, commands)
    out = {}
    for page in pages:
        children = [p for p in pages if p.path[:-1] == page.path]
        out[page.filename] = render(page, children, pages)
    return out


def write(outdir: Path, pages: dict[str, str] | None = None) -> list[Path]:
    """Write every page (default: ``generate()``) into ``outdir`` and delete pages of
    commands that are gone."""
    from tkcli.files import write_atomic

    outdir.mkdir(parents=True, exist_ok=True)
    pages = generate() if pages is None else pages
    for old in outdir.glob("tkcli*.1"):
        if old.name not in pages:
            old.unlink()
    written = []
    for name, text in pages.items():
        path = outdir / name
        if not path.exists() or path.read_text(encoding="utf-8") != text:
            write_atomic(path, text)
        written.append(path)
    return written


def stale(outdir: Path, pages: dict[str, str] | None = None) -> list[str]:
    """What is wrong with the pages in ``outdir`` against ``pages`` (default:
    ``generate()``): missing, of a command that is gone, out of date. Empty when current."""
    pages = generate() if pages is None else pages
    have = {p.name: p.read_text(encoding="utf-8") for p in sorted(outdir.glob("tkcli*.1"))}
    problems = []
    missing = sorted(set(pages) - set(have))
    extra = sorted(set(have) - set(pages))
    changed = sorted(n for n in set(pages) & set(have) if pages[n] != have[n])
    if missing:
        problems.append(f"missing: {', '.join(missing)}")
    if extra:
        problems.append(f"no such command any more: {', '.join(extra)}")
    if changed:
        problems.append(f"out of date: {', '.join(changed)}")
    return problems


def default_dir() -> Path:
    """The repository's man/ (beside the package in a source checkout)."""
    return Path(__file__).resolve().parents[2] / "man"


def main(argv: list[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    if args and args[0] in ("-h", "--help"):
        print(f"usage: {REGENERATE} [--check] [OUTDIR]   (default: {default_dir()})\n"
              "  --check: write nothing; exit 1 and say why when the pages are stale")
        return 0
    check = bool(args) and args[0] == "--check"
    if check:
        args.pop(0)
    if not args and not (default_dir().parent / "pyproject.toml").exists():
        print(f"usage: {REGENERATE} [--check] OUTDIR   (not in a source checkout)",
              file=sys.stderr)
        return 2
    outdir = Path(args[0]) if args else default_dir()
    if check:
        problems = stale(outdir)
        for problem in problems:
            print(f"{outdir}: {problem}", file=sys.stderr)
        if problems:
            print(f"regenerate with {REGENERATE} {outdir}", file=sys.stderr)
        return 1 if problems else 0
    paths = write(outdir)
    print(f"{len(paths)} man pages in {outdir}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
