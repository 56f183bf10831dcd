"""The simulation: Eq. 1 kinematics, wind fields and scenario draws, in plain torch (no TorchRL)."""
