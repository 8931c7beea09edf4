"""Moving from cell to cell: the encoder-PID controller, the plan executor, odometry, the pose
filter, the clock.
"""
