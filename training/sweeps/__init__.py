"""``consensus-env sweep``: sweep files (``spec``), the jobs a run executes (``jobs``), the
shared run records (``records``), the driver (``run``) and its Ray Tune side (``tune``).

The YAML files beside the modules are example sweep files (package data)."""
