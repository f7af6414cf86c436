"""Drawing for ``simgen.preview``: the bird's-eye panel, the image-plane panel, the legend.

World frame in metres; image in pixels, origin top-left, v down.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from simgen.render.layers import MapLayers
from simgen.scene import Scene

C_IN, C_OUT, C_ABSENT = "#1b9e77", "#d95f02", "#8c8c8c"  # in-sight, out-of-sight, not present
C_CAM, C_DRIVE, C_WALK, C_BLD = "#3b4cc0", "#9a9ca1", "#dcd8cf", "#c9b79c"
C_BG = "#f7f6f2"
FIG_SIZE, DPI = (18.0, 8.0), 100  # inches -> a 1800 x 800 px PNG


def fov_ground(P: np.ndarray, size: tuple[int, int], near: float, far: float) -> np.ndarray:
    """The camera's field of view on the ground plane z = 0, as a convex polygon (K, 2).

    These are the ground points whose projection with ``P`` (3, 4) lies inside the W x H image
    at camera depth in [``near``, ``far``]: each bound is a half-plane ``a x + b y + c >= 0``
    (``K``'s last row is [0, 0, 1], so row 2 of ``P`` gives the depth), clipped in turn.
    """
    (W, H), rows = size, P[:, [0, 1, 3]]  # columns for x, y and 1 (z = 0)
    one = np.array([0.0, 0.0, 1.0])
    planes = [
        rows[2] - near * one,
        far * one - rows[2],
        rows[0],
        W * rows[2] - rows[0],
        rows[1],
        H * rows[2] - rows[1],
    ]
    centre = -np.linalg.solve(P[:, :3], P[:, 3])[:2]  # camera position
    poly = centre + 2 * far * np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]])
    for a in planes:  # Sutherland-Hodgman against one half-plane
        val = poly @ a[:2] + a[2]
        nxt, vnxt = np.roll(poly, -1, axis=0), np.roll(val, -1)
        out = []
        for p, q, fp, fq in zip(poly, nxt, val, vnxt, strict=True):
            if fp >= 0:
                out.append(p)
            if fp * fq < 0:
                out.append(p + (q - p) * fp / (fp - fq))
        if not out:
            return np.zeros((0, 2))
        poly = np.array(out)
    return poly


def project_points(
    P: np.ndarray, extrinsic: np.ndarray, xyz: np.ndarray, near: float
) -> np.ndarray:
    """Project world points (K, 3) with ``P`` (3, 4); NaN where camera depth <= ``near``."""
    hom = xyz @ P[:, :3].T + P[:, 3]
    depth = xyz @ extrinsic[2, :3] + extrinsic[2, 3]
    return hom[:, :2] / np.where(depth > near, depth, np.nan)[:, None]


def building_silhouettes(
    P: np.ndarray, extrinsic: np.ndarray, layers: MapLayers, near: float, reach: float
) -> list[np.ndarray]:
    """Image outlines of buildings in front of the camera (hulls of projected prisms), far first.

    Each footprint is first cut to the half-plane where both its ground and roof points have
    camera depth > ``near`` (so the projection is exact for convex footprints).
    """
    import shapely

    R, t = extrinsic[:, :3], extrinsic[:, 3]
    centre = -R.T @ t
    norm = max(float(np.linalg.norm(R[2, :2])), 1e-9)
    fwd = R[2, :2] / norm
    side = reach * np.array([-fwd[1], fwd[0]])
    out = []
    for shape, height in layers.buildings:
        worst = max(R[2, 2] * centre[2], -R[2, 2] * (height - centre[2]))  # depth lost to z
        a = centre[:2] + (near + 0.05 + worst) / norm * fwd
        b = centre[:2] + reach * fwd
        part = shapely.Polygon(shape).intersection(
            shapely.Polygon([a + side, a - side, b - side, b + side])
        )
        for piece in getattr(part, "geoms", [part]):
            if piece.geom_type != "Polygon" or piece.area < 0.5:
                continue
            xy = np.asarray(piece.exterior.coords)[:-1]
            prism = np.c_[np.vstack([xy, xy]), np.repeat([0.0, height], len(xy))]
            hull = shapely.MultiPoint(project_points(P, extrinsic, prism, near)).convex_hull
            if hull.geom_type == "Polygon":
                dist = float(np.linalg.norm(xy.mean(axis=0) - centre[:2]))
                out.append((dist, np.asarray(hull.exterior.coords)))
    return [hull for _, hull in sorted(out, key=lambda d: -d[0])]


# -- drawing ---------------------------------------------------------------------------
def agent_status(scene: Scene, f: int) -> np.ndarray:
    """(N,) 0 = in-sight, 1 = out-of-sight, 2 = not present at frame ``f``."""
    return np.where(~scene.present[f], 2, np.where(scene.visible[f], 0, 1))


def draw_birdseye(
    ax: Any, scene: Scene, f: int, layers: MapLayers, near: float, far: float, radius: float
) -> None:
    """The left panel: map, camera and frustum, agents at ``f``, exact and GPS tracks."""
    from matplotlib.collections import LineCollection, PolyCollection
    from matplotlib.patches import Polygon

    from simgen.camera import box_corners

    ax.set_facecolor(C_BG)
    ax.add_collection(PolyCollection(layers.drive, facecolors=C_DRIVE, edgecolors="none", zorder=1))
    ax.add_collection(PolyCollection(layers.walk, facecolors=C_WALK, edgecolors="none", zorder=1.5))
    ax.add_collection(
        LineCollection(
            layers.marks,
            colors="white",
            linewidths=0.6,
            linestyles=(0, (4, 4)),
            alpha=0.7,
            zorder=1.6,
        )
    )
    ax.add_collection(
        PolyCollection(
            [b for b, _ in layers.buildings],
            facecolors=C_BLD,
            edgecolors="#8f7d64",
            linewidths=0.6,
            zorder=2,
        )
    )
    fov = fov_ground(scene.P[f], scene.image_size, near, far)
    if len(fov):
        ax.add_patch(
            Polygon(
                fov,
                closed=True,
                facecolor=C_CAM,
                alpha=0.12,
                edgecolor=C_CAM,
                linewidth=1.0,
                linestyle="--",
                zorder=2.5,
            )
        )
    path = scene.ego_pose[:, :2]
    ax.plot(path[:, 0], path[:, 1], color=C_CAM, lw=2.6, alpha=0.55, zorder=3.6)
    ax.plot(*path[0], marker="s", ms=6, color=C_CAM, alpha=0.8, zorder=3.6)
    ax.plot(*path[f], marker="o", ms=9, color=C_CAM, mec="white", mew=1.5, zorder=6)
    status = agent_status(scene, f)
    colours = np.array([C_IN, C_OUT, C_ABSENT])[status]
    for i in range(scene.n_agents):
        ax.plot(
            scene.pos[:, i, 0], scene.pos[:, i, 1], color=colours[i], lw=1.2, alpha=0.85, zorder=3.5
        )
        gps = np.where(scene.gps_valid[:, i, None], scene.gps[:, i], np.nan)
        ax.plot(
            gps[:, 0],
            gps[:, 1],
            color=colours[i],
            lw=0.8,
            ls=":",
            marker=".",
            ms=2.5,
            alpha=0.75,
            zorder=3.4,
        )
    here = np.flatnonzero(status < 2)
    if len(here):
        corners = box_corners(scene.pos[f, here], scene.heading[f, here], scene.size[here])
        corners = corners[:, :4, :2]  # ground corners
        ax.add_collection(
            PolyCollection(
                list(corners),
                facecolors=colours[here],
                alpha=0.9,
                edgecolors="black",
                linewidths=0.7,
                zorder=5,
            )
        )
        front = corners[:, :2].mean(axis=1)  # corners 0, 1 are the front ones
        ax.add_collection(
            LineCollection(
                np.stack([scene.pos[f, here, :2], front], axis=1),
                colors="black",
                linewidths=0.7,
                zorder=5.1,
            )
        )
        small = here[scene.size[here, 0] < 2.5]  # pedestrians, bicycles: a dot to find them by
        ax.scatter(
            scene.pos[f, small, 0],
            scene.pos[f, small, 1],
            s=16,
            c=colours[small],
            edgecolors="black",
            linewidths=0.6,
            zorder=5.2,
        )
    lo = np.minimum(path[f] - radius, np.nanmin(path, axis=0) - 15.0)
    hi = np.maximum(path[f] + radius, np.nanmax(path, axis=0) + 15.0)
    mid, half = (lo + hi) / 2, float((hi - lo).max() / 2)
    ax.set(
        xlim=(mid[0] - half, mid[0] + half),
        ylim=(mid[1] - half, mid[1] + half),
        aspect="equal",
        xlabel="x east (m)",
        ylabel="y north (m)",
    )
    ax.set_title("bird's-eye view (world frame)", fontsize=11)


def draw_image(ax: Any, scene: Scene, f: int, layers: MapLayers, near: float, far: float) -> None:
    """The right panel: the camera's W x H image plane at frame ``f``."""
    import shapely
    from matplotlib.patches import Polygon, Rectangle

    W, H = scene.image_size
    P, E = scene.P[f], scene.extrinsic[f]
    m = 0.06 * W
    ax.set_facecolor("#e3e3e3")
    ax.add_patch(Rectangle((0, 0), W, H, facecolor="#eef3f8", edgecolor="none", zorder=0.5))
    clip = Rectangle((0, 0), W, H, transform=ax.transData)
    yaw = scene.ego_pose[f, 3] + np.array([-0.6, 0.6])
    hz = np.c_[np.cos(yaw), np.sin(yaw), np.zeros(2)] @ P[:, :3].T
    if (hz[:, 2] > 0).all():  # the horizon: vanishing points of horizontal directions
        uv = hz[:, :2] / hz[:, 2:]
        slope = (uv[1, 1] - uv[0, 1]) / (uv[1, 0] - uv[0, 0])
        v0 = uv[0, 1] + slope * (0 - uv[0, 0])
        ground = Polygon(
            [(0, v0), (W, v0 + slope * W), (W, H), (0, H)],
            facecolor="#f3f1ec",
            edgecolor="#b5b5b5",
            lw=0.8,
            zorder=0.6,
        )
        ax.add_patch(ground)
        ground.set_clip_path(clip)
    for poly in layers.drive:  # road outlines on the ground, densified so they bend right
        line = np.asarray(shapely.segmentize(shapely.LineString(poly), 2.0).coords)
        if np.linalg.norm(line.mean(axis=0) - scene.ego_pose[f, :2]) > 2 * far:
            continue
        uv = project_points(P, E, np.c_[line, np.zeros(len(line))], near)
        (line,) = ax.plot(uv[:, 0], uv[:, 1], color="#c4c4c4", lw=0.6, zorder=0.7)
        line.set_clip_path(clip)
    for hull in building_silhouettes(P, E, layers, near, 2 * far):
        ax.add_patch(Polygon(hull, facecolor="#e6dccb", edgecolor="#a08c6e", lw=0.6, zorder=0.8))
        ax.patches[-1].set_clip_path(clip)
    status = agent_status(scene, f)
    for i in np.flatnonzero(status == 0):
        ax.plot(*scene.center2d[:, i].T, color=C_IN, lw=1.0, alpha=0.35, zorder=2)
    for i in np.flatnonzero(status == 1):
        (u, v), box = scene.center2d[f, i], scene.box2d[f, i]
        if np.isfinite(box).all():
            ax.add_patch(
                Rectangle(
                    box[:2],
                    box[2] - box[0],
                    box[3] - box[1],
                    fill=False,
                    edgecolor=C_OUT,
                    lw=1.0,
                    ls="--",
                    alpha=0.8,
                    zorder=3,
                )
            )
        if np.isfinite(u):
            ax.plot(u, v, marker="x", ms=6, mew=1.5, color=C_OUT, zorder=3.5)
    placed: list[
        tuple[float, float, float, float]
    ] = []  # label boxes, to stack rather than overlap
    cw, lh = W / 150, H / 36  # about one character's width and a label's height, in pixels
    for i in sorted(np.flatnonzero(status == 0), key=lambda i: tuple(scene.box2d[f, i, [1, 0]])):
        x1, y1, x2, y2 = scene.box2d[f, i]
        ax.add_patch(
            Rectangle((x1, y1), x2 - x1, y2 - y1, fill=False, edgecolor=C_IN, lw=1.8, zorder=4)
        )
        ax.plot(*scene.center2d[f, i], marker="o", ms=3, color=C_IN, zorder=4)
        label, x, y = str(scene.agent_type[i]), max(x1, 0.0), max(y1, 0.0) - 6
        w = cw * len(label)
        while any(x < b1 and a1 < x + w and y - lh < d1 and c1 < y for a1, b1, c1, d1 in placed):
            y -= lh
        placed.append((x, x + w, y - lh, y))
        ax.text(
            x,
            y,
            label,
            fontsize=7,
            color="white",
            va="bottom",
            ha="left",
            zorder=4.5,
            clip_on=True,
            bbox={"boxstyle": "square,pad=0.15", "fc": C_IN, "ec": "none"},
        )
    ax.add_patch(Rectangle((0, 0), W, H, fill=False, edgecolor="black", lw=1.2, zorder=6))
    ax.set(xlim=(-m, W + m), ylim=(H + m, -m), aspect="equal", xlabel="u (px)", ylabel="v (px)")
    ax.set_title(f"camera image plane, {W} x {H} px", fontsize=11)


def legend_handles() -> list[Any]:
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    return [
        Patch(color=C_DRIVE, label="driving lane / junction"),
        Patch(color=C_WALK, label="sidewalk / crossing"),
        Patch(fc=C_BLD, ec="#8f7d64", label="building"),
        Patch(
            facecolor=C_CAM,
            alpha=0.25,
            edgecolor=C_CAM,
            ls="--",
            label="field of view on the ground (to far)",
        ),
        Line2D(
            [],
            [],
            color=C_CAM,
            lw=2.2,
            alpha=0.6,
            marker="o",
            ms=7,
            label="camera path (square: start), pose",
        ),
        Patch(fc=C_IN, ec="black", label="agent in sight"),
        Patch(fc=C_OUT, ec="black", label="agent out of sight"),
        Line2D([], [], color="black", lw=1.2, label="exact track"),
        Line2D(
            [], [], color="black", lw=0.8, ls=":", marker=".", ms=4, label="GPS track (valid fixes)"
        ),
        Line2D([], [], color=C_ABSENT, lw=1.2, label="track, agent absent at this frame"),
        Patch(fill=False, edgecolor=C_IN, lw=1.8, label="image: box2d in sight"),
        Patch(fill=False, edgecolor=C_OUT, ls="--", label="image: exact box2d out of sight"),
        Line2D(
            [], [], color=C_OUT, ls="", marker="x", mew=1.5, label="image: center2d out of sight"
        ),
        Line2D([], [], color=C_IN, lw=1.0, alpha=0.4, label="image: visual track (in sight)"),
    ]
