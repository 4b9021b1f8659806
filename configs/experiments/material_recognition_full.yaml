# The paper's scale (Sound-20K, 7 materials, 224x224 texture-less frames, 95/5 split by scene): a GPU machine.
name: full
experiment: material_recognition
description: Sound-20K-scale material recognition from audio, vision and both (GPU)
train_config: sound20k_material_av
modalities: [audio, visual, av]
