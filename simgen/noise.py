"""Positioning noise: composable models applied to exact tracks.

A noise model never touches the exact track. It returns the noisy fix and a validity mask;
``gps - pos`` is exactly the error it drew. Models are configured from plain dicts
(``{"type": "white", "sigma": 1.0}``), so a whole noise setup is JSON that the manifest
and the ``scenes.noise`` column record.

Units: metres, seconds. Arrays: ``(T, N, 2)`` world-frame x, y per frame and agent.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field, fields
from typing import Any, ClassVar

import numpy as np

from simgen.errors import SimgenError


@dataclass(frozen=True)
class NoiseModel:
    """Base class: one additive error process, per agent, per axis."""

    type: ClassVar[str] = ""

    def sample(self, n_frames: int, n_agents: int, dt: float, rng: np.random.Generator) -> np.ndarray:
        """Draw an error of shape (n_frames, n_agents, 2) in metres."""
        raise NotImplementedError

    def spec(self) -> dict[str, Any]:
        return {"type": self.type, **asdict(self)}

    def _check_nonnegative(self, *names: str) -> None:
        for name in names:
            value = getattr(self, name)
            if not np.isfinite(value) or value < 0:
                raise SimgenError(f"noise {self.type}: {name} must be a finite number >= 0, got {value}")

    def _check_positive(self, *names: str) -> None:
        for name in names:
            value = getattr(self, name)
            if not np.isfinite(value) or value <= 0:
                raise SimgenError(f"noise {self.type}: {name} must be a finite number > 0, got {value}")


@dataclass(frozen=True)
class WhiteGaussian(NoiseModel):
    """Independent zero-mean Gaussian error each frame, ``sigma`` metres per axis."""

    type: ClassVar[str] = "white"
    sigma: float = 1.0

    def __post_init__(self) -> None:
        self._check_nonnegative("sigma")

    def sample(self, n_frames, n_agents, dt, rng):
        return rng.normal(0.0, self.sigma, size=(n_frames, n_agents, 2))


@dataclass(frozen=True)
class GaussMarkov(NoiseModel):
    """First-order Gauss-Markov bias: stationary std ``sigma`` metres, correlation time ``tau`` s.

    Discretised exactly: ``b[k+1] = phi * b[k] + sqrt(1 - phi**2) * sigma * w[k]`` with
    ``phi = exp(-dt / tau)``; ``b[0]`` is drawn from the stationary law, so the process is
    stationary from the first frame and its autocorrelation at lag ``tau`` is ``e**-1``.
    """

    type: ClassVar[str] = "gauss_markov"
    sigma: float = 3.0
    tau: float = 60.0

    def __post_init__(self) -> None:
        self._check_nonnegative("sigma")
        self._check_positive("tau")

    def sample(self, n_frames, n_agents, dt, rng):
        phi = float(np.exp(-dt / self.tau))
        w = rng.normal(0.0, 1.0, size=(n_frames, n_agents, 2))
        w[1:] *= self.sigma * np.sqrt(1.0 - phi * phi)
        w[0] *= self.sigma
        for k in range(1, n_frames):
            w[k] += phi * w[k - 1]
        return w


NOISE_TYPES: dict[str, type[NoiseModel]] = {
    WhiteGaussian.type: WhiteGaussian,
    GaussMarkov.type: GaussMarkov,
}


def model_from_spec(spec: dict[str, Any]) -> NoiseModel:
    """Build one model from ``{"type": ..., **params}``; unknown types or keys are errors."""
    if not isinstance(spec, dict) or "type" not in spec:
        raise SimgenError(f"noise model spec must be a dict with a 'type' key, got {spec!r}")
    params = dict(spec)
    name = params.pop("type")
    cls = NOISE_TYPES.get(name)
    if cls is None:
        known = ", ".join(sorted(NOISE_TYPES))
        raise SimgenError(f"unknown noise type {name!r}; use one of: {known}")
    allowed = {f.name for f in fields(cls)}
    unknown = set(params) - allowed
    if unknown:
        raise SimgenError(
            f"noise {name}: unknown parameter(s) {', '.join(sorted(unknown))}; "
            f"allowed: {', '.join(sorted(allowed))}"
        )
    try:
        params = {k: float(v) for k, v in params.items()}
    except (TypeError, ValueError):
        raise SimgenError(f"noise {name}: parameters must be numbers, got {params}") from None
    return cls(**params)


@dataclass(frozen=True)
class GpsNoise:
    """The error of one positioning device: the sum of its models' errors."""

    models: tuple[NoiseModel, ...] = ()

    def apply(
        self, pos_xy: np.ndarray, dt: float, rng: np.random.Generator
    ) -> tuple[np.ndarray, np.ndarray]:
        """Noisy fixes for exact positions ``pos_xy`` (T, N, 2) at frame spacing ``dt`` s.

        Returns ``gps`` (T, N, 2) metres and ``gps_valid`` (T, N) bool.
        """
        T, N, _ = pos_xy.shape
        error = np.zeros((T, N, 2))
        for model in self.models:
            error += model.sample(T, N, dt, rng)
        return pos_xy + error, np.ones((T, N), dtype=bool)

    def spec(self) -> list[dict[str, Any]]:
        return [m.spec() for m in self.models]

    @classmethod
    def from_spec(cls, spec: list[dict[str, Any]]) -> GpsNoise:
        if not isinstance(spec, list):
            raise SimgenError(f"a device's noise spec must be a list of models, got {spec!r}")
        return cls(tuple(model_from_spec(s) for s in spec))


# Presets. Figures are per axis (1-sigma) in metres.
PRESETS: dict[str, list[dict[str, Any]]] = {
    # Smartphone GNSS in a city: a few metres, strongly correlated in time (a bias that
    # wanders over about a minute) plus small jitter; Vi-Fi reports errors of 1-4 m+.
    "phone": [
        {"type": "white", "sigma": 0.8},
        {"type": "gauss_markov", "sigma": 2.5, "tau": 60.0},
    ],
    # Automotive GNSS receiver: 1-2 m, correlated.
    "vehicle-gnss": [
        {"type": "white", "sigma": 0.3},
        {"type": "gauss_markov", "sigma": 1.0, "tau": 30.0},
    ],
    # RTK fix: centimetres.
    "rtk": [{"type": "white", "sigma": 0.02}],
    # Lidar box centres (JRDB-like): small per-frame jitter.
    "lidar": [{"type": "white", "sigma": 0.05}],
    "clean": [],
}

# Which preset each agent type gets unless the run overrides it.
DEFAULT_BY_TYPE: dict[str, str] = {
    "pedestrian": "phone",
    "bicycle": "phone",
    "vehicle": "vehicle-gnss",
    "bus": "vehicle-gnss",
    "truck": "vehicle-gnss",
}


def resolve_device(spec: str | list[dict[str, Any]]) -> list[dict[str, Any]]:
    """A preset name or an explicit model list -> an explicit model list (validated)."""
    if isinstance(spec, str):
        if spec not in PRESETS:
            known = ", ".join(sorted(PRESETS))
            raise SimgenError(f"unknown noise preset {spec!r}; use one of: {known}")
        spec = PRESETS[spec]
    return GpsNoise.from_spec(spec).spec()


@dataclass(frozen=True)
class NoiseConfig:
    """Noise for a whole scene: one device spec per agent type, plus a fallback."""

    by_type: dict[str, Any] = field(default_factory=lambda: dict(DEFAULT_BY_TYPE))
    default: Any = "vehicle-gnss"

    def resolved(self) -> dict[str, Any]:
        """The fully expanded, JSON-ready configuration."""
        return {
            "by_type": {k: resolve_device(v) for k, v in sorted(self.by_type.items())},
            "default": resolve_device(self.default),
        }

    def device_for(self, agent_type: str) -> GpsNoise:
        spec = self.by_type.get(agent_type, self.default)
        return GpsNoise.from_spec(resolve_device(spec))

    def to_json(self) -> str:
        return json.dumps(self.resolved(), sort_keys=True)

    @classmethod
    def from_resolved(cls, d: dict[str, Any]) -> NoiseConfig:
        return cls(by_type=dict(d["by_type"]), default=d["default"])


def parse_noise_spec(text: str) -> NoiseConfig:
    """Parse ``--noise``: a preset name for every type, ``type=preset,...``, or JSON.

    Examples: ``phone``; ``pedestrian=phone,vehicle=rtk``;
    ``{"by_type": {"pedestrian": [{"type": "white", "sigma": 2}]}, "default": "clean"}``.
    """
    text = text.strip()
    if text.startswith("{"):
        try:
            d = json.loads(text)
        except json.JSONDecodeError as exc:
            raise SimgenError(f"--noise is not valid JSON ({exc.msg}); check the quoting") from None
        unknown = set(d) - {"by_type", "default"}
        if unknown:
            raise SimgenError(f"--noise JSON has unknown key(s) {sorted(unknown)}; use by_type, default")
        cfg = NoiseConfig(by_type=d.get("by_type", {}), default=d.get("default", "vehicle-gnss"))
    elif "=" in text:
        by_type = dict(DEFAULT_BY_TYPE)
        for item in text.split(","):
            key, _, value = item.partition("=")
            if not key or not value:
                raise SimgenError(f"--noise item {item!r} is not TYPE=PRESET")
            by_type[key.strip()] = value.strip()
        cfg = NoiseConfig(by_type=by_type)
    else:
        cfg = NoiseConfig(by_type={}, default=text)
    cfg.resolved()  # validate now
    return cfg


def draw_scene_noise(
    pos_xy: np.ndarray,
    agent_type: np.ndarray,
    dt: float,
    config: NoiseConfig,
    seed: int,
) -> tuple[np.ndarray, np.ndarray]:
    """Noisy fixes for every agent of a scene.

    Each agent type gets its own generator stream, derived from ``seed`` and the type's
    name, so adding agents of one type never changes another type's noise.

    Args:
        pos_xy: (T, N, 2) exact positions, metres; agent_type: (N,) str.

    Returns:
        ``gps`` (T, N, 2) and ``gps_valid`` (T, N).
    """
    T, N, _ = pos_xy.shape
    gps = np.empty((T, N, 2))
    valid = np.ones((T, N), dtype=bool)
    for name in sorted(set(agent_type.tolist())):
        idx = np.flatnonzero(agent_type == name)
        stream = int.from_bytes(name.encode()[:8].ljust(8, b"\0"), "little")
        rng = np.random.default_rng([seed, stream])
        g, v = config.device_for(name).apply(pos_xy[:, idx], dt, rng)
        gps[:, idx] = g
        valid[:, idx] = v
    return gps, valid
