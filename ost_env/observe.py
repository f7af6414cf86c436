"""Windows -> the observation dicts and the exact ground truth for ``info``.

An episode's windows are stacked once (:class:`Slots`, from :class:`simgen.Window` objects
or sliced straight from a scene's grids) and :class:`Encoder` computes at once, for all of
them, every part of the observation that takes no random draw; a step then does only the
odometry draw and the sensor-frame transforms (:meth:`Encoder.__call__`).

The sensor frame (``sensor_frame``) decides where the noisy fixes are expressed, from the
ego's *noisy* pose (its odometry: a random walk of ``odometry_noise`` m/sqrt(s) in x and y
and a tenth of it in rad/sqrt(s) in yaw, starting at zero at the window's first frame; a
camera that does not move gets none):

* ``ego``: each frame's fixes in that frame's ego frame (x forward along the camera's yaw,
  y to its left), as JRDB's robot-frame centres; the camera mapping is then constant over
  the window (up to the odometry noise);
* ``window``: relative to the ego pose at the window's first frame;
* ``world``: the world frame, shifted to the camera's position at the last observed frame.

All are divided by ``gps_scale``. ``camera`` (with ``expose_camera``, and always in
``info``) is the exact map from that frame's coordinates to normalised pixels, so applying
it to the exact positions in the same frame gives back the exact ``center2d`` / (W, H).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Any

import numpy as np

from ost_env.config import EnvConfig
from ost_env.spaces import shapes, type_codes
from simgen.window_cut import Window


def rng_from_state(state: dict[str, Any]) -> np.random.Generator:
    """A generator in bit-generator state ``state`` (``rng.bit_generator.state``) of one of
    numpy's bit generators."""
    bits = getattr(np.random, state["bit_generator"])(0)  # seeded: no OS entropy read
    bits.state = state
    return np.random.Generator(bits)


def copy_rng(rng: np.random.Generator) -> np.random.Generator:
    """An independent generator in ``rng``'s state (what ``copy.deepcopy`` gives, without
    seeding a new bit generator from the OS first)."""
    try:
        return rng_from_state(rng.bit_generator.state)
    except (AttributeError, TypeError, ValueError):  # not one of numpy's bit generators
        return copy.deepcopy(rng)


def _rot(yaw: np.ndarray) -> np.ndarray:
    """(L,) -> (L, 2, 2) rotations by ``-yaw`` (world -> a frame whose x axis is at ``yaw``)."""
    c, s = np.cos(yaw), np.sin(yaw)
    R = np.empty((len(yaw), 2, 2))
    R[:, 0, 0], R[:, 0, 1], R[:, 1, 0], R[:, 1, 1] = c, s, -s, c
    return R


def _rotate(R: np.ndarray, d: np.ndarray) -> np.ndarray:
    """``R @ d`` over the last axes, ``R`` (..., 2, 2) and ``d`` (..., 2) broadcast (written
    out: a tenth of ``einsum``'s time on these small arrays, and the same sums)."""
    out = np.empty(np.broadcast_shapes(R.shape[:-1], d.shape))
    x, y = d[..., 0], d[..., 1]
    out[..., 0] = R[..., 0, 0] * x + R[..., 0, 1] * y
    out[..., 1] = R[..., 1, 0] * x + R[..., 1, 1] * y
    return out


def _finite(a: np.ndarray) -> np.ndarray:
    """(..., k) -> (...) bool: every component finite (``np.isfinite(a).all(-1)``, without
    numpy's slow reduction over a short axis)."""
    out = np.isfinite(a[..., 0])
    for i in range(1, a.shape[-1]):
        out &= np.isfinite(a[..., i])
    return out


def _zero_nan(a: np.ndarray) -> np.ndarray:
    """``a`` with NaN as 0 (``np.nan_to_num`` for arrays that hold no infinity, faster)."""
    return np.where(np.isnan(a), 0.0, a)


def resolve_frame(cfg: EnvConfig, moving: bool) -> str:
    if cfg.sensor_frame != "auto":
        return cfg.sensor_frame
    return "ego" if moving else "world"


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2 * np.pi) - np.pi


@dataclass(frozen=True)
class Slots:
    """``n`` windows of one config stacked on the joint slot axis (in-sight slots
    ``0..A-1``, then out-of-sight ones), as :class:`simgen.Window` holds them: bools
    ``present``, ``visible``, ``gps_valid``, ``visual_valid`` (n, L, S); floats ``pos``
    (n, L, S, 3), ``gps`` (n, L, S, 2), ``center2d`` (n, L, S, 2), ``box2d`` (n, L, S, 4)
    (NaN where there is nothing); ``mask`` (n, S) bool; ``type_code`` (n, S) int8; ``P``
    (n, L, 3, 4); ``ego_pose`` (n, L, 6); ``scene_id``, ``t0`` (n,)."""

    present: np.ndarray
    visible: np.ndarray
    gps_valid: np.ndarray
    visual_valid: np.ndarray
    pos: np.ndarray
    gps: np.ndarray
    center2d: np.ndarray
    box2d: np.ndarray
    mask: np.ndarray
    type_code: np.ndarray
    P: np.ndarray
    ego_pose: np.ndarray
    scene_id: np.ndarray
    t0: np.ndarray
    image_size: tuple[int, int]
    fps: float


def stack_windows(windows: list[Window]) -> Slots:
    """:class:`Slots` of ``windows`` (at least one, all of one config and scene size)."""

    def both(name: str) -> np.ndarray:
        def joint(w: Window) -> np.ndarray:
            a, b = getattr(w.in_sight, name), getattr(w.out_of_sight, name)
            return np.concatenate([a, b], axis=0 if a.ndim == 1 else 1)

        return np.stack([joint(w) for w in windows])

    names = ("present", "visible", "gps_valid", "visual_valid", "pos", "gps", "center2d")
    return Slots(
        **{name: both(name) for name in (*names, "box2d", "mask")},
        type_code=np.stack([type_codes(types) for types in both("agent_type")]),
        P=np.stack([w.P for w in windows]),
        ego_pose=np.stack([w.ego_pose for w in windows]),
        scene_id=np.array([w.scene_id for w in windows]),
        t0=np.array([w.t0 for w in windows]),
        image_size=windows[0].image_size,
        fps=windows[0].fps,
    )


class Encoder:
    """The observations and truths of an episode's windows (:class:`Slots`) under ``cfg``:
    ``encoder(j, rng)`` is window ``j``'s (see :func:`encode`). What takes no random draw
    is computed here for every window at once."""

    def __init__(self, slots: Slots, cfg: EnvConfig):
        self.cfg, self.shapes = cfg, shapes(cfg)
        # what a step reads of the slots (the rest is only needed here: not kept, so that an
        # encoder pickles small, from the read-ahead worker process)
        self.P, self.ego_pose, self.fps = slots.P, slots.ego_pose, slots.fps
        self.scene_id, self.t0, self.image_size = slots.scene_id, slots.t0, slots.image_size
        To, A, B = cfg.t_obs, cfg.max_in_sight, cfg.max_out_of_sight
        self.A, self.B = A, B
        W, H = slots.image_size
        px2, px4 = np.array([W, H], float), np.array([W, H, W, H], float)
        mask, ego = slots.mask, slots.ego_pose
        self.ground = ego[..., [0, 1, 3]].astype(np.float64, copy=False)
        self.moving = (self.ground.max(axis=1) - self.ground.min(axis=1)).max(axis=-1) > 1e-9
        self.origin = ego[:, To - 1, :2]  # Window.norm.origin
        # what the sensor frame maps: all slots' fixes, the targets' exact xy, the camera
        self.fixes = slots.gps[:, :To]  # (n, To, S, 2), NaN where not valid (masked then)
        self.exact = _zero_nan(slots.pos[:, :, A:, :2])  # (n, L, B, 2) the targets' truth
        self.camera_xy = _zero_nan(ego[:, :, :2])  # (n, L, 2)
        c2, b4 = slots.center2d[:, :To, :A], slots.box2d[:, :To, :A]
        vis = slots.visible[:, :To, :A] & mask[:, None, :A] & _finite(c2)
        box_ok = vis & _finite(b4)
        valid = slots.gps_valid[:, :To] & slots.present[:, :To] & mask[:, None]
        self.valid = valid & _finite(slots.gps[:, :To])  # (n, To, S)
        fixed = {
            "in_center": np.where(vis[..., None], c2 / px2, 0.0),
            "in_box": np.where(box_ok[..., None], b4 / px4, 0.0),
            "in_visible": vis,
            "in_gps_valid": self.valid[..., :A],
            "in_mask": mask[:, :A],
            "in_type": slots.type_code[:, :A],
            "out_gps_valid": self.valid[..., A:],
            "out_mask": mask[:, A:],
            "out_type": slots.type_code[:, A:],
        }
        self.fixed = {key: self._final(key, a) for key, a in fixed.items()}
        self.DP = np.diag([1.0 / W, 1.0 / H, 1.0]) @ slots.P
        outs = slice(A, A + B)
        tvalid = slots.visual_valid[..., outs] & mask[:, None, outs]
        tvalid &= _finite(slots.center2d[..., outs, :])
        self.truth_valid = np.swapaxes(tvalid, 1, 2)  # (n, B, L)
        c2 = np.swapaxes(slots.center2d[..., outs, :], 1, 2)
        self.truth_center2d = np.where(self.truth_valid[..., None], c2, 0.0)
        self.truth_pos = _zero_nan(np.swapaxes(slots.pos[..., outs, :], 1, 2))
        self.present_out = np.swapaxes(slots.present[..., outs], 1, 2)
        self._ahead: tuple | None = None  # (first window, draws, arrays) read ahead
        self._next = -1  # the window whose draw comes next, as read ahead
        self._foreseen: dict | None = None  # the rng state :meth:`foresee` assumed

    def foresee(self, state: dict[str, Any]) -> None:
        """Read the draws of every window ahead from a generator in bit-generator state
        ``state`` (the state ``rng`` is expected to have at the first call, e.g. after the
        previous episode's draws) and compute their arrays now, e.g. in the read-ahead. The
        first call uses them only if ``rng`` is in exactly that state."""
        js = np.arange(len(self))
        noise = self._draws(rng_from_state(state), js)
        self._ahead, self._next, self._foreseen = (0, noise, self.drawn(js, noise)), 0, state

    def _draws(self, peek: np.random.Generator, js: np.ndarray) -> np.ndarray:
        """The (k, L, 3) odometry draws of windows ``js`` from ``peek`` (zero rows for
        windows that do not move, which draw nothing)."""
        noise = np.zeros((len(js), self.cfg.length, 3))
        moving = self.moving[js]
        noise[moving] = peek.normal(size=(int(moving.sum()), self.cfg.length, 3))
        return noise

    def draws_made(self, windows: int) -> int:
        """Normal draws taken from ``rng`` by showing the first ``windows`` windows in order."""
        return int(self.moving[:windows].sum()) * self.cfg.length * 3

    def _final(self, key: str, a: np.ndarray) -> np.ndarray:
        """Observation key ``key`` of every window: clipped to its bounds, its dtype, its
        shape (``flat_obs``: 1-D)."""
        shape, lo, hi, dtype = self.shapes[key]
        if a.dtype.kind == "f":
            a = a.clip(lo, hi)  # masks (bool) and type codes lie within their bounds
        a = a.astype(dtype)
        return a.reshape((len(a), -1) if self.cfg.flat_obs else (len(a), *shape))

    def __len__(self) -> int:
        return len(self.ground)

    def drawn(self, js: np.ndarray, noise: np.ndarray) -> dict[str, np.ndarray]:
        """What depends on the odometry draws, for windows ``js`` (k,) whose (L, 3) standard
        normal draws are ``noise`` (k, L, 3) (rows of windows that do not move are unused):
        the observation's ``in_gps``, ``out_gps``, ``ego_motion`` and ``camera``,
        ``camera_pose``, and the truth's ``truth_sensor``, ``truth_camera``,
        ``truth_camera_pose``. The odometry is ``pose + cumsum(noise * odometry_noise *
        sqrt(dt))`` (yaw a tenth, zero at frame 0); sensor-frame points are ``R(-yaw_t) (p -
        o_t) / gps_scale`` with the frame's ``yaw_t``, ``o_t`` (see the module docstring);
        ``camera`` is ``diag(1/W, 1/H, 1) P`` times the inverse map, scaled to unit depth
        rows. Every value is computed element by element (numpy's cos and sin included), so
        a window's values do not depend on which others are computed with it."""
        cfg, A, To = self.cfg, self.A, self.cfg.t_obs
        if len(js) and js[-1] - js[0] == len(js) - 1 and np.all(np.diff(js) == 1):
            js = slice(int(js[0]), int(js[-1]) + 1)  # consecutive windows: views, no copies
        ground, moving, scale = self.ground[js], self.moving[js], cfg.gps_scale
        steps = noise * cfg.odometry_noise * np.sqrt(1.0 / self.fps)
        steps[..., 2] *= 0.1
        steps[:, 0] = 0.0
        noisy = np.where(moving[:, None, None], ground + np.cumsum(steps, axis=1), ground)
        k, L = ground.shape[:2]
        mode = np.array([resolve_frame(cfg, bool(m)) for m in moving])
        ego_f, window_f = (mode == "ego")[:, None], (mode == "window")[:, None]
        first = np.broadcast_to(noisy[:, :1], noisy.shape)
        yaw = np.where(ego_f, noisy[..., 2], np.where(window_f, first[..., 2], 0.0))
        origin = np.broadcast_to(self.origin[js][:, None], (k, L, 2))
        o = np.where(
            ego_f[..., None], noisy[..., :2], np.where(window_f[..., None], first[..., :2], origin)
        )
        R, R0 = _rot(yaw.ravel()).reshape(k, L, 2, 2), _rot(noisy[:, 0, 2])
        fixes = _rotate(R[:, :To, None], self.fixes[js] - o[:, :To, None]) / scale
        exact = _rotate(R[:, :, None], self.exact[js] - o[:, :, None]) / scale
        camera_xy = _rotate(R, self.camera_xy[js] - o) / scale
        valid, ego = self.valid[js], self.ego_pose[js]
        rel = _rotate(R0[:, None], noisy[:, :To, :2] - noisy[:, :1, :2])
        S = np.zeros((k, L, 4, 4))
        S[..., :2, :2] = scale * np.swapaxes(R, -1, -2)
        S[..., :2, 3], S[..., 2, 2], S[..., 3, 3] = o, scale, 1.0
        C = self.DP[js] @ S
        c = C[..., 2, :3]
        camera = C / np.sqrt(np.add.reduce(c * c, axis=-1))[..., None, None]
        pose = [camera_xy, ego[..., 2:3] / scale, _wrap(ego[..., 3:4] - yaw[..., None])]
        camera_pose = np.concatenate([*pose, ego[..., 4:6]], axis=-1)
        exact = np.swapaxes(exact, 1, 2)
        out = {
            "in_gps": np.where(valid[..., :A, None], fixes[:, :, :A], 0.0),
            "out_gps": np.where(valid[..., A:, None], fixes[:, :, A:], 0.0),
            "ego_motion": np.concatenate(
                [rel / scale, _wrap(noisy[:, :To, 2:] - noisy[:, :1, 2:])], axis=-1
            ),
            "camera": camera,
            "camera_pose": camera_pose,
        }
        out = {key: self._final(key, a) for key, a in out.items() if key in self.shapes}
        out["truth_sensor"] = np.where(self.present_out[js][..., None], exact, 0.0)
        out["truth_camera"], out["truth_camera_pose"] = camera, camera_pose
        return out

    def __call__(
        self, j: int, rng: np.random.Generator
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """Window ``j``'s observation and truth; draws its odometry noise from ``rng``.

        At the first call the draws of this and the following windows are read ahead from a
        copy of ``rng`` and their arrays computed at once; each call still makes its own
        draw from ``rng`` (which so advances as before) and uses the arrays read ahead only
        when the draw is the one foreseen and the windows come in order (else it computes
        the window alone from the draw)."""
        L, moving = self.cfg.length, bool(self.moving[j])
        if self._foreseen is not None:  # read ahead for a state: is rng in it?
            if j != self._ahead[0] or rng.bit_generator.state != self._foreseen:
                self._ahead = None
            self._foreseen = None
        if self._ahead is None:
            js = np.arange(j, len(self))
            noise = self._draws(copy_rng(rng), js)
            self._ahead, self._next = (j, noise, self.drawn(js, noise)), j
        start, noise, rows = self._ahead
        draw = rng.normal(size=(L, 3)) if moving else np.zeros((L, 3))
        if j == self._next and (not moving or np.array_equal(draw, noise[j - start])):
            self._next, i = j + 1, j - start
        else:  # not the foreseen draw (rng used elsewhere) or out of order: this one alone
            self._next, rows, i = -1, self.drawn(np.array([j]), draw[None]), 0
        obs = {
            key: (self.fixed[key][j] if key in self.fixed else rows[key][i]).copy()
            for key in self.shapes
        }
        truth = {
            "scene_id": int(self.scene_id[j]),
            "t0": int(self.t0[j]),
            "image_size": (int(self.image_size[0]), int(self.image_size[1])),
            "truth_center2d": self.truth_center2d[j].copy(),
            "truth_valid": self.truth_valid[j].copy(),
            "truth_pos": self.truth_pos[j].copy(),
            "truth_sensor": rows["truth_sensor"][i].copy(),
            "truth_P": self.P[j].copy(),
            "truth_camera": rows["truth_camera"][i].copy(),
            "truth_camera_pose": rows["truth_camera_pose"][i].copy(),
            "truth_ego_pose": self.ego_pose[j].copy(),
        }
        return obs, truth


def encode(
    w: Window, cfg: EnvConfig, rng: np.random.Generator
) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """The observation of window ``w`` and its exact ground truth (``info``'s ``truth_*``).

    Draws the odometry noise from ``rng`` (only when the camera moves over the window).
    """
    return Encoder(stack_windows([w]), cfg)(0, rng)
