"""The SIL swarm launcher: a pure plan, one supervisor for every child, the collect step.

``plan.plan_swarm`` (the children's command lines, pure), ``supervisor.Supervisor`` (start,
readiness, stop order), ``collect`` (faults.json, merged telemetry, report); ``run.run_swarm``
puts them together.
"""
