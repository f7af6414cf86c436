"""The import contract (pyproject.toml ``[tool.importlinter]``, design.md) and the layout's
promises: the entry points load, a backend loads no noise or dataset code, modules stay short.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
MAX_LINES = 420  # the issue asks "every module under about 400 lines"


def _env() -> dict[str, str]:
    return dict(os.environ, PYTHONPATH=str(ROOT))


def _python(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, *args],
        cwd=ROOT,
        env=_env(),
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def test_the_import_contract_holds():
    lint = Path(sys.executable).with_name("lint-imports")
    assert lint.exists(), f"{lint} missing: install the dev extra (pip install -e '.[dev]')"
    proc = subprocess.run(
        [str(lint), "--no-cache"], cwd=ROOT, env=_env(), capture_output=True, text=True, timeout=300
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    # Every contract of pyproject.toml was checked, and none broken.
    assert "Contracts: 4 kept, 0 broken." in proc.stdout, proc.stdout


@pytest.mark.parametrize("backend", ["sumo", "highway"])
def test_a_backend_loads_no_noise_config_or_dataset_code(backend):
    code = (
        f"import sys, simgen.backends.{backend}\n"
        "print('\\n'.join(sorted(m for m in sys.modules if m.startswith('simgen'))))"
    )
    proc = _python("-c", code)
    assert proc.returncode == 0, proc.stderr
    loaded = proc.stdout.split()
    assert f"simgen.backends.{backend}" in loaded  # the probe saw the import
    bad = [
        m
        for m in loaded
        if m == "simgen.config" or m.split(".")[:2] in (["simgen", "noise"], ["simgen", "dataset"])
    ]
    assert bad == [], f"import simgen.backends.{backend} loads {bad}"


def test_highway_env_is_imported_only_when_its_backend_is_used():
    code = (
        "import sys, simgen.generate, simgen.chunk, simgen.backends.highway\n"
        "print('highway_env' in sys.modules, 'gymnasium' in sys.modules)"
    )
    proc = _python("-c", code)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split() == ["False", "False"]


@pytest.mark.parametrize("module", ["generate", "renoise", "sweep", "preview"])
def test_entry_points_answer_help(module):
    proc = _python("-m", f"simgen.{module}", "--help")
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith("usage:") and f"simgen.{module}" in proc.stdout.splitlines()[0]
    assert proc.stderr == ""


def test_every_module_is_short():
    sizes = {
        str(p.relative_to(ROOT)): len(p.read_text().splitlines())
        for p in sorted((ROOT / "simgen").rglob("*.py"))
    }
    assert len(sizes) > 20  # the walk found the package
    long = {p: n for p, n in sizes.items() if n >= MAX_LINES}
    assert long == {}, f"modules of {MAX_LINES} lines or more: {long}"
