"""Drawing scenes and figures: the preview panels, the map layers, the noise figure."""
