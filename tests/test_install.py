"""A fresh install: build the wheel, install it into a new venv, run what a newcomer runs.

Marked ``slow`` (15-60 s: the wheel build and the dependency install), but part of
the default run and of .ci/run. ``pytest -m "not slow"`` leaves it out while iterating.
"""

from __future__ import annotations

import importlib.util
import os
import shutil
import subprocess
import sys
import zipfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]
# captured at import, before the isolation fixture moves HOME: reuse the user's pip cache
PIP_CACHE = os.environ.get("PIP_CACHE_DIR") or str(Path.home() / ".cache" / "pip")
SOURCES = ("pyproject.toml", "README.md", "CHANGELOG.md", "LICENSE", "tkcli", "profiles",
           "man")


def _run(args: list[str], env: dict[str, str], cwd: Path, timeout: float = 300) \
        -> subprocess.CompletedProcess[str]:
    return subprocess.run(args, env=env, cwd=cwd, capture_output=True, text=True,
                          timeout=timeout)


def _ok(proc: subprocess.CompletedProcess[str]) -> str:
    assert proc.returncode == 0, f"{proc.args}: exit {proc.returncode}\n{proc.stderr}"
    return proc.stdout


@dataclass
class Installed:
    wheel: Path
    bin: Path
    python: Path
    env: dict[str, str]
    home: Path

    def tkcli(self, *args: str) -> subprocess.CompletedProcess[str]:
        return _run([str(self.bin / "tkcli"), *args], self.env, self.home, timeout=120)


@pytest.fixture(scope="module")
def installed(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Installed]:
    """The wheel built from a snapshot of the checkout, installed in a brand-new venv."""
    base = tmp_path_factory.mktemp("install")
    src = base / "src"
    src.mkdir()
    # a snapshot, so the build neither writes build/ into the checkout nor sees half-edits
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info")
    for name in SOURCES:
        path = ROOT / name
        if path.is_dir():
            shutil.copytree(path, src / name, ignore=ignore)
        elif path.exists():
            shutil.copy2(path, src / name)
    env = {k: v for k, v in os.environ.items()
           if not k.startswith(("TKCLI_", "CAN_", "XDG_", "VIRTUAL_ENV", "PYTHON"))}
    env.update(PIP_CACHE_DIR=PIP_CACHE, PIP_DISABLE_PIP_VERSION_CHECK="1",
               PIP_NO_INPUT="1")
    dist = base / "dist"
    if importlib.util.find_spec("build") is not None:
        cmd = [sys.executable, "-m", "build", "--wheel", "--outdir", str(dist), str(src)]
    else:
        cmd = [sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "-w",
               str(dist), str(src)]
    _ok(_run(cmd, env, base))
    wheels = list(dist.glob("tkcli-*.whl"))
    assert len(wheels) == 1, wheels

    venv = base / "venv"
    _ok(_run([sys.executable, "-m", "venv", str(venv)], env, base))
    python = venv / "bin" / "python"
    _ok(_run([str(python), "-m", "pip", "install", "--quiet", f"{wheels[0]}[sim]"], env,
             base))
    home = base / "home"
    home.mkdir()
    env = dict(env, HOME=str(home), XDG_STATE_HOME=str(home / "state"),
               XDG_CONFIG_HOME=str(home / "config"), PATH=f"{venv / 'bin'}:{env['PATH']}")
    yield Installed(wheels[0], venv / "bin", python, env, home)


def test_version(installed: Installed) -> None:
    """`tkcli --version` of the installed entry point prints the package version."""
    from tkcli import __version__

    assert _ok(installed.tkcli("--version")).strip() == f"tkcli {__version__}"


def test_installed_package_is_the_wheel(installed: Installed) -> None:
    """The venv imports tkcli from its own site-packages, not from the checkout."""
    out = _ok(_run([str(installed.python), "-c", "import tkcli; print(tkcli.__file__)"],
                   installed.env, installed.home))
    assert out.strip().startswith(str(installed.bin.parent))
    assert str(ROOT) not in out


def test_first_scan_on_the_virtual_actuators(installed: Installed) -> None:
    """`tkcli -i sim scan` finds the six simulated actuators; the state lands under XDG
    with the first change (a read leaves the state file alone)."""
    out = _ok(installed.tkcli("-i", "sim", "scan"))
    assert "SIMULATED" in out
    for n in range(1, 7):
        assert f"\n{n} " in out or out.startswith(f"{n} ")
    state = installed.home / "state" / "tkcli" / "sim-state.json"
    assert not state.exists()
    _ok(installed.tkcli("-i", "sim", "set", "3", "kp=21"))
    assert state.exists()


def test_builtin_profile_by_name(installed: Installed) -> None:
    """A shipped gain profile works by name after a plain install."""
    code = ("import importlib.resources as r; "
            "print(sorted(p.name for p in r.files('tkcli.profiles').iterdir()))")
    names = _ok(_run([str(installed.python), "-c", code], installed.env, installed.home))
    assert "soft.yaml" in names
    r = installed.tkcli("-i", "sim", "set-impedance", "3", "--profile", "soft", "--yes")
    assert r.returncode == 0, r.stderr
    kp = _ok(installed.tkcli("-i", "sim", "get", "3", "kp")).strip()
    assert float(kp) != 20.0  # no longer the factory default


def test_man_pages_in_the_wheel(installed: Installed) -> None:
    """The wheel carries tkcli/man/tkcli.1 and every generated page; the venv can read them."""
    with zipfile.ZipFile(installed.wheel) as zf:
        names = set(zf.namelist())
    assert "tkcli/man/tkcli.1" in names
    committed = {p.name for p in (ROOT / "man").glob("tkcli*.1")}
    assert committed
    assert {f"tkcli/man/{n}" for n in committed} <= names
    code = ("import importlib.resources as r; "
            "print(r.files('tkcli.man').joinpath('tkcli.1').read_text()[:200])")
    out = _ok(_run([str(installed.python), "-c", code], installed.env, installed.home))
    assert ".TH" in out


def test_schemas_in_the_wheel(installed: Installed) -> None:
    """Every JSON Schema file of tkcli/schemas ships, and the installed package finds and
    validates with them."""
    with zipfile.ZipFile(installed.wheel) as zf:
        names = set(zf.namelist())
    shipped = {p.name for p in (ROOT / "tkcli" / "schemas").glob("*.json")}
    assert shipped and {f"tkcli/schemas/{n}" for n in shipped} <= names
    code = ("from tkcli import schemas; print(','.join(schemas.names())); "
            "schemas.load('common')")
    out = _ok(_run([str(installed.python), "-c", code], installed.env, installed.home))
    assert set(out.strip().split(",")) == {n[:-5] for n in shipped} - {"common"}


def test_sim_status_after_install(installed: Installed) -> None:
    """The sim commands work from the installed entry point: a bench, its status document."""
    _ok(installed.tkcli("sim", "init", "--nodes", "1-3"))
    import json

    doc = json.loads(_ok(installed.tkcli("sim", "status", "--json")))
    assert doc["schema"] == "tkcli.sim-status/1"
    assert [a["node_id"] for a in doc["actuators"]] == [1, 2, 3]


def test_sim_extra_brings_python_can_remote(installed: Installed) -> None:
    """`pip install "tkcli[sim]"` installs python-can-remote for `tkcli sim serve`."""
    _ok(_run([str(installed.python), "-c", "import can_remote"], installed.env,
             installed.home))
    r = installed.tkcli("sim", "serve", "--host", "0.0.0.0")
    assert r.returncode == 2


def test_every_package_is_in_the_wheel(installed: Installed) -> None:
    """Each package of the checkout (a directory of tkcli/ with an __init__.py) is in the
    wheel: pyproject.toml lists them one by one."""
    with zipfile.ZipFile(installed.wheel) as zf:
        names = set(zf.namelist())
    packages = {str(p.relative_to(ROOT)) for p in (ROOT / "tkcli").rglob("__init__.py")
                if "__pycache__" not in p.parts}
    assert packages and {p for p in packages if p not in names} == set()


def test_record_then_trace_after_a_plain_install(installed: Installed) -> None:
    """--record and `tkcli trace` (the tkcli.trace package) work from the wheel."""
    log = installed.home / "run.log"
    _ok(installed.tkcli("-i", "sim", "--record", str(log), "get", "3", "kp"))
    out = _ok(installed.tkcli("trace", str(log)))
    assert "read kp (0x2010) = " in out
