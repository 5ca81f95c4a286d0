"""The swarm seen through rerun (docs/view.md): what each agent planned, what it kept clear of,
how hard it pushed, and how close every pair came.

- ``paths``: every entity path of a recording, with its unit and frame (the one place);
- ``samples``: one vehicle's step as the view sees it (from a StepReport or a telemetry row);
- ``recorder``: the samples as rerun columns (batched ``send_columns``, not a log call per item);
- ``viewer``: where a recording goes: an ``.rrd`` file, the web viewer served on 127.0.0.1 by
  the ``rerun`` binary, or a native viewer;
- ``handoff``: the control loop's side: each step copied into a ring in shared memory (drops
  when the writer is behind, never blocks a live loop);
- ``writer``: the writer process behind the ring: samples, the recorder, the sinks;
- ``offline``, ``live``: the offline runner's observer and an agent's live view over them;
- ``replay``: a run directory's telemetry.csv as a recording (runs without an ``.rrd``, and the
  SIL swarm's ``recording.rrd`` at collect);
- ``cli``: ``mavformation view RUN_DIR``.

rerun is imported only by ``recorder``, ``viewer`` (when a stream is opened), ``replay`` and
``readback``; a flying process never imports it (its writer process does), and nothing in
``mavformation`` outside this package does, so a flight never depends on the view.
"""
