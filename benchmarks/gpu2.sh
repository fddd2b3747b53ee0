#!/usr/bin/env bash
# The second GPU run (issue 8's push-world profile and fix, and a one-GPU sweep): the push world's scan
# unrolled 1/2/5/10 steps per iteration against native MuJoCo on the host's threads in the same call,
# the HLO kernel counts behind it, MPPI after the small-fan-in layer change, and the 21 x 64 gamma sweep.
# Run from the repo root on the device machine with .whl/ carried (../shared/tools/device-wheels.sh).
set -u
python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade --target /tmp/site .whl/mujoco*.whl || exit 1
export PYTHONPATH=/tmp/site:$PWD PYTHONUNBUFFERED=1
OUT=${OUT:-/tmp/out}; mkdir -p "$OUT"
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv | tee "$OUT/gpu.txt"
python3 -c "import jax; print(jax.__version__, jax.devices())" | tee -a "$OUT/gpu.txt"
echo "== hlo profile"; timeout 150 python3 benchmarks/_hlo_profile.py --batch 8192 --unroll 1 2 5 10 2>&1 | grep -v -i warp | tee "$OUT/hlo_profile.txt"
run() { local name=$1 limit=$2; shift 2; echo "== $name $*"; timeout "$limit" python3 "benchmarks/$name.py" --out "$OUT/$name.json" "$@" 2>&1 | grep -v -i warp | tail -30; }
run physics 200 --worlds push spring --batches 8192 16384 --unroll 1 2 5 10 --repeats 3
run mppi 120 --model mlp emdn --samples 65536 --iterations 5
run sweep 120
