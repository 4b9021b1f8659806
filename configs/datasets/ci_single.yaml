# Single-object drops for the CI training tests: four categories whose collision shape is their convex hull or one quick decomposition
# (a deep plate takes VHACD minutes the first time),
# four materials of very different damping, 1 s clips, coarse tets and few modes.
name: ci_single
description: one object per clip (ball, block, cylinder, rock) dropped on the ground or a table
n_clips: 400
scenarios: [flat_ground_drop_one, table_drop_one]
materials: [steel, wood, polycarbonate, ceramic]
categories: [ball, block, cylinder, rock]
duration_s: 1.0
transfer: none
video: false
video_resolution: [64, 64]
appearance: textureless
tet_resolution: 0.1
mode_budget: 40
tet_order: 1               # linear tets keep CI quick (they are 2-80 % sharp: docs/modal.md#quadratic-tets)
