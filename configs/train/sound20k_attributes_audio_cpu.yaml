# The paper's audio shape-attribute recognition at its own scale on 2 CPU cores (docs/paper.md#full-scale-on-cpu):
# the 20,378 Sound-20K clips generated once, audio only (`experiment shape_attributes --config cpu_full`
# generates them into data/sound20k), SoundNet-8 with the paper's optimizer (SGD, lr 0.001, momentum 0.9,
# batch 16).  20 epochs: the training benchmark's 69 clips/s for 3 s clips on 2 cores makes an epoch of the
# 19,359 training clips about 5 minutes, so about two hours (measured in the results' timing).
name: sound20k_attributes_audio_cpu
description: Sound-20K shape attributes from audio, 20,378 generated clips, 2 CPU cores
task: attributes
modality: audio
seed: 0
device: cpu
data:
  source: folder
  folder: data/sound20k
  test_fraction: 0.05
  n_slots: 3
  num_workers: 2
optim:
  lr: 0.001
  momentum: 0.9
  batch_size: 16
  epochs: 20
  schedule:
    kind: cosine
    warmup_epochs: 1
