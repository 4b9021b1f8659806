# Quick looks and CI: coarse tets, few modes, half the physics rate, 22.05 kHz audio, small video.
# What it costs in accuracy against 'accurate': the README's trade-off table (audible-shapes bench).
name: fast
description: coarse and quick (CI, previews)
tet_backend: tetgen
tet_resolution: 0.12
tet_order: 1              # 1: linear (4-node) tets, 2: quadratic (10-node) tets
mode_budget: 30
max_freq_hz: 10000
band_rule: contacts       # modes up to where each object's shortest contact excites 60 dB below its peak
transfer: none
time_step_s: 0.006666666666666667   # 1/150 s
hull_max_vertices: 32     # vertices per convex collision part
sample_rate_hz: 22050
video_resolution: [112, 112]
video_fps: 15
