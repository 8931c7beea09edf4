"""The robot side: an asyncio service that takes plans and drives the motors (no numpy, torch or textual).

Its rooms::

    service.py, commands.py, config.py, config_file.py, cli.py
                the service itself (plans in through link/plan_intake.py, commands through
                commands.py), its configuration, the offline commands
    hardware/   the hardware interface and its backends (pigpio, lgpio, the simulator), the gyro's chip
    motion/     the encoder-PID controller, the plan executor, odometry, the pose filter, the clock
    link/       MQTT, the blob poller, the plan checker's process, discovery, systemd
    jobs/       deliveries, their store, the crash-safe state file
    tools/      calibrate and doctor
"""
