# The paper's recipe at full scale: 20,378 clips over the default shape set, the seven Sound-20K
# materials and every sampling scenario, with texture-less video at 30 fps (paper sections 5 and 6.3).
name: sound20k
description: Sound-20K at full scale (20,378 audio-video clips)
n_clips: 20378
scenarios: all
materials: [ceramic, polystyrene, steel, mdf, wood, polycarbonate, aluminum]
balance: materials      # a material first, then a shape that has it: no material marginalized (paper Fig. 5d)
duration_s: 3.0
video: true
appearance: textureless
preset: default
