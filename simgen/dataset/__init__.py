"""The dataset on disk: ``manifest.json`` plus three Parquet tables in long format.

* :mod:`~simgen.dataset.schemas`  - the tables' columns (the on-disk contract), scene <-> rows;
* :mod:`~simgen.dataset.files`    - checksums, Parquet settings, atomic writes;
* :mod:`~simgen.dataset.manifest` - reading and checking ``manifest.json``;
* :mod:`~simgen.dataset.writer`   - writing one shard;
* :mod:`~simgen.dataset.reader`   - :class:`Dataset`, reading scenes back;
* :mod:`~simgen.dataset.resume`   - the ``--out`` folder, resuming a killed run;
* :mod:`~simgen.dataset.renoise`  - redrawing the noise of a dataset.
"""

from simgen.dataset.files import sha256, shard_name, write_json_atomic, write_parquet
from simgen.dataset.manifest import FORMAT, FORMAT_VERSION, MANIFEST, read_manifest
from simgen.dataset.reader import Dataset
from simgen.dataset.schemas import SCHEMAS, TABLES
from simgen.dataset.writer import write_shard

__all__ = [
    "FORMAT",
    "FORMAT_VERSION",
    "MANIFEST",
    "SCHEMAS",
    "TABLES",
    "Dataset",
    "read_manifest",
    "sha256",
    "shard_name",
    "write_json_atomic",
    "write_parquet",
    "write_shard",
]
