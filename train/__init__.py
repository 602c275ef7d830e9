"""Training of the corner network on synthetic and real images."""
