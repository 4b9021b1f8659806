# The transfer recipe at the scale a CPU allows (docs/transfer.md#the-transfer-recipe): the log-mel CNN trained on
# 10,000 struck, varied, chained clips (configs/train/transfer_audio.yaml) with three seeds, probed layer by
# layer on FluidR3, on the multi-source benchmark under grouped folds and leave-one-source-out, and synthetic to
# real (metal against wood), against MFCC statistics and the same network with random weights.
# About 1.5 hours on 2 cores; resumable (rerun the same command).
name: cpu
experiment: transfer_real
description: the transfer recipe (transfer_audio, 3 seeds) on FluidR3, the multi-source benchmark and synthetic to real
train_config: transfer_audio
modalities: [audio]
training_seeds: [0, 1, 2]
layers: [conv1, conv2, conv3, conv4, conv5, conv6, conv7]
repeats: 3
benchmarks: [fluidr3, realbench, synthetic_to_real]
realbench_protocols: [grouped, leave-one-source-out]
realbench_classes: [metal, wood, membrane]   # the classes with more than 5 clips (glass 3, stone 5)
s2r_classes: [metal, wood]
s2r_clips: 600
time_pooling: mean_std_max
