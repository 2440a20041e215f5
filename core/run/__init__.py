"""The run wing: checkpoints, devices, loaders and predictions, shared by training and evaluation. Internal."""
