# The paper's material recognition (Sec. 6.3, Figure 7a): Sound-20K, texture-less video, A+V,
# n = 3 object slots of k = 7 materials, SGD lr 0.001 momentum 0.9 batch 16, from scratch, 95/5 split by scene.
# Sized for a GPU machine: `audible-shapes train sound20k_material_av --modality audio|visual|av`.
name: sound20k_material_av
description: the paper's material recognition on a Sound-20K-scale set (on the fly, GPU-sized)
task: material
modality: av
seed: 0
data:
  source: on_the_fly
  dataset: sound20k
  n_clips: 20378
  seed: 0
  test_fraction: 0.05
  n_slots: 3
  keep_in_memory: false
  num_workers: 8
optim:
  lr: 0.001
  momentum: 0.9
  batch_size: 16
  epochs: 10
  schedule:               # linear warm-up over the first epoch, then cosine decay to 0 (docs/training.md)
    kind: cosine
    warmup_epochs: 1
