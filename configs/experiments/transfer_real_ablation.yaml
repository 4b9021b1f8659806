# The ablation of the transfer levers (docs/transfer.md#ablation): transfer_real_cpu's recipe at 15 % of its
# scale (1,500 clips; the same seeds and probe), once with every lever on and once with each lever off alone,
# evaluated on the multi-source benchmark under both protocols (what the ablation asks; FluidR3 and synthetic
# to real are transfer_real_cpu's).  Variants that train alike share their networks (the pooling row probes the
# first row's).  About 2 hours on 2 cores; resumable (rerun the same command).
name: ablation
experiment: transfer_real
description: each transfer lever switched off alone (transfer_audio at 1,500 clips, 3 seeds)
train_config: transfer_audio
modalities: [audio]
overrides: {data.n_clips: 1500}
training_seeds: [0, 1, 2]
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
  # not levers switched off but changes tried: the slots filled by first impact (transfer_audio keeps the
  # sampling order every committed transfer result was trained with; docs/training.md#slot-order), the
  # recording chain drawn again every epoch (docs/chain.md#where-it-plugs-in), and on top of that a consistency
  # loss between two chain draws of each clip (docs/training.md#chain-consistency); and the recipe's five
  # single-object scenarios alone, one slot (the real benchmarks are one-shots of one object), also with the
  # chain drawn every epoch (the two rows whose leave-one-source-out seeds reached 76-78)
  - {name: "slot order: first impact", overrides: {data.slot_order: first_impact}}
  - {name: "chain drawn every epoch", overrides: {data.chain_draws: per_epoch}}
  - {name: "chain consistency", overrides: {data.chain_draws: per_epoch, consistency: {weight: 0.5, temperature: 0.1}}}
  - {name: "single objects only", overrides: {data.scenarios: [flat_ground_drop_one, table_drop_one, study_floor_one, dining_floor_one, uneven_drop_one], data.n_slots: 1}}
  - {name: "single objects, chain drawn every epoch", overrides: {data.scenarios: [flat_ground_drop_one, table_drop_one, study_floor_one, dining_floor_one, uneven_drop_one], data.n_slots: 1, data.chain_draws: per_epoch}}
