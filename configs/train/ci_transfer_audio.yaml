# The transfer recipe (configs/train/transfer_audio.yaml) at the quickstart's scale: 320 clips of ci_single_struck
# (struck, with material variation) heard through the fitted recording chain, the log-mel CNN with auxiliary
# decay, centroid and attribute heads, warm-up + cosine.  What `audible-shapes quickstart` trains (minutes on
# 2 CPU cores); its features are far from transfer_audio's (docs/transfer.md).
name: ci_transfer_audio
description: the transfer recipe at quickstart scale (320 struck, varied, chained clips; log-mel CNN)
task: material
modality: audio
audio_model: logmel_cnn
seed: 0
device: cpu
data:
  source: on_the_fly
  dataset: ci_single_struck
  n_clips: 320
  seed: 0
  test_fraction: 0.2      # more held-out scenes than the paper's 5 %, so that the CI accuracy is not noise
  n_slots: 1
  keep_in_memory: true
  num_workers: 2
  chain: realistic
optim:
  lr: 0.01
  momentum: 0.9
  batch_size: 16
  epochs: 10
  schedule:
    kind: cosine
    warmup_epochs: 1
aux_heads:
  decay: 0.1
  centroid: 0.1
  attributes: 0.1
