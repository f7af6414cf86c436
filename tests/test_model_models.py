"""Every model's contract on hand-made batches, the geometry they rest on, the Kalman
smoother against filterpy, and the OST loss falling on a small sim set."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from test_model_support import T_OBS, T_PRED, hand_batch, sim_dataset

from model import kalman
from model.baselines import build_model
from model.config import MODELS, ModelConfig, model_config
from model.layers import dlt_homography, fill_gaps, project
from model.objective import losses

TINY = {"t_obs": 6, "t_pred": 4, "d_model": 16, "layers": 1, "heads": 2}


@pytest.mark.parametrize("name", list(MODELS))
def test_every_model_answers_with_the_shapes_of_the_contract(name):
    torch.manual_seed(0)
    b = hand_batch(noise=0.01)
    model = build_model(model_config(name, **TINY))
    out = model(b)
    B, O = b.out_gps.shape[:2]
    assert out.denoised.shape == (B, O, 6, 2)
    assert out.full.shape == (B, O, 10, 2)
    assert out.future(6).shape == (B, O, 4, 2)
    assert torch.isfinite(out.full).all() and torch.isfinite(out.denoised).all()
    if out.positions is not None:
        assert out.positions.shape == (B, O, 6, 2)
    parts = losses(out, b)
    assert torch.isfinite(parts["loss"])
    d = {k: float(v.detach()) for k, v in parts.items()}
    assert d["loss"] == pytest.approx(d["denoise"] + d["pred"])
    if model.trainable:
        parts["loss"].backward()
        grads = [p.grad for p in model.parameters() if p.grad is not None]
        assert grads and any(float(g.abs().sum()) > 0 for g in grads)


def test_padding_agents_change_nothing():
    """A padded in-sight slot (in_agent False) may hold anything."""
    torch.manual_seed(0)
    model = build_model(model_config("ost", **TINY)).eval()
    b = hand_batch()
    out1 = model(b)
    b.in_gps[1, -1] = 123.0
    b.in_vis[1, -1] = -55.0
    out2 = model(b)
    torch.testing.assert_close(out1.full, out2.full)


def test_the_oracle_projects_clean_positions_onto_the_visual_truth_before_training():
    # SDE starts as the identity (zero-initialised residual), so with clean GPS and the
    # true camera the denoised projection is the truth and L_denoise is 0.
    b = hand_batch(noise=0.0)
    out = build_model(model_config("ost-oracle", **TINY))(b)
    ok = b.out_agent
    torch.testing.assert_close(out.denoised[ok], b.out_vis[:, :, :6][ok], atol=1e-5, rtol=0)
    # ... and the decoder starts as "hold the last projected point".
    torch.testing.assert_close(out.full[:, :, 6:], out.denoised[:, :, -1:].expand(-1, -1, 4, -1))


def test_dlt_recovers_a_perspective_camera_from_four_or_more_pairs():
    H = np.array([[0.5, 0.1, 0.3], [0.02, 0.4, 0.5], [0.1, 0.05, 1.0]])
    b = hand_batch(A=5, H=H)
    ok = b.in_agent.unsqueeze(-1).expand(-1, -1, b.in_gps.shape[2])
    Hd = dlt_homography(b.in_gps, b.in_vis, ok, half_window=0)
    p = project(Hd.unsqueeze(1).expand(-1, 2, -1, -1, -1), b.out_gps)
    torch.testing.assert_close(p, b.out_vis, atol=1e-4, rtol=0)


def test_projection_divides_by_depth():
    H = torch.tensor([[2.0, 0, 0], [0, 2.0, 0], [0, 0, 4.0]])  # (x, y) -> (x/2, y/2)
    s = torch.tensor([[1.0, -3.0]])
    torch.testing.assert_close(project(H.expand(1, 3, 3), s), torch.tensor([[0.5, -1.5]]))


def test_projection_is_exact_near_the_image_and_squashed_smoothly_beyond():
    H = torch.eye(3).expand(1, 3, 3)  # (x, y) -> (x, y)
    s = torch.tensor([[0.9, 0.2], [5.0, -3.0], [3.0, 0.5]])
    p = project(H.expand(3, 3, 3), s, reach=0.5, centre=0.5, margin=0.1)
    # within 0.5 of the centre: exact; beyond: 0.5 + 0.5 + 0.1 tanh((|p - 0.5| - 0.5) / 0.1)
    far = 1.0 + 0.1 * np.tanh(4.0 / 0.1)
    expect = [[0.9, 0.2], [far, 0.5 - (far - 0.5)], [1.0 + 0.1 * np.tanh(2.0 / 0.1), 0.5]]
    torch.testing.assert_close(p, torch.tensor(expect, dtype=torch.float32), atol=1e-6, rtol=0)
    # the margin defaults to the reach: at most 2 * reach from the centre
    q = project(H, torch.tensor([[3.0, 0.5]]), reach=0.5)
    torch.testing.assert_close(
        q, torch.tensor([[1.0 + 0.5 * np.tanh(2.0 / 0.5), 0.5]], dtype=torch.float32)
    )


def test_the_learned_image_range_starts_at_the_config_and_keeps_its_floor():
    from model.ost import MARGIN_MIN, REACH_MIN

    model = build_model(model_config("ost", vpp_reach=0.4, vpp_margin=0.15, **TINY))
    sq = model.squash()
    torch.testing.assert_close(sq["reach"], torch.tensor([0.4, 0.4]))
    torch.testing.assert_close(sq["margin"], torch.tensor([0.15, 0.15]))
    torch.testing.assert_close(sq["centre"], torch.tensor([0.5, 0.5]))
    with torch.no_grad():  # however far training pushes them, neither reaches 0
        model._reach.fill_(-80.0)
        model._margin.fill_(-80.0)
    sq = model.squash()
    assert REACH_MIN == 0.05 and MARGIN_MIN == 0.02
    torch.testing.assert_close(sq["reach"], torch.tensor([0.05, 0.05]))
    torch.testing.assert_close(sq["margin"], torch.tensor([0.02, 0.02]))


def test_set_overrides_are_typed_and_bad_ones_named():
    from model.config import parse_sets
    from model.errors import DataError

    got = parse_sets(["vpp_reach=0.25", "sde=false", "d_model=32", "opd_prior=cv"])
    assert got == {"vpp_reach": 0.25, "sde": False, "d_model": 32, "opd_prior": "cv"}
    assert isinstance(got["d_model"], int)
    with pytest.raises(DataError, match="bogus"):
        parse_sets(["bogus=1"])
    with pytest.raises(DataError, match="not a int"):
        parse_sets(["d_model=abc"])
    with pytest.raises(DataError, match="not a bool"):
        parse_sets(["sde=maybe"])


def test_fill_gaps_holds_the_last_valid_fix_and_back_fills_the_start():
    x = torch.tensor([[[0.0], [1.0], [2.0], [3.0], [4.0]]])
    ok = torch.tensor([[False, True, False, False, True]])
    assert fill_gaps(x, ok)[0, :, 0].tolist() == [1.0, 1.0, 1.0, 1.0, 4.0]
    assert fill_gaps(x, torch.zeros_like(ok))[0, :, 0].tolist() == [0.0] * 5


def test_kalman_smoother_matches_filterpy():
    from filterpy.kalman import KalmanFilter

    g = np.random.default_rng(1)
    T, q, r = 25, 1e-3, 0.05
    truth = np.cumsum(g.normal(0, 0.1, (T, 2)), 0)
    z = truth + g.normal(0, np.sqrt(r), (T, 2))
    ok = np.ones(T, bool)
    ok[[3, 4, 10]] = False
    kf = KalmanFilter(dim_x=4, dim_z=2)
    kf.F, kf.H = kalman.F.copy(), kalman.H.copy()
    kf.Q, kf.R = kalman.process_noise(q), r * np.eye(2)
    x0, P0 = kalman.initial_state(z[None], ok[None], r)
    kf.x, kf.P = x0[0].copy(), P0[0].copy()
    # filterpy's batch_filter predicts before its first update; ours does not predict at
    # frame 0, so hand filterpy the state one step back.
    kf.x = np.linalg.solve(kalman.F, kf.x)
    kf.P = np.linalg.solve(kalman.F, (kf.P - kf.Q)) @ np.linalg.inv(kalman.F).T
    zs = [z[t] if ok[t] else None for t in range(T)]
    mu, cov, _, _ = kf.batch_filter(zs)
    xs, _, _, _ = kf.rts_smoother(mu, cov)
    ours = kalman.smooth(z[None], ok[None], q, r)[0]
    np.testing.assert_allclose(ours, xs[:, :2], atol=1e-8)


def test_config_round_trips_and_rejects_unknown_fields():
    cfg = model_config("ost-no-mpe", t_obs=7)
    assert ModelConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(Exception, match="unknown fields"):
        ModelConfig.from_dict({**cfg.to_dict(), "bogus": 1})
    with pytest.raises(Exception, match="unknown model"):
        model_config("nope")


def test_ost_loss_falls_on_a_small_sim_set(tmp_path_factory):
    from model.data import Collate, DataConfig, open_data

    root = sim_dataset(tmp_path_factory.getbasetemp())
    cfg = DataConfig(spec=f"sim:{root}", t_obs=T_OBS, t_pred=T_PRED, stride=5)
    ds = open_data(cfg, "train")
    assert len(ds) >= 4
    torch.manual_seed(0)
    model = build_model(model_config("ost", t_obs=T_OBS, t_pred=T_PRED, d_model=32, layers=1))
    batch = Collate(T_OBS)([ds[k] for k in range(min(len(ds), 16))])
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    first = float(losses(model(batch), batch)["loss"].detach())
    for _ in range(40):
        opt.zero_grad()
        loss = losses(model(batch), batch)["loss"]
        loss.backward()
        opt.step()
    last = float(losses(model(batch), batch)["loss"].detach())
    assert last < 0.5 * first, (first, last)


def test_the_world_loss_adds_the_weighted_error_to_the_exact_track():
    from model.objective import Output

    b = hand_batch(noise=0.0)
    To = 6
    b.out_pos_ok[:] = True
    pos = b.out_pos[:, :, :To] + 0.1  # 0.1 unit off on both axes: squared error 0.01
    out = Output(denoised=b.out_vis[:, :, :To], full=b.out_vis, positions=pos)
    plain = losses(out, b)
    assert "world" not in plain and float(plain["loss"]) == pytest.approx(0.0, abs=1e-12)
    got = losses(out, b, world=2.0)
    assert float(got["world"]) == pytest.approx(0.01, rel=1e-5)
    assert float(got["loss"]) == pytest.approx(0.02, rel=1e-5)
    # padded slots do not count
    b.out_agent[:] = False
    b.out_agent[0, 0] = True
    assert float(losses(out, b, world=1.0)["world"]) == pytest.approx(0.01, rel=1e-5)


def test_the_world_loss_is_left_out_where_the_batch_holds_no_exact_track():
    """Real windows (Vi-Fi, JRDB) carry no clean track: the OST config's world weight then
    adds nothing, so the sim default trains and fine-tunes on real data as the paper's."""
    from model.objective import Output

    b = hand_batch(noise=0.0)
    b.out_pos_ok[:] = False
    out = Output(denoised=b.out_vis[:, :, :6] + 0.1, full=b.out_vis, positions=b.out_pos[:, :, :6])
    got = losses(out, b, world=1.0)
    assert "world" not in got
    assert float(got["loss"]) == pytest.approx(float(losses(out, b)["loss"]))


def test_the_ost_models_learn_from_the_exact_track_on_sim_and_the_baselines_do_not():
    for name in MODELS:
        w = model_config(name).world_loss
        if name.startswith("ost") and name != "ost-no-sde":
            assert w == 1.0, name
        else:  # the baselines as the paper trains them; no-sde has no denoised track
            assert w == 0.0, name
    assert ModelConfig.from_dict({"name": "ost"}).world_loss == 0.0  # old checkpoints


def test_the_decoders_priors_hold_continue_or_average_the_observed_track_by_hand():
    from model.ost import extrapolate

    v = torch.tensor([[[[0.0, 0.0], [2.0, 1.0], [4.0, 5.0]]]])  # (1, 1, 3, 2)
    hold = extrapolate(v, 5, "hold")
    assert torch.equal(hold[0, 0, 3:], torch.tensor([[4.0, 5.0], [4.0, 5.0]]))
    cv = extrapolate(v, 5, "cv", last=2)  # velocity ((4, 5) - (0, 0)) / 2 = (2, 2.5)
    assert torch.allclose(cv[0, 0, 3:], torch.tensor([[6.0, 7.5], [8.0, 10.0]]))
    mean = extrapolate(v, 5, "mean")  # the observed frames' mean (2, 2)
    assert torch.allclose(mean[0, 0, 3:], torch.tensor([[2.0, 2.0], [2.0, 2.0]]))
    assert all(torch.equal(x[:, :, :3], v) for x in (hold, cv, mean))
    with pytest.raises(ValueError, match="hold, cv or mean"):
        extrapolate(v, 5, "last")


def test_the_linear_prior_starts_as_hold_and_learns_its_map_along_time():
    from model.ost import hold_map

    lin = hold_map(3, 5)  # worked by hand: frames 0-2 kept, frames 3-4 = frame 2
    x = torch.tensor([[0.0, 2.0, 4.0], [0.0, 1.0, 5.0]])  # (coordinates, T_obs)
    assert torch.equal(lin(x), torch.tensor([[0.0, 2.0, 4.0, 4.0, 4.0], [0.0, 1.0, 5.0, 5.0, 5.0]]))
    torch.manual_seed(0)
    model = build_model(model_config("ost", opd_prior="linear", **TINY))
    b = hand_batch()
    out = model(b)  # the decoder's residual starts at zero: the future holds the last point
    torch.testing.assert_close(out.full[:, :, TINY["t_obs"] :], out.denoised[:, :, -1:].expand_as(
        out.full[:, :, TINY["t_obs"] :]))  # fmt: skip
    losses(out, b)["loss"].backward()
    assert float(model.opd_base.weight.grad.abs().sum()) > 0  # the map itself is learned
    assert build_model(model_config("ost", opd_prior="hold", **TINY)).opd_base is None


def test_the_world_prior_continues_the_positions_in_metres_and_projects_them_by_hand():
    # A perspective camera: a walker at constant velocity on the ground moves along a
    # curve in the image, which no map along time of the pixels continues exactly.
    H = np.array([[0.4, 0.1, 0.5], [-0.05, 0.3, 0.6], [0.3, -0.4, 1.0]])
    b = hand_batch(noise=0.0, H=H)
    To, Tp = TINY["t_obs"], TINY["t_pred"]
    torch.manual_seed(0)
    cfg = model_config("ost-oracle", opd_prior="world", vpp_samples=0, vpp_reach=50.0, **TINY)
    model = build_model(cfg).eval()
    ok = b.out_agent
    with torch.no_grad():
        held = model(b).full[:, :, To:]  # at the start: the last position, held, projected
        torch.testing.assert_close(held[ok], b.out_vis[:, :, To - 1 : To].expand_as(held)[ok])
        # the map set to constant velocity in metres: frame To-1+k = last - k * (x_{To-2} - last)
        w = model.opd_base.weight
        for k in range(1, Tp + 1):
            w[To - 1 + k].zero_()
            w[To - 1 + k, To - 2] = -float(k)
        fut = model(b).full[:, :, To:]
    # the hand batch's own projection of its constant-velocity tracks (numpy, in the helper)
    torch.testing.assert_close(fut[ok], b.out_vis[:, :, To:][ok], atol=1e-5, rtol=1e-5)
    # continuing the pixels at constant velocity instead misses the curve
    v = b.out_vis[:, :, :To]
    k = torch.arange(1, Tp + 1, dtype=v.dtype)[None, None, :, None]
    cv_px = v[:, :, -1:] + k * (v[:, :, -1:] - v[:, :, -2:-1])
    assert float((cv_px - b.out_vis[:, :, To:])[ok].abs().max()) > 50 * 1e-5
    # with the expected projection, the spread's growth is learned
    model = build_model(model_config("ost", opd_prior="world", **TINY))
    losses(model(b), b)["loss"].backward()
    assert float(model._growth.grad.abs()) > 0 and float(model.opd_base.weight.grad.abs().sum()) > 0


def test_a_bad_decoder_prior_is_one_sentence():
    from model.errors import DataError

    with pytest.raises(DataError, match="opd_prior='last' is not one of hold, cv, mean"):
        model_config("ost", opd_prior="last")
    with pytest.raises(DataError, match=r"opd_prior=world projects .* \(vpp=False\)"):
        model_config("ost-no-vpp", opd_prior="world")


def test_the_huber_loss_is_l2_below_its_threshold_and_linear_past_it_by_hand():
    from model.objective import masked_mse

    truth = torch.zeros(1, 2, 2)
    pred = torch.tensor([[[0.1, -0.2], [1.0, -3.0]]])  # per coordinate errors
    ok = torch.tensor([[True, True]])
    # L2: (0.01 + 0.04 + 1 + 9) / 4
    assert float(masked_mse(pred, truth, ok)) == pytest.approx(10.05 / 4)
    # huber 0.5: 0.01, 0.04 below; 2 * 0.5 * 1 - 0.25 = 0.75, 2 * 0.5 * 3 - 0.25 = 2.75
    assert float(masked_mse(pred, truth, ok, huber=0.5)) == pytest.approx(3.55 / 4)
    # an invalid point counts for nothing, whatever its error
    ok2 = torch.tensor([[True, False]])
    assert float(masked_mse(pred, truth, ok2, huber=0.5)) == pytest.approx(0.05 / 2)


def test_the_expected_projection_averages_the_draws_projections_by_hand():
    from model.ost import _draws, expected_projection

    # (x, y, 1) -> (x, 1, y): u = x / y, v = 1 / y; the position (0, 2), draws (0, +-1)
    M = torch.tensor([[1.0, 0, 0], [0, 0, 1], [0, 1, 0]]).expand(1, 3, 3)
    s = torch.tensor([[0.0, 2.0]])
    eps = torch.tensor([[0.0, 1.0], [0.0, -1.0]])
    wide = {"reach": 100.0, "centre": 0.0}
    got = expected_projection(M, s, torch.ones(1, 2), eps, **wide)
    # points (0, 3) and (0, 1): v = (1/3 + 1) / 2 = 2/3, where the position projects to 1/2
    assert torch.allclose(got, torch.tensor([[0.0, 2.0 / 3.0]]))
    assert torch.allclose(project(M, s, **wide), torch.tensor([[0.0, 0.5]]))
    assert torch.allclose(
        expected_projection(M, s, torch.zeros(1, 2), eps, **wide), project(M, s, **wide)
    )
    # the draws: fixed whatever the global seed, in antithetic pairs
    torch.manual_seed(1)
    a = _draws(8)
    torch.manual_seed(2)
    assert torch.equal(a, _draws(8)) and torch.equal(a[:4], -a[4:])


def test_ost_with_vpp_samples_learns_a_spread_and_keeps_the_contract():
    torch.manual_seed(0)
    b = hand_batch(noise=0.01)
    model = build_model(model_config("ost", **TINY, vpp_samples=16))
    assert model.eps.shape == (16, 2) and model.sde.net.out.out_features == 4
    out = model(b)
    assert out.denoised.shape == (2, 2, 6, 2) and torch.isfinite(out.full).all()
    losses(out, b)["loss"].backward()
    assert model._sigma.grad is not None and bool(model._sigma.grad.abs().sum() > 0)


def test_checkpoints_from_before_the_expected_projection_load_as_point_projections():
    cfg = model_config("ost", **TINY).to_dict()
    assert cfg["vpp_samples"] == 32
    del cfg["vpp_samples"]  # a checkpoint written before the field
    old = ModelConfig.from_dict(cfg)
    assert old.vpp_samples == 0 and build_model(old).eps is None
    assert build_model(model_config("ost-no-vpp", **TINY)).sde.net.out.out_features == 2


def test_checkpoints_from_before_the_decoder_prior_load_holding_the_last_point():
    cfg = model_config("ost", **TINY).to_dict()
    assert cfg["opd_prior"] == "world"  # the default since the world prior
    del cfg["opd_prior"]  # a checkpoint written before the field
    old = ModelConfig.from_dict(cfg)
    assert old.opd_prior == "hold" and build_model(old).opd_base is None
    assert model_config("ost-no-vpp").opd_prior == "linear"  # nothing to project through


def test_normalised_dlt_beats_the_plain_one_on_noisy_pairs_of_a_known_camera():
    """Hartley's normalisation: pairs of a perspective camera, ground points about (3, -2)
    units with 0.03-unit noise (1.5 m at 50 m a unit), as the sim's fixes are biased. Both
    DLTs are exact on clean pairs; on the noisy ones the normalised one's reprojection error
    of the clean points is lower, in every one of 8 windows."""
    H = np.array([[0.5, 0.1, 0.3], [0.02, 0.4, 0.5], [0.1, 0.05, 1.0]])
    b = hand_batch(B=8, A=6, H=H, seed=3)
    clean = b.in_gps + torch.tensor([3.0, -2.0])  # the same camera, moved under the points
    shift = torch.tensor([[1.0, 0, -3.0], [0, 1.0, 2.0], [0, 0, 1.0]], dtype=torch.float64)
    Hs = torch.tensor(H) @ shift  # maps the moved points to the same pixels
    q = torch.cat([clean.double(), torch.ones_like(clean[..., :1]).double()], -1) @ Hs.T
    vis = (q[..., :2] / q[..., 2:]).float()
    ok = torch.ones(clean.shape[:-1], dtype=torch.bool)
    for norm in (True, False):
        Hd = dlt_homography(clean, vis, ok, half_window=0, normalise=norm)
        p = project(Hd.unsqueeze(1).expand(-1, 6, -1, -1, -1), clean)
        torch.testing.assert_close(p, vis, atol=1e-3, rtol=0)
    noisy = (
        clean
        + 0.03 * torch.from_numpy(np.random.default_rng(0).standard_normal(clean.shape)).float()
    )
    err = {}
    for norm in (True, False):
        Hd = dlt_homography(noisy, vis, ok, half_window=0, normalise=norm)
        p = project(Hd.unsqueeze(1).expand(-1, 6, -1, -1, -1), clean)
        err[norm] = (p - vis).norm(dim=-1).mean(dim=(1, 2))  # (8,) per window
    assert (err[True] < err[False]).all(), err
