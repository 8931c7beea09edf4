"""The fleet coordinator, a service like the runtime: an MQTT shell around the fleet's planner.

:mod:`.service` joins robots from their retained state, takes tasks and releases moves;
:mod:`.sim` runs it with kinematic robots through a real broker (``gridcourier fleet sim``).
Neither the runtime nor the console imports it: they meet it on the wire.
"""
