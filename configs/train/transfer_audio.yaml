# The transfer recipe (docs/transfer.md#the-transfer-recipe): the audio material network whose features
# `audible-shapes experiment transfer_real --config cpu` probes on real recordings.  10,000 on-the-fly clips of
# configs/datasets/transfer_struck.yaml (single objects and scenes of two or three, the seven Sound-20K
# materials balanced, strike variety and material variation on), heard through the recording chain fitted to
# the real benchmark (configs/chains/realistic.yaml), the log-mel CNN front end (it keeps its feature rank
# where SoundNet-8 collapses: docs/training.md#log-mel-cnn), auxiliary decay, centroid and attribute heads,
# warm-up + cosine schedule.  Within 45 minutes on 2 CPU cores (the clips are synthesized once, in 2 worker
# processes, then kept in memory: about 0.9 GB).
name: transfer_audio
description: audio material network for transfer to real recordings (10,000 struck, varied, chained clips)
task: material
modality: audio
audio_model: logmel_cnn
seed: 0
device: cpu
data:
  source: on_the_fly
  dataset: transfer_struck
  n_clips: 10000
  seed: 0
  test_fraction: 0.05
  n_slots: 3
  keep_in_memory: true
  num_workers: 2
  chain: realistic
  # the order every committed transfer result was trained with (docs/transfer.md); first_impact is the
  # default elsewhere (docs/training.md#slot-order), not yet measured for transfer
  slot_order: sampling
optim:
  lr: 0.01
  momentum: 0.9
  batch_size: 32
  epochs: 8
  schedule:
    kind: cosine
    warmup_epochs: 1
aux_heads:
  decay: 0.1
  centroid: 0.1
  attributes: 0.1
