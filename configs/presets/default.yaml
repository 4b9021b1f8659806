# What every bundled scene and dataset uses unless told otherwise: the original pipeline's
# physics rate (300 steps/s) and sample rate, 224x224 video at 30 fps (ResNet-18's
# input size: the paper states no video resolution).
name: default
description: the bundled datasets' settings (Sound-20K scale)
tet_backend: tetgen
tet_resolution: 0.05           # with quadratic tets: block_brick within 1.3 %, bar, sphere, plate within 0.6 % (docs/modal.md)
tet_order: 2              # 1: linear (4-node) tets, 2: quadratic (10-node) tets (linear ones are 2-80 % sharp here)
mode_budget: 2000         # a safety cap: the band rule decides the modes
max_freq_hz: null        # min(20 kHz, Nyquist)
band_rule: contacts       # modes up to where each object's shortest contact excites 60 dB below its peak
transfer: none
time_step_s: 0.0033333333333333335   # 1/300 s
hull_max_vertices: 64     # vertices per convex collision part (0: the full hull)
sample_rate_hz: 44100
video_resolution: [224, 224]
video_fps: 30
