"""Losses of the GenAD network: one module per task, the weights in ``genad_model.config.LossConfig``."""
