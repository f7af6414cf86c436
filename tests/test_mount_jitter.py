"""Camera randomisation: ``camera.jitter_*`` draws each clip's mount about the default.

Checked against the stored poses and matrices with plain numpy: heights, pitches and rolls
stay within their half-ranges and differ between clips, stored pixels still re-project
from stored positions and ``P``, the draw is the same whatever the worker count, and the
default (no jitter) leaves the manifest's config as it was.
"""

from __future__ import annotations

import numpy as np
import pytest

from simgen.camera import Mount
from simgen.config import GeneratorConfig
from simgen.dataset.reader import Dataset
from tests.conftest import TINY_FLAGS, assert_same_dataset, run_generate

JITTER = {"height": 0.4, "pitch": 0.08, "roll": 0.03, "yaw": 0.1}
SETS = [a for k, v in JITTER.items() for a in ("--set", f"camera.jitter_{k}={v}")]


@pytest.fixture(scope="module")
def jittered(tmp_path_factory):
    base = tmp_path_factory.mktemp("jitter")
    run_generate([*TINY_FLAGS, "--n", "6", "--scenes-per-sim", "3", *SETS, "--out", base / "a"])
    return base


def test_each_clip_draws_its_mount_within_the_half_ranges(jittered):
    m = Mount()
    heights, pitches = [], []
    for scene in Dataset(jittered / "a"):
        z, pitch, roll = scene.ego_pose[:, 2], scene.ego_pose[:, 4], scene.ego_pose[:, 5]
        # one mount per clip: constant pitch and roll; the grid town is flat (ground z = 0)
        assert np.ptp(pitch) == 0 and np.ptp(roll) == 0 and np.ptp(z) < 1e-9
        assert m.height - 0.4 <= z[0] <= m.height + 0.4
        assert m.pitch - 0.08 <= pitch[0] <= m.pitch + 0.08
        assert m.roll - 0.03 <= roll[0] <= m.roll + 0.03
        heights.append(z[0])
        pitches.append(pitch[0])
    assert len(heights) == 6
    assert np.std(heights) > 0.05 and np.std(pitches) > 0.01  # clips differ


def test_stored_pixels_reproject_from_stored_positions_under_a_drawn_mount(jittered):
    checked = 0
    for scene in Dataset(jittered / "a"):
        ok = scene.in_front & np.isfinite(scene.center2d).all(-1)
        t, n = np.nonzero(ok)
        X = np.concatenate([scene.pos[t, n], np.ones((len(t), 1))], axis=1)
        q = np.einsum("kij,kj->ki", scene.P[t], X)
        uv = q[:, :2] / q[:, 2:]
        np.testing.assert_allclose(uv, scene.center2d[t, n], rtol=1e-7, atol=1e-6)
        # and P is K [R|t] of the stored pose: the camera sits at the stored position
        Rt = scene.extrinsic[0]
        centre = -Rt[:, :3].T @ Rt[:, 3]
        np.testing.assert_allclose(centre, scene.ego_pose[0, :3], atol=1e-6)
        checked += len(t)
    assert checked > 100


def test_the_draw_does_not_depend_on_the_worker_count(jittered):
    flags = [*TINY_FLAGS, "--n", "6", "--scenes-per-sim", "3", *SETS, "--workers", "2"]
    run_generate([*flags, "--out", jittered / "b"])
    assert_same_dataset(jittered / "a", jittered / "b")


def test_fields_added_since_0_3_leave_a_default_manifest_as_before():
    # (a dataset made before them must still resume: its manifest config compares equal)
    d = GeneratorConfig().to_dict()
    assert not any(k.startswith("jitter_") for k in d["camera"])
    assert "masked_targets" not in d["windows"]
    assert GeneratorConfig.from_dict(d).to_dict() == d


@pytest.mark.parametrize(
    "kv", ["camera.jitter_height=-0.1", "camera.jitter_height=2.0", "camera.jitter_pitch=0.6"]
)
def test_impossible_jitter_is_refused_in_one_sentence(tmp_path, kv):
    proc = run_generate([*TINY_FLAGS, "--set", kv, "--out", tmp_path / "x"], check=False)
    assert proc.returncode == 2
    assert "jitter" in proc.stderr and "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "x" / "manifest.json").exists()
