"""The swarm seen through rerun (docs/view.md): what each agent planned, what it kept clear of,
how hard it pushed, and how close every pair came.

- ``paths``: every entity path of a recording, with its unit and frame (the one place);
- ``samples``: one vehicle's step as the view sees it (from a StepReport or a telemetry row);
- ``recorder``: the samples as rerun columns (batched ``send_columns``, not a log call per item);
- ``viewer``: where a recording goes: an ``.rrd`` file, the web viewer served on 127.0.0.1 by
  the ``rerun`` binary, or a native viewer;
- ``live``: a background thread between an agent's control loop and its recorder (drops when
  behind, never blocks the loop);
- ``replay``: a run directory's telemetry.csv as a recording (runs without an ``.rrd``);
- ``cli``: ``mavformation view RUN_DIR``.

rerun is imported only by ``recorder``, ``viewer`` and ``replay``; nothing in ``mavformation``
outside this package imports rerun, so a flight never depends on the view.
"""
