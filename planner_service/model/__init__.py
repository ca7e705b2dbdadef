"""The P2DBM forecasting model: featurizer, network, loss, checkpoints (imports torch)."""
