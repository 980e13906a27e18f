"""The live service's processes: robot (simulator), control (``ControlPipeline``), recorder, and the
shared pieces they use (teleop command validation, the control-state message)."""
