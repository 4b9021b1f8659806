# The paper's Table 2 at its own scale (a GPU machine): 785 single-object clips of all the single-object
# scenarios (Sec. 7.2 trains on "785 videos in Sound-20K with one object in the scene"), 224x224 silhouettes,
# evaluated with no fine-tuning on 200 stand-in videos at 224x224.  Physics 101's falling videos, which the
# paper evaluates on, are not available offline: with them, `audible-shapes evaluate --checkpoint
# runs/visual/checkpoint.pt --clips PHYSICS101_MANIFEST` gives the real rows (docs/paper.md#table-2).
name: full
experiment: attribute_transfer
description: Table 2 at the paper's scale on stand-in videos; 785 single-object clips, 224x224 silhouettes
train_config: single_attributes_silhouette
modalities: [audio, visual]
overrides:
  device: auto
  data.dataset: single_object
  data.n_clips: 830          # 785 training clips after the 5 % held out
  data.test_fraction: 0.05
  data.video_resolution: [224, 224]
  data.num_workers: 8
  optim.epochs: 30
standin_clips: 200
standin_seed: 1001
standin_look: {resolution: [224, 224]}
