"""model.metrics against numbers worked out by hand on tiny arrays."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from model import metrics as M

# One track of 3 frames, 2-D points (pixels). Errors per frame:
#   t0: (3, 4) -> |d| = 5,  |d|^2 = 25
#   t1: (0, 0) -> |d| = 0,  |d|^2 = 0
#   t2: (6, 8) -> |d| = 10, |d|^2 = 100
TRUTH = np.array([[[0.0, 0.0], [10.0, 10.0], [20.0, 0.0]]])
PRED = np.array([[[3.0, 4.0], [10.0, 10.0], [26.0, 8.0]]])


def test_mse_t_is_the_mean_squared_distance_in_pixels():
    # (25 + 0 + 100) / 3 points = 41.666...
    assert M.mse_t(PRED, TRUTH) == pytest.approx(125 / 3)


def test_ost_units_are_the_public_codes_mean_over_coordinates_on_px_over_2048_times_2048():
    # nn.MSELoss on coordinates / 2048: the squared coordinate errors are
    # 9, 16, 0, 0, 36, 64 (sum 125) over 6 coordinates -> mean 125/6 px^2;
    # on /2048 coordinates that is 125/6/2048^2, times 2048 -> 125/6/2048.
    assert M.mse_t(PRED, TRUTH, units="ost") == pytest.approx(125 / 6 / 2048)
    ref = torch.nn.functional.mse_loss(torch.tensor(PRED) / 2048, torch.tensor(TRUTH) / 2048).item()
    assert M.mse_t(PRED, TRUTH, units="ost") == pytest.approx(ref * 2048)


def test_a_mask_leaves_points_out():
    mask = np.array([[True, True, False]])  # drop t2: (25 + 0) / 2
    assert M.mse_t(PRED, TRUTH, mask) == pytest.approx(12.5)
    assert M.ade(PRED, TRUTH, mask) == pytest.approx(2.5)  # (5 + 0) / 2
    # The last valid frame is t1, error 0.
    assert M.fde(PRED, TRUTH, mask) == pytest.approx(0.0)


def test_nan_truth_counts_as_missing_and_nan_at_a_masked_point_is_ignored():
    truth = TRUTH.copy()
    truth[0, 1] = np.nan  # t1 missing: (25 + 100) / 2
    assert M.mse_t(PRED, truth) == pytest.approx(62.5)
    pred = PRED.copy()
    pred[0, 2] = np.nan
    assert M.mse_t(pred, TRUTH, np.array([[True, True, False]])) == pytest.approx(12.5)


def test_ade_fde_ate():
    assert M.ade(PRED, TRUTH) == pytest.approx(5.0)  # (5 + 0 + 10) / 3
    assert M.fde(PRED, TRUTH) == pytest.approx(10.0)  # last frame
    assert M.ate_rmse(PRED, TRUTH) == pytest.approx(math.sqrt(125 / 3))


def test_fde_averages_each_tracks_last_valid_frame():
    # Track 0 ends at t2 (error 10); track 1 (same arrays shifted by 1 px in x at every
    # frame: errors (4, 4), (1, 0), (7, 8)) has t2 masked, so its last valid frame is t1
    # (error 1). FDE = (10 + 1) / 2.
    pred = np.concatenate([PRED, PRED + [1.0, 0.0]])
    truth = np.concatenate([TRUTH, TRUTH])
    mask = np.array([[True, True, True], [True, True, False]])
    assert M.fde(pred, truth, mask) == pytest.approx(5.5)


def test_rpe_trans_rmse_with_delta_one():
    # Increments of pred: (7, 6), (16, -2); of truth: (10, 10), (10, -10).
    # Differences: (-3, -4) -> 25, (6, 8) -> 100; RMSE = sqrt(125 / 2).
    assert M.rpe_trans_rmse(PRED, TRUTH) == pytest.approx(math.sqrt(62.5))
    # Masking t1 breaks both pairs: no pair left.
    assert math.isnan(M.rpe_trans_rmse(PRED, TRUTH, np.array([[True, False, True]])))
    # T <= delta: undefined.
    assert math.isnan(M.rpe_trans_rmse(PRED[:, :1], TRUTH[:, :1]))
    # delta = 2: one pair, (23, 4) vs (20, 0) -> (3, 4) -> 25 -> RMSE 5.
    assert M.rpe_trans_rmse(PRED, TRUTH, delta=2) == pytest.approx(5.0)


def test_world_error_in_metres():
    exact = np.array([[[0.0, 0.0], [1.0, 0.0]]])
    denoised = np.array([[[0.0, 2.0], [1.0, 0.5]]])  # errors 2 and 0.5 m
    assert M.world_error(denoised, exact) == pytest.approx(1.25)


def test_ost_scores_sum_is_mse_d_plus_mse_p_and_torch_inputs_work():
    obs_t, obs_p = TRUTH, PRED  # MSE-D = 125 / 3
    fut_t = np.zeros((1, 2, 2))
    fut_p = np.array([[[1.0, 0.0], [0.0, 2.0]]])  # MSE-P = (1 + 4) / 2
    s = M.ost_scores(torch.tensor(obs_p), torch.tensor(obs_t), fut_p, fut_t)
    assert s["MSE-D"] == pytest.approx(125 / 3)
    assert s["MSE-P"] == pytest.approx(2.5)
    assert s["SUM"] == pytest.approx(125 / 3 + 2.5)
    assert s["FDE"] == pytest.approx(2.0)
    assert s["ADE"] == pytest.approx(1.5)


def test_bad_shapes_and_units_say_so():
    with pytest.raises(ValueError, match="does not match"):
        M.mse_t(PRED, TRUTH[:, :2])
    with pytest.raises(ValueError, match="mask shape"):
        M.mse_t(PRED, TRUTH, np.ones((1, 2), bool))
    with pytest.raises(ValueError, match="unknown units"):
        M.mse_t(PRED, TRUTH, units="m")
    assert math.isnan(M.mse_t(PRED, TRUTH, np.zeros((1, 3), bool)))


def test_evaluation_gives_mse_p_on_the_future_and_over_the_whole_window_by_hand():
    """A stub model off the truth by known pixels: denoised (6, 8) px (100 px^2), the
    decoder's observed frames (3, 0) px (9), its future (0, 4) px (16); 6 + 4 frames, so the
    whole window's MSE-P (the public code's) is (6 * 9 + 4 * 16) / 10 = 11.8 px^2."""
    from test_model_support import hand_batch

    from model.evaluation import evaluate
    from model.objective import Output

    b = hand_batch(t_obs=6, t_pred=4)  # 640 x 480 px per unit

    class Stub(torch.nn.Module):
        def forward(self, batch):
            px = batch.px[:, None, None, :]
            off = torch.zeros_like(batch.out_vis)
            off[:, :, :6] = torch.tensor([3.0, 0.0])
            off[:, :, 6:] = torch.tensor([0.0, 4.0])
            den = batch.out_vis[:, :, :6] + torch.tensor([6.0, 8.0]) / px
            return Output(denoised=den, full=batch.out_vis + off / px, positions=None)

    s = evaluate(Stub(), [b])
    assert s["MSE-D"] == pytest.approx(100.0, rel=1e-4)
    assert s["MSE-P"] == pytest.approx(16.0, rel=1e-4)
    assert s["MSE-P_win"] == pytest.approx(11.8, rel=1e-4)
    assert s["SUM"] == pytest.approx(116.0, rel=1e-4)
    assert s["SUM_win"] == pytest.approx(111.8, rel=1e-4)
    assert s["agents"] == 3  # the padding slot left out


def test_near_scores_leave_out_targets_whose_truth_leaves_the_image_by_hand():
    """Target 0 of window 0 is 1.6 image widths from the image's left edge at one future frame
    (more than one image size from the centre): SUM_near scores the two other targets alone,
    off by (6, 8) px when denoised (100 px^2) and (0, 4) px in the future (16 px^2); target 0
    is off by (30, 40) px everywhere (2500 px^2). A point 1.49 widths out stays near."""
    from test_model_support import hand_batch

    from model.evaluation import evaluate
    from model.objective import Output

    b = hand_batch(t_obs=6, t_pred=4)  # 640 x 480 px per unit; 3 real targets
    b.out_vis[0, 0, 8] = torch.tensor([1.6, 0.5])  # far: x = 1024 px, > 1.5 units
    b.out_vis[1, 0, 2] = torch.tensor([1.49, -0.49])  # near, just

    class Stub(torch.nn.Module):
        def forward(self, batch):
            px = batch.px[:, None, None, :]
            off = torch.zeros_like(batch.out_vis)
            off[:, :, 6:] = torch.tensor([0.0, 4.0])
            den = batch.out_vis[:, :, :6] + torch.tensor([6.0, 8.0]) / px
            den[0, 0] = batch.out_vis[0, 0, :6] + torch.tensor([30.0, 40.0]) / px[0, 0, 0]
            off[0, 0] = torch.tensor([30.0, 40.0])
            return Output(denoised=den, full=batch.out_vis + off / px, positions=None)

    s = evaluate(Stub(), [b])
    assert s["near_share"] == pytest.approx(2 / 3)
    assert s["MSE-D_near"] == pytest.approx(100.0, rel=1e-4)
    assert s["MSE-P_near"] == pytest.approx(16.0, rel=1e-4)
    assert s["SUM_near"] == pytest.approx(116.0, rel=1e-4)
    assert s["MSE-D"] == pytest.approx((6 * 2500 + 12 * 100) / 18, rel=1e-4)
