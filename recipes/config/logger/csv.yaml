# TorchRL's CSVLogger: one CSV per metric under <run>/logs/scalars/ (metrics.csv holds every row anyway)
backend: csv
