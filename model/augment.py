"""Training-time augmentation of batches that keeps every image exactly as it was.

:func:`rotate_batch` turns each window's sensor frame about its origin by an angle: every
position (the in-sight and out-of-sight fixes, the exact track) is rotated, and the
ground-plane homography ``H`` is turned the other way, so that ``H`` still maps each
position to the same pixel. It is the same scene seen by the same camera with the world's
axes turned, so the pixels, the masks and the losses' targets do not change.

Where positions are in world axes (a fixed camera, as Vi-Fi's local metres) those axes say
nothing about the camera, yet a model trained on a few cameras learns their facings from
them and fails on a camera that faces another way. Rotating every training window by a
random angle (``model.train --rotate``) leaves the in-sight pairs as the only way to learn
where the camera looks. In the ego frame (x forward) the axes do say where the camera looks,
so rotating there throws information away.
"""

from __future__ import annotations

import dataclasses
import math

import torch

from model.data import Batch


def rotate_batch(b: Batch, theta: torch.Tensor) -> Batch:
    """``b`` with window ``i``'s positions turned by ``theta[i]`` radians (counter-clockwise
    about its origin, (B,)) and its homographies ``H`` (B, L, 3, 3) turned back, so that
    ``H' [R s, 1] = H [s, 1]`` for every position ``s``."""
    c, s = torch.cos(theta), torch.sin(theta)
    R = torch.stack([torch.stack([c, -s], -1), torch.stack([s, c], -1)], -2)  # (B, 2, 2)

    def turn(x: torch.Tensor) -> torch.Tensor:  # (B, N, L, 2)
        return torch.einsum("bij,bnlj->bnli", R.to(x.dtype), x)

    Q = torch.eye(3, dtype=b.H.dtype, device=b.H.device).repeat(len(theta), 1, 1)
    Q[:, :2, :2] = R.to(b.H.dtype)
    # H' = H Q^T: Q is orthogonal, so H' (Q s) = H s, and H' keeps H's Frobenius norm
    H = b.H @ Q.transpose(1, 2)[:, None]
    return dataclasses.replace(
        b, in_gps=turn(b.in_gps), out_gps=turn(b.out_gps), out_pos=turn(b.out_pos), H=H
    )


def random_rotation(b: Batch, generator: torch.Generator | None = None) -> Batch:
    """``b`` with each window turned by an angle drawn uniformly in [0, 2 pi) from
    ``generator`` (torch's default one when None, so ``model.train --seed`` fixes it)."""
    theta = torch.rand(b.size, generator=generator, dtype=torch.float64) * (2 * math.pi)
    return rotate_batch(b, theta.to(b.in_gps.device))


__all__ = ["random_rotation", "rotate_batch"]
