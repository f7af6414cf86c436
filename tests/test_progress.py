"""Progress is reported per scene, from the process that simulates it."""

from pathlib import Path

from simgen.backends.sumo_map import build_map
from simgen.config import GeneratorConfig, TrafficConfig
from simgen.generate import _map_dir_name, produce_chunk


def test_each_scene_is_reported_once_as_it_is_made(tmp_path: Path):
    cfg = GeneratorConfig(n=3, frames=10, scenes_per_sim=3, traffic=TrafficConfig(warmup=10.0))
    cfg = cfg.validate()
    build_map(cfg.map, cfg.buildings, cfg.seed, tmp_path / "maps" / _map_dir_name(cfg))
    ticks: list[int] = []
    record = produce_chunk(cfg.to_dict(), 0, str(tmp_path), progress=ticks.append)
    assert ticks == [0, 0, 0]
    assert record["scene_ids"] == [0, 1, 2]
    # The simulation's temporary files lived in the dataset folder and are gone.
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".tmp")]
