"""Session-wide test settings: isolated ROS discovery, headless matplotlib, a ROS context."""

import os

# Set before anything imports rclpy: keep DDS traffic on this machine, and give every pytest
# session its own domain (1..100) so parallel runs do not see each other's topics.
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
os.environ.setdefault("ROS_DOMAIN_ID", str(os.getpid() % 100 + 1))
os.environ["MPLBACKEND"] = "Agg"  # tests never open windows
# Small dense problems on a 2-core machine: BLAS threads only add contention.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import pytest  # noqa: E402


@pytest.fixture
def ros_context():
    """Yield a fresh, initialised rclpy Context; it is shut down afterwards."""
    import rclpy
    import rclpy.context

    ctx = rclpy.context.Context()
    rclpy.init(context=ctx)  # Jazzy: returns None, not a context manager
    try:
        yield ctx
    finally:
        rclpy.try_shutdown(context=ctx)
