#!/usr/bin/env bash
# Finetune PMatch on a CUDA machine with the `gpu` config (preset `small`, batch 16 at 384x512,
# mixed precision), starting from the shipped weights, or resuming RUN_DIR if it holds a run.
#
#   bash scripts/release/train_gpu.sh RUN_DIR [options of `pmatch-sfm train finetune`]
#
# Examples:
#   bash scripts/release/train_gpu.sh runs/small_gpu                      # start (or resume) the run
#   bash scripts/release/train_gpu.sh runs/small_gpu --max-minutes 120    # stop after two hours, resumable
#   INIT=runs/pmim_init.pth bash scripts/release/train_gpu.sh runs/ft     # start from other weights
#
# This is for one GPU; for several, run the same trainer under torchrun:
#   torchrun --nproc_per_node N -m pmatch_sfm.cli train finetune --config gpu --run-dir RUN_DIR ...
#
# Needs: the package installed with its training extras (`pip install -e ".[train]"`, a CUDA
# build of torch), and the training photos (`apt-get install mate-backgrounds opencv-doc`; the
# scikit-image ones come with the extras). The run folder gets last.pth (resumable), best.pth (by
# validation PCK) and log.jsonl; the console output is also written to RUN_DIR/train.log.
# Rerunning the same command resumes exactly where the run stopped.
set -euo pipefail
RUN_DIR=${1:?usage: bash scripts/release/train_gpu.sh RUN_DIR [train finetune options]}
shift
cd "$(dirname "$0")/../.."
INIT=${INIT:-pmatch_sfm/weights/pmatch_small_v0_10.pth}
WORKERS=${WORKERS:-$(( $(nproc) > 12 ? 12 : $(nproc) ))}
export PYTHONUNBUFFERED=1

if command -v nvidia-smi > /dev/null; then
  nvidia-smi --query-gpu=name,memory.total --format=csv,noheader
else
  echo "warning: nvidia-smi not found; torch will train on the CPU if it sees no GPU" >&2
fi
python -c "import torch; print('torch', torch.__version__, 'cuda' if torch.cuda.is_available() else 'no cuda')"

mkdir -p "$RUN_DIR"
START=()
if [ ! -f "$RUN_DIR/last.pth" ]; then  # a new run; a resumed one keeps its own weights
  START=(--init "$INIT")
  echo "new run in $RUN_DIR from $INIT"
else
  echo "resuming $RUN_DIR"
fi
python -m pmatch_sfm.cli train finetune --config gpu --run-dir "$RUN_DIR" "${START[@]}" \
  --workers "$WORKERS" "$@" 2>&1 | tee -a "$RUN_DIR/train.log"
