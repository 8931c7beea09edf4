"""Computation: courses, the BFS oracle, the grid MDP, Q-learning and DQN.

Importing this package never imports torch; only :mod:`rl.dqn` does, on first use.
"""
