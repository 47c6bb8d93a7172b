#!/usr/bin/env bash
# One-command set-up of the flexarm workspace (idempotent; run from any folder).
#
#   1. .venv at the repo root (python3.11: the ros-jazzy-* wheels are cp311 only),
#   2. pinned dependencies: requirements.txt with constraints.txt,
#   3. the ament_python packages under src/ installed *editable* into .venv,
#   4. `colcon build` of src/ into build/ install/ log/ (proves colcon accepts the workspace),
#   5. a smoke import of rclpy, flex_plant_sim and the flexarm CLI,
#   6. the numba caches of the plant, NN, fast-controller and trajectory kernels and of the compiled
#      chain and offline loop (flex_chain.kernels) warmed (fails set-up if numba cannot compile).
#
# Where the console scripts go (checked by experiment with pip 26.3, setuptools 79.0.1 and
# colcon-core 0.21.3):
#   - pip builds every package through PEP 517/660 (pip 26 has no legacy `setup.py develop`
#     path any more: --no-use-pep517 is gone). The entry points become scripts that pip itself
#     writes into .venv/bin, for editable and for regular installs alike; the setup.cfg
#     [develop] script_dir / [install] install_scripts options are ignored by pip. So
#     `.venv/bin/flexarm` (and .venv/bin/plant, trajectory, slow_controller, fast_controller,
#     torque_summer, recorder) are on the venv's PATH.
#   - colcon's ament_python build runs `setup.py install --install-scripts <setup.cfg value>`,
#     so the same entry points land in install/<pkg>/lib/<pkg>/<exe>: the `ros2 run <pkg>
#     <exe>` layout.
#   - The editable install maps the python packages to src/*/<pkg>/ (live edits, no
#     reinstall; a *new* entry point needs this script again). It does NOT install
#     data_files (share/<pkg>/package.xml, config/*.yaml, the ament index marker): in the venv
#     find config files through the source tree; the colcon install/ has them under share/.
#   - --no-build-isolation: the venv's pinned setuptools builds the packages (fast, no
#     download). setuptools 65.5 that python3.11's venv starts with lacks bdist_wheel, and
#     colcon-core 0.21 requires setuptools<80, hence the pin setuptools==79.0.1.
set -euo pipefail

log() { printf 'setup: %s\n' "$*" >&2; }

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
VENV="$ROOT/.venv"
PACKAGES=(flex_msgs_util flex_plant_sim flex_trajectory flex_slow_nn flex_fast_hinf flex_estimator
          flex_chain flex_analysis flex_foxglove flex_bringup flex_bench flex_cli)
start=$SECONDS

if [[ ! -x "$VENV/bin/python" ]]; then
    # $PYTHON if given, else python3 when it is 3.11, else python3.11.
    py="${PYTHON:-python3}"
    if [[ -z "${PYTHON:-}" ]] && command -v python3.11 >/dev/null 2>&1 &&
        ! python3 -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))' 2>/dev/null; then
        py=python3.11
    fi
    log "creating .venv with $py"
    "$py" -m venv "$VENV"
fi
if ! "$VENV/bin/python" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))'; then
    log "error: .venv is not Python 3.11 (the ROS 2 Jazzy wheels are cp311 only);"
    log "       remove .venv and re-run with PYTHON=/path/to/python3.11"
    exit 1
fi

pip=("$VENV/bin/python" -m pip --disable-pip-version-check)
log "pip: pinned pip"
"${pip[@]}" install -q --upgrade pip -c constraints.txt
log "pip: requirements.txt (constraints.txt)"
"${pip[@]}" install -q -r requirements.txt -c constraints.txt
log "pip: flexarm packages (editable)"
editable=()
for pkg in "${PACKAGES[@]}"; do editable+=(-e "src/$pkg"); done
# (the filter only silences setuptools' generic "Editable installation" banner)
PYTHONWARNINGS="ignore:Editable installation" \
    "${pip[@]}" install -q --no-build-isolation -c constraints.txt "${editable[@]}"

log "colcon build (build/ install/ log/)"
colcon_out="$(mktemp)"
trap 'rm -f "$colcon_out"' EXIT
if ! "$VENV/bin/colcon" --log-base log build --base-paths src \
        --build-base build --install-base install \
        --event-handlers console_direct- console_start_end- >"$colcon_out" 2>&1; then
    cat "$colcon_out" >&2
    log "error: colcon build failed (logs in log/latest_build)"
    exit 1
fi
grep -E '^Summary:' "$colcon_out" | sed 's/^/setup: colcon: /' >&2 || true

log "smoke check"
"$VENV/bin/python" -c 'import rclpy, flex_plant_sim, flex_cli.main'
for f in "$VENV/bin/flexarm" "install/flex_plant_sim/lib/flex_plant_sim/plant" \
        "install/flex_bringup/lib/flex_bringup/run_stack.sh"; do
    if [[ ! -x "$f" ]]; then
        log "error: $f is missing"
        exit 1
    fi
done

# The numba kernels (plant: flex_plant_sim/compiled.py, sensors: flex_plant_sim/sensors/kernels.py,
# NN and residual-NN steps: flex_slow_nn/kernels.py, fast step: flex_fast_hinf/kernels.py,
# estimator step: flex_estimator/kernels.py) compile in 10-25 s on first use; cache=True keeps the machine code in __pycache__ beside
# them. Warm them for the editable source tree (.venv/bin/plant, tests) and for colcon's
# installed copy (`ros2 run`), so no node pays the compile at start-up. backend="numba" and
# compiled=True fail instead of falling back to numpy.
warm='import time
t0 = time.perf_counter()
import numpy as np
import flex_plant_sim.compiled as c
import flex_slow_nn.kernels as k
import flex_fast_hinf.kernels as fk
from flex_fast_hinf.core import FastLQRController
from flex_plant_sim.model import ArmModel
from flex_plant_sim.sim import Simulator
from flex_slow_nn.core import NNController
from types import SimpleNamespace as S
s = Simulator(ArmModel(), backend="numba")
s.reset()
s.step([0.1, 0.0], 1e-3)
s.energy(), s.tip_deflections(), s.tip_position(), s.link1_tip_position()
s.arm.mass_bias(s.x), s.arm.manifold(s.x[:2], s.x[:2], s.x[:2]), s.arm.slow_terms(s.x[:2], s.x[:2])
from flex_fast_hinf.core import Manifold
Manifold(s.model).series(np.zeros((2, 2)), np.zeros((2, 2)), np.ones((2, 2)))
nn = NNController(seed=0, compiled=True)
z = np.zeros(2)
for _ in range(2):
    nn.step(S(theta=z, theta_dot=z), S(pos=z + 0.1, vel=z, acc=z), 1e-3)
from flex_plant_sim.params import ArmParams
from flex_slow_nn.residual import ResidualNNController
rn = ResidualNNController(ArmParams(), seed=0, compiled=True)
for _ in range(2):
    rn.step(S(theta=z, theta_dot=z, alpha_dot=z), S(pos=z + 0.1, vel=z + 0.1, acc=z), 1e-3)
FastLQRController(compiled=True).step(s.state, z + 0.1, 1e-3)
from flex_fast_hinf.core import FastHinfController
from flex_fast_hinf.design import HinfWeights
for w in (HinfWeights.paper(), HinfWeights.tuned()):  # the schedules (disk cache)
    FastHinfController(ArmParams(), w)
from flex_chain.closed_loop import build_stack, run_offline
from flex_chain.compiled import CompiledChain
st = build_stack("sclc", "tuned")
assert run_offline(st, 0.01, engine="compiled").outcome == "finished"
CompiledChain(lambda: st.trajectory, st.slow, st.fast, st.summer, 2, 1e-3, 1000000,
              st.envelope).answer(0, st.sim.x)
from flex_plant_sim.sensors import SensorModel, sensors_from_dict
from flex_plant_sim.sensors.kernels import measure_into
from flex_estimator.core import StateEstimator
cfg = sensors_from_dict({"motor_encoders": {}, "strain_gauges": {"half_thickness": 1e-3, "noise": 1e-6}})
sm = SensorModel(s.model, cfg)
measure_into(*sm.kernel_arrays(), s.x, s.x, z, np.zeros(sm.ny), np.empty(sm.ny))
StateEstimator(s.model, cfg, 1e-3, compiled=True).step(np.zeros(sm.ny), z)
print(f"{c.__file__}, {k.__file__}, {fk.__file__} + the compiled chain (numba {c.numba_version()}, {time.perf_counter() - t0:.1f} s)")'
installed=""
for d in "$ROOT"/install/*/lib/python*/site-packages; do installed="$d${installed:+:$installed}"; done
for where in source install; do
    pypath="${PYTHONPATH:-}"
    [[ $where == install ]] && pypath="$installed${pypath:+:$pypath}"
    if ! out="$(PYTHONPATH="$pypath" "$VENV/bin/python" -c "$warm" 2>&1)"; then
        printf '%s\n' "$out" >&2
        log "error: numba cannot compile the kernels (flex_plant_sim, flex_slow_nn, flex_fast_hinf; $where)"
        exit 1
    fi
    log "numba cache warm ($where): ${out##*$'\n'}"
done
log "done in $((SECONDS - start)) s: run .venv/bin/flexarm, tests with ./scripts/test.sh"
