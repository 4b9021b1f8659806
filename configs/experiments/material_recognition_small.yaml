# Minutes on 2 CPU cores: 240 on-the-fly single-object clips (4 materials), 32x32 texture-less frames,
# 6 epochs per modality. Far smaller than the paper: the numbers are a smoke test of the pipeline.
name: small
experiment: material_recognition
description: material from audio, one texture-less frame, or both; ci_single recipe (4 materials), 240 clips
train_config: ci_attributes_av
modalities: [audio, visual, av]
overrides:
  optim.epochs: 6
