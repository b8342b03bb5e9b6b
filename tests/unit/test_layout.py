"""The house rules a newcomer relies on, read from the code itself: one basename per module,
the allowed imports per folder, and what each process's command line loads.

The rules (docs/decisions.md, "Layering"):
- kinematics/ is the pure math: no bus, no plots, no hardware, no supervisor;
- protocol/ is the wire: it knows no robot logic (the SPEC.md generator reads the models'
  joint limits, the one exception);
- handarm/runtime/ is used by everyone and uses nothing else of the project;
- servo_emulator/ and supervisor/ are the two sides of the bus: neither imports the other,
  nor sim/ (the in-process simulations and their plots) or deploy/;
- servo_emulator/lockstep.py, the emulator's client, speaks only the protocol: it imports no
  other module of the project (the emulator's least of all);
- sim/ runs the report's simulations in one process: no bus.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
# folder -> its installed package (pyproject.toml's package-dir)
PACKAGES = {"handarm": "handarm", "kinematics": "handarm.kinematics", "sim": "handarm.sim",
            "protocol": "handarm.protocol", "servo_emulator": "handarm.servo_emulator",
            "supervisor": "handarm.supervisor", "deploy": "handarm.deploy"}
PROJECT = ("handarm.kinematics", "handarm.protocol", "handarm.servo_emulator",
           "handarm.supervisor", "handarm.sim", "handarm.deploy", "handarm.runtime",
           "handarm.config", "handarm.console", "handarm.cli")
# folder or file (relative path) -> imports it must not make (a module or any module under it)
FORBIDDEN = {
    "kinematics": ("zenoh", "msgpack", "mcap", "matplotlib",
                   *(p for p in PROJECT if p != "handarm.kinematics")),
    "protocol": ("matplotlib", "numba", "handarm.kinematics", "handarm.servo_emulator",
                 "handarm.supervisor", "handarm.sim", "handarm.deploy", "handarm.config"),
    "handarm/runtime": tuple(p for p in PROJECT if p != "handarm.runtime"),
    "servo_emulator": ("matplotlib", "handarm.supervisor", "handarm.sim", "handarm.deploy"),
    "supervisor": ("matplotlib", "handarm.servo_emulator", "handarm.sim", "handarm.deploy"),
    "sim": ("zenoh", "handarm.protocol", "handarm.servo_emulator", "handarm.supervisor",
            "handarm.deploy"),
    "servo_emulator/lockstep.py": ("numba", *(p for p in PROJECT if p != "handarm.protocol")),
}
# (file, module) -> why the file may import it (or anything under it)
EXCEPTIONS = {
    ("protocol/spec.py", "handarm.kinematics.models"):
        "SPEC.md's joint-limit table is the models' data",
}


def _modules() -> list[Path]:
    return sorted(p for folder in PACKAGES for p in (ROOT / folder).rglob("*.py")
                  if "__pycache__" not in p.parts)


def _package(rel: str) -> str:
    parts = rel.split("/")
    return ".".join([PACKAGES[parts[0]], *parts[1:-1]])


def imports_of(source: str, rel: str) -> set[str]:
    """Every module the file `rel` (its text: `source`) imports, at any depth of its code,
    as an absolute dotted name."""
    found: set[str] = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = _package(rel).split(".")
                base = base[: len(base) - node.level + 1]
                module = ".".join(base + ([node.module] if node.module else []))
            else:
                module = node.module or ""
            found.add(module)
            found.update(f"{module}.{a.name}" for a in node.names)
    return found


def _under(module: str, package: str) -> bool:
    return module == package or module.startswith(package + ".")


def breaches(source: str, rel: str) -> list[str]:
    """What the file `rel` imports that its folder's rule forbids."""
    rules = [banned for where, banned in FORBIDDEN.items()
             if rel == where or rel.startswith(where + "/")]
    out = []
    for module in sorted(imports_of(source, rel)):
        for banned in (b for rule in rules for b in rule):
            if _under(module, banned) and not any(
                    f == rel and _under(module, allowed) for f, allowed in EXCEPTIONS):
                out.append(f"{rel} imports {module} (a {banned} import)")
    return out


def test_no_two_modules_share_a_basename() -> None:
    names = Counter(p.name for p in _modules() if p.name != "__init__.py")
    twice = {name: [str(p.relative_to(ROOT)) for p in _modules() if p.name == name]
             for name, n in names.items() if n > 1}
    assert not twice, twice


def test_every_folder_imports_only_what_its_layer_allows() -> None:
    found = [b for p in _modules()
             for b in breaches(p.read_text(encoding="utf-8"), p.relative_to(ROOT).as_posix())]
    assert not found, "\n".join(found)


def test_the_rule_reader_sees_a_breach() -> None:
    """The check itself can fail: a kinematics module that imports the bus, lazily."""
    source = "def f():\n    from ..protocol import session\n    import zenoh\n"
    assert breaches(source, "kinematics/probe.py") == [
        "kinematics/probe.py imports handarm.protocol (a handarm.protocol import)",
        "kinematics/probe.py imports handarm.protocol.session (a handarm.protocol import)",
        "kinematics/probe.py imports zenoh (a zenoh import)"]
    assert breaches(source, "deploy/probe.py") == []
    assert breaches("from .hardware import JOINTS\n", "servo_emulator/lockstep.py") == [
        "servo_emulator/lockstep.py imports handarm.servo_emulator.hardware "
        "(a handarm.servo_emulator import)",
        "servo_emulator/lockstep.py imports handarm.servo_emulator.hardware.JOINTS "
        "(a handarm.servo_emulator import)"]


# a process's command line -> the modules it must not load (nor any under them)
PROCESSES = {
    ("board", "kinematics"): ("matplotlib", "handarm.sim"),
    ("board", "servo_comm"): ("matplotlib", "handarm.sim"),
    ("board", "force_acq"): ("matplotlib", "handarm.sim"),
    ("emulator",): ("matplotlib", "handarm.sim"),
    ("record",): ("matplotlib", "handarm.sim", "numba"),
    ("router",): ("matplotlib", "handarm.sim", "numba"),
    ("relay",): ("matplotlib", "handarm.sim"),
    ("ctl",): ("matplotlib", "handarm.sim", "numba", "handarm.servo_emulator"),
}


@dataclass(frozen=True)
class Run:
    """A finished `python -X importtime -m handarm.cli ARGV --help`."""

    argv: tuple[str, ...]
    returncode: int
    stdout: str
    stderr: str


@pytest.fixture(scope="module")
def help_runs(tmp_path_factory: pytest.TempPathFactory) -> dict[tuple[str, ...], Run]:
    """Each command line of PROCESSES, run with -X importtime. They are independent
    interpreters: all start at once, so that the machine's cores run them side by side."""
    out = tmp_path_factory.mktemp("importtime")
    started = []
    for i, argv in enumerate(PROCESSES):
        stdout, stderr = out / f"{i}.out", out / f"{i}.err"
        with stdout.open("wb") as o, stderr.open("wb") as e:
            started.append((argv, stdout, stderr, subprocess.Popen(
                [sys.executable, "-X", "importtime", "-m", "handarm.cli", *argv, "--help"],
                stdin=subprocess.DEVNULL, stdout=o, stderr=e)))
    runs = {}
    for argv, stdout, stderr, proc in started:
        try:
            code = proc.wait(120)
        except subprocess.TimeoutExpired:  # a hang: killed, and its test fails with the log
            proc.kill()
            code = proc.wait()
        runs[argv] = Run(argv, code, stdout.read_text(), stderr.read_text())
    return runs


def loaded_by(run: Run) -> set[str]:
    """The modules the run imported (its stderr)."""
    assert run.returncode == 0, run.stderr[-2000:]
    # the command's own parser answered: its module was imported, options and all
    assert run.stdout.startswith(f"usage: handarm {' '.join(run.argv[:1])}"), run.stdout[:200]
    assert "--" in run.stdout
    return {line.rsplit("|", 1)[1].strip() for line in run.stderr.splitlines()
            if line.startswith("import time:") and "|" in line}


@pytest.mark.parametrize("argv", list(PROCESSES), ids=" ".join)
def test_a_process_loads_only_its_layers(argv: tuple[str, ...],
                                         help_runs: dict[tuple[str, ...], Run]) -> None:
    loaded = loaded_by(help_runs[argv])
    wrong = sorted(m for m in loaded for banned in PROCESSES[argv] if _under(m, banned))
    assert not wrong, wrong
