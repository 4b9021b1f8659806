# The paper's scale (Sound-20K, 7 materials, texture-less frames at
# ResNet-18's 224x224 -- the paper states no resolution -- 95/5 split by scene): a GPU machine.
name: full
experiment: material_recognition
description: Sound-20K-scale material recognition from audio, vision and both (GPU)
train_config: sound20k_material_av
modalities: [audio, visual, av]
