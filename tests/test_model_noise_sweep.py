"""model.noise_sweep (GPS noise injected at evaluation time) against statistics worked out
from its documented definition, and ``model.evaluate --noise-sweep`` end to end.

Truth used here, independent of the module's constants: strength ``s`` is ``s * 100`` m;
gaussian: per-axis std ``100 s`` m; drift: std ``100 s * sqrt((t+1)/t_obs)`` m at observed
frame ``t``; spike: 5 % of the fixes, offset std ``5 * 100 s`` m; dropout: a share ``s`` of
the fixes. Tolerances are several standard errors of each estimate on the batch used.
"""

from __future__ import annotations

import csv
import dataclasses
import json

import numpy as np
import pytest
import torch
from test_model_cli import jrdb_pickle

from model.data import Batch
from model.noise_sweep import inject, noisy

TYPES = ("gaussian", "spike", "drift", "dropout")
M_SCALES = (50.0, 20.0)  # metres per unit, alternating over the windows


def big_batch(B=4, N=400, L=40, t_obs=30, seed=0, p_ok=0.8) -> Batch:
    """A synthetic batch: ``N`` slots per side (the last 10 % padding, whose fixes are
    marked valid too, so the agent mask alone must keep them), fixes valid with
    probability ``p_ok``, windows with different ``m_scale``."""
    g = torch.Generator().manual_seed(seed)
    agent = torch.ones((B, N), dtype=torch.bool)
    agent[:, -N // 10 :] = False

    def track():
        x = torch.rand((B, N, L, 2), generator=g) - 0.5
        ok = torch.rand((B, N, L), generator=g) < p_ok
        return torch.where(ok.unsqueeze(-1), x, torch.zeros_like(x)), ok

    ig, iok = track()
    og, ook = track()
    vis, vok = track()
    return Batch(
        in_gps=ig, in_gps_ok=iok, in_vis=vis, in_vis_ok=vok, out_gps=og, out_gps_ok=ook,
        out_vis=vis.clone(), out_vis_ok=vok.clone(), out_pos=og.clone(), out_pos_ok=ook.clone(),
        in_agent=agent, out_agent=agent.clone(),
        H=torch.eye(3).expand(B, L, 3, 3).clone(), px=torch.tensor([[640.0, 480.0]] * B),
        origin=torch.zeros((B, 2), dtype=torch.float64),
        m_scale=torch.tensor([M_SCALES[b % 2] for b in range(B)]),
        key=torch.zeros((B, 2), dtype=torch.int64), t_obs=t_obs,
    )  # fmt: skip


def gen(seed=0):
    return torch.Generator().manual_seed(seed)


def metres_diff(new: Batch, old: Batch, m: str) -> torch.Tensor:
    """(B, N, L, 2) the injected difference of modality ``m`` in metres (float64)."""
    d = getattr(new, m).double() - getattr(old, m).double()
    return d * old.m_scale.double()[:, None, None, None]


def hit(b: Batch, m: str) -> torch.Tensor:
    """(B, N, L) the fixes noise may touch: valid, a real agent, an observed frame."""
    side = m.split("_")[0]
    h = getattr(b, f"{m}_ok") & getattr(b, f"{side}_agent").unsqueeze(-1)
    h = h.clone()
    h[:, :, b.t_obs :] = False
    return h


@pytest.mark.parametrize("strength", [0.01, 0.1])
def test_gaussian_std_in_metres_is_the_strength_times_100(strength):
    b = big_batch()
    n = inject(b, "same", "gaussian", strength, gen())
    for m in ("in_gps", "out_gps"):
        d, h = metres_diff(n, b, m), hit(b, m)
        for w in range(2):  # each m_scale on its own: the conversion is per window
            e = d[w::2][h[w::2]]  # (n, 2), ~80k values
            assert e.std().item() == pytest.approx(100 * strength, rel=0.02), (m, w)
            assert abs(e.mean().item()) < 0.02 * 100 * strength


def test_drift_is_a_random_walk_reaching_the_strength_at_the_last_observed_frame():
    b = big_batch(B=4, N=2000, p_ok=1.0)
    s, To = 0.05, b.t_obs
    n = inject(b, "same", "drift", s, gen())
    d, h = metres_diff(n, b, "out_gps"), hit(b, "out_gps")
    sigma = 100 * s
    for t, want in ((To - 1, sigma), (To // 2 - 1, sigma * np.sqrt(0.5)), (0, sigma / np.sqrt(To))):
        e = d[:, :, t][h[:, :, t]]  # 7200 agents x 2 axes
        assert e.std().item() == pytest.approx(want, rel=0.05), t
    # increments are white with std sigma / sqrt(t_obs)
    inc = (d[:, :, 1:To] - d[:, :, : To - 1])[h[:, :, 1:To] & h[:, :, : To - 1]]
    assert inc.std().item() == pytest.approx(100 * s / np.sqrt(To), rel=0.02)


def test_spike_hits_five_percent_of_fixes_with_five_times_the_strength():
    b = big_batch()
    s = 0.03
    n = inject(b, "same", "spike", s, gen())
    d, h = metres_diff(n, b, "in_gps"), hit(b, "in_gps")
    moved = (d != 0).any(-1)
    frac = moved[h].double().mean().item()  # ~86k fixes: standard error 0.0007
    assert frac == pytest.approx(0.05, abs=0.004)
    assert not moved[~h].any()
    assert d[moved].std().item() == pytest.approx(5 * 100 * s, rel=0.04)


@pytest.mark.parametrize("strength", [0.1, 0.3])
def test_dropout_marks_the_strength_share_of_fixes_invalid(strength):
    b = big_batch()
    n = inject(b, "same", "dropout", strength, gen())
    for m in ("in_gps", "out_gps"):
        h, ok = hit(b, m), getattr(n, f"{m}_ok")
        dropped = h & ~ok
        assert dropped[h].double().mean().item() == pytest.approx(strength, abs=0.006)
        assert (getattr(n, m)[dropped] == 0).all()  # stored as model.data stores missing fixes
        kept = ~dropped
        assert torch.equal(getattr(n, m)[kept], getattr(b, m)[kept])
        assert torch.equal(ok | dropped, getattr(b, f"{m}_ok"))  # nothing made valid


@pytest.mark.parametrize("kind", TYPES)
def test_invalid_fixes_padding_and_future_frames_are_untouched(kind):
    b = big_batch(B=2, N=100)
    n = inject(b, "same", kind, 0.1, gen())
    for m in ("in_gps", "out_gps"):
        rest = ~hit(b, m)
        assert torch.equal(getattr(n, m)[rest], getattr(b, m)[rest]), m
        assert torch.equal(getattr(n, f"{m}_ok")[rest], getattr(b, f"{m}_ok")[rest]), m
        assert (getattr(n, m) != getattr(b, m)).any() or kind == "dropout"
    for f in ("in_vis", "out_vis", "out_pos", "in_vis_ok", "out_vis_ok", "H", "m_scale"):
        assert torch.equal(getattr(n, f), getattr(b, f)), f


@pytest.mark.parametrize(
    ("mode", "kind"), [*(("same", k) for k in TYPES), ("cross", "cross_mixed")]
)
def test_strength_zero_gives_the_batch_back_and_the_input_is_never_changed(mode, kind):
    b = big_batch(B=2, N=50)
    before = {f.name: getattr(b, f.name) for f in dataclasses.fields(b)}
    before = {k: v.clone() if isinstance(v, torch.Tensor) else v for k, v in before.items()}
    z = inject(b, mode, kind, 0.0, gen())
    n = inject(b, mode, kind, 0.1, gen())
    assert z is not b and n is not b
    for k, v in before.items():
        if isinstance(v, torch.Tensor):
            assert torch.equal(getattr(z, k), v) and torch.equal(getattr(b, k), v), k
        else:
            assert getattr(z, k) == v, k
    field = "out_gps_ok" if kind == "dropout" else "out_gps"
    assert not torch.equal(getattr(n, field), getattr(b, field))  # and 0.1 does change it


@pytest.mark.parametrize("kind", TYPES)
def test_one_seed_gives_one_result_and_another_seed_another(kind):
    b = big_batch(B=2, N=50)
    runs = [list(noisy([b, b], "same", kind, 0.05, seed)) for seed in (4, 4, 5)]
    for m in ("in_gps", "out_gps", "in_gps_ok", "out_gps_ok"):
        for x, y in zip(runs[0], runs[1], strict=True):
            assert torch.equal(getattr(x, m), getattr(y, m)), m
    assert not torch.equal(runs[0][1].out_gps, runs[0][0].out_gps) or kind == "dropout"
    field = "out_gps_ok" if kind == "dropout" else "out_gps"
    assert not torch.equal(getattr(runs[0][0], field), getattr(runs[2][0], field))


def _shape(d: torch.Tensor, h: torch.Tensor, To: int) -> tuple[float, float]:
    """(std at the first observed frame, std at the last) of a metres difference."""
    return d[:, :, 0][h[:, :, 0]].std().item(), d[:, :, To - 1][h[:, :, To - 1]].std().item()


def test_same_perturbs_both_modalities_and_cross_gives_each_its_own_type():
    b = big_batch(B=4, N=1000, p_ok=1.0)
    s, To = 0.05, b.t_obs
    sigma, first = 100 * s, 100 * s / np.sqrt(To)
    white, walk = (sigma, sigma), (first, sigma)
    for mode, kind, want in (("same", "gaussian", {"in_gps": white, "out_gps": white}),
                             ("same", "drift", {"in_gps": walk, "out_gps": walk}),
                             ("cross", "cross_mixed", {"in_gps": white, "out_gps": walk})):  # fmt: skip
        n = inject(b, mode, kind, s, gen())
        for m, (w0, w1) in want.items():
            got = _shape(metres_diff(n, b, m), hit(b, m), To)
            assert got == pytest.approx((w0, w1), rel=0.06), (mode, m, got)


def test_bad_noise_flags_get_one_sentence_and_exit_code_2(tmp_path, capsys):
    from model.evaluate import main

    base = ["--ckpt", tmp_path / "none.pt", "--data", f"jrdb:{tmp_path / 'x.pkl'}"]
    cases = [
        (["--noise-strengths", "0,0.1"], "--noise-strengths narrows the noise sweep; add --noise-sweep"),
        (["--noise-sweep", "--noise-types", "gauss"], "--noise-types 'gauss' is not a comma-separated list of: gaussian"),
        (["--noise-sweep", "--noise-modes", "both"], "--noise-modes 'both' is not a comma-separated"),
        (["--noise-sweep", "--noise-strengths", "0,-1"], "is not a comma-separated list of numbers >= 0"),
        (["--noise-sweep", "--noise-strengths", "a"], "is not a comma-separated list of numbers >= 0"),
        (["--noise-sweep", "--noise-modes", "cross", "--noise-types", "spike"], "add same to --noise-modes"),
        (["--noise-sweep"], "no checkpoint at"),
    ]  # fmt: skip
    for extra, msg in cases:
        assert main([str(a) for a in [*base, *extra]]) == 2, extra
        lines = capsys.readouterr().err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("error: ") and msg in lines[0], lines


@pytest.fixture(scope="module")
def cv_ckpt(tmp_path_factory):
    """A constant-velocity checkpoint (no learning) and a small JRDB-layout pickle whose
    pixels are a ground-plane camera of the centres, 6 agents a window (the in-sight pairs
    fix the camera: noise on them can only cost)."""
    from model.train import main

    base = tmp_path_factory.mktemp("noise")
    jrdb_pickle(base / "jrdb.pkl", N=6, planar=True)
    data = f"jrdb:{base / 'jrdb.pkl'}"
    args = ["--data", data, "--model", "cv", "--epochs", 1, "--t-obs", 20, "--t-pred", 20,
            "--out", base / "cv", "--quiet"]  # fmt: skip
    assert main([str(a) for a in args]) == 0
    return base / "cv" / "best.pt", data


def test_evaluate_noise_sweep_writes_every_run_and_gaussian_noise_costs_accuracy(
    cv_ckpt, tmp_path, capsys
):
    from model.evaluate import main

    ckpt, data = cv_ckpt
    base = ["--ckpt", ckpt, "--data", data, "--split", "all"]
    assert main([str(a) for a in [*base, "--out", tmp_path / "plain"]]) == 0
    sweep = [*base, "--noise-sweep", "--noise-strengths", "0,0.1", "--noise-seed", 3]
    assert main([str(a) for a in [*sweep, "--out", tmp_path / "a"]]) == 0
    out = capsys.readouterr()
    assert "model | mode | type | strength | MSE-D | MSE-P | ATE-RMSE | RPE-RMSE | FDE" in out.out
    assert "noise sweep" in out.err  # the progress bar
    assert main([str(a) for a in [*sweep, "--out", tmp_path / "b", "--quiet"]]) == 0
    assert "noise sweep" not in capsys.readouterr().err
    rows = list(csv.DictReader(open(tmp_path / "a" / "noise_sweep.csv")))
    runs = [(r["noise_mode"], r["noise_type"], float(r["noise_strength"])) for r in rows]
    assert runs == [("same", k, s) for k in TYPES for s in (0.0, 0.1)] + [
        ("cross", "cross_mixed", 0.0),
        ("cross", "cross_mixed", 0.1),
    ]
    for name in ("noise_sweep.csv", "noise_sweep.json"):  # the same for a seed
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()
    plain = json.loads((tmp_path / "plain" / "eval.json").read_text())["rows"][0]
    by = {(r["noise_type"], float(r["noise_strength"])): r for r in rows}
    for key in ("MSE-D", "MSE-P", "ATE-RMSE", "FDE"):
        for k in (*TYPES, "cross_mixed"):  # strength 0 is the plain evaluation
            assert float(by[k, 0.0][key]) == pytest.approx(plain[key], rel=1e-9), (k, key)
        assert float(by["gaussian", 0.1][key]) > 1.5 * float(by["gaussian", 0.0][key]), key
    meta = json.loads((tmp_path / "a" / "noise_sweep.json").read_text())
    assert meta["noise_seed"] == 3 and len(meta["rows"]) == 10
