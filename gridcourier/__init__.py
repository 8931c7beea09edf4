"""gridcourier: plan grid courses with reinforcement learning and drive a robot along them."""

__version__ = "0.1.0"
