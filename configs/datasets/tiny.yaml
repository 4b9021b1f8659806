# A tiny set for tests and CI: balls and cylinders only (convex: no convex decompositions), short clips.
name: tiny
description: 12 short clips from three simple scenarios
n_clips: 12
scenarios: [flat_ground_drop_one, flat_ground_drop_three, table_drop_one]
materials: [steel, wood, polycarbonate, ceramic]
categories: [ball, cylinder]
duration_s: 1.0
transfer: none
video: false
video_resolution: [64, 64]
tet_resolution: 0.1
mode_budget: 40
tet_order: 1               # linear tets keep CI quick (they are 2-80 % sharp: docs/modal.md#quadratic-tets)
