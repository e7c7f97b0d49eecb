"""Experiments: the paper's §6 run and the Algorithm 1 authority estimate."""
