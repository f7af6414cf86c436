"""Geo conversion: world-frame metres to WGS84 degrees with a map's projection."""

from __future__ import annotations

from functools import lru_cache

import numpy as np


@lru_cache(maxsize=8)
def _transformer(proj: str):
    from pyproj import Transformer

    return Transformer.from_crs(_fast_proj(proj), "EPSG:4326", always_xy=True)


def _fast_proj(proj: str) -> str:
    """``proj`` with PROJ's ``+approx`` (Evenden-Snyder) transverse Mercator where it applies.

    It is about a third faster than PROJ's default (Poder-Engsager) and agrees with it to
    ~1e-14 degrees (nanometres) within a few kilometres of the central meridian, which is
    where a simulated map lies (tests/test_build.py checks the agreement).
    """
    if ("+proj=tmerc" in proj or "+proj=utm" in proj) and "+approx" not in proj:
        return f"{proj} +approx"
    return proj


def to_latlon(xy: np.ndarray, proj: str) -> np.ndarray:
    """World points (..., 2) metres -> (..., 2) WGS84 (lat, lon) degrees with the map's projection."""
    lon, lat = _transformer(proj).transform(xy[..., 0], xy[..., 1])
    return np.stack([lat, lon], axis=-1)
