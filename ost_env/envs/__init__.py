"""The environment classes (one module per task; ``urban`` holds all registered ids)."""
