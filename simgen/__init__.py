"""OST-Sim scene generator: SUMO scenes with exact camera geometry, tracks and noise.

Entry points: ``python -m simgen.generate`` (make a dataset), ``python -m simgen.preview``
(draw a scene); in code, :class:`simgen.dataset.Dataset` reads a dataset back as
:class:`simgen.scene.Scene` objects.
"""

__version__ = "0.2.0"

__all__ = ["__version__"]
