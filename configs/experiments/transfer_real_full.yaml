name: full
experiment: transfer_real
description: conv5-7 of the Sound-20K-trained audio network vs MFCC and random features on FluidR3 (GPU training)
train_config: sound20k_material_av
modalities: [audio]
