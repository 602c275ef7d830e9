"""Synthetic guidance-camera images of the mixed line (pyrender, headless via OSMesa)."""
