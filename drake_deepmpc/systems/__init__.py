"""One Drake LeafSystem per module."""
