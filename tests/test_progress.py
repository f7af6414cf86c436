"""Progress is reported per scene, from the process that simulates it."""

from pathlib import Path

from simgen.config import GeneratorConfig, TrafficConfig
from simgen.generate import make_map, produce_chunk


def test_each_scene_is_reported_once_as_it_is_made(tmp_path: Path):
    cfg = GeneratorConfig(n=3, frames=10, scenes_per_sim=3, traffic=TrafficConfig(warmup=10.0))
    cfg = cfg.validate()
    make_map(cfg, tmp_path)
    ticks: list[int] = []
    record = produce_chunk(cfg.to_dict(), 0, str(tmp_path), progress=ticks.append)
    assert ticks == [0, 0, 0]
    assert record["scene_ids"] == [0, 1, 2]
    # The simulation's temporary files lived in the dataset folder and are gone.
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".tmp")]
