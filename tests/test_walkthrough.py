"""A new ROS 2 user's walk-through, as commands in terminals (the UX issue's "done when").

1. The README's first command, run twice: two run folders, ``latest`` at the second.
2. A second terminal, with the line the run prints (``source <run>/env.sh``): list topics,
   ``hz`` of joint_states at the run's rate, get and set a parameter (a read-only one is
   refused), echo one field.
3. The bag played back on sim time (``/clock`` carries the recorded sim time).
4. The GIF of the bending arm, its frames checked for content.
"""

import json
import os
import signal
import subprocess
import sys
import time

import pytest

pytestmark = [pytest.mark.slow, pytest.mark.ros]

FLEXARM = [sys.executable, "-m", "flex_cli.main"]


def _env(extra=None):
    env = dict(os.environ)
    env.pop("ROS_DOMAIN_ID", None)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.update(extra or {})
    return env


def flexarm(*args, env=None, timeout=300):
    return subprocess.run([*FLEXARM, *args], capture_output=True, text=True, timeout=timeout,
                          env=env or _env())


def _terminal_env(run_dir):
    """What `source <run>/env.sh` gives a second terminal."""
    words = (run_dir / "env.sh").read_text().split()
    assert words[0] == "export"
    return _env(dict(w.split("=", 1) for w in words[1:]))


def test_the_first_command_runs_twice(tmp_path):
    out = tmp_path / "out"
    first = flexarm("run", "--duration", "0.2", "--out", str(out), "--quiet")
    assert first.returncode == 0, first.stderr[-2000:]
    second = flexarm("run", "--duration", "0.2", "--out", str(out), "--quiet")
    assert second.returncode == 0, second.stderr[-2000:]
    runs = sorted(p for p in out.iterdir() if p.is_dir() and not p.is_symlink())
    assert len(runs) == 2
    assert (out / "latest").resolve() == runs[-1].resolve()
    for run in runs:
        summary = json.loads((run / "summary.json").read_text())
        assert summary["outcome"] == "finished" and summary["samples"] == 201
    assert "FINISHED" in second.stdout and "RMS tracking error" in second.stdout


def test_a_second_terminal_sees_the_running_stack(tmp_path):
    run_dir = tmp_path / "run"
    # Normal scheduling (--rt-priority 0): DDS at a steady 100 Hz that `topic hz` can hold to
    # the run's own count; under SCHED_FIFO (the default) a publisher side sharing its core
    # with this test's commands drops part of the 1 kHz (counted).
    proc = subprocess.Popen([*FLEXARM, "run", "--mode", "realtime", "--deployment", "chained",
                             "--controller", "sclc", "--duration", "600", "--rt-priority", "0",
                             "--run-dir", str(run_dir), "--quiet"], env=_env(),
                            stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        end = time.monotonic() + 240
        log = run_dir / "logs" / "stack.log"
        while not (log.is_file() and "[plant]: started" in log.read_text()):
            assert proc.poll() is None, proc.stderr.read()[-3000:]
            assert time.monotonic() < end
            time.sleep(0.5)
        env = _terminal_env(run_dir)

        r = flexarm("topic", "list", "-t", env=env)
        assert r.returncode == 0, r.stderr
        for topic in ("/joint_states", "/reference", "/torque_cmd", "/clock"):
            assert topic in r.stdout, r.stdout

        r = flexarm("node", "list", env=env)
        assert r.returncode == 0
        for node in ("/plant", "/trajectory", "/slow_controller", "/fast_controller",
                     "/torque_summer", "/recorder"):
            assert node in r.stdout.split(), r.stdout
        r = flexarm("node", "info", "/plant", env=env)
        assert r.returncode == 0 and "/joint_states" in r.stdout and "/arm_markers" in r.stdout

        r = flexarm("topic", "info", "/joint_states", "-v", env=env)
        assert r.returncode == 0 and "plant" in r.stdout and "RELIABLE" in r.stdout.upper()

        r = flexarm("topic", "hz", "/joint_states", "--duration", "4", "--json", env=env)
        assert r.returncode == 0, r.stderr
        hz = json.loads(r.stdout)

        r = flexarm("param", "get", "/plant", "watchdog_timeout", env=env)
        assert r.returncode == 0 and "0.1" in r.stdout, (r.stdout, r.stderr)
        r = flexarm("param", "set", "/trajectory", "duration_s", "4.5", env=env)
        assert r.returncode == 0, r.stderr
        r = flexarm("param", "get", "/trajectory", "duration_s", env=env)
        assert "4.5" in r.stdout
        r = flexarm("param", "set", "/plant", "watchdog_timeout", "60.0", env=env)
        assert r.returncode == 2 and "read-only" in r.stderr.lower()
        r = flexarm("param", "dump", "/slow_controller", env=env)
        assert r.returncode == 0 and "ros__parameters" in r.stdout and "controller:" in r.stdout

        r = flexarm("topic", "echo", "/joint_states", "--once", "--field", "header.stamp",
                    env=env)
        assert r.returncode == 0 and "sec:" in r.stdout and "nanosec:" in r.stdout

        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=60) == 130
        plant = json.loads((run_dir / "plant_summary.json").read_text())
        rate = hz["published_hz"]
        # The chained loop sends joint_states at its publish_rate (1 kHz under SCHED_FIFO,
        # else 100 Hz), less the periods a publisher side that fell behind did not send
        # (counted; the bag gets every period): published_periods counts what went to DDS.
        ch = plant["chained"]
        expected = ch["published_periods"] / plant["wall_s"]
        assert ch["published_periods"] <= plant["steps"] * ch["publish_rate_hz"] * 1e-3 + 1
        print(f"hz: published {rate:.1f}/s (received {hz['rate_hz']:.1f}/s, missed "
              f"{hz['missed']} of {hz['published']}) vs {expected:.1f}/s expected: "
              f"{ch['published_periods']} of the plant's {plant['steps']} periods sent in "
              f"{plant['wall_s']:.1f} s ({ch['publish_dropped']} periods behind, not sent)")
        # On 2 cores the observer slows what it observes: while hz receives, the real-time
        # plant ran at ~300-360 steps/s against a 590-650 average over the run (measured),
        # so the run's average bounds the window's rate only loosely.
        assert 0.3 * expected <= rate <= 1.5 * expected
        assert hz["rate_hz"] <= rate * 1.1 and hz["messages"] > 100
    finally:
        if proc.poll() is None:
            proc.kill()
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        proc.wait()


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    run = tmp_path_factory.mktemp("walk") / "run"
    r = flexarm("run", "--controller", "sclc", "--duration", "0.5", "--run-dir", str(run),
                "--quiet")
    assert r.returncode == 0, r.stderr[-2000:]
    return run


def test_the_bag_plays_back_on_sim_time(recorded, tmp_path):
    # outside the ephemeral ports; 219..222 is this test's (see test_stack_e2e.py)
    env = _env({"ROS_DOMAIN_ID": str(os.getpid() % 4 + 219)})
    listener = subprocess.Popen([*FLEXARM, "echo", "/clock", "--count", "5", "--timeout",
                                 "60"], env=env, stdout=subprocess.PIPE, text=True)
    # The player waits for subscribers on the topics it plays (/clock is not one of them):
    # a second listener on /joint_states, started after the /clock one, gates the start.
    data = subprocess.Popen([*FLEXARM, "echo", "/joint_states", "--count", "1", "--timeout",
                             "60"], env=env, stdout=subprocess.DEVNULL, text=True)
    try:
        time.sleep(3.0)  # the listeners are up
        r = flexarm("bag", "play", str(recorded / "bag"), "--clock", "--topics",
                    "/joint_states", "--wait-for-subscribers", "1", "--delay", "1.0",
                    "--quiet", env=env)
        assert r.returncode == 0, r.stderr
        out, _ = listener.communicate(timeout=60)
        assert data.wait(timeout=60) == 0
    finally:
        for p in (listener, data):
            if p.poll() is None:
                p.kill()
    secs = [int(line.split(":")[1]) for line in out.splitlines() if line.startswith("  sec:")
            or line.startswith("sec:")]
    assert secs and max(secs) == 0, out  # sim time (0..0.5 s), not the wall clock (~1.8e9)


def test_the_gif_shows_the_arm_moving(recorded, tmp_path):
    from PIL import Image, ImageChops

    gif = tmp_path / "arm.gif"
    r = flexarm("bag", "animate", str(recorded / "bag"), "--out", str(gif), "--fps", "20",
                "--quiet")
    assert r.returncode == 0, r.stderr
    with Image.open(gif) as im:
        frames = []
        try:
            while True:
                frames.append(im.convert("RGB").copy())
                im.seek(im.tell() + 1)
        except EOFError:
            pass
    assert len(frames) >= 8
    first, last = frames[0], frames[-1]
    assert ImageChops.difference(first, last).getbbox() is not None  # the arm moved
    pixels = getattr(first, "get_flattened_data", None) or first.getdata  # Pillow >= 12.1
    dark = sum(1 for p in pixels() if sum(p) < 300)
    assert dark > 200  # something is drawn (the links), not a blank canvas
