# The transfer recipe at the scale a CPU allows with the recording chain drawn again every epoch
# (data.chain_draws: per_epoch, the ablation's one lever that raised leave-one-source-out beyond the seed spread:
# docs/transfer.md#ablation): otherwise transfer_real_cpu, three seeds, the same probes.  Seed 0 (committed in
# experiments/results/transfer_real_cpu_per_epoch/) showed no gain over one draw per clip.  About 70 minutes of
# training a seed on 2 cores plus 20 of probing; resumable, also on a fresh clone (rerun the same command).
name: cpu_per_epoch
experiment: transfer_real
description: the transfer recipe with the chain drawn every epoch (transfer_audio, 3 seeds)
train_config: transfer_audio
modalities: [audio]
overrides: {data.chain_draws: per_epoch}
training_seeds: [0, 1, 2]
layers: [conv1, conv2, conv3, conv4, conv5, conv6, conv7]
repeats: 3
benchmarks: [fluidr3, realbench, synthetic_to_real]
realbench_protocols: [grouped, leave-one-source-out]
realbench_classes: [metal, wood, membrane]   # the classes with more than 5 clips (glass 3, stone 5)
s2r_classes: [metal, wood]
s2r_clips: 600
time_pooling: mean_std_max
