"""The operator's bench tools on the robot: calibrate and doctor."""
