"""Observation and action spaces, and the action's pixel convention.

Shapes use ``To = t_obs``, ``L = t_obs + t_pred``, ``A = max_in_sight`` and
``B = max_out_of_sight``. Every key is a finite :class:`~gymnasium.spaces.Box`; values
beyond a bound are clipped to it (the exact values are in ``info``). Masks are 0/1 int8.

=================  ==============  =======  ==================================================
key                shape           bounds   meaning
=================  ==============  =======  ==================================================
``in_center``      (To, A, 2)      -1, 2    in-sight centres ``u / W, v / H`` where visible, else 0
``in_box``         (To, A, 4)      -1, 2    in-sight boxes ``x1/W, y1/H, x2/W, y2/H`` (same frames)
``in_visible``     (To, A)         0, 1     the in-sight agent is detected at that frame
``in_gps``         (To, A, 2)      +-20     noisy fixes in the sensor frame / ``gps_scale``, else 0
``in_gps_valid``   (To, A)         0, 1     a fix exists (dropout)
``in_mask``        (A,)            0, 1     a real agent in the slot
``in_type``        (A,)            0, 5     0 none, 1 pedestrian, 2 vehicle, 3 truck, 4 bus, 5 bicycle
``out_gps``        (To, B, 2)      +-20     out-of-sight agents' noisy fixes, as ``in_gps``
``out_gps_valid``  (To, B)         0, 1
``out_mask``       (B,)            0, 1
``out_type``       (B,)            0, 5
``ego_motion``     (To, 3)         +-20     the ego's noisy odometry: x, y (/ ``gps_scale``) and
                                            yaw (rad) relative to its pose at the window's start
``camera``         (L, 3, 4)       +-1e6    with ``expose_camera``: maps sensor-frame points
                                            ``(x, y, z, 1)`` (units) to ``(u/W, v/H, 1) * w``
``camera_pose``    (L, 6)          +-1e3    with ``expose_camera``: the true camera pose in each
                                            frame's sensor frame: x, y, z (units), yaw relative
                                            to the frame's x axis, pitch, roll (rad)
=================  ==============  =======  ==================================================

With ``flat_obs`` every key is its row-major flattening to 1-D (same bounds).

The action is ``Box(-1, 1, (B, L, 2))``: slot ``b``'s image position over the window's
``L`` frames (the first ``To`` are the denoised track, the rest the prediction); with
``action_keyframes = K`` it is ``(B, K, 2)``, K points at frames ``linspace(0, L - 1, K)``
linearly interpolated to every frame (:func:`expand_action`). Positions are in
centred image units scaled by ``action_reach`` ``r``: ``u = W / 2 * (1 + r * a_u)``,
``v = H / 2 * (1 + r * a_v)``; ``r = 2`` reaches half an image beyond each edge.
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces

from ost_env.config import EnvConfig

AGENT_TYPES = ("pedestrian", "vehicle", "truck", "bus", "bicycle")  # codes 1..5; 0 = none
PIX_LOW, PIX_HIGH = -1.0, 2.0  # normalised pixel bounds of observations
GPS_MAX = 20.0  # sensor units (x gps_scale metres)
CAMERA_MAX = 1.0e6
POSE_MAX = 1.0e3


def shapes(cfg: EnvConfig) -> dict[str, tuple[tuple[int, ...], float, float, type]]:
    """Each observation key's (structured shape, low, high, dtype)."""
    To, L, A, B = cfg.t_obs, cfg.length, cfg.max_in_sight, cfg.max_out_of_sight
    f, i = np.float32, np.int8
    out = {
        "in_center": ((To, A, 2), PIX_LOW, PIX_HIGH, f),
        "in_box": ((To, A, 4), PIX_LOW, PIX_HIGH, f),
        "in_visible": ((To, A), 0, 1, i),
        "in_gps": ((To, A, 2), -GPS_MAX, GPS_MAX, f),
        "in_gps_valid": ((To, A), 0, 1, i),
        "in_mask": ((A,), 0, 1, i),
        "in_type": ((A,), 0, len(AGENT_TYPES), i),
        "out_gps": ((To, B, 2), -GPS_MAX, GPS_MAX, f),
        "out_gps_valid": ((To, B), 0, 1, i),
        "out_mask": ((B,), 0, 1, i),
        "out_type": ((B,), 0, len(AGENT_TYPES), i),
        "ego_motion": ((To, 3), -GPS_MAX, GPS_MAX, f),
    }
    if cfg.expose_camera:
        out["camera"] = ((L, 3, 4), -CAMERA_MAX, CAMERA_MAX, f)
        out["camera_pose"] = ((L, 6), -POSE_MAX, POSE_MAX, f)
    return out


def observation_space(cfg: EnvConfig) -> spaces.Dict:
    """The observation space of ``cfg`` (structured, or 1-D keys with ``flat_obs``)."""
    out = {}
    for key, (shape, lo, hi, dtype) in shapes(cfg).items():
        if cfg.flat_obs:
            shape = (int(np.prod(shape)),)
        out[key] = spaces.Box(low=lo, high=hi, shape=shape, dtype=dtype)
    return spaces.Dict(out)


def action_space(cfg: EnvConfig) -> spaces.Box:
    """``Box(-1, 1, (max_out_of_sight, K, 2), float32)``, ``K = action_keyframes`` or, when
    that is 0, ``t_obs + t_pred`` (one point per frame)."""
    K = cfg.action_keyframes or cfg.length
    return spaces.Box(-1.0, 1.0, shape=(cfg.max_out_of_sight, K, 2), dtype=np.float32)


def keyframe_matrix(K: int, L: int) -> np.ndarray:
    """(L, K) linear interpolation from ``K`` keyframes at frames ``linspace(0, L - 1, K)``
    to every frame (K = 1: constant)."""
    if K == 1:
        return np.ones((L, 1))
    key = np.linspace(0.0, L - 1.0, K)
    M = np.zeros((L, K))
    for k in range(K):
        e = np.zeros(K)
        e[k] = 1.0
        M[:, k] = np.interp(np.arange(L, dtype=np.float64), key, e)
    return M


def expand_action(action: np.ndarray, cfg: EnvConfig) -> np.ndarray:
    """An action (B, K, 2) -> per frame (B, L, 2) (unchanged without keyframes)."""
    if not cfg.action_keyframes:
        return np.asarray(action, dtype=np.float64)
    M = keyframe_matrix(cfg.action_keyframes, cfg.length)
    return np.einsum("lk,bkc->blc", M, np.asarray(action, dtype=np.float64))


def to_keyframes(per_frame: np.ndarray, cfg: EnvConfig) -> np.ndarray:
    """Per-frame actions (B, L, 2) -> the least-squares keyframes (B, K, 2), clipped."""
    if not cfg.action_keyframes:
        return per_frame
    M = keyframe_matrix(cfg.action_keyframes, cfg.length)
    k = np.einsum("kl,blc->bkc", np.linalg.pinv(M), np.asarray(per_frame, dtype=np.float64))
    return np.clip(k, -1.0, 1.0).astype(np.float32)


def action_to_pixels(action: np.ndarray, image_size: tuple[int, int], reach: float) -> np.ndarray:
    """Action (..., 2) in [-1, 1] -> pixels (..., 2) float64 (see the module docstring)."""
    half = np.array(image_size, dtype=np.float64) / 2.0
    return half * (1.0 + reach * np.asarray(action, dtype=np.float64))


def pixels_to_action(px: np.ndarray, image_size: tuple[int, int], reach: float) -> np.ndarray:
    """Pixels (..., 2) -> action (..., 2) float32, clipped to [-1, 1]; NaN becomes 0."""
    half = np.array(image_size, dtype=np.float64) / 2.0
    a = (np.asarray(px, dtype=np.float64) / half - 1.0) / reach
    return np.clip(np.nan_to_num(a, nan=0.0), -1.0, 1.0).astype(np.float32)


def type_codes(types: np.ndarray) -> np.ndarray:
    """(S,) agent type names ("" for none) -> int8 codes (0 none, 1.. as ``AGENT_TYPES``)."""
    lut = {name: k + 1 for k, name in enumerate(AGENT_TYPES)}
    return np.array([lut.get(str(t), 0) for t in types], dtype=np.int8)
