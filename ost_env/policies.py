"""Reference policies, ``action = policy(obs)``, and their mean reward over windows.

* :class:`RandomPolicy`: uniform actions (the floor).
* :class:`FittedCamera`: fits the ground-plane camera map by least squares from the window's
  in-sight pairs (a normalised DLT of sensor-frame fixes -> box centres, over every observed
  frame: with every point on the ground, a 3x4 projection is fixed only up to its z column,
  so the DLT fits the 3x3 ground homography that is that projection without it), applies it
  to the out-of-sight agents' fixes over the observed frames (gaps filled linearly) and to a
  constant-velocity continuation of them for the future.
* :class:`KalmanFitted`: the same on Kalman-smoothed tracks (:mod:`ost_env.smooth`: an
  RTS smoother of every slot's fresh fixes with its device's noise and its type's motion),
  each point the expected pixel under the smoother's posterior (:func:`expected_pixels`).
* :class:`TrueCamera`: the raw tracks projected with the true camera (``expose_camera``).
* :class:`Oracle`: :class:`KalmanFitted` with the true camera (``expose_camera``).

``python -m ost_env.policies --windows 100`` prints each policy's mean reward (see the README).
Policies take the structured observation (``flat_obs`` off) of the env they were made for.
"""

from __future__ import annotations

import json
import sys
import time
from typing import Any

import gymnasium as gym
import numpy as np

from ost_env.config import ConfigError, EnvConfig
from ost_env.spaces import to_keyframes
from simgen.errors import ArgumentParser, cli_errors

CV_FRAMES = 10  # observed frames the constant-velocity fit uses
MIN_SMOOTH_AGENTS = 3  # in-sight agents with pairs for KalmanFitted's DLT on smoothed tracks
DRAWS = 64  # Gaussian draws of a position for its expected pixel (KalmanFitted, Oracle)


def _config(env: gym.Env) -> EnvConfig:
    cfg = env.unwrapped.config
    if cfg.flat_obs:
        raise ConfigError("OST reference policies need the structured observation (flat_obs=False)")
    return cfg


class RandomPolicy:
    """Uniform random actions from the env's action space (seeded)."""

    def __init__(self, env: gym.Env, seed: int = 0):
        self.space = env.action_space
        self.space.seed(seed)

    def __call__(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        return self.space.sample()


def fit_homography(src: np.ndarray, dst: np.ndarray) -> np.ndarray | None:
    """The 3x3 ``H`` with ``dst ~ H @ (src, 1)`` by the normalised DLT; None if < 4 pairs or
    the pairs do not fix it. ``src``, ``dst`` (n, 2)."""
    if len(src) < 4:
        return None

    def similarity(p: np.ndarray) -> np.ndarray:
        c = p.mean(axis=0)
        d = np.sqrt(((p - c) ** 2).sum(axis=1)).mean()
        s = np.sqrt(2) / d if d > 1e-12 else 1.0
        return np.array([[s, 0, -s * c[0]], [0, s, -s * c[1]], [0, 0, 1]])

    Ts, Td = similarity(src), similarity(dst)
    x = (Ts[:2, :2] @ src.T).T + Ts[:2, 2]
    u = (Td[:2, :2] @ dst.T).T + Td[:2, 2]
    n = len(x)
    A = np.zeros((2 * n, 9))
    A[0::2, 0:2], A[0::2, 2] = -x, -1
    A[0::2, 6:8], A[0::2, 8] = u[:, :1] * x, u[:, 0]
    A[1::2, 3:5], A[1::2, 5] = -x, -1
    A[1::2, 6:8], A[1::2, 8] = u[:, 1:] * x, u[:, 1]
    _, sv, vt = np.linalg.svd(A, full_matrices=False)
    if sv[-2] < 1e-9 * sv[0]:
        return None
    H = np.linalg.inv(Td) @ vt[-1].reshape(3, 3) @ Ts
    return H / np.linalg.norm(H)


def sensor_tracks(gps: np.ndarray, valid: np.ndarray, length: int) -> tuple[np.ndarray, np.ndarray]:
    """Each slot's positions over ``length`` frames from its observed fixes: gaps filled
    linearly (held at the ends), the future continued at the velocity fitted to the last
    ``CV_FRAMES`` valid fixes. ``gps`` (To, B, 2) units, ``valid`` (To, B);
    returns (B, length, 2) and (B,) which slots have any fix."""
    To, B = valid.shape
    out = np.zeros((B, length, 2))
    has = valid.any(axis=0)
    t_all = np.arange(length, dtype=np.float64)
    for b in np.flatnonzero(has):
        t = np.flatnonzero(valid[:, b]).astype(np.float64)
        p = gps[valid[:, b], b].astype(np.float64)
        for k in range(2):
            out[b, :To, k] = np.interp(t_all[:To], t, p[:, k])
        recent = t >= t[-1] - CV_FRAMES + 1
        if recent.sum() >= 2:
            tt, pp = t[recent], p[recent]
            vel = np.polyfit(tt, pp, 1)[0]  # (2,) units per frame
        else:
            vel = np.zeros(2)
        out[b, To:] = out[b, To - 1] + vel * (t_all[To:, None] - (To - 1))
    return out, has


def _rotation(yaw: np.ndarray) -> np.ndarray:
    """(L,) -> (L, 2, 2) rotations by ``yaw`` (a frame at ``yaw`` -> the reference frame)."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)


def _to_action(unit: np.ndarray, reach: float) -> np.ndarray:
    """Normalised pixels (u/W, v/H) (..., 2) -> the action's centred units, clipped."""
    a = (2.0 * np.nan_to_num(unit, nan=0.5) - 1.0) / reach
    return np.clip(a, -1.0, 1.0).astype(np.float32)


class FittedCamera:
    """The camera map fitted from the in-sight pairs, applied to the out-of-sight tracks."""

    def __init__(self, env: gym.Env):
        self.cfg = _config(env)

    def homography(self, obs: dict[str, np.ndarray]) -> np.ndarray | None:
        pair = (obs["in_visible"] > 0) & (obs["in_gps_valid"] > 0)
        return fit_homography(obs["in_gps"][pair], obs["in_center"][pair])

    def tracks(self, obs: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        """Out-of-sight positions (B, L, 2) units over the window and which slots have any."""
        return sensor_tracks(obs["out_gps"], obs["out_gps_valid"] > 0, self.cfg.length)

    def __call__(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        cfg = self.cfg
        tracks, has = self.tracks(obs)
        H = self.homography(obs)
        action = np.zeros((cfg.max_out_of_sight, cfg.length, 2), dtype=np.float32)
        if H is None:
            return to_keyframes(action, cfg)
        h = np.concatenate([tracks, np.ones(tracks.shape[:-1] + (1,))], axis=-1) @ H.T
        with np.errstate(divide="ignore", invalid="ignore"):
            unit = h[..., :2] / h[..., 2:]
        action[has] = _to_action(unit[has], cfg.action_reach)
        return to_keyframes(action, cfg)


class KalmanFitted(FittedCamera):
    """:class:`FittedCamera` on Kalman-smoothed tracks (:mod:`ost_env.smooth`): every slot's
    fresh fixes (in sight and out of sight) smoothed by an RTS pass with its device's noise
    (from the env's noise config) and its type's motion prior; the DLT is fitted to the
    smoothed in-sight tracks (to the raw pairs where fewer than :data:`MIN_SMOOTH_AGENTS`
    agents have pairs: each agent's smoothed pairs lie on a smooth curve, so two of them
    leave the map nearly undetermined); the future continues at the smoothed final velocity.

    Each point of the action is the *expected* pixel of the target under the smoother's
    posterior (``expected=True``; :func:`expected_pixels`), not the projection of its mean:
    the reward is a mean of squared pixels, and where a position's uncertainty (the device's
    bias, metres, which one window cannot observe) spans a large part of the image, as for
    agents near the camera, the projection of the mean lands far from where the truth lies
    on average. The draws count only in front of the camera (the truth is scored only
    there) and, under the masked protocol, inside the image (its targets are seen over the
    window)."""

    def __init__(self, env: gym.Env, expected: bool = True):
        super().__init__(env)
        from ost_env.smooth import devices

        self.devices = devices(self.cfg)
        self.expected = expected
        half = np.random.default_rng(0).standard_normal((DRAWS // 2, 2))
        self.draws = np.concatenate([half, -half])  # fixed: the same obs, the same action

    def _smooth(
        self, obs: dict[str, np.ndarray], key: str, with_cov: bool = False
    ) -> tuple[np.ndarray, ...]:
        """Slots ``key`` (in, out): smoothed (S, L, 2) and which have a fix (and with
        ``with_cov`` the positions' covariances (S, L, 2, 2)). In the ``ego`` sensor frame
        (each frame's own) the fixes are first moved into the window's first frame with the
        ego's odometry, where things move as they do on the ground, and the track is moved
        back, the ego's future poses continuing its last velocity and turn."""
        from ost_env.smooth import smooth

        cfg = self.cfg
        em = obs["ego_motion"].astype(np.float64)  # (To, 3): x, y units, yaw rad
        gps, valid = obs[f"{key}_gps"].astype(np.float64), obs[f"{key}_gps_valid"] > 0
        ego = cfg.sensor_frame == "ego" or (cfg.sensor_frame == "auto" and em.any())
        if ego:
            gps = np.einsum("tij,tsj->tsi", _rotation(em[:, 2]), gps) + em[:, None, :2]
        args = (self.devices, cfg.gps_scale, cfg.length, True)
        tracks, has, cov = smooth(gps, valid, obs[f"{key}_type"], np.zeros(2), *args)
        if ego:
            k = min(len(em), CV_FRAMES)
            step = (em[-1] - em[-k]) / max(k - 1, 1)  # per frame, in the window frame
            ahead = np.arange(1, cfg.length - len(em) + 1)[:, None]
            pose = np.concatenate([em, em[-1] + step * ahead])  # (L, 3)
            back = np.swapaxes(_rotation(pose[:, 2]), 1, 2)
            tracks = np.einsum("tij,stj->sti", back, tracks - pose[None, :, :2])
            cov = np.einsum("tij,stjk,tlk->stil", back, cov, back)
        return (tracks, has, cov) if with_cov else (tracks, has)

    def homography(self, obs: dict[str, np.ndarray]) -> np.ndarray | None:
        """The ground map (3, 3), signed so that the pairs lie at w > 0 (in front)."""
        pair = (obs["in_visible"] > 0) & (obs["in_gps_valid"] > 0)
        src, dst = obs["in_gps"][pair], obs["in_center"][pair]
        if pair.any(axis=0).sum() >= MIN_SMOOTH_AGENTS:
            tracks, _ = self._smooth(obs, "in")
            smooth = np.swapaxes(tracks[:, : self.cfg.t_obs], 0, 1)  # (To, A, 2)
            pair = (obs["in_visible"] > 0) & (obs["in_gps_valid"] > 0).any(axis=0)
            src, dst = smooth[pair], obs["in_center"][pair]
        H = fit_homography(src, dst)
        if H is not None:
            w = np.concatenate([src, np.ones((len(src), 1))], axis=1) @ H[2]
            H = -H if np.median(w) < 0 else H
        return H

    def tracks(self, obs: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        return self._smooth(obs, "out")

    def __call__(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        cfg = self.cfg
        action = np.zeros((cfg.max_out_of_sight, cfg.length, 2), dtype=np.float32)
        H = self.homography(obs)
        if H is None:
            return to_keyframes(action, cfg)
        tracks, has, cov = self._smooth(obs, "out", with_cov=True)
        if not self.expected:
            cov = np.zeros_like(cov)  # every draw at the mean: its projection
        unit = expected_pixels(H, tracks, cov, self.draws, cfg.protocol == "masked")
        action[has] = _to_action(unit[has], cfg.action_reach)
        return to_keyframes(action, cfg)


def expected_pixels(
    H: np.ndarray, mean: np.ndarray, cov: np.ndarray, draws: np.ndarray, in_image: bool
) -> np.ndarray:
    """The expected normalised pixel (B, L, 2) of positions ~ N(``mean`` (B, L, 2), ``cov``
    (B, L, 2, 2)) through ground map ``H`` (3, 3), or one a frame (L, 3, 3), signed so that
    points in front of the camera have w > 0: the mean over ``mean + chol(cov) @ draws``
    ((M, 2) standard normal draws) of those in front and, with ``in_image``, inside the image
    ([0, 1]^2). Where no draw counts, the projection of the mean (which may be behind)."""
    c = cov + 1e-12 * np.eye(2)
    a = np.sqrt(c[..., 0, 0])  # the 2 x 2 Cholesky factor [[a, 0], [b, d]], written out
    b = c[..., 1, 0] / a
    d = np.sqrt(np.maximum(c[..., 1, 1] - b * b, 0.0))
    x = mean[..., None, 0] + a[..., None] * draws[:, 0]  # (B, L, M)
    y = mean[..., None, 1] + b[..., None] * draws[:, 0] + d[..., None] * draws[:, 1]
    H = np.broadcast_to(H, (mean.shape[1], 3, 3))
    g = [[H[:, i, j][None, :, None] for j in range(3)] for i in range(3)]  # (1, L, 1) each
    w = g[2][0] * x + g[2][1] * y + g[2][2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = (g[0][0] * x + g[0][1] * y + g[0][2]) / w
        v = (g[1][0] * x + g[1][1] * y + g[1][2]) / w
        keep = w > 0
        if in_image:
            keep &= (u >= 0) & (u <= 1) & (v >= 0) & (v <= 1)
        n = keep.sum(axis=-1)
        eu = np.where(keep, u, 0.0).sum(axis=-1) / n
        ev = np.where(keep, v, 0.0).sum(axis=-1) / n
        h = np.einsum("tij,btj->bti", H, np.concatenate([mean, np.ones_like(mean[..., :1])], -1))
        plain = h[..., :2] / h[..., 2:]
    return np.where((n > 0)[..., None], np.stack([eu, ev], axis=-1), plain)


class TrueCamera:
    """The raw tracks (:func:`sensor_tracks`) projected with the true camera (needs
    ``expose_camera``): the true map's share of what an oracle gains."""

    def __init__(self, env: gym.Env):
        self.cfg = _config(env)
        if not self.cfg.expose_camera:
            raise ConfigError(
                f"the OST {type(self).__name__} policy needs the env option expose_camera=True"
            )

    def __call__(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        cfg = self.cfg
        tracks, has = sensor_tracks(obs["out_gps"], obs["out_gps_valid"] > 0, cfg.length)
        C = obs["camera"].astype(np.float64)  # (L, 3, 4)
        pts = np.concatenate(
            [tracks, np.zeros(tracks.shape[:-1] + (1,)), np.ones(tracks.shape[:-1] + (1,))], -1
        )
        h = np.einsum("tij,btj->bti", C, pts)
        with np.errstate(divide="ignore", invalid="ignore"):
            unit = h[..., :2] / h[..., 2:]
        action = np.zeros((cfg.max_out_of_sight, cfg.length, 2), dtype=np.float32)
        action[has] = _to_action(unit[has], cfg.action_reach)
        return to_keyframes(action, cfg)


class Oracle(KalmanFitted):
    """:class:`KalmanFitted` with the true camera in place of the fitted one (needs
    ``expose_camera``): each frame's exact ground map, the ``camera`` observation's columns
    x, y and 1 (it maps the ground, z = 0, of the sensor frame; depth > 0 in front)."""

    def __init__(self, env: gym.Env, expected: bool = True):
        TrueCamera.__init__(self, env)  # the expose_camera check
        super().__init__(env, expected)

    def homography(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        return obs["camera"].astype(np.float64)[:, :, [0, 1, 3]]


POLICIES = {
    "random": RandomPolicy,
    "fitted": FittedCamera,
    "kalman": KalmanFitted,
    "true-cam": TrueCamera,
    "oracle": Oracle,
}


def evaluate(env: gym.Env, policy: Any, n_windows: int, seed: int = 0) -> dict[str, float]:
    """Mean reward, MSE-D, MSE-P, ADE and FDE of ``policy`` over ``n_windows`` scored windows
    (episodes from ``env.reset(seed=seed)`` on)."""
    parts: dict[str, list[float]] = {k: [] for k in ("reward", "mse_d", "mse_p", "ade", "fde")}
    obs, _ = env.reset(seed=seed)
    while len(parts["reward"]) < n_windows:
        obs, reward, terminated, truncated, info = env.step(policy(obs))
        parts["reward"].append(reward)
        for k in ("mse_d", "mse_p", "ade", "fde"):
            parts[k].append(info[k])
        if terminated or truncated:
            obs, _ = env.reset()
    return {k: float(np.mean(v)) for k, v in parts.items()}


@cli_errors
def main(argv: list[str] | None = None) -> int:
    p = ArgumentParser(
        prog="python -m ost_env.policies",
        description="Mean reward of the reference policies over the same windows.",
    )
    p.add_argument("--id", default="OST-Urban-v0", help="environment id (default OST-Urban-v0)")
    p.add_argument("--windows", type=int, default=100, help="scored windows per policy (100)")
    p.add_argument("--seed", type=int, default=0, help="reset seed (0): the same windows for all")
    p.add_argument(
        "--config", default="{}", help='env options as JSON, e.g. \'{"dataset": "data/sim"}\''
    )
    a = p.parse_args(argv)
    import ost_env  # noqa: F401  (registers the ids)

    try:
        options = json.loads(a.config)
    except json.JSONDecodeError as exc:
        raise ConfigError(
            f'--config is not JSON ({exc.msg}); e.g. \'{{"dataset": "data/sim"}}\''
        ) from None
    if not isinstance(options, dict):
        raise ConfigError("--config must be a JSON object of env options, e.g. '{}'")
    config = {**options, "expose_camera": True}
    env = gym.make(a.id, config=config)
    print(f"{a.id} {json.dumps(options)}, {a.windows} windows, seed {a.seed}")
    print(
        f"{'policy':8} {'reward':>10} {'MSE-D px2':>12} {'MSE-P px2':>12} {'ADE px':>8} {'FDE px':>8}"
    )
    try:
        for name, cls in POLICIES.items():
            t = time.perf_counter()
            r = evaluate(env, cls(env), a.windows, a.seed)
            print(
                f"{name:8} {r['reward']:10.3f} {r['mse_d']:12.0f} {r['mse_p']:12.0f} "
                f"{r['ade']:8.1f} {r['fde']:8.1f}   ({time.perf_counter() - t:.1f} s)"
            )
    finally:
        env.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
