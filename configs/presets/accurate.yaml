# The reference of `audible-shapes bench`: fine tets, the whole audible band, BEM transfer (needs the
# 'bem' extra), twice the physics rate, 48 kHz, 448x448 video at 60 fps. Slow: minutes per new shape.
name: accurate
description: reference quality (slow; BEM transfer needs bempp-cl)
tet_backend: tetgen
tet_resolution: 0.035
tet_order: 2              # 1: linear (4-node) tets, 2: quadratic (10-node) tets
mode_budget: 2000         # a safety cap: the band rule decides the modes
max_freq_hz: 20000
band_rule: contacts       # modes up to where each object's shortest contact excites 60 dB below its peak
transfer: bem
time_step_s: 0.0016666666666666668   # 1/600 s
hull_max_vertices: 0      # the full hull
sample_rate_hz: 48000
video_resolution: [448, 448]
video_fps: 60
