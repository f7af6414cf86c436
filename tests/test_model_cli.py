"""model.train and model.evaluate through their command lines: train -> checkpoint ->
evaluate, resume, fine-tuning from a sim checkpoint on a JRDB-layout pickle, bad input."""

from __future__ import annotations

import csv
import json
import pickle

import numpy as np
import pytest
import torch
from test_model_support import T_OBS, T_PRED, run_module, sim_dataset

SMALL = ["--t-obs", T_OBS, "--t-pred", T_PRED, "--stride", 5, "--d-model", 16, "--layers", 1,
         "--batch-size", 8, "--quiet"]  # fmt: skip


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    sim = sim_dataset(tmp_path_factory.getbasetemp())
    out = tmp_path_factory.mktemp("runs") / "ost"
    idx = out.parent / "index"
    proc = run_module(
        "model.train", "--data", f"sim:{sim}", "--model", "ost", "--epochs", 1,
        "--out", out, "--index-dir", idx, *SMALL,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    return sim, out, idx


def test_train_writes_checkpoints_that_carry_their_config(trained):
    _, out, _ = trained
    blob = torch.load(out / "best.pt", weights_only=False)
    assert blob["model_config"]["name"] == "ost"
    assert blob["model_config"]["t_obs"] == T_OBS and blob["model_config"]["d_model"] == 16
    assert blob["data_config"]["protocol"] == "masked"
    assert blob["data_config"]["truth"] == "auto"  # masked: the frames in the image
    rows = list(csv.DictReader(open(out / "log.csv")))
    assert [r["epoch"] for r in rows] == ["1"]
    assert float(rows[0]["train_windows_per_s"]) > 0


def test_evaluate_needs_no_model_flags_and_writes_csv_and_json(trained, tmp_path):
    sim, out, idx = trained
    proc = run_module(
        "model.evaluate", "--ckpt", out / "best.pt", "--data", f"sim:{sim}",
        "--split", "train", "--out", tmp_path,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert "SUM | MSE-D | MSE-P" in proc.stdout
    rows = json.loads((tmp_path / "eval.json").read_text())["rows"]
    assert rows[0]["model"] == "ost" and rows[0]["windows"] > 0
    assert rows[0]["SUM"] == pytest.approx(rows[0]["MSE-D"] + rows[0]["MSE-P"])
    ost = run_module(
        "model.evaluate", "--ckpt", out / "best.pt", "--data", f"sim:{sim}",
        "--split", "train", "--out", tmp_path / "ost", "--units", "ost",
    )  # fmt: skip
    assert ost.returncode == 0, ost.stderr
    scaled = json.loads((tmp_path / "ost" / "eval.json").read_text())["rows"][0]
    assert scaled["MSE-D"] == pytest.approx(rows[0]["MSE-D"] / (2 * 2048), rel=1e-6)


def test_resume_continues_to_the_asked_epochs(trained, tmp_path):
    import shutil

    sim, out, idx = trained
    run = tmp_path / "ost"
    shutil.copytree(out, run)
    proc = run_module(
        "model.train", "--data", f"sim:{sim}", "--epochs", 2, "--out", run, "--resume",
        "--index-dir", idx, *SMALL,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    rows = list(csv.DictReader(open(run / "log.csv")))
    assert [r["epoch"] for r in rows] == ["1", "2"]


def jrdb_pickle(path, n_windows=6, L=40, N=3, seed=0, planar=False):
    """Non-overlapping windows (each its own sequence) in the JRDB layout. ``planar``: the
    boxes' bottom centres are a ground-plane homography of the centres' (x, y), so that the
    pairs determine the camera exactly (else a made-up panorama-like mapping)."""
    g = np.random.default_rng(seed)
    boxes, centres = [], []
    for _ in range(n_windows):
        c = g.uniform(-5, 5, (1, N, 3)) + np.cumsum(g.normal(0, 0.05, (L, N, 3)), 0)
        if planar:  # a camera 1.5 m up looking along +x, 600 px focal length
            depth = c[..., 0] + 8.0
            u, v = 1880 - 600 * c[..., 1] / depth, 240 + 600 * 1.5 / depth
        else:
            u = 1880 + 300 * c[..., 0] / np.maximum(np.abs(c[..., 1]) + 2, 1)
            v = 240 + 40 * c[..., 2]
        boxes.append(np.stack([u - 20, v - 60, np.full_like(u, 40), np.full_like(u, 60)], -1))
        centres.append(c)
    with open(path, "wb") as f:
        pickle.dump((boxes, centres), f)


def test_fine_tune_a_sim_checkpoint_on_a_jrdb_layout_pickle(trained, tmp_path):
    _, out, _ = trained
    jrdb_pickle(tmp_path / "jrdb.pkl")
    ft = tmp_path / "ft"
    proc = run_module(
        "model.train", "--data", f"jrdb:{tmp_path / 'jrdb.pkl'}", "--init", out / "best.pt",
        "--epochs", 1, "--out", ft, *SMALL,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    a = torch.load(out / "best.pt", weights_only=False)
    b = torch.load(ft / "best.pt", weights_only=False)
    assert b["model_config"] == a["model_config"]
    assert b["data_config"]["spec"].startswith("jrdb:")
    changed = [
        k for k in a["state_dict"] if not torch.equal(a["state_dict"][k], b["state_dict"][k])
    ]
    assert changed  # the weights moved from the sim checkpoint's
    # fine-tuning steps at a tenth of the from-scratch rate, unless --lr says otherwise
    assert [g["lr"] for g in a["optimizer"]["param_groups"]] == [1e-3]
    assert [g["lr"] for g in b["optimizer"]["param_groups"]] == [1e-4]


def test_bad_input_gets_one_sentence_and_exit_code_2(trained, tmp_path):
    sim, out, idx = trained
    (tmp_path / "x.pt").write_bytes(b"junk")
    cases = [
        (["model.evaluate", "--ckpt", tmp_path / "x.pt", "--data", f"sim:{sim}"],
         "is not a readable torch checkpoint"),
        (["model.evaluate", "--ckpt", tmp_path / "none.pt", "--data", f"sim:{sim}"],
         "no checkpoint at"),
        (["model.train", "--data", f"jrdb:{tmp_path / 'none.pkl'}", "--out", tmp_path / "r"],
         "no such pickle"),
        (["model.train", "--data", f"sim:{sim}", "--init", out / "best.pt", "--model", "lstm",
          "--out", tmp_path / "r", *SMALL], "holds model 'ost', not 'lstm'"),
        (["model.train", "--data", f"sim:{sim}", "--out", tmp_path / "r", "--t-obs", 40,
          "--t-pred", 40], "fewer than --t-obs + --t-pred"),
        (["model.train", "--data", f"sim:{sim}", "--out", tmp_path / "r", "--truth", "box",
          *SMALL], "unknown truth 'box'; use one of: auto, image, front"),
        (["model.evaluate", "--ckpt", out / "best.pt", "--data", f"sim:{sim}", "--truth",
          "box"], "unknown truth 'box'"),
    ]  # fmt: skip
    for args, msg in cases:
        proc = run_module(*args)
        assert proc.returncode == 2, (args, proc.stderr)
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("error: ") and msg in lines[0], proc.stderr
    torch.save({"weights": 1}, tmp_path / "other.pt")
    proc = run_module("model.evaluate", "--ckpt", tmp_path / "other.pt", "--data", f"sim:{sim}")
    assert proc.returncode == 2 and "not a checkpoint written by model.train" in proc.stderr


def test_one_seed_trains_the_same_weights_twice(trained, tmp_path):
    from model.train import main

    sim, _, idx = trained
    states = []
    for k in range(2):
        args = ["--data", f"sim:{sim}", "--model", "ost", "--epochs", 1, "--max-steps", 2,
                "--seed", 7, "--out", tmp_path / f"r{k}", "--index-dir", idx, *SMALL]  # fmt: skip
        assert main([str(a) for a in args]) == 0
        states.append(torch.load(tmp_path / f"r{k}" / "last.pt", weights_only=False)["state_dict"])
    assert all(torch.equal(states[0][n], states[1][n]) for n in states[0])


def _log(out) -> list[dict[str, str]]:
    import csv

    with open(out / "log.csv") as f:
        return list(csv.DictReader(f))


def test_huber_and_masked_draws_reach_the_training_loop(trained, tmp_path):
    from model.train import main

    sim, _, idx = trained
    base = ["--data", f"sim:{sim}", "--model", "ost", "--epochs", 1, "--seed", 3,
            "--index-dir", idx, *SMALL]  # fmt: skip
    runs = {"plain": [], "huber": ["--set", "huber=0.001"], "draws": ["--masked-draws", 2]}
    logs = {}
    for name, extra in runs.items():
        assert main([str(a) for a in [*base, "--out", tmp_path / name, *extra]]) == 0
        logs[name] = _log(tmp_path / name)[-1]
    # Past 0.001 units a coordinate's Huber term is 2 h |e| - h^2, far below e^2 for the
    # errors of an untrained model (0.1-1 units): the logged training loss must fall with it.
    assert float(logs["huber"]["train_loss"]) < 0.2 * float(logs["plain"]["train_loss"])
    # Two draws of the masked targets: each training window twice, so about twice the steps.
    assert int(logs["draws"]["step"]) >= 1.8 * int(logs["plain"]["step"])


def test_masked_draws_are_refused_by_the_stream(trained, tmp_path):
    sim, _, idx = trained
    proc = run_module(
        "model.train", "--data", f"sim:{sim}", "--out", tmp_path / "r", "--stream", "on",
        "--masked-draws", 2, "--index-dir", idx, *SMALL,
    )  # fmt: skip
    assert proc.returncode == 2 and "is not streamed" in proc.stderr, proc.stderr
