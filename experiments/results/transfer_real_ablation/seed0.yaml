# The ablation's tables over its first training seed only, while seeds 1 and 2 are still to run: the same
# config as configs/experiments/transfer_real_ablation.yaml with training_seeds [0].  It trains nothing when the
# seed-0 evaluations in evals/ are there (they are committed):
#   .venv/bin/audible-shapes experiment transfer_real --config experiments/results/transfer_real_ablation/seed0.yaml \
#       -o experiments/results/transfer_real_ablation
# The full command (all three seeds) overwrites results.md when it has run.
name: ablation
experiment: transfer_real
description: each transfer lever switched off alone (transfer_audio at 1,500 clips), the first training seed only
train_config: transfer_audio
modalities: [audio]
overrides: {data.n_clips: 1500}
training_seeds: [0]
layers: [conv1, conv2, conv3, conv4, conv5, conv6, conv7]
repeats: 1
benchmarks: [realbench]
realbench_protocols: [grouped, leave-one-source-out]
realbench_classes: [metal, wood, membrane]
time_pooling: mean_std_max
ablation:
  - {name: "probe: mean pooling only", time_pooling: mean}
  - {name: "front end: SoundNet-8", overrides: {audio_model: soundnet8}}
  - {name: "auxiliary heads off", overrides: {aux_heads: {}}}
  - {name: "constant learning rate", overrides: {optim.schedule.kind: constant, optim.schedule.warmup_epochs: 0}}
  - {name: "recording chain off", overrides: {data.chain: "off"}}
  - {name: "strike variety off", overrides: {data.levers_off: [strike]}}
  - {name: "material variation off", overrides: {data.levers_off: [material_variation]}}
  # not a lever switched off: the one untried change, the slots filled by first impact (transfer_audio keeps the
  # sampling order every committed transfer result was trained with; docs/training.md#slot-order)
  - {name: "slot order: first impact", overrides: {data.slot_order: first_impact}}
