#!/usr/bin/env bash
# The GPU checks in one go (a few minutes on one card): the CUDA tests, then the env and learner
# benchmarks on the card, with the CPU baseline of the env benchmark measured in the same run.
#
#   bash benchmarks/gpu_check.sh            # writes gpu_check/ beside the checkout (or $OUT)
#
# Needs an environment with deepnoma installed (pip install -e ".[test]") and a CUDA build of
# torch. Every step's output lands in the output folder, so a step that fails or runs out of
# time leaves the ones before it; the GPU entries of benchmarks/RESULTS.md are written from
# gpu_check/*.md. The steps' timeouts add up to 9 minutes, so that the whole script fits one
# 10-minute call.
set -uo pipefail
cd "$(dirname "$0")/.."
out="${OUT:-gpu_check}"
mkdir -p "$out"
py="${PYTHON:-python}"

"$py" - <<'EOF' | tee "$out/device.txt"
import torch
assert torch.cuda.is_available(), "no CUDA device: this script is for a GPU machine"
p = torch.cuda.get_device_properties(0)
print(f"{p.name}, {p.total_memory / 2**30:.0f} GiB, torch {torch.__version__}, CUDA {torch.version.cuda}")
EOF
[ "${PIPESTATUS[0]}" -eq 0 ] || exit 1

# 1. Correctness on the card: every test marked gpu (env against the CPU, every learner's update
#    against the CPU, two end-to-end runs to the tiny optimum).
timeout 200 "$py" -m pytest -q -m gpu tests/test_gpu.py 2>&1 | tee "$out/tests.txt"

# 2. Env steps/s on the card at large batches (raw and through the Collector), lean keys, with
#    the numpy loop timed in rotation with each row as the baseline of the ratios (short numpy
#    blocks, so that the CPU loop does not take the step's time).
timeout 90 "$py" benchmarks/env_throughput.py --device cuda --presets paper_2uav n4_uav \
    --batch 4096 65536 1048576 --keys lean --repeats 3 --numpy-steps 5000 2>&1 \
    | tee "$out/env_cuda.md"

# 3. Learner throughput on the card: the tabular learner and a value-decomposition learner with
#    many env copies per batch.
timeout 80 "$py" benchmarks/learners.py --device cuda --scenarios paper_2uav \
    --agents central_q vdn --evals 2 --oracle-draws 256 --out "$out/runs" \
    --override train.envs=16384 2>&1 | tee "$out/learners_cuda.md"

# 4. Stacked seeds on the card: K seeds one after another against one stack of K x B copies,
#    its members in turn and fused (central_q, 8 seeds of 16384 copies each).
timeout 50 "$py" benchmarks/stacked_seeds.py --agents central_q --seeds 8 --envs 16384 \
    --frames 3276800 --override runtime.device=cuda 2>&1 | tee "$out/stacked_cuda.md"

# 5. A deep learner's stacked seeds on the card: 16 vdn seeds one after another, in turn, and
#    as one vmapped ensemble (train.fuse_networks=true).
timeout 60 "$py" benchmarks/stacked_seeds.py --agents vdn --seeds 16 --envs 256 \
    --frames 51200 --override runtime.device=cuda 2>&1 | tee "$out/stacked_vdn_cuda.md"

# 6. runtime.compile on the card (Triton): the raw env eager against the compiled physics,
#    with the compile time, in one run.
timeout 60 "$py" benchmarks/env_throughput.py --device cuda --presets paper_2uav \
    --batch 65536 1048576 --keys lean --repeats 3 --compile --numpy-steps 5000 2>&1 \
    | tee "$out/env_compile_cuda.md"
