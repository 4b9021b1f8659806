name: full
experiment: shape_attributes
description: Sound-20K-scale shape-attribute recognition from audio, vision and both (GPU)
train_config: sound20k_attributes_av
modalities: [audio, visual, av]
