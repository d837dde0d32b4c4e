# TorchRL's TensorboardLogger under <run>/logs/ (the loggers extra: `pip install -e '.[loggers]'`)
backend: tensorboard
