"""foxhunt's top layer: the field, the UAV, the mission rules, strategies, campaigns, replay and the CLI.

The entry points are :func:`search.mission.run_mission` (one mission), :mod:`search.campaign`
(many), :mod:`search.replay_cli` (real flights), :mod:`search.run_cli` (the system of processes)
and :func:`search.cli.main` (the ``foxhunt`` command).
"""

__all__: list[str] = []
