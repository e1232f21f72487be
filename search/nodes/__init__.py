"""The processes of a ``foxhunt run`` scenario, each runnable as ``python -m search.nodes.NAME``.

* ``rx``: a UAV's receiver (vusrp device -> one sounder receiver per rover Gold code), pushes
  measurements and gap events as JSON to the strategy node;
* ``vehicle``: a UAV flying its waypoints, pushing poses to the channel emulator and the strategy;
* ``strategy``: merges every UAV's measurements in time order (deterministic), estimates each
  rover's position and writes the mission record.

The rover transmitters are ``python -m search tx --device ...`` and the channel is
``python -m channel serve ...``; ``search.supervisor`` starts and watches them all.
"""

__all__: list[str] = []
