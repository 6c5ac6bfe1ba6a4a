"""magbias service: HTTP API, storage, background jobs, scheduler and command line.

Layers, highest first; a module imports only from layers below its own (the contract is
``[tool.importlinter]`` in pyproject.toml, checked by tests/project/test_import_layers.py):

1. ``cli`` - the ``magbias`` command; ``server`` - ``magbias serve``
2. ``demo``, ``offline`` - the demo spacecraft, offline estimation and simulation
3. ``main`` - the FastAPI application factory
4. ``api`` (HTTP routes), ``ui`` (dashboard), ``jobs`` (worker, scheduler, tasks): independent
5. ``metrics`` - Prometheus metrics and the database collector
6. ``services`` - the domain operations (spacecraft, passes, estimates, corrected data, keys)
7. ``telemetry_io``, ``schemas`` - telemetry parsing and export, the spacecraft configuration
8. ``db`` (models, sessions, the job queue, migrations), ``storage`` (the sample codec)
9. ``errors``, ``settings``, ``logging_setup`` - imported by every layer, import none

``calib_core`` (the numerical library) imports nothing of ``app``.
"""

__version__ = "0.1.0"
