# Minutes on 2 CPU cores: the CI audio material model (320 single-object clips, 4 materials), then the
# linear-SVM transfer to the FluidR3 recordings.
name: small
experiment: transfer_real
description: conv5-7 of a small synthetic-trained audio network vs MFCC and random features on FluidR3
train_config: ci_material_audio
modalities: [audio]
# the folds are repeated (10 times) and the training is repeated with three seeds: on 60 real clips of 12
# instruments one training run does not settle whether trained features beat random ones
repeats: 10
training_seeds: [0, 1, 2]
