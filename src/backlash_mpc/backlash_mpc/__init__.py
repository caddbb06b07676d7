"""Switched model predictive control of the drive train with backlash (paper, sec. 4).

No ROS here (only ``mpc_node.py`` imports rclpy). Public API::

    SwitchedMPC(config="paper-tuned", plant_params=None, tau=SAMPLE_PERIOD, solver="daqp")
    load_config(name_or_path) -> MPCConfig;  available_configs() -> list[str]
"""
import os as _os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    _os.environ.setdefault(_var, "1")

from .config import MPCConfig, available_configs, load_config  # noqa: E402
from .controller import MPCInfo, SwitchedMPC  # noqa: E402

__all__ = ["SwitchedMPC", "MPCConfig", "MPCInfo", "load_config", "available_configs"]
