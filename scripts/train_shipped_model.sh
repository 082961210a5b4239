#!/usr/bin/env bash
# Makes the shipped weights: generates the synthetic training set, trains the paper network
# (4 sectors, bidirectional context, det + seg) and exports it to float16 with its record (the
# exact training command, the data seed, the card, the training's wall time and the devkit
# scores on the synthetic validation split, also with the same weights streamed as n = 1..32
# sectors).
#
#   bash scripts/train_shipped_model.sh            # on a GPU machine: the shipped model
#
# Every setting can be overridden through the environment (also EVAL_EVERY: devkit scores every
# that many epochs, NSWEEPS: sweeps per cloud), e.g. a CPU smoke run:
#   DEVICE=cpu PRESET=small SIZE=tiny EPOCHS=1 BATCH=1 WORKERS=0 MAX_STEPS=2 \
#     DATA=/tmp/tiny RUN=/tmp/run WEIGHTS=/tmp/w.pt bash scripts/train_shipped_model.sh
set -euo pipefail
cd "$(dirname "$0")/.."
python=${PYTHON:-python3}
DATA=${DATA:-data/synthetic-train}
SIZE=${SIZE:-train}
SEED=${SEED:-0}
PRESET=${PRESET:-paper}
SECTORS=${SECTORS:-4}
RUN=${RUN:-runs/${PRESET}_n${SECTORS}}
CONTEXT=${CONTEXT:-bidirectional}
EPOCHS=${EPOCHS:-20}
BATCH=${BATCH:-8}
LR=${LR:-0.004}
WORKERS=${WORKERS:-$(( $(nproc) > 2 ? $(nproc) - 2 : 0 ))}
DEVICE=${DEVICE:-cuda}
# another preset or sector count gets its own file: the shipped paper weights stay as they are
WEIGHTS=${WEIGHTS:-polarstream/weights/polarstream_${PRESET}_n${SECTORS}.pt}

if [ ! -f "$DATA/v1.0-mini/scene.json" ]; then
  "$python" -m polarstream synth --dataroot "$DATA" --size "$SIZE" --seed "$SEED" \
    --workers "$(nproc)"
fi
train=("$python" -m polarstream train --dataroot "$DATA" --out "$RUN" --preset "$PRESET"
       --sectors "$SECTORS" --context "$CONTEXT" --epochs "$EPOCHS" --batch-size "$BATCH"
       --lr "$LR" --workers "$WORKERS" --eval-every "${EVAL_EVERY:-0}" --device "$DEVICE"
       ${NSWEEPS:+--nsweeps "$NSWEEPS"} ${MAX_STEPS:+--max-steps "$MAX_STEPS"})
started=$(date +%s)
"${train[@]}"
duration=$(( $(date +%s) - started ))
if [ "$DEVICE" = cuda ]; then
  card=$(nvidia-smi --query-gpu=name --format=csv,noheader | head -1)
else
  card="CPU: $(lscpu | sed -n 's/^Model name: *//p' | head -1) ($(nproc) cores)"
fi
"$python" -m polarstream export --checkpoint "$RUN/last.pt" --out "$WEIGHTS" --overwrite \
  --command "${train[*]}" --card "$card" --duration-s "$duration" --dataroot "$DATA" \
  --sector-counts ${SECTOR_COUNTS:-1 2 4 8 16 32} --device "$DEVICE"
