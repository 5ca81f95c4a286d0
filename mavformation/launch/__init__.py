"""The SIL swarm launcher: a pure plan (``plan``), one supervisor for every child
(``supervisor``), and the collect step (``collect``); ``run.run_swarm`` puts them together."""
