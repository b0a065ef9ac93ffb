"""Training GenAD from the shards (the top floor): the data loader (``genad_model.training.data``), the
training configuration, schedule, sampler, loop, checkpoints and prediction."""
