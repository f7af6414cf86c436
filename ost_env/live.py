"""The live source: the env's own libsumo simulation, cut into clips as episodes go.

The map is built once into ``cache_dir`` (``~/.cache/ost-sim/maps/<name>-s0``, with a file
lock so that several processes can share the cache) with simgen's own map builder; nothing
is downloaded. A simulation is started through simgen's SUMO backend with a seed drawn from
the env's ``np_random``, warmed up for ``warmup`` seconds, and then records one clip of
``episode_frames`` frames per episode; each clip becomes a :class:`simgen.Scene`
(``simgen.build.build_scene``, the generator's own labelling and noise) and its usable
windows (``simgen.window_cut.scene_windows``) are the episode. A clip without a usable window
is skipped. After ``clips_per_sim`` clips the simulation restarts with a new seed.

libsumo runs one simulation per process, and a second start would silently replace the
first, so a process runs at most one live simulation: the first ``reset()`` of a second live
env while another one's simulation runs raises :class:`LiveSimulationError` and leaves the
running one untouched (making it is fine; use ``AsyncVectorEnv`` for several at once).

``backend="highway"`` (``OST-Highway-v0``) runs simgen's highway-env backend instead: the map
(highway, merge, roundabout or intersection, :data:`ost_env.config.MAPS`) is built the same
way into the cache, each clip is one highway-env episode (``record`` resets it with a seed of
the backend's generator), and nothing is warmed up (highway-env starts with traffic flowing).
highway-env keeps its simulation in the env object, not in the process, and one clip is
recorded in one call, so any number of highway live envs run side by side in one process
(the backend puts back the IDM class parameters that ``intersection`` changes process-wide
before each clip); they take no part in the libsumo rule above.
"""

from __future__ import annotations

import fcntl
import weakref
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ost_env.config import ConfigError, EnvConfig
from ost_env.observe import Slots
from ost_env.spaces import type_codes
from simgen.backends.sumo import SimulationRunning
from simgen.build import build_scene
from simgen.chunk import chunk_junction, clip_pose, make_backend, static_views
from simgen.config import GeneratorConfig, apply_preset, replace
from simgen.errors import SimgenError
from simgen.generate import make_map
from simgen.maps import open_map
from simgen.noise.spec import parse_noise_spec
from simgen.scene import Scene
from simgen.window_cut import Window, cut_window, slot_columns
from simgen.windows import WindowConfig, choose, classify_scene

MAX_EMPTY_CLIPS = 12  # clips in a row without a usable window before giving up
ONE_PER_PROCESS = (
    "only one live OST env can run in a process: libsumo holds one simulation per process and "
    "a second would silently replace the first; close the other live env first (env.close()), "
    "replay a dataset instead (config={'dataset': PATH}), or run live envs in separate "
    "processes (gymnasium.vector.AsyncVectorEnv)"
)

# the per-agent fields a window carries besides present, and their fill where it is absent
FILL = {
    "visible": False,
    "gps_valid": False,
    "pos": np.nan,
    "gps": np.nan,
    "center2d": np.nan,
    "box2d": np.nan,
}

_owner: weakref.ref | None = None  # the LiveSource that holds this process's simulation


class LiveSimulationError(SimgenError, RuntimeError):
    """The live simulation cannot run (a second one in this process, or SUMO failed)."""


def generator_config(cfg: EnvConfig) -> GeneratorConfig:
    """simgen's generator config for a live env (preset, map, noise, clip length)."""
    try:
        gen = apply_preset(GeneratorConfig(), cfg.preset)
        gen = replace(
            gen,
            backend=cfg.backend,
            n=cfg.clips_per_sim,
            frames=cfg.episode_frames,
            scenes_per_sim=cfg.clips_per_sim,
            windows=cfg.window_config(),
            map=replace(gen.map, kind=cfg.map),
            traffic=replace(gen.traffic, warmup=float(cfg.warmup)),
        )
        if cfg.noise is not None:
            gen = replace(gen, noise=parse_noise_spec(cfg.noise))
        return gen.validate()
    except SimgenError as exc:
        raise ConfigError(f"OST env config: {exc}") from None


def cached_map(gen: GeneratorConfig, root: Path) -> Path:
    """The map folder of ``gen`` in cache folder ``root``, built once (seed 0)."""
    root.mkdir(parents=True, exist_ok=True)
    with open(root / ".lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            return make_map(replace(gen, seed=0), root)
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


class LiveSource:
    """Clips from this process's one libsumo simulation (see the module docstring)."""

    def __init__(self, cfg: EnvConfig):
        self.cfg = cfg
        self.gen = generator_config(cfg)
        self.wcfg = cfg.window_config()
        self.map_dir = cached_map(self.gen, cfg.cache_path())
        self.net_file = self.map_dir / "net.net.xml"
        self.map_info, self.buildings = open_map(self.map_dir)
        self.ego = self.gen.camera.mode == "ego"
        self.libsumo = self.gen.backend == "sumo"  # one simulation per process (see above)
        self.views = None if self.ego else static_views(self.net_file, self.gen)
        self.noise_desc = self.gen.noise.resolved()
        self.backend = None
        self.sim_gen = self.gen
        self.poses: list[np.ndarray] = []
        self.clips = 0  # clips recorded by the running simulation
        self.scenes = 0  # clips of the running simulation made into scenes (their scene ids)
        self.closed = False

    def __getstate__(self) -> dict:
        """The highway backend's state pickles; the map is reopened from its folder."""
        if self.libsumo and self.backend is not None:
            raise TypeError("a running libsumo simulation cannot be pickled or copied")
        return {k: v for k, v in self.__dict__.items() if k not in ("map_info", "buildings")}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self.map_info, self.buildings = open_map(self.map_dir)

    # -- the simulation ----------------------------------------------------------------
    def restart(self, rng: np.random.Generator) -> None:
        """(Re)start the simulation with a seed drawn from ``rng`` and warm it up."""
        global _owner
        self._stop()
        if self.closed:
            raise LiveSimulationError("this live OST env is closed; make a new one")
        other = _owner() if _owner is not None and self.libsumo else None
        if other is not None and other is not self and other.backend is not None:
            raise LiveSimulationError(ONE_PER_PROCESS)
        gen = replace(self.gen, seed=int(rng.integers(2**31 - 1)))
        junction = None
        if self.views is not None:
            junction = chunk_junction(gen, 0, list(self.views))
            self.poses = self.views[junction]
        backend = make_backend(gen, 0, self.net_file, None, junction)
        try:
            backend.start()
        except SimulationRunning:
            raise LiveSimulationError(ONE_PER_PROCESS) from None
        except SimgenError as exc:
            raise LiveSimulationError(f"the live simulation did not start: {exc}") from None
        self.backend, self.sim_gen, self.clips, self.scenes = backend, gen, 0, 0
        if self.libsumo:
            _owner = weakref.ref(self)
        backend.warm_up(self.gen.traffic.warmup)

    def _stop(self) -> None:
        """Close the simulation (if any) and free this process's live slot."""
        global _owner
        if self.backend is not None:
            self.backend.close()
            self.backend = None
        if _owner is not None and _owner() is self:
            _owner = None

    def episode(self, rng: np.random.Generator) -> Sequence[Window]:
        """Record clips until one holds a usable window; its windows in start order."""
        for _ in range(MAX_EMPTY_CLIPS):
            if self.backend is None or self.clips >= self.cfg.clips_per_sim:
                self.restart(rng)
            windows = self._clip(rng)
            if windows:
                return windows
        raise LiveSimulationError(
            f"{MAX_EMPTY_CLIPS} live clips of {self.cfg.episode_frames} frames in a row held no "
            f"usable window under the {self.cfg.protocol} protocol; raise episode_frames, lower "
            "t_obs/t_pred, or use the masked protocol"
        )

    def _clip(self, rng: np.random.Generator) -> LiveEpisode:
        T, gen = self.cfg.episode_frames, self.sim_gen
        batch = self.backend.record(T)
        self.clips += 1
        pose = clip_pose(batch, gen, self.poses, rng)
        if pose is None:  # the ego left the network
            return []
        scene = build_scene(
            self.scenes,
            int(rng.integers(2**32)),
            batch,
            self.backend.agent_info,
            pose,
            gen,
            self.map_info,
            self.buildings,
            int(rng.integers(2**32)),
            self.noise_desc,
        )
        self.scenes += 1
        return LiveEpisode(scene, self.cfg.protocol, self.wcfg, int(rng.integers(2**31)))

    def close(self) -> None:
        """Stop the simulation and free this process's live slot."""
        self._stop()
        self.closed = True

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # interpreter shutdown: libsumo may be gone already
            pass


class LiveEpisode(Sequence):
    """A clip's usable windows in start order (as ``simgen.window_cut.scene_windows`` gives
    them), stacked for the encoder straight from the scene's arrays (:meth:`slots`); a
    :class:`Window` is cut only when asked for (``env.window``, rendering)."""

    def __init__(self, scene: Scene, protocol: str, wcfg: WindowConfig, seed: int):
        self.scene, self.protocol, self.wcfg, self.seed = scene, protocol, wcfg, seed
        classes = classify_scene(scene, wcfg)
        self.entries = [
            (
                int(classes.starts[w]),
                choose(classes, w, scene.agent_id, protocol, wcfg, seed, scene.scene_id),
            )
            for w in np.flatnonzero(classes.usable(protocol, wcfg))
        ]

    def __len__(self) -> int:
        return len(self.entries)

    def __getitem__(self, j: int) -> Window:  # type: ignore[override]
        t0, choice = self.entries[j]
        return cut_window(self.scene, t0, choice, self.protocol, self.wcfg)

    def slots(self) -> Slots:
        """The windows' arrays, as :func:`ost_env.observe.stack_windows` of the cut ones."""
        sc, cfg = self.scene, self.wcfg
        S, L = cfg.max_in_sight + cfg.max_out_of_sight, cfg.length
        cols, used = np.zeros((len(self), S), dtype=np.int64), np.zeros((len(self), S), bool)
        for w, (_, choice) in enumerate(self.entries):
            c, slot = slot_columns(choice, cfg)
            cols[w, slot], used[w, slot] = c, True
        t0 = np.array([e[0] for e in self.entries], dtype=np.int64)
        t, c = (t0[:, None] + np.arange(L))[:, :, None], cols[:, None]
        present = sc.present[t, c] & used[:, None]
        front = sc.in_front[t, c] & present
        grids = {"present": present, "visual_valid": front}
        for name, fill in FILL.items():
            g = getattr(sc, name)[t, c]
            g[~present] = fill  # as cut_window: nothing where the agent is absent
            if name in ("center2d", "box2d"):
                g[~front] = np.nan
            grids[name] = g
        codes = type_codes(sc.agent_type.astype(str))
        return Slots(
            **grids,
            mask=used,
            type_code=np.where(used, codes[cols], 0).astype(np.int8),
            P=sc.P[t[..., 0]],
            ego_pose=sc.ego_pose[t[..., 0]],
            scene_id=np.full(len(t0), int(sc.scene_id)),
            t0=t0,
            image_size=(int(sc.image_size[0]), int(sc.image_size[1])),
            fps=float(sc.fps),
        )
