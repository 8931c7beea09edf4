"""How work reaches the robot and its reports leave it: MQTT, the blob poller, the plan
checker's process, discovery, systemd.
"""
