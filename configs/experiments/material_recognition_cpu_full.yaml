# The paper's scale on 2 CPU cores, audio only (docs/paper.md#full-scale-on-cpu): the 20,378 Sound-20K clips are
# generated once into data/sound20k (not committed; resumable; the two cpu_full experiments share it), then the
# audio model trains on them with the paper's optimizer (configs/train/sound20k_material_audio_cpu.yaml).
# Hours: run it in the background; rerunning the same command finishes the generation and continues the
# training from its last epoch.
name: cpu_full
experiment: material_recognition
description: Sound-20K-scale material recognition from audio on 2 CPU cores (20,378 generated clips)
train_config: sound20k_material_audio_cpu
modalities: [audio]
generate: {dataset: sound20k, n_clips: 20378, seed: 0, workers: 2, folder: data/sound20k}
