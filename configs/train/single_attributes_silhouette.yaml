# The paper's Table 2 models (Sec. 7.2) at CI scale: the nine shape attributes of single-object clips, from
# rendered object silhouettes (one channel, 64x64) or, with `--modality audio`, from audio.  Evaluated with no
# fine-tuning on videos whose silhouettes come from background subtraction: `audible-shapes evaluate`,
# `audible-shapes experiment attribute_transfer` (docs/paper.md#table-2).
name: single_attributes_silhouette
description: shape attributes from a 64x64 rendered silhouette (or audio), 400 on-the-fly single-object clips
task: attributes
modality: visual
seed: 0
device: cpu
data:
  source: on_the_fly
  dataset: ci_single
  n_clips: 400
  seed: 1
  test_fraction: 0.2
  n_slots: 1
  keep_in_memory: true
  video_resolution: [64, 64]
  appearance: silhouette
optim:
  lr: 0.01
  momentum: 0.9
  batch_size: 16
  epochs: 6
  schedule:               # linear warm-up over the first epoch, then cosine decay to 0 (docs/training.md)
    kind: cosine
    warmup_epochs: 1
