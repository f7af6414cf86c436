"""How close the sim-to-real presets come to the real data, and what they cost to generate.

For each preset, generates a small dataset (``python -m simgen.generate --preset P``),
exports its windows in the real dataset's pickle layout (``vifi`` -> the Vi-Fi layout,
``jrdb`` -> the JRDB layout in panorama pixels, see :mod:`simgen.dataset.export`) and
computes the same window statistics from that pickle as from a real one given with
``--real vifi:PATH`` or ``--real jrdb:PATH`` (checked with ``model.real``'s loaders):

* agents per window (the pickle's N), the fraction of agent-frames in sight (with a box);
* speeds: the median over agents of the median speed of their positions over 1 s (Vi-Fi:
  the interpolated GPS; JRDB: the lidar centres), m/s: a 1 s lag, because 1 Hz fixes held
  between fixes move in steps and per-frame jitter would dominate frame-to-frame speeds;
* box heights in pixels (10/50/90 %), and for JRDB by range from the robot (its centres
  are in the robot frame); the camera height that JRDB's boxes imply, ``(v_bottom - cy) *
  range / fv`` on the 3760 x 480 panorama (``simgen.panorama``; median over boxes beyond 3 m);
* the positioning error, ``|gps - pos|`` and (``jrdb``: the exported centres) ``|lidar -
  pos|`` (median and 95 %), on the sim only (real data has no ground truth).

With ``--parts speed``, the generator's time per preset against raw libsumo stepping of
the same simulations (``bench/bench_generate.py``'s method: same seeds and frames, fastest
of ``--repeats`` alternating runs per scene, warm-up not timed, median over simulations)::

    python bench/bench_presets.py                                   # vifi and jrdb, stats + speed
    python bench/bench_presets.py --real jrdb:JRDB/jrdb.pkl --real vifi:vifi_data.pkl
    python bench/bench_presets.py --presets jrdb --parts stats --n 24
"""

from __future__ import annotations

import argparse
import contextlib
import io
import pickle
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.bench_generate import Run, _fastest, generator  # noqa: E402
from bench.bench_generate import raw_stepping as generate_raw_stepping  # noqa: E402
from simgen.chunk import chunk_junction, static_views  # noqa: E402
from simgen.config import GeneratorConfig, apply_preset  # noqa: E402
from simgen.export import main as export_main  # noqa: E402
from simgen.generate import make_map  # noqa: E402
from simgen.panorama import get_panorama  # noqa: E402

LAYOUT = {"vifi": "vifi", "jrdb": "jrdb", "urban": "vifi", "sparse": "vifi", "dense": "vifi"}
FPS = {"vifi": 10.0, "jrdb": 15.0}
RANGE_BINS = (0.0, 5.0, 10.0, 20.0, 30.0, np.inf)


def read_layout(kind: str, path: Path) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """(boxes [L, N, 4] as left, top, width, height with NaN where not in sight, positions
    [L, N, 2] metres) of a pickle in ``kind``'s layout."""
    from model.real import read_jrdb, read_vifi  # checks the layout, one sentence if wrong

    (read_vifi if kind == "vifi" else read_jrdb)(path)
    with open(path, "rb") as f:
        data = pickle.load(f)
    arr = lambda a: np.asarray(a.numpy() if hasattr(a, "numpy") else a, dtype=np.float64)  # noqa: E731
    if kind == "vifi":  # [left, top, height, width]
        raw = [arr(b) for b in data["bbx"]]
        boxes = [b[..., [0, 1, 3, 2]] for b in raw]
        pos = [arr(g)[..., :2] for g in data["interl_gps"]]
    else:  # [left, top, width, height], centres x, y, z
        boxes = [arr(b) for b in data[0]]
        pos = [arr(c)[..., :2] for c in data[1]]
    out = []
    for b in boxes:
        ok = (b[..., 2] > 0) & (b[..., 3] > 0) & np.isfinite(b).all(-1)
        out.append(np.where(ok[..., None], b, np.nan))
    return out, pos


def window_stats(kind: str, boxes: list[np.ndarray], pos: list[np.ndarray]) -> dict[str, str]:
    fps = FPS[kind]
    seen = np.concatenate([np.isfinite(b[..., 0]).ravel() for b in boxes])
    speeds = []
    for p in pos:
        lag = int(round(fps))  # frames in 1 s
        v = np.linalg.norm(p[lag:] - p[:-lag], axis=-1)  # (L - lag, N) metres in 1 s
        speeds += [
            float(np.nanmedian(v[:, a])) for a in range(v.shape[1]) if np.isfinite(v[:, a]).any()
        ]
    h = np.concatenate([b[..., 3].ravel() for b in boxes])
    h = h[np.isfinite(h)]
    q = lambda a: "/".join(f"{x:.0f}" for x in np.percentile(a, [10, 50, 90])) if len(a) else "-"  # noqa: E731
    row = {
        "windows": str(len(boxes)),
        "agents/window": f"{np.mean([b.shape[1] for b in boxes]):.1f}",
        "in sight": f"{seen.mean():.0%}",
        "speed m/s": f"{statistics.median(speeds):.2f}" if speeds else "-",
        "box h px 10/50/90": q(h),
    }
    if kind == "jrdb":
        pano = get_panorama("jrdb")
        rng = np.concatenate([np.linalg.norm(p, axis=-1).ravel() for p in pos])
        hh = np.concatenate([b[..., 3].ravel() for b in boxes])
        bottom = np.concatenate([(b[..., 1] + b[..., 3]).ravel() for b in boxes])
        ok = np.isfinite(hh)
        bins = []
        for lo, hi in zip(RANGE_BINS[:-1], RANGE_BINS[1:], strict=True):
            m = ok & (rng >= lo) & (rng < hi)
            bins.append(f"{np.median(hh[m]):.0f}" if m.any() else "-")
        row["box h px by range 0-5/5-10/10-20/20-30/30+ m"] = "/".join(bins)
        far = ok & (rng > 3.0)
        implied = (bottom[far] - pano.c_y) * rng[far] / pano.f_v
        row["implied camera height m"] = f"{np.median(implied):.2f}" if far.any() else "-"
    return row


def gps_error(ds: Path, name: str = "gps") -> str:
    """Median / 95 % of ``|NAME - pos|`` over the stored rows (``gps``, or ``lidar``: the
    second device of ``--preset jrdb``); "-" where the dataset has no such columns."""
    tracks = pq.read_table(ds / "tracks")
    if f"{name}_x" not in tracks.column_names:
        return "-"
    t = tracks.select(["x", "y", f"{name}_x", f"{name}_y"]).to_pydict()
    e = np.hypot(np.subtract(t[f"{name}_x"], t["x"]), np.subtract(t[f"{name}_y"], t["y"]))
    return f"{np.nanmedian(e):.2f} / {np.nanpercentile(e, 95):.2f}"


def sim_stats(preset: str, n: int, per_sim: int, a, tmp: Path) -> dict[str, str]:
    ds = tmp / f"ds-{preset}"
    cmd = [sys.executable, "-m", "simgen.generate", "--preset", preset, "--n", str(n)]
    cmd += ["--scenes-per-sim", str(per_sim), "--out", str(ds), "--quiet", "--seed", str(a.seed)]
    subprocess.run(cmd, check=True, cwd=ROOT, capture_output=True)
    kind = LAYOUT[preset]
    out = tmp / f"{preset}.pkl"
    args = [str(ds), "--format", "ost-pkl" if kind == "vifi" else "jrdb-pkl", "--out", str(out)]
    args += [
        "--t-obs",
        str(a.t_obs),
        "--t-pred",
        str(a.t_pred),
        "--agents",
        "0",
        "--index-dir",
        str(tmp / "idx"),
    ]
    with contextlib.redirect_stdout(io.StringIO()):
        code = export_main(args)
    if code != 0:
        return {"windows": "0"}
    row = window_stats(kind, *read_layout(kind, out))
    row["gps error m 50/95 %"] = gps_error(ds)
    row["lidar error m 50/95 %"] = gps_error(ds, "lidar")
    return row


def raw_stepping(cfg: GeneratorConfig, chunk: int, net: Path) -> Run:
    """``bench_generate.raw_stepping`` for either camera: a fixed camera's simulation gets the
    junction the generator's does (its focus traffic gathers there)."""
    junction = None
    if cfg.camera.mode == "static":
        junction = chunk_junction(cfg, chunk, list(static_views(net, cfg)))
    return generate_raw_stepping(cfg, chunk, net, junction=junction)


def speed(preset: str, n: int, per_sim: int, repeats: int) -> str:
    cfg = apply_preset(GeneratorConfig(n=n, scenes_per_sim=per_sim), preset).validate()
    raws = [[] for _ in range(cfg.n_chunks)]
    gens = [[] for _ in range(cfg.n_chunks)]
    with tempfile.TemporaryDirectory() as tmp:
        map_dir = make_map(cfg, Path(tmp))
        net = map_dir / "net.net.xml"
        generator(cfg, 0, map_dir, Path(tmp) / "warm")  # imports and caches, not timed
        for rep in range(repeats):
            for chunk in range(cfg.n_chunks):
                out = Path(tmp) / f"ds{rep}"
                for side in ("raw", "gen") if (chunk + rep) % 2 == 0 else ("gen", "raw"):
                    if side == "raw":
                        raws[chunk].append(raw_stepping(cfg, chunk, net))
                    else:
                        gens[chunk].append(generator(cfg, chunk, map_dir, out))
    raw = [_fastest(r) for r in raws]
    gen = [_fastest(g) for g in gens]
    ratios = sorted(g / r for g, r in zip(gen, raw, strict=True))
    return (
        f"{n / sum(gen):.1f} scenes/s ({1000 * sum(gen) / n:.0f} ms a {cfg.frames}-frame scene), "
        f"raw stepping {1000 * sum(raw) / n:.0f} ms; ratio median {statistics.median(ratios):.2f} "
        f"(range {ratios[0]:.2f}-{ratios[-1]:.2f}) over {len(ratios)} simulations"
    )


def print_table(rows: dict[str, dict[str, str]]) -> None:
    keys = list(dict.fromkeys(k for r in rows.values() for k in r))
    print("| statistic | " + " | ".join(rows) + " |")
    print("|---|" + "---|" * len(rows))
    for k in keys:
        print(f"| {k} | " + " | ".join(r.get(k, "-") for r in rows.values()) + " |")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--presets", default="vifi,jrdb", help="comma-separated presets (vifi,jrdb)")
    p.add_argument(
        "--real", action="append", default=[], metavar="KIND:PATH", help="vifi:PATH or jrdb:PATH"
    )
    p.add_argument("--parts", default="stats,speed", help="stats, speed or both (default)")
    p.add_argument("--n", type=int, default=12, help="scenes per preset for the statistics (12)")
    p.add_argument("--scenes-per-sim", type=int, default=6, help="scenes per simulation (6)")
    p.add_argument("--t-obs", type=int, default=100, help="observed frames of a window (100)")
    p.add_argument("--t-pred", type=int, default=100, help="predicted frames of a window (100)")
    p.add_argument("--speed-n", type=int, default=8, help="scenes per preset for the speed (8)")
    p.add_argument("--repeats", type=int, default=2, help="alternating runs per side (2)")
    p.add_argument("--seed", type=int, default=0, help="generator seed (0)")
    a = p.parse_args()
    presets = [s for s in a.presets.split(",") if s]
    parts = set(a.parts.split(","))
    if "stats" in parts:
        rows: dict[str, dict[str, str]] = {}
        with tempfile.TemporaryDirectory() as tmp:
            for preset in presets:
                rows[f"sim {preset}"] = sim_stats(preset, a.n, a.scenes_per_sim, a, Path(tmp))
        for spec in a.real:
            kind, _, path = spec.partition(":")
            if kind not in FPS or not path:
                raise SystemExit(f"--real {spec!r}: expected vifi:PATH or jrdb:PATH")
            row = window_stats(kind, *read_layout(kind, Path(path)))
            row["gps error m 50/95 %"] = row["lidar error m 50/95 %"] = "n/a (no truth)"
            rows[f"real {kind}"] = row
        print(
            f"windows of {a.t_obs} + {a.t_pred} frames in the real layouts (sim: --n {a.n}, seed {a.seed})"
        )
        print_table(rows)
    if "speed" in parts:
        for preset in presets:
            print(
                f"[speed] {preset}: {speed(preset, a.speed_n, min(a.speed_n, a.scenes_per_sim), a.repeats)}"
            )


if __name__ == "__main__":
    main()
