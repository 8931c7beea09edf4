"""The robot's hardware behind one small interface: the interface, its backends (pigpio,
lgpio, the simulator) and the sensors' chips.
"""
