"""``python -m simgen.preview``: the PNG it writes, its field-of-view geometry and bad input."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from simgen import preview as preview_cli
from simgen.dataset import Dataset
from simgen.generate import main as generate_main
from simgen.render import panels as preview_draw
from simgen.render import preview

ROOT = Path(__file__).resolve().parents[1]
FLAGS = ["--n", "2", "--frames", "20", "--scenes-per-sim", "2", "--warmup", "60", "--quiet"]


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("preview") / "ego"
    assert generate_main([*FLAGS, "--out", str(out)]) == 0
    return out


@pytest.fixture(scope="module")
def static_dataset(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("preview") / "static"
    assert generate_main([*FLAGS, "--camera", "static", "--out", str(out)]) == 0
    return out


def run_preview(*args: object) -> subprocess.CompletedProcess:
    env = dict(
        os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])
    )
    return subprocess.run(
        [sys.executable, "-m", "simgen.preview", *map(str, args)],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )


def read_png(path: Path) -> np.ndarray:
    from PIL import Image

    with Image.open(path) as im:
        assert im.format == "PNG"
        return np.asarray(im.convert("RGB"))


def one_error_line(proc: subprocess.CompletedProcess) -> str:
    assert proc.returncode == 2, (proc.returncode, proc.stderr)
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), proc.stderr
    return lines[0]


def test_cli_writes_png(dataset: Path, tmp_path: Path) -> None:
    out = tmp_path / "figs" / "scene.png"  # the folder does not exist yet
    proc = run_preview(dataset, "--scene", 1, "--frame", 3, "--out", out)
    assert proc.returncode == 0, proc.stderr
    img = read_png(out)
    assert img.shape == (800, 1800, 3)
    packed = (
        (img[..., 0].astype(np.int32) << 16) | (img[..., 1].astype(np.int32) << 8) | img[..., 2]
    )
    colours = np.unique(packed)
    assert len(colours) > 50, f"only {len(colours)} colours"
    # Both panels are drawn: neither half of the figure is blank.
    for half in (img[:, :900], img[:, 900:]):
        assert (half.reshape(-1, 3) != half[0, 0]).any(axis=1).mean() > 0.2
    # The driving-lane colour fills part of the bird's-eye view.
    lane = np.array([int(preview_draw.C_DRIVE[k : k + 2], 16) for k in (1, 3, 5)])
    assert (np.abs(img[:, :800].astype(int) - lane).sum(axis=2) < 6).mean() > 0.01
    assert sorted(p.name for p in out.parent.iterdir()) == ["scene.png"]  # no temp file left


def test_static_camera_and_default_frame(static_dataset: Path, tmp_path: Path) -> None:
    out = tmp_path / "static.png"
    out.write_bytes(b"old")
    assert preview.preview(static_dataset, 0, out) == out
    assert read_png(out).shape == (800, 1800, 3)


def test_scene_out_of_range(dataset: Path, tmp_path: Path) -> None:
    line = one_error_line(run_preview(dataset, "--scene", 2, "--out", tmp_path / "x.png"))
    assert "--scene 2" in line and "2 scenes" in line
    assert not (tmp_path / "x.png").exists()


def test_missing_dataset(tmp_path: Path) -> None:
    line = one_error_line(run_preview(tmp_path / "nope", "--out", tmp_path / "x.png"))
    assert "does not exist" in line and str(tmp_path / "nope") in line


@pytest.mark.parametrize(
    "argv, words",
    [
        (["--frame", "20"], "--frame 20"),
        (["--frame", "-1"], "--frame -1"),
        (["--out-is-dir"], "is a folder"),
        (["--out-not-png"], "must end in .png"),
    ],
)
def test_bad_input_in_process(dataset: Path, tmp_path: Path, capsys, argv, words) -> None:
    out = tmp_path / "x.png"
    if argv == ["--out-is-dir"]:
        out, argv = tmp_path, []
    elif argv == ["--out-not-png"]:
        out, argv = tmp_path / "x.jpg", []
    assert preview_cli.main([str(dataset), "--out", str(out), *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("error: ") and words in err, err


def test_fov_polygon_matches_in_fov(dataset: Path, static_dataset: Path) -> None:
    """Agents inside the drawn field of view are exactly those in the image within ``far``."""
    from matplotlib.path import Path as MplPath

    checked = 0
    for root in (dataset, static_dataset):
        ds = Dataset(root)
        cam = ds.manifest["config"]["camera"]
        for sc in ds:
            for f in range(0, sc.n_frames, 4):
                poly = preview_draw.fov_ground(sc.P[f], sc.image_size, cam["near"], cam["far"])
                assert len(poly) >= 3
                inside = MplPath(poly).contains_points(sc.pos[f, :, :2])
                want = sc.in_fov[f] & (sc.depth[f] <= cam["far"])
                here = sc.present[f]
                np.testing.assert_array_equal(inside[here], want[here])
                checked += int(want[here].sum())
    assert checked > 0, "no agent was in the field of view: the check checked nothing"


def test_fov_polygon_matches_projection(dataset: Path, static_dataset: Path) -> None:
    """Random ground points fall inside the drawn field of view exactly when they project
    into the image at a depth in [near, far] (points within 1 cm of an edge are skipped)."""
    from matplotlib.path import Path as MplPath

    from simgen.camera import project

    rng = np.random.default_rng(0)
    for root in (dataset, static_dataset):
        sc = Dataset(root)[0]
        W, H = sc.image_size
        P = sc.P[sc.n_frames // 2]
        poly = preview_draw.fov_ground(P, sc.image_size, 0.5, 60.0)
        pts = sc.ego_pose[sc.n_frames // 2, :2] + rng.uniform(-80, 80, size=(20000, 2))
        xyz = np.c_[pts, np.zeros(len(pts))]
        uv, depth = project(P[None], xyz[None])
        uv, depth = uv[0], depth[0]
        with np.errstate(invalid="ignore"):
            want = (uv[:, 0] >= 0) & (uv[:, 0] <= W) & (uv[:, 1] >= 0) & (uv[:, 1] <= H)
        want &= (depth >= 0.5) & (depth <= 60.0)
        path = MplPath(poly)
        near_edge = path.contains_points(pts, radius=0.01) != path.contains_points(
            pts, radius=-0.01
        )
        inside = path.contains_points(pts)
        assert want.sum() > 500, "too few sample points in view to check anything"
        np.testing.assert_array_equal(inside[~near_edge], want[~near_edge])


def test_noise_figure_branch(tmp_path: Path, capsys, monkeypatch) -> None:
    calls = []
    monkeypatch.setattr(
        preview_cli,
        "plot_noise_types",
        lambda out, seed, dataset: calls.append((out, seed, dataset)),
    )
    out = tmp_path / "noise.png"
    assert preview_cli.main(["--noise-figure", "--out", str(out)]) == 0
    assert calls == [(out, 0, None)]
    capsys.readouterr()
    assert preview_cli.main(["--noise-figure", "--out", str(tmp_path / "noise.jpg")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and ".png" in err


def test_default_frame_is_the_busiest_nearest_the_middle() -> None:
    vis = np.zeros((9, 3), dtype=bool)
    assert preview.default_frame(vis) == 4  # nobody in sight: the middle frame
    vis[1, :2] = vis[6, :2] = vis[8, :2] = True
    vis[2, 0] = True
    assert preview.default_frame(vis) == 6  # two in sight at 1, 6, 8: 6 is nearest frame 4
