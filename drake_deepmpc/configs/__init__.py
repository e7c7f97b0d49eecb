"""Packaged YAML configs (``paper.yaml``: the experiment of §6)."""
