"""The README's noise figure: one agent's exact track with each noise type drawn over it.

``python -m simgen.preview --noise-figure --out docs/noise.png [DATASET]`` draws it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from simgen.dataset.files import atomic_write
from simgen.dataset.reader import Dataset
from simgen.errors import SimgenError
from simgen.maps import load_buildings
from simgen.noise.devices import GpsNoise
from simgen.noise.models import NoiseContext
from simgen.noise.presets import PRESETS
from simgen.visibility import BuildingIndex

# (title, device spec) of each panel; parameters in metres and seconds.
PANELS: tuple[tuple[str, list[dict]], ...] = (
    ("white  σ 1.5 m", [{"type": "white", "sigma": 1.5}]),
    ("Gauss-Markov  σ 3 m, τ 60 s", [{"type": "gauss_markov", "sigma": 3.0, "tau": 60.0}]),
    ("drift  0.6 m/√s", [{"type": "drift", "sigma": 0.6}]),
    (
        "spikes  0.05/s, 10 m, 1 s",
        [{"type": "spike", "rate": 0.05, "magnitude": 10.0, "duration": 1.0}],
    ),
    (
        "dropout  20 %, 3 s bursts",
        [{"type": "white", "sigma": 0.5}, {"type": "dropout", "fraction": 0.2, "burst": 3.0}],
    ),
    (
        "1 Hz fixes held (nearest)",
        [
            {"type": "gauss_markov", "sigma": 1.5, "tau": 20.0},
            {"type": "lowrate", "hz": 1.0, "mode": "nearest"},
        ],
    ),
    (
        "1 Hz fixes interpolated",
        [
            {"type": "gauss_markov", "sigma": 1.5, "tau": 20.0},
            {"type": "lowrate", "hz": 1.0, "mode": "interp"},
        ],
    ),
    ("preset phone", PRESETS["phone"]),
)


NLOS_PANEL = [{"type": "nlos", "reach": 15.0, "bias": 8.0, "sigma": 3.0, "n_sats": 8}]


def walking_track(
    seconds: float = 60.0, fps: float = 10.0, seed: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """A synthetic pedestrian: (T, 2) positions in metres at 1.3 m/s with gentle turns, and
    (T,) times in seconds."""
    rng = np.random.default_rng(seed)
    T = int(seconds * fps)
    turn = np.convolve(rng.normal(0, 0.08, T), np.ones(30) / 30, mode="same")
    heading = np.cumsum(turn)
    step = 1.3 / fps * np.stack([np.cos(heading), np.sin(heading)], axis=1)
    return np.cumsum(step, axis=0), np.arange(T) / fps


def _dataset_track(dataset: str | Path) -> tuple[np.ndarray, np.ndarray, str, list]:
    """The longest pedestrian track (positions (T, 2) m, times (T,) s) of the first scenes,
    a caption, and the map's buildings (empty if the dataset has none)."""
    ds = Dataset(dataset)
    buildings = load_buildings(ds.map_dir)
    best: tuple[int, np.ndarray, np.ndarray, str] | None = None
    for k in range(min(len(ds), 4)):
        sc = ds[k]
        for i in np.flatnonzero(sc.agent_type == "pedestrian"):
            n = int(sc.present[:, i].sum())
            if best is None or n > best[0]:
                keep = sc.present[:, i]
                best = (
                    n,
                    sc.pos[keep, i, :2],
                    sc.time[keep],
                    f"scene {sc.scene_id}, {sc.agent_id[i]}",
                )
    if best is None or best[0] < 2:
        raise SimgenError(f"no pedestrian track in the first scenes of {dataset}; omit --dataset")
    return best[1], best[2], best[3], buildings


def plot_noise_types(out: str | Path, seed: int = 0, dataset: str | Path | None = None) -> Path:
    """Draw the exact track of one pedestrian with each noise type over it; save a PNG.

    Args:
        out: PNG path (folders are made); seed: the noise seed; dataset: take the longest
            pedestrian track from the dataset's first scenes (default: a synthetic 60 s walk).

    Returns the path written.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels, buildings, index = list(PANELS), [], None
    if dataset is None:
        xy, time = walking_track(seed=seed)
        source = "synthetic walk, 60 s at 10 Hz"
    else:
        xy, time, source, buildings = _dataset_track(dataset)
        if buildings:
            index = BuildingIndex(buildings)
            panels.append(("NLOS near buildings (grey)", NLOS_PANEL))
    dt = float(np.median(np.diff(time)))
    pos = xy[:, None, :]
    present = np.ones(pos.shape[:2], dtype=bool)
    ctx = NoiseContext(pos, present, time, dt, index)
    cols = 4
    rows = -(-len(panels) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.0 * cols, 3.8 * rows), squeeze=False)
    pad = 8.0
    half = (xy.max(axis=0) - xy.min(axis=0)).max() / 2 + pad  # square panels
    mid = (xy.max(axis=0) + xy.min(axis=0)) / 2
    lo, hi = mid - half, mid + half
    near = [b for b in buildings if np.any(np.abs(b.shape - xy.mean(axis=0)).max(axis=1) < 80)]
    buildings = near
    for ax, (title, spec) in zip(axes.ravel(), panels, strict=False):
        d = GpsNoise.from_spec(spec).draw(ctx, np.random.default_rng([seed, 1]))
        g, v = d.gps[:, 0], d.valid[:, 0]
        ax.plot(xy[:, 0], xy[:, 1], color="black", lw=1.6, label="exact")
        ax.plot(
            np.where(v, g[:, 0], np.nan),
            np.where(v, g[:, 1], np.nan),
            color="tab:red",
            lw=0.9,
            label="noisy fix",
        )
        if (~v).any():
            ax.plot(g[~v, 0], g[~v, 1], ".", color="tab:gray", ms=2, label="no fix (dropout)")
        if any(m["type"] == "lowrate" for m in spec):
            e = d.epoch[:, 0]
            ax.plot(g[e, 0], g[e, 1], "o", color="tab:blue", ms=2.5, label="1 Hz fix")
            ax.legend(fontsize=7, loc="best")
        for b in buildings:
            ax.fill(b.shape[:, 0], b.shape[:, 1], color="0.85", zorder=0)
        ax.set_title(title, fontsize=10)
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        ax.set_aspect("equal")
        ax.tick_params(labelsize=7)
    for ax in axes.ravel()[len(panels) :]:
        ax.axis("off")
    axes[0, 0].legend(fontsize=7, loc="best")
    fig.suptitle(
        f"Positioning noise types over one pedestrian's exact track (metres; {source})", fontsize=11
    )
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(out, lambda tmp: fig.savefig(tmp, format="png", dpi=100))
    plt.close(fig)
    return out
