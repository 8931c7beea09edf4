"""Fleet planning: many robots on one floor at once, no two on one cell, none swapping.

Pure computation beside ``rl/`` (the ground floor and ``rl/`` only): :mod:`.instance` reads maps,
scenarios and robots files, :mod:`.lacam` finds a first solution (LaCAM over PIBT), :mod:`.lns`
improves it, :mod:`.cbs` proves optima for a few robots, :mod:`.solve` puts them together.
"""
