# The paper's Table 2 at CI scale (minutes on 2 CPU cores): the nine attributes from audio and from 64x64 rendered
# silhouettes of 400 single-object ci_single clips, evaluated with no fine-tuning on 40 stand-in videos (another
# dataset seed, another look: recordings/standin.py) whose silhouettes come from OpenCV background subtraction.
name: small
experiment: attribute_transfer
description: Table 2 on stand-in videos; attributes from audio or silhouettes of ci_single clips, no fine-tuning
train_config: single_attributes_silhouette
modalities: [audio, visual]
standin_clips: 40
standin_seed: 1001
