# Minutes on 2 CPU cores: the nine attributes from 240 on-the-fly single-object clips, 32x32 frames.
name: small
experiment: shape_attributes
description: nine shape attributes from audio, one texture-less frame, or both; ci_single recipe, 240 clips
train_config: ci_attributes_av
modalities: [audio, visual, av]
overrides:
  optim.epochs: 6
