"""genad_model: the GenAD network in plain PyTorch."""
