"""``consensus-env compare``: the paper's baselines against learned gains (``run``)."""
