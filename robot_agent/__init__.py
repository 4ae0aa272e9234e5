"""Robot software: encoder model, odometry, reference, two-loop controller, torque limiter,
friction estimator (the functional core, `robot_agent.core.RobotCore`) and the process
shell that wires it to the bus (`robot_agent.process`).

Everything except `process` is plain python/numpy with no bus import.
"""
