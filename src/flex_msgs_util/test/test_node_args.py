"""flex_msgs_util.node.init_ros: malformed ``--ros-args`` as one line, rcl's logger untouched.

(The executables themselves are run with malformed arguments in tests/test_nodes.py.)
"""

import pytest

rclpy = pytest.importorskip("rclpy")

from rclpy.context import Context  # noqa: E402
from rclpy.logging import get_logger_level  # noqa: E402

from flex_msgs_util.node import RosArgsError, init_ros  # noqa: E402


def _init(*ros_args):
    ctx = Context()
    try:
        init_ros(["--ros-args", *ros_args], context=ctx)
        return ctx.ok()
    finally:
        rclpy.try_shutdown(context=ctx)


def test_good_arguments_start_rclpy_and_leave_the_rcl_logger_level():
    before = get_logger_level("rcl")
    assert _init("-p", "duration:=2.0", "-r", "a:=b")
    assert get_logger_level("rcl") == before


@pytest.mark.parametrize(("args", "needles"), [
    (["-p", "duration:="], ["'-p duration:='", "expected -p name:=value"]),
    (["--bogus"], ["unknown argument(s) --bogus", "--params-file FILE"]),
    (["-r"], ["-r without its argument", "expected -r from:=to"]),
    (["--params-file", "/nonexistent/p.yaml"], ["/nonexistent/p.yaml: no such file"]),
])
def test_malformed_arguments_raise_one_line_and_leave_the_rcl_logger_level(args, needles):
    before = get_logger_level("rcl")
    with pytest.raises(RosArgsError) as info:
        _init(*args)
    text = str(info.value)
    assert "\n" not in text and " at /" not in text, text  # no C source locations
    for needle in needles:
        assert needle in text, text
    assert get_logger_level("rcl") == before


def test_a_malformed_params_file_names_the_file_and_the_line(tmp_path):
    f = tmp_path / "p.yaml"
    f.write_text("plant:\n  ros__parameters: [\n")
    with pytest.raises(RosArgsError, match=rf"{f}: not a parameters file .*line"):
        _init("--params-file", str(f))
