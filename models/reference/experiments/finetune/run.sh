#!/bin/bash
# quick fine-tunes from the reference: 400 batches each, judged on the validation miss rate
cd /work/main
common="data.epoch_samples=3200 optim.epochs=1 optim.lr=2.5e-4"
for v in "A target.sigma_cells=1.0" "B target.sigma_cells=2.0" "C target.positive_weight=3.0"; do
  set -- $v; name=$1; shift
  echo "== $name $@" 
  .venv/bin/python train/train.py --init models/reference/model.pt --overwrite $common run.out=runs/ft/$name "$@"
done
echo done
