"""``OST-Urban-v0``: out-of-sight trajectory prediction as a Gymnasium environment.

An episode is one clip (live: ``episode_frames`` of the env's own simulation; replay: one
stored scene). The env shows one window of it: ``t_obs`` observed frames of in-sight
agents (visual and noisy sensor tracks) and of out-of-sight agents (noisy sensor tracks
only). The action is every out-of-sight slot's image track over the window's ``t_obs +
t_pred`` frames; the reward scores it against the exact ground truth
(:mod:`ost_env.reward`), and the window moves on to the clip's next usable start
(``stride`` frames later where that start is usable).

* ``terminated``: the scored window was the clip's last (the clip's task is done); the
  returned observation then repeats the scored window.
* ``truncated``: only from ``TimeLimit`` (``max_episode_steps`` of the registered ids).

``info`` (reset and step) holds the exact ground truth of the window in the returned
observation (``truth_*``, see :func:`ost_env.observe.encode`); a step's ``info`` also holds
the scored window's ``mse_d``, ``mse_p`` (px^2), ``ade``, ``fde`` (px), ``n_d``, ``n_p``
and ``scored_scene_id`` / ``scored_t0``.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np

from ost_env.config import EnvConfig, merge
from ost_env.observe import Encoder, stack_windows
from ost_env.reward import score
from ost_env.sources import Source, make_source
from ost_env.spaces import action_space, action_to_pixels, expand_action, observation_space
from simgen.window_cut import Window


class UrbanEnv(gym.Env):
    """The OST environment (see the module docstring and :class:`ost_env.config.EnvConfig`).

    Args:
        config: overrides of :func:`ost_env.config.default_config` (a dict; unknown keys
            and impossible values raise :class:`ost_env.config.ConfigError`).
        render_mode: None, ``"rgb_array"`` (:meth:`render` returns an H x W x 3 uint8
            picture of the last scored window with the action over the ground truth, or of
            the current window before the first step; see :mod:`ost_env.render`) or
            ``"human"`` (the same picture shown in a window after every reset and step, at
            ``render_fps``; needs a display, else refused at ``make`` in one sentence).
    """

    # One step moves the window by ``stride`` frames: 1 s at the defaults, so 1 frame/s.
    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 1}
    variant: dict[str, Any] = {}  # the registered id's options, under the user's config

    @classmethod
    def default_config(cls) -> EnvConfig:
        """This id's defaults: :func:`ost_env.config.default_config` with :attr:`variant`."""
        return merge(EnvConfig(), cls.variant)

    def __init__(self, config: dict[str, Any] | None = None, render_mode: str | None = None):
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise gym.error.Error(
                f"OST env: render_mode {render_mode!r} is not supported; use None, 'rgb_array' "
                "or 'human'"
            )
        self._viewer = None
        if render_mode == "human":
            from ost_env.render import HumanViewer, human_problem

            problem = human_problem()
            if problem:
                raise gym.error.Error(problem)
            self._viewer = HumanViewer(self.metadata["render_fps"])
        self.render_mode = render_mode
        self._scored: tuple[Window, np.ndarray] | None = None  # last scored window, action px
        self.config: EnvConfig = merge(self.default_config(), config)
        self._source: Source | None = None
        self._source_config: EnvConfig | None = None
        self._build_spaces()
        self._check_source()  # a bad dataset fails at make
        self._episode: Sequence[Window] = ()
        self._encoder: Encoder | None = None  # the episode's observations (built at _show)
        self._j = 0
        self._obs: dict[str, np.ndarray] | None = None
        self._truth: dict[str, Any] = {}
        self._ended = False  # the episode terminated
        # windows an episode shows before its reset, as the last one cut short showed (None:
        # all): the replay read-ahead foresees the next episode's draws from it
        self._shown: int | None = None

    def _build_spaces(self) -> None:
        self.observation_space = observation_space(self.config)
        self.action_space = action_space(self.config)

    def _check_source(self) -> None:
        """Open the source the config names (a new one if the config changed)."""
        if self._source is not None and self._source_config == self.config:
            return
        if self._source is not None:
            self._source.close()
            self._source = None
        self._source = make_source(self.config)
        self._source_config = self.config
        self._fresh = True

    # -- Gymnasium API -------------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """Start an episode; ``options={"config": {...}}`` changes options from now on."""
        super().reset(seed=seed)
        options = dict(options or {})
        unknown = set(options) - {"config"}
        if unknown:
            raise gym.error.Error(
                f"OST env reset: unknown option(s) {sorted(unknown)}; the only one is 'config'"
            )
        if "config" in options:
            new = merge(self.config, options["config"])
            if new != self.config:
                self.config = new
                self._build_spaces()
        self._check_source()
        if self._obs is not None and not self._ended:  # cut short, e.g. by TimeLimit
            self._shown = self._j + 1
        if seed is not None or self._fresh:
            self._source.restart(self.np_random)
            self._fresh = False
        self._episode = self._source.episode(self.np_random)
        self._encoder = None
        self._j = 0
        self._ended = False
        self._scored = None
        self._show(0)
        if self.render_mode == "human":
            self.render()
        return self._obs, dict(self._truth)

    def step(
        self, action: np.ndarray
    ) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        if self._obs is None:
            raise gym.error.ResetNeeded("OST env: call reset() before step()")
        a = np.asarray(action, dtype=np.float32)
        if a.shape != self.action_space.shape:
            raise ValueError(
                f"OST env: the action has shape {a.shape}, expected {self.action_space.shape} "
                "(max_out_of_sight, action_keyframes or t_obs + t_pred, 2)"
            )
        truth = self._truth
        per_frame = expand_action(np.clip(a, -1.0, 1.0), self.config)
        pred = action_to_pixels(per_frame, truth["image_size"], self.config.action_reach)
        parts = score(
            pred,
            truth["truth_center2d"],
            truth["truth_valid"],
            self.config.t_obs,
            self.config.reward_scale,
        )
        reward = float(parts.pop("reward"))
        if self.render_mode is not None:
            self._scored = (self._episode[self._j], pred)
        scored = {"scored_scene_id": truth["scene_id"], "scored_t0": truth["t0"]}
        terminated = self._j + 1 >= len(self._episode)
        self._ended = terminated
        if terminated:  # the scored window again, as new arrays (callers keep what they get)
            self._obs = {k: v.copy() for k, v in self._obs.items()}
            self._truth = copy.deepcopy(self._truth)
        else:
            self._j += 1
            self._show(self._j)
        if self.render_mode == "human":
            self.render()
        return self._obs, reward, terminated, False, {**self._truth, **parts, **scored}

    def render(self) -> np.ndarray | None:
        """``rgb_array``: (400, 960, 3) uint8; ``human``: shown, None; no mode: None."""
        if self.render_mode is None:
            return None
        if self._obs is None:
            raise gym.error.ResetNeeded("OST env: call reset() before render()")
        from ost_env.render import render_window

        picture = render_window(*self._scored) if self._scored else render_window(self.window)
        if self.render_mode == "human":
            self._viewer.show(picture)
            return None
        return picture

    def close(self) -> None:
        if self._viewer is not None:
            self._viewer.close()
        if self._source is not None:
            self._source.close()
            self._source = None
            self._source_config = None

    # -- helpers -------------------------------------------------------------------------
    def _show(self, j: int) -> None:
        """Make window ``j`` of the episode the current observation."""
        if self._encoder is None:  # the episode's arrays, stacked once
            encoder = getattr(self._episode, "encoder", None)  # replay: read ahead
            if encoder is not None:
                self._encoder = encoder(self.config, self.np_random, self._shown)
            else:
                slots = getattr(self._episode, "slots", None)
                slots = slots() if slots else stack_windows(list(self._episode))
                self._encoder = Encoder(slots, self.config)
        elif j >= len(self._encoder):  # prepared for fewer windows than this episode shows
            self._encoder = Encoder(self._episode.slots(), self.config)
        self._obs, self._truth = self._encoder(j, self.np_random)

    @property
    def window(self) -> Window:
        """The :class:`simgen.Window` of the current observation."""
        return self._episode[self._j]

    # -- pickling (replay envs; a live env holds a simulation) -----------------------------
    def __getstate__(self) -> dict[str, Any]:
        if self.config.live and self.config.backend == "sumo" and self._source is not None:
            raise TypeError(
                "a live OST env cannot be pickled or copied (it holds this process's libsumo "
                "simulation); pickle a replay env (config={'dataset': PATH}) or make a new one"
            )
        # a replay source pickles its order, not its dataset; the encoder is rebuilt
        return {**self.__dict__, "_encoder": None}


class UrbanNaturalEnv(UrbanEnv):
    """``OST-Urban-natural-v0``: out of sight means really not visible."""

    variant = {"protocol": "natural"}


class CrossingEnv(UrbanEnv):
    """``OST-Crossing-v0``: a fixed Vi-Fi-like camera at a busy junction (preset ``vifi``)."""

    variant = {"preset": "vifi"}


class CrossingNaturalEnv(UrbanEnv):
    """``OST-Crossing-natural-v0``: the fixed camera under the natural protocol."""

    variant = {"preset": "vifi", "protocol": "natural"}


class OSTHighwayEnv(UrbanEnv):
    """``OST-Highway-v0``: the ego car camera on simgen's highway-env backend (map
    ``highway``; ``config={"map": "merge"}``, ``"roundabout"`` or ``"intersection"``), clips
    of 15 s so that a live reset (one highway-env episode recorded) stays well under 1 s."""

    variant = {"backend": "highway", "map": "highway", "episode_frames": 150}
