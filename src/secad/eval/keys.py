"""The metrics of the evaluation protocol by name, apart from their computation so that the benchmark
commands can name them without importing trimesh."""

METRIC_KEYS = ("cd", "ecd", "nc", "num_primitives", "iou", "valid")
