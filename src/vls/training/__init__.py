"""Base-policy training: data windows, configs, the training loop, checkpoints, the runner."""
