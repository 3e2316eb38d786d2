"""Plant, presets, simulation loop and CLI: everything that touches MuJoCo, pinocchio or files."""
