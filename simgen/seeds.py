"""Seeds derived from the run seed, so every scene is the same whoever generates it."""

from __future__ import annotations

import numpy as np

_SCENE, _NOISE, _SIM = 0, 1, 2


def _derive(*key: int) -> int:
    return int(np.random.SeedSequence([int(k) for k in key]).generate_state(1)[0])


def scene_seed(seed: int, scene_id: int) -> int:
    """Seed of scene ``scene_id`` (its camera choices), a uint32."""
    return _derive(seed, scene_id, _SCENE)


def noise_seed(seed: int, scene_id: int) -> int:
    """Seed of the positioning noise of scene ``scene_id``, a uint32."""
    return _derive(seed, scene_id, _NOISE)


def sim_seed(seed: int, chunk: int) -> int:
    """Seed of the simulation that produces chunk ``chunk`` (SUMO's --seed and its traffic)."""
    return _derive(seed, chunk, _SIM) % (2**31 - 1)
