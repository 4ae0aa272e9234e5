"""Other tools' formats: `foxglove` (schemas, derived TF/scene/pose channels), `live_view`
(Foxglove's WebSocket server during a run) and `ros2` (`platoon export --ros2`)."""
