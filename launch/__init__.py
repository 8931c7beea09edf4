"""The composition roots: the ``gridcourier`` command's dispatch and the demo's wiring.

Top floor: it may import every package; nothing imports it. Each process has one root here.
"""
