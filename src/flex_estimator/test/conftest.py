"""Shared test set-up (isolated ROS discovery, headless plots) and fixtures."""

import sys
from pathlib import Path

from flex_msgs_util.testing import harness, ros_context  # noqa: F401

# Helper modules of this test folder import by plain name under --import-mode=importlib.
sys.path.insert(0, str(Path(__file__).resolve().parent))
