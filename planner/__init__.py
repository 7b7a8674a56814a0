"""Graph search over retargeted motion primitives."""
