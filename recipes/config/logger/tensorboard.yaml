# TorchRL's TensorboardLogger under <run>/logs/ (needs `pip install tensorboard`)
backend: tensorboard
