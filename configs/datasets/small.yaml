# A small audio-only set for quick experiments on a laptop (minutes on 2 cores once the caches are warm).
name: small
description: 500 audio-only clips, all sampling scenarios, the seven Sound-20K materials
n_clips: 500
scenarios: all
balance: materials      # a material first, then a shape that has it: no material marginalized (paper Fig. 5d)
duration_s: 2.0
transfer: none
video: false
