"""The shape of the code: one installable package, dependencies pointing one way, short functions."""

from __future__ import annotations

import ast
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

from .conftest import ROOT

CORE = ROOT / "pagstream"
ADAPTERS = {"recorders": ROOT / "recorders", "analyzers": ROOT / "analyzers"}
HEAVY = ("zenoh", "mcap", "rerun", "sklearn")
EXEMPT_LONG = {"_encode_kernel"}  # the numba kernel is one sequential loop by design


def imported_modules(source: str, package: str) -> set[str]:
    """Absolute names of every module a source file imports, at any depth (relative ones resolved
    against ``package``, the dotted package the file belongs to)."""
    out: set[str] = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            out.add(mod)
            out.update(f"{mod}.{a.name}" for a in node.names)
    return out


def violations(source: str, package: str, forbidden: tuple[str, ...]) -> list[str]:
    return sorted(
        m for m in imported_modules(source, package) if m.split(".")[0] in forbidden or m.startswith(forbidden)
    )


def test_the_direction_checker_catches_a_violation():
    src = "def f():\n    from .recorders import mcap_io\n    import zenoh\n"
    assert violations(src, "pagstream", ("pagstream.recorders", "zenoh")) == [
        "pagstream.recorders",
        "pagstream.recorders.mcap_io",
        "zenoh",
    ]


@pytest.mark.parametrize("path", sorted(CORE.glob("*.py")), ids=lambda p: p.name)
def test_core_modules_never_import_the_adapters(path):
    forbidden = ("pagstream.recorders", "pagstream.analyzers", "recorders", "analyzers", "zenoh", "mcap", "rerun")
    assert violations(path.read_text(), "pagstream", forbidden) == []


@pytest.mark.parametrize("path", sorted(ADAPTERS["recorders"].glob("*.py")), ids=lambda p: p.name)
def test_recorders_never_import_the_analyzers(path):
    forbidden = ("pagstream.analyzers", "analyzers", "rerun")
    assert violations(path.read_text(), "pagstream.recorders", forbidden) == []


def _modules_after(code: str) -> list[str]:
    probe = f"import sys\n{code}\nprint('LOADED:' + ','.join(m for m in {HEAVY!r} if m in sys.modules))"
    r = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=60, cwd="/")
    assert r.returncode == 0, r.stderr
    last = r.stdout.strip().splitlines()[-1]
    return [m for m in last.removeprefix("LOADED:").split(",") if m]


def test_import_pagstream_and_help_load_no_adapter_library():
    assert _modules_after("import pagstream, pagstream.pipeline, pagstream.records, pagstream.run") == []
    help_code = "from pagstream.cli import main\ntry:\n    main(['--help'])\nexcept SystemExit:\n    pass"
    assert _modules_after(help_code) == []


def test_the_executable_starts_inside_its_own_interrupt_handling():
    # what loads before cli.main's try (a Ctrl-C there would be a traceback) is a few ms: no numpy
    probe = "import sys, pagstream.cli\nprint('numpy' in sys.modules, 'pagstream.encoders' in sys.modules)"
    r = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=60, cwd="/")
    assert r.stdout.split() == ["False", "False"], r.stderr
    import pagstream

    assert pagstream.AffEncoder.__module__ == "pagstream.encoders" and "Pose" in dir(pagstream)
    assert pagstream.dcc.authors_order(1).size == 7  # a submodule (DCC7), as the README uses it
    assert len(dir(pagstream)) == len(set(dir(pagstream))) and "importlib" not in dir(pagstream)


def test_a_command_imports_only_what_it_uses():
    code = "from pagstream.cli import main\ntry:\n    main(['{}', '--help'])\nexcept SystemExit:\n    pass"
    assert "zenoh" not in _modules_after(code.format("review"))
    assert "rerun" not in _modules_after(code.format("replay"))


def test_no_function_is_longer_than_sixty_lines():
    long = []
    for folder in (CORE, *ADAPTERS.values()):
        for p in sorted(folder.rglob("*.py")):
            for n in ast.walk(ast.parse(p.read_text())):
                if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef)) and n.name not in EXEMPT_LONG:
                    if n.end_lineno - n.lineno + 1 > 60:
                        long.append(f"{p.relative_to(ROOT)}:{n.lineno} {n.name}")
    assert long == []


def test_every_module_says_what_it_owns():
    missing = [
        str(p.relative_to(ROOT))
        for folder in (CORE, *ADAPTERS.values())
        for p in sorted(folder.glob("*.py"))
        if p.name != "__main__.py" and not ast.get_docstring(ast.parse(p.read_text()))
    ]
    assert missing == []


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("wheel")
    cmd = [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", str(out), str(ROOT)]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    (whl,) = out.glob("pagstream-*.whl")
    return whl


def test_the_wheel_holds_one_top_level_package_with_the_recordings(wheel):
    names = zipfile.ZipFile(wheel).namelist()
    assert {n.split("/")[0] for n in names} == {"pagstream", "pagstream-0.1.0.dist-info"}
    for part in ("pagstream/recorders/mcap_io.py", "pagstream/analyzers/live.py", "pagstream/recordings/XX.mcap"):
        assert part in names
    assert "pagstream/recordings/models/behavior.pagmodel" in names
    assert "pagstream/recorders/foxglove/foxglove.PoseInFrame.json" in names


def test_the_wheel_installed_in_a_fresh_venv_runs_the_demo_from_another_folder(wheel, tmp_path):
    venv = tmp_path / "venv"
    # no pip of its own (ensurepip costs ~9 s): this environment's pip installs into it (--python)
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True, timeout=120)
    py = venv / "bin" / "python"
    site = subprocess.run(
        [str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
        capture_output=True, text=True, check=True,
    ).stdout.strip()  # fmt: skip
    # the dependencies come from this test's environment (no network); pagstream only from the wheel
    Path(site, "deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    pip = [sys.executable, "-m", "pip", "--python", str(py), "install", "-q", "--no-deps", "--no-index", str(wheel)]
    subprocess.run(pip, check=True, timeout=300)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    r = subprocess.run(
        [str(venv / "bin" / "pagstream"), "demo", "-o", "d.rrd"], cwd=elsewhere, capture_output=True, text=True,
        timeout=600,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert (elsewhere / "d.rrd").stat().st_size > 100_000 and "outcome right on 26/26 runs" in r.stdout
    probe = "import pagstream, sys\nprint(pagstream.__file__)\n"
    probe += "try:\n    import recorders\nexcept ImportError:\n    sys.exit(0)\nsys.exit(3)"
    r = subprocess.run([str(py), "-c", probe], cwd=elsewhere, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, "import recorders must fail outside the source tree"
    assert r.stdout.strip().startswith(site), "pagstream comes from the wheel, not the source tree"
