"""The README's code runs: its Python blocks against a small dataset, its shell lines' modules
and flags against the modules' ``--help``, and its Layout list against the tree."""

from __future__ import annotations

import ast
import os
import re
import shlex
import subprocess
import sys
from functools import cache
from pathlib import Path

import numpy as np
import pyarrow.compute as pc
import pyarrow.parquet as pq
import pytest

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()
FENCE = re.compile(r"^```([\w-]*)\n(.*?)^```", re.M | re.S)


DOCS = [p.read_text() for p in sorted((ROOT / "docs").glob("*.md"))]


def blocks(lang: str, text: str = README) -> list[str]:
    """The fenced blocks of ``lang`` ("" for plain fences) of ``text`` (the README)."""
    return [body for tag, body in FENCE.findall(text) if tag == lang]


def section(title: str) -> str:
    """The text of the README's ``## title`` section, up to the next ``## `` heading."""
    start = README.index(f"\n## {title}\n")
    end = README.find("\n## ", start + 1)
    return README[start : end if end >= 0 else len(README)]


def run_block(code: str, name: str) -> list[object]:
    """Run one block as a notebook would: statement by statement, returning the value of
    every top-level expression (what a notebook would display)."""
    shown: list[object] = []
    scope: dict[str, object] = {"__name__": "__readme__"}
    for stmt in ast.parse(code, name).body:
        if isinstance(stmt, ast.Expr):
            value = eval(compile(ast.Expression(stmt.value), name, "eval"), scope)
            if hasattr(value, "fetchall"):  # a DuckDB relation runs when it is displayed
                value = value.fetchall()
            shown.append(value)
        else:
            exec(compile(ast.Module([stmt], []), name, "exec"), scope)
    return shown


# -- the Python blocks ---------------------------------------------------------------------
def test_the_readme_has_python_blocks():
    assert len(blocks("python")) >= 1


@pytest.mark.parametrize("k", range(len(blocks("python"))))
def test_python_block_runs_on_a_dataset_at_data_sim(k, tiny_dataset, tmp_path, monkeypatch):
    (tmp_path / "data").mkdir()
    (tmp_path / "data" / "sim").symlink_to(tiny_dataset, target_is_directory=True)
    monkeypatch.chdir(tmp_path)
    shown = run_block(blocks("python")[k], f"README.md python block {k}")
    if k == 0:
        check_dataset_block(shown, tiny_dataset)


def check_dataset_block(shown: list[object], root: Path) -> None:
    """The values the dataset example displays are what its comments say, checked with
    plain pyarrow: the DuckDB query's mean in-sight share per type, a (T, N, 2) centre
    array, and gps - pos (the README's example scene is scene 0)."""
    query, shape, error = shown
    tracks = pq.read_table(root / "tracks")
    want = {}
    for t in set(tracks["agent_type"].to_pylist()):
        rows = tracks.filter(pc.equal(tracks["agent_type"], t))
        want[t] = float(np.mean(rows["visible"].to_numpy(zero_copy_only=False)))
    got = dict(query)
    assert got.keys() == want.keys()
    for t in want:
        assert got[t] == pytest.approx(want[t], abs=1e-12)
    frames = pq.read_table(root / "frames")
    n_frames = int(pc.sum(pc.equal(frames["scene_id"], 0)).as_py())
    scene0 = tracks.filter(pc.equal(tracks["scene_id"], 0))
    n_agents = len(set(scene0["agent_id"].to_pylist()))
    assert shape == (n_frames, n_agents, 2)
    assert error.shape == (n_frames, n_agents, 2)
    # gps - pos at the stored rows, from the columns themselves.
    dx = scene0["gps_x"].to_numpy() - scene0["x"].to_numpy()
    present = np.isfinite(error[..., 0])
    assert present.sum() == scene0.num_rows
    np.testing.assert_allclose(np.sort(error[present][:, 0]), np.sort(dx), atol=1e-9)


# -- the shell lines -----------------------------------------------------------------------
def shell_commands(texts: tuple[str, ...] = (README, *DOCS)) -> list[tuple[str, str, list[str]]]:
    """(line, module or script, its --flags) for each ``python -m simgen.X`` / ``model.X`` /
    ``python bench/...`` line of the shell blocks of ``texts`` (the README and ``docs/*.md``);
    the generate flag table counts as generate's."""
    out = []
    bodies = [b for text in texts for lang in ("", "bash", "sh") for b in blocks(lang, text)]
    for body in bodies:
        for line in body.splitlines():
            words = shlex.split(line, comments=True)
            if words[:2] == ["python", "-m"] and words[2].startswith(("simgen.", "model.")):
                target, args = words[2], words[3:]
            elif words[:1] == ["python"] and len(words) > 1 and words[1].startswith("bench/"):
                target, args = words[1], words[2:]
            else:
                continue
            shown = line.split("#")[0].strip()
            if "--" in args:  # a bench's generator flags follow a bare --
                args, passed = args[: args.index("--")], args[args.index("--") + 1 :]
                passed = [a.split("=")[0] for a in passed if a.startswith("--")]
                out.append((f"{shown} (after --)", "simgen.generate", passed))
            flags = [a.split("=")[0] for a in args if a.startswith("--")]
            out.append((shown, target, flags))
    table = re.findall(r"^\|([^|\n]*)\|", section("Generate scenes"), flags=re.M)
    flags = [f for cell in table for f in re.findall(r"`(--[\w-]+)`", cell)]
    out.append(("the generate flag table", "simgen.generate", flags))
    return out


@cache
def help_flags(target: str) -> frozenset[str]:
    cmd = ["-m", target] if not target.endswith(".py") else [target]
    proc = subprocess.run(
        [sys.executable, *cmd, "--help"],
        cwd=ROOT,
        env=dict(os.environ, PYTHONPATH=str(ROOT)),
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, f"{target} --help failed:\n{proc.stderr}"
    return frozenset(re.findall(r"(?<![\w-])--[a-z][\w-]*", proc.stdout))


def test_the_readme_shows_every_entry_point():
    targets = {t for _, t, _ in shell_commands((README,))}
    want = {f"simgen.{m}" for m in ("generate", "renoise", "sweep", "preview")}
    want |= {"model.train", "model.evaluate"}
    assert want <= targets


def test_the_docs_the_readme_names_exist():
    named = set(re.findall(r"\bdocs/[\w./-]+\.(?:md|png)", README))
    assert "docs/model-benchmarks.md" in named
    missing = sorted(n for n in named if not (ROOT / n).is_file())
    assert missing == [], f"the README names docs that do not exist: {missing}"


@pytest.mark.parametrize(
    ("line", "target", "flags"), shell_commands(), ids=[c[0] for c in shell_commands()]
)
def test_shell_line_names_a_module_and_flags_it_accepts(line, target, flags):
    if target.endswith(".py"):
        assert (ROOT / target).is_file(), target
    else:
        rel = Path(*target.split("."))
        assert (ROOT / rel.with_suffix(".py")).is_file() or (ROOT / rel / "__main__.py").is_file()
    unknown = sorted(set(flags) - help_flags(target))
    assert unknown == [], f"{line!r}: {target} --help does not list {unknown}"


# -- the Layout list -----------------------------------------------------------------------
def layout_paragraph() -> str:
    dev = section("Development")
    start = dev.index("\nLayout")
    end = dev.find("\n\n", start + 1)
    return dev[start : end if end >= 0 else len(dev)]


def simgen_modules() -> list[Path]:
    """The modules of simgen/ that the repository tracks (files being written are not yet
    the layout); every .py file when there is no git checkout."""
    proc = subprocess.run(
        ["git", "ls-files", "simgen"], cwd=ROOT, capture_output=True, text=True, check=False
    )
    if proc.returncode == 0 and proc.stdout.strip():
        files = [ROOT / p for p in proc.stdout.split()]
    else:
        files = list((ROOT / "simgen").rglob("*.py"))
    return sorted(p for p in files if p.suffix == ".py" and p.exists())


def test_layout_names_every_module_of_simgen():
    text = layout_paragraph()
    packages = dict(re.findall(r"`(\w+)/` \((.*?)\);", text, flags=re.S))
    missing = []
    modules = simgen_modules()
    assert len(modules) > 20
    for path in modules:
        rel = path.relative_to(ROOT / "simgen")
        if rel.name == "__init__.py":
            continue
        if len(rel.parts) == 1:
            ok = f"`{rel.name}`" in text
        elif len(rel.parts) == 2 and rel.parts[0] in packages:
            listed = packages[rel.parts[0]]
            ok = f"`{rel.name}`" in listed or f"`{rel.stem}`" in listed
        else:
            ok = False
        if not ok:
            missing.append(str(rel))
    assert missing == [], f"README Layout does not name {missing}"


def test_layout_names_only_modules_that_exist():
    text = layout_paragraph()
    names = {p.name for p in (ROOT / "simgen").rglob("*.py")}
    named = set(re.findall(r"`(\w+\.py)`", text))
    assert named and named <= names, sorted(named - names)
    packages = re.findall(r"`(\w+)/` \(", text)
    assert sorted(packages) == sorted(
        p.name for p in (ROOT / "simgen").iterdir() if (p / "__init__.py").is_file()
    )
