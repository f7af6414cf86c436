"""Frames between simulator steps: a simulation stepped once every ``every`` frames, with
the frames between two steps filled in by linear interpolation.

SUMO moves an agent at a constant speed along its lane within a step, so between two
steps the straight line from one reported point to the next is SUMO's own motion to within
the chord of a curve (a few centimetres in a junction at a 0.2 s step). Headings take the
shorter way round. An agent that is in the simulation at only one of two steps (it
departed, arrived or was inserted between them) is absent from the frames between them.
The camera car is an agent like the others, so its pose, and with it the camera's, is
interpolated the same way: labels projected from the filled-in frames are exact for the
filled-in world.
"""

from __future__ import annotations

import numpy as np

from simgen.backends.base import FrameBatch


def steps_for(n_frames: int, every: int) -> int:
    """Simulator steps that cover ``n_frames`` frames, a step at frames 0, every, 2 every, ...
    and one at or after the last frame."""
    return -(-(n_frames - 1) // every) + 1


def fill_frames(steps: FrameBatch, every: int, n_frames: int, dt: float) -> FrameBatch:
    """The ``n_frames`` frames, ``dt`` seconds apart, of a batch ``steps`` recorded once
    every ``every`` frames (its frame ``j`` is frame ``j * every``); ``ego`` is left NaN
    (the backend derives it from the camera car's rows). With ``every == 1`` the batch is
    returned as it is."""
    if every == 1:
        return steps
    n_ids = max(len(steps.ids), 1)
    key = steps.frame * n_ids + steps.agent
    order = np.argsort(key, kind="stable")
    sorted_key = key.take(order)
    later = key + n_ids  # the same agent one step later
    at = np.minimum(np.searchsorted(sorted_key, later), max(len(key) - 1, 0))
    both = np.flatnonzero(sorted_key.take(at) == later) if len(key) else at
    nxt = order.take(at.take(both))
    dxy = steps.xy.take(nxt, axis=0) - steps.xy.take(both, axis=0)
    dh = np.remainder(steps.heading.take(nxt) - steps.heading.take(both) + np.pi, 2 * np.pi)
    dh -= np.pi
    frame = [steps.frame * every]
    agent, xy, heading = [steps.agent], [steps.xy], [steps.heading]
    start, a0 = steps.frame.take(both) * every, steps.agent.take(both)
    xy0, h0 = steps.xy.take(both, axis=0), steps.heading.take(both)
    for r in range(1, every):
        w = r / every
        frame.append(start + r)
        agent.append(a0)
        xy.append(xy0 + w * dxy)
        heading.append(h0 + w * dh)
    frame_all = np.concatenate(frame)
    keep = np.flatnonzero(frame_all < n_frames)
    keep = keep[np.argsort(frame_all.take(keep), kind="stable")]  # rows grouped by frame
    times = (steps.time[:, None] + dt * np.arange(every)).ravel()[:n_frames]
    return FrameBatch(
        time=times,
        frame=frame_all.take(keep),
        agent=np.concatenate(agent).take(keep),
        ids=steps.ids,
        xy=np.concatenate(xy).take(keep, axis=0),
        heading=np.concatenate(heading).take(keep),
        ego=np.full((n_frames, 4), np.nan),
    )


__all__ = ["fill_frames", "steps_for"]
