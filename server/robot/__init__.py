"""The law on a real arm: the FR3 through libfranka (``franka``), its safety rules (``safety``), a run (``run``).

``pylibfranka`` (the ``[robot]`` extra) is imported only when a robot is
connected, so the rest of the project runs without it.
"""

from server.robot.franka import FCI_PORT, FrankaPlant, RobotStop
from server.robot.run import RobotResult, predict, robot_preset, run_on_robot
from server.robot.safety import SafetyConfig

__all__ = ["FCI_PORT", "FrankaPlant", "RobotStop", "RobotResult", "SafetyConfig", "predict", "robot_preset", "run_on_robot"]
